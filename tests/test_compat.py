"""The adapter to diffrax's and equinox's non-public pieces (`_diffrax_compat`),
on whichever stack is installed (CI runs this file on both)."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pidjax import _diffrax_compat as compat
from pidjax._integrate import INVALID_INPUT, result_name
from pidjax._solver import _EVAL8


def test_result_names_cover_every_diffrax_result():
    names = compat.result_names()
    assert names[0] == "successful"
    for name in ("successful", "max_steps_reached", "dt_min_reached"):
        item = getattr(diffrax.RESULTS, name)
        assert result_name(item) == name
        assert result_name(int(compat.result_code(item))) == name
    assert result_name(INVALID_INPUT) == "invalid_input"
    assert INVALID_INPUT not in names
    assert result_name(INVALID_INPUT + 1).startswith("unknown(")


def test_result_code_under_jit():
    code = jax.jit(lambda: compat.result_code(diffrax.RESULTS.dt_min_reached))()
    assert result_name(int(code)) == "dt_min_reached"


def test_dopri8_dense_output_table_matches_diffrax():
    theirs = np.asarray(diffrax._solver.dopri8._Dopri8Interpolation.eval_coeffs)
    np.testing.assert_array_equal(np.asarray(_EVAL8), theirs)


def _decay(y0, adjoint):
    # y' = -y over [0, 1]: y(1) = y0 e^-1, dy(1)/dy0 = e^-1 (closed form).
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, a: -y),
        diffrax.Tsit5(),
        0.0,
        1.0,
        0.1,
        y0,
        saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, 1.0, 11)),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12),
        adjoint=adjoint,
        max_steps=4096,
    )
    return sol.ys[-1]


def test_forward_mode_loop_differentiates_and_refuses_reverse():
    from pidjax import ForwardAdjoint

    y0 = jnp.asarray(2.0)
    val, tan = jax.jvp(lambda y: _decay(y, ForwardAdjoint()), (y0,), (jnp.asarray(1.0),))
    assert float(val) == pytest.approx(2.0 * np.exp(-1.0), rel=1e-9)
    assert float(tan) == pytest.approx(np.exp(-1.0), rel=1e-9)
    with pytest.raises(Exception, match="forward mode only"):
        jax.grad(lambda y: _decay(y, ForwardAdjoint()))(y0)


@pytest.mark.parametrize("save_checkpoints", [1, 8])
def test_checkpointed_loop_reverse_mode(save_checkpoints):
    from pidjax import CheckpointAdjoint

    adj = CheckpointAdjoint(checkpoints=64, save_checkpoints=save_checkpoints)
    g = jax.grad(lambda y: _decay(y, adj))(jnp.asarray(2.0))
    assert float(g) == pytest.approx(np.exp(-1.0), rel=1e-9)


def test_versions_parsed():
    assert compat.DIFFRAX_VERSION >= (0, 6, 0)
    assert compat.HAS_FORWARD_MODE == (compat.DIFFRAX_VERSION >= (0, 7, 0))


def test_plain_autodiff_of_simulate_raises_and_says_what_to_pass():
    # The fast solve's derivative at contact onsets is wrong; differentiating
    # it must raise, whatever the transform, and name the option to use.
    import pidjax

    scene = pidjax.paper_scene(1, config=3)

    def r_pid(F0):
        sol = pidjax.simulate(scene, F0=F0, t_end=0.02, fs=2000.0)
        return pidjax.metrics(sol)["r_pid"]

    F0 = jnp.asarray(1e3)
    for transform in (jax.grad, jax.jacfwd, lambda f: lambda x: jax.jvp(f, (x,), (x,))):
        with pytest.raises(TypeError, match="adjoint='forward'"):
            transform(r_pid)(F0)
    # Values alone, and derivatives of other inputs, are unaffected.
    assert np.isfinite(float(jax.jit(r_pid)(F0)))
