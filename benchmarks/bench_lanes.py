"""Lanes per second of batched runs: `run_lanes` in "map" and "vmap" mode
against a Python loop of single `simulate` calls.

Two scenes: 1 granule (Config 2, 1 kN, 10 s) and the 3-granule stack
(`paper_scene(3, 1)`, 5 kN, 2 s); 1, 4, 16 and 64 lanes, F0 jittered by
a relative +-1e-4 (uniform, seeded), both modes in one process, medians of
`--reps` runs after the compiling one, taken in rounds that run every
contender in turn (so that the machine's drifting speed touches them
alike). The loop of single runs (16 lanes: `simulate` then `metrics`, each
lane's numbers read back) runs in the 16-lane rounds. For 16 lanes the
measures of each mode are compared with the loop's (largest relative difference over
`pidjax.metrics` keys), and with `--trajectories` 4 vmapped lanes'
trajectories (the batched solve `run_lanes` uses) with single `simulate`
runs.

Studies (`--parts studies`): the Fig. 3 study (3 configs x 9 F0 of the paper x 1
member = 27 lanes, 1 granule, 10 s; `pidjax.sweep`) and a 32-member
ensemble of the 3-granule stack at 5 kN over 2 s (`pidjax.metrics_ensemble`),
each in both modes. These run on older pidjax trees too (explicit modes
only), for before / after timings.

`--cpu-devices 2` splits the CPU into two JAX devices and adds both modes
split over them (`run_lanes(n_devices=2)`) to every round.

The vector field (`--parts field`): the interaction alone, 2000 evaluations
in a loop for 16 lanes, vmapped, mapped and one lane, in ns per
lane-evaluation: what the lane axis gains the arithmetic of a step.

    python benchmarks/bench_lanes.py                 # everything (~30 min on 2 cores)
    python benchmarks/bench_lanes.py --smoke         # tiny version (tests)
    python benchmarks/bench_lanes.py --parts studies --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _cpu_devices(argv):
    """`--cpu-devices N` of the command line, read before JAX starts."""
    for i, a in enumerate(argv):
        if a == "--cpu-devices" and i + 1 < len(argv):
            return int(argv[i + 1])
        if a.startswith("--cpu-devices="):
            return int(a.split("=", 1)[1])
    return 1


if _cpu_devices(sys.argv) > 1:  # must precede JAX's start
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "")
        + f" --xla_force_host_platform_device_count={_cpu_devices(sys.argv)}"
    )

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import pidjax  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FS = 2000.0  # the default sampling rate [Hz]
CASES = {
    "1 granule (Config 2, 1 kN, 10 s)": (lambda: pidjax.paper_scene(1, 2), 1e3, 10.0),
    "3-granule stack (5 kN, 2 s)": (lambda: pidjax.paper_scene(3, 1), 5e3, 2.0),
}
JITTER = 1e-4
# The batch modes timed: (mode, devices); with more than one device (e.g.
# `--cpu-devices 2`), both modes split over all of them as well.
CONTENDERS = {"map": ("map", 1), "vmap": ("vmap", 1)}
if jax.local_device_count() > 1:
    _n = jax.local_device_count()
    CONTENDERS.update(
        {f"map, {_n} devices": ("map", _n), f"vmap, {_n} devices": ("vmap", _n)}
    )
F0_FIG3 = [10, 50, 100, 500, 1e3, 2.5e3, 5e3, 7.5e3, 1e4]


def _interleaved(fns, reps):
    """Time several callables against each other: each once (compiling),
    then `reps` rounds that call every one in turn, the order rotating from
    round to round, so that a drift of the machine's speed touches them
    alike. Returns {name: (first, median, times)} [s]."""
    first = {}
    for name, f in fns.items():
        t = time.perf_counter()
        f()
        first[name] = time.perf_counter() - t
    times = {name: [] for name in fns}
    names = list(fns)
    for r in range(reps):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            t = time.perf_counter()
            fns[name]()
            times[name].append(time.perf_counter() - t)
    return {n: (first[n], statistics.median(times[n]), times[n]) for n in fns}


def _F0s(F0, n):
    return F0 * (1.0 + JITTER * np.random.default_rng(0).uniform(-1.0, 1.0, n))


def _rel_diff(a, b):
    """Largest |a - b| / max(|b|, tiny) over the measures (NaN-aware)."""
    worst = 0.0
    for k in pidjax.METRIC_KEYS if hasattr(pidjax, "METRIC_KEYS") else a:
        x, y = np.asarray(a[k], float), np.asarray(b[k], float)
        both = np.isfinite(x) & np.isfinite(y)
        if np.any(both):
            d = np.abs(x[both] - y[both]) / np.maximum(np.abs(y[both]), 1e-300)
            worst = max(worst, float(np.max(d)))
    return worst


def _loop(scene, F0s, t_end, fs):
    rows = [
        {k: float(v) for k, v in pidjax.metrics(
            pidjax.simulate(scene, F0=float(f), t_end=t_end, fs=fs)).items()}
        for f in F0s
    ]  # fmt: skip
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def _trajectories(scene, F0s, t_end, fs):
    """Largest relative differences of z and of the granule positions between
    vmapped batched solves and single `simulate` runs, and whether the
    accepted step counts agree."""
    from pidjax._integrate import _solve

    ts = jnp.linspace(0.0, t_end, int(round(t_end * fs)) + 1)

    def one(f):
        sol = _solve(
            scene, f, 1e-3, ts, 1e-9, 0.05, 1e-14, solver_name="lawson5",
            max_steps=4_000_000, check_inputs=False, batched=True,
        )  # fmt: skip
        return sol.z, sol.positions, sol.stats.steps

    z, pos, steps = jax.jit(jax.vmap(one))(jnp.asarray(F0s))
    dz = dpos = 0.0
    same_steps = True
    for i, f in enumerate(F0s):
        ref = pidjax.simulate(scene, F0=float(f), t_end=t_end, fs=fs)
        dz = max(dz, float(jnp.max(jnp.abs(z[i] - ref.z)) / jnp.max(jnp.abs(ref.z))))
        dpos = max(
            dpos,
            float(
                jnp.max(jnp.abs(pos[i] - ref.positions)) / jnp.max(jnp.abs(ref.positions))
            ),
        )
        same_steps &= int(steps[i]) == int(ref.stats.steps)
    return {"z": dz, "positions": dpos, "same_steps": bool(same_steps)}


def bench_lanes(lane_counts, reps, smoke, trajectories, cases=(0, 1)):
    rows = []
    for i, (name, (make, F0, t_end)) in enumerate(CASES.items()):
        if i not in cases:
            continue
        scene = make()
        if smoke:
            t_end = 0.05
        res = {"case": name, "modes": {}}
        outs = {}
        n_loop = 16 if 16 in lane_counts else lane_counts[-1]
        for n in lane_counts:
            stacked = pidjax.stack_scenes([scene] * n)
            F0s = _F0s(F0, n)
            boxes = {name: {} for name in CONTENDERS}
            fns = {}
            for name_, (mode, n_dev) in CONTENDERS.items():

                def run(stacked=stacked, F0s=F0s, mode=mode, n_dev=n_dev,
                        box=boxes[name_], t_end=t_end):  # fmt: skip
                    box["out"] = pidjax.run_lanes(
                        stacked, F0s, t_end=t_end, fs=FS, mode=mode, n_devices=n_dev
                    )

                fns[name_] = run
            if n == n_loop:  # the loop of single runs, in the same rounds
                boxes["loop"] = {}

                def loop(box=boxes["loop"], F0s=F0s, scene=scene, t_end=t_end):
                    box["out"] = _loop(scene, F0s, t_end, FS)

                fns["loop"] = loop
            timed = _interleaved(fns, reps)
            for mode in CONTENDERS:
                first, med, times = timed[mode]
                out = boxes[mode]["out"]
                res["modes"].setdefault(mode, {})[n] = {
                    "first_s": first, "median_s": med, "times_s": times,
                    "lanes_per_s": n / med,
                    "steps_mean": float(np.mean(out["steps"])),
                    "steps_max": float(np.max(out["steps"])),
                }  # fmt: skip
                if n == n_loop:
                    outs[mode] = out
                print(
                    f"{name}: {n:3d} lanes {mode:14s}: {n / med:8.2f} lanes/s "
                    f"(median {med:.3f} s; first call {first:.1f} s)",
                    file=sys.stderr, flush=True,
                )  # fmt: skip
            if "loop" in timed:
                first, med, times = timed["loop"]
                res["loop"] = {"lanes": n, "first_s": first, "median_s": med,
                               "times_s": times, "lanes_per_s": n / med}  # fmt: skip
                print(f"{name}: loop of {n} simulate: {n / med:.2f} lanes/s",
                      file=sys.stderr, flush=True)  # fmt: skip
                loop_out = boxes["loop"]["out"]
        if outs:
            res["rel_diff_vs_loop"] = {m: _rel_diff(o, loop_out) for m, o in outs.items()}
        if trajectories:
            res["trajectories_4_lanes"] = _trajectories(scene, _F0s(F0, 4), t_end, FS)
            print(f"{name}: trajectories {res['trajectories_4_lanes']}", file=sys.stderr)
        rows.append(res)
    return rows


def bench_studies(reps, smoke):
    rows = {}
    t_fig3 = 0.05 if smoke else 10.0
    F0 = F0_FIG3[:2] if smoke else F0_FIG3
    configs = (1,) if smoke else (1, 2, 3)
    entries = [({"config": c}, pidjax.paper_scene(1, c)) for c in configs]
    scene3 = pidjax.paper_scene(3, 1)
    n = 4 if smoke else 32
    t3 = 0.05 if smoke else 2.0
    lanes = len(entries) * len(F0)
    fns = {}
    for mode in ("map", "vmap"):

        def fig3(mode=mode):
            pidjax.sweep(entries, F0, ensemble=1, t_end=t_fig3, progress=False, mode=mode)

        def ens(mode=mode):
            pidjax.metrics_ensemble(scene3, F0=5e3, n=n, t_end=t3, mode=mode)

        fns[("fig03", mode)] = fig3
        fns[("ensemble_3g", mode)] = ens
    for (study, mode), (first, med, times) in _interleaved(fns, reps).items():
        size = {"lanes": lanes} if study == "fig03" else {"members": n}
        rows.setdefault(study, {})[mode] = {
            **size, "first_s": first, "median_s": med, "times_s": times,
        }  # fmt: skip
        print(f"{study} {mode}: median {med:.2f} s", file=sys.stderr, flush=True)
    return rows


def _field_case(scene, F0, evals, lanes, reps):
    """ns per lane-evaluation of the interaction of `scene` (`bench_field`)."""
    from pidjax._dynamics import HalfSineShock, make_model
    from pidjax._free_flight import FlatModel

    def build(s, f):
        return FlatModel.build(make_model(s, HalfSineShock(F0=f, t0=1e-3)))

    def march(flat, y):
        def body(step, y):
            return y + 1e-12 * flat.interaction(step * 1e-7, y)

        return jax.lax.fori_loop(0, evals, body, y)

    F0s = jnp.asarray(_F0s(F0, lanes))
    flats, ys = jax.vmap(build)(pidjax.stack_scenes([scene] * lanes), F0s)
    one = jax.tree_util.tree_map(lambda x: x[0], (flats, ys))
    vm, single = jax.jit(jax.vmap(march)), jax.jit(march)
    mp = jax.jit(lambda f, y: jax.lax.map(lambda a: march(*a), (f, y)))
    fns = {
        "vmap": lambda: jax.block_until_ready(vm(flats, ys)),
        "map": lambda: jax.block_until_ready(mp(flats, ys)),
        "one lane": lambda: jax.block_until_ready(single(*one)),
    }
    timed = _interleaved(fns, max(reps, 5))
    return {
        name: 1e9 * med / evals / (1 if name == "one lane" else lanes)
        for name, (_, med, _) in timed.items()
    }


def bench_field(reps, smoke, cases=(0, 1), lanes=16):
    """The interaction `g(t, y)` alone (the Lawson solvers' term, one stage's
    work), evaluated `evals` times in a `fori_loop` for 16 lanes: vmapped,
    mapped (`lax.map`) and for one lane; nanoseconds per lane-evaluation.
    It isolates what the batched step's arithmetic gains from the lane axis,
    without the solve's waiting or sampling."""
    evals = 50 if smoke else 2000
    rows = []
    for i, (name, (make, F0, _)) in enumerate(CASES.items()):
        if i not in cases:
            continue
        ns = _field_case(make(), F0, evals, lanes, reps)
        rows.append({"case": name, "lanes": lanes, "evals": evals, "ns_per_lane_eval": ns})
        print(f"{name}: interaction, ns per lane-evaluation: "
              + ", ".join(f"{k} {v:.0f}" for k, v in ns.items()),
              file=sys.stderr, flush=True)  # fmt: skip
    return rows


def _table(rows):
    extra = [c for c in CONTENDERS if c not in ("map", "vmap")]
    head = "| case | lanes | map [lanes/s] | vmap [lanes/s] | vmap / map | "
    head += "".join(f"{c} [lanes/s] | " for c in extra) + "best / simulate loop |"
    lines = [head, "|---" * (6 + len(extra)) + "|"]
    for r in rows:
        loop = r["loop"]["lanes_per_s"]
        for n, m in r["modes"]["map"].items():
            v = r["modes"]["vmap"][n]
            others = [r["modes"][c][n]["lanes_per_s"] for c in extra]
            best = max([m["lanes_per_s"], v["lanes_per_s"], *others])
            lines.append(
                f"| {r['case']} | {n} | {m['lanes_per_s']:.2f} | {v['lanes_per_s']:.2f} | "
                f"{v['lanes_per_s'] / m['lanes_per_s']:.2f} | "
                + "".join(f"{x:.2f} | " for x in others)
                + f"{best / loop:.2f} |"
            )
        lines.append(f"| {r['case']} | loop of {r['loop']['lanes']} `simulate` | "
                     f"{loop:.2f} lanes/s |" + " |" * (3 + len(extra)))  # fmt: skip
    return "\n".join(lines)


def _commit():
    try:
        cmd = ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"]
        return subprocess.run(
            cmd, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny, fast version (tests)")
    ap.add_argument(
        "--parts",
        default="lanes,studies,field",
        help="comma-separated: lanes, studies, field",
    )
    ap.add_argument("--lanes", default="1,4,16,64", help="lane counts")
    ap.add_argument("--reps", type=int, default=3, help="timed runs after the first")
    ap.add_argument("--trajectories", action="store_true",
                    help="compare 4 vmapped trajectories with simulate")  # fmt: skip
    ap.add_argument("--cases", default="1,3", help="granule counts: 1, 3 or both")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--cpu-devices", type=int, default=1,
                    help="JAX devices to split the CPU into")  # fmt: skip
    args = ap.parse_args(argv)
    # --smoke: 4 lanes, which the studies (4-lane chunks, 4 members) reuse compiled.
    lane_counts = [4] if args.smoke else [int(x) for x in args.lanes.split(",")]
    reps = 1 if args.smoke else args.reps
    parts = args.parts.split(",")
    result = {
        "commit": _commit(), "pidjax": pidjax.__file__, "jax": jax.__version__,
        "python": platform.python_version(), "machine": platform.processor()
        or platform.machine(), "devices": [str(d) for d in jax.devices()],
        "cpu_count": __import__("os").cpu_count(),
    }  # fmt: skip
    if "lanes" in parts:
        cases = [{"1": 0, "3": 1}[c] for c in args.cases.split(",")]
        result["lanes"] = bench_lanes(
            lane_counts, reps, args.smoke, args.trajectories, cases
        )
        print(_table(result["lanes"]))
    if "studies" in parts:
        result["studies"] = bench_studies(reps, args.smoke)
        for k, v in result["studies"].items():
            print(f"{k}: " + ", ".join(f"{m} {x['median_s']:.2f} s" for m, x in v.items()))
    if "field" in parts:
        cases = [{"1": 0, "3": 1}[c] for c in args.cases.split(",")]
        result["field"] = bench_field(reps, args.smoke, cases)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
