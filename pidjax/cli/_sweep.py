"""`pidjax sweep`: a resumable study over configs, clearances, F0 and members,
and its printed table."""

from __future__ import annotations

from pathlib import Path

import jax

from .._ensemble import DEFAULT_SIZE
from .._paper import sweep_scenes
from ._common import (
    EXIT_CODES,
    _add_run_options,
    _command_line,
    _Help,
    _json_dumps,
    _max_output,
    _positive_int,
    _progress_wanted,
)


def _sweep_parser(sub):
    p = sub.add_parser(
        "sweep",
        help="run a study over configs, F0, clearances and ensemble members",
        description="Run a resumable study (configs x d0 x dv x F0 x ensemble members)\n"
        "and write OUT/sweep.nc (xarray, netCDF); a progress bar shows on stderr.",
        epilog=EXIT_CODES,
        formatter_class=_Help,
    )
    _add_run_options(p, many=True)
    p.add_argument("--ensemble", type=int, default=1, help="members per (scene, F0) [-]")
    p.add_argument(
        "--scale",
        type=float,
        default=DEFAULT_SIZE["F0"],
        help="relative F0 perturbation of members [-] (on the plateau of the paper's "
        "scenes: docs/measures.md)",
    )
    p.add_argument(
        "--mode", default="auto", choices=("auto", "map", "vmap"),
        help="map: one loop per device; vmap: lanes batched in one solve; auto: "
        "the faster for the device (map on CPU); the dataset's mode attribute",
    )  # fmt: skip
    p.add_argument(
        "--cpu-devices", type=_positive_int, default=None,
        help="split the CPU into this many JAX devices (one loop per core)",
    )  # fmt: skip
    p.add_argument(
        "--chunk-size",
        type=int,
        default=None,
        help="lanes per chunk (default: 4 per device)",
    )
    p.add_argument("--out", required=True, help="output directory (resumable)")
    p.add_argument(
        "--plot", default=None, metavar="FILE",
        help="write the study's figure here (PNG, PDF, SVG): bandwidth, decay time and "
        "their product against the input energy, ensemble mean +- standard deviation",
    )  # fmt: skip
    p.add_argument(
        "--coordinator", default=None,
        help="multi-host: host:port of process 0 (calls jax.distributed.initialize)",
    )  # fmt: skip
    p.add_argument("--num-processes", type=int, default=None, help="multi-host: count")
    p.add_argument("--process-id", type=int, default=None, help="multi-host: this rank")
    return p


def _cmd_sweep(args) -> int:
    import numpy as np

    import pidjax

    if args.coordinator is not None:
        jax.distributed.initialize(
            coordinator_address=args.coordinator,
            num_processes=args.num_processes,
            process_id=args.process_id,
        )
    entries = sweep_scenes(args.granules, args.configs, args.d0, args.dv)
    ds = pidjax.sweep(
        entries,
        args.F0,
        ensemble=args.ensemble,
        scale=args.scale,
        out=args.out,
        chunk_size=args.chunk_size,
        t_end=args.t_end,
        fs=args.fs,
        tol=args.tol,
        t0=args.t0,
        solver=args.solver,
        envelope=args.envelope,
        mode=args.mode,
        progress=_progress_wanted(),
        **_max_output(args),
        history=_command_line(args),
    )
    if ds is None:  # not process 0 of a multi-host sweep: its chunks are on disk
        if args.json:
            print(_json_dumps({"out": str(args.out), "process": jax.process_index()}))
        else:
            print(f"process {jax.process_index()}: chunks written to {args.out}")
        return 0
    n_failed = int((~ds["ok"].values).sum())
    summary = {
        "out": str(Path(args.out) / "sweep.nc"),
        "lanes": int(ds["ok"].size),
        "failed": n_failed,
        "wall_time_s": float(ds.attrs["wall_time_s"]),
        "max_energy_residual": float(np.nanmax(ds["energy_residual"].values)),
    }
    if args.plot:
        from ..plotting import time_bandwidth_figure

        variants = ("ps", "sys") if args.granules >= 3 else ("ps",)
        time_bandwidth_figure(ds, path=args.plot, variants=variants, title=_sweep_title(ds))
        summary["plot"] = args.plot
    if args.json:
        print(_json_dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:>20s} = {v}")
        print(sweep_table(ds, "bandwidth_ps"))
    return 0 if n_failed == 0 else 3


def _sweep_title(ds) -> str:
    """A study's figure title in words: "1 granule, Configs 1, 2, 3, 10 s, 3 members"."""
    from .._labels import scene_title

    parts = [scene_title(int(ds.attrs["n_granules"]))]
    if "config" in ds.coords and int(ds.attrs["n_granules"]) in (1, 2):
        configs = sorted({int(c) for c in ds["config"].values if c > 0})
        if configs:
            parts.append(f"Config{'s' if len(configs) > 1 else ''} "
                         + ", ".join(map(str, configs)))  # fmt: skip
    parts.append(f"{float(ds.attrs['t_end']):g} s")
    n_m = ds.sizes["member"]
    parts.append(f"ensemble of {n_m}" if n_m > 1 else "one run per point")
    return ", ".join(parts)


def sweep_table(ds, key: str = "bandwidth_ps") -> str:
    """The printed table of a sweep's measure `key`: rows F0 [N], columns scenes.

    With more than one member a cell is `mean +- standard error of the mean`
    (the dataset's `<key>_se` where it has one, else the members' standard
    deviation / sqrt(members with a value)), with `(n=k)` where fewer than
    all members have one; with one member, the single run's value.
    """
    import warnings

    import numpy as np
    import pandas as pd

    from .._labels import unit_text

    n_m = ds.sizes["member"]
    members = ds[key].values  # (scene, F0, member), NaN where a lane failed
    mean = ds[f"{key}_mean"].values
    n_ok = np.sum(np.isfinite(members), axis=-1)
    if n_m > 1 and f"{key}_se" in ds:
        se, how = ds[f"{key}_se"].values, f"the dataset's {key}_se"
    elif n_m > 1:
        # A cell with fewer than two members that succeeded has no SE: NaN.
        with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            se = np.nanstd(members, axis=-1, ddof=1) / np.sqrt(n_ok)
        how = "the members' standard deviation / sqrt(n)"
    else:
        se, how = None, None
    cells = np.empty(mean.shape, dtype=object)
    for idx in np.ndindex(mean.shape):
        text = f"{mean[idx]:.5g}"
        if se is not None:
            text += f" +- {se[idx]:.2g}" if np.isfinite(se[idx]) else " +- nan"
            if n_ok[idx] < n_m:
                text += f" (n={n_ok[idx]})"
        cells[idx] = text
    labels = [str(x) for x in ds["label"].values] if "label" in ds.coords else None
    table = pd.DataFrame(
        cells.T,
        index=pd.Index([f"{f:g}" for f in ds["F0"].values], name="F0 [N]"),
        columns=labels,
    )
    unit = unit_text(key)
    if se is not None:
        head = (
            f"{key} [{unit}]: ensemble mean +- standard error of the mean over {n_m} "
            f"members per cell (SE from {how})"
        )
        if np.any(n_ok < n_m):
            head += "; (n=k): only k members have a value (failed lanes are NaN)"
    else:
        head = f"{key} [{unit}]: one run per cell (ensemble 1: no standard error)"
    return f"{head}\n{table.to_string()}"
