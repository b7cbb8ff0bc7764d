"""Fig. 10: bandwidth, decay time and T-B product of the PS with an 8-granule PID.

python sweeps/fig10.py            # full study, writes docs/figures/fig10.png
python sweeps/fig10.py --smoke    # tiny version (tests)
"""

import sys

from _figure import F0_2D, sweep_figure

if __name__ == "__main__":
    variants = tuple("ps,sys".split(","))
    sweep_figure(
        "fig10", granules=8, configs=[1], F0=F0_2D, variants=variants, argv=sys.argv[1:]
    )
