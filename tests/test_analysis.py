"""Tests of pidjax._analysis (Eq. 7, decay time, T-B product, wavelet spectrum).

The truths are closed forms derived by hand (noted at each test) or
independent numerical integrals (scipy.integrate.quad, scipy.optimize.brentq),
never values printed by the code under test.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from pidjax._analysis import (
    decay_time,
    hilbert_envelope,
    ps_energy_envelope,
    rms_bandwidth,
    system_envelope,
    time_bandwidth_product,
    wavelet_spectrum,
)

FORMS = ("spectral", "time")

# Linear PS of the paper (Table 1; docs/paper_reading.md#the-system).
K_PS = 8.0e4  # N/m
C_PS = 25.30  # N s/m


def linear_oscillator(m, *, horizon=20.0, fs=2000.0, v0=1.0):
    """Closed-form free response of m z'' + C z' + K z = 0, z(0) = 0, z'(0) = v0.

    Underdamped: s = C/(2m), w_d = sqrt(K/m - s^2),
    z = (v0/w_d) exp(-s t) sin(w_d t), z' = v0 exp(-s t) (cos w_d t - (s/w_d) sin w_d t).
    """
    s = C_PS / (2.0 * m)
    wd = np.sqrt(K_PS / m - s**2)
    t = np.arange(int(round(horizon * fs))) / fs
    z = v0 / wd * np.exp(-s * t) * np.sin(wd * t)
    v = v0 * np.exp(-s * t) * (np.cos(wd * t) - s / wd * np.sin(wd * t))
    energy = 0.5 * m * v**2 + 0.5 * K_PS * z**2
    return t, z, v, energy, s, wd


# --------------------------------------------------------------------------
# Eq. 7 on closed-form envelopes
# --------------------------------------------------------------------------


@pytest.mark.parametrize("form", FORMS)
def test_single_exponential_gives_2a(form):
    # E(w)^2 = (a^2 + w^2)^-2: int w^2 E^2 = pi/(2a), int E^2 = pi/(2a^3) -> 2a.
    a, fs = 2.0, 1000.0
    t = np.arange(0.0, 10.0, 1.0 / fs)
    bw = float(rms_bandwidth(np.exp(-a * t), fs, envelope=None, form=form))
    assert bw == pytest.approx(2.0 * a, rel=1e-3)


def test_forms_agree():
    a, fs = 2.0, 1000.0
    t = np.arange(0.0, 10.0, 1.0 / fs)
    env = np.exp(-a * t) * (1.0 + 0.3 * np.cos(7.0 * t))
    spec = float(rms_bandwidth(env, fs, envelope=None, form="spectral"))
    time = float(rms_bandwidth(env, fs, envelope=None, form="time"))
    assert time == pytest.approx(spec, rel=1e-10)
    t2, _, v, _, _, _ = linear_oscillator(20.0)
    spec = float(rms_bandwidth(v, 2000.0, form="spectral"))
    time = float(rms_bandwidth(v, 2000.0, form="time"))
    assert time == pytest.approx(spec, rel=1e-10)


@pytest.mark.parametrize("form", FORMS)
def test_discrete_exponential_closed_form(form):
    # Sampled exp(-a k dt), q = exp(-a dt): R[j] ~ q^|j|, so
    # sum R^2 ~ (1 + q^2)/(1 - q^2), sum (R[j+1] - R[j])^2 ~ 2 (1 - q)^2/(1 - q^2),
    # dw** = (2/dt) sqrt(2 (1 - q)^2 / (1 + q^2)) -> 2a (1 - 5 (a dt)^2 / 24).
    # A coarse grid (a dt = 0.1) separates this from 2a; pad_factor must not matter.
    a, fs = 2.0, 20.0
    dt = 1.0 / fs
    t = np.arange(0.0, 40.0, dt)
    q = np.exp(-a * dt)
    expected = 2.0 / dt * np.sqrt(2.0 * (1.0 - q) ** 2 / (1.0 + q**2))
    for pad in (2, 5):
        bw = float(
            rms_bandwidth(np.exp(-a * t), fs, envelope=None, form=form, pad_factor=pad)
        )
        assert bw == pytest.approx(expected, rel=1e-10)
    assert expected / (2 * a) - 1 == pytest.approx(-5.0 * (a * dt) ** 2 / 24.0, rel=0.02)


def two_exponential_bandwidth(A1, a1, A2, a2):
    """Eq. 7 for A1 exp(-a1 t) + A2 exp(-a2 t), t >= 0, by hand.

    R(tau) = int x(t) x(t + |tau|) dt = sum_j c_j exp(-a_j |tau|),
    with c_j = A_j sum_i A_i / (a_i + a_j); then
    int R^2 = 2 sum_jk c_j c_k / (a_j + a_k),
    int R'^2 = 2 sum_jk c_j c_k a_j a_k / (a_j + a_k).
    """
    A = np.array([A1, A2])
    a = np.array([a1, a2])
    c = A * (A[:, None] / (a[:, None] + a[None, :])).sum(axis=0)
    ajk = a[:, None] + a[None, :]
    num = (np.outer(c * a, c * a) / ajk).sum()
    den = (np.outer(c, c) / ajk).sum()
    return 2.0 * np.sqrt(num / den)


def test_two_exponentials_closed_form():
    A1, a1, A2, a2 = 1.0, 0.5, 2.0, 3.0
    expected = two_exponential_bandwidth(A1, a1, A2, a2)

    # Independent check of the derivation: Eq. 7 integrated in frequency with quad.
    def e2(w):
        f = A1 / (a1 + 1j * w) + A2 / (a2 + 1j * w)
        return abs(f) ** 4

    num = 2 * quad(lambda w: w**2 * e2(w), 0, np.inf, limit=200)[0]
    den = 2 * quad(e2, 0, np.inf, limit=200)[0]
    assert 2.0 * np.sqrt(num / den) == pytest.approx(expected, rel=1e-8)

    fs = 2000.0
    t = np.arange(0.0, 20.0, 1.0 / fs)
    env = A1 * np.exp(-a1 * t) + A2 * np.exp(-a2 * t)
    for form in FORMS:
        bw = float(rms_bandwidth(env, fs, envelope=None, form=form))
        assert bw == pytest.approx(expected, rel=1e-3)


@pytest.mark.parametrize("horizon", [2.0, 5.0, 10.0])
def test_truncation_bias_closed_form(horizon):
    # exp(-a t) on [0, T], u = exp(-2aT): R = (e^{-a tau} - u e^{a tau})/(2a),
    # R' = -(e^{-a tau} + u e^{a tau})/2 on 0 < tau < T, so
    # dw**^2 = 4 a^2 (1 - u^2 + 4aTu) / (1 - u^2 - 4aTu).
    a, fs = C_PS / (2 * 20.0), 2000.0
    t = np.arange(int(round(horizon * fs))) / fs
    u = np.exp(-2 * a * horizon)
    expected = (
        2 * a * np.sqrt((1 - u**2 + 4 * a * horizon * u) / (1 - u**2 - 4 * a * horizon * u))
    )
    bw = float(rms_bandwidth(np.exp(-a * t), fs, envelope=None))
    assert bw == pytest.approx(expected, rel=1e-5)
    assert expected > 2 * a  # truncation always widens the band


def test_gaussian_burst_through_hilbert():
    # Envelope exp(-(t - t1)^2 / sigma^2): |F|^2 ~ exp(-w^2 sigma^2 / 2),
    # E^2 ~ exp(-w^2 sigma^2), <w^2> = 1/(2 sigma^2), dw** = sqrt(2)/sigma.
    # It vanishes smoothly at both ends, so the Hilbert envelope of the carrier is accurate.
    sigma, fs = 0.5, 2000.0
    t = np.arange(0.0, 20.0, 1.0 / fs)
    x = np.exp(-(((t - 5.0) / sigma) ** 2)) * np.cos(2 * np.pi * 10.0 * t)
    assert float(rms_bandwidth(x, fs)) == pytest.approx(np.sqrt(2) / sigma, rel=1e-6)


# --------------------------------------------------------------------------
# Linear oscillator: dw** = C/m, dtau** = m/C, product 1
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "m, bw_ref, tau_ref", [(20.0, 1.265, 0.7905), (18.8, 1.346, 0.743)]
)
def test_linear_oscillator(m, bw_ref, tau_ref):
    fs = 2000.0
    t, z, v, energy, s, wd = linear_oscillator(m, horizon=20.0, fs=fs)
    assert C_PS / m == pytest.approx(bw_ref, rel=1e-3)
    assert m / C_PS == pytest.approx(tau_ref, rel=1e-3)

    bw = float(rms_bandwidth(ps_energy_envelope(energy, m), fs, envelope=None))
    assert bw == pytest.approx(C_PS / m, rel=1e-3)  # measured: -6e-5
    bw_sys = float(rms_bandwidth(system_envelope(energy), fs, envelope=None))
    assert bw_sys == pytest.approx(C_PS / m, rel=1e-3)
    bw_time = float(
        rms_bandwidth(ps_energy_envelope(energy, m), fs, envelope=None, form="time")
    )
    assert bw_time == pytest.approx(bw, rel=1e-10)

    # Hilbert envelope of z': measured bias -0.064 % (20 kg), -0.066 % (18.8 kg).
    bw_h = float(rms_bandwidth(v, fs))
    assert bw_h == pytest.approx(C_PS / m, rel=1e-3)

    # Raw decay time: the crossing of the closed-form energy, found by brentq.
    r = s / wd

    def excess(tt):  # 2E/(m v0^2) - 1/e for the impulse response
        bracket = 1 + r**2 - r**2 * np.cos(2 * wd * tt) - r * np.sin(2 * wd * tt)
        return np.exp(-2 * s * tt) * bracket - np.exp(-1.0)

    grid = np.linspace(0.5 * m / C_PS, 1.5 * m / C_PS, 20001)
    vals = excess(grid)
    i = np.nonzero((vals[:-1] >= 0) & (vals[1:] < 0))[0][-1]
    t_exact = brentq(excess, grid[i], grid[i + 1], xtol=1e-14)
    tau = float(decay_time(energy, t))
    assert tau == pytest.approx(t_exact, rel=1e-5)
    assert tau == pytest.approx(
        m / C_PS, rel=1.2 * r
    )  # the ripple bound (module docstring)

    # Averaged over one ripple period pi/w_d: the crossing of the mean exponential.
    tau_w = float(decay_time(energy, t, window=np.pi / wd))
    assert tau_w == pytest.approx(m / C_PS, rel=1e-3)
    assert float(time_bandwidth_product(bw, tau_w)) == pytest.approx(1.0, rel=2e-3)
    assert float(time_bandwidth_product(bw, tau)) == pytest.approx(1.0, rel=1.2 * r)


def test_linear_oscillator_converged():
    m = 20.0
    results = {}
    for horizon, fs in [(10.0, 2000.0), (20.0, 1000.0), (20.0, 2000.0)]:
        t, z, v, energy, s, wd = linear_oscillator(m, horizon=horizon, fs=fs)
        results[horizon, fs] = (
            float(rms_bandwidth(ps_energy_envelope(energy, m), fs, envelope=None)),
            float(rms_bandwidth(v, fs)),
            float(decay_time(energy, t)),
        )
    ref = results[20.0, 2000.0]
    for key, val in results.items():
        assert val[0] == pytest.approx(ref[0], rel=1e-4), key
        assert val[1] == pytest.approx(ref[1], rel=2e-4), key
        assert val[2] == pytest.approx(ref[2], rel=1e-5), key


# --------------------------------------------------------------------------
# Invariances
# --------------------------------------------------------------------------


def test_amplitude_invariance():
    fs = 2000.0
    t, z, v, energy, s, wd = linear_oscillator(20.0, horizon=10.0, fs=fs)
    env = ps_energy_envelope(energy, 20.0)
    for scale in (1e-6, 3.0, 1e5):
        assert float(rms_bandwidth(scale * env, fs, envelope=None)) == pytest.approx(
            float(rms_bandwidth(env, fs, envelope=None)), rel=1e-12
        )
        assert float(rms_bandwidth(scale * v, fs)) == pytest.approx(
            float(rms_bandwidth(v, fs)), rel=1e-12
        )


def test_time_shift_invariance():
    # |F|^2 is shift invariant, so Eq. 7 is: a given envelope delayed by zeros in front
    # gives the same value to rounding.
    fs, m = 2000.0, 20.0
    t, z, v, energy, s, wd = linear_oscillator(m, horizon=10.0, fs=fs)
    env = np.asarray(ps_energy_envelope(energy, m))
    base = float(rms_bandwidth(env, fs, envelope=None))
    for delay in (1, 3000):
        shifted = np.concatenate([np.zeros(delay), env])
        for form in FORMS:
            bw = float(rms_bandwidth(shifted, fs, envelope=None, form=form))
            assert bw == pytest.approx(base, rel=1e-12)
    # Through the Hilbert path the shift invariance holds where the envelope vanishes
    # smoothly at the onset (Gaussian burst) ...
    tg = np.arange(0.0, 10.0, 1.0 / fs)  # same length as the oscillator record
    burst = np.exp(-(((tg - 4.0) / 0.5) ** 2)) * np.cos(2 * np.pi * 10.0 * tg)
    delayed = np.concatenate([np.zeros(3000), burst])
    assert float(rms_bandwidth(delayed, fs)) == pytest.approx(
        float(rms_bandwidth(burst, fs)), rel=1e-9
    )
    # ... but not for an abrupt onset: the non-local Hilbert transform puts a 1/t tail of
    # the jump into the leading zeros (documented: -1.4 % for 0.5 s of zeros; here 1.5 s).
    delayed_v = np.concatenate([np.zeros(3000), v])
    change = float(rms_bandwidth(delayed_v, fs)) / float(rms_bandwidth(v, fs)) - 1.0
    assert -0.02 < change < -0.005


# --------------------------------------------------------------------------
# Hilbert envelope
# --------------------------------------------------------------------------


def test_hilbert_envelope_of_modulated_carrier():
    # Slowly modulated fast carrier: |x + iH[x]| = modulation (Bedrosian), away from ends.
    fs = 1000.0
    t = np.arange(0.0, 4.0, 1.0 / fs)
    mod = 1.0 + 0.5 * np.exp(-(((t - 2.0) / 0.4) ** 2))
    x = mod * np.cos(2 * np.pi * 50.0 * t)
    env = np.asarray(hilbert_envelope(x))
    assert env.shape == x.shape
    inner = slice(500, -500)
    np.testing.assert_allclose(env[inner], mod[inner], rtol=2e-3)
    batch = np.asarray(hilbert_envelope(np.stack([x, 2 * x])))
    np.testing.assert_allclose(batch[1], 2 * env, rtol=1e-12)


# --------------------------------------------------------------------------
# decay_time
# --------------------------------------------------------------------------


def test_decay_time_interpolation_exact_on_piecewise_linear():
    # Linear interpolation is exact where the energy is linear between samples.
    ts = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    energy = np.array([0.2, 1.0, 0.8, 0.5, 0.2, 0.1])  # peak at t = 0.5
    thr = 1.0 / np.e
    expected = 1.5 + (0.5 - thr) / (0.5 - 0.2) * 0.5 - 0.5
    assert float(decay_time(energy, ts)) == pytest.approx(expected, rel=1e-14)


def test_decay_time_sampled_exponential():
    # exp(-t/tau) sampled at dt: the chord error of linear interpolation is below
    # dt^2 / (8 tau) in time.
    tau, dt = 0.7905, 0.01
    ts = np.arange(0.0, 5.0, dt)
    got = float(decay_time(np.exp(-ts / tau), ts))
    assert abs(got - tau) < dt**2 / (8 * tau)
    assert got != tau  # not on a sample: the interpolation did the work
    # Peak later than the first sample (energy rising during a shock).
    t0 = 0.003
    energy = np.where(ts < t0, ts / t0, np.exp(-(ts - ts[ts >= t0][0]) / tau))
    got = float(decay_time(energy, ts))
    assert abs(got - tau) < dt**2 / (8 * tau)


def test_decay_time_last_crossing():
    # exp(-t/0.5) falls below 1/e near 0.5 s; a burst of energy returned by the granules
    # (Gaussian at 1 s) lifts it above 1/e again; it falls for good near 1.1 s. The last
    # downward crossing counts; truth: brentq on the closed-form curve.
    def curve(tt):
        return np.exp(-tt / 0.5) + 0.4 * np.exp(-(((tt - 1.0) / 0.15) ** 2))

    thr = np.exp(-1.0)
    ts = np.linspace(0.0, 3.0, 3001)
    energy = curve(ts)
    assert energy[700] < thr < energy[1000]  # below, then above again
    expected = brentq(lambda tt: curve(tt) - thr, 1.0, 2.0, xtol=1e-14)
    got = float(decay_time(energy, ts))
    assert got == pytest.approx(expected, abs=1e-6)
    first = brentq(lambda tt: curve(tt) - thr, 0.3, 0.7, xtol=1e-14)
    assert got > first + 0.4
    # Not decayed at the end of the record (cut while above 1/e), or never: NaN.
    assert np.isnan(float(decay_time(energy[:1000], ts[:1000])))
    assert np.isnan(float(decay_time(np.ones(10), np.arange(10.0))))


def test_decay_time_batch():
    ts = np.linspace(0.0, 10.0, 2001)
    taus = np.array([[0.5, 0.7], [1.0, 1.3], [2.0, 0.9]])
    energy = 3.0 * np.exp(-ts / taus[..., None])
    got = np.asarray(decay_time(energy, ts))
    assert got.shape == (3, 2)
    np.testing.assert_allclose(got, taus, rtol=1e-4)
    loop = np.array(
        [[float(decay_time(energy[i, j], ts)) for j in range(2)] for i in range(3)]
    )
    np.testing.assert_allclose(got, loop, rtol=1e-14)


# --------------------------------------------------------------------------
# Wavelet spectrum
# --------------------------------------------------------------------------


def test_wavelet_pure_sine_peaks_at_its_frequency():
    fs = 200.0
    t = np.arange(0.0, 4.0, 1.0 / fs)
    x = np.stack([np.sin(2 * np.pi * 10.0 * t), 5.0 * np.cos(2 * np.pi * 10.0 * t)])
    freqs = np.linspace(8.0, 12.0, 401)  # 0.01 Hz steps
    w = np.asarray(wavelet_spectrum(x, fs, freqs))
    assert w.shape == (2, freqs.size, t.size)
    assert np.all(w >= 0.0)
    np.testing.assert_allclose(w.max(axis=(-2, -1)), 1.0, rtol=1e-12)
    mid = t.size // 2
    for k in range(2):
        assert freqs[np.argmax(w[k, :, mid])] == pytest.approx(10.0, abs=1e-9)
    # Closed form away from the ends: |W(f)| / |W(f0)| = exp(-omega0^2 (1 - f0/f)^2 / 2).
    f = 11.0
    j = np.argmin(abs(freqs - f))
    expected = np.exp(-0.5 * 36.0 * (1 - 10.0 / f) ** 2)
    assert w[0, j, mid] / w[0, np.argmin(abs(freqs - 10.0)), mid] == pytest.approx(
        expected, rel=1e-6
    )


# --------------------------------------------------------------------------
# Differentiability and batching
# --------------------------------------------------------------------------


@pytest.mark.parametrize("form", FORMS)
def test_grad_wrt_decay_rate(form):
    fs = 1000.0
    t = jnp.arange(0.0, 10.0, 1.0 / fs)

    def bw(a):
        return rms_bandwidth(jnp.exp(-a * t), fs, envelope=None, form=form)

    a, h = 2.0, 1e-4
    grad = float(jax.grad(bw)(a))
    fd = (float(bw(a + h)) - float(bw(a - h))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-7)
    assert grad == pytest.approx(2.0, rel=1e-4)


def test_grad_through_hilbert_and_energy():
    # d(C/m)/dC = 1/m for the linear oscillator, through both envelope paths.
    m, fs = 20.0, 500.0
    t = jnp.arange(0.0, 10.0, 1.0 / fs)
    wn2 = K_PS / m

    def responses(c):
        s = c / (2 * m)
        wd = jnp.sqrt(wn2 - s**2)
        z = jnp.exp(-s * t) * jnp.sin(wd * t) / wd
        v = jnp.exp(-s * t) * (jnp.cos(wd * t) - s / wd * jnp.sin(wd * t))
        return v, 0.5 * m * v**2 + 0.5 * K_PS * z**2

    def bw_energy(c):
        return rms_bandwidth(ps_energy_envelope(responses(c)[1], m), fs, envelope=None)

    def bw_hilbert(c):
        return rms_bandwidth(responses(c)[0], fs)

    for f in (bw_energy, bw_hilbert):
        g = float(jax.jit(jax.grad(f))(C_PS))
        fd = (float(f(C_PS + 1e-3)) - float(f(C_PS - 1e-3))) / 2e-3
        assert np.isfinite(g)
        assert g == pytest.approx(fd, rel=1e-5)
        assert g == pytest.approx(1.0 / m, rel=2e-2)


def test_batched_and_vmapped_equal_loop():
    fs = 200.0
    t = np.arange(0.0, 8.0, 1.0 / fs)
    rates = np.array([0.8, 1.5, 2.5, 4.0])
    sig = np.exp(-rates[:, None] * t) * np.cos(2 * np.pi * 20.0 * t)
    for form in FORMS:
        batched = np.asarray(rms_bandwidth(sig.reshape(2, 2, -1), fs, form=form))
        assert batched.shape == (2, 2)
        vmapped = np.asarray(
            jax.vmap(functools.partial(rms_bandwidth, fs=fs, form=form))(sig)
        )
        loop = np.array([float(rms_bandwidth(x, fs, form=form)) for x in sig])
        np.testing.assert_allclose(batched.ravel(), loop, rtol=1e-12)
        np.testing.assert_allclose(vmapped, loop, rtol=1e-12)
    env = np.exp(-rates[:, None] * t)
    np.testing.assert_allclose(
        np.asarray(rms_bandwidth(env, fs, envelope=None)), 2 * rates, rtol=1e-3
    )


def test_envelope_helpers():
    E = np.array([[0.0, 2.0, 8.0, -1e-18], [1.0, 4.0, 9.0, 16.0]])
    np.testing.assert_allclose(
        np.asarray(ps_energy_envelope(E, 4.0)), np.sqrt(np.maximum(2 * E / 4.0, 0))
    )
    sys = np.asarray(system_envelope(E))
    np.testing.assert_allclose(sys[1], np.sqrt(E[1] / 16.0))
    assert sys.max(axis=-1) == pytest.approx([1.0, 1.0])
    np.testing.assert_allclose(np.asarray(system_envelope(E[1], 4.0)), np.sqrt(E[1] / 4.0))
    # no NaN gradient at zero energy
    g = jax.jit(jax.grad(lambda e: jnp.sum(ps_energy_envelope(e, 1.0))))(jnp.asarray(E[0]))
    assert np.all(np.isfinite(np.asarray(g)))


def test_bad_arguments():
    x = np.ones(16)
    with pytest.raises(ValueError):
        rms_bandwidth(x, 1.0, envelope="energy")
    with pytest.raises(ValueError):
        rms_bandwidth(x, 1.0, form="wrong")
    with pytest.raises(ValueError):
        rms_bandwidth(x, 1.0, pad_factor=1)
