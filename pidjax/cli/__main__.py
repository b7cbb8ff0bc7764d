"""`python -m pidjax.cli`: the `pidjax` command."""

import sys

from . import main

sys.exit(main())
