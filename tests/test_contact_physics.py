"""Contact physics of simulated impacts against closed forms.

Eq. 2 as read in docs/paper_reading.md#contact-laws.

- Elastic (alpha_n = 0) head-on impacts, granule on granule and granule on an
  immobile wall: contact time and peak overlap against Hertz's closed forms.
- Damped impacts: restitution independent of speed and size, equal to the
  integral of the dimensionless law (scipy), for the pair and the wall laws.
- Step control: the largest overlap a run reports stays at the Hertz value of
  its fastest impact, for every solver (no tunnelling, no deep steps).

Truths: `tests/_helpers.py` (closed forms written out again, scipy integrals).
Overlaps are measured from the sampled trajectory (4001 samples, about 2300
inside the contact), never from pidjax's own contact functions.
"""

import numpy as np
import pytest
from _helpers import (
    ALPHA_N,
    E_EFF,
    HERTZ_TIME_EXACT,
    M_PS,
    contact_window,
    fs_for,
    granule_mass,
    half_sine_response,
    hertz_contact_time,
    hertz_max_overlap,
    paper_run,
    restitution,
)

import pidjax

# A PS this heavy does not recoil: the wall is immobile to 1e-9 (momentum
# 2 m v against 1e9 kg), and over a millisecond its spring (K/M = 8e-5 s^-2)
# and damping (C/M = 2.5e-8 s^-1) change its velocity by < 1e-10.
M_WALL = 1e9

# Table 3 granules.
R1, M1 = 33.2e-3, 1.2  # the single granule
R2, M2 = 26.3e-3, 0.6  # the two-granule PID

SPEEDS_FAST = (1e-3, 3e-2, 1.0)
SPEEDS_SLOW = (1e-3, 3e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)


def wall_impact(v, *, R=R1, m=M1, alpha_n=0.0, tol=1e-9):
    """A granule at rest struck by the left wall of a PS moving at speed v.

    The PS (M = 1e9 kg) gets its velocity from a short pulse (t0 = 5 % of the
    contact time) and flies freely into the granule `0.3 v t_c` away: in the
    wall's frame, a granule hitting an immobile wall at v. The wall speed at
    onset comes from the closed-form PS response, not from the run.

    Returns (t_on, t_off, peak overlap, approach speed, restitution).
    """
    t_c = hertz_contact_time(m, R / 2, v)
    t0 = 0.05 * t_c
    gap = 0.3 * v * t_c
    m_ps = M_WALL - m
    F0 = v * np.pi * m_ps / (2.0 * t0)
    scene = pidjax.custom_scene(
        [R + gap], R, m, 2 * R + gap + 0.1, M=M_WALL, alpha_n=alpha_n
    )
    t_end = t0 + 1.75 * t_c
    sol = pidjax.simulate(scene, F0=F0, t0=t0, t_end=t_end, fs=fs_for(t_end), tol=tol)
    ts, z = np.asarray(sol.ts), np.asarray(sol.z)
    x = np.asarray(sol.positions)[:, 0]
    t_on, t_off, peak = contact_window(ts, R - (x - z))
    assert t_on > t0, "the contact must start after the pulse"
    v_wall = float(half_sine_response(t_on, m_ps, F0=F0, t0=t0)[1])
    # After the contact: the granule's speed relative to the wall.
    e = (float(sol.velocities[-1, 0]) - float(sol.z_dot[-1])) / v_wall
    return t_on, t_off, peak, v_wall, e


def pair_impact(v, *, R=R2, m=M2, alpha_n=0.0, tol=1e-9):
    """Two granules approaching head-on at v/2 each, far from the walls.

    1D, a 1 m container (walls 0.44 m away); a small pulse sets the error
    scales to the granule speed (the PS moves, but no wall is touched).
    Returns (t_on, t_off, peak overlap, restitution).
    """
    t_c = hertz_contact_time(m / 2, R / 2, v)
    gap = 0.3 * v * t_c
    L = 1.0
    x0 = [L / 2 - R - gap / 2, L / 2 + R + gap / 2]
    t0 = 0.05 * t_c
    F0 = 0.5 * v * np.pi * 20.0 / (2.0 * t0)
    scene = pidjax.custom_scene(x0, R, m, L, velocities=[v / 2, -v / 2], alpha_n=alpha_n)
    t_end = 1.75 * t_c
    sol = pidjax.simulate(scene, F0=F0, t0=t0, t_end=t_end, fs=fs_for(t_end), tol=tol)
    p = np.asarray(sol.positions)
    assert np.all(p[:, 0] - R > np.asarray(sol.z)) and np.all(p[:, 1] + R < sol.z + L)
    t_on, t_off, peak = contact_window(np.asarray(sol.ts), 2 * R - (p[:, 1] - p[:, 0]))
    u = np.asarray(sol.velocities[-1])
    return t_on, t_off, peak, (u[1] - u[0]) / v


# --------------------------------------------------------------------------
# References


def test_hertz_constants_of_the_package_match_the_closed_forms():
    # pidjax's public helpers use the rounded 2.8683 (Johnson 1985); the exact
    # constant is (4/5) B(2/5, 1/2) (15/16)^(2/5) = 2.868266.
    assert HERTZ_TIME_EXACT == pytest.approx(2.8683, abs=5e-5)
    m, R, v = 1.2, 16.6e-3, 0.37
    assert float(pidjax.hertz_contact_time(m, R, E_EFF, v)) == pytest.approx(
        hertz_contact_time(m, R, v), rel=1e-12
    )
    assert float(pidjax.hertz_max_overlap(m, R, E_EFF, v)) == pytest.approx(
        hertz_max_overlap(m, R, v), rel=1e-12
    )


def test_dimensionless_restitution_matches_the_contact_docstring():
    # _contact.py states e = 0.99117 (pair) and 0.99375 (heavy wall, alpha/sqrt 2).
    assert restitution(ALPHA_N) == pytest.approx(0.99117, abs=5e-6)
    assert restitution(ALPHA_N / np.sqrt(2)) == pytest.approx(0.99375, abs=5e-6)
    assert restitution(0.0) == pytest.approx(1.0, abs=1e-10)


# --------------------------------------------------------------------------
# 1. Elastic Hertz impacts


def _check_hertz(t_on, t_off, peak, m_eff, R_eff, v):
    t_c = t_off - t_on
    # The acceptance: the closed forms with the rounded constant, to 0.1 %.
    assert t_c == pytest.approx(hertz_contact_time(m_eff, R_eff, v), rel=1e-3)
    assert peak == pytest.approx(hertz_max_overlap(m_eff, R_eff, v), rel=1e-3)
    # Sharper: against the exact constant (measured errors ~1e-8).
    assert t_c == pytest.approx(
        hertz_contact_time(m_eff, R_eff, v, const=HERTZ_TIME_EXACT), rel=1e-5
    )
    assert peak == pytest.approx(hertz_max_overlap(m_eff, R_eff, v), rel=1e-5)


@pytest.mark.parametrize("v", SPEEDS_FAST)
def test_elastic_pair_impact_matches_hertz(v):
    t_on, t_off, peak, e = pair_impact(v)
    _check_hertz(t_on, t_off, peak, M2 / 2, R2 / 2, v)
    assert e == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("v", SPEEDS_FAST)
def test_elastic_wall_impact_matches_hertz(v):
    # Immobile wall: m_eff is the granule's own mass, R_eff = R/2 (wall law).
    t_on, t_off, peak, v_wall, e = wall_impact(v)
    assert v_wall == pytest.approx(v, rel=1e-8)
    _check_hertz(t_on, t_off, peak, M1, R1 / 2, v_wall)
    assert e == pytest.approx(1.0, abs=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("v", SPEEDS_SLOW)
@pytest.mark.parametrize("R", (5e-3, 16.6e-3, 33.2e-3))
def test_elastic_impacts_match_hertz_all_speeds_and_sizes(v, R):
    m = granule_mass(R)
    t_on, t_off, peak, _ = pair_impact(v, R=R, m=m)
    _check_hertz(t_on, t_off, peak, m / 2, R / 2, v)
    t_on, t_off, peak, v_wall, _ = wall_impact(v, R=R, m=m)
    _check_hertz(t_on, t_off, peak, m, R / 2, v_wall)


# --------------------------------------------------------------------------
# 2. Restitution of the damped law

SIZES = (5e-3, 16.6e-3, 33.2e-3)


def _restitutions(kind, speeds, sizes, tol=1e-9):
    impact = pair_impact if kind == "pair" else wall_impact
    e = [
        impact(v, R=R, m=granule_mass(R), alpha_n=ALPHA_N, tol=tol)[-1]
        for R in sizes
        for v in speeds
    ]
    return np.array(e)


KINDS = pytest.mark.parametrize(
    "kind, alpha",
    [("pair", ALPHA_N), ("wall", ALPHA_N / np.sqrt(2))],
    ids=["pair", "wall"],
)


def _check_restitution(e, e_tight, alpha):
    # Acceptance: no dependence on speed or size (relative spread < 1e-4).
    assert (e.max() - e.min()) / e.mean() < 1e-4
    # Equal to the dimensionless integral: at the default tol to the solver's
    # accuracy (measured <= 1.2e-6 relative, R = 5 mm at 1 cm/s), and at
    # tol = 1e-11 to 1e-7 (measured <= 1e-9): the agreement converges with tol.
    e_ref = restitution(alpha)
    np.testing.assert_allclose(e, e_ref, rtol=1e-5)
    np.testing.assert_allclose(e_tight, e_ref, rtol=1e-7)


@KINDS
def test_restitution_is_independent_of_speed_and_size(kind, alpha):
    # Pair: m_eff = m/2 in inertia and damping -> alpha_n. Heavy wall: inertia m,
    # damping m/2 -> alpha_n/sqrt(2) (docs/paper_reading.md#wall-contact).
    speeds, sizes = (1e-3, 1e-1, 1.0), (SIZES[0], SIZES[2])
    e = _restitutions(kind, speeds, sizes)
    e_tight = _restitutions(kind, speeds, sizes, tol=1e-11)
    _check_restitution(e, e_tight, alpha)


@pytest.mark.slow
@KINDS
def test_restitution_all_speeds_and_sizes(kind, alpha):
    e = _restitutions(kind, SPEEDS_SLOW, SIZES)
    e_tight = _restitutions(kind, SPEEDS_SLOW, SIZES, tol=1e-11)
    _check_restitution(e, e_tight, alpha)


def test_restitution_depends_on_alpha_as_the_dimensionless_law():
    # A second damping constant on the same compiled scene: the measured e
    # follows the scipy integral, so the test above cannot pass by accident.
    alpha = 0.1
    e = pair_impact(0.1, alpha_n=alpha, tol=1e-11)[-1]
    assert e == pytest.approx(restitution(alpha), rel=1e-7)
    assert e < 0.9


# --------------------------------------------------------------------------
# 10. Step control: no tunnelling, no step accepted deep into a contact


@pytest.mark.parametrize("solver", pidjax.SOLVERS)
def test_max_overlap_matches_hertz_of_fastest_impact(solver):
    sol = paper_run(1, 1, F0=5e3, t_end=0.5, fs=fs_for(0.5), solver=solver)
    assert bool(sol.ok)
    v = float(sol.stats.max_impact_speed)
    # PS velocity after the shock, 2 F0 t0 / (pi m_ps) = 0.169 m/s; the granule
    # leaves a wall at up to twice the wall speed.
    assert 0.1 < v < 0.4
    overlap = float(sol.stats.max_overlap)
    # Wall law with an immobile wall (m_eff = m). The PS (18.8 kg) recoils a
    # little: the two-body value, with m m_ps/(m + m_ps), is 2.4 % lower.
    wall = hertz_max_overlap(M1, R1 / 2, v)
    two_body = hertz_max_overlap(M1 * M_PS / (M1 + M_PS), R1 / 2, v)
    assert 0.95 * wall < overlap < 1.01 * wall
    assert overlap == pytest.approx(two_body, rel=0.03)
    # Every solver sees the same impacts (about 75 in 0.5 s).
    ref = paper_run(1, 1, F0=5e3, t_end=0.5, fs=fs_for(0.5), solver="lawson5")
    assert abs(int(sol.stats.impacts) - int(ref.stats.impacts)) <= 2
    assert int(sol.stats.impacts) > 50


@pytest.mark.parametrize("solver", pidjax.SOLVERS)
def test_sampled_overlap_never_exceeds_hertz(solver):
    # The sampled trajectory itself (8 kHz) never shows an overlap beyond the
    # Hertz value of the fastest impact: a tunnelled granule would.
    sol = paper_run(1, 1, F0=5e3, t_end=0.5, fs=fs_for(0.5), solver=solver)
    x, z = np.asarray(sol.positions)[:, 0], np.asarray(sol.z)
    d = np.maximum(R1 - (x - z), R1 - (z + 2 * R1 + 0.8e-3 - x))
    assert d.max() <= 1.01 * hertz_max_overlap(
        M1, R1 / 2, float(sol.stats.max_impact_speed)
    )
    assert np.all(x - R1 > z - 1e-4) and np.all(x + R1 < z + 2 * R1 + 0.8e-3 + 1e-4)


def test_friction_tanh_matches_numpy_and_its_derivative():
    # The friction law's tanh is evaluated through exp (pidjax._contact._tanh):
    # it must equal tanh to float64 round-off in absolute terms, with its
    # derivative 1 - tanh^2, from deep stick (|x| ~ 1e-12) to saturation.
    import jax
    import jax.numpy as jnp

    from pidjax._contact import _tanh

    x = np.concatenate([np.geomspace(1e-12, 40.0, 3000), [0.0]])
    x = np.concatenate([x, -x])
    assert np.max(np.abs(np.asarray(_tanh(jnp.asarray(x))) - np.tanh(x))) < 5e-16
    d = np.asarray(jax.vmap(jax.grad(_tanh))(jnp.asarray(x)))
    assert np.max(np.abs(d - (1.0 - np.tanh(x) ** 2))) < 5e-16
    # Odd, so the friction force reverses exactly with the slip.
    assert np.array_equal(
        np.asarray(_tanh(jnp.asarray(-x))), -np.asarray(_tanh(jnp.asarray(x)))
    )


def test_controller_contact_time_is_hertz():
    # The controller's contact times (exp/log form, batched) against the
    # closed-form Hertz time, for every candidate of a 2D stack.
    import jax.numpy as jnp

    from pidjax._dynamics import FlatModel, HalfSineShock, make_model
    from pidjax._integrate import _make_controller

    model = make_model(pidjax.paper_scene(3, 1), HalfSineShock(F0=5e3, t0=1e-3))
    flat, _ = FlatModel.build(model)
    ctrl = _make_controller(model, flat, 1e-9, 1e-3, 0.02, 1e-14)
    m_eff, R_eff, E_eff = model.contact_constants()
    v = jnp.geomspace(1e-3, 10.0, m_eff.size)
    got = np.asarray(ctrl._contact_time(jnp.stack([v, v[::-1]])))
    for row, speeds in zip(got, (v, v[::-1])):
        want = np.asarray(pidjax.hertz_contact_time(m_eff, R_eff, E_eff, speeds))
        np.testing.assert_allclose(row, want, rtol=1e-13)


@pytest.mark.parametrize("p", [0.25, 1.25, 1.5, 2.5, 0.3])
def test_safe_pow_matches_power_with_finite_gradient_at_onset(p):
    # `_safe_pow` (the impulse models' delta^(5/4)) takes quarter powers by
    # square roots: equal to `**` to round-off, with the derivative p x^(p-1),
    # zero (and finite) at and below the onset.
    import jax
    import jax.numpy as jnp

    from pidjax._contact import _safe_pow

    x = np.concatenate([np.geomspace(1e-12, 1e-2, 200), [0.0, -1e-6]])
    pos = x > 0
    ref = np.where(pos, np.abs(x) ** p, 0.0)
    v = np.asarray(_safe_pow(jnp.asarray(x), p))
    assert np.all(np.abs(v - ref) <= 4e-16 * ref)
    d = np.asarray(jax.vmap(jax.grad(lambda t: _safe_pow(t, p)))(jnp.asarray(x)))
    dref = np.where(pos, p * np.where(pos, np.abs(x), 1.0) ** (p - 1), 0.0)
    assert np.all(np.isfinite(d))
    assert np.all(np.abs(d - dref) <= 4e-16 * np.abs(dref))


def test_wall_rates_are_the_normal_and_tangent_projections():
    # `Model2D._candidates` writes the walls' n . rel and t . rel out by
    # components; they must be exactly the projections on the wall normals
    # and tangents (granule velocity relative to the PS, plus R omega).
    import equinox as eqx
    import jax.numpy as jnp

    from pidjax._dynamics import (
        _WALL_NORMALS,
        _WALL_TANGENTS,
        HalfSineShock,
        make_model,
    )

    scene = pidjax.paper_scene(3, 1)
    model = make_model(scene, HalfSineShock(F0=5e3, t0=1e-3))
    rng = np.random.default_rng(5)
    y = eqx.tree_at(
        lambda s: (s.vel, s.spin, s.z_dot),
        model.initial_state(),
        tuple(jnp.asarray(rng.standard_normal(n)) for n in ((3, 2), 3, ())),
    )
    _, delta_dot, slip, *_ = model._candidates(y)
    rel = np.asarray(y.vel) - np.array([float(y.z_dot), 0.0])
    R = np.asarray(scene.radii)
    want_dd = (_WALL_NORMALS @ rel.T).reshape(-1)
    want_slip = (_WALL_TANGENTS @ rel.T + R * np.asarray(y.spin)).reshape(-1)
    np.testing.assert_array_equal(np.asarray(delta_dot[:12]), want_dd)
    np.testing.assert_array_equal(np.asarray(slip[:12]), want_slip)
