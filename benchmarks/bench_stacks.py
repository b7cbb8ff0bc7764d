"""Per-call times of the core paths on whichever JAX stack runs this script.

Run it once per stack, one after the other (`docs/jax_stacks.md`): the
forward solve in 1D and 2D, the 2D impulse formulation, a forward-mode and a
reverse-mode derivative of r_pid in the clearance d0. Prints, per case, the
first call (compile + run) and the median of `--reps` calls after it [s].

    python benchmarks/bench_stacks.py            # the table of docs/jax_stacks.md
    python benchmarks/bench_stacks.py --smoke    # short horizons, 1 repeat
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import pidjax  # noqa: E402


def first_and_median(f, reps):
    t = time.perf_counter()
    jax.block_until_ready(f())
    first = time.perf_counter() - t
    runs = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f())
        runs.append(time.perf_counter() - t)
    return first, statistics.median(runs)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=7, help="timed calls per case")
    p.add_argument("--smoke", action="store_true", help="short horizons, 1 repeat")
    args = p.parse_args(argv)
    reps, k = (1, 0.05) if args.smoke else (args.reps, 1.0)
    s1, s3 = pidjax.paper_scene(1, 1), pidjax.paper_scene(3, 1)

    def r_pid(d0, mode, t_end):
        sol = pidjax.simulate(
            pidjax.paper_scene(1, 1, d0=d0), F0=5e3, t_end=t_end, adjoint=mode
        )
        return pidjax.metrics(sol)["r_pid"]

    jf = jax.jit(jax.jacfwd(lambda d: r_pid(d, "forward", 0.05)))
    jr = jax.jit(jax.grad(lambda d: r_pid(d, "reverse", k * 1.0)))
    jv = jax.jit(lambda d: r_pid(d, "reverse", k * 1.0))
    d0 = jnp.asarray(4e-4)
    cases = {
        f"simulate 1 granule {k * 10:g} s": lambda: (
            pidjax.simulate(s1, F0=5e3, t_end=k * 10.0).z
        ),
        f"simulate 3 granules {k * 2:g} s": lambda: (
            pidjax.simulate(s3, F0=5e3, t_end=k * 2.0).z
        ),
        f"simulate_ad 3 granules {k * 0.3:g} s": lambda: (
            pidjax.simulate(s3, F0=5e3, t_end=k * 0.3, adjoint="forward", throw=False).z
        ),
        "jacfwd r_pid(d0) 1 granule 0.05 s": lambda: jf(d0),
        f"grad (reverse) r_pid(d0) 1 granule {k:g} s": lambda: jr(d0),
        f"its value alone {k:g} s": lambda: jv(d0),
    }
    print(f"Python {sys.version.split()[0]}, jax {jax.__version__}")
    for name, f in cases.items():
        first, med = first_and_median(f, reps)
        print(
            f"{name:40s} first call {first:7.1f} s   after compile {med:.4f} s", flush=True
        )


if __name__ == "__main__":
    main()
