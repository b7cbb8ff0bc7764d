"""Fig. 3: bandwidth, decay time and T-B product of the PS with a 1-granule PID.

The decay-time panel also shows the first 1/e crossing (open markers) beside
the default last one: they differ where the PS takes energy back from the
granule (pidjax.decay_time).

python sweeps/fig03.py            # full study, writes docs/figures/fig03.png
python sweeps/fig03.py --smoke    # tiny version (tests)
"""

import sys

from _figure import F0_1D, sweep_figure


def _first_crossings(fig, ds, run):
    first = run(suffix="_first", decay="first")
    ax = fig.axes[1]
    E_in = first["E_in_mean"].mean("scene").values
    for i in range(first.sizes["scene"]):
        ax.errorbar(
            E_in, first["decay_time_ps_mean"].isel(scene=i).values,
            yerr=first["decay_time_ps_se"].isel(scene=i).values, fmt="--o", mfc="none",
            ms=3, lw=0.8, capsize=2,
            label=f"{first['label'].values[i]}, first 1/e crossing",
        )  # fmt: skip
    ax.legend(fontsize=6)


if __name__ == "__main__":
    variants = tuple("ps".split(","))
    sweep_figure(
        "fig03",
        granules=1,
        configs=[1, 2, 3],
        F0=F0_1D,
        variants=variants,
        argv=sys.argv[1:],
        decorate=_first_crossings,
    )
