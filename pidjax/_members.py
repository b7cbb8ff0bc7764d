"""The members of an ensemble: their perturbed inputs, and the statistics of a measure.

The perturbation families (`PERTURBATIONS`), their default sizes and why every
member is perturbed: `pidjax._ensemble`.
"""

from __future__ import annotations

import itertools
import math

import equinox as eqx
import numpy as np

from ._integrate import _require_count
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
# The unit of each measure of `pidjax.metrics` (tables, CLI output).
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
