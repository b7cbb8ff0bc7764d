"""Fig. 3: bandwidth, decay time and T-B product of the PS with a 1-granule PID.

python sweeps/fig03.py            # full study, writes docs/figures/fig03.png
python sweeps/fig03.py --smoke    # tiny version (tests)
"""

import sys

from _figure import F0_1D, sweep_figure

if __name__ == "__main__":
    variants = tuple("ps".split(","))
    sweep_figure(
        "fig03",
        granules=1,
        configs=[1, 2, 3],
        F0=F0_1D,
        variants=variants,
        argv=sys.argv[1:],
    )
