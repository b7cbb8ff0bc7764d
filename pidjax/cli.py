"""Command line: `pidjax run ...` simulates one paper scene and prints its measures.

Exit codes: 0 success; 2 bad input (one line on stderr naming the argument);
3 the solve failed (step limit, smallest step).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # float64 on CPU (see README)


def _run_parser(sub):
    p = sub.add_parser(
        "run",
        help="simulate one paper scene and print its measures",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--granules", type=int, default=1, help="0, 1, 2 (1D), 3, 5, 8 (2D)")
    p.add_argument("--config", type=int, default=1, help="initial topology")
    p.add_argument("--F0", type=float, default=5e3, help="shock amplitude [N]")
    p.add_argument("--t-end", type=float, default=10.0, help="horizon [s]")
    p.add_argument("--t0", type=float, default=1e-3, help="shock duration [s]")
    p.add_argument("--d0", type=float, default=None, help="clearance [m] (paper's)")
    p.add_argument("--dv", type=float, default=None, help="ceiling gap [m] (2D)")
    p.add_argument("--fs", type=float, default=2000.0, help="sampling rate [Hz]")
    p.add_argument("--tol", type=float, default=1e-9, help="solver tolerance [-]")
    p.add_argument("--solver", default="lawson5", help="lawson5, dopri5, tsit5, dopri8")
    p.add_argument("--envelope", default="energy", help="PS envelope: energy or hilbert")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", default=None, help="write the three-panel figure here")
    return p


def _cmd_run(args) -> int:
    import pidjax
    from pidjax._integrate import result_name

    scene = pidjax.paper_scene(args.granules, args.config, d0=args.d0, dv=args.dv)
    t = time.perf_counter()
    sol = pidjax.simulate(
        scene,
        F0=args.F0,
        t_end=args.t_end,
        t0=args.t0,
        fs=args.fs,
        tol=args.tol,
        solver=args.solver,
        throw=False,
    )
    m = {k: float(v) for k, v in pidjax.metrics(sol, envelope=args.envelope).items()}
    wall = time.perf_counter() - t
    ok = bool(sol.ok)
    out = {
        "granules": args.granules,
        "config": args.config,
        "F0": args.F0,
        "t_end": args.t_end,
        "ok": ok,
        "result": result_name(sol.stats.result),
        **m,
        "wall_time_s": wall,
    }
    if args.plot:
        from .plotting import time_history

        time_history(
            sol,
            path=args.plot,
            title=f"{args.granules} granule(s), config {args.config}, F0 = {args.F0:g} N",
        )
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(out))
    else:
        units = {
            "bandwidth_ps": "rad/s", "bandwidth_sys": "rad/s", "decay_time_ps": "s",
            "decay_time_sys": "s", "r_pid": "%", "r_ps": "%", "E_in": "J",
            "wall_time_s": "s",
        }  # fmt: skip
        for k, v in out.items():
            if isinstance(v, float):
                print(f"{k:>16s} = {v:.6g} {units.get(k, '')}".rstrip())
            else:
                print(f"{k:>16s} = {v}")
    if not ok:
        print(
            f"pidjax: the solve failed ({result_name(sol.stats.result)})", file=sys.stderr
        )
        return 3
    return 0


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def _sweep_parser(sub):
    p = sub.add_parser(
        "sweep",
        help="run a study over configs, F0, clearances and ensemble members",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--granules", type=int, default=1, help="0, 1, 2, 3, 5, 8")
    p.add_argument("--configs", type=_ints, default=[1], help="comma list, e.g. 1,2,3")
    p.add_argument(
        "--F0", type=_floats, default=[10, 50, 100, 500, 1e3, 2.5e3, 5e3, 7.5e3, 1e4],
        help="comma list of shock amplitudes [N]",
    )  # fmt: skip
    p.add_argument("--d0", type=_floats, default=None, help="comma list of clearances [m]")
    p.add_argument(
        "--dv", type=_floats, default=None, help="comma list of ceiling gaps [m]"
    )
    p.add_argument("--t-end", type=float, default=10.0, help="horizon [s]")
    p.add_argument("--fs", type=float, default=2000.0, help="sampling rate [Hz]")
    p.add_argument("--tol", type=float, default=1e-9, help="solver tolerance [-]")
    p.add_argument("--ensemble", type=int, default=1, help="members per lane")
    p.add_argument("--scale", type=float, default=1e-10, help="relative F0 perturbation")
    p.add_argument("--mode", default="map", help="map (per-device loops) or vmap")
    p.add_argument(
        "--cpu-devices", type=int, default=None,
        help="split the CPU into this many JAX devices (one loop per core)",
    )  # fmt: skip
    p.add_argument("--chunk-size", type=int, default=None, help="lanes per chunk")
    p.add_argument("--out", required=True, help="output directory (resumable)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.add_argument(
        "--coordinator", default=None,
        help="multi-host: host:port of process 0 (calls jax.distributed.initialize)",
    )  # fmt: skip
    p.add_argument("--num-processes", type=int, default=None, help="multi-host: count")
    p.add_argument("--process-id", type=int, default=None, help="multi-host: this rank")
    return p


def sweep_scenes(granules, configs, d0s, dvs):
    """The (coords, scene) list of a CLI sweep: configs x d0 x dv."""
    import pidjax

    entries = []
    for c in configs:
        for d0 in d0s or [None]:
            for dv in dvs or [None]:
                coords = {"config": c, "label": f"config {c}"}
                if d0 is not None:
                    coords["d0"] = d0
                    coords["label"] += f", d0={d0:g} m"
                if dv is not None:
                    coords["dv"] = dv
                    coords["label"] += f", dv={dv:g} m"
                entries.append((coords, pidjax.paper_scene(granules, c, d0=d0, dv=dv)))
    return entries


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
        mode=args.mode,
    )
    if ds is None:  # not process 0 of a multi-host sweep: its chunks are on disk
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
    if args.json:
        print(json.dumps(summary))
    else:
        table = ds["bandwidth_ps_mean"].to_pandas() if hasattr(ds, "to_pandas") else None
        for k, v in summary.items():
            print(f"{k:>20s} = {v}")
        if table is not None:
            print("bandwidth_ps [rad/s] (scene x F0):")
            print(table.to_string())
    return 0 if n_failed == 0 else 3


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pidjax",
        description="Particle impact dampers on a linear primary structure (SI units).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _run_parser(sub).set_defaults(func=_cmd_run)
    _sweep_parser(sub).set_defaults(func=_cmd_sweep)
    return parser


def main(argv=None) -> int:
    """Entry point of the `pidjax` command."""
    args = build_parser().parse_args(argv)
    n_cpu = getattr(args, "cpu_devices", None)
    if n_cpu:
        # Read when the CPU backend starts, i.e. at the first computation.
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n_cpu}"
    try:
        return args.func(args)
    except ValueError as e:
        print(f"pidjax: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
