"""Reverse mode's adjoint (`pidjax._gradients.CheckpointAdjoint`) against diffrax's.

`CheckpointAdjoint` changes only how the inner loop that writes a step's
samples is checkpointed, so its derivative must be diffrax's
`RecursiveCheckpointAdjoint`'s to round-off, also where steps write more
samples than that loop keeps checkpoints (then its backward pass recomputes).
"""

import diffrax
import jax
import jax.numpy as jnp
import pytest

import pidjax
from pidjax._gradients import CheckpointAdjoint, _solve_ad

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
    )
    # Every sample enters, so every sample's cotangent goes through the
    # inner loop's backward pass [m^2 * 1e6].
    return 1e6 * jnp.sum(sol.z**2), sol.stats.steps


def test_few_save_checkpoints_give_diffrax_derivative():
    d0 = jnp.asarray(4e-4)
    out = {}
    for name, adjoint in (
        ("light", CheckpointAdjoint(checkpoints=4000, save_checkpoints=2)),
        ("diffrax", diffrax.RecursiveCheckpointAdjoint(checkpoints=4000)),
    ):
        f = jax.value_and_grad(lambda d, a=adjoint: _value(d, a), has_aux=True)
        out[name] = jax.jit(f)(d0)
    (v1, steps), g1 = out["light"]
    (v2, _), g2 = out["diffrax"]
    # More samples than 3 per accepted step on average: some step writes more
    # than the 2 checkpoints hold, and the recomputation is exercised.
    assert N_SAMPLES > 3 * int(steps)
    assert float(v1) == float(v2)
    assert float(g1) != 0.0
    assert float(g1) == pytest.approx(float(g2), rel=1e-11)


def test_bad_save_checkpoints():
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="save_checkpoints"):
            CheckpointAdjoint(save_checkpoints=bad)
