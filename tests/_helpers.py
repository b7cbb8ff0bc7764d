"""Independent references for the physics tests (closed forms and scipy integrals).

Nothing here calls pidjax's physics: every truth is derived by hand (noted at
each function) or integrated with scipy from the equations written out again
in numpy. `paper_run` only caches `pidjax.simulate` runs that several tests
share, so that each (scene shape, solver) combination compiles once.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.integrate import quad, solve_ivp
from scipy.special import beta as beta_function

import pidjax

# Table 1-2 of the paper (docs/paper_reading.md#the-system), written out again.
M_TOTAL = 20.0  # kg
K_PS = 8.0e4  # N/m
C_PS = 25.30  # N s/m
M_PS = 18.8  # kg, M - N m for every PID (6 % granule mass ratio)
E_STEEL = 200e9  # Pa
NU_STEEL = 0.3
RHO_STEEL = 7850.0  # kg/m^3
ALPHA_N = 6.313e-3
# Two bodies of the same material: 1/E_eff = 2 (1 - nu^2) / E.
E_EFF = E_STEEL / (2.0 * (1.0 - NU_STEEL**2))

# Every run of the default suite samples 4001 points (0 ... t_end), so that the
# compiled solve of a scene shape is shared by all tests that use it.
N_SAMPLES = 4000


def fs_for(t_end: float) -> float:
    """Sampling rate giving exactly N_SAMPLES + 1 samples on [0, t_end] [Hz]."""
    return N_SAMPLES / t_end


def granule_mass(R: float) -> float:
    """Mass of a steel sphere of radius R [kg]."""
    return RHO_STEEL * 4.0 / 3.0 * np.pi * R**3


# --------------------------------------------------------------------------
# Hertz impact (alpha_n = 0).
#
# Energy: m v^2/2 = m d'^2/2 + (2/5) A d^(5/2), A = (4/3) E_eff sqrt(R_eff). The
# peak overlap is d_m = (5 m v^2 / (4 A))^(2/5) = (15 m v^2/(16 E_eff sqrt R))^(2/5)
# and the contact time t_c = 2 (d_m / v) int_0^1 dx / sqrt(1 - x^(5/2))
# = 2 (d_m/v) (2/5) B(2/5, 1/2): t_c = c (m^2 / (R E_eff^2 v))^(1/5) with
# c = (4/5) B(2/5, 1/2) (15/16)^(2/5) = 2.868266 (the usual rounding 2.8683).

HERTZ_TIME_ROUNDED = 2.8683
HERTZ_TIME_EXACT = 0.8 * beta_function(0.4, 0.5) * (15.0 / 16.0) ** 0.4


def hertz_contact_time(m_eff, R_eff, v, const=HERTZ_TIME_ROUNDED):
    """Elastic Hertz contact time [s] at approach speed v [m/s]."""
    return const * (m_eff**2 / (R_eff * E_EFF**2 * v)) ** 0.2


def hertz_max_overlap(m_eff, R_eff, v):
    """Elastic Hertz peak overlap [m] at approach speed v [m/s]."""
    return (15.0 * m_eff * v**2 / (16.0 * E_EFF * np.sqrt(R_eff))) ** 0.4


def contact_window(t, delta):
    """Onset, release and peak of the first contact in a sampled overlap series.

    Onset and release: linear interpolation of the zero crossings; peak: the
    vertex of the parabola through the largest sample and its neighbours.
    Returns (t_on, t_off, delta_max).
    """
    t, delta = np.asarray(t), np.asarray(delta)
    inside = np.flatnonzero(delta > 0)
    assert inside.size > 10, "the sampled overlap never becomes positive"
    i0 = inside[0]
    # The first contact: the run of consecutive positive samples from i0.
    breaks = np.flatnonzero(np.diff(inside) > 1)
    i1 = inside[breaks[0]] if breaks.size else inside[-1]
    assert 0 < i0 and i1 + 1 < t.size, "the contact is not inside the window"
    t_on = t[i0 - 1] - delta[i0 - 1] * (t[i0] - t[i0 - 1]) / (delta[i0] - delta[i0 - 1])
    t_off = t[i1] - delta[i1] * (t[i1 + 1] - t[i1]) / (delta[i1 + 1] - delta[i1])
    k = i0 + int(np.argmax(delta[i0 : i1 + 1]))
    y0, y1, y2 = delta[k - 1], delta[k], delta[k + 1]
    peak = y1 + (y0 - y2) ** 2 / (8.0 * (2.0 * y1 - y0 - y2))
    return t_on, t_off, peak


# --------------------------------------------------------------------------
# Restitution of the damped law, from its dimensionless form.


@functools.cache
def restitution(alpha: float) -> float:
    """e of `x'' = -x^(3/2) - alpha x^(1/4) x'`, x(0) = 0, x'(0) = 1 (DOP853, rtol 1e-12).

    Scaling d = (m_eff v^2/A)^(2/5) x and t by (m_eff v^2/A)^(2/5) / v turns
    Eq. 2 into this equation, so e = -x'(t) at the return to x = 0 depends on
    alpha alone (the law is not clipped: contact ends when x returns to 0).
    For alpha above about 2.1 the contact never ends (x decays without
    returning to zero): e = 0. The one integrator of this law for the tests
    (`tests/_hard_helpers` uses it too).
    """

    def rhs(_, y):
        x = max(y[0], 0.0)
        return [y[1], -(x**1.5) - alpha * x**0.25 * y[1]]

    def release(_, y):
        return y[0]

    release.terminal = True
    release.direction = -1
    sol = solve_ivp(
        rhs, (0.0, 100.0), [0.0, 1.0], method="DOP853", rtol=1e-12, atol=1e-14,
        events=release,
    )  # fmt: skip
    assert sol.status in (0, 1), sol.message
    if sol.status != 1:
        return 0.0
    return float(-sol.y_events[0][0][1])


# --------------------------------------------------------------------------
# The linear PS under the half-sine shock, in closed form.


def half_sine_response(t, m, K=K_PS, C=C_PS, F0=100.0, t0=1e-3):
    """z(t), z'(t) of `m z'' + C z' + K z = F0 sin(pi t/t0) [t < t0]`, at rest at 0.

    During the pulse: z = a sin(W t) + b cos(W t) + e^(-beta t) (c1 cos wd t +
    c2 sin wd t), W = pi/t0, with (a, b) solving (K - m W^2) a - C W b = F0,
    C W a + (K - m W^2) b = 0, and c1 = -b, c2 = (beta c1 - a W)/wd from
    z(0) = z'(0) = 0. After it: the free damped oscillation from z(t0), z'(t0).
    """
    t = np.asarray(t, dtype=float)
    W = np.pi / t0
    beta = C / (2.0 * m)
    wd = np.sqrt(K / m - beta**2)
    a, b = np.linalg.solve(
        np.array([[K - m * W**2, -C * W], [C * W, K - m * W**2]]), [F0, 0.0]
    )
    c1 = -b
    c2 = (beta * c1 - a * W) / wd

    def damped(s, p, q):
        """e^(-beta s) (p cos wd s + q sin wd s) and its derivative."""
        e, co, si = np.exp(-beta * s), np.cos(wd * s), np.sin(wd * s)
        return e * (p * co + q * si), e * (
            (wd * q - beta * p) * co - (wd * p + beta * q) * si
        )

    def during(s):
        zh, vh = damped(s, c1, c2)
        return (
            a * np.sin(W * s) + b * np.cos(W * s) + zh,
            W * (a * np.cos(W * s) - b * np.sin(W * s)) + vh,
        )

    z1, v1 = during(t0)
    z_in, v_in = during(np.minimum(t, t0))
    z_out, v_out = damped(np.maximum(t - t0, 0.0), z1, (v1 + beta * z1) / wd)
    pulse = t < t0
    return np.where(pulse, z_in, z_out), np.where(pulse, v_in, v_out)


def input_energy(m, K=K_PS, C=C_PS, F0=100.0, t0=1e-3):
    """`E_in = int_0^t0 F z' dt` of the linear response [J] (scipy quad)."""
    value, _ = quad(
        lambda s: F0 * np.sin(np.pi * s / t0) * half_sine_response(s, m, K, C, F0, t0)[1],
        0.0, t0, epsabs=0.0, epsrel=1e-13, limit=200,
    )  # fmt: skip
    return value


# --------------------------------------------------------------------------
# Shared runs.


@functools.cache
def paper_run(n, config=1, *, F0=5e3, t_end=2.0, fs=2000.0, tol=1e-9, solver="lawson5"):
    """A cached `pidjax.simulate` run of a paper scene."""
    scene = pidjax.paper_scene(n, config)
    return pidjax.simulate(scene, F0=F0, t_end=t_end, fs=fs, tol=tol, solver=solver)
