"""Cost scaling: wall time and memory against granules, horizon and F0.

Three studies, each printed as a table (medians of `--repeats` timed runs after
a first, compiling call) and written to docs/scaling.{md,json}:

- granules: 1, 2 (1D paper scenes, Config 1), 3, 5, 8 (2D paper stacks) and
  16, 32 (custom 2D grids of 10-mm steel granules, 1 mm apart and from the
  walls), 5 kN, 1 s;
- horizon: 1 granule Config 1 and 3 granules at 5 kN, 1 ... 40 s;
- F0 (the number of impacts): 1 granule Config 1, 10 s, 100 N ... 1e5 N.

Memory is XLA's buffer assignment of the compiled solve
(`compiled.memory_analysis()`: arguments + outputs + temporaries, the peak the
program needs on the device), plus the size of the saved output. The output
grid is the default 2 kHz.

    python benchmarks/bench_scaling.py            # ~5 min on 2 cores
    python benchmarks/bench_scaling.py --smoke    # seconds
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402
from pidjax._integrate import _solve  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def grid_scene(n: int, R: float = 0.01, gap: float = 1e-3):
    """n granules on a square-ish grid, `gap` [m] apart and from the walls."""
    cols = int(np.ceil(np.sqrt(2 * n)))
    rows = int(np.ceil(n / cols))
    pitch = 2 * R + gap
    k = np.arange(n)
    pos = np.stack([gap + R + pitch * (k % cols), gap + R + pitch * (k // cols)], axis=1)
    size = (gap + pitch * cols, gap + pitch * rows)
    mass = pidjax._scene.PAPER_RHO * 4.0 / 3.0 * np.pi * R**3
    return pidjax.custom_scene(pos, R, mass, size)


def memory_bytes(scene, F0, t_end, fs=2000.0, tol=1e-9):
    """Peak bytes of the compiled solve and bytes of its saved output."""
    ts = np.linspace(0.0, t_end, int(round(t_end * fs)) + 1)

    def run(F0):
        return _solve(
            scene,
            F0,
            1e-3,
            ts,
            tol,
            0.05,
            1e-14,
            solver_name="lawson5",
            max_steps=4_000_000,
        )

    ma = jax.jit(run).lower(F0).compile().memory_analysis()
    if ma is None:  # backend without the analysis
        return float("nan"), float("nan")
    peak = ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes
    return float(peak), float(ma.output_size_in_bytes)


def timed(scene, F0, t_end, repeats):
    t = time.perf_counter()
    sol = pidjax.simulate(scene, F0=F0, t_end=t_end)
    jax.block_until_ready(sol.z)
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        sol = pidjax.simulate(scene, F0=F0, t_end=t_end)
        jax.block_until_ready(sol.z)
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    st = sol.stats
    attempts = int(st.steps) + int(st.rejected_steps)
    peak, out = memory_bytes(scene, F0, t_end)
    return {
        "median_s": med,
        "compile_s": max(first - med, 0.0),
        "steps": int(st.steps),
        "rejected": int(st.rejected_steps),
        "impacts": int(st.impacts),
        "us_per_attempt": 1e6 * med / max(attempts, 1),
        "residual": float(sol.energy_residual),
        "peak_MiB": peak / 2**20,
        "output_MiB": out / 2**20,
    }


COLS = ["median_s", "compile_s", "steps", "rejected", "impacts", "us_per_attempt",
        "residual", "peak_MiB", "output_MiB"]  # fmt: skip


def table(title, key, rows):
    head = f"| {key} | " + " | ".join(COLS) + " |"
    lines = [f"### {title}", "", head, "|" + "---|" * (len(COLS) + 1)]
    for label, r in rows:
        cells = []
        for c in COLS:
            v = r[c]
            cells.append(f"{v:d}" if isinstance(v, int) else f"{v:.3g}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes, 1 repeat")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per point")
    ap.add_argument("--out", default=None, help="output folder (default docs/)")
    args = ap.parse_args(argv)
    rep = 1 if args.smoke else args.repeats
    load0 = os.getloadavg()[0]  # other work on the machine inflates the times
    out = Path(args.out) if args.out else ROOT / "docs"
    out.mkdir(parents=True, exist_ok=True)

    if args.smoke:
        granules = [(1, 0.2), (3, 0.2), (16, 0.05)]
        horizons = [0.5, 1.0]
        forces = [100.0, 5e3]
    else:
        granules = [(1, 1.0), (2, 1.0), (3, 1.0), (5, 1.0), (8, 1.0), (16, 1.0), (32, 1.0)]
        horizons = [1.0, 2.5, 5.0, 10.0, 20.0, 40.0]
        forces = [100.0, 1e3, 5e3, 1e4, 3e4, 1e5]

    def scene_for(n):
        return pidjax.paper_scene(n, 1) if n <= 8 else grid_scene(n)

    results = {"granules": [], "horizon_1": [], "horizon_3": [], "F0": []}
    for n, t_end in granules:
        r = timed(scene_for(n), 5e3, t_end, rep)
        results["granules"].append((f"{n}", r))
        print("granules", n, r, flush=True)
    for t_end in horizons:
        r = timed(pidjax.paper_scene(1, 1), 5e3, t_end, rep)
        results["horizon_1"].append((f"{t_end:g}", r))
        print("horizon 1 granule", t_end, r, flush=True)
    for t_end in horizons[:4] if not args.smoke else horizons:
        r = timed(pidjax.paper_scene(3, 1), 5e3, t_end, rep)
        results["horizon_3"].append((f"{t_end:g}", r))
        print("horizon 3 granules", t_end, r, flush=True)
    f0_horizon = 1.0 if args.smoke else 10.0
    for F0 in forces:
        r = timed(pidjax.paper_scene(1, 1), F0, f0_horizon, rep)
        results["F0"].append((f"{F0:g}", r))
        print("F0", F0, r, flush=True)

    granule_horizons = "/".join(f"{t:g}" for t in sorted({t for _, t in granules}))
    md = [
        "# Cost scaling",
        "",
        "Generated by `python benchmarks/bench_scaling.py"
        f"{' --smoke' if args.smoke else ''}`"
        f" on {time.strftime('%Y-%m-%d')} ({jax.device_count()} device(s), "
        f"{jax.devices()[0].platform}); jax {jax.__version__}; medians of {rep} runs "
        f"after a compiling call; load average at start {load0:.1f}; "
        "default settings (lawson5, tol 1e-9, fs 2 kHz). "
        "peak_MiB: arguments + outputs + temporaries of the compiled solve "
        "(XLA buffer assignment); output_MiB: the saved samples.",
        "",
        table(f"Granules, 5 kN, {granule_horizons} s", "granules",
              results["granules"]),
        table("Horizon [s], 1 granule Config 1, 5 kN", "t_end", results["horizon_1"]),
        table("Horizon [s], 3 granules, 5 kN", "t_end", results["horizon_3"]),
        table(f"F0 [N], 1 granule Config 1, {f0_horizon:g} s", "F0", results["F0"]),
    ]  # fmt: skip
    (out / "scaling.md").write_text("\n".join(md))
    (out / "scaling.json").write_text(json.dumps(results, indent=1))
    print("wrote", out / "scaling.md")


if __name__ == "__main__":
    main()
