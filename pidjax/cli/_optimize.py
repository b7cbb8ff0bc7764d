"""`pidjax optimize`: container design for a smoothed measure, and its answer."""

from __future__ import annotations

import sys

from .._config import DEFAULT as RUN
from ._common import (
    EXIT_CODES,
    _finite_or_none,
    _floats,
    _Help,
    _json_dumps,
    _progress_wanted,
)


def _optimize_parser(sub):
    from .._metrics import METRIC_KEYS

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
    p.add_argument("--tol", type=float, default=RUN.tol, help="solver tolerance [-]")
    p.add_argument("--out", default=None, help="write the history here (JSON)")
    p.add_argument("--plot", default=None, help="write the history figure here (PNG)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return p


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
        from ..plotting import design_history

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
    from .._labels import units_of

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
