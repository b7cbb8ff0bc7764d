"""Shared driver of the paper-figure scripts in this folder.

Each `figNN.py` states its study (granules, configs, F0 values, variants) and
calls `main`. Results go to `sweeps/out/figNN/` (resumable netCDF chunks and
`sweep.nc`) and the figure to `docs/figures/figNN.png`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pidjax  # noqa: E402
from pidjax._labels import scene_title  # noqa: E402
from pidjax.cli import sweep_scenes  # noqa: E402
from pidjax.plotting import time_bandwidth_figure, time_history  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
F0_1D = [10, 50, 100, 500, 1e3, 2.5e3, 5e3, 7.5e3, 1e4]  # Figs. 3, 5 (paper's)
F0_2D = [100, 500, 1e3, 2.5e3, 5e3, 7.5e3, 1e4]  # Figs. 7, 9, 10 (paper's)
# Ensembles on the plateau (docs/measures.md): F0 jittered by this relative size.
SCALE = pidjax.DEFAULT_SIZE["F0"]


def _args(argv, name):
    ap = argparse.ArgumentParser(description=f"Reproduce {name} of the paper.")
    ap.add_argument("--smoke", action="store_true", help="tiny, fast version (tests)")
    ap.add_argument("--out", default=None, help="output directory (default sweeps/out)")
    ap.add_argument("--ensemble", type=int, default=16, help="members per point")
    ap.add_argument(
        "--amplitudes", type=int, default=20, help="F0 values, log-spaced over the range"
    )
    ap.add_argument("--t-end", type=float, default=10.0, help="horizon [s]")
    return ap.parse_args(argv)


def sweep_figure(
    name, *, granules, configs, F0, variants=("ps",), argv=None, decorate=None
):
    """Run the study of a bandwidth figure and plot it; returns the dataset.

    The figures claim trends over F0: `--amplitudes` log-spaced values span
    the ends of `F0`. `decorate(fig, ds, run)` may draw more on the figure
    before it is saved (`run(suffix, **kw)` reruns the study with other
    `sweep` arguments).
    """
    args = _args(argv, name)
    out = Path(args.out) if args.out else ROOT / "sweeps" / "out"
    fig_dir = out if args.out else ROOT / "docs" / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    t_end, ensemble = args.t_end, args.ensemble
    F0 = np.geomspace(F0[0], F0[-1], args.amplitudes).round(3).tolist()
    if args.smoke:
        configs, F0, t_end, ensemble = configs[:1], [F0[0], F0[-1]], 1.5, 2
    entries = sweep_scenes(granules, configs, None, None)

    def run(suffix="", **kw):
        return pidjax.sweep(
            entries, F0, ensemble=ensemble, scale=SCALE, t_end=t_end,
            out=out / f"{name}{suffix}", **kw,
        )  # fmt: skip

    ds = run()
    path = fig_dir / f"{name}.png"
    title = (
        f"{scene_title(granules)}, {t_end:g} s; mean ± SE (error bars) of "
        f"{ensemble} members per point, F0 jittered by a relative {SCALE:g}"
    )
    fig = time_bandwidth_figure(ds, variants=variants, title=title)
    if decorate is not None:
        decorate(fig, ds, run)
    fig.savefig(path, dpi=150)
    keys = ["bandwidth_ps", "decay_time_ps", "tb_ps", "bandwidth_sys", "r_pid"]
    table = {
        str(ds["label"].values[i]): {
            **{k: np.round(ds[f"{k}_mean"].isel(scene=i).values, 4).tolist() for k in keys},
            **{f"{k}_se": np.round(ds[f"{k}_se"].isel(scene=i).values, 4).tolist()
               for k in keys},
        }
        for i in range(ds.sizes["scene"])
    }  # fmt: skip
    summary = {"figure": str(path), "F0": list(map(float, F0)), "members": ensemble,
               "scale": SCALE, "measures": table,
               "failed_lanes": int((~ds["ok"].values).sum()),
               "max_energy_residual": float(np.nanmax(ds["energy_residual"].values)),
               "wall_time_s": round(float(ds.attrs["wall_time_s"]), 2)}  # fmt: skip
    print(json.dumps(summary, indent=1))
    return ds


def history_figure(name, cases, *, argv=None):
    """Time histories with wavelet spectra (Figs. 4, 6, 8, 11): one PNG per case.

    `cases` is a list of (granules, config, F0).
    """
    args = _args(argv, name)
    out = Path(args.out) if args.out else ROOT / "docs" / "figures"
    out.mkdir(parents=True, exist_ok=True)
    t_end = 0.3 if args.smoke else args.t_end
    if args.smoke:
        cases = cases[:1]
    for granules, config, F0 in cases:
        sol = pidjax.simulate(pidjax.paper_scene(granules, config), F0=F0, t_end=t_end)
        m = {k: round(float(v), 4) for k, v in pidjax.metrics(sol).items()}
        path = out / f"{name}_n{granules}_c{config}_F{F0:g}.png"
        title = scene_title(granules, config, F0)
        time_history(sol, path=path, title=title)
        print(json.dumps({"figure": str(path), **m}))
