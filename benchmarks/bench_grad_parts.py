"""Where the gradient solve's cost goes: `simulate(adjoint=...)` by formulation.

Times the values-only runs of the gradient solve (`pidjax.simulate(adjoint="forward")`, no
derivative) on the 3-granule stack against `pidjax.simulate`, all compiled
first and then timed in alternating rounds (the machine's drift hits all
alike), medians:

- `simulate`: the production run (lawson5 at this tolerance), jitted as the
  others are (as in `bench_grad.py`);
- `standard, frozen`: `simulate_ad` with the raw velocities and the plain
  contact-aware controller: the same model as `simulate`;
- `standard, events`: raw velocities, `TangentController` (step ends that
  move with contact events): the controller's share;
- `impulse, frozen` and `impulse, events` (the default): the
  impulse-corrected vector field (`ImpulseFlatModel2D`, with its friction
  impulses' linear system): the formulation's share.

    python benchmarks/bench_grad_parts.py              # 3 granules, 5 kN, 0.3 s
    python benchmarks/bench_grad_parts.py --smoke      # 0.02 s, 1 round
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402

VARIANTS = {
    "standard, frozen": dict(formulation="standard", track_events=False),
    "standard, events": dict(formulation="standard"),
    "impulse, frozen": dict(track_events=False),
    "impulse, events": dict(),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="0.02 s, 1 round")
    ap.add_argument("--t-end", type=float, default=0.3, help="horizon [s]")
    ap.add_argument("--tol", type=float, default=1e-9)
    ap.add_argument("--F0", type=float, default=5e3, help="shock amplitude [N]")
    ap.add_argument("--reps", type=int, default=5, help="alternating rounds")
    a = ap.parse_args(argv)
    t_end, reps = (0.02, 1) if a.smoke else (a.t_end, a.reps)
    scene = pidjax.paper_scene(3, 1)

    @jax.jit  # as the gradient solves: no per-call Python checks in the timing
    def production(F0):
        sol = pidjax.simulate(scene, F0=F0, t_end=t_end, tol=a.tol, throw=False)
        return sol.z[-1], sol.stats.steps

    def gradient_solve(kw):
        def run(F0):
            sol = pidjax.simulate(
                scene, F0=F0, t_end=t_end, tol=a.tol, adjoint="forward", throw=False, **kw
            )
            return sol.z[-1], sol.stats.steps

        return jax.jit(run)

    runs = {"simulate": production}
    runs.update({k: gradient_solve(kw) for k, kw in VARIANTS.items()})
    steps, compile_s = {}, {}
    for k, f in runs.items():
        t = time.perf_counter()
        steps[k] = int(jax.block_until_ready(f(a.F0))[1])
        compile_s[k] = time.perf_counter() - t
    times = {k: [] for k in runs}
    for _ in range(reps):
        for k, f in runs.items():
            t = time.perf_counter()
            jax.block_until_ready(f(a.F0))
            times[k].append(time.perf_counter() - t)
    base = statistics.median(times["simulate"])
    print(f"3 granules, F0 = {a.F0:g} N, t_end = {t_end:g} s, tol {a.tol:g}, {reps} rounds")
    print(f"{'run':18s} {'steps':>6s} {'compile s':>9s} {'time s':>8s} {'/ simulate':>10s}")
    for k in runs:
        m = statistics.median(times[k])
        print(f"{k:18s} {steps[k]:6d} {compile_s[k]:9.1f} {m:8.4f} {m / base:10.2f}")


if __name__ == "__main__":
    main()
