"""Step attempts and energy residual over an ensemble of shock amplitudes.

One chaotic run's step count moves by a few % with any round-off, more than
most controller changes are worth; the mean over 8 amplitudes (4.8-5.2 kN by
default) does not. Per tolerance it prints the mean attempts and rejections,
the mean and largest residual and the time per attempt (sequential runs: a
rough figure), and, where the tolerances bracket it, the attempts at the
largest residual `--at` (log-log interpolation).

    python benchmarks/bench_ensemble.py lawson85 1e-10,1.5e-10,2e-10
    python benchmarks/bench_ensemble.py lawson5 1e-9,1e-10 --granules 1 --t-end 10
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pidjax  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("solver")
    ap.add_argument("tols", help="comma-separated tolerances")
    ap.add_argument("--granules", type=int, default=3, help="paper scene (default 3)")
    ap.add_argument("--t-end", type=float, default=2.0, help="horizon [s] (default 2)")
    ap.add_argument("--amplitudes", type=int, default=8, help="shock amplitudes (8)")
    ap.add_argument("--at", type=float, default=5e-11, help="residual to interpolate at")
    ap.add_argument("--smoke", action="store_true", help="tiny run (tests)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.granules, args.t_end, args.amplitudes = 1, 0.05, 2
    scene = pidjax.paper_scene(args.granules, 1)
    points = []
    for tol in (float(x) for x in args.tols.split(",")):
        rows = []
        amplitudes = np.linspace(4.8e3, 5.2e3, args.amplitudes)
        run = lambda F0, tol=tol: pidjax.simulate(  # noqa: E731
            scene, F0=F0, t_end=args.t_end, tol=tol, fs=500.0, solver=args.solver
        )
        jax.block_until_ready(run(amplitudes[0]).z)  # compiles (F0 is traced)
        for F0 in amplitudes:
            t = time.perf_counter()
            sol = run(F0)
            jax.block_until_ready(sol.z)
            wall = time.perf_counter() - t
            attempts = int(sol.stats.steps) + int(sol.stats.rejected_steps)
            rows.append(
                (wall, attempts, int(sol.stats.rejected_steps), float(sol.energy_residual))
            )
        r = np.array(rows)
        us = 1e6 * r[:, 0].sum() / r[:, 1].sum()
        points.append((r[:, 1].mean(), r[:, 3].max()))
        print(f"{args.solver} tol {tol:g}: attempts {r[:, 1].mean():.0f}, rejected "
              f"{r[:, 2].mean():.0f}, residual mean {r[:, 3].mean():.2e} max "
              f"{r[:, 3].max():.2e}, {us:.2f} us/attempt", flush=True)  # fmt: skip
    att, res = np.array(points).T
    order = np.argsort(res)
    if res.min() <= args.at <= res.max():
        at = np.exp(np.interp(np.log(args.at), np.log(res[order]), np.log(att[order])))
        print(f"{args.solver}: attempts at largest residual {args.at:g}: {at:.0f}")


if __name__ == "__main__":
    main()
