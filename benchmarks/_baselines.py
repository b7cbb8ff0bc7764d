"""Independent baselines for the work-precision benchmark (docs/work_precision.md).

A second implementation of the PS + PID model, written from the paper (Eq. 1-6,
Tables 1-4) and docs/paper_reading.md, in numpy + numba, sharing no code with `pidjax`:

- 1D: N granules on x, side walls moving with z, no friction, no rotation.
- 2D: N granules in the plane, walls left/right (moving with z), floor and
  ceiling (fixed in y, moving with z in x), Hertz normal force, tanh-Coulomb
  friction with rotation (I = 2/5 m R^2); floor/ceiling friction reacts on the
  PS in x.

Contact law (Eq. 2), for overlap delta > 0 (not clipped: the printed law lets
the damping term pull at the very end of a restitution):
`N = A delta^1.5 + gamma delta'`, `A = 4/3 E_eff sqrt(R_eff)`,
`gamma = alpha_n sqrt(m_eff A) delta^(1/4)`, `E_eff = E / (2 (1 - nu^2))`;
friction `f = -mu |N| tanh(k_s slip) t`. A wall is an identical granule:
`R_eff = R/2`, `m_eff = m/2`.

State (flat float64 vector), 1D: `[z, z', x_1..x_N, v_1..v_N, E_in, W_PS, W_vis]`;
2D: `[z, z', x_i, y_i (N each), vx_i, vy_i (N each), omega_i (N), E_in, W_PS,
W_vis, W_f]`. The ledger channels are integrated with the motion:
`E_in' = F z'`, `W_PS' = C z'^2` (Eq. 5, directly, unlike pidjax, which
integrates the PS work and subtracts E_PS), `W_vis' = sum gamma delta'^2`,
`W_f' = sum f slip`.

Two integrators:

- `paper_rk4`: the paper's scheme (Sect. 2, 4), classical RK4 with
  `dt1 = 2e-5 s` in free flight and `dt2 = 3e-8 s` in contact, compiled with
  numba. The paper does not give its switch; ours (see `_rk4_step_size`):
  `dt2` whenever any overlap is positive (or a gap is exactly zero); otherwise
  the step is at most `1/approach` of a lower bound on the time any open gap
  needs to close (from the gap, its closing speed and a bound on the PS
  acceleration: `tau = 2 g / (w + sqrt(w^2 + 2 a g))`), clipped to
  `[dt2, dt1]`, and it may grow by at most a factor `ramp` per step. So the
  step falls geometrically (by `1 - 1/approach` per step) from dt1 to dt2 as a
  contact approaches and grows geometrically (by `ramp` per step) back to dt1
  after separation: a smooth switch that cannot step into a contact with dt1.
  Steps land exactly on the end of the pulse t0 and on the output sample
  times (so no interpolation error enters the comparison; this adds at most
  one step per sample).
- `scipy_solve`: `scipy.integrate.solve_ivp` (DOP853, LSODA, Radau, ...) with
  the same numba right-hand side, split at t0 (two solves), `atol` per
  component from physical scales times `rtol`.

Why numba is a fair stand-in for the paper's MATLAB: the scheme is a scalar
loop of ~10^6-10^7 RK4 steps; numba compiles it to machine code with no
interpreter or array-allocation overhead per step, so it is about as fast as
the scheme can be made on one core (a compiled C loop would be comparable);
MATLAB would be slower. Its compile time is reported separately.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

# Table 1, Table 2 (SI).
M_TOTAL = 20.0
K_PS = 8e4
C_PS = 25.30
E_YOUNG = 200e9
NU = 0.3
ALPHA_N = 6.313e-3
MU = 0.099
K_S = 250.0

# Table 3 (one granule) and Table 4 (three granules).
ONE = dict(m=1.2, R=33.2e-3, d0=0.4e-3)
THREE = dict(m=0.4, R=23.0e-3, d0=7.0e-3, dv=11.4e-3)

# Parameter vector layout: 10 scalars, then per granule R, m, wall A, wall
# alpha_n sqrt(m_eff A), inertia (N each), then pair A and alpha_n sqrt(m_eff A)
# (N x N each, row-major). One packed vector keeps the numba calls cheap (each
# array argument of a non-inlined call costs a reference count round trip).
P_MPS, P_K, P_C, P_F0, P_T0, P_D1, P_D2, P_ALPHA, P_MU, P_KS = range(10)
P_N, P_ARR = 10, 11


@dataclass
class Problem:
    """One PS + PID problem, in the form the baselines integrate (SI units)."""

    ndim: int
    R: np.ndarray  # (N,)
    m: np.ndarray  # (N,)
    pos0: np.ndarray  # (N,) in 1D, (N, 2) in 2D, from the lower-left corner
    d1: float
    d2: float = 0.0
    F0: float = 5e3
    t0: float = 1e-3
    m_ps: float = field(init=False)
    K: float = K_PS
    C: float = C_PS
    E: float = E_YOUNG
    nu: float = NU
    alpha_n: float = ALPHA_N
    mu: float = MU
    k_s: float = K_S

    def __post_init__(self):
        self.R = np.asarray(self.R, float)
        self.m = np.asarray(self.m, float)
        self.pos0 = np.asarray(self.pos0, float)
        self.m_ps = M_TOTAL - float(self.m.sum())

    @property
    def N(self) -> int:
        return self.R.shape[0]

    @property
    def E_eff(self) -> float:
        return self.E / (2.0 * (1.0 - self.nu**2))

    def params(self) -> np.ndarray:
        """The packed parameter vector of the numba kernels (layout above)."""
        p = np.zeros(P_ARR)
        p[P_N] = self.N
        p[P_MPS], p[P_K], p[P_C] = self.m_ps, self.K, self.C
        p[P_F0], p[P_T0], p[P_D1], p[P_D2] = self.F0, self.t0, self.d1, self.d2
        p[P_ALPHA], p[P_MU], p[P_KS] = self.alpha_n, self.mu, self.k_s
        Aw, gw, Ap, gp, inertia = self.constants()
        return np.concatenate([p, self.R, self.m, Aw, gw, inertia, Ap.ravel(), gp.ravel()])

    def constants(self):
        """Per-granule wall constants and pair constants (A, alpha sqrt(m_eff A))."""
        Ee = self.E_eff
        Aw = 4.0 / 3.0 * Ee * np.sqrt(self.R / 2.0)
        gw = self.alpha_n * np.sqrt(self.m / 2.0 * Aw)
        Rp = self.R[:, None] * self.R[None, :] / (self.R[:, None] + self.R[None, :])
        mp = self.m[:, None] * self.m[None, :] / (self.m[:, None] + self.m[None, :])
        Ap = 4.0 / 3.0 * Ee * np.sqrt(Rp)
        gp = self.alpha_n * np.sqrt(mp * Ap)
        inertia = 0.4 * self.m * self.R**2
        return Aw, gw, Ap, gp, inertia

    def y0(self) -> np.ndarray:
        N = self.N
        if self.ndim == 1:
            y = np.zeros(2 + 2 * N + 3)
            y[2 : 2 + N] = self.pos0
        else:
            y = np.zeros(2 + 5 * N + 4)
            y[2 : 2 + N] = self.pos0[:, 0]
            y[2 + N : 2 + 2 * N] = self.pos0[:, 1]
        return y

    def scales(self) -> np.ndarray:
        """Absolute error scales per state component (for scipy's atol).

        Positions: the largest Hertz overlap of a wall impact at the post-shock
        velocity scale V (errors in position are then errors in overlap);
        velocities: V; spins: V/R; energies: M V^2 / 2.
        """
        V = 2.0 * self.F0 * self.t0 / (math.pi * M_TOTAL)
        m_eff, R_eff = self.m / 2.0, self.R / 2.0
        L = float(
            np.min((15.0 * m_eff * V**2 / (16.0 * self.E_eff * np.sqrt(R_eff))) ** 0.4)
        )
        E = 0.5 * M_TOTAL * V**2
        N = self.N
        if self.ndim == 1:
            return np.concatenate([[L, V], np.full(N, L), np.full(N, V), [E, E, E]])
        return np.concatenate(
            [[L, V], np.full(2 * N, L), np.full(2 * N, V), V / self.R, [E, E, E, E]]
        )


def one_granule(config: int, F0: float) -> Problem:
    """Table 3, one granule; Config 1 centred, 2 touching +x wall, 3 touching -x wall."""
    m, R, d0 = ONE["m"], ONE["R"], ONE["d0"]
    left = {1: d0, 2: 2 * d0, 3: 0.0}[config]
    return Problem(ndim=1, R=[R], m=[m], pos0=[left + R], d1=2 * R + 2 * d0, F0=F0)


def three_granule(F0: float) -> Problem:
    """Table 4 three-granule stack: two on the floor touching the side walls,
    d0 apart, one in their groove touching both, dv below the ceiling."""
    m, R, d0, dv = THREE["m"], THREE["R"], THREE["d0"], THREE["dv"]
    d1 = 4 * R + d0
    rise = math.sqrt((2 * R) ** 2 - ((2 * R + d0) / 2) ** 2)
    d2 = 2 * R + rise + dv
    pos = np.array([[R, R], [3 * R + d0, R], [d1 / 2, R + rise]])
    return Problem(ndim=2, R=[R] * 3, m=[m] * 3, pos0=pos, d1=d1, d2=d2, F0=F0)


# --------------------------------------------------------------------------
# Right-hand sides (numba). `p` is the packed vector of `Problem.params`.

# No reference counting (the kernels allocate nothing: the driver's work arrays
# come from Python) and numpy's error model (no ZeroDivisionError checks): each
# measured to cut the cost of a right-hand side several-fold.
_KW = dict(cache=False, _nrt=False, error_model="numpy")
_jit = njit(inline="always", **_KW)
_kernel = njit(**_KW)


@_jit
def _shock(t, p):
    if t < p[P_T0]:
        return p[P_F0] * math.sin(math.pi * t / p[P_T0])
    return 0.0


@_jit
def _normal(delta, ddot, A, gc):
    """(N, gamma) of Eq. 2 for delta > 0."""
    gamma = gc * math.sqrt(math.sqrt(delta))
    return A * delta * math.sqrt(delta) + gamma * ddot, gamma


@_jit
def _n(p):
    return int(p[P_N])


@_jit
def _R(p, i):
    return p[P_ARR + i]


@_jit
def _m(p, i):
    return p[P_ARR + _n(p) + i]


@_jit
def _Aw(p, i):
    return p[P_ARR + 2 * _n(p) + i]


@_jit
def _gw(p, i):
    return p[P_ARR + 3 * _n(p) + i]


@_jit
def _inertia(p, i):
    return p[P_ARR + 4 * _n(p) + i]


@_jit
def _Ap(p, i, j):
    N = _n(p)
    return p[P_ARR + 5 * N + i * N + j]


@_jit
def _gp(p, i, j):
    N = _n(p)
    return p[P_ARR + 5 * N + N * N + i * N + j]


@_kernel
def rhs1d(t, y, p, dy):
    """Eq. 1 in 1D: y' for the state layout of the module docstring."""
    N = _n(p)
    z, zd = y[0], y[1]
    d1 = p[P_D1]
    Fd = 0.0
    wvis = 0.0
    for i in range(N):
        dy[2 + i] = y[2 + N + i]
        dy[2 + N + i] = 0.0
    for i in range(N):
        x, v = y[2 + i], y[2 + N + i]
        R, m = _R(p, i), _m(p, i)
        dl = R - (x - z)  # left wall at z
        if dl > 0.0:
            dd = -(v - zd)
            Nf, g = _normal(dl, dd, _Aw(p, i), _gw(p, i))
            dy[2 + N + i] += Nf / m
            Fd -= Nf
            wvis += g * dd * dd
        dr = R - (z + d1 - x)  # right wall at z + d1
        if dr > 0.0:
            dd = v - zd
            Nf, g = _normal(dr, dd, _Aw(p, i), _gw(p, i))
            dy[2 + N + i] -= Nf / m
            Fd += Nf
            wvis += g * dd * dd
    for i in range(N):
        for j in range(i + 1, N):
            dx = y[2 + j] - y[2 + i]
            s = 1.0 if dx >= 0.0 else -1.0
            d = _R(p, i) + _R(p, j) - abs(dx)
            if d > 0.0:
                dd = -(y[2 + N + j] - y[2 + N + i]) * s
                Nf, g = _normal(d, dd, _Ap(p, i, j), _gp(p, i, j))
                dy[2 + N + i] -= Nf * s / _m(p, i)
                dy[2 + N + j] += Nf * s / _m(p, j)
                wvis += g * dd * dd
    F = _shock(t, p)
    dy[0] = zd
    dy[1] = (F + Fd - p[P_K] * z - p[P_C] * zd) / p[P_MPS]
    k = 2 + 2 * N
    dy[k] = F * zd
    dy[k + 1] = p[P_C] * zd * zd
    dy[k + 2] = wvis


@_kernel
def gaps1d(y, p, delta, ddot):
    """Overlap and overlap rate of every candidate contact (walls, then pairs)."""
    N = _n(p)
    z, zd = y[0], y[1]
    c = 0
    for i in range(N):
        x, v = y[2 + i], y[2 + N + i]
        delta[c] = _R(p, i) - (x - z)
        ddot[c] = -(v - zd)
        delta[c + 1] = _R(p, i) - (z + p[P_D1] - x)
        ddot[c + 1] = v - zd
        c += 2
    for i in range(N):
        for j in range(i + 1, N):
            dx = y[2 + j] - y[2 + i]
            s = 1.0 if dx >= 0.0 else -1.0
            delta[c] = _R(p, i) + _R(p, j) - abs(dx)
            ddot[c] = -(y[2 + N + j] - y[2 + N + i]) * s
            c += 1


@_jit
def _wall2d(k, px, py, z, p):
    """Outward normal (granule to wall) and centre-to-wall distance of wall k."""
    if k == 0:
        return -1.0, 0.0, px - z
    if k == 1:
        return 1.0, 0.0, z + p[P_D1] - px
    if k == 2:
        return 0.0, -1.0, py
    return 0.0, 1.0, p[P_D2] - py


@_kernel
def rhs2d(t, y, p, dy):
    """Eq. 1 in 2D with friction and rotation (state layout: module docstring).

    Normal n from the granule to the other body, tangent t = (-n_y, n_x);
    slip = (v_i - v_other) . t + R_i omega_i (+ R_j omega_j for a pair);
    friction -F t on the granule (+F t on the other), torque -R F on each.
    """
    N = _n(p)
    z, zd = y[0], y[1]
    mu, ks = p[P_MU], p[P_KS]
    ix, iy, ivx, ivy, iw = 2, 2 + N, 2 + 2 * N, 2 + 3 * N, 2 + 4 * N
    Fd = 0.0
    wvis = 0.0
    wf = 0.0
    for i in range(N):
        dy[ix + i] = y[ivx + i]
        dy[iy + i] = y[ivy + i]
        dy[ivx + i] = 0.0
        dy[ivy + i] = 0.0
        dy[iw + i] = 0.0
    for i in range(N):
        px, py = y[ix + i], y[iy + i]
        R, m, inertia = _R(p, i), _m(p, i), _inertia(p, i)
        relx, rely = y[ivx + i] - zd, y[ivy + i]  # walls move with (z', 0)
        for k in range(4):
            nx, ny, dist = _wall2d(k, px, py, z, p)
            d = R - dist
            if d > 0.0:
                tx, ty = -ny, nx
                dd = nx * relx + ny * rely
                slip = tx * relx + ty * rely + R * y[iw + i]
                Nf, g = _normal(d, dd, _Aw(p, i), _gw(p, i))
                Ff = mu * abs(Nf) * math.tanh(ks * slip)
                fx = -Nf * nx - Ff * tx
                fy = -Nf * ny - Ff * ty
                dy[ivx + i] += fx / m
                dy[ivy + i] += fy / m
                dy[iw + i] -= R * Ff / inertia
                Fd -= fx  # the reaction on the container, x
                wvis += g * dd * dd
                wf += Ff * slip
    for i in range(N):
        for j in range(i + 1, N):
            ex = y[ix + j] - y[ix + i]
            ey = y[iy + j] - y[iy + i]
            r = math.sqrt(ex * ex + ey * ey)
            Ri, Rj = _R(p, i), _R(p, j)
            d = Ri + Rj - r
            if d > 0.0:
                nx, ny = ex / r, ey / r
                tx, ty = -ny, nx
                relx = y[ivx + i] - y[ivx + j]
                rely = y[ivy + i] - y[ivy + j]
                dd = nx * relx + ny * rely
                slip = tx * relx + ty * rely + Ri * y[iw + i] + Rj * y[iw + j]
                Nf, g = _normal(d, dd, _Ap(p, i, j), _gp(p, i, j))
                Ff = mu * abs(Nf) * math.tanh(ks * slip)
                fx = -Nf * nx - Ff * tx  # on i; -f on j
                fy = -Nf * ny - Ff * ty
                mi, mj = _m(p, i), _m(p, j)
                dy[ivx + i] += fx / mi
                dy[ivy + i] += fy / mi
                dy[ivx + j] -= fx / mj
                dy[ivy + j] -= fy / mj
                dy[iw + i] -= Ri * Ff / _inertia(p, i)
                dy[iw + j] -= Rj * Ff / _inertia(p, j)
                wvis += g * dd * dd
                wf += Ff * slip
    F = _shock(t, p)
    dy[0] = zd
    dy[1] = (F + Fd - p[P_K] * z - p[P_C] * zd) / p[P_MPS]
    k = 2 + 5 * N
    dy[k] = F * zd
    dy[k + 1] = p[P_C] * zd * zd
    dy[k + 2] = wvis
    dy[k + 3] = wf


@_kernel
def gaps2d(y, p, delta, ddot):
    """Overlap and overlap rate of every candidate contact (walls, then pairs)."""
    N = _n(p)
    z, zd = y[0], y[1]
    ix, iy, ivx, ivy = 2, 2 + N, 2 + 2 * N, 2 + 3 * N
    c = 0
    for i in range(N):
        relx, rely = y[ivx + i] - zd, y[ivy + i]
        for k in range(4):
            nx, ny, dist = _wall2d(k, y[ix + i], y[iy + i], z, p)
            delta[c] = _R(p, i) - dist
            ddot[c] = nx * relx + ny * rely
            c += 1
    for i in range(N):
        for j in range(i + 1, N):
            ex = y[ix + j] - y[ix + i]
            ey = y[iy + j] - y[iy + i]
            r = math.sqrt(ex * ex + ey * ey)
            delta[c] = _R(p, i) + _R(p, j) - r
            ddot[c] = ((y[ivx + i] - y[ivx + j]) * ex + (y[ivy + i] - y[ivy + j]) * ey) / r
            c += 1


# --------------------------------------------------------------------------
# The paper's scheme: RK4 with dt1 / dt2 and a smooth switch (numba).


def _make_rk4(rhs, gaps):
    @_kernel
    def run(y, p, ts, dt1, dt2, ramp, approach, out, work, delta, ddot):
        n = y.shape[0]
        ns = ts.shape[0]
        n_cand = delta.shape[0]
        k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
        t = ts[0]
        t_pulse = p[P_T0]
        for q in range(n):
            out[0, q] = y[q]
        isamp = 1
        h_nom = dt2
        steps = 0
        small = 0
        while isamp < ns:
            # Step-size switch (module docstring).
            gaps(y, p, delta, ddot)
            F_bound = p[P_F0] if t < t_pulse else 0.0
            a = 2.0 * (F_bound + p[P_K] * abs(y[0]) + p[P_C] * abs(y[1])) / p[P_MPS]
            contact = False
            tau = np.inf
            for c in range(n_cand):
                if delta[c] >= 0.0:
                    contact = True
                    break
                g = -delta[c]
                w = ddot[c]  # closing speed
                den = w + math.sqrt(w * w + 2.0 * a * g)
                if den > 0.0:
                    tc = 2.0 * g / den
                    if tc < tau:
                        tau = tc
            if contact:
                h = dt2
            else:
                h = min(dt1, ramp * h_nom, max(dt2, tau / approach))
            h_nom = h
            if h <= dt2:
                small += 1
            # Land on the next sample time and on the end of the pulse.
            t_next = ts[isamp]
            if t < t_pulse and t_pulse < t_next:
                t_next = t_pulse
            land = t + h >= t_next
            if land:
                h = t_next - t
            # Classical RK4.
            rhs(t, y, p, k1)
            for q in range(n):
                tmp[q] = y[q] + 0.5 * h * k1[q]
            rhs(t + 0.5 * h, tmp, p, k2)
            for q in range(n):
                tmp[q] = y[q] + 0.5 * h * k2[q]
            rhs(t + 0.5 * h, tmp, p, k3)
            for q in range(n):
                tmp[q] = y[q] + h * k3[q]
            rhs(t + h, tmp, p, k4)
            for q in range(n):
                y[q] += h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
            t = t_next if land else t + h
            steps += 1
            while isamp < ns and t >= ts[isamp] - 1e-12:
                for q in range(n):
                    out[isamp, q] = y[q]
                isamp += 1
        return steps, small

    return run


_rk4_1d = _make_rk4(rhs1d, gaps1d)
_rk4_2d = _make_rk4(rhs2d, gaps2d)


def _n_candidates(prob: Problem) -> int:
    N = prob.N
    walls = 2 * N if prob.ndim == 1 else 4 * N
    return walls + N * (N - 1) // 2


@dataclass
class Run:
    """A baseline run sampled at `ts` (SI)."""

    ts: np.ndarray
    ys: np.ndarray  # (times, state)
    steps: int  # accepted steps (RK4) or -1 where unknown (scipy)
    nfev: int  # right-hand-side evaluations
    wall_s: float
    extra: dict = field(default_factory=dict)

    @property
    def z(self):
        return self.ys[:, 0]

    @property
    def z_dot(self):
        return self.ys[:, 1]


def paper_rk4(prob: Problem, ts, *, dt1=2e-5, dt2=3e-8, ramp=1.25, approach=4.0) -> Run:
    """The paper's scheme (module docstring) sampled at ts (must start at 0)."""
    ts = np.asarray(ts, float)
    run = _rk4_1d if prob.ndim == 1 else _rk4_2d
    y, p = prob.y0(), prob.params()
    out = np.empty((ts.shape[0], y.shape[0]))
    work = np.empty((5, y.shape[0]))
    nc = _n_candidates(prob)
    delta, ddot = np.empty(nc), np.empty(nc)
    t = time.perf_counter()
    steps, small = run(y, p, ts, dt1, dt2, ramp, approach, out, work, delta, ddot)
    wall = time.perf_counter() - t
    return Run(ts, out, int(steps), 4 * int(steps), wall, {"dt2_steps": int(small)})


def make_rhs(prob: Problem):
    """f(t, y) -> y' for scipy (a numba kernel behind a thin Python wrapper)."""
    kern = rhs1d if prob.ndim == 1 else rhs2d
    p = prob.params()
    n = prob.y0().shape[0]

    def f(t, y):
        dy = np.empty(n)
        kern(t, y, p, dy)
        return dy

    return f


def scipy_solve(prob: Problem, ts, *, method="DOP853", rtol=1e-8) -> Run:
    """solve_ivp on [0, t0] and [t0, t_end] (the shock's kink is a boundary)."""
    from scipy.integrate import solve_ivp

    ts = np.asarray(ts, float)
    f = make_rhs(prob)
    atol = rtol * prob.scales()
    t0 = prob.t0
    # First solve on [0, t0]: samples before t0, then t0 itself (its state
    # starts the second solve; it is also a sample when one lies at t0).
    n1 = int(np.sum(ts < t0 - 1e-12))
    at_t0 = n1 < ts.shape[0] and abs(ts[n1] - t0) <= 1e-12
    te1 = np.append(ts[:n1], t0)
    te2 = ts[n1 + 1 :] if at_t0 else ts[n1:]
    t = time.perf_counter()
    s1 = solve_ivp(f, (0.0, t0), prob.y0(), method=method, rtol=rtol, atol=atol, t_eval=te1)
    s2 = solve_ivp(
        f, (t0, ts[-1]), s1.y[:, -1], method=method, rtol=rtol, atol=atol, t_eval=te2
    )
    wall = time.perf_counter() - t
    ok = bool(s1.success and s2.success)
    y1 = s1.y.T if at_t0 else s1.y.T[:-1]
    ys = np.concatenate([y1, s2.y.T])
    if ys.shape[0] != ts.shape[0]:
        ok = False
        ys = np.vstack([ys, np.full((ts.shape[0] - ys.shape[0], ys.shape[1]), np.nan)])
    return Run(ts, ys, -1, int(s1.nfev + s2.nfev), wall, {"ok": ok, "message": s2.message})


# --------------------------------------------------------------------------
# The energy ledger (Eq. 3-6) of sampled states, numpy.


def ledger(prob: Problem, ys: np.ndarray) -> dict:
    """E_in, E_PS, E_PID, W_PS, W_vis, W_f at every sample [J]."""
    N = prob.N
    Aw, gw, Ap, gp, inertia = prob.constants()
    z, zd = ys[:, 0], ys[:, 1]
    E_ps = 0.5 * prob.m_ps * zd**2 + 0.5 * prob.K * z**2
    pos = lambda d: np.where(d > 0, d, 0.0)  # noqa: E731
    if prob.ndim == 1:
        x, v = ys[:, 2 : 2 + N], ys[:, 2 + N : 2 + 2 * N]
        kin = 0.5 * np.sum(prob.m * v**2, axis=1)
        dl = pos(prob.R - (x - z[:, None]))
        dr = pos(prob.R - (z[:, None] + prob.d1 - x))
        el = 0.4 * np.sum(Aw * (dl**2.5 + dr**2.5), axis=1)
        for i in range(N):
            for j in range(i + 1, N):
                d = pos(prob.R[i] + prob.R[j] - np.abs(x[:, j] - x[:, i]))
                el = el + 0.4 * Ap[i, j] * d**2.5
        k = 2 + 2 * N
        W_f = np.zeros_like(z)
    else:
        px, py = ys[:, 2 : 2 + N], ys[:, 2 + N : 2 + 2 * N]
        vx, vy = ys[:, 2 + 2 * N : 2 + 3 * N], ys[:, 2 + 3 * N : 2 + 4 * N]
        w = ys[:, 2 + 4 * N : 2 + 5 * N]
        kin = 0.5 * np.sum(prob.m * (vx**2 + vy**2) + inertia * w**2, axis=1)
        dists = (px - z[:, None], z[:, None] + prob.d1 - px, py, prob.d2 - py)
        el = sum(0.4 * np.sum(Aw * pos(prob.R - d) ** 2.5, axis=1) for d in dists)
        for i in range(N):
            for j in range(i + 1, N):
                r = np.hypot(px[:, j] - px[:, i], py[:, j] - py[:, i])
                el = el + 0.4 * Ap[i, j] * pos(prob.R[i] + prob.R[j] - r) ** 2.5
        k = 2 + 5 * N
        W_f = ys[:, k + 3]
    return {
        "E_in": ys[:, k],
        "E_PS": E_ps,
        "E_PID": kin + el,
        "W_PS": ys[:, k + 1],
        "W_vis": ys[:, k + 2],
        "W_f": W_f,
    }


def energy_residual(prob: Problem, ys: np.ndarray) -> float:
    """max_t |E_in - (E_PS + E_PID + W_PS + W_vis + W_f)| / E_in(end) [-]."""
    L = ledger(prob, ys)
    res = L["E_in"] - (L["E_PS"] + L["E_PID"] + L["W_PS"] + L["W_vis"] + L["W_f"])
    return float(np.max(np.abs(res)) / L["E_in"][-1])
