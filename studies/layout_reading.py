"""The stack-layout reading's effect: the inferred 2D layouts of Table 4 side by side.

For the 3- and 5-granule stacks at 5 kN, a plateau ensemble (F0 jittered by
the default relative 1e-4 of `pidjax.metrics_ensemble`) under each reading of
`paper_scene(..., layout=)` (docs/paper_reading.md#stacks); prints mean ± SE
(n) of the bandwidth, r_pid, T-B product and decay time, and writes JSON
(docs/measures.md), rewritten atomically after every cell.

python studies/layout_reading.py --out docs/layout_reading.json
python studies/layout_reading.py --smoke      # tiny version (tests)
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
import numpy as np

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402
from pidjax._paper import _TABLE4, STACK_LAYOUTS, _stack_layout  # noqa: E402

KEYS = ("bandwidth_ps", "r_pid", "tb_ps", "decay_time_ps", "bandwidth_sys")


def _commit() -> str | None:
    """The checkout's commit (with "+dirty" for local changes), or None."""
    here = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "pidjax"],
            cwd=here,
            capture_output=True,
            text=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None  # fmt: skip
    return rev + ("+dirty" if dirty else "")


def _write(path: Path, data: dict) -> None:
    """Write JSON atomically: a reader sees the old file or the new one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def geometry(n_granules: int, layout: str) -> dict:
    """Table 4's container and the reading's top-row ceiling gap [m]."""
    _, R, d0, dv, rows = _TABLE4[n_granules]
    _, size, ceiling = _stack_layout(R, d0, dv, rows, layout)
    return {"d1": float(size[0]), "d2": float(size[1]), "ceiling_gap": float(ceiling)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--granules", default="3,5", help="comma list of stacks")
    ap.add_argument("--layouts", default=",".join(STACK_LAYOUTS),
                    help="comma list of layout readings")  # fmt: skip
    ap.add_argument("--members", type=int, default=24, help="members per cell")
    ap.add_argument("--F0", type=float, default=5e3, help="shock amplitude [N]")
    ap.add_argument("--t-end", type=float, default=10.0, help="horizon [s]")
    ap.add_argument("--seed", type=int, default=0, help="seed of the F0 jitter")
    ap.add_argument("--out", default=None, help="JSON file")
    ap.add_argument("--smoke", action="store_true", help="tiny version (tests)")
    args = ap.parse_args(argv)
    granules = [int(g) for g in args.granules.split(",")]
    layouts = args.layouts.split(",")
    for g in granules:
        for layout in layouts:
            pidjax.paper_scene(g, 1, layout=layout)  # bad values named before any run
    if args.members < 2:
        ap.error(f"--members must be at least 2 (a standard error), got {args.members}")
    n, t_end = args.members, args.t_end
    if args.smoke:
        granules, n, t_end = granules[:1], 2, 0.3
    results = {
        "meta": {
            "F0": args.F0, "t_end": t_end, "members": n, "seed": args.seed,
            "perturb": "F0", "scale": "default (relative 1e-4)",
            "commit": _commit(), "machine": platform.platform(),
            "devices": [str(d) for d in jax.devices()],
        }
    }  # fmt: skip
    for g in granules:
        for layout in layouts:
            t = time.perf_counter()
            e = pidjax.metrics_ensemble(
                pidjax.paper_scene(g, 1, layout=layout),
                F0=args.F0, n=n, t_end=t_end, seed=args.seed,
            )  # fmt: skip
            row = {k: {s: e[k][s] for s in ("mean", "se", "std", "n")} for k in KEYS}
            row["energy_residual_max"] = e["energy_residual"]["max"]
            row["failed"] = e["failed"]
            # Which members failed and how: failures are excluded from the
            # statistics, so a cell with failures is a smaller sample.
            row["results"] = sorted(
                {pidjax.result_name(int(c)) for c in np.asarray(e["result"])}
            )
            row["steps_max"] = float(np.max(e["steps"]["members"]))
            row["geometry_m"] = geometry(g, layout)
            row["wall_time_s"] = time.perf_counter() - t
            results[f"n{g}_{layout}"] = row
            cells = ", ".join(
                f"{k} {row[k]['mean']:.4g} ± {row[k]['se']:.2g}" for k in KEYS[:4]
            )
            print(f"{g} granules, layout {layout}: {cells} (n = {n}, "
                  f"residual <= {row['energy_residual_max']:.1e}, "
                  f"{row['wall_time_s']:.0f} s)", flush=True)  # fmt: skip
            if args.out:
                _write(Path(args.out), results)
    return results


if __name__ == "__main__":
    main()
