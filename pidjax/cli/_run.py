"""`pidjax run`: one paper scene, an ensemble (mean ± SE) or one trajectory."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from .._config import RunConfig
from ._common import (
    EXIT_CODES,
    _add_run_options,
    _Elapsed,
    _floats,
    _Help,
    _json_dumps,
    _max_output,
    _progress_wanted,
)


def _run_parser(sub):
    from .._ensemble import PERTURBATIONS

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

    scene = pidjax.paper_scene(args.granules, args.config, d0=args.d0, dv=args.dv)
    _check_run_options(args)
    config = RunConfig(t0=args.t0, fs=args.fs, tol=args.tol, solver=args.solver,
                       envelope=args.envelope, **_max_output(args))  # fmt: skip
    t = time.perf_counter()
    sol, single, ens = _solve(args, scene, config)
    out, ok = _summary(args, sol, single, ens)
    out["wall_time_s"] = time.perf_counter() - t
    _write_figures(args, sol, ens, out)
    if args.json:
        print(_json_dumps(out))
    else:
        _print_run(out, ens)
    if not ok:
        why = out["result"]
        print(f"pidjax: the solve failed ({why})", file=sys.stderr)
        return 3
    return 0


def _check_run_options(args) -> None:
    """The animation and ensemble options (ValueError naming the bad one)."""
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


def _solve(args, scene, config):
    """One trajectory (`--single`: the Solution and its measures) or the
    ensemble (`metrics_ensemble`, with member 0's Solution)."""
    import pidjax

    if args.single:
        with _Elapsed(f"pidjax: compiling and solving {args.t_end:g} s ..."):
            sol = pidjax.simulate(scene, F0=args.F0, throw=False, t_end=args.t_end,
                                  config=config)  # fmt: skip
            single = pidjax.metrics(sol, envelope=config.envelope)
            return sol, {k: float(v) for k, v in single.items()}, None
    # One simulate call per member: one compilation (run_lanes compiles
    # once per device, slower to start for a few dozen members), and the
    # figure shows member 0's own trajectory.
    with _Elapsed(f"pidjax: compiling and solving {args.members} members ..."):
        ens = pidjax.metrics_ensemble(
            scene, F0=args.F0, n=args.members, scale=args.scale,
            perturb=args.perturb, seed=args.seed, envelope=config.envelope,
            batch="loop", return_first=True, t_end=args.t_end, config=config,
        )  # fmt: skip
    return ens["first"], None, ens


def _summary(args, sol, single, ens):
    """The printed / JSON record of a run, and whether it succeeded."""
    from .._ensemble import CHAOTIC_KEYS
    from .._metrics import METRIC_KEYS
    from .._results import result_name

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
        return out, ok
    ok = ens["failed"] == 0
    out["ok"] = ok
    codes = [int(c) for c in ens["result"] if c != 0]
    # The most frequent failure names the run (all members: one code).
    out["result"] = "successful" if ok else result_name(max(set(codes), key=codes.count))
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
    return out, ok


def _write_figures(args, sol, ens, out) -> None:
    """`--plot` and `--animate` of member 0 (or the one trajectory)."""
    from .._labels import scene_title

    F0_0 = args.F0 if ens is None else float(sol.F0)
    title = scene_title(args.granules, args.config, args.F0)
    if ens is not None:
        title += f"\nensemble member 0 of {ens['n_members']} (F0 = {F0_0:.6g} N)"
    else:
        title += " (one trajectory: one sample)"
    if args.plot:
        from ..plotting import time_history

        time_history(sol, path=args.plot, title=title)
        out["plot"] = args.plot
    if args.animate:
        from tqdm import tqdm

        from ..plotting import animate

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


def _print_run(out, ens) -> None:
    """The text report of `pidjax run` (mean ± SE per chaotic measure)."""
    from .._ensemble import CHAOTIC_KEYS, UNITS
    from .._metrics import METRIC_KEYS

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
