"""Bandwidth, decay time and time-frequency analysis of decaying transients.

Implements Section 3 of the paper (Eq. 7) and docs/paper_reading.md#measures:

* ``rms_bandwidth``: the nonlinear (RMS) bandwidth
  ``dw** = 2 sqrt( int w^2 E(w)^2 dw / int E(w)^2 dw )``, ``E(w) = |F[<v>]|^2``
  (Eq. 7), in rad/s, in a spectral form and in its Parseval twin in the time
  domain (the two agree to rounding, see ``rms_bandwidth``);
* ``decay_time``: the time ``dtau**`` for the energy to fall to 1/e of its peak,
  taking the last downward crossing (Sect. 3);
* ``time_bandwidth_product``: ``dtau** dw**`` (Sect. 3);
* ``wavelet_spectrum``: normalised Morlet wavelet modulus (Fig. 4, 6, 8, 11);
* ``ps_energy_envelope`` and ``system_envelope``: the two envelopes the paper
  uses (PS alone and integrated PS-PID system).

Every function is pure ``jax.numpy``, differentiable with ``jax.grad``, works on
plain arrays (simulated or measured) and on batches along the leading axes; the
last axis is time, sampled uniformly.

Closed-form checks. For an envelope ``exp(-a t)``, ``t >= 0``, Eq. 7 gives
exactly ``2 a``: ``E(w)^2 = (a^2 + w^2)^-2``, and
``int w^2 E^2 / int E^2 = (pi / 2a) / (pi / 2a^3) = a^2``. A linear oscillator
``m z'' + C z' + K z = 0`` has a velocity envelope ``exp(-C t / 2m)``, hence
``dw** = C/m`` (1.265 rad/s for 20 kg), an energy ``~ exp(-C t / m)``, hence
``dtau** ~ m/C`` (0.7905 s) and a product of 1.

Which envelope. Measured on the linear oscillator m = 20 kg, K = 8e4 N/m,
C = 25.30 N s/m, impulse initial velocity (``z(0) = 0``, ``z'(0) = v0``),
closed-form solution sampled over a 20 s horizon at fs = 2 kHz, exact value
``C/m`` = 1.26500 rad/s:

* energy envelope ``sqrt(2 E_PS / m)`` (``ps_energy_envelope``):
  1.264923 rad/s, bias -6.1e-5 relative (18.8 kg: -6.5e-5). This is the
  0.5 % ripple of ``sqrt(E_PS)`` at ``2 w_d``, which Eq. 7 (fourth power of
  the spectrum) almost ignores; a pure ``exp(-C t/2m)`` on the same grid is
  off by -2e-8. Same value (to 1e-7) at fs = 1 kHz and 4 kHz. The
  ``system_envelope`` of the same energy gives the identical number.
* Hilbert envelope of ``z'`` (``hilbert_envelope``, pad_factor 2):
  1.264196 rad/s, bias -0.064 % (18.8 kg: -0.066 %); unchanged with
  pad_factor 8 and with fs = 1 or 4 kHz. The envelope is good in the bulk
  (ripple +-0.6 %) but overshoots by up to 65 % in the first 10 ms and dips
  by 9 % before 50 ms: the record starts with a jump (``z'(0) = v0``), where
  the Hilbert transform has a log singularity, and the transform is
  non-local (its 1/t kernel spreads the jump over the whole record and in
  front of it). Hence the Hilbert bias depends on what surrounds the onset:
  dropping the first 10 ms of the record gives -0.34 %, 0.5 s of zeros in
  front of the impulse gives -1.4 %, the paper's 1 ms half-sine shock
  sampled from t = 0 gives -0.15 %, and an unpadded FFT Hilbert transform
  (``scipy.signal.hilbert``, whose 1/t tail of the onset wraps onto the end
  of the record) gives +2.0 %.

The energy envelope is therefore the more accurate one, by a factor of
about 10 (and by more where the onset is not at the first sample), and it is
independent of what precedes the onset; it is the recommended input for the
PS variant (``rms_bandwidth(ps_energy_envelope(E_ps, m_ps), fs,
envelope=None)``). The Hilbert envelope is kept because the paper names it
and measured data may only give a velocity. For a signal whose envelope
vanishes smoothly at both ends (a Gaussian burst) the Hilbert path is exact
to 1e-7.

Record length. The envelope is cut at the end ``T`` of the record. For
``exp(-a t)`` on ``[0, T]``, with ``u = exp(-2 a T)``, Eq. 7 gives exactly
``dw**^2 = 4 a^2 (1 - u^2 + 4 a T u) / (1 - u^2 - 4 a T u)``: a relative bias
of about ``+4 a T exp(-2 a T)``. For the linear oscillator
(``2 a = C/m = 1.265 1/s``) that is +54 % at T = 2 s, +2.3 % at T = 5 s,
+8.1e-5 at T = 10 s, 5e-10 at T = 20 s; it falls below 1e-3 for
``T > 7.8 s`` (20 kg; 7.4 s for 18.8 kg). A record that stops while the PS
still rings gives a too large bandwidth: check convergence in the horizon
(docs/paper_reading.md#horizon).

Decay time. ``E_PS`` of a linear oscillator is not a pure exponential: it
falls in steps (``dE/dt = -C z'^2``); for the impulse response
``2E/m = v0^2 exp(-2 s t) (1 + r^2 - r^2 cos 2 w_d t - r sin 2 w_d t)`` with
``s = C/2m`` and ``r = s/w_d`` (about the damping ratio, 0.01). Its 1/e
crossing therefore sits up to about ``r`` (1 %) away from ``m/C``, depending
on the phase of the oscillation there: 0.79265 s for 20 kg (``m/C`` =
0.79051 s, +0.27 %) and 0.73554 s for 18.8 kg (``m/C`` = 0.74308 s,
-1.01 %), T-B products 1.0026 and 0.9898. ``decay_time(..., window=pi/w_d)``
locates the crossing on the energy averaged over one ripple period and gives
0.79079 s (+0.035 %) and 0.74322 s (+0.018 %), products 1.0003 and 1.0001.

Under the paper's 1 ms half-sine shock instead of an impulse (20 kg, 20 s,
2 kHz, peak at the end of the shock): energy envelope -3.0e-4 (its 1 ms rise
trims the spectrum above about 1/t0), Hilbert envelope -0.15 %, raw decay
time 0.79265 s (+0.27 %), windowed 0.79130 s (+0.10 %; the ripple phase at
the peak also sets the threshold).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

__all__ = [
    "decay_time",
    "hilbert_envelope",
    "ps_energy_envelope",
    "rms_bandwidth",
    "system_envelope",
    "time_bandwidth_product",
    "wavelet_spectrum",
]


def _fft_length(n: int, pad_factor: int, minimum: int = 1) -> int:
    """Length of the zero-padded FFT: ``pad_factor * n``, made even."""
    pad_factor = int(pad_factor)
    if pad_factor < minimum:
        raise ValueError(f"pad_factor must be an integer >= {minimum}, got {pad_factor}")
    length = pad_factor * n
    return length + (length % 2)


def _safe_sqrt(x):
    """``sqrt(x)`` with a zero (not NaN) gradient where ``x <= 0``."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


@functools.partial(jax.jit, static_argnames=("pad_factor",))
def hilbert_envelope(signal, *, pad_factor: int = 2):
    """Envelope ``|x + i H[x]|`` of a real signal (Sect. 3, the ``<.>`` of Eq. 7).

    The analytic signal is formed by FFT: the record (last axis, ``n``
    samples) is zero-padded to ``pad_factor * n`` samples (made even), its
    negative frequencies are removed and its positive ones doubled, and the
    inverse FFT is cut back to the first ``n`` samples. The FFT treats the
    record as periodic; the padding puts zeros between the end of the record
    and its periodic copy, so that the end does not wrap onto the beginning
    (``pad_factor = 1``: no padding, circular Hilbert transform). The
    transform still sees the jumps at both ends of the record (a signal that
    starts or stops at a nonzero value) and rings near them; see the module
    docstring for the bias this causes in ``rms_bandwidth``.

    Args:
        signal: real array ``(..., n)``, any unit; last axis is time.
        pad_factor: integer >= 1, zero-padding factor.

    Returns:
        The envelope, same shape and unit as ``signal``.
    """
    signal = jnp.asarray(signal)
    n = signal.shape[-1]
    length = _fft_length(n, pad_factor, minimum=1)
    spectrum = jnp.fft.fft(signal, n=length, axis=-1)
    half = length // 2
    weights = jnp.zeros(length).at[0].set(1.0).at[1:half].set(2.0).at[half].set(1.0)
    analytic = jnp.fft.ifft(spectrum * weights, axis=-1)[..., :n]
    return _safe_sqrt(analytic.real**2 + analytic.imag**2)


@functools.partial(jax.jit, static_argnames=("envelope", "form", "pad_factor"))
def rms_bandwidth(signal, fs, *, envelope="hilbert", form="spectral", pad_factor: int = 2):
    """Nonlinear (RMS) bandwidth ``dw**`` of a decaying signal, in rad/s (Eq. 7).

    ``dw** = 2 sqrt( int w^2 E(w)^2 dw / int E(w)^2 dw )`` with the energy
    spectrum ``E(w) = |F[<x>]|^2`` of the envelope ``<x>`` (note that Eq. 7
    squares ``E``, which is already a squared modulus). With this definition an
    envelope ``exp(-a t)`` gives ``2 a`` and a linear oscillator gives ``C/m``.
    The result is invariant to the amplitude of the signal and to a delay
    (``|F|^2`` is shift invariant).

    Discretisation (``dt = 1/fs``, envelope ``x[k]`` on ``k = 0 .. n-1``):

    * ``form="spectral"``: ``X = dt * FFT(x)`` zero-padded to
      ``L = pad_factor * n >= 2n`` bins, ``E = |X|^2``, and the integrals are
      sums over the ``L`` bins with the frequency weight
      ``(2 sin(w dt / 2) / dt)^2`` in place of ``w^2`` (the symbol of the
      forward difference; it tends to ``w^2`` as ``fs`` grows).
    * ``form="time"``: Parseval's twin. ``E(w)`` is the Fourier transform of the
      envelope's autocorrelation ``R(tau) = int x(t) x(t + tau) dt``, so the
      ratio equals ``int R'(tau)^2 dtau / int R(tau)^2 dtau``; ``R`` is the
      (linear, all ``2n - 1`` lags) autocorrelation, evaluated as
      ``IFFT(|FFT x|^2)`` on the ``L`` bins, and ``R'`` its forward
      difference ``(R[j+1] - R[j]) / dt`` over the zero-extended lags.

    Because the frequency weight is the symbol of that forward difference and
    ``L >= 2n`` makes the FFT's circular autocorrelation the linear one, the
    discrete Parseval identity holds exactly: the two forms agree to rounding
    (measured: 1e-15 relative), and ``pad_factor`` beyond 2 does not change the
    result. For a sampled ``exp(-a t)`` on a long record the discrete value is
    ``2 a (1 - 5 (a dt)^2 / 24 + ...)``: second-order convergence to ``2 a``.

    Args:
        signal: real array ``(..., n)``; last axis is time, sampled at ``fs``.
        fs: sampling rate in Hz (1/s).
        envelope: ``"hilbert"`` to take ``hilbert_envelope(signal)`` (the
            paper's ``<z'>``); ``None`` if ``signal`` already is an envelope,
            e.g. ``ps_energy_envelope(E_ps, m_ps)`` (m/s) or
            ``system_envelope(E_sys)``.
        form: ``"spectral"`` or ``"time"`` (see above).
        pad_factor: integer >= 2, zero-padding factor of the FFTs (also passed
            to ``hilbert_envelope``).

    Which envelope to use, and how the record length biases the result: see
    the module docstring (the energy envelope is about 10 times more
    accurate than the Hilbert envelope on the linear oscillator).

    Returns:
        ``dw**`` in rad/s, shape ``signal.shape[:-1]``. NaN for an all-zero
        signal.
    """
    signal = jnp.asarray(signal)
    if envelope == "hilbert":
        env = hilbert_envelope(signal, pad_factor=pad_factor)
    elif envelope is None:
        env = signal
    else:
        raise ValueError(f"envelope must be 'hilbert' or None, got {envelope!r}")
    dt = 1.0 / jnp.asarray(fs, dtype=env.dtype)
    n = env.shape[-1]
    length = _fft_length(n, pad_factor, minimum=2)
    # Eq. 7 is invariant to the amplitude; scaling to a unit peak keeps the
    # fourth powers below from under/overflowing. The scale does not change
    # the ratio, so it is excluded from differentiation.
    scale = jax.lax.stop_gradient(jnp.max(jnp.abs(env), axis=-1, keepdims=True))
    env = env / scale
    spectrum = jnp.fft.rfft(env, n=length, axis=-1) * dt
    energy = spectrum.real**2 + spectrum.imag**2  # E(w) = |F[<x>]|^2
    if form == "spectral":
        k = jnp.arange(length // 2 + 1)
        # Multiplicity of the rfft bins in the full two-sided sum (L even).
        mult = jnp.full(k.shape, 2.0).at[0].set(1.0).at[-1].set(1.0)
        w2 = (2.0 * jnp.sin(jnp.pi * k / length) / dt) ** 2
        e2 = energy**2
        ratio = jnp.sum(mult * w2 * e2, axis=-1) / jnp.sum(mult * e2, axis=-1)
    elif form == "time":
        # Linear autocorrelation R[j] = dt * sum_k x[k] x[k+j] at lags j = 0..n-1
        # (indices 0..n-1) and j = -(n-1)..-1 (indices L-n+1..L-1), zeros between.
        autocorr = jnp.fft.irfft(energy, n=length, axis=-1) / dt
        d_autocorr = (jnp.roll(autocorr, -1, axis=-1) - autocorr) / dt
        ratio = jnp.sum(d_autocorr**2, axis=-1) / jnp.sum(autocorr**2, axis=-1)
    else:
        raise ValueError(f"form must be 'spectral' or 'time', got {form!r}")
    return 2.0 * jnp.sqrt(ratio)


def _moving_average(energy, ts, window):
    """Centred moving average of ``energy`` over ``window`` seconds (1-D).

    Uses the cumulative trapezoidal integral, interpolated at ``t -+ window/2``;
    the window is cut at the ends of the record.
    """
    increments = 0.5 * (energy[1:] + energy[:-1]) * jnp.diff(ts)
    integral = jnp.concatenate([jnp.zeros(1, energy.dtype), jnp.cumsum(increments)])
    lo = jnp.maximum(ts - 0.5 * window, ts[0])
    hi = jnp.minimum(ts + 0.5 * window, ts[-1])
    return (jnp.interp(hi, ts, integral) - jnp.interp(lo, ts, integral)) / (hi - lo)


def _decay_time_1d(energy, ts, window, decay="last"):
    n = energy.shape[-1]
    idx = jnp.arange(n - 1)
    i_peak = jnp.argmax(energy)
    threshold = energy[i_peak] / jnp.e
    curve = energy if window is None else _moving_average(energy, ts, window)
    e0, e1 = curve[:-1], curve[1:]
    down = (e0 >= threshold) & (e1 < threshold) & (idx >= i_peak)
    if decay == "first":
        i_cross = jnp.min(jnp.where(down, idx, n))
        i_cross = jnp.where(i_cross < n, i_cross, -1)
        valid = i_cross >= 0
    else:
        i_cross = jnp.max(jnp.where(down, idx, -1))
        valid = (i_cross >= 0) & (curve[-1] < threshold)
    i0 = jnp.clip(i_cross, 0, n - 2)
    ea, eb = e0[i0], e1[i0]
    drop = jnp.where(valid, ea - eb, 1.0)  # > 0 where valid
    t_cross = ts[i0] + (ea - threshold) / drop * (ts[i0 + 1] - ts[i0])
    return jnp.where(valid, t_cross - ts[i_peak], jnp.nan)


@functools.partial(jax.jit, static_argnames=("decay",))
def decay_time(energy, ts, *, window=None, decay="last"):
    """Decay time ``dtau**``, in s: energy peak to its fall below peak/e (Sect. 3).

    The peak is the largest sample of ``energy`` (for the PS under the shock,
    reached at the end of the shock). The crossing is a downward crossing of
    ``peak / e`` after the peak, interpolated linearly between the two
    samples around it. The paper's "time for the energy to decay to 1/e of
    its initial value" has two readings where the PS takes energy back from
    the granules and rises above ``peak / e`` again (one granule, Config 3,
    100 N: below it by 0.3 s, back to ~50 % later):

    - ``decay="last"`` (default): the last downward crossing, after which the
      energy stays below ``peak / e``. The default because it is the time
      the energy has *decayed* by: a transfer back from the granules that
      lifts the energy again counts, and the reading is continuous in the
      record (a late rise by a hair does not make the first crossing jump).
    - ``decay="first"``: the first downward crossing, the time the energy
      first reaches ``peak / e``; shorter or equal.

    A linear oscillator has an energy ``~ exp(-C t / m)``, hence ``m / C``,
    but only on average: its ``E_PS`` falls in steps (``dE/dt = -C z'^2``)
    and the raw crossing sits up to about the damping ratio (1 %) from
    ``m / C``, depending on the phase of the oscillation (module docstring).
    ``window`` (s, optional) removes that ripple: the crossing is then located
    on the centred moving average of the energy over ``window`` (e.g.
    ``pi / w_d``, the period of the ripple, half the PS period), while the
    peak and the threshold stay those of the raw energy. Default ``None``: no
    smoothing, the paper's definition applied to the samples as given.

    Args:
        energy: array ``(..., n)`` of energies (J, or any unit), last axis time.
        ts: sample times in s, increasing; shape ``(n,)`` or ``energy.shape``.
        window: averaging window in s, or ``None``.
        decay: ``"last"`` or ``"first"`` crossing (above).

    Returns:
        ``dtau**`` in s, shape ``energy.shape[:-1]``. NaN where the energy never
        falls below ``peak / e`` after its peak, or (``"last"`` only) is above
        it again at the end of the record (not decayed within the record).
    """
    if decay not in ("last", "first"):
        raise ValueError(f"decay must be 'last' or 'first', got {decay!r}")
    energy = jnp.asarray(energy)
    ts = jnp.broadcast_to(jnp.asarray(ts, dtype=energy.dtype), energy.shape)
    batch, n = energy.shape[:-1], energy.shape[-1]
    window = None if window is None else jnp.asarray(window, dtype=energy.dtype)
    one = functools.partial(_decay_time_1d, decay=decay)
    flat = jax.vmap(one, in_axes=(0, 0, None))(
        energy.reshape(-1, n), ts.reshape(-1, n), window
    )
    return flat.reshape(batch)


def time_bandwidth_product(bandwidth, decay_time):
    """Time-bandwidth product ``dtau** dw**`` (dimensionless, Sect. 3).

    Args:
        bandwidth: ``dw**`` in rad/s (``rms_bandwidth``, Eq. 7).
        decay_time: ``dtau**`` in s (``decay_time``).

    Returns:
        Their product; 1 for a linear time-invariant resonator.
    """
    return jnp.asarray(bandwidth) * jnp.asarray(decay_time)


@jax.jit
def ps_energy_envelope(E_ps, m_ps):
    """Velocity envelope of the PS from its energy, ``sqrt(2 E_PS / m_PS)``, in m/s.

    ``E_PS = m z'^2 / 2 + K z^2 / 2`` (Eq. 3) equals ``m v^2 / 2`` with ``v``
    the velocity amplitude, so ``sqrt(2 E_PS / m_PS)`` is the envelope of
    ``z'`` without the ripple and end effects of a Hilbert transform. Pass it
    to ``rms_bandwidth(..., envelope=None)`` (Eq. 7, PS variant).

    Args:
        E_ps: PS energy in J, array ``(..., n)``.
        m_ps: PS mass in kg (scalar or broadcastable).

    Returns:
        The envelope in m/s, same shape as ``E_ps``; negative energies (from
        rounding) give 0.
    """
    return _safe_sqrt(2.0 * jnp.asarray(E_ps) / jnp.asarray(m_ps))


@jax.jit
def system_envelope(E_sys, reference=None):
    """System envelope ``sqrt(E_sys / E_ref)``, dimensionless (Eq. 7, system variant).

    ``E_sys = E_PS + E_PID`` (Eq. 3-4). For a linear oscillator the energy
    decays as ``exp(-C t / m)``; its square root decays as ``exp(-C t / 2m)``,
    which is the decay of the velocity envelope, so ``rms_bandwidth`` of this
    envelope gives the same ``C/m`` as the PS variant (whereas the energy
    itself would give ``2 C/m``). The normalisation only makes the envelope
    dimensionless with a unit scale; Eq. 7 does not depend on it.

    Args:
        E_sys: system energy in J, array ``(..., n)``, last axis time.
        reference: energy ``E_ref`` in J to normalise by (e.g. the input energy
            ``E_in``); default: the peak of ``E_sys`` along the last axis.

    Returns:
        The dimensionless envelope, same shape as ``E_sys`` (peak 1 by
        default); negative energies (from rounding) give 0.
    """
    E_sys = jnp.asarray(E_sys)
    if reference is None:
        reference = jnp.max(E_sys, axis=-1, keepdims=True)
    return _safe_sqrt(E_sys / jnp.asarray(reference))


@functools.partial(jax.jit, static_argnames=("pad_factor",))
def wavelet_spectrum(signal, fs, freqs, *, omega0: float = 6.0, pad_factor: int = 2):
    """Normalised modulus of the Morlet continuous wavelet transform (Fig. 4, 6, 8, 11).

    The wavelet is the analytic complex Morlet, defined in the frequency
    domain as ``psi_hat(s w) = 2 exp(-(s w - omega0)^2 / 2)`` for ``w > 0`` and
    0 otherwise, at the scale ``s = omega0 / (2 pi f)`` for each analysis
    frequency ``f``. ``W(f, t) = IFFT[ FFT[x] psi_hat(s w) ]``, computed on the
    record zero-padded to ``pad_factor * n`` samples and cut back to ``n``.
    With this (L1-type) normalisation a sine ``A cos(2 pi f0 t)`` gives
    ``|W(f, t)| = A exp(-omega0^2 (1 - f0/f)^2 / 2)`` away from the ends,
    which peaks at ``f = f0`` exactly (with value ``A``). The returned modulus
    is divided by its maximum over the whole time-frequency plane of each
    signal, so it lies in [0, 1] with maximum 1 (the paper's "normalized
    wavelet transform spectrum").

    Args:
        signal: real array ``(..., n)``, last axis time, sampled at ``fs``.
        fs: sampling rate in Hz.
        freqs: analysis frequencies in Hz, shape ``(n_freqs,)``, positive.
        omega0: Morlet centre frequency (dimensionless), default 6.
        pad_factor: integer >= 1, zero-padding factor of the FFT.

    Returns:
        ``|W| / max |W|``, shape ``(..., n_freqs, n)``, dimensionless.
    """
    signal = jnp.asarray(signal)
    freqs = jnp.asarray(freqs, dtype=signal.dtype)
    n = signal.shape[-1]
    length = _fft_length(n, pad_factor, minimum=1)
    spectrum = jnp.fft.fft(signal, n=length, axis=-1)
    omega = 2.0 * jnp.pi * jnp.fft.fftfreq(length, d=1.0 / fs)  # rad/s
    scales = omega0 / (2.0 * jnp.pi * freqs)  # s
    sw = scales[:, None] * omega[None, :]
    psi_hat = jnp.where(omega[None, :] > 0, 2.0 * jnp.exp(-0.5 * (sw - omega0) ** 2), 0.0)
    coeffs = jnp.fft.ifft(spectrum[..., None, :] * psi_hat, axis=-1)[..., :n]
    modulus = _safe_sqrt(coeffs.real**2 + coeffs.imag**2)
    peak = jnp.max(modulus, axis=(-2, -1), keepdims=True)
    return modulus / peak
