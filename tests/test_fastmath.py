"""`pidjax._fastmath` against numpy (in extended precision where the platform
has it), its derivatives against the identities, and the pieces of the step
that use it: the bit-level step quantisation and the unstacked dense output
against diffrax's own interpolants."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pidjax import _fastmath as fm
from pidjax._controller import _quantize
from pidjax._solver import LawsonInterpolation, LawsonInterpolation8

RNG = np.random.default_rng(20261213)
# numpy's long double is 80-bit on x86-64 Linux (64-bit mantissa): a reference
# ~2000x finer than float64. Elsewhere it may be float64 itself; then the
# bounds below include numpy's own error (<= 1 ulp).
EXT = np.longdouble


def _ulps(got, ref):
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    with np.errstate(invalid="ignore"):
        err = np.where(got == ref, 0.0, np.abs(got - ref) / np.spacing(np.abs(ref)))
    return float(np.max(err))


def test_exp_within_two_ulp():
    x = np.concatenate(
        [RNG.uniform(-708, 709, 20_000), RNG.uniform(-1, 1, 20_000), [0.0, 1.0, -1.0]]
    )
    ref = np.exp(x.astype(EXT))
    assert _ulps(jax.jit(fm.exp)(x), ref) <= 2.0


def test_exp_limits():
    x = jnp.array([-800.0, -746.0, 709.7, 710.0, 800.0, jnp.inf, -jnp.inf, jnp.nan])
    y = np.asarray(fm.exp(x))
    assert y[0] == 0.0 and y[1] == 0.0 and y[6] == 0.0
    assert np.isfinite(y[2]) and abs(y[2] / math.exp(709.7) - 1) < 1e-15
    assert np.all(np.isinf(y[[3, 4, 5]])) and np.isnan(y[7])


def test_log_within_two_ulp():
    x = np.concatenate(
        [
            np.exp(RNG.uniform(-700, 700, 20_000)),
            RNG.uniform(0.5, 2.0, 20_000),
            1.0 + RNG.uniform(-1e-6, 1e-6, 1000),
            [1.0, 2.0, 0.5, math.sqrt(2.0)],
        ]
    )
    assert _ulps(jax.jit(fm.log)(x), np.log(x.astype(EXT))) <= 2.0


def test_log_limits():
    y = np.asarray(fm.log(jnp.array([0.0, -1.0, jnp.inf, jnp.nan])))
    assert y[0] == -np.inf and np.isnan(y[1]) and y[2] == np.inf and np.isnan(y[3])


@pytest.mark.parametrize("span", [1.0, 10.0, 1e3, 1e6, 1e8])
def test_sincos_within_two_ulp_of_one(span):
    x = RNG.uniform(-span, span, 20_000)
    s, c = jax.jit(fm.sincos)(x)
    xe = x.astype(EXT)
    # Absolute error: relative to the magnitude 1 of sin^2 + cos^2.
    assert np.max(np.abs(np.asarray(s) - np.sin(xe))) <= 2.3e-16
    assert np.max(np.abs(np.asarray(c) - np.cos(xe))) <= 2.3e-16


def test_sincos_small_arguments_relative():
    # The PS flow's typical argument omega_d h: tiny in contact steps.
    x = np.exp(RNG.uniform(-40, 0, 20_000)) * RNG.choice([-1.0, 1.0], 20_000)
    s, c = jax.jit(fm.sincos)(x)
    assert _ulps(s, np.sin(x.astype(EXT))) <= 2.0
    assert _ulps(c, np.cos(x.astype(EXT))) <= 2.0


def test_power_matches_numpy():
    x = np.exp(RNG.uniform(-30, 30, 10_000))
    for p in (0.8, -0.2, 1.0 / 9.0):
        got = np.asarray(jax.jit(lambda v, p=p: fm.power(v, p))(x))
        assert np.max(np.abs(got / x.astype(EXT) ** p - 1)) < 1e-14
    assert float(fm.power(0.0, 0.8)) == 0.0
    assert float(fm.power(0.0, -0.2)) == np.inf


def test_derivatives_are_the_identities():
    x = jnp.array([-3.0, -0.5, 0.25, 2.0, 40.0])
    np.testing.assert_array_equal(jax.vmap(jax.grad(fm.exp))(x), fm.exp(x))
    np.testing.assert_array_equal(jax.vmap(jax.grad(fm.log))(jnp.abs(x)), 1.0 / jnp.abs(x))
    s, c = fm.sincos(x)
    np.testing.assert_array_equal(jax.vmap(jax.grad(lambda v: fm.sincos(v)[0]))(x), c)
    np.testing.assert_array_equal(jax.vmap(jax.grad(lambda v: fm.sincos(v)[1]))(x), -s)


def test_float32_falls_back_to_jnp():
    x = jnp.linspace(-3, 3, 7, dtype=jnp.float32)
    assert fm.exp(x).dtype == jnp.float32
    np.testing.assert_allclose(fm.exp(x), jnp.exp(x), rtol=1e-6)
    np.testing.assert_allclose(fm.sincos(x)[0], jnp.sin(x), atol=1e-6)


def test_fused_apart_is_the_function_under_jit_vmap_and_jvp():
    f = lambda v: (fm.exp(v), 2.0 * v)  # noqa: E731
    x = jnp.linspace(-2.0, 2.0, 15)
    got = jax.jit(lambda v: fm.fused_apart(f, v))(x)
    np.testing.assert_array_equal(got[0], f(x)[0])
    bad = fm.fused_apart(f, x.at[3].set(jnp.nan))
    assert np.all(np.isnan(bad[0])) and np.all(np.isnan(bad[1]))
    xb = jnp.stack([x, x.at[0].set(jnp.inf)])
    batched = jax.vmap(lambda v: fm.fused_apart(f, v))(xb)
    np.testing.assert_array_equal(batched[0][0], f(x)[0])
    assert np.all(np.isnan(batched[0][1]))
    _, tangent = jax.jvp(lambda v: fm.fused_apart(f, v)[0], (x,), (jnp.ones_like(x),))
    np.testing.assert_array_equal(tangent, fm.exp(x))


def test_quantize_keeps_25_significant_bits_rounding_down():
    dt = np.concatenate([np.exp(RNG.uniform(-45, 3, 20_000)), [1.0, 2.0**-30, 3e-8]])
    got = np.asarray(jax.jit(_quantize)(dt))
    # Reference in exact integer arithmetic: floor(dt / q) q, q = 2^(e - 24).
    for x, g in zip(dt[:2000], got[:2000]):
        m, e = math.frexp(float(x))  # x = m 2^e, 0.5 <= m < 1
        q = math.ldexp(1.0, e - 1 - 24)
        assert g == math.floor(x / q) * q
    assert np.all(got <= dt) and np.all(got >= dt * (1 - 2.0**-24))
    assert float(_quantize(jnp.array(0.0))) == 0.0


def _identity_flow(c, dt):
    return c


@pytest.mark.parametrize(
    "ours, theirs, stages",
    [
        (LawsonInterpolation, diffrax.Dopri5.interpolation_cls, 7),
        (LawsonInterpolation8, diffrax.Dopri8.interpolation_cls, 14),
    ],
)
def test_dense_output_matches_diffrax_interpolant(ours, theirs, stages):
    """With the identity as flow, the Lawson dense outputs are diffrax's own
    Dopri5 / Dopri8 interpolants (which take the stages stacked and scaled
    by h); ours keep them apart and unscaled."""
    t0, t1, n = 0.3, 0.3 + 2.5e-4, 21
    y0, y1 = jnp.asarray(RNG.normal(size=n)), jnp.asarray(RNG.normal(size=n))
    ks = [jnp.asarray(RNG.normal(size=n)) for _ in range(stages)]
    h = t1 - t0
    a = ours(t0=t0, t1=t1, y0=y0, y1=y1, k=tuple(ks), flow=_identity_flow)
    b = theirs(t0=t0, t1=t1, y0=y0, y1=y1, k=h * jnp.stack(ks))
    for t in np.linspace(t0, t1, 7):
        np.testing.assert_allclose(a.evaluate(t), b.evaluate(t), rtol=1e-13, atol=1e-15)
