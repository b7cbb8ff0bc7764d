"""Command line: `pidjax run` (one paper scene), `pidjax sweep` (a study),
`pidjax plateau` (ensemble statistics per perturbation size) and `pidjax
optimize` (container design).

One module per subcommand (`_run`, `_sweep`, `_plateau`, `_optimize`: its
parser and its command), what they share in `_common`; `main` here.

Exit codes: 0 success; 2 bad input (one line on stderr naming the argument),
every output path and option checked before anything runs; 3 a failed run
(a solve that stopped early, failed sweep lanes, an output that could not be
written).
"""

from __future__ import annotations

import argparse
import os
import sys

import jax

jax.config.update("jax_enable_x64", True)  # float64 on CPU (see README)

# The subcommands (E402: after the float64 switch).
from .._paper import sweep_scenes as sweep_scenes  # noqa: E402
from ._common import EXIT_CODES as EXIT_CODES  # noqa: E402
from ._common import _amplitudes as _amplitudes  # noqa: E402
from ._common import _Help, _Parser, _preflight  # noqa: E402
from ._optimize import _cmd_optimize, _optimize_parser  # noqa: E402
from ._plateau import _cmd_plateau, _plateau_parser  # noqa: E402
from ._run import RUN_MEMBERS as RUN_MEMBERS  # noqa: E402
from ._run import SINGLE_NOTE as SINGLE_NOTE  # noqa: E402
from ._run import _cmd_run, _run_parser  # noqa: E402
from ._sweep import _cmd_sweep, _sweep_parser  # noqa: E402
from ._sweep import sweep_table as sweep_table  # noqa: E402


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
    from .._cache import enable_compilation_cache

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
