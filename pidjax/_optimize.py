"""Container design in the chaotic regime: a smoothed objective, its gradient, optax.

A measure `f(p)` of one run (`r_pid`, `bandwidth_ps`, ...) as a function of
the container parameters `p` (clearance `d0`, ceiling gap `dv` [m]) is rough
on every scale the designer resolves: the impact sequence, hence the
dissipation, changes with `p` in many small windows, and past ~1 s the
dynamics is chaotic. Its pathwise derivative grows with the horizon and says
nothing about the trend. The design objective here is therefore the
Gaussian-smoothed measure

    J(theta) = E_eps[ f(exp(theta + sigma eps)) ],   theta = log p,  eps ~ N(0, I),

i.e. the mean over designs within a relative scatter `sigma` (a tolerance a
designer cares about: 5-10 % of the clearance). Smoothing in log p keeps
every sampled clearance positive. Its gradient has the exact identity
`dJ/dtheta = E[f(exp(theta + sigma eps)) eps] / sigma`, estimated without
any derivative of the simulation by antithetic pairs (the Gaussian-smoothing
score estimator; `f(+) - f(-)` cancels the mean and the trend's even part):

    g = 1/K sum_k (f(theta + sigma eps_k) - f(theta - sigma eps_k)) eps_k / (2 sigma).

Its variance is bounded by Var f / sigma^2, whatever the horizon (the
pathwise estimator's grows like the Lyapunov exponential: see
docs/design.md). `optimize_container` feeds it to an optax optimizer acting
on unconstrained variables `u`, mapped onto the box `[lo, hi]` by the
reflection `theta = log lo + L tri((u - log lo) / L)`, `L = log(hi / lo)`,
`tri` the unit triangle wave (0 at even, 1 at odd integers): the identity
inside the box, a mirror at its walls. The clearances stay inside the box
and positive whatever the optimizer does, and granules stay inside the
container because the container is derived from them. (A sigmoid map was
tried first and measured worse: its slope vanishes near the walls, so an
optimizer started near one barely moved: from d0 = 2.5 mm in a [2, 30] mm box,
Adam reached 3.05 mm in 24 steps while the optimum sat at 14 mm. The
reflection has slope +-1 everywhere.)

The only module that imports optax.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _atomic
from ._batch import run_lanes
from ._labels import want_progress
from ._metrics import METRIC_KEYS
from ._scene import _TABLE3, _TABLE4, paper_scene

PARAM_NAMES = ("d0", "dv")
# Sampled designs are clipped to [lo exp(-4 sigma), hi exp(4 sigma)]: a
# Gaussian leaves +-4 sigma with probability 6e-5, so the clip changes the
# smoothed objective by far less than its Monte Carlo error, and the clipped
# range is checked to be a valid scene when the study is set up.
_CLIP = 4.0


# --------------------------------------------------------------------------
# Scene kinds and parameters.


def _scene_kind(scene_kind) -> tuple[int, int]:
    if isinstance(scene_kind, int | np.integer):
        return int(scene_kind), 1
    try:
        n, config = scene_kind
        return int(n), int(config)
    except (TypeError, ValueError):
        raise ValueError(
            f"scene_kind must be n_granules or (n_granules, config), got {scene_kind!r}"
        ) from None


def _paper_value(n: int, name: str) -> float:
    if n in _TABLE3:
        return {"d0": _TABLE3[n][2]}[name]
    return {"d0": _TABLE4[n][2], "dv": _TABLE4[n][3]}[name]


def _check_params(n: int, params) -> tuple[str, ...]:
    if n not in _TABLE3 and n not in _TABLE4:
        raise ValueError(f"scene_kind: n_granules must be one of 1, 2, 3, 5, 8; got {n!r}")
    if isinstance(params, str):
        params = (params,)
    params = tuple(params)
    allowed = ("d0",) if n in _TABLE3 else PARAM_NAMES
    if (
        not params
        or len(set(params)) != len(params)
        or any(p not in allowed for p in params)
    ):
        raise ValueError(
            f"params must be distinct names from {allowed} for {n} granule(s), "
            f"got {params!r}"
        )
    return params


@functools.lru_cache(maxsize=16)
def _scene_builder(n: int, config: int, params: tuple, fixed: tuple):
    """Jitted map from a (lanes, P) array of designs [m] to stacked scenes."""
    fixed = dict(fixed)

    def one(p):
        kw = dict(fixed)
        kw.update({name: p[i] for i, name in enumerate(params)})
        return paper_scene(n, config, **kw)

    return jax.jit(jax.vmap(one))


class _Problem:
    """One design problem: scene kind, parameters, objective and run settings."""

    def __init__(self, scene_kind, *, objective, params, F0, sigma, bounds, fixed, run_kw):
        self.n, self.config = _scene_kind(scene_kind)
        self.params = _check_params(self.n, params)
        paper_scene(self.n, self.config)  # an unknown config is named as such
        if isinstance(objective, str):
            if objective not in METRIC_KEYS:
                raise ValueError(
                    f"objective must be one of {METRIC_KEYS}, got {objective!r}"
                )
            self.name = objective
            self.measure = lambda out, key=objective: out[key]
        elif callable(objective):
            self.name = getattr(objective, "__name__", "objective")
            self.measure = objective
        else:
            raise ValueError(
                f"objective must be a metric name or a callable, got {objective!r}"
            )
        F0 = float(F0)
        if not np.isfinite(F0) or F0 <= 0:
            raise ValueError(f"F0 must be a finite positive force [N], got {F0!r}")
        self.F0 = F0
        sigma = float(sigma)
        if not np.isfinite(sigma) or sigma <= 0 or sigma > 1:
            raise ValueError(f"sigma must be a relative scatter in (0, 1], got {sigma!r}")
        self.sigma = sigma
        fixed = dict(fixed or {})
        for k, v in fixed.items():
            if (
                k not in PARAM_NAMES
                or k in self.params
                or (self.n in _TABLE3 and k == "dv")
            ):
                raise ValueError(f"fixed: {k!r} is not a fixable parameter here")
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"fixed: {k} must be a positive length [m], got {v!r}")
        self.fixed = tuple(sorted((k, float(v)) for k, v in fixed.items()))
        self.bounds = self._bounds(bounds)
        self.run_kw = dict(run_kw)
        self.build = _scene_builder(self.n, self.config, self.params, self.fixed)
        self._check_range()

    def _bounds(self, bounds) -> np.ndarray:
        if bounds is None:  # default box: the paper's value / 8 ... x 4
            vals = [_paper_value(self.n, p) for p in self.params]
            return np.array([[v / 8.0, v * 4.0] for v in vals])
        if isinstance(bounds, dict):
            missing = [p for p in self.params if p not in bounds]
            if missing:
                raise ValueError(f"bounds: no (lo, hi) for {missing}")
            bounds = [bounds[p] for p in self.params]
        b = np.asarray(bounds, dtype=float).reshape(-1, 2)
        if b.shape[0] != len(self.params):
            raise ValueError(f"bounds: need one (lo, hi) per parameter, got {bounds!r}")
        if not np.all(np.isfinite(b)) or np.any(b[:, 0] <= 0) or np.any(b[:, 1] <= b[:, 0]):
            raise ValueError(
                f"bounds must be 0 < lo < hi [m] per parameter, got {bounds!r}"
            )
        return b

    def _check_range(self) -> None:
        """Every design the smoothing can sample is a valid scene (ValueError if not)."""
        lo, hi = self.clip_range()
        for corner in np.array(np.meshgrid(*zip(lo, hi))).reshape(len(self.params), -1).T:
            kw = dict(self.fixed)
            kw.update(dict(zip(self.params, corner.tolist())))
            try:
                paper_scene(self.n, self.config, **kw)
            except ValueError as e:
                raise ValueError(
                    f"bounds: the design {kw} (a box corner widened by {_CLIP} sigma) "
                    f"is not a valid scene: {e}{self._valid_box_hint()}"
                ) from None

    def _valid_box_hint(self) -> str:
        """A suggestion: the box shrunk about its geometric centre until every
        corner widened by the clip range is a valid scene ("" if none found)."""
        lo0, hi0 = np.log(self.bounds[:, 0]), np.log(self.bounds[:, 1])
        mid, half = (lo0 + hi0) / 2, (hi0 - lo0) / 2

        def valid(f):
            w = half * f + _CLIP * self.sigma
            for corner in (
                np.array(np.meshgrid(*zip(mid - w, mid + w)))
                .reshape(len(self.params), -1)
                .T
            ):
                kw = dict(self.fixed)
                kw.update(dict(zip(self.params, np.exp(corner).tolist())))
                try:
                    paper_scene(self.n, self.config, **kw)
                except ValueError:
                    return False
            return True

        if not valid(0.0):
            return f" (no box is valid at sigma = {self.sigma}: use a smaller sigma)"
        a, b = 0.0, 1.0
        for _ in range(30):
            a, b = ((a + b) / 2, b) if valid((a + b) / 2) else (a, (a + b) / 2)
        a *= 0.99  # a margin for the rounding of the printed box
        box = np.exp(np.stack([mid - half * a, mid + half * a], axis=1))
        text = ",".join(f"{x:.4g}" for x in box.ravel())
        return f"; a box that is valid at sigma = {self.sigma}: bounds {text} [m]"

    def clip_range(self):
        return (
            self.bounds[:, 0] * np.exp(-_CLIP * self.sigma),
            self.bounds[:, 1] * np.exp(_CLIP * self.sigma),
        )

    def run(self, designs, *, chunk: int | None = None, bar=None):
        """Measure `f` at designs (lanes, P) [m]: values (lanes,), ok (lanes,)."""
        designs = np.clip(np.atleast_2d(designs), *self.clip_range())
        n = designs.shape[0]
        chunk = chunk or n
        vals, oks = [], []
        for a in range(0, n, chunk):
            part = designs[a : a + chunk]
            scenes = self.build(jnp.asarray(part))
            out = run_lanes(
                scenes, np.full(part.shape[0], self.F0), pad_to=chunk, **self.run_kw
            )
            vals.append(np.asarray(self.measure(out), dtype=float))
            oks.append((out["result"] == 0) & np.isfinite(vals[-1]))
            if bar is not None:
                bar.update(part.shape[0])
        return np.concatenate(vals), np.concatenate(oks)


def _design_box(designs: np.ndarray) -> np.ndarray:
    """The smallest box (P, 2) holding designs (G, P) [m]; ValueError if not lengths."""
    if designs.size == 0 or not np.all(np.isfinite(designs)) or np.any(designs <= 0):
        raise ValueError(f"designs must be positive lengths [m], got {designs!r}")
    return np.stack([designs.min(0), designs.max(0) * (1 + 1e-12)], axis=1)


def _normals(seed, shape) -> np.ndarray:
    return np.random.default_rng(np.atleast_1d(seed).tolist()).standard_normal(shape)


# --------------------------------------------------------------------------
# The smoothed objective and its gradient.


def smoothed_objective(
    scene_kind,
    designs,
    *,
    objective: str = "r_pid",
    params=("d0",),
    F0: float = 5e3,
    sigma: float = 0.05,
    samples: int = 16,
    seed: int = 0,
    fixed: dict | None = None,
    chunk: int | None = None,
    progress: bool | None = None,
    t_end: float = 10.0,
    tol: float = 1e-9,
    **run_kw,
) -> dict:
    """Monte Carlo estimate of the smoothed objective J at designs (module docstring).

    Every design uses the same `samples` perturbations (common random
    numbers), drawn as antithetic pairs (eps, -eps), so that differences of J
    between designs (a grid, a finite difference) carry no noise from the
    draw of the perturbations themselves.

    Args:
        scene_kind: `n_granules` or `(n_granules, config)` of `paper_scene`.
        designs: array (G, P) (or (P,)) of parameter values [m], in the order of `params`.
        objective: a key of `pidjax.metrics` or a callable mapping the dict of
            `run_lanes` outputs (arrays over lanes) to one value per lane.
        params: names of the design parameters, from ("d0", "dv").
        F0: shock amplitude [N].
        sigma: relative scatter of the smoothing (std of log p) [-].
        samples: runs per design (even: antithetic pairs).
        seed: seed of the perturbations.
        fixed: values [m] of parameters held fixed (others: the paper's).
        chunk: lanes per `run_lanes` call (default: all at once).
        progress: show a progress bar on stderr: True / False; None (default)
            only if stderr is a terminal.
        t_end, tol, **run_kw: passed to `run_lanes` (horizon [s], tolerance, ...).

    Returns:
        dict: `value` (G,) the estimate of J [unit of the measure], `se` (G,)
        its standard error (from the pair means), `values` (G, samples) the
        measure of every run (NaN where a run failed), `eps` (samples, P),
        `simulations` (G * samples) and `failed` (count).

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> J = pidjax.smoothed_objective(1, [[4e-4]], objective="r_pid", F0=100.0,
        ...                               samples=2, t_end=1.0)
        >>> float(J["value"][0])  # no impact at 100 N: the PID dissipates nothing
        0.0
    """
    if samples < 2 or samples % 2:
        raise ValueError(f"samples must be an even number >= 2, got {samples!r}")
    P = len(_check_params(_scene_kind(scene_kind)[0], params))
    designs = np.asarray(designs, dtype=float).reshape(-1, P)
    prob = _Problem(
        scene_kind,
        objective=objective,
        params=params,
        F0=F0,
        sigma=sigma,
        bounds=_design_box(designs),
        fixed=fixed,
        run_kw=dict(t_end=t_end, tol=tol, **run_kw),
    )
    half = _normals(seed, (samples // 2, P))
    eps = np.concatenate([half, -half])
    G = designs.shape[0]
    theta = np.log(designs)[:, None, :] + sigma * eps[None]  # (G, samples, P)
    bar = None
    if want_progress(progress):
        from tqdm.auto import tqdm

        bar = tqdm(total=G * samples, unit="run", desc="smoothed objective")
    vals, ok = prob.run(np.exp(theta).reshape(-1, P), chunk=chunk, bar=bar)
    if bar is not None:
        bar.close()
    vals = np.where(ok, vals, np.nan).reshape(G, samples)
    pair = 0.5 * (vals[:, : samples // 2] + vals[:, samples // 2 :])
    n_ok = np.sum(np.isfinite(pair), axis=1)
    value = np.nanmean(pair, axis=1)
    se = np.nanstd(pair, axis=1, ddof=1) / np.sqrt(n_ok) if samples > 2 else np.zeros(G)
    return {
        "value": value,
        "se": se,
        "values": vals,
        "eps": eps,
        "simulations": G * samples,
        "failed": int(np.sum(~ok)),
    }


def _score_estimate(
    prob: _Problem, theta: np.ndarray, pairs: int, seed, chunk=None, sigma=None
):
    """Antithetic Gaussian-smoothing estimate of J and dJ/dtheta at theta (P,).

    `sigma` (default `prob.sigma`) is the scatter of this estimate; samples are
    clipped to `prob.clip_range()` (the range checked for `prob.sigma`).
    """
    return _score_estimates(prob, theta[None], pairs, [seed], chunk, sigma)[0]


def _score_estimates(prob: _Problem, thetas, pairs: int, seeds, chunk=None, sigma=None):
    """`_score_estimate` at several designs thetas (C, P), seed per design, from
    one batch of 2 C pairs runs (one compiled shape, as for one design)."""
    sigma = prob.sigma if sigma is None else float(sigma)
    thetas = np.atleast_2d(thetas)
    P = thetas.shape[1]
    eps = [_normals(s, (pairs, P)) for s in seeds]
    th = np.concatenate(
        [np.concatenate([t + sigma * e, t - sigma * e]) for t, e in zip(thetas, eps)]
    )
    vals, ok = prob.run(np.exp(th), chunk=chunk)
    n = 2 * pairs
    return [
        _score_from(vals[c * n : (c + 1) * n], ok[c * n : (c + 1) * n], e, sigma)
        for c, e in enumerate(eps)
    ]


def _score_from(vals, ok, eps, sigma):
    """The estimate from one design's 2 pairs runs: f(+eps) first, then f(-eps)."""
    pairs, P = eps.shape
    f_plus, f_minus = vals[:pairs], vals[pairs:]
    good = ok[:pairs] & ok[pairs:]
    per_pair = ((f_plus - f_minus) / (2.0 * sigma))[:, None] * eps  # (pairs, P)
    per_pair, pair_mean = per_pair[good], 0.5 * (f_plus + f_minus)[good]
    k = max(int(good.sum()), 1)

    def sd(x):
        if k < 2:
            return np.full(x.shape[1:], np.nan)
        return np.std(x, axis=0, ddof=1) / np.sqrt(k)

    return {
        "value": float(np.mean(pair_mean)) if good.any() else np.nan,
        "value_se": float(sd(pair_mean[:, None])[0]),
        "grad": np.mean(per_pair, axis=0) if good.any() else np.full(P, np.nan),
        "grad_se": sd(per_pair),
        "per_pair": per_pair,
        "simulations": 2 * pairs,
        "failed": int(np.sum(~ok)),
    }


@functools.lru_cache(maxsize=16)
def _scene_fn(n: int, config: int, fixed: tuple):
    """One scene builder object per kind, so `measure_grad` compiles once."""
    fixed = dict(fixed)
    return lambda **kw: paper_scene(n, config, **fixed, **kw)


def _pathwise_estimate(prob: _Problem, theta: np.ndarray, pairs: int, seed):
    """Ensemble mean of pathwise derivatives df/dtheta at the antithetic designs.

    Uses `pidjax.measure_grad` (forward mode), one run per design: the
    derivative of the numerical solution through every impact.
    """
    from ._gradients import DIFFERENTIABLE_MEASURES, measure_grad

    if prob.name not in DIFFERENTIABLE_MEASURES:
        raise ValueError(
            f"objective: the pathwise estimator needs one of {DIFFERENTIABLE_MEASURES}, "
            f"got {prob.name!r}"
        )
    P = theta.size
    eps = _normals(seed, (pairs, P))
    th = np.concatenate([theta + prob.sigma * eps, theta - prob.sigma * eps])
    designs = np.clip(np.exp(th), *prob.clip_range())
    keep = ("t_end", "tol", "fs", "t0", "max_steps", "entry_fraction", "dtmin")
    kw = {k: v for k, v in prob.run_kw.items() if k in keep}
    scene_fn = _scene_fn(prob.n, prob.config, prob.fixed)
    vals, grads, ok = [], [], []
    for d in designs:
        g = measure_grad(
            scene_fn, dict(zip(prob.params, d.tolist())), F0=prob.F0,
            measures=[prob.name], **kw,
        )  # fmt: skip
        vals.append(float(g.values[prob.name]))
        # df/dtheta = p df/dp (theta = log p).
        grads.append(
            [float(g.grads[prob.name][k]) * d[i] for i, k in enumerate(prob.params)]
        )
        ok.append(bool(g.ok) and np.all(np.isfinite(grads[-1])))
    vals, grads, ok = np.array(vals), np.array(grads), np.array(ok)
    good = ok[:pairs] & ok[pairs:]
    pair_grad = (0.5 * (grads[:pairs] + grads[pairs:]))[good]
    pair_val = (0.5 * (vals[:pairs] + vals[pairs:]))[good]
    k = int(good.sum())

    def sd(x):
        return (
            np.std(x, axis=0, ddof=1) / np.sqrt(k)
            if k > 1
            else np.full(x.shape[1:], np.nan)
        )

    return {
        "value": float(np.mean(pair_val)) if k else np.nan,
        "value_se": float(sd(pair_val[:, None])[0]),
        "grad": np.mean(pair_grad, axis=0) if k else np.full(P, np.nan),
        "grad_se": sd(pair_grad),
        "per_pair": pair_grad,
        "per_sample": grads,
        "simulations": 2 * pairs,
        "failed": int(np.sum(~ok)),
    }


def smoothed_gradient(
    scene_kind,
    design,
    *,
    objective: str = "r_pid",
    params=("d0",),
    F0: float = 5e3,
    sigma: float = 0.05,
    pairs: int = 8,
    seed: int = 0,
    fixed: dict | None = None,
    estimator: str = "score",
    t_end: float = 10.0,
    tol: float = 1e-9,
    **run_kw,
) -> dict:
    """Estimate of the gradient of J from antithetic pairs of designs.

    Two estimators of the same quantity, on the same designs:

    - "score" (default): `(f(+) - f(-)) eps / (2 sigma)` per pair, forward
      runs only (`run_lanes`); variance bounded by Var f / sigma^2.
    - "pathwise": the ensemble mean of `df/dtheta` at the same designs, from
      `pidjax.measure_grad` (forward-mode derivative through every impact);
      unbiased only while f is differentiable along the paths, its variance
      grows with the horizon like the Lyapunov exponential.

    Args:
        scene_kind, objective, params, F0, sigma, seed, fixed, t_end, tol,
            **run_kw: as `smoothed_objective`.
        design: parameter values (P,) [m].
        pairs: antithetic pairs (2 * pairs runs).
        estimator: "score" or "pathwise".

    Returns:
        dict: `grad` (P,) the estimate of dJ/d(log p) [unit of the measure]
        (divide by p for dJ/dp [unit/m]), `grad_se` (P,) its standard
        error, `per_pair` (pairs, P) the single-pair estimates, `value` and
        `value_se` (J from the same runs), `simulations`, `failed`.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> g = pidjax.smoothed_gradient(1, [4e-4], F0=100.0, pairs=1, t_end=1.0)
        >>> g["grad"].tolist()  # no impact at 100 N: flat
        [0.0]
    """
    P = len(_check_params(_scene_kind(scene_kind)[0], params))
    design = np.asarray(design, dtype=float).reshape(P)
    prob = _Problem(
        scene_kind,
        objective=objective,
        params=params,
        F0=F0,
        sigma=sigma,
        bounds=_design_box(design[None]),
        fixed=fixed,
        run_kw=dict(t_end=t_end, tol=tol, **run_kw),
    )
    if pairs < 1:
        raise ValueError(f"pairs must be >= 1, got {pairs!r}")
    if estimator == "score":
        return _score_estimate(prob, np.log(design), pairs, seed)
    if estimator == "pathwise":
        return _pathwise_estimate(prob, np.log(design), pairs, seed)
    raise ValueError(f"estimator must be 'score' or 'pathwise', got {estimator!r}")


# --------------------------------------------------------------------------
# The optimizer.


def _plain(x):
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, np.generic):
        return _plain(x.item())
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


@dataclasses.dataclass
class DesignHistory:
    """The record of `optimize_container`: one row per optimizer step.

    Attributes:
        objective: name of the measure; `maximize`: its sense.
        params: parameter names; `bounds` (P, 2) their box [m].
        design: (steps, P) the design evaluated at each step [m].
        value: (steps,) the estimate of J there (mean of the step's runs)
            [unit of the measure]; `value_se` its standard error.
        grad: (steps, P) the estimate of dJ/d(log p) [unit]; `grad_se` its
            standard error; `grad_norm` (steps,) its Euclidean norm.
        simulations: (steps,) cumulative number of runs, every ensemble
            member and antithetic sample counted; `failed` (steps,) the
            cumulative count of failed runs (left out of the estimates).
        final: (P,) the design after the last update [m].
        settings: the study's settings (scene kind, F0, sigma, pairs, run).
        wall_time_s: wall time of the loop [s].
        sigma: (steps,) the smoothing scatter (std of log p) [-] each step's
            runs used: `settings["sigma"]` throughout unless `optimize_container`
            got a `sigma_schedule`; None in histories written before it existed.
        chains: None for a single chain; else one dict per chain of a
            multi-chain run: its `seed`, `design` (steps, P) [m], `value`
            (steps,), `final` (P,) [m], and the `score` (mean value over its
            last `select_last` steps) and `score_se` the selection compared.
            The rows above are those of the chain `selected`; `simulations`
            and `failed` count every chain's runs.
        selected: index of the chain the rows above belong to (0 for one).
        answer: None, or the re-measurement at `final` (`optimize_container`'s
            `verify`): `design` (P,) [m], `value` and `value_se` (J there, from
            fresh runs) [unit of the measure], `grad` and `grad_se` (P,)
            dJ/d(log p) there [unit], `simulations`, `failed`, `seed`, and the
            `convergence` verdict of `convergence()`.
    """

    objective: str
    maximize: bool
    params: tuple
    bounds: np.ndarray
    design: np.ndarray
    value: np.ndarray
    value_se: np.ndarray
    grad: np.ndarray
    grad_se: np.ndarray
    grad_norm: np.ndarray
    simulations: np.ndarray
    failed: np.ndarray
    final: np.ndarray
    settings: dict
    wall_time_s: float = 0.0
    sigma: np.ndarray | None = None
    chains: list | None = None
    selected: int = 0
    answer: dict | None = None

    def averaged(self, last: int) -> np.ndarray:
        """Geometric mean of the last `last` evaluated designs [m].

        Iterate averaging (Polyak-Ruppert): with noisy gradients the iterates
        of a constant or slowly decaying step size scatter about the optimum;
        their mean in log p is a steadier answer than the last one.
        """
        last = max(1, min(int(last), len(self.value)))
        return np.exp(np.mean(np.log(self.design[-last:]), axis=0))

    def convergence(self, last: int | None = None, z: float = 2.0) -> dict:
        """Whether the run converged: gradient significance and recent change.

        The gradient is the one re-measured at `final` (`answer`) if there is
        one, else the mean of the last `last` steps' estimates (standard
        error: the root sum of their squared errors / `last`). A component is
        significant if |grad / se| > `z`, unless the design sits on that
        box wall (within sigma / 4 in log) and the gradient points out of the
        box: the optimum of the box is on its wall. The design has settled
        if it moved less than sigma (the smoothing's relative scatter, the
        scale J resolves) over the last `last` updates.

        Args:
            last: steps looked at (default `settings["select_last"]`, or a
                third of the steps; at least 1).
            z: significance threshold on |grad| / se [-].

        Returns:
            dict: `verdict` (text), `converged` (bool; False where the
            gradient has no standard error), `last_steps`, `grad_from`
            ("answer" or "last steps"), `grad`, `grad_se`, `grad_z` (P,)
            [unit of the measure, -], `significant` (P,) bools, `at_wall`
            (P,) "lo" / "hi" / None, `design_change` (P,) |log| change over
            the last steps [-], `value_trend` and `value_trend_se` (mean of
            the later half of the last steps' values minus the earlier
            half's) [unit of the measure], `sigma` [-].
        """
        n = len(self.value)
        if last is None:
            last = self.settings.get("select_last") or max(1, n // 3)
        last = int(max(1, min(last, n)))
        sigma = float(self.settings.get("sigma", np.nan))
        if self.answer is not None:
            g = np.asarray(self.answer["grad"], dtype=float)
            se = np.asarray(self.answer["grad_se"], dtype=float)
            source = "answer"
        else:
            g = np.nanmean(self.grad[-last:], axis=0)
            se = np.sqrt(np.nansum(np.asarray(self.grad_se[-last:]) ** 2, axis=0)) / last
            source = "last steps"
        with np.errstate(divide="ignore", invalid="ignore"):
            gz = np.where(g == 0, 0.0, g / se)  # an exactly flat J: z = 0
        up = 1.0 if self.maximize else -1.0  # the direction that improves J
        log_p, (lo, hi) = np.log(self.final), np.log(np.asarray(self.bounds)).T
        wall = [
            "lo" if lp - a < sigma / 4 else "hi" if b - lp < sigma / 4 else None
            for lp, a, b in zip(log_p, lo, hi)
        ]
        outward = np.array(
            [(w == "hi" and up * gi > 0) or (w == "lo" and up * gi < 0)
             for w, gi in zip(wall, g)]
        )  # fmt: skip
        significant = (np.abs(gz) > z) & ~outward
        change = np.abs(log_p - np.log(self.design[-last]))
        v = np.asarray(self.value[-last:], dtype=float)
        vse = np.asarray(self.value_se[-last:], dtype=float)
        half = len(v) // 2
        if half >= 1:
            a, b = v[: len(v) - half], v[len(v) - half :]
            trend = float(np.nanmean(b) - np.nanmean(a))
            trend_se = float(
                np.sqrt(np.nansum(vse[len(v) - half :] ** 2) / half**2
                        + np.nansum(vse[: len(v) - half] ** 2) / (len(v) - half) ** 2)
            )  # fmt: skip
        else:
            trend, trend_se = np.nan, np.nan
        names = list(self.params)
        if not np.all(np.isfinite(gz) | outward):
            verdict = (
                "undetermined: the gradient has no standard error (one antithetic "
                "pair, or failed runs); re-measure with more pairs"
            )
            converged = False
        elif significant.any():
            parts = ", ".join(f"{p}: z = {zi:+.1f}" for p, zi, s_ in
                              zip(names, gz, significant) if s_)  # fmt: skip
            verdict = f"not converged: the gradient is still significant ({parts})"
            converged = False
        elif np.any(change > sigma):
            parts = ", ".join(f"{p}: {100 * c:.0f} %" for p, c in zip(names, change))
            verdict = (
                f"not converged: the design still moves ({parts} over the last {last} "
                f"steps, more than sigma = {100 * sigma:g} %)"
            )
            converged = False
        else:
            verdict = (
                f"converged: no significant gradient (|z| <= {z:g}) and the design "
                f"moved less than sigma = {100 * sigma:g} % over the last {last} steps"
            )
            converged = True
            walls = [f"{p} on the {'upper' if w == 'hi' else 'lower'} wall"
                     for p, w in zip(names, wall) if w]  # fmt: skip
            if walls:
                verdict += f"; {', '.join(walls)} of the box: the optimum may lie beyond"
        return {
            "verdict": verdict,
            "converged": converged,
            "last_steps": last,
            "grad_from": source,
            "grad": g,
            "grad_se": se,
            "grad_z": gz,
            "significant": significant,
            "at_wall": wall,
            "design_change": change,
            "value_trend": trend,
            "value_trend_se": trend_se,
            "sigma": sigma,
        }

    def to_dict(self) -> dict:
        """Plain Python values (lists, floats; NaN as None), ready for JSON."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def save(self, path, *, complete: bool = True, planned: int | None = None) -> Path:
        """Write the history as JSON (atomically: temporary file, then rename).

        `complete=False` marks a history written while the optimizer runs:
        the file says `"complete": false` and how many of the `planned`
        steps it holds, so a run interrupted after it reads as partial.
        """
        path = Path(path)
        body = self.to_dict()
        body["complete"] = bool(complete)
        body["steps_done"] = len(self.value)
        if planned is not None:
            body["steps_planned"] = int(planned)
        _atomic.write_text(path, json.dumps(body, indent=1))
        return path

    @classmethod
    def load(cls, path) -> DesignHistory:
        """Read a history written by `save`."""
        d = json.loads(Path(path).read_text())
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name not in d and f.default is not dataclasses.MISSING:
                continue  # a field added later (e.g. sigma): keep its default
            v = d[f.name]
            if f.name == "params":
                v = tuple(v)
            elif f.name == "chains" and v is not None:
                v = [
                    {k: np.asarray(x, dtype=float) if isinstance(x, list) else x
                     for k, x in c.items()}
                    for c in v
                ]  # fmt: skip
            elif isinstance(v, list):
                v = np.asarray(v, dtype=float)  # None (NaN in the file) -> nan
            kw[f.name] = v
        return cls(**kw)


def _sigma_schedule(schedule, sigma: float, steps: int) -> np.ndarray:
    """The smoothing scatter per step (steps,) [-]; ValueError if not in (0, 1]."""
    if schedule is None:
        return np.full(steps, sigma)
    if callable(schedule):
        vals = [schedule(k) for k in range(steps)]
    elif isinstance(schedule, str):
        raise ValueError(
            f"sigma_schedule must be a sequence or a callable, got {schedule!r}"
        )
    else:
        vals = schedule
    try:
        vals = np.asarray(vals, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"sigma_schedule must give numbers, got {schedule!r}") from None
    if vals.shape != (steps,):
        raise ValueError(
            f"sigma_schedule must give one value per step ({steps}), got {vals.size}"
        )
    if not np.all(np.isfinite(vals)) or np.any(vals <= 0) or np.any(vals > 1):
        raise ValueError(
            "sigma_schedule values must be relative scatters in (0, 1], "
            f"got {vals.tolist()}"
        )
    return vals


def _chain_score(values, last):
    """A chain's score: mean [unit of J] and standard error of its last `last`
    step values (each an independent estimate of J near its final design)."""
    v = np.asarray(values, dtype=float)[-last:]
    v = v[np.isfinite(v)]
    if v.size == 0:
        return np.nan, np.nan
    se = np.std(v, ddof=1) / np.sqrt(v.size) if v.size > 1 else np.nan
    return float(np.mean(v)), float(se)


def _select_chain(scores, maximize: bool) -> int:
    """Index of the best finite score (0 if none is finite)."""
    s = np.asarray(scores, dtype=float)
    if not np.any(np.isfinite(s)):
        return 0
    return int(np.nanargmax(s) if maximize else np.nanargmin(s))


def _tri(x):
    """Unit triangle wave: x on [0, 1], mirrored at every integer; slope +-1."""
    return jnp.abs(jnp.mod(x + 1.0, 2.0) - 1.0)


def optimize_container(
    scene_kind,
    *,
    objective="r_pid",
    params=("d0",),
    F0: float = 5e3,
    optimizer=None,
    steps: int = 20,
    maximize: bool = True,
    start=None,
    bounds=None,
    fixed: dict | None = None,
    sigma: float = 0.05,
    sigma_schedule=None,
    pairs: int = 4,
    seed: int = 0,
    chains: int = 1,
    spread: float = 0.0,
    select_last: int | None = None,
    verify: int = 0,
    progress: bool | None = None,
    out=None,
    t_end: float = 10.0,
    tol: float = 1e-9,
    **run_kw,
) -> DesignHistory:
    """Optimize container parameters for a smoothed measure with an optax optimizer.

    Each step estimates J and its gradient at the current design with
    `pairs` antithetic pairs of runs (the score estimator of the module
    docstring; 2 * pairs simulations, fresh perturbations every step) and
    applies one optimizer update to the unconstrained variables `u`, mapped
    onto the box by a reflection at its walls (module docstring): every
    design stays in the box `bounds`, so clearances stay positive and
    granules inside; inside the box, `u = log p`.

    Compilation: the simulations of every step are one `run_lanes` batch of
    the same shape, whose compiled runner is cached and traced once
    (`eqx.debug.assert_max_traces`); the optimizer update is one jitted
    function, also asserted to be traced once. The loop itself is Python, on
    purpose: a step costs seconds of simulation against microseconds of
    dispatch, and the loop can show progress, write the history after every
    step and spread each step's runs over all devices (`run_lanes`).

    Args:
        scene_kind: `n_granules` or `(n_granules, config)` of `paper_scene`.
        objective: a key of `pidjax.metrics` (e.g. "r_pid" [%],
            "bandwidth_ps" [rad/s]) or a callable of the `run_lanes` outputs.
        params: names of the design parameters, from ("d0", "dv").
        F0: shock amplitude [N].
        optimizer: an `optax.GradientTransformation` acting on `u` (default
            `optax.adam(0.1)`: steps of about 10 % in the design).
        steps: optimizer steps.
        maximize: maximize (default) or minimize J.
        start: initial design (P,) [m] (default: the paper's values, clipped
            into the box).
        bounds: box (P, 2) or {name: (lo, hi)} [m] (default: paper value / 8
            to paper value x 4).
        fixed: values [m] of parameters held fixed (others: the paper's).
        sigma: relative scatter of the smoothing (std of log p) [-]: the
            objective J, and the box check (the box widened by 4 sigma must
            hold valid scenes).
        sigma_schedule: None (every step uses `sigma`), or the scatter [-] per
            step, each in (0, 1]: a sequence of `steps` values or a callable
            `step -> sigma` (step = 0 ... steps - 1). Continuation: a larger
            scatter early smooths J more (a flatter landscape, fewer local
            maxima, a gradient of higher signal-to-noise), and the last steps
            at `sigma` optimize J itself. Samples of a larger scatter are
            clipped to the range checked for `sigma` (the box widened by
            4 sigma), so the early steps follow the gradient of the clipped,
            wider smoothing. `DesignHistory.sigma` records the value per step.
        pairs: antithetic pairs per step (and chain).
        seed: seed of the perturbations.
        chains: independent chains run side by side from `start`, each with
            its own perturbations (chain 0 those of a single-chain run with
            this `seed`) and its own optimizer state; every step's runs of
            all chains are one batch. The answer is the chain whose step
            values over its last `select_last` steps have the best mean:
            those values cost no extra runs, and they tell apart chains
            that ended in different basins of a multimodal J (a local
            optimizer from one start reaches one basin; several noisy
            chains reach several, and the comparison keeps the best). A
            run costs `chains` x 2 x `pairs` x `steps` simulations.
        spread: the chains' starts [-]: chain c (of K > 1) starts at `start`
            scaled by exp(spread (2 c / (K - 1) - 1)), every parameter by the
            same factor, mirrored into the box (0: all at `start`). Like a
            Nelder-Mead simplex about its start, it makes chains started
            in a valley between two maxima begin on either side of it.
        select_last: steps whose values score a chain (default steps // 3);
            they should lie where the schedule has reached `sigma`.
        verify: antithetic pairs that re-measure J and its gradient at the
            final design after the last update, with perturbations of their
            own (2 * verify more simulations; 0: none). The answer, with the
            `convergence()` verdict, goes to `DesignHistory.answer`.
        progress: show a progress bar on stderr: True / False; None (default)
            only if stderr is a terminal, so logs and notebook outputs stay clean.
        out: write the history here as JSON after every step (None: do not).
        t_end, tol, **run_kw: passed to `run_lanes` (horizon [s], ...).

    Returns:
        A `DesignHistory`.

    Raises:
        ValueError: unknown scene kind, parameter or objective; bad bounds,
            start, sigma, sigma_schedule, pairs, steps, chains, spread or
            select_last; a box whose widened corners are not valid scenes.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> h = pidjax.optimize_container(1, objective="r_pid", F0=100.0, steps=2,
        ...                               pairs=1, t_end=1.0, progress=False)
        >>> h.simulations.tolist()  # two runs per step
        [2.0, 4.0]
    """
    import optax

    prob = _Problem(
        scene_kind,
        objective=objective,
        params=params,
        F0=F0,
        sigma=sigma,
        bounds=bounds,
        fixed=fixed,
        run_kw=dict(t_end=t_end, tol=tol, **run_kw),
    )
    if steps < 1 or pairs < 1:
        raise ValueError(
            f"steps and pairs must be >= 1, got steps={steps!r}, pairs={pairs!r}"
        )
    if int(chains) != chains or chains < 1:
        raise ValueError(f"chains must be an integer >= 1, got {chains!r}")
    chains = int(chains)
    select_last = max(1, steps // 3) if select_last is None else select_last
    if int(select_last) != select_last or not 1 <= select_last <= steps:
        raise ValueError(
            f"select_last must be an integer in [1, steps={steps}], got {select_last!r}"
        )
    select_last = int(select_last)
    spread = float(spread)
    if not np.isfinite(spread) or spread < 0:
        raise ValueError(f"spread must be a finite log-scale >= 0 [-], got {spread!r}")
    if spread > 0 and chains == 1:
        raise ValueError("spread spreads the starts of chains: it needs chains > 1")
    if isinstance(verify, bool) or int(verify) != verify or verify < 0:
        raise ValueError(f"verify must be an integer >= 0 (pairs), got {verify!r}")
    sigmas = _sigma_schedule(sigma_schedule, prob.sigma, steps)
    P = len(prob.params)
    start_from = "given" if start is not None else "paper"
    if start is None:
        start = [_paper_value(prob.n, p) for p in prob.params]
    start = np.asarray(start, dtype=float).reshape(-1)
    if start.shape != (P,) or not np.all(np.isfinite(start)) or np.any(start <= 0):
        raise ValueError(f"start must be {P} positive lengths [m], got {start!r}")
    lo, hi = np.log(prob.bounds[:, 0]), np.log(prob.bounds[:, 1])
    start = np.clip(np.log(start), lo, hi)
    optimizer = optax.adam(0.1) if optimizer is None else optimizer
    sign = -1.0 if maximize else 1.0
    lo_j, hi_j = jnp.asarray(lo), jnp.asarray(hi)

    def theta_of(u):
        return lo_j + (hi_j - lo_j) * _tri((u - lo_j) / (hi_j - lo_j))

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def update(u, opt_state, g_theta):
        # Chain rule through the box map; optax minimizes sign * J.
        g_u = sign * g_theta * jax.grad(lambda v: jnp.sum(theta_of(v)))(u)
        updates, opt_state = optimizer.update(g_u, opt_state, u)
        return optax.apply_updates(u, updates), opt_state

    # Chain c starts at the start scaled by exp(spread s_c), s_c evenly in [-1, 1]
    # (every clearance by the same factor), mirrored into the box by theta_of.
    offsets = np.linspace(-1.0, 1.0, chains) if chains > 1 else np.zeros(1)
    us = [jnp.asarray(start + spread * s) for s in offsets]
    states = [optimizer.init(u) for u in us]
    keys = ("design", "value", "value_se", "grad", "grad_se")
    rows = [{k: [] for k in keys} for _ in range(chains)]
    settings = {
        "scene_kind": [prob.n, prob.config],
        "F0": prob.F0,
        "sigma": prob.sigma,
        "sigma_schedule": None if sigma_schedule is None else sigmas.tolist(),
        "pairs": pairs,
        "steps": steps,
        "seed": seed,
        "start": np.exp(start).tolist(),  # [m], in the box; chains spread about it
        "start_from": start_from,  # "paper": paper_scene's values; "given": `start`
        "chains": chains,
        "spread": spread,
        "select_last": select_last,
        "fixed": dict(prob.fixed),
        "optimizer": repr(optimizer)[:200],
        "run": {k: v for k, v in prob.run_kw.items() if isinstance(v, int | float | str)},
    }
    bar = None
    if want_progress(progress):
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, unit="step", desc=f"optimize {prob.name}")
    t_start = time.perf_counter()
    sims, fails = [], []
    hist = None
    for step in range(steps):
        thetas = np.stack([np.asarray(theta_of(u)) for u in us])
        # Chain 0 draws the perturbations of a single-chain run with this seed.
        seeds = [(seed, step) if c == 0 else (seed, step, c) for c in range(chains)]
        ests = _score_estimates(prob, thetas, pairs, seeds, sigma=sigmas[step])
        sims.append((sims[-1] if sims else 0) + sum(e["simulations"] for e in ests))
        fails.append((fails[-1] if fails else 0) + sum(e["failed"] for e in ests))
        for c, est in enumerate(ests):
            g = np.nan_to_num(est["grad"])  # a step whose runs all failed does not move
            us[c], states[c] = update(us[c], states[c], jnp.asarray(g))
            rows[c]["design"].append(np.exp(thetas[c]))
            for k in keys[1:]:
                rows[c][k].append(est[k])
        scores = [_chain_score(r["value"], select_last) for r in rows]
        pick = _select_chain([sc for sc, _ in scores], maximize)
        r = {k: np.array(v) for k, v in rows[pick].items()}
        hist = DesignHistory(
            objective=prob.name,
            maximize=bool(maximize),
            params=prob.params,
            bounds=prob.bounds,
            design=r["design"],
            value=r["value"],
            value_se=r["value_se"],
            grad=r["grad"],
            grad_se=r["grad_se"],
            grad_norm=np.linalg.norm(np.nan_to_num(r["grad"]), axis=1),
            simulations=np.array(sims, dtype=float),
            failed=np.array(fails, dtype=float),
            final=np.exp(np.asarray(theta_of(us[pick]))),
            settings=settings,
            wall_time_s=time.perf_counter() - t_start,
            sigma=sigmas[: step + 1].copy(),
            chains=None
            if chains == 1
            else [
                {
                    "seed": [seed, c],
                    "design": np.array(rc["design"]),
                    "value": np.array(rc["value"]),
                    "final": np.exp(np.asarray(theta_of(us[c]))),
                    "score": sc,
                    "score_se": se,
                }
                for c, (rc, (sc, se)) in enumerate(zip(rows, scores))
            ],
            selected=pick,
        )
        if out is not None:
            hist.save(out, complete=step == steps - 1, planned=steps)
        if bar is not None:
            bar.set_postfix(
                J=f"{ests[pick]['value']:.4g}",
                **{k: f"{v:.4g}" for k, v in zip(prob.params, np.exp(thetas[pick]))},
            )
            bar.update(1)
    if bar is not None:
        bar.close()
    if verify:
        hist.answer = _verify(prob, hist, int(verify), seed)
        if out is not None:
            hist.save(out)
    return hist


def _verify(prob: _Problem, hist: DesignHistory, pairs: int, seed) -> dict:
    """J and its gradient re-measured at `hist.final` from fresh runs."""
    vseed = (seed, 2**31 - 1)  # no step or chain draws these perturbations
    est = _score_estimate(prob, np.log(hist.final), pairs, vseed)
    hist.answer = {
        "design": np.asarray(hist.final, dtype=float),
        "value": est["value"],
        "value_se": est["value_se"],
        "grad": est["grad"],
        "grad_se": est["grad_se"],
        "simulations": est["simulations"],
        "failed": est["failed"],
        "seed": list(vseed),
    }
    hist.answer["convergence"] = hist.convergence()
    return hist.answer
