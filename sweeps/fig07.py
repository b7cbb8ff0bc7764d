"""Fig. 7: bandwidth, decay time and T-B product of the PS with a 3-granule PID.

python sweeps/fig07.py            # full study, writes docs/figures/fig07.png
python sweeps/fig07.py --smoke    # tiny version (tests)
"""

import sys

from _figure import F0_2D, sweep_figure

if __name__ == "__main__":
    variants = tuple("ps,sys".split(","))
    sweep_figure(
        "fig07", granules=3, configs=[1], F0=F0_2D, variants=variants, argv=sys.argv[1:]
    )
