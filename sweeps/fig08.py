"""Fig. 8: three granules at F0 = 100 N, 5e3 N, 1e4 N: energies, PS velocity, wavelet.

python sweeps/fig08.py [--smoke]
"""

import sys

from _figure import history_figure

if __name__ == "__main__":
    history_figure("fig08", [(3, 1, F) for F in (100.0, 5e3, 1e4)], argv=sys.argv[1:])
