"""`simulate`'s one signature: `adjoint=` for the differentiable solves, the
deprecated `simulate_ad` and `differentiable=`, and the event-time root of the
step control against its closed form. No solve is compiled here: the
forwarding is checked on the arguments that reach the solves."""

import jax.numpy as jnp
import numpy as np
import pytest

import pidjax
import pidjax._integrate as integrate
import pidjax._measure_grad as measure_grad
from pidjax._adjoints import CheckpointAdjoint, ForwardAdjoint
from pidjax._controller import first_root


@pytest.fixture
def calls(monkeypatch):
    """Record the differentiable solves `simulate` would run."""
    seen = []

    def fake(scene, **kw):
        seen.append(kw)
        return "solution"

    monkeypatch.setattr(integrate, "_simulate_adjoint", fake)
    return seen


SCENE = pidjax.paper_scene(1, 3)


def test_adjoint_strings_select_the_adjoints(calls):
    assert pidjax.simulate(SCENE, F0=1e3, t_end=0.2, adjoint="forward") == "solution"
    pidjax.simulate(SCENE, F0=1e3, t_end=0.2, adjoint="reverse")
    custom = CheckpointAdjoint(checkpoints=64)
    pidjax.simulate(SCENE, F0=1e3, t_end=0.2, adjoint=custom)
    assert isinstance(calls[0]["adjoint"], ForwardAdjoint)
    assert isinstance(calls[1]["adjoint"], CheckpointAdjoint)
    assert calls[1]["adjoint"].checkpoints is None  # one per attempt, sized later
    assert calls[2]["adjoint"] is custom
    # One set of defaults: simulate's, whatever the mode.
    for kw in calls:
        assert kw["max_steps"] == 4_000_000 and kw["n"] == 401
        assert kw["tol"] == 1e-9 and kw["t0"] == 1e-3 and kw["throw"] is True


def test_simulate_ad_is_a_deprecated_wrapper(calls):
    with pytest.warns(DeprecationWarning, match=r"simulate\(scene, \.\.\., adjoint="):
        pidjax.simulate_ad(SCENE, F0=1e3, t_end=0.2, mode="reverse", checkpoints=300)
    with pytest.warns(DeprecationWarning, match="pidjax.simulate_ad is deprecated"):
        pidjax.simulate_ad(SCENE, F0=1e3, t_end=0.2, n_samples=101, tol=1e-10)
    rev, fwd = calls
    assert isinstance(rev["adjoint"], CheckpointAdjoint)
    assert rev["adjoint"].checkpoints == 300 and rev["throw"] is False
    assert isinstance(fwd["adjoint"], ForwardAdjoint)
    assert fwd["n"] == 101 and fwd["tol"] == 1e-10 and fwd["throw"] is False
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="mode"):
        pidjax.simulate_ad(SCENE, F0=1e3, t_end=0.2, mode="sideways")


def test_differentiable_is_deprecated_for_adjoint(calls):
    with pytest.warns(DeprecationWarning, match=r"adjoint='forward'"):
        pidjax.simulate(SCENE, F0=1e3, t_end=0.2, differentiable="forward")
    assert isinstance(calls[0]["adjoint"], ForwardAdjoint)
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="not both"):
        pidjax.simulate(
            SCENE, F0=1e3, t_end=0.2, differentiable="forward", adjoint="forward"
        )


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        (dict(adjoint="sideways"), "adjoint must be one of"),
        (dict(adjoint=3), "adjoint must be"),
        (dict(adjoint="forward", solver="lawson8"), "solver='lawson5'"),
        (dict(adjoint="forward", formulation="raw"), "formulation must be"),
        (dict(formulation="impulse"), "apply to differentiable solves"),
        (dict(track_events=False), "apply to differentiable solves"),
        (dict(n_samples=1), "n_samples"),
    ],
)
def test_bad_adjoint_arguments(calls, kw, message):
    with pytest.raises(ValueError, match=message):
        pidjax.simulate(SCENE, F0=1e3, t_end=0.2, **kw)
    assert not calls


def test_measure_fn_runs_simulate_with_an_adjoint(monkeypatch):
    seen = []

    def fake(scene, **kw):
        seen.append(kw)
        raise RuntimeError("stop")

    monkeypatch.setattr(measure_grad, "simulate", fake)
    f = pidjax.measure_fn(lambda d0: pidjax.paper_scene(1, 3, d0=d0), F0=1e3, t_end=0.2)
    with pytest.raises(RuntimeError, match="stop"):
        f({"d0": 4e-4})
    assert isinstance(seen[0]["adjoint"], ForwardAdjoint) and seen[0]["throw"] is False


@pytest.mark.parametrize(
    ("x", "rate", "accel"),
    [
        (1.0, -2.0, 0.0),
        (1.0, -2.0, -3.0),
        (1.0, 1.0, -4.0),
        (2.0, -1.0, 0.5),
        (0.5, 3.0, 1.0),
    ],
)
def test_first_root_is_the_earliest_zero(x, rate, accel):
    # Independent truth: the smallest positive real root of the quadratic.
    roots = np.roots([accel / 2.0, rate, x]) if accel else np.array([-x / rate])
    real = roots[np.isreal(roots)].real
    positive = real[real > 0]
    expected = positive.min() if positive.size else np.inf
    got = float(first_root(jnp.asarray(x), jnp.asarray(rate), jnp.asarray(accel)))
    assert got == pytest.approx(expected, rel=1e-12)
