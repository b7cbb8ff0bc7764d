"""The plateau check: ensemble statistics per perturbation size, and the sizes
over which they agree.

Below the plateau the members stay together through the first ~0.5 s, where
most of the energy is dissipated; above it the perturbation changes the input
the measure depends on (`pidjax._ensemble`). `plateau` runs one ensemble per
size and `plateau_window` finds the sizes over which the statistics agree.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from ._batch import run_lanes, stack_scenes
from ._integrate import _require_count
from ._members import (
    CHAOTIC_KEYS,
    PARAMETERS,
    UNITS,
    _check_perturb,
    member_inputs,
    summarize,
)
from ._metrics import METRIC_KEYS

# The measures the plateau is judged on. Not the decay times: they are set in
# the first ~0.5 s, before members separate at small sizes, and their spread
# grows with the size over the whole range measured (3 granules, 5 kN:
# std 2e-7 s at 1e-8, 0.018 s at 1e-4, 0.068 s at 1e-2; docs/measures.md):
# the sensitivity to the input at that size, not a saturated chaotic spread.
# They are reported beside the others.
PLATEAU_KEYS = ("bandwidth_ps", "bandwidth_sys", "r_pid", "tb_ps")
# Scales of the plateau check, smallest first (same units as DEFAULT_SIZE).
DEFAULT_SCALES = {
    "F0": (1e-10, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2),
    "positions": (1e-12, 1e-10, 1e-8, 1e-6, 1e-5),
    **{k: (1e-10, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2) for k in PARAMETERS},
}


def _agree(a, b, z) -> bool:
    """Means, and spreads, of two ensembles agree within z combined SEs.

    Spreads are compared too (with `se_std`, which follows the members'
    tails): below the plateau the members stay together and the spread
    collapses while the mean may still agree.
    """
    if a["n"] < 2 or b["n"] < 2:
        return False
    # A floor of 1e-9 of the mean: deterministic measures (no impacts) vary
    # by round-off only, and that is agreement.
    floor = 1e-9 * max(abs(a["mean"]), abs(b["mean"]))
    tol_mean = z * math.hypot(a["se"], b["se"]) + floor
    tol_std = z * math.hypot(a["se_std"], b["se_std"]) + floor
    return abs(a["mean"] - b["mean"]) <= tol_mean and abs(a["std"] - b["std"]) <= tol_std


def plateau_window(table, keys, z):
    """The plateau among the rows of `table`: consecutive sizes that agree.

    A window is a run of at least two consecutive rows whose means and stds
    agree pairwise (`_agree`) for every key. Below the plateau the members
    have not separated when most of the energy goes, so a window there can
    agree with itself, with a smaller spread; the plateau is the window whose
    spread has saturated: the largest mean relative std over `keys` (then
    the longest, then the smallest sizes).

    Args:
        table: one dict per scale, `{key: summarize(...)}`, smallest scale first.
        keys: the measures judged.
        z: agreement threshold in combined standard errors [-].

    Returns:
        `(first, last)` row indices of the plateau, or None when no two
        consecutive rows agree.
    """

    def spread(i, j):
        rel = [
            table[r][k]["std"] / abs(table[r][k]["mean"])
            for r in range(i, j + 1)
            for k in keys
            if table[r][k]["mean"] != 0 and math.isfinite(table[r][k]["std"])
        ]
        return float(np.mean(rel)) if rel else 0.0

    windows = []
    for i in range(len(table)):
        for j in range(len(table) - 1, i, -1):
            if all(
                _agree(table[a][k], table[b][k], z)
                for a, b in itertools.combinations(range(i, j + 1), 2)
                for k in keys
            ):
                windows.append((i, j))
                break
    # Keep maximal windows only (not the tail of a longer one).
    windows = [w for w in windows if not any(v[0] < w[0] and v[1] >= w[1] for v in windows)]
    if not windows:
        return None
    # Spreads within 10 % count as equal (sampling noise of a std with
    # n ~ 30 is ~13 %): then the longer window, then the smaller sizes.
    top = max(spread(*w) for w in windows)
    near = [w for w in windows if spread(*w) >= 0.9 * top]
    return min(near, key=lambda w: (-(w[1] - w[0]), w[0]))


def plateau(
    scene,
    *,
    F0,
    scales=None,
    n: int = 16,
    perturb: str = "F0",
    seed: int = 0,
    z: float = 3.0,
    keys=PLATEAU_KEYS,
    **kwargs,
) -> dict:
    """Ensemble statistics per perturbation size, and the plateau where they agree.

    Runs an ensemble of `n` members at each scale (independent draws: seed
    `seed + i` at scale i; all lanes in one batch) and finds the plateau: the
    longest run of consecutive scales over which every pair of ensemble means
    agrees within `z` combined standard errors (`|m_a - m_b| <= z sqrt(se_a^2
    + se_b^2)`), and so do their stds (`plateau_window`), for every measure in
    `keys`. Its smallest scale is the size from which the statistics no
    longer depend on it.

    Args:
        scene: the nominal scene.
        F0: nominal shock amplitude [N].
        scales: perturbation sizes, increasing (relative [-] for F0 and
            parameters, [m] for positions; default `DEFAULT_SCALES[perturb]`).
        n: members per scale [-].
        perturb: the perturbed input, one of `PERTURBATIONS`.
        seed: seed of the first scale's draws.
        z: agreement threshold in combined standard errors [-]; 3 keeps the
            chance of a false disagreement small over several measures and
            pairs of scales.
        keys: the measures judged (default `PLATEAU_KEYS`; the table holds
            every measure).
        **kwargs: passed to `run_lanes` (t_end [s], default 10; fs, tol, ...).

    Returns:
        `{"perturb", "F0", "n", "z", "keys", "scales", "table", "members",
        "failed", "plateau_start", "plateau_end", "energy_residual_max"}`:
        `table[i][key]` is `summarize` of that measure at `scales[i]` (mean,
        std, se, n, min, max, se_std); `members[key]` the member values,
        shape (scales, n); `plateau_start` / `plateau_end` the plateau's
        smallest and largest scale (None when no two consecutive scales agree).

    Raises:
        ValueError: bad perturb, scales (finite, >= 0, increasing), n (>= 2),
            z (> 0) or keys, named.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> p = pidjax.plateau(pidjax.paper_scene(0), F0=100.0, scales=[1e-6, 1e-3],
        ...                    n=2, t_end=10.0)
        >>> p["plateau_start"], round(p["table"][0]["bandwidth_ps"]["mean"], 3)
        (1e-06, 1.265)
    """
    if scales is None:
        _check_perturb(perturb, None)
        scales = DEFAULT_SCALES[perturb]
    try:
        scales = [float(s) for s in scales]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scales must be a list of numbers, got {scales!r}") from exc
    if not scales:
        raise ValueError("scales must hold at least one size, got an empty list")
    for s in scales:
        _check_perturb(perturb, s)
    if any(b <= a for a, b in itertools.pairwise(scales)):
        raise ValueError(f"scales must be strictly increasing, got {scales}")
    n = _require_count("n", n, minimum=2)
    if not (isinstance(z, int | float) and math.isfinite(z) and z > 0):
        raise ValueError(f"z must be a finite number > 0, got {z!r}")
    bad = [k for k in keys if k not in METRIC_KEYS]
    if bad:
        raise ValueError(f"keys: unknown measures {bad}")
    kwargs.setdefault("t_end", 10.0)
    all_scenes, all_F0 = [], []
    for i, s in enumerate(scales):
        sc, f = member_inputs(scene, F0, perturb=perturb, scale=s, n=n, seed=seed + i)
        all_scenes += sc
        all_F0.append(f)
    out = run_lanes(stack_scenes(all_scenes), np.concatenate(all_F0), **kwargs)
    ok = out["result"] == 0
    table = []
    for i in range(len(scales)):
        sl = slice(i * n, (i + 1) * n)
        table.append({k: summarize(out[k][sl], ok[sl]) for k in METRIC_KEYS})
    best = plateau_window(table, keys, z)
    return {
        "perturb": perturb,
        "F0": float(F0),
        "n": n,
        "z": float(z),
        "keys": list(keys),
        "scales": scales,
        "table": table,
        "failed": int(np.sum(~ok)),
        "energy_residual_max": float(
            np.nanmax(np.where(ok, out["energy_residual"], np.nan))
        )
        if ok.any()
        else float("nan"),
        "members": {k: out[k].reshape(len(scales), n).tolist() for k in CHAOTIC_KEYS},
        "plateau_start": None if best is None else scales[best[0]],
        "plateau_end": None if best is None else scales[best[1]],
    }


def format_plateau(result, keys=None) -> str:
    """A plain-text table of a `plateau` result: mean ± SE (std) [unit] per scale."""
    keys = result["keys"] if keys is None else keys
    unit = "m" if result["perturb"] == "positions" else "-"
    lines = [
        f"perturb {result['perturb']} [{unit}], n = {result['n']} members per scale, "
        f"F0 = {result['F0']:g} N"
    ]
    for k in keys:
        lines.append(f"{k} [{UNITS[k]}]: mean ± SE (std) per scale")
        for s, row in zip(result["scales"], result["table"], strict=True):
            r = row[k]
            lines.append(
                f"  {s:8.0e}  {r['mean']:.5g} ± {r['se']:.2g} (std {r['std']:.2g}, "
                f"n = {r['n']})"
            )
    if result["plateau_start"] is None:
        lines.append(
            f"plateau: none (no two consecutive scales agree within z = {result['z']:g} SE)"
        )
    else:
        lines.append(
            f"plateau: {result['plateau_start']:g} to {result['plateau_end']:g} "
            f"(means and stds agree within z = {result['z']:g} combined SE on "
            f"{', '.join(result['keys'])})"
        )
    lines.append(
        f"largest energy residual {result['energy_residual_max']:.2g}, "
        f"failed members {result['failed']}"
    )
    return "\n".join(lines)
