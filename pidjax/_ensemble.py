"""Ensembles of perturbed runs: means with standard errors, and the plateau check.

The 2D stacks (and one granule at some amplitudes) are chaotic: trajectories
from inputs a relative 1e-10 apart separate as ``exp(lambda t)`` with lambda
~ 10 1/s, so one run's bandwidth is one sample of a distribution. A reported
measure is therefore the mean over an ensemble of runs with a perturbed input,
with its standard error ``SE = std / sqrt(n)``.

Perturbation families (``perturb=``), member k drawing ``xi_k ~ N(0, 1)``
(independently per coordinate for the positions):

- ``"F0"``: the shock amplitude, ``F0 (1 + size xi_k)``; ``size`` relative [-].
- ``"positions"``: every initial granule coordinate displaced by ``size xi``
  [m], then projected onto the admissible layouts (inside the container, no
  overlap: granules resting on a wall or on each other stay in contact), so
  that no member starts pre-compressed.
- a scalar scene parameter (``PARAMETERS``: ``"K"``, ``"C"``, ``"m_ps"``,
  ``"E"``, ``"nu"``, ``"alpha_n"``, ``"mu"``, ``"k_s"``): the value times
  ``(1 + size xi_k)``; ``size`` relative [-].

Every member is perturbed (none runs the nominal input): a nominal member
would be shared by every ensemble of a scene, and ensembles drawn with
different seeds would not be independent.

The size matters. Too small a perturbation keeps the members together through
the first ~0.5 s, where most of the energy is dissipated, so the ensemble
samples only the late tail: biased mean, too small a spread. Too large a
perturbation changes the input the measure depends on (one granule near
183 N: a relative 1e-2 in F0 moves the mean). Between the two the statistics
do not depend on the size: the *plateau*, which `plateau` measures per scene
(docs/measures.md gives the tables from which `DEFAULT_SIZE` was chosen).
"""

from __future__ import annotations

import itertools
import math

import equinox as eqx
import jax
import numpy as np

from . import _config
from ._batch import pick_mode, run_lanes, stack_scenes
from ._integrate import _moves_at_start, _require_count, _require_finite_positive
from ._metrics import METRIC_KEYS
from ._scene import OVERLAP_TOL, Scene1D, _check_layout

# The measures that follow the chaotic dynamics (the rest are bookkeeping).
CHAOTIC_KEYS = (
    "r_pid",
    "r_ps",
    "bandwidth_ps",
    "bandwidth_sys",
    "decay_time_ps",
    "decay_time_sys",
    "tb_ps",
    "tb_sys",
)
# The measures the plateau is judged on. Not the decay times: they are set in
# the first ~0.5 s, before members separate at small sizes, and their spread
# grows with the size over the whole range measured (3 granules, 5 kN:
# std 2e-7 s at 1e-8, 0.018 s at 1e-4, 0.068 s at 1e-2; docs/measures.md):
# the sensitivity to the input at that size, not a saturated chaotic spread.
# They are reported beside the others.
PLATEAU_KEYS = ("bandwidth_ps", "bandwidth_sys", "r_pid", "tb_ps")
UNITS = {
    "energy_residual": "-",
    "r_pid": "%",
    "r_ps": "%",
    "bandwidth_ps": "rad/s",
    "bandwidth_sys": "rad/s",
    "decay_time_ps": "s",
    "decay_time_sys": "s",
    "tb_ps": "-",
    "tb_sys": "-",
    "E_in": "J",
    "steps": "-",
    "rejected_steps": "-",
    "impacts": "-",
}
# Scalar scene parameters a family may perturb: name -> leaf getter.
PARAMETERS = {
    "m_ps": lambda s: s.ps.m,
    "K": lambda s: s.ps.K,
    "C": lambda s: s.ps.C,
    "E": lambda s: s.material.E,
    "nu": lambda s: s.material.nu,
    "alpha_n": lambda s: s.material.alpha_n,
    "mu": lambda s: s.material.mu,
    "k_s": lambda s: s.material.k_s,
}
PERTURBATIONS = ("F0", "positions", *PARAMETERS)
# Default perturbation sizes: relative for F0 and parameters [-], absolute
# for positions [m]; chosen inside the plateaus measured in docs/measures.md.
DEFAULT_SIZE = {"F0": 1e-4, "positions": 1e-6, **{k: 1e-4 for k in PARAMETERS}}
# Scales of the plateau check, smallest first (same units as DEFAULT_SIZE).
DEFAULT_SCALES = {
    "F0": (1e-10, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2),
    "positions": (1e-12, 1e-10, 1e-8, 1e-6, 1e-5),
    **{k: (1e-10, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2) for k in PARAMETERS},
}


def _check_perturb(perturb, size) -> float:
    if perturb not in PERTURBATIONS:
        raise ValueError(f"perturb must be one of {list(PERTURBATIONS)}, got {perturb!r}")
    return check_scale(DEFAULT_SIZE[perturb] if size is None else size)


def check_scale(scale) -> float:
    """`scale` as a float; ValueError naming it unless finite and >= 0."""
    try:
        scale_f = float(scale)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scale must be a finite number >= 0, got {scale!r}") from exc
    if not math.isfinite(scale_f) or scale_f < 0:
        raise ValueError(f"scale must be a finite number >= 0, got {scale!r}")
    return scale_f


def _project_layout(pos, radii, box, iters: int = 500):
    """Nearest-ish admissible layout: inside the walls, no pair overlapping.

    Alternating projections (clip onto the walls, push each overlapping pair
    apart along its line of centres, half each), which for micrometre
    displacements of a valid layout converge in a few sweeps. Returns the
    positions, shape (N, ndim) [m].
    """
    pos = np.array(pos, dtype=float)
    lo, hi = radii[:, None], box[None, :] - radii[:, None]
    n = pos.shape[0]
    for _ in range(iters):
        pos = np.clip(pos, lo, hi)
        worst = 0.0
        for i, j in itertools.combinations(range(n), 2):
            d = pos[j] - pos[i]
            dist = float(np.linalg.norm(d))
            over = radii[i] + radii[j] - dist
            if over > 0.0:
                worst = max(worst, over)
                u = d / dist if dist > 0 else np.eye(pos.shape[1])[0]
                pos[i] -= 0.5 * over * u
                pos[j] += 0.5 * over * u
        inside = np.all(pos >= lo - 1e-15) and np.all(pos <= hi + 1e-15)
        if worst <= 0.1 * OVERLAP_TOL * float(radii.max()) and inside:
            break
    return np.clip(pos, lo, hi)


def member_inputs(scene, F0, *, perturb: str = "F0", scale=None, n: int, seed: int = 0):
    """The perturbed inputs of `n` ensemble members.

    Args:
        scene: the nominal scene.
        F0: nominal shock amplitude [N].
        perturb: the perturbed input, one of `PERTURBATIONS`.
        scale: perturbation size: relative [-] for F0 and the parameters,
            absolute [m] for positions (default `DEFAULT_SIZE[perturb]`).
        n: member count.
        seed: seed of the draws; the first k members do not depend on n.

    Returns:
        `(scenes, F0s)`: a list of n scenes and an array of n amplitudes [N].
    """
    size = _check_perturb(perturb, scale)
    n = _require_count("n", n)
    rng = np.random.default_rng(seed)
    F0 = float(F0)
    if perturb == "F0":
        return [scene] * n, F0 * (1.0 + size * rng.standard_normal(n))
    F0s = np.full(n, F0)
    if perturb == "positions":
        if scene.n_granules == 0 or size == 0.0:
            return [scene] * n, F0s
        box = np.atleast_1d(
            np.asarray(scene.length if isinstance(scene, Scene1D) else scene.size)
        )
        radii = np.asarray(scene.radii)
        nominal = np.asarray(scene.positions).reshape(scene.n_granules, -1)
        xi = rng.standard_normal((n, *nominal.shape))
        scenes = []
        for k in range(n):
            pos = _project_layout(nominal + size * xi[k], radii, box)
            pos = pos.reshape(np.shape(scene.positions))
            _check_layout(pos, radii, box, ndim=scene.ndim)
            scenes.append(eqx.tree_at(lambda s: s.positions, scene, pos))
        return scenes, F0s
    get = PARAMETERS[perturb]
    value = np.asarray(get(scene), dtype=float)
    factors = 1.0 + size * rng.standard_normal(n)
    scenes = [eqx.tree_at(get, scene, value * f) for f in factors]
    return scenes, F0s


def summarize(values, ok=None) -> dict:
    """Mean, std, standard error and count of one measure's member values.

    Args:
        values: member values, shape (n,).
        ok: member mask (default all); non-finite values are left out too.

    Returns:
        `{"mean", "std", "se", "n", "min", "max", "se_std"}`: std with
        ddof = 1, `se = std / sqrt(n)`, n the members counted, se_std the
        standard error of the std from the members' fourth moment (units of
        the measure; std and se are NaN for n < 2: one member says nothing
        of the spread).
    """
    v = np.asarray(values, dtype=float)
    mask = np.isfinite(v) if ok is None else (np.asarray(ok, bool) & np.isfinite(v))
    v = v[mask]
    n = int(v.size)
    std = float(np.std(v, ddof=1)) if n > 1 else np.nan
    se_std = np.nan
    if n > 3 and std > 0:
        # Var(s^2) = (m4 - s^4 (n - 3)/(n - 1)) / n, then the delta method:
        # heavy tails (large m4) widen it, as they should.
        m4 = float(np.mean((v - v.mean()) ** 4))
        se_std = math.sqrt(max(m4 - std**4 * (n - 3) / (n - 1), 0.0) / n) / (2 * std)
    elif n > 1:
        se_std = 0.0 if std == 0 else std / math.sqrt(2 * (n - 1))
    return {
        "mean": float(np.mean(v)) if n else np.nan,
        "std": std,
        "se": std / math.sqrt(n) if n > 1 else np.nan,
        "n": n,
        "min": float(np.min(v)) if n else np.nan,
        "max": float(np.max(v)) if n else np.nan,
        "se_std": se_std,
    }


def _target_met(stats, keys, target) -> bool:
    for k in keys:
        s = stats[k]
        if s["n"] < 2 or not s["se"] <= target * abs(s["mean"]):
            return False
    return True


def metrics_ensemble(
    scene,
    *,
    F0,
    n: int = 8,
    scale: float | None = None,
    seed: int = 0,
    perturb: str = "F0",
    target_se: float | None = None,
    max_members: int | None = None,
    target_keys=("bandwidth_ps", "r_pid", "tb_ps"),
    batch: str = "lanes",
    return_first: bool = False,
    **kwargs,
) -> dict:
    """Measures of an ensemble of perturbed runs: mean, spread and standard error.

    Runs members with a perturbed input (module docstring: `perturb`,
    `scale`) and summarises every measure of `pidjax.metrics`. With
    `target_se`, members are added in batches of `n` until the standard error
    of every measure in `target_keys` is at most `target_se` times its mean,
    or `max_members` have run.

    Args:
        scene: a scene from `paper_scene` / `custom_scene`.
        F0: nominal shock amplitude [N].
        n: members (with `target_se`: the batch size) [-].
        scale: perturbation size, relative [-] (F0, parameters) or absolute
            [m] (positions); default `DEFAULT_SIZE[perturb]` (1e-4 for F0).
        seed: seed of the perturbations.
        perturb: the perturbed input, one of `PERTURBATIONS`.
        target_se: relative standard error to reach [-] (e.g. 0.03), or None
            for exactly `n` members.
        max_members: cap on members with `target_se` (default 8 n).
        target_keys: the measures the target applies to.
        batch: "lanes" (`run_lanes`: members side by side on every local
            device, one compilation per device) or "loop" (one `simulate`
            call per member on the default device: one compilation, shared
            with `simulate`, so small ensembles start sooner).
        return_first: also return member 0's `Solution` under "first"
            (batch="loop" only).
        **kwargs: passed to `run_lanes` / `simulate` (t_end [s], default 10;
            fs, tol, ...; `envelope` goes to `metrics`). With batch="lanes",
            `mode` defaults to "auto" (`pidjax._batch.pick_mode`: the faster
            batching mode for the platform, "map" on CPU).

    Returns:
        `{key: {"mean", "std", "se", "n", "min", "max", "members"}}` for every
        key of `pidjax.metrics` ("members" has shape (members,); failed
        members are excluded from the statistics, NaN measures too), and
        `"failed"` (failed members), `"n_members"` (members run),
        `"result"` (each member's result code, as `run_lanes`), `"mode"`
        (the batching mode that ran: "map" or "vmap"; "loop" with
        batch="loop"), `"perturb"`, `"scale"`, `"seed"` and `"target"`: None, or
        `{"rel_se", "keys", "max_members", "met"}`.

    Raises:
        ValueError: a bad perturb, scale, n, target_se or max_members (named),
            and the run arguments as `run_lanes`.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> e = pidjax.metrics_ensemble(pidjax.paper_scene(0), F0=5e3, n=2, t_end=10.0)
        >>> round(float(e["bandwidth_ps"]["mean"]), 3), e["bandwidth_ps"]["n"]
        (1.265, 2)
    """
    if F0 != 0 or not _moves_at_start(scene):  # F0 = 0: a bare collision
        _require_finite_positive("F0", F0)
    size = _check_perturb(perturb, scale)
    n = _require_count("n", n)
    if target_se is not None:
        t = float(target_se)
        if not (math.isfinite(t) and t > 0):
            raise ValueError(f"target_se must be a finite number > 0, got {target_se!r}")
        cap = 8 * n if max_members is None else _require_count("max_members", max_members)
        unknown = [k for k in target_keys if k not in METRIC_KEYS]
        if unknown:
            raise ValueError(f"target_keys: unknown measures {unknown}")
    else:
        cap = n
    if batch not in ("lanes", "loop"):
        raise ValueError(f"batch must be 'lanes' or 'loop', got {batch!r}")
    if return_first and batch != "loop":
        raise ValueError("return_first: only with batch='loop' (lanes return no series)")
    kwargs.setdefault("t_end", 10.0)
    if batch == "lanes":
        n_dev = kwargs.get("n_devices")
        if isinstance(n_dev, bool) or not isinstance(n_dev, int) or n_dev < 1:
            n_dev = jax.local_device_count()  # a bad value is run_lanes' error
        kwargs["mode"] = pick_mode(kwargs.get("mode", "auto"), -(-n // min(n_dev, n)))
    elif "mode" in kwargs:
        raise ValueError(f"mode: only with batch='lanes', got mode={kwargs['mode']!r}")
    scenes, F0s = member_inputs(scene, F0, perturb=perturb, scale=size, n=cap, seed=seed)
    outs = []
    done = 0
    first = None
    while done < cap:
        k = min(n, cap - done)
        if batch == "lanes":
            lanes = stack_scenes(scenes[done : done + k])
            outs.append(run_lanes(lanes, F0s[done : done + k], pad_to=n, **kwargs))
        else:
            out_k, sol0 = _run_loop(scenes[done : done + k], F0s[done : done + k], kwargs)
            first = sol0 if first is None else first
            outs.append(out_k)
        done += k
        if target_se is None:
            break
        ok = np.concatenate([o["result"] for o in outs]) == 0
        stats = {
            key: summarize(np.concatenate([o[key] for o in outs]), ok)
            for key in target_keys
        }
        if _target_met(stats, target_keys, float(target_se)):
            break
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    ok = out["result"] == 0
    summary = {
        "failed": int(np.sum(~ok)),
        "n_members": int(ok.size),
        "result": out["result"].astype(int),
        "mode": kwargs["mode"] if batch == "lanes" else "loop",
        "perturb": perturb,
        "scale": size,
        "seed": seed,
    }
    for k in METRIC_KEYS:
        summary[k] = {**summarize(out[k], ok), "members": out[k]}
    summary["target"] = None
    if target_se is not None:
        summary["target"] = {
            "rel_se": float(target_se),
            "keys": list(target_keys),
            "max_members": cap,
            "met": _target_met(summary, target_keys, float(target_se)),
        }
    if return_first:
        summary["first"] = first
    return summary


def _run_loop(scenes, F0s, kwargs):
    """Members one `simulate` call each: `run_lanes`' output layout, and member 0."""
    # The package's name, read at call time: a wrapped `pidjax.simulate`
    # (a test's, a user's) then runs every member.
    from . import simulate
    from ._metrics import metrics

    kw = dict(kwargs)
    config = kw["config"] if kw.get("config") is not None else _config.DEFAULT
    envelope = kw.pop("envelope", None) or config.envelope
    decay = kw.pop("decay", None) or config.decay
    rows, first = [], None
    for sc, f in zip(scenes, F0s, strict=True):
        sol = simulate(sc, F0=float(f), throw=False, **kw)
        first = sol if first is None else first
        m = metrics(sol, envelope=envelope, decay=decay)
        row = {k: float(m[k]) for k in METRIC_KEYS}
        row["result"] = float(sol.stats.result._value)
        row["max_overlap"] = float(sol.stats.max_overlap)
        row["max_impact_speed"] = float(sol.stats.max_impact_speed)
        rows.append(row)
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}, first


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
