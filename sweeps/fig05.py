"""Fig. 5: bandwidth, decay time and T-B product of the PS with a 2-granule PID.

python sweeps/fig05.py            # full study, writes docs/figures/fig05.png
python sweeps/fig05.py --smoke    # tiny version (tests)
"""

import sys

from _figure import F0_1D, sweep_figure

if __name__ == "__main__":
    variants = tuple("ps".split(","))
    sweep_figure(
        "fig05",
        granules=2,
        configs=[1, 2, 3, 4, 5, 6],
        F0=F0_1D,
        variants=variants,
        argv=sys.argv[1:],
    )
