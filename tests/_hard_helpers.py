"""Independent references and shared checks for the hard cases (docs/hard_cases.md).

Nothing here calls pidjax's physics to make a truth: bounds and references are
closed forms derived in the docstrings, or scipy integrals of the equations
written out again in numpy. pidjax is only *run* here (`run`, `CASES`), so that
the tests and the table of `docs/hard_cases.md` share one definition of each
case.

The table of `docs/hard_cases.md` is regenerated with

    python tests/_hard_helpers.py TABLE.md

(each case is run twice, the second run timed, so wall times exclude
compilation); the text around it is written by hand.
"""

from __future__ import annotations

import functools
import sys
import time
import warnings
from dataclasses import dataclass, field

import jax
import numpy as np
from _helpers import (
    C_PS,
    K_PS,
    M_PS,
    N_SAMPLES,
    fs_for,
    half_sine_response,
    input_energy,
    restitution,
)
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

import pidjax

__all__ = [
    "C_PS",
    "K_PS",
    "M_PS",
    "N_SAMPLES",
    "fs_for",
    "half_sine_response",
    "input_energy",
    "restitution",
]

E_STEEL, NU_STEEL = 200e9, 0.3
T0 = 1e-3  # the paper's pulse [s]

# Granule (mass [kg], radius [m]) of every paper scene (Tables 3-4).
GRANULE = {1: (1.2, 33.2e-3), 2: (0.6, 26.3e-3), 3: (0.4, 23.0e-3), 5: (0.24, 19.4e-3)}
GRANULE[8] = (0.15, 16.6e-3)

PAPER_SCENES = [(0, 1), (1, 1), (1, 2), (1, 3), *[(2, c) for c in range(1, 7)]]
PAPER_SCENES += [(3, 1), (5, 1), (8, 1)]

# Stated slack of the no-tunnelling check: the largest overlap may exceed the
# Hertz bound of the fastest impact by at most this factor (a few per cent:
# the onset speed is measured over the step that opened the contact).
HERTZ_SLACK = 1.03


# --------------------------------------------------------------------------
# Hertz bounds


def e_eff(E=E_STEEL, nu=NU_STEEL):
    """`E_eff` of two bodies of one material, `E / (2 (1 - nu^2))` [Pa]."""
    return E / (2.0 * (1.0 - nu**2))


def hertz_A(R_eff, E=E_STEEL, nu=NU_STEEL):
    """Hertz constant `(4/3) E_eff sqrt(R_eff)` [N/m^1.5]."""
    return 4.0 / 3.0 * e_eff(E, nu) * np.sqrt(R_eff)


def hertz_overlap(m_eff, R_eff, v, E=E_STEEL, nu=NU_STEEL):
    """Peak overlap of an elastic impact at speed v: `m v^2/2 = (2/5) A d^(5/2)` [m]."""
    return (5.0 * m_eff * v**2 / (4.0 * hertz_A(R_eff, E, nu))) ** 0.4


def driven_overlap(m, R_eff, v, accel, E=E_STEEL, nu=NU_STEEL):
    """Peak overlap of a granule hit at speed v by a wall that keeps accelerating [m].

    In the wall's frame the granule feels the inertial force `m a` towards the
    wall, whose work over the compression adds to the kinetic energy:
    `(2/5) A d^(5/2) = m v^2/2 + m a d` at the peak, for `|a| <= accel` (an
    upper bound: the wall's acceleration during the pulse is at most
    `F0 / m_ps`, the spring and the contact only oppose it). accel = 0 gives
    `hertz_overlap`.
    """
    A = hertz_A(R_eff, E, nu)
    d_free = hertz_overlap(m, R_eff, v, E, nu) if v > 0 else 0.0
    if accel <= 0:
        return d_free
    f = lambda d: 0.4 * A * d**2.5 - 0.5 * m * v**2 - m * accel * d  # noqa: E731
    hi = max(d_free, (2.5 * m * accel / A) ** (2.0 / 3.0), 1e-12)
    while f(hi) < 0:
        hi *= 2.0
    return brentq(f, 0.0 if v > 0 else 1e-30, hi, xtol=1e-18, rtol=1e-12)


def energy_overlap_bound(E_in, R_eff, E=E_STEEL, nu=NU_STEEL):
    """Largest overlap the input energy could pay for: `(2/5) A d^(5/2) <= E_in` [m].

    Dissipation is non-negative, so no contact's elastic energy can exceed the
    work done by the shock: a hard, if loose, bound for any contact of any
    scene.
    """
    return (2.5 * E_in / hertz_A(R_eff, E, nu)) ** 0.4


def pulse_peak_z(m_ps=M_PS, F0=1.0, t0=T0):
    """Largest PS displacement during the pulse, `z(t0)` of the linear response [m].

    For a pulse much shorter than the period z rises monotonically until t0.
    """
    return float(half_sine_response(t0, m_ps, F0=F0, t0=t0)[0])


def left_wall_gap(scene) -> float:
    """Smallest gap between a granule and the left (-x) wall at t = 0 [m]."""
    p = np.asarray(scene.positions)
    x = p if p.ndim == 1 else p[:, 0]
    return float(np.min(x - np.asarray(scene.radii), initial=np.inf))


def pulse_drives_contact(scene, F0, t0=T0) -> bool:
    """Whether a granule can be in contact with the left wall during the pulse.

    The pulse pushes the PS towards +x, so its left wall advances by at most
    the linear `z(t0)` (a contact only slows it).
    """
    m_ps = float(scene.ps.m)
    return left_wall_gap(scene) < pulse_peak_z(m_ps, F0, t0)


def free_flight_accel(m_ps, F0, t0=T0, K=K_PS, C=C_PS):
    """Bound on the PS's acceleration after the pulse, `(K |z| + C |z'|) / m_ps` [m/s^2].

    The PID only takes energy from the PS, so `E_PS <= E_in` of the linear PS
    (whose pulse pushes no granule: contacts during the pulse only lower it),
    `|z| <= sqrt(2 E_in / K)` and `|z'| <= sqrt(2 E_in / m_ps)`.
    """
    E = input_energy(m_ps, K, C, F0=abs(F0), t0=t0)
    return (K * np.sqrt(2 * E / K) + C * np.sqrt(2 * E / m_ps)) / m_ps


def overlap_bound(scene, F0, v, t0=T0, *, chain=False):
    """The Hertz no-tunnelling bound of a run whose fastest impact had speed v [m].

    Wall law with an immobile wall (m_eff = the granule's mass, R_eff = R/2):
    with the largest mass and the smallest radius it bounds every wall and pair
    contact of the scene (a pair has at most that mass and at least that
    radius). `chain=True` uses the total granule mass instead: a granule
    backed by others can load a contact with their momentum too. The wall
    keeps accelerating during a contact, by at most `F0 / m_ps` while the
    pulse lasts (if it can reach a granule then) and `free_flight_accel`
    after: `driven_overlap` with the larger (it matters for long, soft
    contacts: 6 % at E = 1e8 Pa).
    """
    masses, radii = np.asarray(scene.masses), np.asarray(scene.radii)
    m = float(np.sum(masses) if chain else np.max(masses))
    R = float(np.min(radii))
    E, nu = float(scene.material.E), float(scene.material.nu)
    m_ps = float(scene.ps.m)
    K, C = float(scene.ps.K), float(scene.ps.C)
    accel = free_flight_accel(m_ps, F0, t0, K, C)
    if pulse_drives_contact(scene, F0, t0):
        accel = max(accel, abs(F0) / m_ps)
    return driven_overlap(m, R / 2, v, accel, E, nu)


def initial_closing_speed(scene) -> float:
    """Largest approach speed of the contacts closed at t = 0 [m/s] (PS at rest).

    From the layout alone (numpy): the controller counts such contacts as
    impacts at t = 0 with this speed, which `assert_hard` checks against it.
    """
    p, v = np.asarray(scene.positions), np.asarray(scene.velocities)
    R = np.asarray(scene.radii)
    if p.ndim == 1:
        p, v = p[:, None], v[:, None]
    size = np.atleast_1d(np.asarray(scene.length if p.shape[1] == 1 else scene.size))
    tol = 1e-9 * float(np.max(R, initial=1.0))
    speeds = [0.0]
    for k in range(p.shape[1]):
        lo, hi = p[:, k] - R <= tol, size[k] - p[:, k] - R <= tol
        speeds += list(np.maximum(-v[lo, k], 0.0)) + list(np.maximum(v[hi, k], 0.0))
    for i in range(len(R)):
        for j in range(i + 1, len(R)):
            d = p[j] - p[i]
            r = np.linalg.norm(d)
            if r <= R[i] + R[j] + tol:
                speeds.append(max(float(np.dot(v[i] - v[j], d / r)), 0.0))
    return float(max(speeds))


# --------------------------------------------------------------------------
# Checks shared by every hard case


def nonfinite_fields(sol) -> list[str]:
    """Names of the Solution's float fields that hold a NaN or an inf."""
    bad = []
    named = {
        "ts": sol.ts,
        "z": sol.z,
        "z_dot": sol.z_dot,
        "positions": sol.positions,
        "velocities": sol.velocities,
        "spins": sol.spins,
        "max_overlap": sol.stats.max_overlap,
        "max_impact_speed": sol.stats.max_impact_speed,
    }
    for k in ("E_in", "E_PS", "E_PID", "W_PS", "W_vis", "W_f"):
        named[f"ledger.{k}"] = getattr(sol.ledger, k)
    for name, x in named.items():
        if x is not None and not np.all(np.isfinite(np.asarray(x))):
            bad.append(name)
    return bad


@dataclass
class Measure:
    """What a hard case measured (one row of the table)."""

    case: str
    ok: bool
    residual: float
    max_overlap: float
    hertz: float  # plain wall-law Hertz overlap at the fastest impact speed [m]
    bound: float  # the bound actually applied (driven if the pulse drives) [m]
    impacts: int
    steps: int
    rejected: int
    wall: float = float("nan")
    note: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def ratio(self):
        return self.max_overlap / self.hertz if self.hertz > 0 else float("nan")


def measure(case, sol, *, F0, t0=T0, wall=float("nan"), note="", chain=False) -> Measure:
    """The row of a run: residual, largest overlap against its Hertz values, steps."""
    scene = sol.scene
    v = max(float(sol.stats.max_impact_speed), initial_closing_speed(scene))
    if scene.n_granules and (v > 0 or float(sol.stats.max_overlap) > 0):
        m = float(np.max(scene.masses))
        R = float(np.min(scene.radii))
        E, nu = float(scene.material.E), float(scene.material.nu)
        hz = hertz_overlap(m, R / 2, v, E, nu) if v > 0 else 0.0
        bound = overlap_bound(scene, F0, v, t0, chain=chain)
    else:
        hz = bound = 0.0
    return Measure(
        case=case,
        ok=bool(sol.ok),
        residual=float(sol.energy_residual),
        max_overlap=float(sol.stats.max_overlap),
        hertz=hz,
        bound=bound,
        impacts=int(sol.stats.impacts),
        steps=int(sol.stats.steps),
        rejected=int(sol.stats.rejected_steps),
        wall=wall,
        note=note,
    )


def assert_hard(
    sol,
    *,
    F0,
    res_bound,
    t0=T0,
    slack=HERTZ_SLACK,
    lower=None,
    chain=False,
):
    """The checks every hard case makes (docs/hard_cases.md); returns the `Measure`.

    - the run reached t_end (`sol.ok`; with throw=True a failure already
      raised, naming its result code);
    - no NaN or inf anywhere in the Solution;
    - energy residual <= res_bound;
    - an overlap was recorded iff a contact happened (impacts > 0, or a
      contact closed at t = 0 and driven by the pulse);
    - no tunnelling: the largest overlap is at most `slack` times the Hertz
      bound of the fastest approach (`overlap_bound`, `chain` for granules
      backed by others), and at most what the input energy can pay for
      (`energy_overlap_bound`);
    - `lower`, if given: at least that fraction of the plain Hertz value (a
      largest overlap recorded far from the peak would show up here). Not for
      grazing or chattering contacts, whose overlap geometry limits far below
      Hertz.
    """
    assert bool(sol.ok), pidjax._integrate.result_name(sol.stats.result)
    bad = nonfinite_fields(sol)
    assert not bad, f"non-finite values in {bad}"
    res = float(sol.energy_residual)
    assert res <= res_bound, f"energy residual {res:.3e} > {res_bound:.1e}"
    m = measure("", sol, F0=F0, t0=t0, chain=chain)
    scene = sol.scene
    closed_at_start = pulse_drives_contact(scene, F0, t0) and left_wall_gap(scene) <= 0
    closed_at_start |= initial_closing_speed(scene) > 0
    v0 = initial_closing_speed(scene)
    assert float(sol.stats.max_impact_speed) >= v0 * (1 - 1e-12), (
        "a contact closing at t = 0 is missing from max_impact_speed"
    )
    if m.impacts > 0:
        assert m.max_overlap > 0, "impacts counted but no overlap recorded"
    if m.max_overlap > 0:
        assert m.impacts > 0 or closed_at_start or scene.n_granules > 1
        assert m.max_overlap <= slack * m.bound, (
            f"max overlap {m.max_overlap:.4e} m > {slack} x Hertz bound {m.bound:.4e} m "
            f"(v = {float(sol.stats.max_impact_speed):.4g} m/s): tunnelling"
        )
        R = float(np.min(scene.radii))
        E, nu = float(scene.material.E), float(scene.material.nu)
        energy = corrected_budget(sol)  # E_in + initial motion
        e_bound = energy_overlap_bound(energy, R / 2, E, nu)
        assert m.max_overlap <= e_bound, (m.max_overlap, e_bound)
        if lower is not None:
            assert m.ratio >= lower, f"max overlap only {m.ratio:.3f} x Hertz"
    return m


# --------------------------------------------------------------------------
# Closed forms of the linear PS


@functools.cache
def first_peak(m_ps=M_PS, t0=T0):
    """Time [s] and value [m] of the first maximum of z for F0 = 1 N (linear)."""
    wd = np.sqrt(K_PS / m_ps - (C_PS / (2 * m_ps)) ** 2)
    quarter = np.pi / (2 * wd)
    f = lambda t: -float(half_sine_response(t, m_ps, F0=1.0, t0=t0)[0])  # noqa: E731
    r = minimize_scalar(
        f, bounds=(t0, t0 + 2 * quarter), method="bounded", options={"xatol": 1e-13}
    )
    return float(r.x), -float(r.fun)


def touch_threshold(d0, m_ps=M_PS, t0=T0):
    """F0 [N] at which the linear PS's first peak just reaches a clearance d0.

    The response is linear in F0, so F0* = d0 / z_peak(F0 = 1 N).
    """
    return d0 / first_peak(m_ps, t0)[1]


def graze_impulse(eps, z_peak, m_ps=M_PS, R=33.2e-3, E=E_STEEL, nu=NU_STEEL):
    """Momentum [kg m/s] a wall grazing a resting granule by eps transfers to it.

    Near its peak the wall moves as `z_p - a s^2/2` (a = K z_p / m_ps, since
    z' = 0 there), so the overlap is `eps - a s^2/2` for |s| < s0 = sqrt(2 eps/a).
    If the granule barely moves during that window (its displacement ~ F s0^2/m
    is checked to be << eps in the test), the impulse of the elastic force is
    `A int (eps - a s^2/2)^(3/2) ds = A eps^(3/2) s0 int_{-1}^{1} (1-u^2)^(3/2) du`
    `= A eps^(3/2) s0 (3 pi / 8)`; the damping term `gamma delta'` is odd in s
    and transfers nothing.
    """
    a = K_PS * z_peak / m_ps
    s0 = np.sqrt(2 * eps / a)
    return hertz_A(R / 2, E, nu) * eps**1.5 * s0 * 3 * np.pi / 8


# --------------------------------------------------------------------------
# Restitution of the damped law (dimensionless, scipy)


@functools.cache
def alpha_for_restitution(e: float) -> float:
    """The alpha_n whose dimensionless law gives restitution e (brentq on `restitution`)."""
    return brentq(lambda a: restitution(a) - e, 1e-4, 2.0, xtol=1e-13)


# --------------------------------------------------------------------------
# An independent 1D model (numpy + scipy), from docs/paper_reading.md#the-system


def reference_1d(
    x0, R, m, L, *, F0, t_end, t0=T0, M=20.0, alpha_n=6.313e-3, v0=None, max_step=None
):
    """PS + N granules on a line, Eq. 1-2 written again, integrated by DOP853.

    State (z, z', x_i, v_i, E_in, W_vis). Walls at z and z + L (wall law: R_eff
    = R/2, m_eff = m/2 in the damping, as docs/paper_reading.md#wall-contact),
    pairs with the reduced radius and mass. Returns the scipy solution (dense
    output) and a function giving the contact overlaps of a state.
    """
    x0 = np.asarray(x0, float)
    n = x0.size
    R = np.broadcast_to(np.asarray(R, float), (n,))
    m = np.broadcast_to(np.asarray(m, float), (n,))
    m_ps = M - m.sum()
    i, j = np.triu_indices(n, 1)
    Aw = hertz_A(R / 2)
    Ap = hertz_A(R[i] * R[j] / (R[i] + R[j]))
    gw = alpha_n * np.sqrt(m / 2 * Aw)
    gp = alpha_n * np.sqrt(m[i] * m[j] / (m[i] + m[j]) * Ap)

    def law(d, dd, A, g):
        pos = d > 0
        ds = np.where(pos, d, 0.0)
        force = np.where(pos, A * ds**1.5 + g * ds**0.25 * dd, 0.0)
        diss = np.where(pos, g * ds**0.25 * dd**2, 0.0)
        return force, diss

    def overlaps(y):
        z, x = y[0], y[2 : 2 + n]
        return R - (x - z), R - (z + L - x), R[i] + R[j] - np.abs(x[j] - x[i])

    def rhs(t, y):
        z, zd = y[0], y[1]
        x, v = y[2 : 2 + n], y[2 + n : 2 + 2 * n]
        dl, dr, dp = overlaps(y)
        fl, pl = law(dl, -(v - zd), Aw, gw)
        fr, pr = law(dr, v - zd, Aw, gw)
        sgn = np.where(x[j] >= x[i], 1.0, -1.0)
        fp, pp = law(dp, -(v[j] - v[i]) * sgn, Ap, gp)
        f = fl - fr
        np.add.at(f, i, -fp * sgn)
        np.add.at(f, j, fp * sgn)
        F = F0 * np.sin(np.pi * t / t0) if t < t0 else 0.0
        Fd = np.sum(fr - fl)
        zdd = (F + Fd - K_PS * z - C_PS * zd) / m_ps
        return np.concatenate(
            [[zd, zdd], v, f / m, [F * zd, pl.sum() + pr.sum() + pp.sum()]]
        )

    v0 = np.zeros(n) if v0 is None else np.asarray(v0, float)
    y0 = np.concatenate([[0.0, 0.0], x0, v0, [0.0, 0.0]])
    kw = dict(method="DOP853", rtol=1e-12, atol=1e-16, dense_output=True)
    if max_step is not None:
        kw["max_step"] = max_step
    a = solve_ivp(rhs, (0.0, t0), y0, **kw)
    b = solve_ivp(rhs, (t0, t_end), a.y[:, -1], **kw)
    assert a.status == 0 and b.status == 0

    def at(t):
        t = np.asarray(t, float)
        out = np.where(t <= t0, a.sol(np.minimum(t, t0)), b.sol(np.maximum(t, t0)))
        return out

    return at, overlaps


# --------------------------------------------------------------------------
# Conservation laws


def momentum_error(sol, *, F0, t0=T0) -> float:
    """Largest violation of the x-momentum balance of PS + granules, relative [-].

    `d/dt (m_ps z' + sum m_i u_i) = F(t) - K z - C z'` (contact forces are
    internal): integrated, `p(t) - p(0) = int F - K int z - C (z - z(0))`,
    with `int_0^t F = (F0 t0/pi)(1 - cos(pi t/t0))` during the pulse and
    `2 F0 t0/pi` after; `int z` by Simpson's rule on the samples. Relative to
    the shock impulse `2 F0 t0/pi`.
    """
    from scipy.integrate import cumulative_simpson

    ts, z, zd = np.asarray(sol.ts), np.asarray(sol.z), np.asarray(sol.z_dot)
    u = np.asarray(sol.velocities)
    ux = u if u.ndim == 2 else u[..., 0]
    m = np.asarray(sol.scene.masses)
    m_ps = float(sol.scene.ps.m)
    K, C = float(sol.scene.ps.K), float(sol.scene.ps.C)
    p = m_ps * zd + ux @ m
    impulse = np.where(
        ts < t0, F0 * t0 / np.pi * (1 - np.cos(np.pi * ts / t0)), 2 * F0 * t0 / np.pi
    )
    rhs = impulse - K * cumulative_simpson(z, x=ts, initial=0.0) - C * (z - z[0])
    return float(np.max(np.abs(p - p[0] - rhs)) / (2 * F0 * t0 / np.pi))


def corrected_budget(sol) -> float:
    """`E_in(t_end) + E(0)`, `E(0) = E_PS(0) + E_PID(0)`: all the energy a run has [J]."""
    led = sol.ledger
    return float(led.E_in[-1]) + float(led.E_PS[0]) + float(led.E_PID[0])


def corrected_residual(sol) -> float:
    """Energy residual counting the initial energy of moving granules [-].

    `E_in(t) + E(0) = E_PS + E_PID + W_PS + W_vis + W_f`, with
    `E(0) = E_PS(0) + E_PID(0)`, relative to `E_in(t_end) + E(0)`: the balance
    of Eq. 3-6 for a scene that does not start at rest.
    """
    led = sol.ledger
    E0 = float(led.E_PS[0]) + float(led.E_PID[0])
    terms = [np.asarray(getattr(led, k)) for k in ("E_PS", "E_PID", "W_PS", "W_vis", "W_f")]
    r = np.asarray(led.E_in) + E0 - sum(terms)
    return float(np.max(np.abs(r)) / (float(led.E_in[-1]) + E0))


# --------------------------------------------------------------------------
# Single impacts (1D), measured from the sampled trajectory


def pair_impact(v, *, alpha_n, R=26.3e-3, m=0.6, tol=1e-9):
    """Two granules approaching head-on at v/2 each in a 1 m container.

    Returns (peak overlap from the samples [m], restitution, Solution). The
    initial gap is `0.3 v t_c`; a small pulse only sets the solver's scales.
    """
    t_c = 2.8683 * ((m / 2) ** 2 / (R / 2 * e_eff() ** 2 * v)) ** 0.2
    gap = 0.3 * v * t_c
    L = 1.0
    x0 = [L / 2 - R - gap / 2, L / 2 + R + gap / 2]
    t0 = 0.05 * t_c
    F0 = 0.5 * v * np.pi * 20.0 / (2.0 * t0)
    scene = pidjax.custom_scene(x0, R, m, L, velocities=[v / 2, -v / 2], alpha_n=alpha_n)
    t_end = 2.5 * t_c
    sol, _ = run(scene, F0=F0, t0=t0, t_end=t_end, tol=tol)
    p = np.asarray(sol.positions)
    assert np.all(p[:, 0] - R > np.asarray(sol.z))  # no wall touched
    overlap = 2 * R - (p[:, 1] - p[:, 0])
    u = np.asarray(sol.velocities[-1])
    return float(overlap.max()), float((u[1] - u[0]) / v), sol


def wall_impact(v, *, alpha_n, R=33.2e-3, m=1.2, tol=1e-9):
    """A resting granule struck by the left wall of a 1e9-kg PS moving at v.

    The PS gets its speed from a short pulse and flies into the granule
    `0.3 v t_c` away; at this mass the wall is immobile (recoil 1e-9 of v).
    Returns (restitution, Solution).
    """
    M = 1e9
    t_c = 2.8683 * (m**2 / (R / 2 * e_eff() ** 2 * v)) ** 0.2
    t0 = 0.05 * t_c
    gap = 0.3 * v * t_c
    m_ps = M - m
    F0 = v * np.pi * m_ps / (2.0 * t0)
    scene = pidjax.custom_scene([R + gap], R, m, 2 * R + gap + 0.1, M=M, alpha_n=alpha_n)
    t_end = t0 + 3.0 * t_c
    sol, _ = run(scene, F0=F0, t0=t0, t_end=t_end, tol=tol)
    v_wall = float(half_sine_response(t0, m_ps, F0=F0, t0=t0)[1])
    e = (float(sol.velocities[-1, 0]) - float(sol.z_dot[-1])) / v_wall
    return e, sol


# --------------------------------------------------------------------------
# Running pidjax (every default run samples N_SAMPLES + 1 points, so one scene
# shape compiles once per solver)


def run(scene, *, F0, t_end, throw=True, **kw):
    """`pidjax.simulate` with N_SAMPLES + 1 samples; returns (sol, wall time [s]).

    Beyond t_end = 4 s that grid takes no sample inside the 1 ms pulse, which
    `simulate` warns about (`SamplingWarning`); the hard cases check the
    ledger and the statistics, which do not depend on fs
    (`test_sampling_rate_does_not_change_the_integration`), so the warning is
    silenced here, for the default grid only.
    """
    coarse_ok = "fs" not in kw
    kw.setdefault("fs", fs_for(t_end))
    t = time.perf_counter()
    with warnings.catch_warnings():
        if coarse_ok:
            warnings.simplefilter("ignore", pidjax._integrate.SamplingWarning)
        # The hard cases go beyond Hertz theory's range on purpose (E = 1e8 Pa,
        # 1e5 N): they test the integration of the law as given.
        warnings.simplefilter("ignore", pidjax.ContactStrainWarning)
        sol = pidjax.simulate(scene, F0=F0, t_end=t_end, throw=throw, **kw)
    jax.block_until_ready(sol.z)
    return sol, time.perf_counter() - t


# --------------------------------------------------------------------------
# The table of docs/hard_cases.md


def _row(m: Measure) -> str:
    ratio = f"{m.ratio:.3f}" if np.isfinite(m.ratio) else "-"
    bnd = f"{m.max_overlap / m.bound:.3f}" if m.bound > 0 else "-"
    res = f"{m.residual:.1e}" if np.isfinite(m.residual) else "nan"
    ok = "ok" if m.ok else "**FAILED**"
    return (
        f"| {m.case} | {ok} | {res} | {m.max_overlap:.3e} | {ratio} | {bnd} | "
        f"{m.impacts} | {m.steps} | {m.rejected} | {m.wall:.3f} | {m.note} |"
    )


def _cases():
    """(name, scene factory, simulate kwargs, note) of every tabulated case."""
    out = []
    for n, c in PAPER_SCENES:
        for F0 in (1e4, 1e5):
            out.append(
                (f"1. strong shock, {n} granules c{c}, F0={F0:.0e} N, 0.2 s",
                 functools.partial(pidjax.paper_scene, n, c),
                 dict(F0=F0, t_end=0.2), "")
            )  # fmt: skip
    F0g = 500.0
    zp = first_peak()[1] * F0g
    for eps, tol, note in (
        (1e-9, 1e-9, "overlap ~ eps (geometry)"),
        (1e-10, 1e-11, "overlap ~ eps (geometry)"),
        (1e-10, 1e-9, "missed before 666bf48"),
    ):
        out.append(
            (f"2. grazing, 1 granule c1, d0 = z_peak - {eps:.0e} m, tol={tol:.0e}, "
             f"F0={F0g:.0f} N, 0.05 s",
             functools.partial(pidjax.paper_scene, 1, 1, d0=zp - eps),
             dict(F0=F0g, t_end=0.05, tol=tol), note)
        )  # fmt: skip
    out.append(
        ("3. 8-granule stack, F0=1e4 N, 0.05 s", functools.partial(pidjax.paper_scene, 8),
         dict(F0=1e4, t_end=0.05), "15 contacts closed at t = 0")
    )  # fmt: skip
    out.append(
        ("3. squeezed granule (wall + 2 granules), 2D, F0=1e4 N, 0.05 s",
         squeezed_scene, dict(F0=1e4, t_end=0.05), "chain bound")
    )  # fmt: skip
    for n, c in ((1, 2), (1, 3), (2, 1), (2, 4), (2, 5), (2, 6)):
        out.append(
            (f"4. zero clearance, {n} granules c{c}, F0=5e3 N, 0.2 s",
             functools.partial(pidjax.paper_scene, n, c), dict(F0=5e3, t_end=0.2), "")
        )  # fmt: skip
    R2 = 26.3e-3
    out.append(
        ("4. touching pair approaching at 1 m/s at t = 0, 1D, 2 ms",
         functools.partial(pidjax.custom_scene, [0.3, 0.3 + 2 * R2], R2, 0.6, 1.0,
                           velocities=[0.5, -0.5]),
         dict(F0=10.0, t_end=2e-3), "closed at t = 0: an impact at t = 0")
    )  # fmt: skip
    for d0 in (1e-9, 1e-6):
        out.append(
            (f"5. chatter, 1 granule, d0={d0:.0e} m, F0=100 N, 10 s",
             functools.partial(pidjax.paper_scene, 1, 1, d0=d0),
             dict(F0=100.0, t_end=10.0), "repeated micro-impacts")
        )  # fmt: skip
    for ks, mu in ((250.0, 0.5), (1e3, 0.5), (1e4, 0.099), (1e4, 0.5)):
        out.append(
            (f"6. friction, 3 granules, k_s={ks:.0f} s/m, mu={mu}, F0=5e3 N, 0.2 s",
             functools.partial(pidjax.paper_scene, 3, k_s=ks, mu=mu),
             dict(F0=5e3, t_end=0.2), "")
        )  # fmt: skip
    for vy, mu, ks, note in ((-0.1, 0.05, 1e4, "sliding"), (-0.01, 0.5, 1e4, "sticks")):
        out.append(
            (f"6. oblique wall impact, v_t={-vy} m/s, mu={mu}, k_s={ks:.0e}, 0.03 s",
             functools.partial(_oblique_scene, vy, mu, ks), dict(F0=2e3, t_end=0.03), note)
        )  # fmt: skip
    for E in (1e8, 1e10, 1e12):
        out.append(
            (f"7. E={E:.0e} Pa, 1 granule c1, F0=5e3 N, 0.2 s",
             functools.partial(pidjax.paper_scene, 1, 1, E=E), dict(F0=5e3, t_end=0.2), "")
        )  # fmt: skip
    for E in (1e8, 1e12):
        out.append(
            (f"7. E={E:.0e} Pa, 3 granules, F0=5e3 N, 0.2 s",
             functools.partial(pidjax.paper_scene, 3, E=E), dict(F0=5e3, t_end=0.2), "")
        )  # fmt: skip
    a3 = alpha_for_restitution(0.3)
    for a, note in ((0.0, "elastic"), (a3, "e = 0.3")):
        out.append(
            (f"7. alpha_n={a:.4g}, 1 granule c1, F0=5e3 N, 0.2 s",
             functools.partial(pidjax.paper_scene, 1, 1, alpha_n=a),
             dict(F0=5e3, t_end=0.2), note)
        )  # fmt: skip
    for n in (1, 3):
        out.append(
            (f"8. long horizon, {n} granule(s), F0=5e3 N, 30 s",
             functools.partial(pidjax.paper_scene, n), dict(F0=5e3, t_end=30.0), "")
        )  # fmt: skip
    out.append(
        ("9. tiny shock, 1 granule c1, F0=10 N, 2 s",
         functools.partial(pidjax.paper_scene, 1, 1), dict(F0=10.0, t_end=2.0), "linear")
    )  # fmt: skip
    for solver in pidjax.SOLVERS:
        for tol in (1e-3, 1e-11):
            out.append(
                (f"10. {solver}, tol={tol:.0e}, 1 granule c1, F0=1e4 N, 0.2 s",
                 functools.partial(pidjax.paper_scene, 1, 1),
                 dict(F0=1e4, t_end=0.2, solver=solver, tol=tol), "")
            )  # fmt: skip
    return out


def _oblique_scene(vy, mu, k_s):
    R = 0.02
    pos = [[R + 2e-4, 0.1], [0.15, 0.05], [0.15, 0.15]]
    vel = [[0.0, vy], [0.0, 0.0], [0.0, 0.0]]
    return pidjax.custom_scene(
        pos, R, 0.3, (0.2, 0.2), velocities=vel, mu=mu, k_s=k_s, alpha_n=0.0
    )


def squeezed_scene(**kw):
    """2D, 3 granules: granule 0 against the left wall, granules 1 and 2 touching
    it at +-60 degrees on its right; all contacts closed at zero overlap."""
    R, m = 0.02, 0.3
    c = np.array([R, 0.1])
    d = 2 * R * np.array([[np.cos(np.pi / 3), np.sin(np.pi / 3)]])
    pos = np.stack([c, c + d[0], c + d[0] * [1, -1]])
    return pidjax.custom_scene(pos, R, m, (0.2, 0.2), **kw)


def write_table(path=None):
    """Run every case of `_cases` (twice: the second run is timed) and write
    the markdown table to `path` (and stdout)."""
    rows = []
    for name, make, kw, note in _cases():
        scene = make()
        kw = dict(kw)
        run(scene, throw=False, **{**kw, "F0": kw["F0"] * (1 + 1e-9)})  # compile
        sol, wall = run(scene, throw=False, **kw)
        m = measure(name, sol, F0=kw["F0"], wall=wall, note=note, chain="chain" in note)
        if not m.ok:
            m.note = (m.note + "; " if m.note else "") + pidjax._integrate.result_name(
                sol.stats.result
            )
        rows.append(_row(m))
        print(rows[-1], flush=True)
    head = (
        "| case | result | residual | max overlap [m] | / Hertz | / bound | impacts "
        "| steps | rejected | wall [s] | note |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
    if path is not None:
        with open(path, "w") as fh:
            fh.write(head + "\n".join(rows) + "\n")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    write_table(sys.argv[1] if len(sys.argv) > 1 else None)
