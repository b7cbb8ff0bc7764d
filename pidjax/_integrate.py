"""`simulate`: integrate a scene's response to a shock with diffrax.

Default solver: `LawsonDopri5` (exact free flight, see `pidjax._solver`) with
the `ContactAwareController`; `LawsonDopri8` ("lawson8") is its 8th-order
sibling, `LawsonDopri85` ("lawson85") the two in one (8(7) in the bulk of
contacts, 5(4) at their edges). The classic diffrax solvers Dopri5, Tsit5
and Dopri8 are offered on the full vector field, with the same controller,
as baselines.
"""

from __future__ import annotations

import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _config
from ._config import MAX_OUTPUT_BYTES as MAX_OUTPUT_BYTES
from ._config import SOLVERS as SOLVERS
from ._config import UNSET, RunConfig, _require_finite_positive, _scalar
from ._config import _require_count as _require_count
from ._config import _require_fraction as _require_fraction
from ._contact import hertz_constant
from ._controller import ContactAwareController
from ._dynamics import FlatModel, HalfSineShock, make_model
from ._energy import Ledger, balance_residual, ledger_from_states
from ._results import INVALID_INPUT as INVALID_INPUT
from ._results import RESULTS as RESULTS
from ._results import result_name
from ._scene import OVERLAP_TOL, Scene1D, Scene2D
from ._solver import LawsonDopri5, LawsonDopri8, LawsonDopri85

# PI coefficients of the step controller where they differ from its defaults
# (pcoeff 0.4, icoeff 0.3). For lawson8 a less damped controller takes 8-22 %
# fewer attempts at an equal or smaller energy residual (means over F0 = 4.9,
# 5.0, 5.1, 5.2 kN; 3 granules 2 s and 1 granule Config 2 10 s; tol 3e-10:
# 13 262 vs 15 620 attempts, residual 3.6e-11 vs 4.9e-11, and 12 812 vs
# 16 445, 6.9e-11 vs 9.5e-11; tol 1e-11: -8 % / -14 %, residual as before;
# tol 1e-8: -13 % / -18 %, residual 1.1-1.6x). The same change made lawson5's
# and dopri8's residuals 2-10x larger for 13-20 % fewer attempts: they keep
# the defaults. (Ad-hoc scans of (0.4, 0.3), (0.2, 0.6), (0.1, 0.9), (0.3,
# 0.6), (0.2, 0.8), (0, 1).)
_PI_COEFFS = {"lawson8": {"pcoeff": 0.2, "icoeff": 0.6}}
_PI_COEFFS["lawson85"] = _PI_COEFFS["lawson8"]

# In 2D scenes the 8th-order solvers also get the controller's rule 4 (land
# on the friction kink at the end of a restitution, `_kink_coeff`) and a
# rejected step shrunk by Dopri8's error law (`reject_order`). On lawson8,
# 3 granules, 2 s, 8 shock amplitudes 4.8-5.2 kN: 13 177 -> 12 277 step
# attempts at the largest residual 5e-11 (interpolated between tolerances),
# rejections 2 250 -> 1 700. lawson5 gains nothing from either (attempts
# within 2-5 % at tol 1e-9 and 1e-10), nor does lawson8 on 1 granule in 1D
# (no friction; `reject_order` alone: the same attempts at tol 1e-9, 9 % more
# at 3e-10, at 1.3-1.4x the residual): they keep the plain controller.
_REJECT_ORDER_2D = {"lawson8": 9.0, "lawson85": 9.0}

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


# Largest strain (overlap / radius) up to which Hertz theory is taken to hold.
# Hertz's law assumes a contact radius a small against the radius: a =
# sqrt(R_eff delta), so a / R = sqrt(delta / R) for a granule on a wall
# (R_eff = R) and 0.71 sqrt(delta / R) for two equal granules. The usual
# bound a / R <= 0.1 (Johnson, Contact Mechanics, ch. 4: the half-space and
# parabolic-profile approximations of Hertz theory) is delta / R <= 1 %.
# Steel yields earlier (first yield at a peak pressure p0 = 2 E_eff a / (pi R)
# of 1.6 Y: for Y = 1 GPa on a wall, a / R = 0.023, delta / R = 5e-4): the
# elastic law is then an idealisation, as in the paper, and above 1 % even
# its geometry no longer holds.
HERTZ_STRAIN_LIMIT = 1e-2


class ContactStrainWarning(UserWarning):
    """A contact went beyond the range of Hertz theory (largest overlap /
    radius above `HERTZ_STRAIN_LIMIT`); the run integrated the law as given."""


def _warn_if_strained(max_strain, stacklevel=3) -> None:
    """One `ContactStrainWarning` if the largest strain of a run (or of any
    lane, an array) exceeds `HERTZ_STRAIN_LIMIT`; nothing under a trace."""
    try:
        worst = float(np.nanmax(np.asarray(max_strain, dtype=float), initial=0.0))
    except (TypeError, jax.errors.ConcretizationTypeError,
            jax.errors.TracerArrayConversionError):  # fmt: skip
        return
    if worst > HERTZ_STRAIN_LIMIT:
        warnings.warn(
            f"the largest contact strain (overlap / radius) was {worst:.3g}, above "
            f"{HERTZ_STRAIN_LIMIT:g}: Hertz theory no longer applies (contact "
            "radius over a tenth of the granule's); the results integrate the "
            "contact law beyond its range",
            ContactStrainWarning,
            stacklevel=stacklevel,
        )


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


class SolverStats(eqx.Module):
    """Solver statistics of a run.

    Attributes:
        steps: accepted steps.
        rejected_steps: rejected step attempts.
        impacts: contact onsets (per contact; a granule hitting a wall is one).
        max_overlap: largest overlap at a step end [m].
        max_impact_speed: largest closing speed at an onset [m/s].
        result: diffrax result code (`diffrax.RESULTS`).
        max_strain: `max_overlap` over the smallest granule radius [-]
            (the largest contact strain, exact for equal radii; Hertz
            theory holds up to `HERTZ_STRAIN_LIMIT`, 1 %).
    """

    steps: Array
    rejected_steps: Array
    impacts: Array
    max_overlap: Array
    max_impact_speed: Array
    result: diffrax.RESULTS
    max_strain: Array


class Solution(eqx.Module):
    """A uniformly sampled run (SI units).

    Attributes:
        ts: sample times, shape (times,) [s].
        z, z_dot: PS displacement [m] and velocity [m/s], shape (times,).
        positions: granule centres, lab frame, shape (times, N) or (times, N, 2) [m].
        velocities: granule velocities, same shape [m/s].
        spins: granule angular velocities, shape (times, N) [rad/s]; None in 1D.
        ledger: the energy ledger (Eq. 3-6).
        stats: solver statistics and result code.
        scene: the scene simulated.
        F0: shock amplitude [N].
        t0: shock duration [s].
    """

    ts: Float[Array, " times"]
    z: Float[Array, " times"]
    z_dot: Float[Array, " times"]
    positions: Array
    velocities: Array
    spins: Array | None
    ledger: Ledger
    stats: SolverStats
    scene: Scene1D | Scene2D
    F0: Array
    t0: Array

    @property
    def ok(self):
        """True if the solve reached t_end successfully."""
        return self.stats.result == diffrax.RESULTS.successful

    @property
    def energy_residual(self):
        """Max over time of |E_in + E(0) - (E_PS + E_PID + W_PS + W_vis + W_f)|
        / (E_in(t_end) + E(0)) [-] (`balance_residual`; E(0) = 0 from rest)."""
        return balance_residual(self.ledger)


_LAWSON = {"lawson5": LawsonDopri5, "lawson8": LawsonDopri8, "lawson85": LawsonDopri85}


def _make_solver(name: str):
    if name in _LAWSON:  # exact free flight: the term is the interaction only
        return _LAWSON[name](), diffrax.ODETerm(lambda t, y, m: m.interaction(t, y))
    full = diffrax.ODETerm(lambda t, y, m: m.vector_field(t, y))
    classic = {"dopri5": diffrax.Dopri5, "tsit5": diffrax.Tsit5, "dopri8": diffrax.Dopri8}
    return classic[name](), full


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


_PLAIN_AD_MESSAGE = (
    "simulate was differentiated (jax.grad / jax.jvp / jax.jacfwd) without "
    "differentiable=: the fast solve's derivatives are wrong at contact onsets. "
    "Pass differentiable='forward' (few inputs) or 'reverse' (many inputs), or "
    "use pidjax.measure_grad"
)


@jax.custom_jvp
def _refuse_plain_ad(x):
    """Identity on a pytree of arrays whose derivative is an error.

    The fast solve steps through contact onsets on a grid that does not move
    with the inputs, so automatic differentiation through it runs and returns
    derivatives that can be wrong by orders of magnitude and even in sign; the
    differentiable solves (`differentiable=`) carry the onsets' tangents.
    Inputs that are not differentiated (symbolic-zero tangents) pass.
    """
    return x


def _refuse_plain_ad_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    perturbed = [
        t for t in jax.tree_util.tree_leaves(dx)
        if not isinstance(t, jax.custom_derivatives.SymbolicZero)
    ]  # fmt: skip
    if perturbed:
        raise TypeError(_PLAIN_AD_MESSAGE)
    return x, dx


_refuse_plain_ad.defjvp(_refuse_plain_ad_jvp, symbolic_zeros=True)


@eqx.filter_jit
def _solve(
    scene,
    F0,
    t0,
    ts,
    tol,
    entry_fraction,
    dtmin,
    *,
    solver_name,
    max_steps,
    check_inputs=True,
):
    """The compiled solve behind `simulate` and `run_lanes`.

    With `check_inputs=True` (default) invalid inputs (`_input_flags`), which
    may be traced, raise at run time through `eqx.branched_error_if`, naming
    the first bad input; `run_lanes` passes False and marks such a lane
    failed with `INVALID_INPUT` instead.
    """
    model = make_model(scene, HalfSineShock(F0=F0, t0=t0))
    flat, y0 = FlatModel.build(model)
    if check_inputs:
        flags = _input_flags(scene, F0, t0, tol, entry_fraction, dtmin, ts[-1])
        y0 = eqx.branched_error_if(y0, jnp.any(flags), jnp.argmax(flags), _INPUT_MESSAGES)
    solver, term = _make_solver(solver_name)
    controller = _make_controller(
        model,
        flat,
        tol,
        t0,
        entry_fraction,
        dtmin,
        **_controller_settings(model, solver_name),
    )
    sol = diffrax.diffeqsolve(
        term,
        solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=None,
        y0=y0,
        args=flat,
        saveat=diffrax.SaveAt(ts=ts, controller_state=True),
        stepsize_controller=controller,
        max_steps=max_steps,
        throw=False,
    )
    return _solution(sol, sol.ys, flat, model, ts=ts, F0=F0, t0=t0)


def _controller_settings(model, solver_name):
    """The `ContactAwareController` fields a solver sets beyond the defaults:
    PI coefficients, exact free flight (Lawson solvers), and in 2D rule 4 and
    the rejection law of the 8th-order ones."""
    extra = dict(_PI_COEFFS.get(solver_name, {}))
    extra["exact_free_flight"] = solver_name in _LAWSON
    if isinstance(model.scene, Scene2D) and solver_name in _REJECT_ORDER_2D:
        extra["reject_order"] = _REJECT_ORDER_2D[solver_name]
        extra["kink_coeff"] = _kink_coeff(model)
    return extra


def _kink_coeff(model):
    """`c = alpha_n sqrt(m_eff / A)` of every candidate contact [m^(1/4) s].

    The normal force of Eq. 2 changes sign where `delta^(5/4) = c |delta'|`
    (the controller's rule 4); zero without friction, where |N| has no kink
    that matters.
    """
    m_eff, R_eff, E_eff = model.contact_constants()
    A = hertz_constant(E_eff, R_eff)
    mat = model.scene.material
    c = mat.alpha_n * jnp.sqrt(m_eff / A)
    return jnp.where(mat.mu > 0, c, 0.0)


def _make_controller(
    model, flat, tol, t0, entry_fraction, dtmin, cls=ContactAwareController, **extra
):
    """The contact-aware step controller of a model (`cls`: it or a subclass,
    `extra` its own fields): contact constants, error scales and the floors
    below which a touch counts as resting (1e-3 of the velocity scale, 1e-6
    of the length scale)."""
    m_eff, R_eff, E_eff = model.contact_constants()
    return cls(
        **extra,
        tol=tol,
        scales=flat.error_scales(),
        t_pulse=t0,
        m_eff=m_eff,
        R_eff=R_eff,
        E_eff=E_eff,
        speed_floor=1e-3 * model.velocity_scale(),
        overlap_floor=1e-6 * model.length_scale(),
        entry_fraction=entry_fraction,
        dtmin=dtmin,
    )


def _solution(sol, ys, flat, model, *, ts, F0, t0):
    """A `Solution` from a diffrax solution, its saved flat states `ys` (one
    row per sample time) and the contact-aware controller's final state."""
    states = jax.vmap(flat.unravel)(ys)
    *_, impacts, max_overlap, max_speed = sol.controller_state
    stats = SolverStats(
        steps=sol.stats["num_accepted_steps"],
        rejected_steps=sol.stats["num_rejected_steps"],
        impacts=impacts,
        max_overlap=max_overlap,
        max_impact_speed=max_speed,
        result=sol.result,
        max_strain=max_overlap / jnp.min(model.scene.radii, initial=jnp.inf),
    )
    return Solution(
        ts=ts,
        z=states.z,
        z_dot=states.z_dot,
        positions=states.pos,
        velocities=states.vel,
        spins=getattr(states, "spin", None),
        ledger=ledger_from_states(model, states),
        stats=stats,
        scene=model.scene,
        F0=F0,
        t0=t0,
    )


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


def simulate(
    scene: Scene1D | Scene2D,
    *,
    F0,
    t_end: float = 10.0,
    t0=UNSET,
    fs: float = UNSET,
    tol=UNSET,
    solver: str = UNSET,
    entry_fraction=UNSET,
    dtmin=UNSET,
    max_steps: int = UNSET,
    throw: bool = True,
    allow_float32: bool = False,
    differentiable: str | None = None,
    max_output_bytes: float = UNSET,
    config: RunConfig | None = None,
) -> Solution:
    """Integrate the PS + PID response to the half-sine shock (Eq. 1-2).

    The run settings (t0, fs, tol, solver, entry_fraction, dtmin, max_steps,
    max_output_bytes) are those of `config`, a `pidjax.RunConfig` (default
    `RunConfig()`), where each keyword given replaces the config's; the
    defaults below are `RunConfig`'s.

    Args:
        scene: from `paper_scene` or `custom_scene`.
        F0: shock amplitude [N], a scalar (may be a JAX scalar: vmap and grad
            over it). Zero (no shock) is allowed for a scene whose granules
            move at t = 0 (a bare collision, a drop test); the error scales
            then come from that motion (`Model*.velocity_scale`).
        t_end: horizon [s].
        t0: shock duration [s], a scalar (default 1e-3).
        fs: sampling rate of the returned series [Hz] (default 2000); samples
            at 0, 1/fs, ...
            It sets only the output grid: the solver takes its own steps
            (landing on the pulse end and on every contact onset), so the
            final ledger and the statistics do not depend on it, and it need
            not resolve the Hertz contact time nor the pulse. The measures of
            `metrics` are computed from the series: fewer than 40 samples per
            PS period (fs < 415 Hz for the paper's PS) give a
            `SamplingWarning` (see `_check_run_args` for the measurements).
        tol: tolerance on the nondimensional local error (positions against the
            largest Hertz overlap, velocities against the post-shock PS
            velocity or the scene's largest initial speed, energies against
            the input energy scale plus the initial kinetic energy) [-]
            (default 1e-9).
        solver: "lawson5" (default: exact free flight, Dormand-Prince 5(4)),
            "lawson8" (exact free flight, Dormand-Prince 8(7): fewer steps in
            long 2D contacts at tight tolerances; a less damped PI
            controller, `_PI_COEFFS`, and in 2D the friction-kink rule and
            `_REJECT_ORDER_2D`), "lawson85" (as lawson8, with the 5(4)
            pair for steps at the edges of contacts: the fastest in 2D at
            tight tolerances), or the diffrax baselines
            "dopri5", "tsit5", "dopri8" on the full vector field.
        entry_fraction: first step into a contact, as a fraction of the Hertz
            contact time at the closing speed [-] (default 0.05).
        dtmin: smallest step [s] (default 1e-14); a run that needs a smaller one fails with
            `diffrax.RESULTS.dt_min_reached`.
        max_steps: step budget (default 4 000 000); a run that exhausts it fails with
            `diffrax.RESULTS.max_steps_reached` (with
            `differentiable="reverse"` at most 2^17 attempts: see
            `pidjax.simulate_ad`'s `checkpoints`).
        throw: raise `RuntimeError` if the solve failed (when not traced). With
            `throw=False` the result code is in `sol.stats.result` and `sol.ok`.
        allow_float32: permit float32 (not shown accurate; see README).
        differentiable: None (the fast solve, which refuses to be
            differentiated: `jax.grad`, `jax.jvp` or `jax.jacfwd` through it
            raise a `TypeError` that says what to pass, since its derivatives
            would be wrong at contact onsets), or "forward" / "reverse": solve
            with `pidjax.simulate_ad` in that AD mode (derivatives checked
            against finite differences; see `pidjax._gradients`).
        max_output_bytes: ceiling on the estimated output, `(t_end fs + 1)
            x channels x 8` bytes (channels: the state, the time and the
            ledger per sample) [bytes]; default `MAX_OUTPUT_BYTES`, 2 GiB. A
            larger grid is a ValueError naming fs, t_end and the size.
        config: a `pidjax.RunConfig` holding these settings (None: the
            defaults); the keywords above override it.

    Returns:
        A `Solution` sampled at `fs` on [0, t_end].

    Raises:
        ValueError: bad arguments, naming argument and value (non-scalar,
            non-finite or non-positive F0, t0, t_end, fs, dtmin; tol or
            entry_fraction outside (0, 1); max_steps not a positive integer;
            t_end <= t0; unknown solver; float32 without allow_float32; fewer
            than 2 samples; an output grid above max_output_bytes).
        TypeError: `scene` is not a scene; or the call is differentiated
            without `differentiable=`.
        RuntimeError: the solve failed and `throw=True`.
        equinox's runtime error (raised when the compiled run starts, also
            inside jit / vmap / grad): traced values that validation could not
            see are invalid (non-finite or non-positive F0, t0 or scene
            constants, nu outside (-1, 0.5), an overdamped PS, a granule
            overlapping a wall or another at t = 0, e.g. a clearance driven
            negative); the message names the first bad input.

    Warns:
        SamplingWarning: fs below 40 samples per PS period: the series are too
            coarse for the measures (the run itself is unaffected).
        ContactStrainWarning: a contact's overlap exceeded 1 % of the radius
            (`HERTZ_STRAIN_LIMIT`), beyond the range of Hertz theory.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> sol = pidjax.simulate(pidjax.paper_scene(1), F0=100.0, t_end=0.5)
        >>> bool(sol.ok), int(sol.stats.impacts)
        (True, 0)
    """
    if not jax.config.read("jax_enable_x64") and not allow_float32:
        raise ValueError(
            "pidjax needs float64 (overlaps of micrometres on positions of "
            "centimetres): call jax.config.update('jax_enable_x64', True) before "
            "creating arrays, or pass allow_float32=True to accept the error"
        )
    if not isinstance(scene, Scene1D | Scene2D):
        raise TypeError(f"scene must be a Scene1D or Scene2D, got {type(scene).__name__}")
    config = _config.resolve(
        config, t0=t0, fs=fs, tol=tol, solver=solver, entry_fraction=entry_fraction,
        dtmin=dtmin, max_steps=max_steps, max_output_bytes=max_output_bytes,
    )  # fmt: skip
    n = _check_run_args(
        F0=F0, t_end=t_end, config=config, f_ps=_ps_frequency(scene),
        moving=_moves_at_start(scene), channels=_output_channels(scene),
    )  # fmt: skip
    t0, tol, entry_fraction, dtmin = (
        config.t0,
        config.tol,
        config.entry_fraction,
        config.dtmin,
    )
    solver, max_steps = config.solver, config.max_steps
    if differentiable is not None:
        from ._gradients import _simulate_differentiable

        return _simulate_differentiable(
            scene, n=n, throw=throw, solver=solver, F0=F0, t_end=t_end, t0=t0,
            tol=tol, mode=differentiable, entry_fraction=entry_fraction,
            dtmin=dtmin, max_steps=max_steps,
        )  # fmt: skip
    ts = jnp.linspace(0.0, float(t_end), n)
    dtype = jnp.result_type(float)
    inputs = [jnp.asarray(x, dtype) for x in (F0, t0, tol, entry_fraction, dtmin)]
    arrays, static = eqx.partition(scene, eqx.is_inexact_array)
    arrays, inputs = _refuse_plain_ad((arrays, inputs))
    F0_, t0_, tol_, entry_, dtmin_ = inputs
    sol = _solve(
        eqx.combine(arrays, static),
        F0_,
        t0_,
        ts,
        tol_,
        entry_,
        dtmin_,
        solver_name=solver,
        max_steps=max_steps,
    )
    if throw:
        _raise_if_failed(sol, f" (max_steps={max_steps}); the Solution would be truncated")
    _warn_if_strained(sol.stats.max_strain)
    return sol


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
