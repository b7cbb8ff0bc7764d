"""`exp` and `sincos` in plain float64 arithmetic, inlined into the solve.

On CPU, XLA evaluates float64 `exp`, `sin` and `cos` by calling libm, one
element at a time. The step loop calls them at every stage: the free flow of
the PS (`ps_free_flow`: one exp, one cos, one sin per flow, two flows per
stage), the half-sine shock, and the friction law's tanh over every candidate
contact (`_tanh`). A profile of `simulate` (3 granules, lawson85, 2 s; `perf
record`) put 23 % of the run time in libm. The same functions
written as range reduction and a polynomial compile to a few dozen
multiply-adds that XLA fuses with their neighbours and vectorises over
candidates.

Accuracy (float64, tested against numpy in `tests/test_fastmath.py`): `exp`
within 2 ulp over its whole range, with overflow to inf, underflow to 0 and
NaN kept; `sincos` within 2 ulp of the result's magnitude (absolute error
<= 2.3e-16 for values of order 1) for |x| <= 1e8 rad. Beyond 1e8 rad the
Cody-Waite reduction loses digits; the PS flow's argument `omega_d h` stays
far below it. Derivatives are exact identities (custom JVP: exp' = exp,
sin' = cos, cos' = -sin). Other dtypes fall back to `jnp` (XLA's float32
functions are already inlined polynomials).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_LN2_HI = 6.93147180369123816490e-01  # ln 2, high part with trailing zero bits (fdlibm)
_LN2_LO = 1.90821492927058770002e-10  # ln 2 - _LN2_HI
_INV_LN2 = 1.44269504088896338700e00

# Taylor coefficients 1/n!, n = 13 .. 0: on |r| <= ln2 / 2 the remainder
# r^14 / 14! is below 4e-18.
_EXP_COEFFS = tuple(1.0 / float(np.prod(np.arange(1, n + 1))) for n in range(13, -1, -1))


def _split(value, bits):
    """`value` rounded to its leading `bits` significant bits (so that k * part
    is exact for integers k below 2^(53 - bits))."""
    m, e = np.frexp(value)
    return float(np.ldexp(np.round(np.ldexp(m, bits)), e - bits))


# pi / 2 in three parts (Cody-Waite): k * _PIO2_1 and k * _PIO2_2 are exact
# for |k| < 2^26, i.e. |x| up to ~1e8 rad.
_PIO2_1 = _split(np.pi / 2, 27)
_PIO2_2 = _split(np.pi / 2 - _PIO2_1, 27)
_PIO2_3 = float(np.float64(np.pi / 2) - _PIO2_1 - _PIO2_2)
# The remainder pi/2 - float(pi/2) ~ 6.1e-17, which float64 pi/2 lost.
_PIO2_3 += 6.123233995736766e-17
_TWO_OVER_PI = 0.63661977236758134308

# fdlibm's minimax kernels on |r| <= pi/4 (k_sin.c, k_cos.c; error below
# 2^-58): sin r = r + r^3 S(r^2), cos r = 1 - r^2/2 + r^4 C(r^2).
_SIN_COEFFS = (
    1.58969099521155010221e-10,
    -2.50507602534068634195e-08,
    2.75573137070700676789e-06,
    -1.98412698298579493134e-04,
    8.33333333332248946124e-03,
    -1.66666666666666324348e-01,
)
_COS_COEFFS = (
    -1.13596475577881948265e-11,
    2.08757232129817482790e-09,
    -2.75573143513906633035e-07,
    2.48015872894767294178e-05,
    -1.38888888888741095749e-03,
    4.16666666666666019037e-02,
)


def _horner(coeffs, x):
    acc = coeffs[0]
    for c in coeffs[1:]:
        acc = acc * x + c
    return acc


def _is_f64(x):
    return jnp.result_type(x) == jnp.float64


def _pow2_halves(k):
    """(2^a, 2^b), a + b = k, for integer-valued float64 k in [-2044, 2046]:
    two normal numbers, whose product may over- or underflow where 2^k does."""
    k = k.astype(jnp.int64)
    half = k >> 1

    def scale(e):
        return jax.lax.bitcast_convert_type((e + 1023) << 52, jnp.float64)

    return scale(half), scale(k - half)


@jax.custom_jvp
def exp(x):
    """e^x, elementwise (x dimensionless)."""
    x = jnp.asarray(x)
    if not _is_f64(x):
        return jnp.exp(x)
    xc = jnp.clip(x, -746.0, 710.0)  # beyond: 0 and inf, from the scale below
    k = jnp.round(xc * _INV_LN2)
    r = (xc - k * _LN2_HI) - k * _LN2_LO
    p = _horner(_EXP_COEFFS, r)
    # NaN in gives NaN out through p; the scale of a NaN k is whatever the
    # int conversion gives, finite.
    s1, s2 = _pow2_halves(k)
    return (p * s1) * s2


@exp.defjvp
def _exp_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    y = exp(x)
    return y, y * dx


# fdlibm's e_log.c: log(1 + f) = f - f^2/2 + s (f^2/2 + R(s^2)), s = f / (2 + f),
# on sqrt(2)/2 <= 1 + f < sqrt(2) (error below 2^-58.45).
_LOG_COEFFS = (
    1.479819860511658591e-01,
    1.531383769920937332e-01,
    1.818357216161805012e-01,
    2.222219843214978396e-01,
    2.857142874366239149e-01,
    3.999999999940941908e-01,
    6.666666666666735130e-01,
)
_MANTISSA = (1 << 52) - 1
_SQRT2 = 1.41421356237309504880


@jax.custom_jvp
def log(x):
    """Natural logarithm, elementwise, of positive normal x (x dimensionless).

    0 gives -inf, negative x NaN, inf inf. Subnormal x count as 0 (XLA's CPU
    arithmetic flushes them too).
    """
    x = jnp.asarray(x)
    if not _is_f64(x):
        return jnp.log(x)
    bits = jax.lax.bitcast_convert_type(x, jnp.int64)
    e = (bits >> 52) - 1023  # x = 2^e m, 1 <= m < 2 (x > 0 normal)
    m = jax.lax.bitcast_convert_type((bits & _MANTISSA) | (1023 << 52), jnp.float64)
    big = m > _SQRT2
    m = jnp.where(big, 0.5 * m, m)
    k = (e + big.astype(jnp.int64)).astype(jnp.float64)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    hfsq = 0.5 * f * f
    r = z * _horner(_LOG_COEFFS, z)
    y = k * _LN2_HI - ((hfsq - (s * (hfsq + r) + k * _LN2_LO)) - f)
    y = jnp.where(x > 0, y, jnp.where(x == 0, -jnp.inf, jnp.nan))
    return jnp.where(x == jnp.inf, jnp.inf, jnp.where(jnp.isnan(x), x, y))


@log.defjvp
def _log_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return log(x), dx / x


def power(x, p):
    """x^p for x >= 0 and a constant p != 0, as `exp(p log x)` (0^p: 0 for
    p > 0, inf for p < 0), within a few ulp for moderate |p log x|."""
    return exp(p * log(x))


def _sincos_f64(x):
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    r2 = r * r
    s = r + (r * r2) * _horner(_SIN_COEFFS, r2)
    c = (1.0 - 0.5 * r2) + (r2 * r2) * _horner(_COS_COEFFS, r2)
    q = jnp.bitwise_and(k.astype(jnp.int64), 3)
    # x = k pi/2 + r: quadrant q rotates (sin, cos) by q quarter turns.
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


@jax.custom_jvp
def sincos(x):
    """(sin x, cos x), elementwise (x in rad); accurate for |x| <= 1e8."""
    x = jnp.asarray(x)
    if not _is_f64(x):
        return jnp.sin(x), jnp.cos(x)
    return _sincos_f64(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def fused_apart(fn, x):
    """`fn(x)` for an array x of finite values, computed on its own: as one
    whole-array op whose result its users read; NaN everywhere if any element
    of x is not finite (the state it came from is lost anyway).

    XLA fuses cheap elementwise arithmetic into every consumer, duplicating
    it; this module's polynomials look cheap, so XLA recomputed them inside
    each loop that reads them, often scalar (a loop that also reduces, e.g.
    a min over candidates, is not vectorised). A `lax.cond` is a fusion
    boundary that XLA's CPU pipeline keeps (it removes optimisation barriers
    before fusing). Under `vmap` the cond becomes a select: `fn` still runs
    once, the other branch is a fill.
    """
    x = jnp.asarray(x)
    return jax.lax.cond(
        jnp.all(jnp.isfinite(x)),
        lambda v: fn(v),  # a fresh function: cond hashes what it is given
        lambda v: jax.tree_util.tree_map(
            lambda o: jnp.full(o.shape, jnp.nan, o.dtype),
            jax.eval_shape(lambda u: fn(u), v),
        ),
        x,
    )
