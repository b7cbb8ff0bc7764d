"""Plateau tables: ensemble statistics against the perturbation size, per paper scene.

For each scene and amplitude, `pidjax.plateau` runs an ensemble of `--members`
runs at every size of `--scales` (F0 jittered by a relative size, or the
initial granule positions displaced by an absolute one) and reports mean, SE
and std of every chaotic measure, and the plateau where they agree
(docs/measures.md).

python studies/plateau_tables.py --set 1d --out docs/plateau_1d.json
python studies/plateau_tables.py --set 2d --out docs/plateau_2d.json
python studies/plateau_tables.py --report docs/plateau_1d.json   # markdown tables
python studies/plateau_tables.py --smoke        # tiny version (tests)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
# (granules, config, F0 [N]): every paper scene at 5 kN, and one granule in
# Configs 2-3 at 100-500 N, where the measures depend on F0 itself.
SETS = {
    "1d": [(1, c, 5e3) for c in (1, 2, 3)]
    + [(2, c, 5e3) for c in range(1, 7)]
    + [(1, c, f) for c in (2, 3) for f in (100.0, 183.0, 300.0, 500.0)],
    "2d": [(3, 1, 5e3), (5, 1, 5e3), (8, 1, 5e3)],
}


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
            text=True, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


HEADLINE = ("bandwidth_ps", "r_pid", "tb_ps")


def _cell(row, k):
    r = row[k]
    return f"{r['mean']:.4g} ± {r['se']:.2g} ({r['std']:.2g})"


def report(path) -> str:
    """Markdown tables of a results file: one row per scene and scale."""
    from pidjax._ensemble import CHAOTIC_KEYS, PLATEAU_KEYS, plateau_window

    results = json.loads(Path(path).read_text())
    lines = [
        "| scene | size | bandwidth_ps [rad/s] | r_pid [%] | tb_ps [-] | decay_time_ps [s] "
        "| plateau (bandwidths, r_pid, tb_ps) | plateau (with decay times) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for res in results.values():
        sc = res["scales"]
        windows = []
        for keys in (PLATEAU_KEYS, CHAOTIC_KEYS):
            w = plateau_window(res["table"], keys, res["z"])
            windows.append("none" if w is None else f"{sc[w[0]]:g} .. {sc[w[1]]:g}")
        w3, w8 = windows
        name = f"{res['granules']} gr., Config {res['config']}, {res['F0']:g} N"
        for i, (s, row) in enumerate(zip(sc, res["table"], strict=True)):
            cells = " | ".join(_cell(row, k) for k in (*HEADLINE, "decay_time_ps"))
            first = name if i == 0 else ""
            tail = f"{w3} | {w8}" if i == 0 else " | "
            lines.append(f"| {first} | {s:g} | {cells} | {tail} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="1d", help="comma list of scene sets: 1d, 2d")
    ap.add_argument("--scenes", default=None, help="only these: G:C:F0;G:C:F0 ...")
    ap.add_argument("--perturb", default="F0", choices=pidjax.PERTURBATIONS)
    ap.add_argument(
        "--scales", default=None, help="comma list of sizes (default per family)"
    )
    ap.add_argument("--members", type=int, default=32, help="members per size")
    ap.add_argument("--t-end", type=float, default=10.0, help="horizon [s]")
    ap.add_argument("--out", default=None, help="JSON file (appended scene by scene)")
    ap.add_argument("--smoke", action="store_true", help="tiny version (tests)")
    ap.add_argument("--report", default=None, help="print a results file as markdown")
    args = ap.parse_args(argv)
    if args.report:
        print(report(args.report))
        return None
    if args.scenes:
        scenes = []
        for item in args.scenes.split(";"):
            g, c, f = item.split(":")
            scenes.append((int(g), int(c), float(f)))
    else:
        scenes = [s for name in args.set.split(",") for s in SETS[name]]
    scales = None if args.scales is None else [float(x) for x in args.scales.split(",")]
    n, t_end = args.members, args.t_end
    if args.smoke:
        scenes, scales, n, t_end = scenes[:1], [1e-6, 1e-3], 2, 1.0
    out = Path(args.out) if args.out else None
    results = json.loads(out.read_text()) if out and out.exists() else {}
    header = {
        "commit": _commit(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "jax": jax.__version__,
        "python": platform.python_version(),
        "devices": jax.local_device_count(),
    }
    for g, c, f in scenes:
        name = f"n{g}_c{c}_F{f:g}_{args.perturb}"
        if name in results:
            continue
        t = time.perf_counter()
        res = pidjax.plateau(
            pidjax.paper_scene(g, c), F0=f, scales=scales, n=n, perturb=args.perturb,
            t_end=t_end,
        )  # fmt: skip
        res.update(granules=g, config=c, wall_time_s=time.perf_counter() - t, **header)
        res.pop("members")  # the statistics are kept, not every member's value
        print(f"{g} granule(s), config {c}, F0 = {f:g} N ({res['wall_time_s']:.0f} s)")
        print(pidjax.format_plateau(res, keys=["bandwidth_ps", "r_pid", "tb_ps"]))
        results[name] = res
        if out is not None:
            tmp = out.with_name(out.name + ".tmp")
            tmp.write_text(json.dumps(results, indent=1))
            os.replace(tmp, out)
    return results


if __name__ == "__main__":
    main()
