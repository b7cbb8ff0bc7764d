"""Command line: `pidjax run` (one paper scene) and `pidjax sweep` (a study).

Exit codes: 0 success; 2 bad input (one line on stderr naming the argument),
every output path and option checked before anything runs; 3 a failed run
(a solve that stopped early, failed sweep lanes, an output that could not be
written).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # float64 on CPU (see README)

from ._integrate import SOLVERS  # noqa: E402  (the package is imported already)

EXIT_CODES = """compilation cache:
  compiled programs are kept in $XDG_CACHE_HOME/pidjax/jax (~/.cache/pidjax/jax),
  so a second run of the same kind of scene starts in seconds; set
  PIDJAX_COMPILATION_CACHE to another directory, or to 0 to turn it off
  (Python >= 3.12; JAX 0.4.31 does not cache the solve, see README)

exit codes:
  0  success
  2  bad input: one line on stderr naming the argument and the value
  3  a failed run: a solve that stopped early (step limit, smallest step) or
     failed sweep lanes; the results are still printed, with ok = false; or
     an output that could not be written (a full disk), said in one line"""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `pidjax run: error: ...` and exit code 2.

    Arguments that start with a minus and a digit (`-1e-3`, `-1e-3,2e-3`,
    `-.5`) or are `-inf` / `-nan` are values, not options, so that a negative
    number reaches the option's own validation (argparse's default reads
    only `-1` and `-0.5` forms as numbers).
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\.?\d|inf\b|nan\b)", re.I)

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
            "--F0", type=_amplitudes,
            default=[10, 50, 100, 500, 1e3, 2.5e3, 5e3, 7.5e3, 1e4],
            metavar="LIST|START:STOP:COUNT",
            help="shock amplitudes [N]: a comma list (100,1e3,5e3), or COUNT amplitudes "
            "spaced evenly in log from START to STOP, both included, like numpy.geomspace "
            "(10:1e4:20)",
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
    p.add_argument(
        "--max-output-bytes", type=float, default=None, metavar="BYTES",
        help="refuse runs whose sampled output would exceed this (default: 2 GiB)",
    )  # fmt: skip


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
    from pidjax._labels import scene_title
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
                  solver=args.solver, **_max_output(args))  # fmt: skip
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
    title = scene_title(args.granules, args.config, args.F0)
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
        print(_json_dumps(out))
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


def _items(text: str, convert, kind: str) -> list:
    """A comma list of `kind`; an empty list or item is an error, not skipped."""
    items = text.split(",")
    if any(not x.strip() for x in items):
        raise argparse.ArgumentTypeError(f"empty item in {text!r} (a comma list of {kind})")
    try:
        return [convert(x) for x in items]
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid {kind} in {text!r}") from None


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
        print(_json_dumps(res))
    else:
        print(f"{args.granules} granule(s), config {args.config}, {args.t_end:g} s")
        print(pidjax.format_plateau(res))
        print(f"wall time {res['wall_time_s']:.1f} s")
    return 0 if res["failed"] == 0 else 3


def _floats(text: str) -> list[float]:
    return _items(text, float, "numbers")


def _amplitudes(text: str) -> list[float]:
    """Forces [N] from `a,b,c` or `START:STOP:COUNT` (COUNT log-spaced, ends included)."""
    if ":" not in text:
        try:
            values = _floats(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a comma list of forces [N] or START:STOP:COUNT, got {text!r}"
            ) from None
        return values
    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        lo, hi, count = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected START:STOP:COUNT (forces [N], an integer count), got {text!r}"
        ) from None
    if not (0 < lo < float("inf") and 0 < hi < float("inf")) or count < 1:
        raise argparse.ArgumentTypeError(
            f"START:STOP:COUNT needs positive finite forces and COUNT >= 1, got {text!r}"
        )
    import numpy as np

    # 12 digits: 10:1e4:4 gives 10, 100, 1000, 10000, not 999.9999999999998.
    return [float(f"{x:.12g}") for x in np.geomspace(lo, hi, count)]


def _ints(text: str) -> list[int]:
    return _items(text, int, "integers")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def _finite_or_null(x):
    """`x` with every non-finite float (NaN, inf) replaced by None (JSON null)."""
    if isinstance(x, dict):
        return {k: _finite_or_null(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite_or_null(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _json_dumps(obj) -> str:
    """One JSON object for stdout: NaN and inf as null, so it is valid JSON."""
    return json.dumps(_finite_or_null(obj), allow_nan=False)


# --------------------------------------------------------------------------
# Checks of outputs and options, made before any simulation


def _writable_dir(option: str, directory: Path) -> None:
    """ValueError naming `option` unless a file can be created in `directory`."""
    try:
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".pidjax-probe-")
    except OSError as exc:
        raise ValueError(
            f"{option}: cannot write to {str(directory)!r}: {exc.strerror}"
        ) from None
    os.close(fd)
    os.unlink(probe)


def _check_file_output(option: str, path, suffixes=None) -> None:
    """ValueError naming `option` unless `path` can be written as a file."""
    if path is None:
        return
    if not str(path).strip():
        raise ValueError(f"{option} must be a file path, got {path!r}")
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option}: {path!r} is a directory, not a file path")
    if suffixes is not None and p.suffix.lower().lstrip(".") not in suffixes:
        raise ValueError(
            f"{option} must end in one of {', '.join('.' + x for x in sorted(suffixes))}, "
            f"got {path!r}"
        )
    parent = p.parent
    if not parent.is_dir():
        raise ValueError(
            f"{option}: the directory {str(parent)!r} of {path!r} does not exist"
        )
    _writable_dir(option, parent)


def _check_dir_output(option: str, path) -> None:
    """ValueError naming `option` unless `path` is (or can be made) a writable
    directory; it is created here."""
    if not str(path).strip():
        raise ValueError(f"{option} must be a directory path, got {path!r}")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option}: {path!r} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(
            f"{option}: cannot create the directory {path!r}: {exc.strerror}"
        ) from None
    _writable_dir(option, p)


def _figure_formats() -> set:
    from matplotlib.figure import Figure

    return set(Figure().canvas.get_supported_filetypes())


def _check_positive(option: str, value) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ValueError(f"{option} must be a finite positive number, got {value}")


def _check_distinct(option: str, values) -> None:
    if values is not None and len(set(values)) != len(values):
        repeated = sorted({v for v in values if values.count(v) > 1})
        raise ValueError(f"{option} holds repeated values {repeated}: {values}")


def _max_output(args) -> dict:
    """`max_output_bytes=` where `--max-output-bytes` was given."""
    return (
        {} if args.max_output_bytes is None else {"max_output_bytes": args.max_output_bytes}
    )


def _preflight(args) -> None:
    """Every output path and option of the command checked before anything
    runs: a bad one is a ValueError naming the option (exit 2)."""
    cmd = args.command
    if cmd in ("run", "sweep"):
        _check_positive("--max-output-bytes", args.max_output_bytes)
    if cmd == "run":
        _check_file_output("--plot", args.plot, _figure_formats())
        _check_file_output("--animate", args.animate, {"gif", "html"})
        if args.frames < 1:
            raise ValueError(f"--frames must be at least 1, got {args.frames}")
        _check_positive("--fps", args.fps)
        span = args.animate_span
        if span is not None and (
            len(span) != 2 or not all(map(math.isfinite, span)) or span[0] >= span[1]
        ):
            raise ValueError(
                f"--animate-span takes START,STOP [s], START < STOP, got {span}"
            )
    elif cmd == "sweep":
        for option, values in (
            ("--configs", args.configs), ("--F0", args.F0), ("--d0", args.d0),
            ("--dv", args.dv),
        ):  # fmt: skip
            _check_distinct(option, values)
        _check_dir_output("--out", args.out)
    elif cmd == "optimize":
        if not (math.isfinite(args.lr) and args.lr > 0):
            raise ValueError(f"--lr must be a finite positive learning rate, got {args.lr}")
        _check_file_output("--out", args.out)
        _check_file_output("--plot", args.plot, _figure_formats())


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


def sweep_scenes(granules, configs, d0s, dvs):
    """The (coords, scene) list of a CLI sweep: configs x d0 x dv.

    The coords are the ones given (`config`, `d0`, `dv`); `pidjax.sweep` adds
    the label and the scene's physical constants, as for any other caller.
    """
    import pidjax

    entries = []
    for c in configs:
        for d0 in d0s or [None]:
            for dv in dvs or [None]:
                coords = {"config": c} if granules > 0 else {}  # no PID: no topology
                if d0 is not None:
                    coords["d0"] = d0
                if dv is not None:
                    coords["dv"] = dv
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
        from .plotting import time_bandwidth_figure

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


def _command_line(args) -> str:
    """The command as typed (`main` keeps its argv), for the dataset's history."""
    import shlex

    argv = getattr(args, "argv", None)
    return "pidjax " + (shlex.join(argv) if argv is not None else args.command)


def _sweep_title(ds) -> str:
    """A study's figure title in words: "1 granule, Configs 1, 2, 3, 10 s, 3 members"."""
    from ._labels import scene_title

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

    from ._labels import unit_text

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
    p.add_argument(
        "--verify", type=int, default=8, metavar="PAIRS",
        help="antithetic pairs re-measuring J and its gradient at the final design "
        "(fresh perturbations, 2 x PAIRS runs; 0: skip)",
    )  # fmt: skip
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
        spread=args.spread, select_last=args.select_last, verify=args.verify,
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
        **_design_answer(hist),
    }
    if args.plot:
        from .plotting import design_history

        design_history(hist, path=args.plot)
        out["plot"] = args.plot
    if args.json:
        print(_json_dumps(out))
    else:
        print(_answer_text(out))
        for k, v in out.items():
            print(f"{k:>16s} = {v}")
    if out["failed"]:
        print(f"pidjax: {out['failed']} simulations failed (left out)", file=sys.stderr)
        return 3
    return 0


def _design_answer(hist) -> dict:
    """The answer of an optimisation, JSON-ready: the design [m], J re-measured
    there with its standard error, the gradient there and the convergence
    verdict (`DesignHistory.convergence`), and where the run started."""
    from ._labels import units_of

    conv = hist.convergence()
    ans = hist.answer or {}

    def per_param(values):
        return {p: _finite_or_none(v) for p, v in zip(hist.params, values)}

    return {
        "design": per_param(hist.final),
        "design_units": "m",
        "objective_units": units_of(hist.objective),
        "value": _finite_or_none(ans["value"]) if ans else None,
        "value_se": _finite_or_none(ans["value_se"]) if ans else None,
        "value_runs": int(ans["simulations"]) if ans else 0,
        "grad": per_param(conv["grad"]),
        "grad_se": per_param(conv["grad_se"]),
        "grad_z": per_param(conv["grad_z"]),
        "grad_from": conv["grad_from"],
        "design_change": per_param(conv["design_change"]),
        "at_wall": dict(zip(hist.params, conv["at_wall"])),
        "last_steps": conv["last_steps"],
        "converged": conv["converged"],
        "verdict": conv["verdict"],
        "start_from": hist.settings.get("start_from", "given"),
        "last_value_design": per_param(hist.design[-1]),
        "sigma": hist.settings["sigma"],
    }


def _answer_text(out: dict) -> str:
    """The printed summary of `_design_answer`'s fields (the same numbers)."""
    unit = out["objective_units"]
    unit = "" if unit in ("", "1") else f" {unit}"
    design = ", ".join(f"{p} = {1e3 * v:.4g} mm" for p, v in out["design"].items())
    start = ", ".join(
        f"{p} = {1e3 * v:.4g} mm" for p, v in zip(out["params"], out["start"])
    )
    origin = "the paper's design" if out["start_from"] == "paper" else "--start"
    lines = [f"answer: {design} (started at {start}, {origin})"]
    name = f"smoothed {out['objective']} (sigma {100 * out['sigma']:g} %)"
    if out["value"] is not None:
        se = "nan" if out["value_se"] is None else f"{out['value_se']:.3g}"
        lines.append(f"  {name} there: {out['value']:.4g} +- {se}{unit} "
                     f"({out['value_runs']} fresh runs)")  # fmt: skip
    else:
        lines.append(f"  {name}: not re-measured at the answer (--verify 0); "
                     f"last step {out['last_value']:.4g}{unit} at the design before "
                     "the last update")  # fmt: skip
    where = (
        "there"
        if out["grad_from"] == "answer"
        else f"over the last {out['last_steps']} steps"
    )
    for p in out["params"]:
        g, se, z = out["grad"][p], out["grad_se"][p], out["grad_z"][p]
        lines.append(
            f"  dJ/dln({p}) {where}: "
            + ("nan" if g is None else f"{g:.3g}") + " +- "
            + ("nan" if se is None else f"{se:.3g}") + f"{unit}"
            + ("" if z is None else f" (z = {z:+.2f})")
        )  # fmt: skip
    change = ", ".join(f"{p} {100 * c:.1f} %" for p, c in out["design_change"].items())
    lines.append(f"  design change over the last {out['last_steps']} steps: {change}")
    lines.append(f"verdict: {out['verdict']}")
    return "\n".join(lines)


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
    from ._cache import enable_compilation_cache

    enable_compilation_cache()
    args.argv = list(sys.argv[1:] if argv is None else argv)
    n_cpu = getattr(args, "cpu_devices", None)
    if n_cpu:
        # Read when the CPU backend starts, i.e. at the first computation.
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n_cpu}"
    try:
        _preflight(args)
        return args.func(args)
    except ValueError as e:
        print(f"pidjax: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        print(f"pidjax: the run failed: {' '.join(str(e).split())}", file=sys.stderr)
        return 3
    except OSError as e:  # an output that could not be written (a full disk)
        print(f"pidjax: the run failed: {' '.join(str(e).split())}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
