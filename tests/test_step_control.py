"""The step controller's free-flight and friction-kink rules, and `lawson85`.

Each rule is checked on the accepted steps of a run (diffrax `SaveAt(steps=True)`)
with the controller settings `simulate` uses, against the same run without the
rule, so that every test can fail.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pidjax
from pidjax._contact import hertz_constant, hertz_contact_time, normal_force
from pidjax._dynamics import FlatModel, HalfSineShock, make_model
from pidjax._integrate import (
    _controller_settings,
    _kink_coeff,
    _make_controller,
    _make_solver,
)


def _steps(scene, *, F0, t_end, tol, solver, **override):
    """Accepted step ends (times [s], flat states) of a run with `simulate`'s
    controller settings for `solver`, fields in `override` replaced."""
    model = make_model(scene, HalfSineShock(F0=jnp.asarray(F0), t0=jnp.asarray(1e-3)))
    flat, y0 = FlatModel.build(model)
    settings = {**_controller_settings(model, solver), **override}
    settings = {k: v for k, v in settings.items() if v is not None}
    ctrl = _make_controller(
        model, flat, jnp.asarray(tol), jnp.asarray(1e-3), jnp.asarray(0.05),
        jnp.asarray(1e-14), **settings,
    )  # fmt: skip
    solver_, term = _make_solver(solver)
    sol = diffrax.diffeqsolve(
        term, solver_, t0=0.0, t1=t_end, dt0=None, y0=y0, args=flat,
        saveat=diffrax.SaveAt(steps=True), stepsize_controller=ctrl,
        max_steps=200_000, throw=False,
    )  # fmt: skip
    assert sol.result == diffrax.RESULTS.successful
    n = int(sol.stats["num_accepted_steps"])
    return model, flat, np.asarray(sol.ts[:n]), sol.ys[:n]


def _free_flight_runs(flat, ts, ys):
    """Lengths of the runs of accepted steps that end with every contact open,
    after the pulse."""
    gaps = np.asarray(jax.vmap(lambda y: flat.contact_gaps(y)[0])(ys))
    free = np.all(gaps > 0, axis=1) & (ts > 1e-3)
    edges = np.diff(np.concatenate([[0], free.astype(int), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def test_free_flight_jumps_to_the_next_onset():
    # Lawson free flight is exact, so between an exit and the next onset the
    # controller needs the exit's first free step, the landing short of the
    # onset and the entry. Without the rule (the PI factor, at most ~14 per
    # step) it took ~11 steps per flight (measured: 10.7, max 12).
    scene = pidjax.paper_scene(1, 1)
    kw = dict(F0=5e3, t_end=0.5, tol=1e-9, solver="lawson5")
    _, flat, ts, ys = _steps(scene, **kw)
    runs = _free_flight_runs(flat, ts, ys)
    assert len(runs) > 30
    assert runs.mean() <= 4.0 and runs.max() <= 6, runs
    _, flat, ts0, ys0 = _steps(scene, **kw, exact_free_flight=False)
    runs0 = _free_flight_runs(flat, ts0, ys0)
    assert runs0.mean() > 2 * runs.mean(), (runs0.mean(), runs.mean())


def test_kink_overlap_is_where_the_normal_force_changes_sign():
    # Rule 4 predicts the overlap delta_k = (c |delta'|)^(4/5) at which the
    # Eq. 2 normal force of a separating contact vanishes (the damping
    # pulling balances the elastic force); checked on Eq. 2 itself.
    model = make_model(pidjax.paper_scene(3, 1), HalfSineShock(F0=5e3, t0=1e-3))
    c = np.asarray(_kink_coeff(model))
    m_eff, R_eff, E_eff = (np.asarray(x) for x in model.contact_constants())
    A = np.asarray(hertz_constant(E_eff, R_eff))
    alpha = float(model.scene.material.alpha_n)
    for speed in (1e-3, 0.1, 3.0):
        d_k = (c * speed) ** 0.8
        for scale, sign in ((1.0 - 1e-6, -1.0), (1.0 + 1e-6, 1.0)):
            N = np.asarray(normal_force(d_k * scale, -speed, A, m_eff, alpha).total)
            assert np.all(np.sign(N) == sign), (speed, scale, N)
    # Without friction |N| has no kink to land on: the rule is off.
    frictionless = pidjax.paper_scene(3, 1, mu=0.0)
    model0 = make_model(frictionless, HalfSineShock(F0=5e3, t0=1e-3))
    np.testing.assert_array_equal(np.asarray(_kink_coeff(model0)), 0.0)


def _kink_crossings(model, flat, ts, ys):
    """Accepted steps across a sign change of a closed contact's normal force:
    their lengths over the rule's crossing step (`kink_fraction` of the
    contact time at the contact's speed)."""
    g, r = (np.asarray(x) for x in jax.vmap(flat.contact_gaps)(ys))
    m_eff, R_eff, E_eff = (np.asarray(x) for x in model.contact_constants())
    A = np.asarray(hertz_constant(E_eff, R_eff))
    alpha = float(model.scene.material.alpha_n)
    N = np.asarray(normal_force(-g, -r, A, m_eff, alpha).total)
    closed = (g[:-1] < 0) & (g[1:] < 0)
    k, j = np.nonzero(closed & (np.sign(N[:-1]) != np.sign(N[1:])))
    tc = np.asarray(hertz_contact_time(m_eff[j], R_eff[j], E_eff[j], np.abs(r[k, j])))
    return (ts[k + 1] - ts[k]) / (1e-4 * tc)


@pytest.mark.slow
def test_steps_land_on_the_friction_kink():
    # 3 granules, 0.3 s, lawson8: with rule 4 the step across N = 0 is about
    # the crossing step (measured median 1.0, 90 % <= 2.9); without, the
    # controller creeps up to the kink and crosses it by ~34 of them.
    scene = pidjax.paper_scene(3, 1)
    kw = dict(F0=5e3, t_end=0.3, tol=3e-10, solver="lawson8")
    model, flat, ts, ys = _steps(scene, **kw)
    q = _kink_crossings(model, flat, ts, ys)
    assert len(q) >= 20
    assert np.median(q) <= 3.0, np.quantile(q, [0.5, 0.9])
    model, flat, ts0, ys0 = _steps(scene, **kw, kink_coeff=None)
    q0 = _kink_crossings(model, flat, ts0, ys0)
    assert np.median(q0) > 10.0, np.quantile(q0, [0.5, 0.9])


# Slow (22 s in 1D, 25 s in 2D); lawson85 also runs in the hard cases and
# the contact-physics tests, which take every solver.
@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 3])
def test_lawson85_agrees_with_lawson8(n):
    # The mixed solver against lawson8 at tol 1e-12, before chaos separates
    # runs (0.1 s): PS and granule velocities agree, the residual is small.
    # Its contact edges are lawson5's, and so is its error there (measured,
    # 1 granule at tol 1e-11: 1.1e-7 of the largest PS velocity, lawson5
    # 6.3e-8, lawson8 8.9e-9; 3 granules: 1.8e-8).
    t_end = 0.1
    ref = pidjax.simulate(pidjax.paper_scene(n, 1), F0=5e3, t_end=t_end, tol=1e-12,
                          solver="lawson8")  # fmt: skip
    sol = pidjax.simulate(pidjax.paper_scene(n, 1), F0=5e3, t_end=t_end, tol=1e-11,
                          solver="lawson85")  # fmt: skip
    assert bool(sol.ok) and int(sol.stats.impacts) >= 2
    assert float(sol.energy_residual) < 1e-10
    scale = np.max(np.abs(ref.z_dot))
    assert np.max(np.abs(sol.z_dot - ref.z_dot)) < 5e-7 * scale
    v_scale = np.max(np.abs(ref.velocities))
    assert np.max(np.abs(sol.velocities - ref.velocities)) < 5e-6 * v_scale
