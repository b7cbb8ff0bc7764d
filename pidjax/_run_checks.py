"""The checks of a run: its arguments, its inputs and its outcome.

`_check_run_args` checks the arguments of `simulate`, `run_lanes` and
`sweep` before anything is compiled (ValueError naming the argument);
`_input_flags` checks the inputs again inside the compiled run, where they
may be traced; `_raise_if_failed` turns a failed concrete run into a
RuntimeError.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from . import _config
from ._config import RunConfig, _require_finite_positive, _scalar
from ._dynamics import HalfSineShock, make_model
from ._results import result_name
from ._scene import OVERLAP_TOL, Scene1D, Scene2D
from ._solution import Solution

# Fewest samples per PS period for which the measures of `metrics` (computed
# from the sampled series) stay close to those of a fine grid; see
# `_check_run_args`.
SAMPLES_PER_PS_PERIOD = 40


def _output_channels(scene) -> int:
    """Float64 series a run keeps per sample: the flat state (z, z', positions,
    velocities, spins, the ledger integrals), the sample time and the six
    ledger channels of the `Solution`."""
    N = int(scene.radii.shape[-1])
    state = 2 + 2 * N + 3 if isinstance(scene, Scene1D) else 2 + 5 * N + 4
    return state + 1 + 6


class SamplingWarning(UserWarning):
    """The output grid (fs) is too coarse for the measures; the run is unaffected."""


def _ps_frequency(scene):
    """Largest undamped PS frequency `sqrt(K / m_ps) / (2 pi)` of a scene or of
    stacked scenes [Hz]; None if traced."""
    try:
        K = np.asarray(scene.ps.K, dtype=float)
        m = np.asarray(scene.ps.m, dtype=float)
    except (TypeError, jax.errors.TracerArrayConversionError,
            jax.errors.ConcretizationTypeError):  # fmt: skip
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.sqrt(K / m) / (2.0 * np.pi)
    return float(np.max(f)) if f.size and np.all(np.isfinite(f)) else None


def _has_initial_motion(scene):
    """True where a granule moves or spins at t = 0 (JAX boolean; may be traced)."""
    moving = jnp.any(scene.velocities != 0)
    if isinstance(scene, Scene2D):
        moving = moving | jnp.any(scene.spins != 0)
    return moving


def _moves_at_start(scene):
    """`_has_initial_motion` as a Python bool, or None if the scene is traced."""
    try:
        return bool(_has_initial_motion(scene))
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerBoolConversionError):
        return None


# What `_input_flags` checks, one message per flag (the first flag raised
# names the error).
_INPUT_MESSAGES = (
    "F0 (traced) must be finite and positive",
    *_config.TRACED_MESSAGES,  # t0, tol, entry_fraction, dtmin (`RunConfig`)
    "radii and masses (traced) must be finite and positive",
    "container (traced: d0, dv or the size) must be finite and positive",
    "M (traced): the PS mass M - sum(masses) must be finite and positive",
    "K (traced) must be finite and positive",
    "C (traced) must be finite, non-negative and leave the PS underdamped (C^2 < 4 K m_ps)",
    "E (traced) must be finite and positive",
    "nu (traced) must be finite and in (-1, 0.5)",
    "alpha_n, mu, k_s (traced) must be finite and non-negative",
    "positions, velocities, spins (traced) must be finite",
    "positions, d0, dv (traced layout): a granule overlaps a wall or another "
    "granule at t = 0, or lies outside the container",
    "t0 (traced): t_end must exceed the shock duration t0",
)


def _input_flags(scene, F0, t0, tol, entry_fraction, dtmin, t_end=None):
    """One boolean per entry of `_INPUT_MESSAGES`: True where that input is invalid.

    The checks `custom_scene`, `RunConfig` and `simulate` make on concrete
    values (the run settings' through `RunConfig`'s own rules), made
    again on values that may be traced (inside jit / vmap / grad, e.g. a
    clearance an optimiser drives negative): finite, positive where
    physical, nu in (-1, 0.5), an underdamped PS, and the initial layout
    (every initial overlap, walls and pairs, at most `OVERLAP_TOL` times the
    largest radius), and `t0 < t_end` (with `t_end`, the horizon [s]). F0
    may be zero where the scene moves at t = 0 (`_has_initial_motion`).
    Written as `~(x > 0)` so that NaN is flagged.
    """

    def finite(*xs):
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in xs]))

    def positive(*xs):
        return finite(*xs) & jnp.all(jnp.stack([jnp.all(x > 0) for x in xs]))

    def non_negative(*xs):
        return finite(*xs) & jnp.all(jnp.stack([jnp.all(x >= 0) for x in xs]))

    ps, mat = scene.ps, scene.material
    box = scene.length if isinstance(scene, Scene1D) else scene.size
    layout = [scene.positions, scene.velocities]
    if isinstance(scene, Scene2D):
        layout.append(scene.spins)
    model = make_model(scene, HalfSineShock(F0=F0, t0=t0))
    overlap = jnp.max(model.overlaps(model.initial_state()), initial=-jnp.inf)
    R_max = jnp.max(scene.radii, initial=1.0)
    F0_ok = positive(F0) | (finite(F0) & (F0 == 0) & _has_initial_motion(scene))
    settings = _config.traced_flags(
        t0=t0, tol=tol, entry_fraction=entry_fraction, dtmin=dtmin
    )  # the checks of `RunConfig`, on values that may be traced
    ok = [
        F0_ok,
        *[~bad for bad in settings],
        positive(scene.radii, scene.masses),
        positive(box),
        positive(ps.m),
        positive(ps.K),
        non_negative(ps.C) & (ps.C**2 < 4.0 * ps.K * ps.m),
        positive(mat.E),
        finite(mat.nu) & (mat.nu > -1.0) & (mat.nu < 0.5),
        non_negative(mat.alpha_n, mat.mu, mat.k_s),
        finite(*layout),
        ~(overlap > OVERLAP_TOL * R_max),
        True if t_end is None else t0 < t_end,
    ]
    return ~jnp.stack([jnp.asarray(x, bool) for x in ok])


def _check_run_args(
    *,
    F0,
    t_end,
    config: RunConfig | None = None,
    lanes=None,
    f_ps=None,
    moving=False,
    channels=None,
    copies=1,
    **settings,
) -> int:
    """The argument checks shared by `simulate`, `run_lanes` and `sweep`.

    The run settings are those of `config` (default `RunConfig()`) with
    `settings` (t0, fs, tol, solver, ..., as keywords) in place of its own;
    `RunConfig` checks each (t0 > 0 [s], fs > 0 [Hz], tol and
    entry_fraction in (0, 1), dtmin > 0 [s], max_steps an integer > 0,
    solver one of `SOLVERS`). Each bad value is a ValueError naming the
    argument and the value: besides, F0 a finite positive scalar [N] (with
    `lanes`: `F0s`, a 1-D array of that many; `F0=None` skips it; zero
    allowed where `moving`, the scene moving at t = 0, is True or None, i.e.
    unknown), t_end > t0 [s] with at least 2 samples. Values that are traced
    (JAX tracers) are left to the run-time checks of `_solve`, except t_end and
    fs, which set the sample grid and must be concrete.

    Sampling (`f_ps`: the PS frequency `sqrt(K / m_ps) / 2 pi` [Hz], 10.4 Hz
    for the paper's scenes). fs sets only the output grid. The solver chooses
    its own steps (dense output) and lands on the end of the pulse and on
    every contact onset, so the integration, the ledger at each sample and
    the statistics do not depend on fs, and fs need not resolve the Hertz
    contact time (~0.1 ms, which the default 2 kHz never does) nor the pulse
    (with `fs t0 < 1` the series take no sample inside it, but E_in after it
    is exact). What fs does limit is the measures of `metrics`, which are
    computed from the sampled series. Measured at 5 kN over 10 s against an
    8 kHz (4 kHz for 1 granule) grid: bandwidths and decay times move by at
    most 5.3e-4 (1 granule) and 2.8e-3 (3-granule stack, decay times) with
    >= 38 samples per PS period (400-500 Hz), about the chaos spread of the
    measures (~2e-3); below, the decay times drift roughly as 1/fs: 1.1e-2 at
    200 Hz, 2.3e-2 at 100 Hz (3 granules), 2.7e-2 at 50 Hz (1 granule); the
    default 2 kHz: <= 6.6e-4. So fewer than `SAMPLES_PER_PS_PERIOD` (40)
    samples per PS period (fs < 415 Hz for the paper's PS) give a
    `SamplingWarning`, not an error: the run itself is right, and a coarse
    grid is legitimate when only the ledger or the statistics are wanted.

    Output size (`channels`: float64 series per sample, `_output_channels`;
    `copies`: runs whose series are in memory at once): `(t_end fs + 1)
    channels 8 copies` bytes above `max_output_bytes` is a ValueError naming
    fs, t_end and the size, before anything is compiled.

    Returns:
        The number of samples, `round(t_end fs) + 1`.
    """
    config = _config.resolve(config, **settings)
    t0, fs, max_output_bytes = config.t0, config.fs, config.max_output_bytes
    if F0 is not None and lanes is None:
        if moving is not False and _scalar("F0", F0) == 0.0:
            pass  # no shock: the scene's own motion drives it (a bare collision)
        elif moving is False and _scalar("F0", F0) == 0.0:
            raise ValueError(
                f"F0 must be finite and positive, got {F0!r} (F0 = 0 needs a scene "
                "that moves at t = 0: custom_scene(..., velocities=...))"
            )
        else:
            _require_finite_positive("F0", F0)
    elif F0 is not None:
        try:
            f = np.asarray(F0, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"F0s must be an array of forces [N], got {F0!r}") from exc
        if f.shape != (lanes,) or not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise ValueError(
                f"F0s must be a 1-D array of {lanes} finite positive forces [N] "
                f"(one per lane), got shape {f.shape}: {F0!r}"
            )
    t0_c = _scalar("t0", t0)  # checked by RunConfig; None if traced
    t_end_c = _require_finite_positive("t_end", t_end)
    fs_c = float(fs)
    if t_end_c is None:
        raise ValueError("t_end must be a concrete number (it sets the sample grid)")
    if t0_c is not None and t_end_c <= t0_c:
        raise ValueError(f"t_end = {t_end} s must exceed the shock duration t0 = {t0} s")
    samples = t_end_c * fs_c  # checked in floating point first: it may overflow an int
    if channels is not None:
        limit = float(max_output_bytes)  # checked by RunConfig
        size = (samples + 1) * channels * 8.0 * copies
        if not size <= limit:
            held = f" x {copies} lanes held at once" if copies > 1 else ""
            raise ValueError(
                f"fs = {fs_c:g} Hz over t_end = {t_end_c:g} s gives {samples + 1:.4g} "
                f"samples x {channels} channels x 8 bytes{held} = {size / 1e9:.4g} GB of "
                f"output, above max_output_bytes = {limit / 1e9:.4g} GB: lower fs or "
                "t_end, or raise max_output_bytes (pidjax run/sweep --max-output-bytes)"
            )
    n = int(round(samples)) + 1
    if n < 2:
        raise ValueError(f"fs = {fs} Hz gives fewer than 2 samples over t_end = {t_end} s")
    if f_ps is not None and fs_c < SAMPLES_PER_PS_PERIOD * f_ps:
        warnings.warn(
            f"fs = {fs} Hz gives {fs_c / f_ps:.3g} samples per period of the PS "
            f"({f_ps:.4g} Hz), fewer than {SAMPLES_PER_PS_PERIOD}: the measures of "
            "pidjax.metrics, computed from the sampled series, lose accuracy "
            f"(use fs >= {SAMPLES_PER_PS_PERIOD * f_ps:.4g} Hz). The integration, the "
            "ledger and the statistics are unaffected (the solver steps on its own).",
            SamplingWarning,
            stacklevel=3,
        )
    return n


def _raise_if_failed(sol: Solution, detail: str = "", hints=None) -> None:
    """RuntimeError if a concrete run did not reach t_end; nothing under a
    trace (the result code then travels in `sol.stats.result`). `hints`:
    result name -> text added to the message for that failure."""
    try:
        ok = bool(sol.ok)
    except jax.errors.ConcretizationTypeError:
        return
    if not ok:
        name = result_name(sol.stats.result)
        detail += (hints or {}).get(name, "")
        raise RuntimeError(
            f"simulate failed: {name} after "
            f"{int(sol.stats.steps)} accepted steps{detail}. Pass throw=False to "
            "inspect it."
        )
