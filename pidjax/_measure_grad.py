"""Pathwise derivatives of the paper's measures through the solve.

What is differentiated. `simulate(..., adjoint="forward" | "reverse")`
returns a `Solution` whose derivative is that of the *numerical* solution,
on its own adaptive step grid (step sizes are excluded from
differentiation), of every output of `pidjax.metrics`, with respect to any
array leaf of the scene (the clearances `d0`, `dv`, the material constants
`E`, `alpha_n`, `mu`, ...) and to the shock amplitude `F0`. Two measures make
that derivative a good one (both measured, see docs/gradients.md):

1. *Impulse-corrected velocities* (`pidjax._impulse`): bounded Jacobians at
   contact onset, where the raw damping force's are ~1e15.
2. *Step ends that move with contact events* (`pidjax._tangent`): on a
   frozen grid the derivative was wrong by 10 %; with them, 1e-4 against
   central differences.

Verified (tests/test_gradients.py, 1e-4 against central differences): 1
granule in d0, F0, E, alpha_n; the 3-granule stack in mu and d0 before the
top granule reaches the ceiling; one 2D granule against walls and ceiling
in d0 and dv (within the differences' own spread, 5e-5, because step ends
carry the tangent of the event ahead: with the last event's, d r_ps / d d0
there is 1.6e-4 off); with the top granule of the stack against the
ceiling, dv to 6e-5 (tested at 5e-4, the central differences' own noise
there; 1.4e-2 before the friction impulses). docs/gradients.md has the
tables. The modes and their costs: `pidjax._adjoints`.

Chaos. The dynamics is chaotic: pathwise derivatives grow exponentially with
the horizon and impact count (`gradient_growth`, docs/figures/
gradient_growth.png); over long horizons they are exact derivatives of a
function that is useless to optimise. Use them where the objective is
smooth (short horizons, few impacts), or average over an ensemble.

Public: `measure_grad`, `measure_fn`, `MeasureGrad`,
`DIFFERENTIABLE_MEASURES`, and `simulate_ad` (deprecated: `simulate` with
`adjoint=`).
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp

from ._adjoints import MODES, adjoint_for
from ._integrate import Solution, simulate
from ._metrics import METRIC_KEYS, metrics

# The float-valued metrics (solver counts have no derivative).
DIFFERENTIABLE_MEASURES = tuple(
    k for k in METRIC_KEYS if k not in ("steps", "rejected_steps", "impacts")
)


def _differentiable_run(scene, *, F0, t_end, mode="forward", checkpoints=None, **kw):
    """`simulate` in AD mode `mode` that never raises on a failed solve (check
    `sol.ok`): what `measure_fn` and the studies run. `kw`: `simulate`'s."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    adjoint = adjoint_for(mode, checkpoints)
    return simulate(scene, F0=F0, t_end=t_end, adjoint=adjoint, throw=False, **kw)


def simulate_ad(
    scene,
    *,
    F0,
    t_end: float,
    mode: str = "forward",
    checkpoints: int | None = None,
    **kw,
) -> Solution:
    """Deprecated: `pidjax.simulate(scene, ..., adjoint=mode, throw=False)`.

    `mode="forward"` is `adjoint="forward"`; `mode="reverse"` is
    `adjoint="reverse"`, or with `checkpoints=k`
    `adjoint=pidjax.CheckpointAdjoint(checkpoints=k)`. The other keywords
    (`t0`, `fs`, `n_samples`, `tol`, `max_steps`, `formulation`,
    `track_events`, `entry_fraction`, `dtmin`) are `simulate`'s, with its
    defaults (the step budget `max_steps` is 4 000 000 where this function
    had 400 000; reverse mode's default budget is 2^17 either way). Never
    raises on a failed solve: check `sol.ok`.

    Returns:
        A `Solution`, as `simulate`.

    Warns:
        DeprecationWarning: always, naming the replacement.
    """
    warnings.warn(
        "pidjax.simulate_ad is deprecated: use pidjax.simulate(scene, ..., "
        f"adjoint={mode!r}, throw=False) (with checkpoints: "
        "adjoint=pidjax.CheckpointAdjoint(checkpoints=...))",
        DeprecationWarning,
        stacklevel=2,
    )
    return _differentiable_run(
        scene, F0=F0, t_end=t_end, mode=mode, checkpoints=checkpoints, **kw
    )


def _check_measures(measures):
    if measures is None:
        return DIFFERENTIABLE_MEASURES
    measures = (measures,) if isinstance(measures, str) else tuple(measures)
    bad = [m for m in measures if m not in DIFFERENTIABLE_MEASURES]
    if bad:
        raise ValueError(
            f"measures {bad} are not differentiable metrics; choose from "
            f"{DIFFERENTIABLE_MEASURES}"
        )
    return measures


def measure_fn(scene_fn, *, F0=None, t_end: float, measures=None, envelope="energy", **kw):
    """A pure function `params -> (measures, aux)` to differentiate or vmap.

    Args:
        scene_fn: builds the scene from the design parameters other than F0,
            called as `scene_fn(**params_without_F0)`, e.g.
            `lambda d0, E: paper_scene(1, 1, d0=d0, E=E)`.
        F0: shock amplitude [N], unless params has an "F0" entry.
        t_end: horizon [s].
        measures: metric keys (default `DIFFERENTIABLE_MEASURES`).
        envelope: passed to `metrics`.
        **kw: `mode` ("forward" or "reverse"), `checkpoints` (reverse mode:
            `CheckpointAdjoint(checkpoints)`) and `simulate`'s keywords (tol,
            fs, n_samples, max_steps, formulation, track_events, t0, ...).

    Returns:
        `f(params) -> (dict measure -> scalar, dict(ok=bool, impacts=int,
        steps=int))`, with `params` a dict of scalars.
    """
    measures = _check_measures(measures)

    def f(params):
        params = dict(params)
        amp = params.pop("F0", F0)
        if amp is None:
            raise ValueError("F0: pass F0= or an 'F0' entry in params")
        sol = _differentiable_run(scene_fn(**params), F0=amp, t_end=t_end, **kw)
        m = metrics(sol, envelope=envelope)
        aux = {"ok": sol.ok, "impacts": sol.stats.impacts, "steps": sol.stats.steps}
        return {k: m[k] for k in measures}, aux

    return f


class MeasureGrad(eqx.Module):
    """Values and derivatives of measures.

    Attributes:
        values: measure -> value (units of `pidjax.metrics`).
        grads: measure -> parameter -> derivative (measure unit per
            parameter unit, e.g. %/m for d r_pid / d d0).
        ok: the solve succeeded (if False, nothing here is meaningful).
        impacts: contact onsets of the run.
        steps: accepted steps.
    """

    values: dict
    grads: dict
    ok: jax.Array
    impacts: jax.Array
    steps: jax.Array


@eqx.filter_jit
def _measure_grad(f, params, mode):
    if mode == "forward":
        vals, jac, aux = _jacfwd_with_value(f, params)
    else:
        vals, vjp, aux = jax.vjp(f, params, has_aux=True)
        jac = {}
        for k in vals:
            ct = {j: jnp.zeros_like(v) for j, v in vals.items()}
            ct[k] = jnp.ones_like(vals[k])
            (jac[k],) = vjp(ct)
    return MeasureGrad(
        values=vals, grads=jac, ok=aux["ok"], impacts=aux["impacts"], steps=aux["steps"]
    )


def _jacfwd_with_value(f, params):
    names = list(params)
    basis = {
        k: jnp.stack(
            [jnp.asarray(i == j, jnp.result_type(float)) for j in range(len(names))]
        )
        for i, k in enumerate(names)
    }

    def jvp(tangent):
        return jax.jvp(lambda p: f(p), (params,), (tangent,), has_aux=True)

    vals, tans, aux = jax.vmap(jvp, out_axes=(None, 0, None))(basis)
    grads = {m: {k: tans[m][i] for i, k in enumerate(names)} for m in vals}
    return vals, grads, aux


def measure_grad(
    scene_fn,
    params: dict,
    *,
    F0=None,
    t_end: float,
    measures=None,
    mode: str = "forward",
    **kw,
) -> MeasureGrad:
    """Values and pathwise derivatives of metrics w.r.t. named design parameters.

    Differentiates `pidjax.metrics(simulate(scene_fn(**params), F0=...,
    adjoint=mode))` (see this module's docstring for what makes the
    derivative a good one). Compiled
    once per (scene_fn object, parameter names, options): reuse the same
    `scene_fn` object to avoid recompiling. A `jax.jacfwd` of your own
    function around `simulate(..., adjoint="forward")` is another
    program (other outputs, other tangents), so JAX compiles it separately:
    the two share no compilation within a process. Across processes,
    `pidjax.enable_compilation_cache` keeps each one on disk (Python >= 3.12
    stack).

    Args:
        scene_fn: builds the scene from the parameters other than "F0", e.g.
            `lambda d0: pidjax.paper_scene(1, 1, d0=d0)` or
            `lambda d0, dv, mu: pidjax.paper_scene(3, 1, d0=d0, dv=dv, mu=mu)`.
        params: dict name -> value (SI), e.g. {"d0": 4e-4, "F0": 5e3}; an
            "F0" entry is the shock amplitude [N], the rest go to scene_fn.
        F0: shock amplitude [N] when params has no "F0".
        t_end: horizon [s].
        measures: metric keys, default every float metric
            (`DIFFERENTIABLE_MEASURES`).
        mode: "forward" (jvp per parameter: best for 1-2 parameters;
            checked against central differences) or "reverse" (one backward
            pass per measure, one checkpoint per step attempt by default,
            within a step budget of at most 2^17 attempts (`simulate`'s
            `adjoint`);
            agrees with forward mode to the step grid's noise, see the
            module docstring).
        **kw: checkpoints (reverse mode), envelope (to `metrics`) and
            `simulate`'s keywords: tol, fs, max_steps, track_events,
            formulation, t0, ...

    Returns:
        A `MeasureGrad`: `values[m]`, `grads[m][p]`, `ok`, `impacts`, `steps`.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> scene_fn = lambda d0: pidjax.paper_scene(1, 1, d0=d0)
        >>> g = pidjax.measure_grad(scene_fn, {"d0": 4e-4, "F0": 5e3}, t_end=0.05,
        ...                         measures=["r_pid"])
        >>> bool(g.ok), sorted(g.grads["r_pid"])
        (True, ['F0', 'd0'])
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    envelope = kw.pop("envelope", "energy")
    dtype = jnp.result_type(float)
    params = {k: jnp.asarray(v, dtype) for k, v in params.items()}
    F0 = None if F0 is None else jnp.asarray(F0, dtype)  # traced: no recompile per F0
    f = _MeasureFn(
        scene_fn,
        F0,
        float(t_end),
        _check_measures(measures),
        envelope,
        tuple(sorted(dict(kw, mode=mode).items())),
    )
    return _measure_grad(f, params, mode)


class _MeasureFn(eqx.Module):
    """`measure_fn` as a hashable module, so `filter_jit` caches it."""

    scene_fn: object = eqx.field(static=True)
    F0: object
    t_end: float = eqx.field(static=True)
    measures: tuple = eqx.field(static=True)
    envelope: str = eqx.field(static=True)
    options: tuple = eqx.field(static=True)

    def __call__(self, params):
        f = measure_fn(
            self.scene_fn, F0=self.F0, t_end=self.t_end, measures=self.measures,
            envelope=self.envelope, **dict(self.options),
        )  # fmt: skip
        return f(params)
