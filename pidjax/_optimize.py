"""Container design with an optax optimizer on the smoothed objective.

The smoothed objective J and its score-gradient estimator are in
`pidjax._smoothing` (the mathematics in its docstring), the design problem
(scene kind, parameters, box, runs) in `pidjax._design`, the record and its
verdict in `pidjax._design_history`. `optimize_container` feeds the
estimated gradient to an optax optimizer acting on unconstrained variables
`u`, mapped onto the box `[lo, hi]` by the reflection
`theta = log lo + L tri((u - log lo) / L)`, `L = log(hi / lo)`, `tri` the
unit triangle wave (0 at even, 1 at odd integers): the identity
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

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _config
from ._config import RunConfig
from ._design import PARAM_NAMES as PARAM_NAMES
from ._design import _normals as _normals
from ._design import _paper_value
from ._design import _Problem as _Problem
from ._design_history import DesignHistory as DesignHistory
from ._labels import want_progress
from ._smoothing import _score_estimate, _score_estimates
from ._smoothing import smoothed_gradient as smoothed_gradient
from ._smoothing import smoothed_objective as smoothed_objective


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
    tol: float = _config.UNSET,
    config: RunConfig | None = None,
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
        t_end, tol, config, **run_kw: the run settings, as
            `smoothed_objective`.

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
        config=config,
    )
    chains, select_last, spread = _check_loop(steps, pairs, chains, select_last, spread,
                                              verify)  # fmt: skip
    sigmas = _sigma_schedule(sigma_schedule, prob.sigma, steps)
    start, start_from = _start(prob, start)
    optimizer = optax.adam(0.1) if optimizer is None else optimizer
    theta_of, update = _box_update(prob.bounds, optimizer, maximize)
    # Chain c starts at the start scaled by exp(spread s_c), s_c evenly in [-1, 1]
    # (every clearance by the same factor), mirrored into the box by theta_of.
    offsets = np.linspace(-1.0, 1.0, chains) if chains > 1 else np.zeros(1)
    us = [jnp.asarray(start + spread * s) for s in offsets]
    states = [optimizer.init(u) for u in us]
    keys = ("design", "value", "value_se", "grad", "grad_se")
    rows = [{k: [] for k in keys} for _ in range(chains)]
    settings = _settings_record(
        prob, sigma_schedule, sigmas, pairs=pairs, steps=steps, seed=seed, start=start,
        start_from=start_from, chains=chains, spread=spread, select_last=select_last,
        optimizer=optimizer,
    )  # fmt: skip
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
        finals = [np.exp(np.asarray(theta_of(u))) for u in us]
        hist = _history(
            prob, rows, finals, sims, fails, settings, maximize=maximize,
            select_last=select_last, seed=seed, sigmas=sigmas[: step + 1].copy(),
            wall_time_s=time.perf_counter() - t_start,
        )  # fmt: skip
        pick = hist.selected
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


def _box_update(bounds, optimizer, maximize: bool):
    """The reflection `theta_of(u)` onto the box `bounds` (P, 2) [m] in log p
    (module docstring), and the jitted optimizer step `update(u, state,
    dJ/dtheta) -> (u, state)` through it (traced once)."""
    import optax

    lo_j, hi_j = jnp.asarray(np.log(bounds[:, 0])), jnp.asarray(np.log(bounds[:, 1]))
    sign = -1.0 if maximize else 1.0

    def theta_of(u):
        return lo_j + (hi_j - lo_j) * _tri((u - lo_j) / (hi_j - lo_j))

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def update(u, opt_state, g_theta):
        # Chain rule through the box map; optax minimizes sign * J.
        g_u = sign * g_theta * jax.grad(lambda v: jnp.sum(theta_of(v)))(u)
        updates, opt_state = optimizer.update(g_u, opt_state, u)
        return optax.apply_updates(u, updates), opt_state

    return theta_of, update


def _settings_record(
    prob, sigma_schedule, sigmas, *, pairs, steps, seed, start, start_from, chains,
    spread, select_last, optimizer,
) -> dict:  # fmt: skip
    """`DesignHistory.settings`: the study as run (JSON-ready; the start [m])."""
    return {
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


def _check_loop(steps, pairs, chains, select_last, spread, verify):
    """`optimize_container`'s loop settings checked (ValueError naming the
    bad one): chains, select_last (default steps // 3) and spread."""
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
    return chains, select_last, spread


def _start(prob: _Problem, start):
    """The start as log p (P,) clipped into the box, and where it came from
    ("paper": `paper_scene`'s values; "given")."""
    P = len(prob.params)
    start_from = "given" if start is not None else "paper"
    if start is None:
        start = [_paper_value(prob.n, p) for p in prob.params]
    start = np.asarray(start, dtype=float).reshape(-1)
    if start.shape != (P,) or not np.all(np.isfinite(start)) or np.any(start <= 0):
        raise ValueError(f"start must be {P} positive lengths [m], got {start!r}")
    lo, hi = np.log(prob.bounds[:, 0]), np.log(prob.bounds[:, 1])
    return np.clip(np.log(start), lo, hi), start_from


def _history(
    prob, rows, finals, sims, fails, settings, *, maximize, select_last, seed, sigmas,
    wall_time_s,
) -> DesignHistory:  # fmt: skip
    """The `DesignHistory` of the steps so far: the rows of the chain with the
    best score (`_chain_score` over its last `select_last` values), and every
    chain's own record when there are several. `finals`: each chain's design
    after its last update [m]."""
    scores = [_chain_score(r["value"], select_last) for r in rows]
    pick = _select_chain([sc for sc, _ in scores], maximize)
    r = {k: np.array(v) for k, v in rows[pick].items()}
    return DesignHistory(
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
        final=finals[pick],
        settings=settings,
        wall_time_s=wall_time_s,
        sigma=sigmas,
        chains=None
        if len(rows) == 1
        else [
            {
                "seed": [seed, c],
                "design": np.array(rc["design"]),
                "value": np.array(rc["value"]),
                "final": finals[c],
                "score": sc,
                "score_se": se,
            }
            for c, (rc, (sc, se)) in enumerate(zip(rows, scores))
        ],
        selected=pick,
    )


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
