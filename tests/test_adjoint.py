"""Reverse mode's adjoint (`pidjax.CheckpointAdjoint`) against forward mode.

`CheckpointAdjoint` changes only how the inner loop that writes a step's
samples is checkpointed. Where its backward pass must recompute (steps that
write more samples than that loop keeps checkpoints), its derivative must
still be forward mode's on the same step grid, to round-off.
"""

import jax
import jax.numpy as jnp
import pytest

import pidjax
from pidjax._adjoints import CheckpointAdjoint, ForwardAdjoint
from pidjax._integrate import _solve_ad

T = 0.02  # s: 1 granule, 5 kN, a few impacts
N_SAMPLES = 4001  # 5 us apart: many samples per step


def _value(d0, adjoint):
    dt = jnp.result_type(float)
    sol = _solve_ad(
        pidjax.paper_scene(1, 1, d0=d0),
        jnp.asarray(5e3, dt),
        jnp.asarray(1e-3, dt),
        jnp.linspace(0.0, T, N_SAMPLES),
        jnp.asarray(1e-9, dt),
        jnp.asarray(0.05, dt),
        jnp.asarray(1e-14, dt),
        max_steps=4000,
        adjoint=adjoint,
        formulation="impulse",
        # The plain controller: the same grid in both modes, and the test
        # compiles in 53 s against 75 s with event tracking (here, ad hoc).
        track_events=False,
    )
    # Every sample enters, so every sample's cotangent goes through the
    # inner loop's backward pass [m^2 * 1e6].
    return 1e6 * jnp.sum(sol.z**2), sol.stats.steps


@pytest.mark.slow
def test_few_save_checkpoints_give_forward_mode_derivative():
    d0 = jnp.asarray(4e-4)
    rev = jax.value_and_grad(
        lambda d: _value(d, CheckpointAdjoint(checkpoints=4000, save_checkpoints=2)),
        has_aux=True,
    )
    (v_rev, steps), g_rev = jax.jit(rev)(d0)
    fwd = jax.jvp(lambda d: _value(d, ForwardAdjoint())[0], (d0,), (jnp.ones_like(d0),))
    v_fwd, g_fwd = fwd
    # More samples than 3 per accepted step on average: some step writes more
    # than the 2 checkpoints hold, and the recomputation is exercised.
    assert N_SAMPLES > 3 * int(steps)
    assert float(v_rev) == float(v_fwd)
    assert float(g_fwd) != 0.0
    # Measured 7e-13 (forward 205288.349410475, reverse 205288.349410327).
    assert float(g_rev) == pytest.approx(float(g_fwd), rel=1e-10)


def test_bad_save_checkpoints():
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="save_checkpoints"):
            CheckpointAdjoint(save_checkpoints=bad)


@pytest.mark.slow
def test_reverse_mode_default_budget_is_its_checkpoints(monkeypatch):
    # checkpoints=None: one checkpoint per attempt and as many as the step
    # budget, min(max_steps, MAX_CHECKPOINTS), so that equinox need not sort
    # its checkpoint buffer. A run past that budget fails and says why, and
    # explicit checkpoints (recomputing between them) lift it. A small cap
    # here stands in for 2^17: 1 granule over 0.05 s takes ~800 attempts.
    import pidjax._adjoints as adjoints

    monkeypatch.setattr(adjoints, "MAX_CHECKPOINTS", 300)
    scene = pidjax.paper_scene(1, 1)
    kw = dict(F0=5e3, t_end=0.05, tol=1e-9)
    with pytest.raises(RuntimeError, match="reverse mode's step budget: 300"):
        pidjax.simulate(scene, adjoint="reverse", **kw)
    sol = pidjax.simulate(scene, adjoint=CheckpointAdjoint(checkpoints=300), **kw)
    assert bool(sol.ok) and int(sol.stats.steps) > 300
