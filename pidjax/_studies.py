"""Studies of the pathwise derivative, kept importable as `pidjax.gradient_growth`.

Not part of the simulator: a study of how the derivatives of
`pidjax._measure_grad` behave on this chaotic system (docs/figures/
gradient_growth.png, the script studies/gradient_growth.py).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._measure_grad import _differentiable_run
from ._metrics import metrics


@eqx.filter_jit
def _growth_point(scene_fn, name, params, F0, t_end, n_samples, tol, rel_steps):
    dtype = jnp.result_type(float)

    def f(x):
        p = dict(params, **{name: x})
        amp = p.pop("F0", F0)
        sol = _differentiable_run(
            scene_fn(**p), F0=amp, t_end=t_end, n_samples=n_samples, tol=tol
        )
        m = metrics(sol)
        return jnp.stack([m["r_pid"], m["bandwidth_ps"]]), (sol.stats.impacts, sol.ok)

    x0 = jnp.asarray(params[name], dtype)
    val, tan, (impacts, ok) = jax.jvp(f, (x0,), (jnp.ones_like(x0),), has_aux=True)
    fds = []
    for r in rel_steps:
        h = jnp.abs(x0) * r
        fds.append((f(x0 + h)[0] - f(x0 - h)[0]) / (2 * h))
    return val, tan, jnp.stack(fds), impacts, ok


def gradient_growth(
    horizons,
    *,
    scene_fn=None,
    params=None,
    name: str = "d0",
    F0=5e3,
    n_samples: int = 2001,
    tol=1e-9,
    rel_steps=(1e-5, 1e-7),
):
    """How the pathwise derivative grows with the horizon (the chaos argument).

    For each horizon T: `r_pid` and `bandwidth_ps` over [0, T] (n_samples
    samples: one compilation for every T), their forward-mode derivatives in
    `name`, central differences at the relative steps `rel_steps`, and the
    impact count. Where the dynamics is smooth all agree; past a few
    Lyapunov times the pathwise derivative grows exponentially and the
    differences stop converging.

    Args:
        horizons: horizons [s].
        scene_fn: scene from the parameters other than F0 (default 1 granule,
            Config 1: `lambda d0: paper_scene(1, 1, d0=d0)`).
        params: parameter values (default {"d0": 4e-4}).
        name: the parameter differentiated.
        F0: shock amplitude [N] (unless params has "F0").
        n_samples: samples per run.
        tol: solver tolerance.
        rel_steps: relative steps of the central differences.

    Returns:
        dict of numpy arrays: "horizon" (T,), "value" (T, 2), "pathwise"
        (T, 2), "fd" (T, len(rel_steps), 2), "impacts" (T,), "ok" (T,);
        the last axis is (r_pid [%], bandwidth_ps [rad/s]), derivatives per
        unit of `name`.
    """
    import numpy as np

    if scene_fn is None:
        scene_fn = _default_growth_scene
    params = {"d0": 4e-4} if params is None else dict(params)
    dtype = jnp.result_type(float)
    params = {k: jnp.asarray(v, dtype) for k, v in params.items()}
    out = {k: [] for k in ("value", "pathwise", "fd", "impacts", "ok")}
    for T in horizons:
        val, tan, fd, imp, ok = _growth_point(
            scene_fn, name, params, F0, jnp.asarray(T, dtype), n_samples,
            jnp.asarray(tol, dtype), tuple(rel_steps),
        )  # fmt: skip
        for k, v in zip(out, (val, tan, fd, imp, ok)):
            out[k].append(np.asarray(v))
    res = {k: np.stack(v) for k, v in out.items()}
    res["horizon"] = np.asarray(horizons, dtype=float)
    return res


def _default_growth_scene(d0):
    from ._paper import paper_scene

    return paper_scene(1, 1, d0=d0)
