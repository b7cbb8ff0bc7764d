"""The speed goals, timed round by round: the paper's scheme against pidjax.

`work_precision.py` times each setting in a block of its own, minutes apart
from the paper's scheme; this machine's speed drifts by up to 1.7x over such
spans (shared cores), so one run's goal ratio carries some +-30 %. Here each
round runs the paper's scheme (RK4, dt1 = 2e-5 s, dt2 = 3e-8 s, numba) and
then every pidjax setting of the case once, so the drift hits all alike. Per
setting it prints the median wall time, the energy residual (pidjax counts as
matched only where it is <= the paper's), the ratio of the medians and the
range of the per-round ratios.

The pidjax settings: for 1 granule the matched ones of a work-precision run
(`docs/work_precision.md`: the fastest at the paper's residual); for 3
granules lawson85 at the largest tolerance whose residual stayed below the
paper's over 8 shock amplitudes (`benchmarks/bench_ensemble.py`), and lawson8 and
lawson5 beside it; and the default, lawson5 at tol 1e-9.

    python benchmarks/bench_goal.py              # 7 rounds, ~3 min
    python benchmarks/bench_goal.py --smoke      # 1 round, short horizons (tests)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import work_precision as W  # noqa: E402  (cases, runs and measures)
from _baselines import paper_rk4  # noqa: E402

SETTINGS = {
    "g1c1_5k": [("lawson8", 1e-9), ("lawson5", 3e-10), ("lawson5", 1e-9)],
    "g1c2_5k": [("lawson8", 1e-9), ("dopri8", 1e-9), ("lawson5", 1e-9)],
    # lawson85 tol 1.5e-10: the largest tolerance whose residual stayed below
    # the paper's (5.2e-11) over 8 shock amplitudes 4.8-5.2 kN (max 3.6e-11).
    "g3_5k": [
        ("lawson85", 1.5e-10),
        ("lawson8", 2e-10),
        ("lawson8", 3e-10),
        ("lawson5", 3e-11),
        ("lawson5", 1e-9),
    ],
}


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def run_case(case, settings, rounds):
    """Rows (label, median s, residual, ratio of medians, lowest and highest
    per-round ratio) for the paper's scheme and each pidjax setting."""
    prob, ts = case.problem(), W._ts(case.t_end)
    paper = lambda: paper_rk4(prob, ts)  # noqa: E731
    runs = {"paper": paper}
    for solver, tol in settings:
        runs[f"{solver} tol={tol:g}"] = lambda s=solver, t=tol: W._pidjax_run(case, s, t)
    residual = {"paper": W._baseline_measures(prob, paper())["residual"]}
    for label, fn in runs.items():
        if label != "paper":
            sol = fn()  # compiles
            residual[label] = W._pidjax_measures(sol)["residual"]
    times = {label: [] for label in runs}
    for _ in range(rounds):
        for label, fn in runs.items():
            times[label].append(_timed(fn)[1])
    med = {label: statistics.median(t) for label, t in times.items()}
    rows = []
    for label in runs:
        per_round = [p / q for p, q in zip(times["paper"], times[label])]
        rows.append(
            (label, med[label], residual[label], med["paper"] / med[label],
             min(per_round), max(per_round))
        )  # fmt: skip
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7, help="timed rounds (default 7)")
    ap.add_argument("--smoke", action="store_true", help="1 round, 0.05 s horizons")
    ap.add_argument("--cases", default=",".join(SETTINGS), help="comma-separated keys")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", category=RuntimeWarning, module="scipy")
    rounds = 1 if args.smoke else args.rounds
    cases = {c.key: c for c in W.FULL_CASES}
    print(f"{rounds} rounds; ratio = paper's scheme / pidjax, medians (per-round range)")
    for key in args.cases.split(","):
        settings = SETTINGS[key]
        case = replace(cases[key], t_end=0.05) if args.smoke else cases[key]
        rows = run_case(case, settings, rounds)
        paper_res = rows[0][2]
        print(f"{case.label}{' (smoke: 0.05 s)' if args.smoke else ''}:")
        for label, t, res, ratio, lo, hi in rows:
            if label == "paper":
                print(f"  paper's scheme      {t:.4f} s  residual {res:.2e}")
                continue
            matched = "matched" if res <= paper_res else "not matched"
            print(f"  pidjax {label:16s} {t:.4f} s  residual {res:.2e} ({matched})  "
                  f"x{ratio:.1f} ({lo:.1f} - {hi:.1f})", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
