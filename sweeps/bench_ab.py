"""A/B benchmark of `simulate`: the working tree against a git revision, in one process.

This machine's speed drifts by up to 1.7x between runs (shared cores), so two
benchmark processes run one after the other can disagree by more than a
change is worth. Here both versions live in the same process (the revision's
`pidjax/` is extracted with `git archive` and imported as `pidjax_base`; the
package uses relative imports only), compiled first, then timed alternately,
run by run, so the drift hits both alike. Prints, per tolerance, the medians,
the step attempts, the time per attempt and the ratios new / base.

    python sweeps/bench_ab.py HEAD~1 --granules 3 --t-end 2 --tols 1e-9,1e-10
"""

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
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
            for name, mod in (("base", base), ("new", pidjax)):
                scene = mod.paper_scene(args.granules, 1)

                def run(mod=mod, scene=scene, tol=tol):
                    return mod.simulate(
                        scene, F0=args.F0, t_end=args.t_end, tol=tol, fs=500.0,
                        solver=args.solver,
                    )  # fmt: skip

                sol = run()
                jax.block_until_ready(sol.z)
                attempts = int(sol.stats.steps) + int(sol.stats.rejected_steps)
                runs[name] = (run, [], attempts, float(sol.energy_residual))
            for _ in range(args.reps):
                for name in ("base", "new"):
                    run, times, *_ = runs[name]
                    t = time.perf_counter()
                    jax.block_until_ready(run().z)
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


if __name__ == "__main__":
    main()
