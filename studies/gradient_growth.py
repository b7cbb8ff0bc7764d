"""Growth of the pathwise derivative with horizon and impact count (docs/gradients.md).

1 granule, Config 1, 5 kN, d0 = 0.4 mm: d r_pid / d d0 and d bandwidth_ps /
d d0 over horizons 0.05 .. 10 s (forward mode, `pidjax.gradient_growth`),
against central differences at two relative steps. Writes
docs/figures/gradient_growth.png and docs/figures/gradient_growth.json, prints a
table.

    python studies/gradient_growth.py            # 12 horizons, 0.05 .. 10 s
    python studies/gradient_growth.py --smoke    # 2 short horizons
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pidjax  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "docs"), help="output folder")
    a = ap.parse_args(argv)
    horizons = [0.02, 0.05] if a.smoke else list(np.geomspace(0.05, 10.0, 12))
    rel_steps = (1e-5, 1e-7)
    res = pidjax.gradient_growth(horizons, rel_steps=rel_steps)
    out = Path(a.out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    print(
        f"{'T s':>7s} {'impacts':>7s} {'r_pid %':>9s} {'dr/dd0 %/m':>11s} "
        f"{'FD 1e-5':>11s} {'FD 1e-7':>11s} {'dbw/dd0':>11s} {'FD 1e-5':>11s} "
        f"{'FD 1e-7':>11s}"
    )
    for k, T in enumerate(res["horizon"]):
        pw, fd = res["pathwise"][k], res["fd"][k]
        print(
            f"{T:7.3f} {int(res['impacts'][k]):7d} {res['value'][k, 0]:9.4f} "
            f"{pw[0]:11.3e} {fd[0, 0]:11.3e} {fd[1, 0]:11.3e} "
            f"{pw[1]:11.3e} {fd[0, 1]:11.3e} {fd[1, 1]:11.3e}"
        )
    with open(out / "figures" / "gradient_growth.json", "w") as fh:
        json.dump({k: np.asarray(v).tolist() for k, v in res.items()}, fh, indent=1)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    T = res["horizon"]
    for ax, j, label in zip(axes, (0, 1), ("r_pid [%/m]", "bandwidth_ps [rad/s/m]")):
        ax.loglog(T, np.abs(res["pathwise"][:, j]), "o-", label="pathwise (forward mode)")
        for i, r in enumerate(rel_steps):
            ax.loglog(T, np.abs(res["fd"][:, i, j]), "x--", label=f"central FD, {r:g} d0")
        ax.set_xlabel("horizon T [s]")
        ax.set_ylabel(f"|d {label.split()[0]} / d d0|  {label.split()[1]}")
        ax.grid(True, which="both", alpha=0.3)
        tw = ax.twiny()
        tw.set_xscale("log")
        tw.set_xlim(ax.get_xlim())
        tw.set_xticks(T[::2])
        tw.set_xticklabels([str(int(i)) for i in res["impacts"][::2]], fontsize=7)
        tw.set_xlabel("impacts")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        "1 granule, Config 1, F0 = 5 kN, d0 = 0.4 mm: pathwise derivative vs horizon"
    )
    path = out / "figures" / "gradient_growth.png"
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
