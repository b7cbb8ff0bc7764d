"""A/B benchmark of `simulate`: the working tree against a git revision, in one process.

This machine's speed drifts by up to 1.7x between runs (shared cores), so two
benchmark processes run one after the other can disagree by more than a
change is worth. Here both versions live in the same process (the revision's
`pidjax/` is extracted with `git archive` and imported as `pidjax_base`; the
package uses relative imports only), compiled first, then timed alternately,
run by run, so the drift hits both alike. Prints, per tolerance, the medians,
the step attempts, the time per attempt and the ratios new / base.

    python benchmarks/bench_ab.py HEAD~1 --granules 3 --t-end 2 --tols 1e-9,1e-10

`--run simulate_ad` times the gradient solve's forward run instead
(`pidjax.simulate_ad`, forward mode, r_pid of `metrics`), `--run jvp` its
value and forward-mode derivative in the clearance d0 (`jax.jvp`); both also
time the working tree's `simulate` at the same tolerance in the same rounds
and print the ratio to it (the cost of a value and gradient against a forward run).

    python benchmarks/bench_ab.py HEAD --granules 3 --t-end 0.3 --tols 1e-9 --run jvp
"""

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
import typing
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parent.parent


def load_base(rev, where):
    """Import the `pidjax` package of git revision `rev` as `pidjax_base`."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "pidjax"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", where], input=archive, check=True)
    (Path(where) / "pidjax").rename(Path(where) / "pidjax_base")
    sys.path.insert(0, where)
    import pidjax_base

    return pidjax_base


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="git revision to compare against (e.g. HEAD, main~2)")
    ap.add_argument("--granules", type=int, default=3, help="paper scene (default 3)")
    ap.add_argument("--t-end", type=float, default=2.0, help="horizon [s] (default 2)")
    ap.add_argument("--F0", type=float, default=5e3, help="shock amplitude [N]")
    ap.add_argument("--tols", default="1e-9,1e-10,1e-11", help="comma-separated")
    ap.add_argument("--solver", default="lawson5")
    ap.add_argument("--reps", type=int, default=9, help="timed runs of each (default 9)")
    ap.add_argument("--run", choices=RUNS, default="simulate", help="what to time")
    ap.add_argument("--smoke", action="store_true", help="tiny run (tests)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.granules, args.t_end, args.tols, args.reps = 1, 0.05, "1e-9", 1
    sys.path.insert(0, str(ROOT))
    import pidjax

    with tempfile.TemporaryDirectory() as tmp:
        base = load_base(args.rev, tmp)
        print(f"{args.granules} granule(s), F0 = {args.F0:g} N, t_end = {args.t_end:g} s, "
              f"{args.solver}; base = {args.rev}, new = working tree")  # fmt: skip
        for tol in (float(x) for x in args.tols.split(",")):
            runs = {}
            versions = [("base", base, args.run), ("new", pidjax, args.run)]
            if args.run != "simulate":
                versions.append(("simulate", pidjax, "simulate"))
            for name, mod, what in versions:
                run = _runner(mod, what, args, tol)
                sol = run()
                jax.block_until_ready(sol)
                attempts = int(sol.stats.steps) + int(sol.stats.rejected_steps)
                runs[name] = (run, [], attempts, float(sol.energy_residual))
            for _ in range(args.reps):
                for name in runs:
                    run, times, *_ = runs[name]
                    t = time.perf_counter()
                    jax.block_until_ready(run())
                    times.append(time.perf_counter() - t)
            out = {}
            for name, (_, times, attempts, residual) in runs.items():
                med = statistics.median(times)
                out[name] = (med, attempts, med / attempts)
                us = 1e6 * med / attempts
                print(f"  tol {tol:g} {name:4s}: {med:.4f} s, {attempts} attempts, "
                      f"{us:.2f} us/attempt, residual {residual:.2e}")  # fmt: skip
            t_ratio = out["new"][0] / out["base"][0]
            a_ratio = out["new"][2] / out["base"][2]
            print(f"  tol {tol:g} new / base: time x{t_ratio:.3f}, "
                  f"per attempt x{a_ratio:.3f}", flush=True)  # fmt: skip
            if "simulate" in out:
                print(f"  tol {tol:g} {args.run} / simulate: base "
                      f"x{out['base'][0] / out['simulate'][0]:.2f}, new "
                      f"x{out['new'][0] / out['simulate'][0]:.2f}", flush=True)  # fmt: skip


RUNS = ("simulate", "simulate_ad", "jvp")


def _runner(mod, what, args, tol):
    """A compiled run of `mod` (a pidjax package) returning an object with
    `stats` and `energy_residual`: the `Solution` for "simulate"; for
    "simulate_ad" a `_Run` with r_pid [%]; for "jvp" a `_Run` with r_pid and
    its derivative in d0 [%/m] (the stats those of the tangent solve)."""
    if what == "simulate":
        scene = mod.paper_scene(args.granules, 1)
        return lambda: mod.simulate(
            scene, F0=args.F0, t_end=args.t_end, tol=tol, fs=500.0, solver=args.solver
        )

    def r_pid(d0):
        scene = mod.paper_scene(args.granules, 1, d0=d0)
        sol = mod.simulate_ad(scene, F0=args.F0, t_end=args.t_end, tol=tol, fs=500.0)
        return mod.metrics(sol)["r_pid"], _Run(sol.stats, sol.energy_residual, None)

    def value(x):
        v, run = r_pid(x)
        return run._replace(out=v)

    def value_and_tangent(x):
        v, tangent, run = jax.jvp(r_pid, (x,), (jax.numpy.ones_like(x),), has_aux=True)
        return run._replace(out=(v, tangent))

    f = jax.jit(value if what == "simulate_ad" else value_and_tangent)
    d0 = jax.numpy.asarray(_paper_d0(mod, args.granules))
    return lambda: f(d0)


def _paper_d0(mod, granules):
    """The paper's clearance d0 [m] of a scene (Tables 3 and 4, as `paper_scene`)."""
    # The tables are in `_paper`; a compared tree without it has them in `_scene`.
    try:
        tables = importlib.import_module(mod.__name__ + "._paper")
    except ModuleNotFoundError:
        tables = importlib.import_module(mod.__name__ + "._scene")
    row = tables._TABLE3.get(granules) or tables._TABLE4[granules]
    return row[2]


class _Run(typing.NamedTuple):
    stats: object
    energy_residual: object
    out: object


if __name__ == "__main__":
    main()
