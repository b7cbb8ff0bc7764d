"""`pidjax plateau`: ensemble statistics per perturbation size, and where they agree."""

from __future__ import annotations

import os
import time

from ._common import (
    EXIT_CODES,
    _add_run_options,
    _Elapsed,
    _floats,
    _Help,
    _json_dumps,
)


def _plateau_parser(sub):
    from .._ensemble import PERTURBATIONS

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
