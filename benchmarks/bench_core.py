"""Benchmark of one core run: 1 granule, Config 1, F0 = 5 kN, 10 s.

Prints the compile time, the median wall time of repeated runs after
compilation, accepted/rejected steps, impacts, steps per impact, the cost per
step attempt and the energy residual, at the default tolerance and at tighter
ones.

    python benchmarks/bench_core.py            # 5 repeats
    python benchmarks/bench_core.py --smoke    # 1 repeat, 1 s horizon
    python benchmarks/bench_core.py --granules 3 --t-end 2   # the 2D stack (Table 4)
"""

import argparse
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402


def bench(scene, *, F0, t_end, repeats, **kw):
    t = time.perf_counter()
    sol = pidjax.simulate(scene, F0=F0, t_end=t_end, **kw)
    jax.block_until_ready(sol.z)
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        sol = pidjax.simulate(scene, F0=F0, t_end=t_end, **kw)
        jax.block_until_ready(sol.z)
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    st = sol.stats
    steps, rej, imp = int(st.steps), int(st.rejected_steps), int(st.impacts)
    return {
        "compile_s": first - med,
        "median_s": med,
        "steps": steps,
        "rejected": rej,
        "impacts": imp,
        "steps_per_impact": (steps + rej) / max(imp, 1),
        "us_per_attempt": 1e6 * med / (steps + rej),
        "residual": float(sol.energy_residual),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--granules", type=int, default=1, choices=(1, 3, 5, 8),
        help="paper scene: 1 granule (1D) or the 2D stacks of 3, 5, 8 (default 1)",
    )  # fmt: skip
    ap.add_argument("--t-end", type=float, default=10.0, help="horizon [s] (default 10)")
    args = ap.parse_args()
    t_end = 1.0 if args.smoke else args.t_end
    repeats = 1 if args.smoke else args.repeats
    scene = pidjax.paper_scene(args.granules, 1)
    print(
        f"jax {jax.__version__}, {args.granules} granule(s) Config 1, F0 = 5e3 N, "
        f"t_end = {t_end} s"
    )
    for kw in (dict(tol=1e-9), dict(tol=1e-10), dict(tol=1e-11), dict(tol=1e-9, fs=10.0)):
        r = bench(scene, F0=5e3, t_end=t_end, repeats=repeats, **kw)
        print(kw, "  ".join(f"{k}={v:.4g}" for k, v in r.items()), flush=True)


if __name__ == "__main__":
    main()
