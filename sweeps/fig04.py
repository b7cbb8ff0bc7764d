"""Fig. 4: one granule at F0 = 100 N, Configs 1-3: energies, PS velocity, wavelet spectrum.

python sweeps/fig04.py [--smoke]
"""

import sys

from _figure import history_figure

if __name__ == "__main__":
    history_figure("fig04", [(1, c, 100.0) for c in (1, 2, 3)], argv=sys.argv[1:])
