"""Command line: `pidjax run` (one paper scene) and `pidjax sweep` (a study).

Exit codes: 0 success; 2 bad input (one line on stderr naming the argument);
3 a failed run (a solve that stopped early, failed sweep lanes).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # float64 on CPU (see README)

from ._integrate import SOLVERS  # noqa: E402  (the package is imported already)

EXIT_CODES = """exit codes:
  0  success
  2  bad input: one line on stderr naming the argument and the value
  3  a failed run: a solve that stopped early (step limit, smallest step) or
     failed sweep lanes; the results are still printed, with ok = false"""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `pidjax run: error: ...` and exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Help(argparse.RawDescriptionHelpFormatter):
    """Defaults shown after every option that has one; epilog kept as written."""

    def _get_help_string(self, action):
        text, default = action.help or "", action.default
        if default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        if isinstance(default, list):
            default = ",".join(f"{x:g}" for x in default)
        return f"{text} (default: {default})"


def _progress_wanted() -> bool:
    return sys.stderr.isatty()


class _Elapsed:
    """A `what ... 12 s` line on stderr while a step runs (on a terminal only)."""

    def __init__(self, what: str):
        self.what, self.enabled = what, _progress_wanted()
        self._stop = threading.Event()

    def _tick(self):
        t = time.perf_counter()
        while not self._stop.wait(0.5):
            sys.stderr.write(f"\r{self.what} {time.perf_counter() - t:.0f} s")
            sys.stderr.flush()

    def __enter__(self):
        if self.enabled:
            self._thread = threading.Thread(target=self._tick, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self._stop.set()
            self._thread.join()
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()


def _add_run_options(p, *, many: bool) -> None:
    """Options shared by `run` and `sweep`; `many`: comma lists (sweep) for scenes."""
    p.add_argument(
        "--granules", type=int, default=1,
        help="granule count: 0 (PID-less PS), 1, 2 (1D), 3, 5, 8 (2D stacks)",
    )  # fmt: skip
    if many:
        p.add_argument(
            "--configs", type=_ints, default=[1],
            help="comma list of initial topologies: 1-3 (1 granule), 1-6 (2), 1 (stacks)",
        )  # fmt: skip
        p.add_argument(
            "--F0", type=_floats, default=[10, 50, 100, 500, 1e3, 2.5e3, 5e3, 7.5e3, 1e4],
            help="comma list of shock amplitudes [N]",
        )  # fmt: skip
        p.add_argument(
            "--d0",
            type=_floats,
            default=None,
            help="comma list of clearances [m] (default: the paper's)",
        )
        p.add_argument(
            "--dv",
            type=_floats,
            default=None,
            help="comma list of ceiling gaps [m], 2D (default: the paper's)",
        )
    else:
        p.add_argument(
            "--config", type=int, default=1,
            help="initial topology: 1-3 (1 granule), 1-6 (2 granules), 1 (stacks)",
        )  # fmt: skip
        p.add_argument("--F0", type=float, default=5e3, help="shock amplitude [N]")
        p.add_argument(
            "--d0", type=float, default=None, help="clearance [m] (default: the paper's)"
        )
        p.add_argument(
            "--dv",
            type=float,
            default=None,
            help="ceiling gap [m], 2D (default: the paper's)",
        )
    p.add_argument("--t-end", type=float, default=10.0, help="horizon [s]")
    p.add_argument("--t0", type=float, default=1e-3, help="shock duration [s]")
    p.add_argument("--fs", type=float, default=2000.0, help="sampling rate [Hz]")
    p.add_argument("--tol", type=float, default=1e-9, help="solver tolerance [-]")
    p.add_argument(
        "--solver", default="lawson5", choices=SOLVERS,
        help="integrator",
    )  # fmt: skip
    p.add_argument(
        "--envelope", default="energy", choices=("energy", "hilbert"),
        help="PS envelope of the bandwidth (Eq. 7)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _run_parser(sub):
    from ._ensemble import PERTURBATIONS

    p = sub.add_parser(
        "run",
        help="simulate one paper scene (an ensemble) and print its measures",
        description="Simulate one paper scene under a half-sine shock and print its\n"
        "measures (SI units). The 2D stacks, and one granule at some amplitudes,\n"
        "are chaotic: by default an ensemble of runs with a perturbed input is\n"
        "solved and each measure printed as mean ± standard error (n members);\n"
        "--single prints one trajectory (one sample).",
        epilog=EXIT_CODES,
        formatter_class=_Help,
    )
    _add_run_options(p, many=False)
    p.add_argument(
        "--single", action="store_true",
        help="one trajectory at the nominal input instead of an ensemble",
    )  # fmt: skip
    p.add_argument("--members", type=int, default=RUN_MEMBERS, help="ensemble members [-]")
    p.add_argument(
        "--perturb", default="F0", choices=PERTURBATIONS,
        help="the perturbed input of the ensemble",
    )  # fmt: skip
    p.add_argument(
        "--scale", type=float, default=None,
        help="perturbation size: relative [-] (F0, parameters) or [m] (positions) "
        "(default: 1e-4 relative, 1e-6 m)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the perturbations")
    p.add_argument(
        "--plot", default=None,
        help="write the three-panel figure of ensemble member 0 here (PNG, PDF)",
    )  # fmt: skip
    p.add_argument(
        "--animate", default=None, metavar="PATH",
        help="write an animation of the granules in the moving container (.gif or .html)",
    )  # fmt: skip
    p.add_argument("--frames", type=int, default=150, help="most animation frames [-]")
    p.add_argument(
        "--animate-span", type=_floats, default=None, metavar="START,STOP",
        help="animated window [s] (default: the whole record)",
    )  # fmt: skip
    p.add_argument("--fps", type=float, default=15.0, help="animation frame rate [1/s]")
    return p


# Ensemble members of `pidjax run` (docs/measures.md: README's first command
# stays under a minute on a 2-core CPU, and the SE of the 3-granule bandwidth
# is a few per cent of its mean).
RUN_MEMBERS = 24
SINGLE_NOTE = "one trajectory: one sample of a chaotic system (drop --single for mean ± SE)"


def _fmt_number(k, v, unit):
    return f"{k:>16s} = {v:.6g} {unit}".rstrip()


def _cmd_run(args) -> int:
    import pidjax
    from pidjax._ensemble import CHAOTIC_KEYS, UNITS
    from pidjax._integrate import result_name
    from pidjax._metrics import METRIC_KEYS

    scene = pidjax.paper_scene(args.granules, args.config, d0=args.d0, dv=args.dv)
    if args.animate is not None:
        if Path(args.animate).suffix.lower() not in (".gif", ".html"):
            raise ValueError(f"--animate must end in .gif or .html, got {args.animate!r}")
        if args.frames < 1:
            raise ValueError(f"--frames must be at least 1, got {args.frames}")
        if args.animate_span is not None and len(args.animate_span) != 2:
            raise ValueError(
                f"--animate-span takes START,STOP [s], got {args.animate_span}"
            )
    if not args.single and args.members < 2:
        raise ValueError(f"--members must be at least 2, got {args.members}")
    run_kw = dict(t_end=args.t_end, t0=args.t0, fs=args.fs, tol=args.tol,
                  solver=args.solver)  # fmt: skip
    t = time.perf_counter()
    ens = None
    F0_0 = args.F0
    if args.single:
        with _Elapsed(f"pidjax: compiling and solving {args.t_end:g} s ..."):
            sol = pidjax.simulate(scene, F0=args.F0, throw=False, **run_kw)
            single = pidjax.metrics(sol, envelope=args.envelope)
            single = {k: float(v) for k, v in single.items()}
    else:
        # One simulate call per member: one compilation (run_lanes compiles
        # once per device, slower to start for a few dozen members), and the
        # figure shows member 0's own trajectory.
        with _Elapsed(f"pidjax: compiling and solving {args.members} members ..."):
            ens = pidjax.metrics_ensemble(
                scene, F0=args.F0, n=args.members, scale=args.scale,
                perturb=args.perturb, seed=args.seed, envelope=args.envelope,
                batch="loop", return_first=True, **run_kw,
            )  # fmt: skip
        sol = ens["first"]
        F0_0 = float(sol.F0)
    wall = time.perf_counter() - t
    out = {
        "granules": args.granules,
        "config": args.config,
        "F0": args.F0,
        "t_end": args.t_end,
    }
    if ens is None:
        ok = bool(sol.ok)
        out.update(ok=ok, result=result_name(sol.stats.result), **single)
        out["n_members"] = 1
        for k in CHAOTIC_KEYS:
            out[f"{k}_se"] = out[f"{k}_std"] = None
        out["note"] = SINGLE_NOTE
    else:
        ok = ens["failed"] == 0
        out["ok"] = ok
        codes = [int(c) for c in ens["result"] if c != 0]
        # The most frequent failure names the run (all members: one code).
        out["result"] = (
            "successful" if ok else result_name(max(set(codes), key=codes.count))
        )
        for k in METRIC_KEYS:
            out[k] = ens[k]["mean"]
        out["energy_residual"] = ens["energy_residual"]["max"]
        for k in CHAOTIC_KEYS:
            out[f"{k}_se"] = ens[k]["se"]
            out[f"{k}_std"] = ens[k]["std"]
        out["n_members"] = ens["n_members"]
        out["failed_members"] = ens["failed"]
        out["perturb"] = ens["perturb"]
        out["scale"] = ens["scale"]
    out["wall_time_s"] = wall
    title = f"{args.granules} granule(s), config {args.config}, F0 = {args.F0:g} N"
    if ens is not None:
        title += f"\nensemble member 0 of {ens['n_members']} (F0 = {F0_0:.6g} N)"
    else:
        title += " (one trajectory: one sample)"
    if args.plot:
        from .plotting import time_history

        time_history(sol, path=args.plot, title=title)
        out["plot"] = args.plot
    if args.animate:
        from tqdm import tqdm

        from .plotting import animate

        with tqdm(total=args.frames, desc="frames", disable=not _progress_wanted(),
                  leave=False) as bar:  # fmt: skip

            def progress(k, n):
                bar.total = n
                bar.update(1)

            animate(
                sol, args.animate, t_span=args.animate_span, max_frames=args.frames,
                fps=args.fps, progress=progress, title=title,
            )  # fmt: skip
        out["animation"] = args.animate
    if args.json:
        print(json.dumps(out))
    else:
        units = {**UNITS, "F0": "N", "t_end": "s", "wall_time_s": "s"}
        if ens is not None:
            unit = "m" if ens["perturb"] == "positions" else "relative"
            print(
                f"ensemble: {ens['n_members']} members, {ens['perturb']} perturbed by "
                f"{ens['scale']:g} ({unit}, normal); mean ± standard error"
            )
        else:
            print(f"note: {SINGLE_NOTE}")
        skip = {f"{k}_{s}" for k in CHAOTIC_KEYS for s in ("se", "std")}
        for k, v in out.items():
            if k in skip or k == "note":
                continue
            if ens is not None and k in CHAOTIC_KEYS:
                e = ens[k]
                print(
                    f"{k:>16s} = {e['mean']:.4g} ± {e['se']:.2g} {units[k]} "
                    f"({e['n']} members; std {e['std']:.2g})"
                )
            elif ens is not None and k == "energy_residual":
                print(_fmt_number(k, v, "- (largest over members)"))
            elif isinstance(v, float) and not isinstance(v, bool):
                unit = units.get(k, "-")
                if ens is not None and k in METRIC_KEYS:
                    unit += " (mean)"
                print(_fmt_number(k, v, unit))
            else:
                print(f"{k:>16s} = {v}")
    if not ok:
        why = out["result"]
        print(f"pidjax: the solve failed ({why})", file=sys.stderr)
        return 3
    return 0


def _plateau_parser(sub):
    from ._ensemble import PERTURBATIONS

    p = sub.add_parser(
        "plateau",
        help="ensemble statistics per perturbation size, and where they agree",
        description="Run an ensemble of one paper scene at each perturbation size and\n"
        "print mean, standard error and std of every chaotic measure per size, and\n"
        "the plateau: the sizes over which the means agree within their SEs.",
        epilog=EXIT_CODES,
        formatter_class=_Help,
    )
    _add_run_options(p, many=False)
    p.add_argument(
        "--perturb", default="F0", choices=PERTURBATIONS, help="the perturbed input"
    )
    p.add_argument(
        "--scales", type=_floats, default=None,
        help="comma list of sizes, increasing: relative [-] (F0, parameters) or [m] "
        "(positions) (default: 1e-10,1e-8,1e-6,1e-4,1e-3,1e-2; positions "
        "1e-12 ... 1e-5 m)",
    )  # fmt: skip
    p.add_argument("--members", type=int, default=16, help="members per size [-]")
    p.add_argument("--seed", type=int, default=0, help="seed of the first size's draws")
    p.add_argument(
        "--z", type=float, default=3.0, help="agreement threshold in combined SEs [-]"
    )
    p.add_argument(
        "--cpu-devices", type=int, default=os.cpu_count(),
        help="split the CPU into this many JAX devices (members run side by side)",
    )  # fmt: skip
    return p


def _cmd_plateau(args) -> int:
    import pidjax

    scene = pidjax.paper_scene(args.granules, args.config, d0=args.d0, dv=args.dv)
    t = time.perf_counter()
    with _Elapsed("pidjax: compiling and solving the ensembles ..."):
        res = pidjax.plateau(
            scene, F0=args.F0, scales=args.scales, n=args.members,
            perturb=args.perturb, seed=args.seed, z=args.z, t_end=args.t_end,
            t0=args.t0, fs=args.fs, tol=args.tol, solver=args.solver,
            envelope=args.envelope,
        )  # fmt: skip
    res["wall_time_s"] = time.perf_counter() - t
    res["granules"], res["config"] = args.granules, args.config
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{args.granules} granule(s), config {args.config}, {args.t_end:g} s")
        print(pidjax.format_plateau(res))
        print(f"wall time {res['wall_time_s']:.1f} s")
    return 0 if res["failed"] == 0 else 3


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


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
        "--scale", type=float, default=1e-10, help="relative F0 perturbation of members [-]"
    )
    p.add_argument(
        "--mode", default="map", choices=("map", "vmap"),
        help="map: one loop per device; vmap: lanes batched in one solve",
    )  # fmt: skip
    p.add_argument(
        "--cpu-devices", type=int, default=None,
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
        t0=args.t0,
        solver=args.solver,
        envelope=args.envelope,
        mode=args.mode,
        progress=_progress_wanted(),
    )
    if ds is None:  # not process 0 of a multi-host sweep: its chunks are on disk
        if args.json:
            print(json.dumps({"out": str(args.out), "process": jax.process_index()}))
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


def _optimize_parser(sub):
    from ._metrics import METRIC_KEYS

    p = sub.add_parser(
        "optimize",
        help="optimize the container (d0, dv) for a smoothed measure (optax Adam)",
        description="Maximize (or minimize) a measure smoothed over designs scattered\n"
        "by --sigma (relative), with antithetic score gradients and Adam on box-mapped\n"
        "parameters; prints the final design and writes the history (JSON).",
        epilog=EXIT_CODES,
        formatter_class=_Help,
    )
    p.add_argument("--granules", type=int, default=3, help="granule count: 1, 2, 3, 5, 8")
    p.add_argument("--config", type=int, default=1, help="initial topology")
    measures = [k for k in METRIC_KEYS if k not in ("steps", "rejected_steps", "impacts")]
    p.add_argument("--objective", default="r_pid", choices=measures, help="the measure")
    p.add_argument("--minimize", action="store_true", help="minimize instead of maximize")
    p.add_argument(
        "--params", default="d0",
        help="comma list of design parameters: d0, dv (dv for 3, 5, 8 granules)",
    )  # fmt: skip
    p.add_argument("--F0", type=float, default=5e3, help="shock amplitude [N]")
    p.add_argument("--steps", type=int, default=20, help="optimizer steps [-]")
    p.add_argument("--pairs", type=int, default=4, help="antithetic pairs per step [-]")
    p.add_argument(
        "--chains", type=int, default=1,
        help="independent chains from the start; the best by its last steps' values",
    )  # fmt: skip
    p.add_argument(
        "--spread", type=float, default=0.0,
        help="chains start at the start scaled by exp(-spread ... +spread) [-]",
    )  # fmt: skip
    p.add_argument(
        "--select-last", type=int, default=None,
        help="steps whose values score a chain (default steps // 3)",
    )  # fmt: skip
    p.add_argument("--sigma", type=float, default=0.05, help="relative design scatter [-]")
    p.add_argument(
        "--lr", type=float, default=0.1, help="Adam learning rate on log(design) [-]"
    )
    p.add_argument(
        "--start", type=_floats, default=None,
        help="comma list: initial design [m] (default: the paper's)",
    )  # fmt: skip
    p.add_argument(
        "--bounds", type=_floats, default=None, metavar="LO,HI[,LO,HI]",
        help="box per parameter [m] (default: paper value / 8 to x 4)",
    )  # fmt: skip
    p.add_argument(
        "--dv", type=float, default=None,
        help="fixed ceiling gap [m] when dv is not optimized (default: the paper's)",
    )  # fmt: skip
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the perturbations (default: 0)"
    )
    p.add_argument("--t-end", type=float, default=10.0, help="horizon [s]")
    p.add_argument("--tol", type=float, default=1e-9, help="solver tolerance [-]")
    p.add_argument("--out", default=None, help="write the history here (JSON)")
    p.add_argument("--plot", default=None, help="write the history figure here (PNG)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return p


def _finite_or_none(x):
    x = float(x)
    return x if x == x and abs(x) != float("inf") else None


def _cmd_optimize(args) -> int:
    import optax

    import pidjax

    params = [x.strip() for x in args.params.split(",") if x.strip()]
    bounds = args.bounds
    if bounds is not None:
        if len(bounds) != 2 * len(params):
            raise ValueError(f"bounds: need LO,HI per parameter, got {args.bounds}")
        bounds = [bounds[2 * k : 2 * k + 2] for k in range(len(params))]
    fixed = {"dv": args.dv} if args.dv is not None else None
    hist = pidjax.optimize_container(
        (args.granules, args.config), objective=args.objective, params=params,
        F0=args.F0, optimizer=optax.adam(args.lr), steps=args.steps,
        maximize=not args.minimize, start=args.start, bounds=bounds, fixed=fixed,
        sigma=args.sigma, pairs=args.pairs, seed=args.seed, chains=args.chains,
        spread=args.spread, select_last=args.select_last,
        progress=_progress_wanted(), out=args.out, t_end=args.t_end, tol=args.tol,
    )  # fmt: skip
    out = {
        "objective": hist.objective,
        "maximize": hist.maximize,
        "params": list(hist.params),
        "start": hist.settings["start"],
        "final": hist.final.tolist(),
        "last_value": float(hist.value[-1]),
        "last_value_se": _finite_or_none(hist.value_se[-1]),
        "simulations": int(hist.simulations[-1]),
        "failed": int(hist.failed[-1]),
        "chains": hist.settings["chains"],
        "selected": hist.selected,
        "chain_scores": None
        if hist.chains is None
        else [_finite_or_none(c["score"]) for c in hist.chains],
        "wall_time_s": hist.wall_time_s,
        "history": args.out,
    }
    if args.plot:
        from .plotting import design_history

        design_history(hist, path=args.plot)
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>16s} = {v}")
    if out["failed"]:
        print(f"pidjax: {out['failed']} simulations failed (left out)", file=sys.stderr)
        return 3
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pidjax",
        description="Particle impact dampers on a linear primary structure (SI units).\n"
        "Each subcommand's --help lists its options with units and defaults.",
        epilog=EXIT_CODES,
        formatter_class=_Help,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _run_parser(sub).set_defaults(func=_cmd_run)
    _sweep_parser(sub).set_defaults(func=_cmd_sweep)
    _plateau_parser(sub).set_defaults(func=_cmd_plateau)
    _optimize_parser(sub).set_defaults(func=_cmd_optimize)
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
        print(f"pidjax: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        print(f"pidjax: the run failed: {' '.join(str(e).split())}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
