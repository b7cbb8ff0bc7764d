"""Fig. 6: two granules at F0 = 1e3 N, Configs 1, 2, 5: energies, PS velocity, wavelet.

python sweeps/fig06.py [--smoke]
"""

import sys

from _figure import history_figure

if __name__ == "__main__":
    history_figure("fig06", [(2, c, 1e3) for c in (1, 2, 5)], argv=sys.argv[1:])
