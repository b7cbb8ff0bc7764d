"""What the subcommands share: the parser, option types, run options, JSON
output and the checks of outputs and options made before anything runs."""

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

from .._config import DEFAULT as RUN
from .._config import ENVELOPES, SOLVERS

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
    p.add_argument("--t0", type=float, default=RUN.t0, help="shock duration [s]")
    p.add_argument("--fs", type=float, default=RUN.fs, help="sampling rate [Hz]")
    p.add_argument("--tol", type=float, default=RUN.tol, help="solver tolerance [-]")
    p.add_argument(
        "--solver", default=RUN.solver, choices=SOLVERS,
        help="integrator",
    )  # fmt: skip
    p.add_argument(
        "--envelope", default=RUN.envelope, choices=ENVELOPES,
        help="PS envelope of the bandwidth (Eq. 7)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument(
        "--max-output-bytes", type=float, default=None, metavar="BYTES",
        help="refuse runs whose sampled output would exceed this (default: 2 GiB)",
    )  # fmt: skip


def _items(text: str, convert, kind: str) -> list:
    """A comma list of `kind`; an empty list or item is an error, not skipped."""
    items = text.split(",")
    if any(not x.strip() for x in items):
        raise argparse.ArgumentTypeError(f"empty item in {text!r} (a comma list of {kind})")
    try:
        return [convert(x) for x in items]
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid {kind} in {text!r}") from None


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


def _finite_or_none(x):
    x = float(x)
    return x if x == x and abs(x) != float("inf") else None


def _json_dumps(obj) -> str:
    """One JSON object for stdout: NaN and inf as null, so it is valid JSON."""
    return json.dumps(_finite_or_null(obj), allow_nan=False)


def _command_line(args) -> str:
    """The command as typed (`main` keeps its argv), for the dataset's history."""
    import shlex

    argv = getattr(args, "argv", None)
    return "pidjax " + (shlex.join(argv) if argv is not None else args.command)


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
