"""Fig. 11: five and eight granules at F0 = 5e3 N: energies, PS velocity, wavelet.

python sweeps/fig11.py [--smoke]
"""

import sys

from _figure import history_figure

if __name__ == "__main__":
    history_figure("fig11", [(5, 1, 5e3), (8, 1, 5e3)], argv=sys.argv[1:])
