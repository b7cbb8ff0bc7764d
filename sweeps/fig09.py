"""Fig. 9: bandwidth, decay time and T-B product of the PS with a 5-granule PID.

python sweeps/fig09.py            # full study, writes docs/figures/fig09.png
python sweeps/fig09.py --smoke    # tiny version (tests)
"""

import sys

from _figure import F0_2D, sweep_figure

if __name__ == "__main__":
    variants = tuple("ps,sys".split(","))
    sweep_figure(
        "fig09", granules=5, configs=[1], F0=F0_2D, variants=variants, argv=sys.argv[1:]
    )
