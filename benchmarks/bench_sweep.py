"""Throughput of batched lanes against a loop of single runs (the Fig. 3 study).

27 lanes (1 granule, Configs 1-3, 9 values of F0 from 10 N to 1e4 N), 10 s
each. Measured in one process, after compilation, medians of repeats:

- loop: `simulate` + `metrics` per lane, one after another (the baseline);
- map, 1 device: `run_lanes(mode="map")`: one compiled loop over the lanes;
- map, N devices: the CPU split into N JAX devices, one loop per device;
- vmap, 1 device: lanes advance together (every lane runs to the longest
  lane's step count); lane utilisation = mean lane attempts / max.

    python benchmarks/bench_sweep.py [--smoke] [--cpu-devices 2]
"""

import argparse
import os
import statistics
import sys
import time

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--smoke", action="store_true")
ap.add_argument("--cpu-devices", type=int, default=2)
ap.add_argument("--repeats", type=int, default=3)
ap.add_argument("--granules", type=int, default=1)
args = ap.parse_args()
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "")
    + f" --xla_force_host_platform_device_count={args.cpu_devices}"
)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import pidjax  # noqa: E402

configs = {1: [1, 2, 3], 2: [1, 2, 3, 4, 5, 6]}.get(args.granules, [1])
F0 = [10, 50, 100, 500, 1e3, 2.5e3, 5e3, 7.5e3, 1e4]
t_end, repeats = (1.0, 1) if args.smoke else (10.0, args.repeats)
if args.smoke:
    configs, F0 = configs[:1], F0[-3:]
lanes = [(c, f) for c in configs for f in F0]
scenes = [pidjax.paper_scene(args.granules, c) for c, _ in lanes]
stacked = pidjax.stack_scenes(scenes)
F0s = np.array([f for _, f in lanes])


def timed(fn):
    fn()  # compile / warm up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def loop():
    res = []
    for s, f in zip(scenes, F0s):
        m = pidjax.metrics(pidjax.simulate(s, F0=f, t_end=t_end))
        res.append(float(m["steps"] + m["rejected_steps"]))
    return np.array(res)


print(f"jax {jax.__version__}, {len(lanes)} lanes, {args.granules} granule(s), {t_end} s,")
print(f"{jax.local_device_count()} CPU devices available, {os.cpu_count()} cores")
t_loop, attempts = timed(loop)
total = attempts.sum()
rows = [("loop of single runs", t_loop, 1.0)]
cases = [("map, 1 device", dict(mode="map", n_devices=1))]
if jax.local_device_count() > 1:
    n = jax.local_device_count()
    cases.append((f"map, {n} devices", dict(mode="map", n_devices=n)))
cases.append(("vmap, 1 device", dict(mode="vmap", n_devices=1)))
for name, kw in cases:
    t, out = timed(lambda kw=kw: pidjax.run_lanes(stacked, F0s, t_end=t_end, **kw))
    rows.append((name, t, t_loop / t))
util = attempts.mean() / attempts.max()
mean, peak = attempts.mean(), attempts.max()
print(f"lane attempts: total {total:.0f}, mean {mean:.0f}, max {peak:.0f}")
print(f"vmap lane utilisation (mean/max attempts): {util:.2f}")
print("| mode | wall s (median) | lanes/s | lane-steps/s | speed-up vs loop |")
print("| --- | --- | --- | --- | --- |")
for name, t, r in rows:
    print(f"| {name} | {t:.3f} | {len(lanes) / t:.1f} | {total / t:.3g} | {r:.2f}x |")
sys.stdout.flush()
