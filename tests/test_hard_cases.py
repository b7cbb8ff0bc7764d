"""Hard cases for the simulator (docs/hard_cases.md): strong, grazing, simultaneous,
chattering, frictional, stiff, long and tiny runs, and the silent failures of
adaptive solvers.

Every case asserts (`_hard_helpers.assert_hard`): the run finishes (a failed
solve raises with its diffrax result code, so there is no silent truncation);
no NaN or inf anywhere in the Solution; the energy residual stays within the
bound stated at the case; no tunnelling (the largest overlap stays within
`HERTZ_SLACK` = 3 % of the Hertz bound of the fastest approach, and it is
positive whenever an impact was counted); and the closed form where one
exists. Truths: closed forms derived in `_hard_helpers` (Hertz, the driven
Hertz bound, the linear PS, the grazing impulse, rigid-body friction), scipy
integrals of the equations written out again, conservation laws.

Measured numbers for the bounds were taken on this machine at tol 1e-9 (the
default) unless stated; `docs/hard_cases.md` tabulates them.

Three bugs these cases found were fixed upstream while they were written; the
cases stay as regression tests (see the note below the imports). The API gaps
`test_reliability.py` found are fixed (its test comments say what was wrong).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from _hard_helpers import (
    C_PS,
    K_PS,
    M_PS,
    PAPER_SCENES,
    T0,
    _oblique_scene,
    alpha_for_restitution,
    assert_hard,
    corrected_residual,
    first_peak,
    graze_impulse,
    half_sine_response,
    hertz_overlap,
    input_energy,
    momentum_error,
    pair_impact,
    reference_1d,
    restitution,
    run,
    squeezed_scene,
    touch_threshold,
    wall_impact,
)
from scipy.integrate import solve_ivp

import pidjax

slow = pytest.mark.slow

# Found by these cases and fixed upstream while they were written: a free-flight
# step landing exactly on an onset made 2-granule and stacked scenes fail with
# dt_min_reached (2 granules c1, c3, c4, c6 and 5 granules at 1e4 N; 3 granules
# at 5 kN over 10 s, the README's own example) and resting stack contacts
# throttled free flight 170x (both fixed in 8cd9489); a grazing contact
# shorter than the entry step was stepped over (eps <= 1e-10 m missed, the
# touch threshold 1.05e-6 too high; fixed in 666bf48). The cases stay as their
# regression tests.


# --------------------------------------------------------------------------
# 1. Strong shocks: every paper scene at 1e4 and 1e5 N (0.2 s)

# Measured (tol 1e-9, 0.2 s): residual <= 1.0e-9 (1 granule c2, 1e5 N); max
# overlap / plain Hertz 0.755 (pair impacts: reduced mass) ... 1.134 (1 granule
# c1, 1e5 N: the wall still accelerates into the granule during the pulse; the
# driven bound, 1.85e-4 m, holds it: 0.96).
STRONG_RES = 1e-8
STRONG_FAST = {(1, 1, 1e4), (1, 3, 1e5), (2, 1, 1e4), (3, 1, 1e4)}


def _strong_params():
    for n, c in PAPER_SCENES:
        for F0 in (1e4, 1e5):
            marks = [] if (n, c, F0) in STRONG_FAST else [slow]
            yield pytest.param(n, c, F0, id=f"{n}g-c{c}-{F0:.0e}", marks=marks)


@pytest.mark.parametrize("n, c, F0", list(_strong_params()))
def test_strong_shock(n, c, F0):
    scene = pidjax.paper_scene(n, c)
    sol, _ = run(scene, F0=F0, t_end=0.2)
    m = assert_hard(sol, F0=F0, res_bound=STRONG_RES, lower=0.7 if n else None)
    if n == 0:
        assert m.impacts == 0
        assert float(sol.ledger.E_in[-1]) == pytest.approx(
            input_energy(20.0, F0=F0), rel=1e-9
        )
    else:
        assert m.impacts > 0
        # Measured <= 3e-8 (Simpson's rule on 4001 samples and the run's error).
        assert momentum_error(sol, F0=F0) < 1e-6


def test_strong_shock_driven_bound_is_needed():
    # The 1e5 N pulse drives the first wall contact (z(t0) = 1.7 mm > d0): the
    # plain Hertz value of the fastest onset is exceeded by 13 %, physically;
    # the driven bound (wall acceleration F0 / m_ps) covers it. So the slack
    # of the no-tunnelling check is not hiding a deep step.
    sol, _ = run(pidjax.paper_scene(1, 1), F0=1e5, t_end=0.2)
    m = assert_hard(sol, F0=1e5, res_bound=STRONG_RES)
    assert 1.05 < m.ratio < 1.2
    assert 0.9 < m.max_overlap / m.bound <= 1.0


# --------------------------------------------------------------------------
# 2. Grazing contact

F_GRAZE = 500.0  # N: the first peak of the 18.8 kg PS is 0.255 mm


def _graze(eps, tol):
    z_peak = F_GRAZE * first_peak()[1]
    scene = pidjax.paper_scene(1, 1, d0=z_peak - eps)
    sol, _ = run(scene, F0=F_GRAZE, t_end=0.05, tol=tol)
    return sol, z_peak


def test_first_peak_closed_form_matches_pidjax_free_flight():
    # The reference of the grazing cases: pidjax's no-impact z agrees with the
    # closed form to 2e-12 of its peak after the pulse at tol 1e-9 (measured;
    # 1.1e-10 inside the pulse, from its dense output), i.e. 5e-16 m, far
    # below the smallest eps.
    t_peak, z1 = first_peak()
    assert 0.0240 < t_peak < 0.0250  # a quarter period after the pulse
    sol, _ = run(pidjax.paper_scene(1, 1, d0=1e-3), F0=F_GRAZE, t_end=0.05)
    ts = np.asarray(sol.ts)
    z_ref, _ = half_sine_response(ts, M_PS, F0=F_GRAZE)
    err = np.abs(np.asarray(sol.z) - z_ref) / (F_GRAZE * z1)
    assert err.max() < 1e-9
    assert err[ts > 2 * T0].max() < 2e-11
    assert float(np.max(sol.z)) <= F_GRAZE * z1


@pytest.mark.parametrize(
    "eps, tol",
    [
        (1e-9, 1e-9),
        (1e-9, 1e-11),
        (1e-10, 1e-11),
        (1e-10, 1e-9),  # missed before 666bf48
        (1e-11, 1e-9),  # missed before 666bf48
        (1e-11, 1e-11),
    ],
)
def test_grazing_contact(eps, tol):
    # Clearance eps below the PS's no-impact peak: the wall touches the resting
    # granule by eps (nanometres and less) for 2 sqrt(2 eps / a) (9 to 90 us).
    sol, z_peak = _graze(eps, tol)
    m = assert_hard(sol, F0=F_GRAZE, res_bound=1e-10)
    assert m.impacts == 1, "the grazing contact was not seen"
    # The overlap is set by geometry, not Hertz: eps, less the granule's own
    # displacement (< 1e-3 eps) and the PS's error (2e-15 m); recorded at step
    # ends, so at least half of it.
    assert 0.5 * eps <= m.max_overlap <= 1.001 * eps + 2e-15
    if eps >= 1e-9:
        # The impulse in closed form (`graze_impulse`); measurable where the
        # granule's speed (2.5e-8 m/s at 1 nm) is far above tol x V.
        v = float(sol.velocities[-1, 0])
        v_ref = graze_impulse(eps, z_peak) / 1.2
        assert v == pytest.approx(v_ref, rel=0.03 if tol > 1e-10 else 5e-3)


@functools.cache
def _bisect_threshold(rel=1e-10):
    scene = pidjax.paper_scene(1, 1)

    def touches(F0):
        sol, _ = run(scene, F0=F0, t_end=0.05)
        return int(sol.stats.impacts) > 0

    F_cf = touch_threshold(0.4e-3)
    lo, hi = F_cf * (1 - 1e-3), F_cf * (1 + 1e-3)
    assert touches(hi) and not touches(lo)
    while hi / lo - 1 > rel:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if touches(mid) else (mid, hi)
    return hi, F_cf


def test_touch_threshold_bisection():
    # "about 770 N" (Sect. 3); the closed form: d0 over the first peak of the
    # unit response, 783.138 N. A loose check first (before 666bf48 the
    # bisection landed 1.05e-6 above it: grazing contacts were missed).
    F_bis, F_cf = _bisect_threshold()
    assert 700.0 < F_cf < 850.0
    assert abs(F_bis / F_cf - 1) < 1e-5


def test_touch_threshold_matches_closed_form_sharply():
    # Grazing contacts are seen down to picometres: the bisected threshold is
    # the closed form to 1e-8 (measured 5e-10 above it).
    F_bis, F_cf = _bisect_threshold()
    assert abs(F_bis / F_cf - 1) < 1e-8


def test_metrics_continuous_across_touch_threshold():
    scene = pidjax.paper_scene(1, 1)
    F_cf = touch_threshold(0.4e-3)
    out = {}
    for key, f in (("below", 1 - 1e-4), ("above", 1 + 1e-4), ("far", 1 + 1e-2)):
        sol, _ = run(scene, F0=F_cf * f, t_end=10.0)
        out[key] = {k: float(v) for k, v in pidjax.metrics(sol).items()}
    below, above, far = out["below"], out["above"], out["far"]
    # Below: the linear 18.8 kg PS, C/m and m/C (docs/paper_reading.md#linear-references).
    assert below["impacts"] == 0 and below["r_pid"] == 0.0
    assert below["bandwidth_ps"] == pytest.approx(C_PS / M_PS, rel=1e-4)
    assert below["decay_time_ps"] == pytest.approx(M_PS / C_PS, rel=1e-5)
    # Just above: one grazing impact (eps = 1e-4 d0 = 40 nm), and every measure
    # within 1e-4 of the linear one (measured 6e-6 at most).
    assert above["impacts"] >= 1
    for k in ("bandwidth_ps", "bandwidth_sys", "decay_time_ps", "decay_time_sys"):
        assert above[k] == pytest.approx(below[k], rel=1e-4), k
    for k in ("tb_ps", "tb_sys"):
        assert above[k] == pytest.approx(below[k], rel=1e-4), k
    for k in ("r_pid", "r_ps"):  # percent of E_in
        assert abs(above[k] - below[k]) < 1e-3, k
    # The measures do respond to impacts: 1 % above the threshold the system
    # bandwidth has moved by > 10 % (measured 0.86 against 1.35 rad/s).
    assert abs(far["bandwidth_sys"] / below["bandwidth_sys"] - 1) > 0.1


# --------------------------------------------------------------------------
# 3. Simultaneous contacts


@slow
def test_eight_stack_all_contacts_at_once():
    scene = pidjax.paper_scene(8)
    # Independently: 8 touching pairs and 7 touching walls at zero overlap.
    p, R = np.asarray(scene.positions), float(scene.radii[0])
    d1, d2 = (float(v) for v in scene.size)
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(8, 1)]
    assert np.sum(np.abs(dist - 2 * R) < 1e-12) == 8
    walls = np.concatenate([p[:, 0] - R, d1 - p[:, 0] - R, p[:, 1] - R, d2 - p[:, 1] - R])
    assert np.sum(np.abs(walls) < 1e-12) == 7 and walls.min() > -1e-15
    sol, _ = run(scene, F0=1e4, t_end=0.05)
    m = assert_hard(sol, F0=1e4, res_bound=STRONG_RES, lower=0.7)
    assert m.impacts > 0
    assert momentum_error(sol, F0=1e4) < 1e-6
    # Every granule was set moving by the chain of contacts.
    assert np.all(np.abs(np.asarray(sol.velocities[-1])).max(axis=1) > 0.05)


@slow
def test_touching_stack_at_rest_is_not_resolved_as_impacts():
    # The 8 granules of layout="touching" start at rest in 13 touching pairs,
    # their gaps +-7e-18 m by round-off, at least 5 mm from the side walls. At
    # 5 kN the PS swings at most 2.55 mm (closed form), so nothing loads a
    # contact: the granules stay at rest and the PS is the bare oscillator.
    # This F0 (member 6 of a 1e-4 ensemble) took 1 909 steps, 1 817 of them
    # rejected, when round-off touches were resolved as impacts.
    scene = pidjax.paper_scene(8, 1, layout="touching")
    p, R = np.asarray(scene.positions), float(scene.radii[0])
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(8, 1)]
    assert np.sum(np.abs(dist - 2 * R) < 1e-15) == 13
    assert 5e3 * first_peak()[1] < np.min(p[:, 0] - R)
    F0 = 5000.6520000225655
    sol, _ = run(scene, F0=F0, t_end=2.0)
    z_ref, _ = half_sine_response(np.asarray(sol.ts), M_PS, F0=F0)
    np.testing.assert_allclose(sol.z, z_ref, rtol=0, atol=1e-9 * np.abs(z_ref).max())
    assert np.abs(np.asarray(sol.velocities)).max() < 1e-9
    assert int(sol.stats.steps) < 300 and int(sol.stats.rejected_steps) < 30


def test_squeezed_granule_between_wall_and_two_granules():
    # Granule 0 against the left wall, granules 1 and 2 touching it at +-60
    # degrees: three contacts closed at t = 0 and loaded together by the pulse.
    scene = squeezed_scene()
    sol, _ = run(scene, F0=1e4, t_end=0.05)
    # Granule 0 is backed by the other two: the chain bound (total mass).
    m = assert_hard(sol, F0=1e4, res_bound=STRONG_RES, chain=True)
    assert m.max_overlap > 0
    assert momentum_error(sol, F0=1e4) < 1e-6
    # The layout is symmetric about y = 0.1 m, and so is the model: granule 0
    # stays on the axis without spin, 1 and 2 mirror each other.
    P, V, W = (np.asarray(a) for a in (sol.positions, sol.velocities, sol.spins))
    scale_v = np.abs(V).max()
    np.testing.assert_allclose(P[:, 0, 1], 0.1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(V[:, 0, 1], 0.0, rtol=0, atol=1e-9 * scale_v)
    np.testing.assert_allclose(W[:, 0], 0.0, rtol=0, atol=1e-9 * np.abs(W).max())
    np.testing.assert_allclose(P[:, 1, 1] - 0.1, 0.1 - P[:, 2, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(V[:, 1], V[:, 2] * [1, -1], rtol=0, atol=1e-9 * scale_v)
    np.testing.assert_allclose(W[:, 1], -W[:, 2], rtol=0, atol=1e-9 * np.abs(W).max())
    assert V[-1, 1, 0] > 0.1 and V[-1, 1, 1] > 0.0  # pushed out along the 60-degree line


# --------------------------------------------------------------------------
# 4. Zero-clearance starts


@pytest.mark.parametrize("n, c", [(1, 2), (1, 3), (2, 1), (2, 4), (2, 5), (2, 6)])
def test_zero_clearance_start(n, c):
    scene = pidjax.paper_scene(n, c)
    sol, _ = run(scene, F0=5e3, t_end=0.2)
    m = assert_hard(sol, F0=5e3, res_bound=STRONG_RES, lower=0.7)
    if (n, c) == (2, 4):
        # The touching pair sits d0/2 = 3 mm from each wall; the PS amplitude
        # at 5 kN is 2.55 mm (closed form): nothing ever loads the contact.
        assert 5e3 * first_peak()[1] < 3e-3
        assert m.impacts == 0 and m.max_overlap == 0.0
        np.testing.assert_array_equal(sol.velocities, 0.0)
    else:
        assert m.impacts > 0


@pytest.mark.parametrize("n, c", [(1, 3), (2, 5), (2, 1)])
def test_zero_clearance_start_against_independent_model(n, c):
    # The first 4 ms (contacts closed at t = 0, loaded by the pulse from the
    # start) against the model written again in numpy (DOP853, rtol 1e-12).
    scene = pidjax.paper_scene(n, c)
    t_end = 4e-3
    sol, _ = run(scene, F0=5e3, t_end=t_end, tol=1e-11)
    at, _ = reference_1d(
        np.asarray(scene.positions), float(scene.radii[0]), float(scene.masses[0]),
        float(scene.length), F0=5e3, t_end=t_end, max_step=2e-6,
    )  # fmt: skip
    ts = np.asarray(sol.ts)
    ref = at(ts)
    N = scene.n_granules
    v_ref, u_ref = ref[1], ref[2 + N : 2 + 2 * N].T
    scale = np.abs(u_ref).max()
    assert scale > 0.05  # the granules do move
    # Measured agreement 1e-9 of the largest speed.
    np.testing.assert_allclose(sol.z_dot, v_ref, rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(sol.velocities, u_ref, rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(sol.ledger.W_vis, ref[-1], rtol=0, atol=1e-7 * ref[-2, -1])


def test_touching_pair_approaching_at_start():
    # A contact closed at t = 0 that is already compressing at 1 m/s: Hertz
    # peak and restitution as for an impact (measured 0.9965 x the elastic
    # peak: damping; e = the dimensionless law's to 1e-9).
    R, m, v = 26.3e-3, 0.6, 1.0
    scene = pidjax.custom_scene([0.3, 0.3 + 2 * R], R, m, 1.0, velocities=[v / 2, -v / 2])
    sol, _ = run(scene, F0=10.0, t_end=2e-3)
    mm = assert_hard(sol, F0=10.0, res_bound=1e-8)  # the budget counts E(0)
    # Closed at t = 0 and closing: one impact at t = 0, at the approach speed
    # (before: impacts = 0 and max_impact_speed = 0, the contact never opened
    # before it closed).
    assert mm.impacts == 1
    assert float(sol.stats.max_impact_speed) == pytest.approx(v, rel=1e-12)
    assert float(sol.energy_residual) == pytest.approx(corrected_residual(sol), rel=1e-6)
    assert mm.max_overlap == pytest.approx(hertz_overlap(m / 2, R / 2, v), rel=0.01)
    e = float(sol.velocities[-1, 1] - sol.velocities[-1, 0]) / v
    assert e == pytest.approx(restitution(6.313e-3), rel=1e-6)


# --------------------------------------------------------------------------
# 5. Chatter: a granule carried by the wall with micro-impacts, over 10 s


def _zero_crossing_periods(ts, z):
    s = np.sign(z)
    k = np.flatnonzero((s[:-1] < 0) & (s[1:] >= 0))
    tz = ts[k] - z[k] * (ts[k + 1] - ts[k]) / (z[k + 1] - z[k])
    return np.diff(tz)


@pytest.mark.parametrize("d0", [1e-9, 1e-6])
def test_chatter(d0):
    # Clearance d0 << the PS amplitude (52 um at 100 N): the granule rides
    # with the container, hit back and forth at every reversal. Measured:
    # 979 and 664 impacts, 90k and 40k steps, residual 5.2e-9 and 2.0e-9.
    sol, _ = run(pidjax.paper_scene(1, 1, d0=d0), F0=100.0, t_end=10.0)
    m = assert_hard(sol, F0=100.0, res_bound=1e-7)
    assert m.impacts > 300
    assert m.steps < 500_000
    # The granule rides along: the PS oscillates as the 20 kg system
    # (period 2 pi / w_d, 0.09935 s), not as the bare 18.8 kg PS (0.09632 s).
    ts, z = np.asarray(sol.ts), np.asarray(sol.z)
    P = _zero_crossing_periods(ts[ts < 5.0], z[ts < 5.0]).mean()
    period = lambda M: 2 * np.pi / np.sqrt(K_PS / M - (C_PS / (2 * M)) ** 2)  # noqa: E731
    assert P == pytest.approx(period(20.0), rel=5e-3)
    assert abs(P / period(M_PS) - 1) > 0.02
    # Never far through a wall: the gaps stay above minus the largest overlap.
    x = np.asarray(sol.positions)[:, 0]
    R = 33.2e-3
    assert np.min(x - R - z) >= -1.01 * m.max_overlap
    assert np.min(z + 2 * R + 2 * d0 - x - R) >= -1.01 * m.max_overlap


# --------------------------------------------------------------------------
# 6. Friction at vanishing slip (2D)


@pytest.mark.parametrize(
    "k_s, mu",
    [
        (250.0, 0.5),
        (1e4, 0.5),
        pytest.param(250.0, 0.099, marks=slow),  # the paper's law
        pytest.param(1e3, 0.099, marks=slow),
        pytest.param(1e3, 0.5, marks=slow),
        pytest.param(1e4, 0.099, marks=slow),
    ],
)
def test_friction_stack(k_s, mu):
    # The 3-granule stack at 5 kN with stiff tanh friction (k_s up to 1e4 s/m:
    # slip below 1e-4 m/s already saturates). Measured: 48k steps at
    # (1e4, 0.5) against 3.7k at (250, 0.5); residual <= 3e-10.
    scene = pidjax.paper_scene(3, k_s=k_s, mu=mu)
    sol, _ = run(scene, F0=5e3, t_end=0.2)
    m = assert_hard(sol, F0=5e3, res_bound=STRONG_RES, lower=0.7)
    W_f = np.asarray(sol.ledger.W_f)
    assert W_f[-1] > 0
    assert np.all(np.diff(W_f) >= -STRONG_RES * float(sol.ledger.E_in[-1]))
    assert m.impacts > 0


R_OB, M_OB = 0.02, 0.3


def _oblique(vy, mu, k_s):
    """2D, 3 granules: granule 0 sliding along y hit by the left wall (0.2 mm
    away, after the pulse); granules 1 and 2 parked far away. Elastic normal
    law (alpha_n = 0), so the normal force never changes sign."""
    scene = _oblique_scene(vy, mu, k_s)
    sol, _ = run(scene, F0=2e3, t_end=0.03)
    m = assert_hard(sol, F0=2e3, res_bound=1e-8, lower=0.9)  # the budget counts E(0)
    assert float(sol.energy_residual) == pytest.approx(corrected_residual(sol), rel=1e-6)
    assert m.impacts == 1
    v0, v1 = np.asarray(sol.velocities[0, 0]), np.asarray(sol.velocities[-1, 0])
    return v1 - v0, float(sol.spins[-1, 0]), v1


@pytest.mark.parametrize("k_s", [250.0, 1e4])
def test_oblique_impact_sliding(k_s):
    # Sliding throughout (mu dv_n = 0.0064 < (2/7) |v_t| = 0.029 m/s): the
    # friction impulse is mu times the normal one, exactly (tanh(k_s slip) = 1
    # to 1e-20), and force and torque act at one point: R dw = -(5/2) dv_y for
    # a solid sphere (I = 2/5 m R^2), whatever the friction law.
    dv, w, _ = _oblique(-0.1, 0.05, k_s)
    assert dv[0] > 0.1
    assert abs(dv[1]) == pytest.approx(0.05 * dv[0], rel=1e-6)
    assert R_OB * w == pytest.approx(-2.5 * dv[1], rel=1e-9)


@pytest.mark.parametrize("k_s", [250.0, 1e3, 1e4])
def test_oblique_impact_sticks(k_s):
    # mu dv_n = 0.064 >> (2/7) |v_t|: the contact point's slip -v_y + R w is
    # driven to zero (exponentially, at rate mu N k_s (7/2)/m, up to 1e7 /s at
    # k_s = 1e4: the vanishing-slip stiffness). Then rolling: v_y = (5/7) v_y0.
    vy0 = -0.01
    dv, w, v1 = _oblique(vy0, 0.5, k_s)
    assert v1[1] == pytest.approx(5 / 7 * vy0, rel=1e-6)
    assert abs(-v1[1] + R_OB * w) < 1e-6 * abs(vy0)
    assert R_OB * w == pytest.approx(-2.5 * dv[1], rel=1e-9)


# --------------------------------------------------------------------------
# 7. Stiff and soft; elastic and strongly dissipative


@pytest.mark.parametrize("E", [1e8, 1e9, 1e10, 1e11, 1e12])
def test_stiffness_range_one_granule(E):
    # Young's modulus over four decades: the Hertz overlap spans 0.57 mm (more
    # than the clearance) to 12 um, the contact time 2 ms to 0.1 ms.
    sol, _ = run(pidjax.paper_scene(1, 1, E=E), F0=5e3, t_end=0.2)
    m = assert_hard(sol, F0=5e3, res_bound=STRONG_RES, lower=0.9)
    assert m.impacts > 10


@pytest.mark.parametrize(
    "E",
    [
        pytest.param(1e8, marks=slow),
        pytest.param(1e12, marks=slow),
    ],
)
def test_stiffness_range_stack(E):
    sol, _ = run(pidjax.paper_scene(3, E=E), F0=5e3, t_end=0.2)
    assert_hard(sol, F0=5e3, res_bound=STRONG_RES, lower=0.7)


@pytest.mark.parametrize("n, c", [(1, 1), (2, 2)])
def test_elastic_contacts_dissipate_nothing(n, c):
    # alpha_n = 0: the PID dissipates nothing (W_vis exactly 0) and the 1D
    # energy E_PS + E_PID + W_PS equals E_in. Loose bound: measured residual
    # 1.0e-7 at tol 1e-9 (1 granule, 39 impacts; 2.6 tol per impact), 150x the
    # paper law's 6.5e-10 in the same run; 1.1e-9 at tol 1e-11. 2 granules
    # c2: 1.6e-8 and 1.1e-10. Why (measured, docs/hard_cases.md): the steps
    # that cross an onset or an exit. Their length is learned from the error
    # estimate, which the damping term's delta^(1/4) kink dominates in the
    # paper law; without it the milder delta^(3/2) kink lets them grow, and
    # their energy error is larger than the estimate says. Capping the learned
    # entry / exit fractions at 0.002 gives 7.5e-9 (+3.6 % steps), but 3.0e-9
    # (from 6.5e-10) for the paper law; the W_vis channel of the error norm
    # plays no part (removing it: 6.5e-10 -> 8.7e-10).
    scene = pidjax.paper_scene(n, c, alpha_n=0.0)
    for tol, bound in ((1e-9, 5e-7), (1e-11, 1e-8)):
        sol, _ = run(scene, F0=5e3, t_end=0.2, tol=tol)
        m = assert_hard(sol, F0=5e3, res_bound=bound, lower=0.9 if n == 1 else 0.7)
        assert m.impacts > 5
        np.testing.assert_array_equal(sol.ledger.W_vis, 0.0)
        np.testing.assert_array_equal(sol.ledger.W_f, 0.0)


@pytest.mark.parametrize("e", [0.3, 0.5])
def test_strongly_dissipative_restitution(e):
    # alpha_n from the dimensionless law (scipy brentq): 0.80 for e = 0.3.
    alpha = alpha_for_restitution(e)
    assert restitution(alpha) == pytest.approx(e, abs=1e-10)
    for v in (0.01, 1.0):  # restitution is independent of speed
        _, e_pair, sol = pair_impact(v, alpha_n=alpha)
        assert e_pair == pytest.approx(e, rel=1e-6)
        assert float(sol.ledger.W_vis[-1]) > 0
        assert float(sol.energy_residual) < 1e-8
        assert float(sol.energy_residual) == pytest.approx(
            corrected_residual(sol), rel=1e-6
        )
    # A heavy wall sees alpha / sqrt(2) (m_eff = m/2 in the damping only).
    e_wall, sol = wall_impact(0.1, alpha_n=alpha)
    assert e_wall == pytest.approx(restitution(alpha / np.sqrt(2)), rel=1e-6)


def test_strongly_dissipative_paper_scene():
    alpha = alpha_for_restitution(0.3)
    sol, _ = run(pidjax.paper_scene(1, 1, alpha_n=alpha), F0=5e3, t_end=0.2)
    m = assert_hard(sol, F0=5e3, res_bound=STRONG_RES)
    assert m.impacts > 5
    # Most of the granule's energy goes at each impact: the PID has dissipated
    # far more than with the paper's nearly elastic law in the same window.
    ref, _ = run(pidjax.paper_scene(1, 1), F0=5e3, t_end=0.2)
    assert float(sol.ledger.W_vis[-1]) > 5 * float(ref.ledger.W_vis[-1])


# --------------------------------------------------------------------------
# 8. Long horizon: the residual does not drift


@pytest.mark.parametrize(
    "n, c",
    [
        (1, 1),
        pytest.param(2, 2, marks=slow),
        pytest.param(3, 1, marks=slow),
    ],
)
def test_residual_does_not_drift_over_30_s(n, c):
    sol, _ = run(pidjax.paper_scene(n, c), F0=5e3, t_end=30.0)
    assert_hard(sol, F0=5e3, res_bound=1e-8)
    led = sol.ledger
    ts = np.asarray(sol.ts)
    r = np.abs(np.asarray(led.residual())) / float(led.E_in[-1])
    r10, r30 = r[ts <= 10.0].max(), r.max()
    # Measured: the largest residual is reached before 10 s and not exceeded
    # after (1.16e-9, 1.04e-9, 4.72e-10 for 1, 2, 3 granules, which keep
    # colliding: 295, 313, 328 impacts in 30 s).
    assert r30 <= 1.5 * r10 + 1e-13
    # The signed residual moves less in the last 20 s than it did in the first
    # 10 (measured: by 2.5e-10, 9.3e-11, 6.9e-11).
    res = np.asarray(led.residual()) / float(led.E_in[-1])
    assert abs(res[-1] - res[np.searchsorted(ts, 10.0)]) <= max(r10, 1e-13)


# --------------------------------------------------------------------------
# 9. Tiny shocks: no impact, exactly linear


def _linear_ivp(ts, m, F0, t0=T0):
    def rhs(t, y):
        F = F0 * np.sin(np.pi * t / t0) if t < t0 else 0.0
        return [y[1], (F - K_PS * y[0] - C_PS * y[1]) / m]

    kw = dict(method="DOP853", rtol=1e-12, atol=1e-20, dense_output=True)
    a = solve_ivp(rhs, (0.0, t0), [0.0, 0.0], **kw)
    b = solve_ivp(rhs, (t0, ts[-1]), a.y[:, -1], **kw)
    return np.where(ts <= t0, a.sol(np.minimum(ts, t0)), b.sol(np.maximum(ts, t0)))


def _floating_2d():
    """2D, 3 granules, none touching anything (clearances >= 1 mm)."""
    pos = [[0.03, 0.03], [0.08, 0.05], [0.05, 0.09]]
    return pidjax.custom_scene(pos, 0.02, 0.3, (0.15, 0.12))


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda: pidjax.paper_scene(1, 1), id="1g-c1"),
        pytest.param(lambda: pidjax.paper_scene(2, 4), id="2g-c4"),
        pytest.param(_floating_2d, id="2d-floating"),
        pytest.param(lambda: pidjax.paper_scene(0), id="0g", marks=slow),
    ],
)
def test_tiny_shock_is_linear(make):
    scene = make()
    F0 = 10.0
    sol, _ = run(scene, F0=F0, t_end=2.0)
    m = assert_hard(sol, F0=F0, res_bound=1e-12)
    assert m.impacts == 0 and m.max_overlap == 0.0
    m_ps = float(scene.ps.m)
    ts = np.asarray(sol.ts)
    ref = _linear_ivp(ts, m_ps, F0)
    zmax, vmax = np.abs(ref[0]).max(), np.abs(ref[1]).max()
    # Measured: 5e-12 of the peak after the pulse, 3e-9 inside it (the dense
    # output of the pulse's steps).
    after = ts > 2 * T0
    np.testing.assert_allclose(sol.z, ref[0], rtol=0, atol=1e-8 * zmax)
    np.testing.assert_allclose(sol.z_dot, ref[1], rtol=0, atol=1e-8 * vmax)
    np.testing.assert_allclose(sol.z[after], ref[0][after], rtol=0, atol=1e-10 * zmax)
    np.testing.assert_allclose(sol.z_dot[after], ref[1][after], rtol=0, atol=1e-10 * vmax)
    # The closed form too, and the input energy.
    z_cf, _ = half_sine_response(ts, m_ps, F0=F0)
    np.testing.assert_allclose(sol.z[after], z_cf[after], rtol=0, atol=1e-10 * zmax)
    assert float(sol.ledger.E_in[-1]) == pytest.approx(input_energy(m_ps, F0=F0), rel=1e-9)
    # Granules untouched: at rest where they started, no dissipation.
    if scene.n_granules:
        np.testing.assert_array_equal(sol.positions, np.broadcast_to(
            np.asarray(scene.positions), sol.positions.shape))  # fmt: skip
        np.testing.assert_array_equal(sol.velocities, 0.0)
    np.testing.assert_array_equal(sol.ledger.W_vis, 0.0)
    np.testing.assert_array_equal(sol.ledger.W_f, 0.0)


def test_tiny_shock_response_scales_with_F0():
    # Linear: z / F0 is the same at 1 and 10 N, to the solver's accuracy (the
    # error scales are not proportional to F0, so the pulse's steps differ:
    # measured 2.9e-11 of the peak).
    scene = pidjax.paper_scene(1, 1)
    a, _ = run(scene, F0=10.0, t_end=2.0)
    b, _ = run(scene, F0=1.0, t_end=2.0)
    za, zb = np.asarray(a.z) / 10.0, np.asarray(b.z)
    np.testing.assert_allclose(za, zb, rtol=0, atol=1e-9 * np.abs(zb).max())


# --------------------------------------------------------------------------
# 10. Known silent failures of adaptive solvers

TOLS = tuple(10.0**-k for k in range(2, 13))


@pytest.mark.parametrize("solver", pidjax.SOLVERS)
@pytest.mark.parametrize(
    "F0, t0, factor",
    [(1e4, 1e-3, 0.5), (1e8, 1e-7, 2.0)],
    ids=["1e4N-1ms", "1e8N-100ns"],
)
def test_pulse_never_stepped_over_before_impacts(solver, F0, t0, factor):
    # (a) A strong shock that is followed by impacts: the pulse ends before the
    # first contact (z(t0) = 0.17 mm < d0; a 100-ns pulse of the same
    # impulse: much shorter than any sensible first step), so E_in has the
    # closed form of the 18.8 kg PS. Every tolerance, every solver. Measured
    # |E_in error| / tol <= 0.095 (1 ms), <= 1.31 (100 ns; tol bounds each
    # step's local error, the pulse takes several).
    scene = pidjax.paper_scene(1, 1)
    E_ref = input_energy(M_PS, F0=F0, t0=t0)
    for tol in TOLS:
        sol, _ = run(scene, F0=F0, t0=t0, t_end=0.05, tol=tol, solver=solver)
        assert bool(sol.ok)
        E_in = float(sol.ledger.E_in[-1])
        assert abs(E_in / E_ref - 1) <= max(factor * tol, 1e-12), (tol, E_in, E_ref)
        z = np.asarray(sol.z)
        assert np.abs(z).max() > 4e-3  # the PS did move (amplitude 5 mm)
        assert int(sol.stats.impacts) > 5


@pytest.mark.parametrize("solver", pidjax.SOLVERS)
@pytest.mark.parametrize("tol", [1e-3, 1e-7, 1e-11])
def test_no_step_accepted_deep_into_contact(solver, tol):
    # (b) High-order stages can all miss a contact only the last one sees
    # (Dopri8's 12 stages): the largest overlap must still be Hertz's.
    # Residual bound: tol bounds each step's local error, and every contact
    # takes several steps, so the residual grows with the impacts: 5 tol per
    # impact (measured at most 1.8: lawson5 at 1e-7, 1.1e-5 after 61 impacts).
    sol, _ = run(pidjax.paper_scene(1, 1), F0=1e4, t_end=0.2, tol=tol, solver=solver)
    bound = max(5 * tol * max(int(sol.stats.impacts), 1), 1e-10)
    m = assert_hard(sol, F0=1e4, res_bound=bound, lower=0.9)
    assert m.impacts > 20


@slow
@pytest.mark.parametrize("solver", pidjax.SOLVERS)
@pytest.mark.parametrize("tol", [1e-3, 1e-11])
def test_no_step_accepted_deep_into_contact_2d(solver, tol):
    sol, _ = run(pidjax.paper_scene(3), F0=1e4, t_end=0.2, tol=tol, solver=solver)
    bound = max(5 * tol * max(int(sol.stats.impacts), 1), 1e-10)
    m = assert_hard(sol, F0=1e4, res_bound=bound, lower=0.7)
    assert m.impacts > 20


# --------------------------------------------------------------------------
# Regression: resting stack contacts (see the note at the top)


@slow
def test_resting_stack_free_flight_steps():
    # The 5-granule stack at 5 kN: 0.05 s, mostly free flight (4 impacts).
    # Measured 97766 steps before 8cd9489 (every step clipped to the exit step
    # of a zero-overlap contact separating at 1e-18 m/s), 529 after.
    sol, _ = run(pidjax.paper_scene(5), F0=5e3, t_end=0.05)
    assert_hard(sol, F0=5e3, res_bound=STRONG_RES)
    assert int(sol.stats.steps) < 3000


# --------------------------------------------------------------------------
# 11. float32

_F32_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", False)
    import numpy as np
    import pidjax
    out = {}
    scene = pidjax.paper_scene(1, 1)
    try:
        pidjax.simulate(scene, F0=5e3, t_end=0.1)
        out["refused"] = False
    except ValueError as exc:
        out["refused"] = "allow_float32" in str(exc) and "float64" in str(exc)
    for tol in [float(t) for t in sys.argv[1:]]:
        sol = pidjax.simulate(scene, F0=5e3, t_end=0.5, fs=8000.0, tol=tol,
                              allow_float32=True, throw=False, max_steps=200_000)
        out[str(tol)] = dict(
            dtype=str(sol.z.dtype), ok=bool(sol.ok),
            residual=float(sol.energy_residual), steps=int(sol.stats.steps),
            rejected=int(sol.stats.rejected_steps), impacts=int(sol.stats.impacts),
            max_overlap=float(sol.stats.max_overlap),
            v=float(sol.stats.max_impact_speed),
            result=pidjax._integrate.result_name(sol.stats.result),
            z=np.asarray(sol.z, dtype=float)[::40].tolist(),
        )
    try:
        pidjax.paper_scene(3)
        out["stack"] = "built"
    except ValueError as exc:
        out["stack"] = str(exc)
    print(json.dumps(out))
    """
)


def _float32(*tols):
    import json

    env = {**os.environ, "JAX_ENABLE_X64": "0", "JAX_PLATFORMS": "cpu"}
    res = subprocess.run(
        [sys.executable, "-c", _F32_SCRIPT, *map(str, tols)],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@slow
def test_float32_refused_then_measured():
    # Refused without allow_float32; with it, at tol 1e-6 (0.5 s, 1 granule,
    # 5 kN): float32 all through, the run completes, residual ~1e-3 (measured
    # 8.6e-4; float64 at the same tol: 1.9e-4), largest overlap within 0.1 %
    # of float64's and within 3 % of Hertz's at its fastest impact. The
    # paper-stack scenes cannot even be built in float32 (the groove positions
    # round to a 3e-9 m overlap). docs/hard_cases.md has the numbers.
    out = _float32(1e-6)
    assert out["refused"] is True
    r = out["1e-06"]
    assert r["dtype"] == "float32" and r["ok"]
    assert 1e-5 < r["residual"] < 1e-2
    assert r["impacts"] > 50
    hz = hertz_overlap(1.2, 33.2e-3 / 2, r["v"])
    assert 0.95 * hz < r["max_overlap"] < 1.03 * hz
    assert "overlap" in out["stack"]


@slow
def test_float32_default_tolerance_fails_loudly():
    # At the default tol 1e-9 float32 cannot meet the error norm (positions
    # of centimetres, errors against micrometre overlaps: below float32's
    # resolution): the run exhausts its step budget, reported, not truncated
    # silently. Measured: with max_steps = 200 000, 77 k accepted and 123 k
    # rejected steps by 0.05 s of 0.5 s (with the default budget of 4 M:
    # 3.9 M rejected, 30 s of CPU).
    out = _float32(1e-9, 1e-4)
    r = out["1e-09"]
    assert not r["ok"] and r["result"] == "max_steps_reached"
    assert r["steps"] + r["rejected"] >= 200_000
    assert out["0.0001"]["ok"] and out["0.0001"]["residual"] < 1e-2
