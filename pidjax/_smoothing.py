"""Container design in the chaotic regime: a smoothed objective and its gradient.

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
docs/design.md).
"""

from __future__ import annotations

import functools

import numpy as np

from . import _config
from ._config import RunConfig
from ._design import _check_params, _design_box, _normals, _Problem, _scene_kind
from ._labels import want_progress
from ._paper import paper_scene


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
    tol: float = _config.UNSET,
    config: RunConfig | None = None,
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
        t_end, tol, **run_kw: passed to `run_lanes` (horizon [s], tolerance
            [-], default 1e-9, and other run settings as `pidjax.RunConfig`;
            `mode`, `n_devices`).
        config: a `pidjax.RunConfig` of the run settings (None: the
            defaults); tol and the settings in `run_kw` override it.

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
        config=config,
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
    tol: float = _config.UNSET,
    config: RunConfig | None = None,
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
            config, **run_kw: as `smoothed_objective`.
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
        config=config,
    )
    if pairs < 1:
        raise ValueError(f"pairs must be >= 1, got {pairs!r}")
    if estimator == "score":
        return _score_estimate(prob, np.log(design), pairs, seed)
    if estimator == "pathwise":
        return _pathwise_estimate(prob, np.log(design), pairs, seed)
    raise ValueError(f"estimator must be 'score' or 'pathwise', got {estimator!r}")
