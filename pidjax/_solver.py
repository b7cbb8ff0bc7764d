"""Lawson Dormand-Prince 5(4), 8(7) and both: exponential RK solvers that fly free exactly.

Between impacts the PS is a damped linear oscillator and every granule moves
uniformly, so the flow of the free part `L y` of the vector field is known in
closed form (`pidjax._free_flight.FreeFlow`). The Lawson transformation
integrates only the interaction `g(t, y)` (shock and contact forces) in the
frame carried by that flow: with `c(tau) = Phi_{-tau} y(t_n + tau)`,

    c' = Phi_{-tau} g(t_n + tau, Phi_tau c),

solved over each step by an embedded Runge-Kutta pair (`LawsonDopri5`: the
Dormand-Prince 5(4) tableau; `LawsonDopri8`: diffrax's Dormand-Prince 8(7)),
then mapped back by `Phi_h`. In free flight `g = 0`, the stages vanish, the
error estimate is exactly zero and the step is limited only by the
contact-aware controller. The dense output is the pair's own interpolant in
the moving frame (Dopri5's quartic; Dopri8's 8th-order polynomial), mapped by
the exact flow, so it too is exact in free flight. `LawsonDopri85` picks one of
the two pairs per step: 5(4) at the edges of contacts, 8(7) elsewhere.

The vector field term passed to `diffeqsolve` is the interaction `g`; `args`
is the `FlatModel`, which supplies the exact flow.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from . import _fastmath
from ._contact import hertz_constant
from ._lanes import lane_cond

# Dormand-Prince 5(4) (as diffrax's Dopri5).
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
)
_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0)
_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)
_B_ERR = (
    35 / 384 - 1951 / 21600,
    0.0,
    500 / 1113 - 22642 / 50085,
    125 / 192 - 451 / 720,
    -2187 / 6784 - -12231 / 42400,
    11 / 84 - 649 / 6300,
    -1.0 / 60.0,
)
_C_MID = np.array(
    [
        6025192743 / 30085553152 / 2,
        0,
        51252292925 / 65400821598 / 2,
        -2691868925 / 45128329728 / 2,
        187940372067 / 1594534317056 / 2,
        -1776094331 / 19743644256 / 2,
        11237099 / 235043384 / 2,
    ]
)


def _lincomb(base, h, coeffs, ks):
    """`base + h * sum(c * k)` over pytrees, skipping zero coefficients."""
    terms = [(c, k) for c, k in zip(coeffs, ks) if c != 0.0]

    def leaf(b, *kl):
        acc = b
        for (c, _), k in zip(terms, kl):
            acc = acc + (h * c) * k
        return acc

    return jtu.tree_map(leaf, base, *[k for _, k in terms])


class LawsonInterpolation(diffrax.AbstractLocalInterpolation):
    """Dense output of `LawsonDopri5`: the Dopri5 quartic in the moving frame."""

    t0: jax.Array
    t1: jax.Array
    y0: object  # moving-frame state at t0 (the state at t0)
    y1: object  # moving-frame state at t1
    k: tuple  # the 7 stage derivatives, moving frame (unscaled by h)
    flow: object  # the exact free flow, `FreeFlow`

    def __init__(self, *, t0, t1, y0, y1, k, flow):
        # Only stored: the polynomial is formed where a sample is taken (most
        # steps take none), and the stages are not stacked (XLA's CPU
        # concatenate of 7-14 small arrays is an element-by-element switch).
        self.t0 = t0
        self.t1 = t1
        self.y0 = y0
        self.y1 = y1
        self.k = tuple(k)
        self.flow = flow

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return jtu.tree_map(lambda a, b: b - a, self.evaluate(t0), self.evaluate(t1))
        h = self.t1 - self.t0
        theta = jnp.where(h > 0, (t0 - self.t0) / jnp.where(h > 0, h, 1.0), 0.0)

        def calc(_y0, _y1, *_k):
            _k = [h * ki for ki in _k]
            _ymid = _lincomb(_y0, 1.0, tuple(float(c) for c in _C_MID), _k)
            _f0, _f1 = _k[0], _k[-1]
            _a = 2 * (_f1 - _f0) - 8 * (_y1 + _y0) + 16 * _ymid
            _b = 5 * _f0 - 3 * _f1 + 18 * _y0 + 14 * _y1 - 32 * _ymid
            _c = _f1 - 4 * _f0 - 11 * _y0 - 5 * _y1 + 16 * _ymid
            return (((_a * theta + _b) * theta + _c) * theta + _f0) * theta + _y0

        c = jtu.tree_map(calc, self.y0, self.y1, *self.k)
        return self.flow(c, t0 - self.t0)


class _LawsonRK(diffrax.AbstractAdaptiveSolver):
    """A Lawson (integrating-factor) embedded Runge-Kutta pair, FSAL.

    The step of the module docstring for any explicit tableau whose last stage
    sits at c = 1 with the solution's weights (first same as last): the
    stages between the first and that last one (`_rows`, `_c`), the
    solution's weights `_b` and the error estimate's `_b_err` (over every
    stage, the FSAL one included). Subclasses give the tableau, the order and
    the dense output.
    """

    term_structure: ClassVar = diffrax.ODETerm
    # Lanes batched by `jax.vmap` (`run_lanes(..., mode="vmap")`): the
    # restart after a jump is a per-lane conditional (`_lanes.lane_cond`),
    # not an interaction evaluated at every step of every lane.
    batched: bool = False
    _rows: ClassVar[tuple]
    _c: ClassVar[tuple]
    _b: ClassVar[tuple]
    _b_err: ClassVar[tuple]

    def init(self, terms, t0, t1, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        h = t1 - t0
        # The PS flow's factors for every stage duration +-c h at once: one
        # vectorised exp and sincos instead of two of each per stage.
        cs = self._c + (1.0,)
        hs = jnp.asarray(cs + tuple(-c for c in cs), dtype=jnp.result_type(h)) * h
        # Kept apart (`fused_apart`), or XLA fuses this cheap-looking
        # polynomial arithmetic into each flow's consumer, scalar, row by row.
        fac = _fastmath.fused_apart(args.flow.factors, hs)
        n = len(cs)

        def flow(y, i, sign):  # free flight over sign * cs[i] * h
            j = i if sign > 0 else n + i
            return args.flow(y, hs[j], tuple(f[j] for f in fac))

        g = lambda t, y: terms.vf(t, y, args)  # noqa: E731
        cond = lane_cond if self.batched else jax.lax.cond
        g0 = cond(made_jump, lambda: g(t0, y0), lambda: solver_state)
        ks = [g0]
        for i, (a_row, c) in enumerate(zip(self._rows, self._c)):
            stage = flow(_lincomb(y0, h, a_row, ks), i, +1)
            ks.append(flow(g(t0 + c * h, stage), i, -1))
        c1 = _lincomb(y0, h, self._b, ks)
        y1 = flow(c1, n - 1, +1)
        g1 = g(t1, y1)
        ks.append(flow(g1, n - 1, -1))
        zero = jtu.tree_map(jnp.zeros_like, y0)
        err = flow(_lincomb(zero, h, self._b_err, ks), n - 1, +1)
        dense_info = dict(y0=y0, y1=c1, k=tuple(ks), flow=args.flow)
        return y1, err, dense_info, g1, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        return args.vector_field(t0, y0)


class LawsonDopri5(_LawsonRK):
    """Lawson (integrating-factor) Dormand-Prince 5(4) for `y' = L y + g(t, y)`.

    `L y` is the free flight of the PS + PID, integrated exactly; the term
    given to `diffeqsolve` must be `ODETerm(g)` with `args` the model. FSAL:
    the interaction at the end of an accepted step is reused.
    """

    interpolation_cls: ClassVar[Callable[..., LawsonInterpolation]] = LawsonInterpolation
    _rows: ClassVar[tuple] = _A[1:]
    _c: ClassVar[tuple] = _C[1:]
    _b: ClassVar[tuple] = _B
    _b_err: ClassVar[tuple] = _B_ERR

    def order(self, terms):
        return 5


# Dormand-Prince 8(7), diffrax's tableau (13 stages and the FSAL one).
_T8 = diffrax.Dopri8.tableau
_A8 = tuple(tuple(float(v) for v in row) for row in _T8.a_lower)
_C8 = tuple(float(v) for v in _T8.c)
assert np.allclose(_A8[-1], _T8.b_sol[:-1]) and _C8[-1] == 1.0  # FSAL


class LawsonInterpolation8(diffrax.AbstractLocalInterpolation):
    """Dense output of `LawsonDopri8`: diffrax's 8th-order Dopri8 interpolant
    (Bogacki-Shampine) of the moving-frame solution, mapped by the exact flow."""

    t0: jax.Array
    t1: jax.Array
    y0: object
    k: tuple  # the 14 stage derivatives, moving frame (unscaled by h)
    flow: object  # the exact free flow, `FreeFlow`

    def __init__(self, *, t0, t1, y0, y1, k, flow):
        del y1  # the interpolant needs y0 and the stages only
        # Stored, not stacked: see `LawsonInterpolation`.
        self.t0 = t0
        self.t1 = t1
        self.y0 = y0
        self.k = tuple(k)
        self.flow = flow

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return jtu.tree_map(lambda a, b: b - a, self.evaluate(t0), self.evaluate(t1))
        h = self.t1 - self.t0
        theta = jnp.where(h > 0, (t0 - self.t0) / jnp.where(h > 0, h, 1.0), 0.0)
        # diffrax's `_Dopri8Interpolation.evaluate`: y0 + sum_i b_i(theta) h k_i,
        # b_i a polynomial without constant term; rows of zeros skipped.
        weights = []
        for row in _EVAL8:
            acc = 0.0
            for c in row:
                acc = acc * theta + c
            weights.append(acc * theta * h)
        c = jtu.tree_map(
            lambda y, *kl: y + sum(w * k for w, k, r in zip(weights, kl, _EVAL8) if any(r)),
            self.y0,
            *self.k,
        )
        return self.flow(c, t0 - self.t0)


# Dormand-Prince 8(7)'s dense output, the coefficients of diffrax's
# `_Dopri8Interpolation.eval_coeffs` (tests/test_compat.py checks them against
# it): written out here, since diffrax keeps them private.
_EVAL8 = (  # (14, 6): per stage, its weight's polynomial in theta (highest first)
    (
        -6.34483493928604,
        22.139650499809406,
        -30.061056828966645,
        19.999006933368396,
        -6.6910181737837595,
        1.0,
    ),
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (
        -39.61079198522025,
        116.44221495503422,
        -121.49996277313346,
        52.227353279294555,
        -7.6142658045872675,
        0.0,
    ),
    (
        20.376121380879145,
        -67.14513188259572,
        83.17210046398478,
        -46.89191641810936,
        10.728139263042886,
        0.0,
    ),
    (
        7.334709882679536,
        -16.56722435274965,
        9.572450755599366,
        -0.18908932250105956,
        0.5526637063753649,
        0.0,
    ),
    (
        32.88017743524592,
        -89.9916014847245,
        87.84060576772056,
        -35.70759759462221,
        4.218656262566515,
        0.0,
    ),
    (
        -10.158899052642676,
        22.623748964853284,
        -17.415210777076297,
        6.273644808324035,
        -0.6627209125361597,
        0.0,
    ),
    (
        -12.540126809878256,
        32.23623401673554,
        -28.590328951479098,
        10.316088127245076,
        -1.2636789001135462,
        0.0,
    ),
    (
        29.555300148451604,
        -82.10203154883598,
        81.66309505843414,
        -34.76507698666118,
        5.410603789859042,
        0.0,
    ),
    (
        -41.79234864243906,
        116.26621857911195,
        -114.93752913770093,
        47.745797107822554,
        -7.032137906794574,
        0.0,
    ),
    (
        20.300692582210083,
        -53.90207774663854,
        50.255836422617605,
        -19.008209934160803,
        2.3537586759714983,
        0.0,
    ),
)


class LawsonDopri8(_LawsonRK):
    """Lawson Dormand-Prince 8(7): `LawsonDopri5`'s exact free flight with an
    8th-order pair inside contacts.

    In a 2D scene most steps lie inside long contacts (3 granules: 93 % of the
    accepted steps at tol 1e-11), where the order pays; 13 interaction
    evaluations per step against 6. Same term and args as `LawsonDopri5`.
    """

    interpolation_cls: ClassVar[Callable[..., LawsonInterpolation8]] = LawsonInterpolation8
    _rows: ClassVar[tuple] = _A8[:-1]
    _c: ClassVar[tuple] = _C8[:-1]
    _b: ClassVar[tuple] = tuple(float(v) for v in _T8.b_sol)
    _b_err: ClassVar[tuple] = tuple(float(v) for v in _T8.b_error)

    def order(self, terms):
        return 8


class LawsonInterpolation85(diffrax.AbstractLocalInterpolation):
    """Dense output of `LawsonDopri85`: the interpolant of the tableau the step used."""

    t0: jax.Array
    t1: jax.Array
    five: LawsonInterpolation
    eight: LawsonInterpolation8
    edge: jax.Array  # the step used the 5(4) pair

    def __init__(self, *, t0, t1, y0, y1, k, flow, edge):
        self.t0 = t0
        self.t1 = t1
        k5 = tuple(k)[:_N_STAGES5]
        self.five = LawsonInterpolation(t0=t0, t1=t1, y0=y0, y1=y1, k=k5, flow=flow)
        self.eight = LawsonInterpolation8(t0=t0, t1=t1, y0=y0, y1=y1, k=k, flow=flow)
        self.edge = edge

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return jtu.tree_map(lambda a, b: b - a, self.evaluate(t0), self.evaluate(t1))
        five, eight = self.five.evaluate(t0), self.eight.evaluate(t0)
        return jtu.tree_map(lambda a, b: jnp.where(self.edge, a, b), five, eight)


_N_STAGES5 = len(_B_ERR)  # 7 stage values of a Dopri5 step, the FSAL one included
_N_STAGES8 = len(_T8.b_error)  # 14


def near_contact_edge(model, y, h, fraction):
    """Whether a step of h [s] from the flat state y starts near a contact's edge.

    Near: some closed contact's overlap is below `fraction` of the largest
    overlap it can reach, `delta_max^(5/2) = delta^(5/2) + (5/4) m_eff
    delta'^2 / A` (its Hertz energy, without damping or other forces), or an
    open contact's linear prediction `delta + delta' h` closes it within the
    step. A contact at rest (delta' = 0) is at its largest overlap: not near.
    """
    g, r = model.contact_gaps(y)
    m_eff, R_eff, E_eff = model.model.contact_constants()
    A = hertz_constant(E_eff, R_eff)
    delta, rate = -g, -r
    closed = delta > 0
    d = jnp.where(closed, delta, 0.0)
    f52 = fraction**2.5
    young = closed & (d * d * jnp.sqrt(d) * (1.0 - f52) < f52 * 1.25 * m_eff * rate**2 / A)
    opening = (~closed) & (delta + rate * h > 0)
    return jnp.any(young | opening)


class LawsonDopri85(diffrax.AbstractAdaptiveSolver):
    """Lawson Dormand-Prince 8(7) in the bulk, 5(4) at the edges of contacts.

    At a contact's onset and exit the damping `gamma delta^(1/4) delta'` is
    only Hölder continuous: there no tableau reaches its order, and Dopri8's
    13 evaluations buy nothing over Dopri5's 6. So a step that starts within
    `edge_fraction` of a contact's largest overlap, or that opens a contact
    (`near_contact_edge`), takes the 5(4) pair; every other step the 8(7)
    pair (a `lax.cond`: only one runs; under `jax.vmap`, as in batched
    sweeps, both run, so there lawson8 is the cheaper choice). Both pairs are
    FSAL with the same last stage, so the reused interaction is the same.
    The step controller's exponents are order 5 for every solver
    (`ContactAwareController`).

    3 granules, 2 s, 8 shock amplitudes 4.8-5.2 kN (lawson8's controller
    settings): at `edge_fraction` 0.01 about 20 % of the attempts take the
    5(4) pair; 0.003 took the same attempts at the same residual, 0.03 3-5x
    the residual at the same tolerance (the 5(4) pair's error estimate is
    poorer there).
    """

    term_structure: ClassVar = diffrax.ODETerm
    interpolation_cls: ClassVar[Callable[..., LawsonInterpolation85]] = (
        LawsonInterpolation85
    )
    edge_fraction: float = 0.01

    def order(self, terms):
        return 8

    def init(self, terms, t0, t1, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        edge = near_contact_edge(args, y0, t1 - t0, self.edge_fraction)

        def run(solver, pad):
            def branch(_):
                y1, err, info, g1, _ = solver.step(
                    terms, t0, t1, y0, args, solver_state, made_jump
                )
                zero = jtu.tree_map(jnp.zeros_like, y0)
                return y1, err, info["y1"], info["k"] + (zero,) * pad, g1

            return branch

        y1, err, c1, k, g1 = jax.lax.cond(
            edge,
            run(LawsonDopri5(), _N_STAGES8 - _N_STAGES5),
            run(LawsonDopri8(), 0),
            None,
        )
        dense_info = dict(y0=y0, y1=c1, k=k, flow=args.flow, edge=edge)
        return y1, err, dense_info, g1, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        return args.vector_field(t0, y0)
