"""The wall-contact reading's effect: identical-granule wall against a rigid flat wall.

For the 3- and 5-granule stacks at 5 kN, an ensemble (F0 jittered by the
default relative 1e-4) under each reading of `Material.wall`; prints mean ±
SE (n) of the bandwidth, r_pid and T-B product, and writes JSON
(docs/measures.md).

python studies/wall_reading.py --out docs/wall_reading.json
python studies/wall_reading.py --smoke      # tiny version (tests)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402

KEYS = ("bandwidth_ps", "r_pid", "tb_ps", "decay_time_ps", "bandwidth_sys")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--granules", default="3,5", help="comma list of stacks")
    ap.add_argument("--members", type=int, default=32, help="members per reading")
    ap.add_argument("--F0", type=float, default=5e3, help="shock amplitude [N]")
    ap.add_argument("--t-end", type=float, default=10.0, help="horizon [s]")
    ap.add_argument("--out", default=None, help="JSON file")
    ap.add_argument("--smoke", action="store_true", help="tiny version (tests)")
    args = ap.parse_args(argv)
    granules = [int(g) for g in args.granules.split(",")]
    n, t_end = args.members, args.t_end
    if args.smoke:
        granules, n, t_end = granules[:1], 2, 0.5
    results = {}
    for g in granules:
        for wall in ("granule", "rigid"):
            t = time.perf_counter()
            e = pidjax.metrics_ensemble(
                pidjax.paper_scene(g, 1, wall=wall), F0=args.F0, n=n, t_end=t_end
            )
            row = {k: {s: e[k][s] for s in ("mean", "se", "std", "n")} for k in KEYS}
            row["energy_residual_max"] = e["energy_residual"]["max"]
            row["failed"] = e["failed"]
            row["wall_time_s"] = time.perf_counter() - t
            results[f"n{g}_{wall}"] = row
            cells = ", ".join(
                f"{k} {row[k]['mean']:.4g} ± {row[k]['se']:.2g}" for k in KEYS[:3]
            )
            print(f"{g} granules, wall {wall}: {cells} (n = {n}, "
                  f"residual <= {row['energy_residual_max']:.1e})", flush=True)  # fmt: skip
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
