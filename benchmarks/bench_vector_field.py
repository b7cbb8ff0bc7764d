"""Cost of one evaluation of the contact/shock vector field and of the gap test.

Medians of 5 timed `lax.fori_loop`s of 20 000 evaluations each (compiled,
so no dispatch cost), paper scenes, near-touching states. What the step
cost of `simulate` is made of: a Lawson Dormand-Prince step evaluates the
interaction 6-7 times, the controller the gaps 2 times (2 + marches in
free flight, where it marches towards the next onset).

    python benchmarks/bench_vector_field.py
"""

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402
from pidjax._dynamics import FlatModel, HalfSineShock, make_model  # noqa: E402


def per_eval_us(fn, y, reps):
    @jax.jit
    def loop(y):
        def body(i, c):
            yy, acc = c
            f = fn(yy)
            return yy + 1e-12 * jnp.sum(f), acc + f[0]

        return jax.lax.fori_loop(0, reps, body, (y, 0.0))

    jax.block_until_ready(loop(y))
    times = []
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(loop(y))
        times.append(time.perf_counter() - t)
    return 1e6 * statistics.median(times) / reps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="1 and 3 granules, few reps")
    args = ap.parse_args(argv)
    reps = 200 if args.smoke else 20_000
    print("granules | interaction us | contact_gaps us")
    for n in (1, 3) if args.smoke else (1, 2, 3, 5, 8):
        model = make_model(pidjax.paper_scene(n, 1), HalfSineShock(F0=5e3, t0=1e-3))
        flat, y0 = FlatModel.build(model)
        y = y0 + 1e-7 * np.random.default_rng(0).standard_normal(y0.shape)
        f = per_eval_us(lambda q, m=flat: m.interaction(2e-3, q), y, reps)
        g = per_eval_us(lambda q, m=flat: jnp.concatenate(m.contact_gaps(q)), y, reps)
        print(f"{n} | {f:.3f} | {g:.3f}", flush=True)


if __name__ == "__main__":
    main()
