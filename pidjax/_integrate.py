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
import jax.tree_util as jtu
import numpy as np

from . import _adjoints, _config
from ._adjoints import CheckpointAdjoint, adjoint_for
from ._config import MAX_OUTPUT_BYTES as MAX_OUTPUT_BYTES
from ._config import SOLVERS as SOLVERS
from ._config import UNSET, RunConfig, _require_finite_positive, _scalar
from ._config import _require_count as _require_count
from ._config import _require_fraction as _require_fraction
from ._contact import hertz_constant
from ._controller import ContactAwareController
from ._dynamics import FlatModel, HalfSineShock, make_model
from ._impulse import ImpulseFlatModel, ImpulseFlatModel2D
from ._results import INVALID_INPUT as INVALID_INPUT
from ._results import RESULTS as RESULTS
from ._results import result_name as result_name
from ._scene import OVERLAP_TOL, Scene1D, Scene2D
from ._solution import HERTZ_STRAIN_LIMIT as HERTZ_STRAIN_LIMIT
from ._solution import ContactStrainWarning as ContactStrainWarning
from ._solution import Solution as Solution
from ._solution import SolverStats as SolverStats
from ._solution import _solution as _solution
from ._solution import _warn_if_strained as _warn_if_strained
from ._solver import LawsonDopri5, LawsonDopri8, LawsonDopri85
from ._tangent import TangentController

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


_LAWSON = {"lawson5": LawsonDopri5, "lawson8": LawsonDopri8, "lawson85": LawsonDopri85}


def _make_solver(name: str, batched: bool = False):
    """The solver and term of a solver name; `batched`: for lanes under
    `jax.vmap` (`_lanes.lane_cond` in lawson5 / lawson8)."""
    if name in _LAWSON:  # exact free flight: the term is the interaction only
        cls = _LAWSON[name]
        solver = cls(batched=True) if batched and cls is not LawsonDopri85 else cls()
        return solver, diffrax.ODETerm(lambda t, y, m: m.interaction(t, y))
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
    "adjoint=: the fast solve's derivatives are wrong at contact onsets. "
    "Pass adjoint='forward' (few inputs) or adjoint='reverse' (many inputs), or "
    "use pidjax.measure_grad"
)


@jax.custom_jvp
def _refuse_plain_ad(x):
    """Identity on a pytree of arrays whose derivative is an error.

    The fast solve steps through contact onsets on a grid that does not move
    with the inputs, so automatic differentiation through it runs and returns
    derivatives that can be wrong by orders of magnitude and even in sign; the
    differentiable solves (`adjoint=`) carry the onsets' tangents.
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
    batched=False,
):
    """The compiled solve behind `simulate` and `run_lanes`.

    With `check_inputs=True` (default) invalid inputs (`_input_flags`), which
    may be traced, raise at run time through `eqx.branched_error_if`, naming
    the first bad input; `run_lanes` passes False and marks such a lane
    failed with `INVALID_INPUT` instead. `batched=True`: the solve runs on
    lanes batched by `jax.vmap` (`run_lanes(..., mode="vmap")`); the
    controller's and the solver's conditionals then skip their costly
    branch only where no lane needs it (`pidjax._lanes`), the same steps
    lane by lane.
    """
    model = make_model(scene, HalfSineShock(F0=F0, t0=t0))
    flat, y0 = FlatModel.build(model)
    if check_inputs:
        flags = _input_flags(scene, F0, t0, tol, entry_fraction, dtmin, ts[-1])
        y0 = eqx.branched_error_if(y0, jnp.any(flags), jnp.argmax(flags), _INPUT_MESSAGES)
    solver, term = _make_solver(solver_name, batched)
    extra = _controller_settings(model, solver_name)
    if batched:
        extra["batched"] = True
    controller = _make_controller(model, flat, tol, t0, entry_fraction, dtmin, **extra)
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


def _stop(tree):
    """`lax.stop_gradient` on the array leaves of a pytree, other leaves kept."""
    return jtu.tree_map(lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x, tree)


@eqx.filter_jit
def _solve_ad(
    scene,
    F0,
    t0,
    ts,
    tol,
    entry_fraction,
    dtmin,
    *,
    max_steps,
    adjoint,
    formulation,
    track_events=True,
    kappa_max=1e-4,
    onset_ahead=True,
):
    """`_solve` for differentiation: a chosen adjoint, formulation and controller.

    Controller inputs are passed through `stop_gradient`; with
    `track_events`, step ends carry only the tangents of event times
    (`TangentController`).
    """
    model = make_model(scene, HalfSineShock(F0=F0, t0=t0), tanh_exp=jnp.exp)
    flat, y0 = FlatModel.build(model)
    if formulation == "impulse":
        cls = ImpulseFlatModel if isinstance(scene, Scene1D) else ImpulseFlatModel2D
        args, y0 = cls.build(model)
        fn = lambda t, y, a: a.to_physical(y)  # noqa: E731
    else:
        args = flat
        fn = lambda t, y, a: y  # noqa: E731
    solver = LawsonDopri5()
    term = diffrax.ODETerm(lambda t, y, m: m.interaction(t, y))
    # Exact free flight (LawsonDopri5): after a zero-error step, or where every
    # contact is open, the next step goes straight to the next possible onset
    # (`ContactAwareController`), as in `simulate`.
    controller = _make_controller(
        model, flat, tol, t0, entry_fraction, dtmin, exact_free_flight=True
    )
    if track_events:
        controller = TangentController(
            controller, kappa_max=kappa_max, onset_ahead=onset_ahead
        )
    controller = _stop(controller)
    sol = diffrax.diffeqsolve(
        term,
        solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=None,
        y0=y0,
        args=args,
        saveat=diffrax.SaveAt(
            subs=[diffrax.SubSaveAt(ts=ts, fn=fn)], controller_state=True
        ),
        stepsize_controller=controller,
        max_steps=max_steps,
        throw=False,
        adjoint=adjoint,
    )
    # The run-time input checks of `simulate` (an optimiser may drive a traced
    # clearance negative): an error naming the input, never a silent NaN.
    # Checked on the output, not on y0 as `_solve` does: tying y0 to the check
    # changes XLA's round-off, hence the adaptive grid, hence the pathwise
    # derivative by ~2e-5 (measured on d r_ps / d E), and these solves exist
    # for their derivatives.
    flags = _input_flags(scene, F0, t0, tol, entry_fraction, dtmin, ts[-1])
    ys = eqx.branched_error_if(
        sol.ys[0], jnp.any(flags), jnp.argmax(flags), _INPUT_MESSAGES
    )
    return _solution(sol, ys, flat, model, ts=ts, F0=F0, t0=t0)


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
    adjoint=None,
    n_samples: int | None = None,
    formulation: str | None = None,
    track_events: bool = True,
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
        max_steps: step budget (default 4 000 000); a run that exhausts it
            fails with `diffrax.RESULTS.max_steps_reached` (with
            `adjoint="reverse"` at most 2^17 attempts: see `adjoint`).
        throw: raise `RuntimeError` if the solve failed (when not traced). With
            `throw=False` the result code is in `sol.stats.result` and `sol.ok`.
        allow_float32: permit float32 (not shown accurate; see README).
        differentiable: deprecated spelling of `adjoint` ("forward" or
            "reverse"); it warns and will be removed.
        max_output_bytes: ceiling on the estimated output, `(t_end fs + 1)
            x channels x 8` bytes (channels: the state, the time and the
            ledger per sample) [bytes]; default `MAX_OUTPUT_BYTES`, 2 GiB. A
            larger grid is a ValueError naming fs, t_end and the size.
        adjoint: how automatic differentiation runs through the solve.
            None (default): the fast solve, which refuses to be
            differentiated (`jax.grad`, `jax.jvp` or `jax.jacfwd` through it
            raise a `TypeError` that says what to pass: its derivatives would
            be wrong at contact onsets). "forward" (`jax.jvp` / `jax.jacfwd`,
            `ForwardAdjoint`), "reverse" (`jax.grad` / `jax.vjp`,
            `CheckpointAdjoint()`: one checkpoint per step attempt, and a step
            budget of min(max_steps, 2^17)), or such an instance (e.g.
            `CheckpointAdjoint(checkpoints=...)` for longer runs): the
            differentiable solve, whose derivatives match central differences
            (`pidjax._measure_grad`; the modes and their costs:
            `pidjax._adjoints`). Differentiable solves use solver "lawson5".
        n_samples: if given, `n_samples` samples evenly on [0, t_end]
            instead of `fs`; with an `adjoint`, `t_end` may then be traced
            (one compilation serves every horizon).
        formulation: with an `adjoint` only: "impulse" (default: the
            impulse-corrected velocities, bounded Jacobians at onset) or
            "standard" (the raw velocities, as the fast solve).
        track_events: with an `adjoint` only: step ends carry the tangents
            of contact events (`TangentController`, default); False
            differentiates on a frozen step grid.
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
            without `adjoint=`.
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
    adjoint = _check_adjoint(
        adjoint, differentiable, config.solver, formulation, track_events
    )
    checks = dict(
        F0=F0, t_end=t_end, config=config, f_ps=_ps_frequency(scene),
        moving=_moves_at_start(scene), channels=_output_channels(scene),
    )  # fmt: skip
    if n_samples is None:
        n = _check_run_args(**checks)
    else:
        n = _require_count("n_samples", n_samples, minimum=2)
        t_end_c = _require_finite_positive("t_end", t_end)
        if t_end_c is None and adjoint is None:
            raise ValueError(
                "t_end must be a concrete number for the fast solve (a traced "
                "horizon needs adjoint= and n_samples=)"
            )
        if t_end_c is not None:  # a traced horizon: the run-time checks see the rest
            _check_run_args(**checks, fs=(n - 1) / t_end_c)
    t0, tol, entry_fraction, dtmin = (
        config.t0,
        config.tol,
        config.entry_fraction,
        config.dtmin,
    )
    solver, max_steps = config.solver, config.max_steps
    if adjoint is not None:
        return _simulate_adjoint(
            scene, n=n, throw=throw, adjoint=adjoint, F0=F0, t_end=t_end, t0=t0,
            tol=tol, entry_fraction=entry_fraction, dtmin=dtmin,
            max_steps=max_steps, formulation=formulation, track_events=track_events,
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


def _check_adjoint(adjoint, differentiable, solver, formulation, track_events):
    """The adjoint of a `simulate` call (None: the fast solve), from `adjoint`
    or the deprecated `differentiable`; ValueError naming a bad value."""
    if differentiable is not None:
        warnings.warn(
            "simulate(differentiable=...) is deprecated: pass adjoint=... "
            f"(adjoint={differentiable!r})",
            DeprecationWarning,
            stacklevel=3,
        )
        if adjoint is not None:
            raise ValueError("pass adjoint= or differentiable=, not both")
        adjoint = differentiable
    if isinstance(adjoint, str):
        if adjoint not in _adjoints.MODES:
            raise ValueError(
                f"adjoint must be one of {_adjoints.MODES}, None or a diffrax "
                f"adjoint, got {adjoint!r}"
            )
        adjoint = adjoint_for(adjoint)
    if adjoint is None:
        if formulation is not None or track_events is not True:
            raise ValueError(
                "formulation and track_events apply to differentiable solves: "
                "pass adjoint='forward' or 'reverse'"
            )
        return None
    if not isinstance(adjoint, diffrax.AbstractAdjoint):
        raise ValueError(
            f"adjoint must be 'forward', 'reverse', None or a diffrax adjoint, "
            f"got {adjoint!r}"
        )
    if solver != "lawson5":
        raise ValueError(f"differentiable runs use solver='lawson5', got {solver!r}")
    if formulation not in (None, "impulse", "standard"):
        raise ValueError(
            f"formulation must be 'impulse' or 'standard', got {formulation!r}"
        )
    return adjoint


# What a reverse-mode run that exhausts its default budget is told.
_BUDGET_HINT = (
    " (reverse mode's step budget: %d attempts, one checkpoint each; for longer "
    "runs pass adjoint=pidjax.CheckpointAdjoint(checkpoints=...), which "
    "recomputes between checkpoints)"
)


def _simulate_adjoint(
    scene, *, n, throw, adjoint, F0, t_end, t0, tol, entry_fraction, dtmin,
    max_steps, formulation, track_events,
):  # fmt: skip
    """`simulate` with an adjoint: the differentiable solve (`_solve_ad`)."""
    dtype = jnp.result_type(float)
    ts = jnp.linspace(0.0, jnp.asarray(t_end, dtype), n)
    cap = _adjoints.MAX_CHECKPOINTS
    if isinstance(adjoint, CheckpointAdjoint) and adjoint.checkpoints is None:
        # As many checkpoints as the step budget: with fewer, equinox sorts and
        # gathers the whole checkpoint buffer after the forward pass (its slots
        # may be out of order once steps outnumber them), ~30 ms at 2^17 slots
        # however few steps were taken (measured; 1 granule, 0.05 s: 25.8 ->
        # 6.6 ms, 21x -> 5.5x the values-only solve; 10 s: 5.4x -> 4.1x).
        hints = {} if max_steps <= cap else {"max_steps_reached": _BUDGET_HINT % cap}
        max_steps = min(max_steps, cap)
        adjoint = CheckpointAdjoint(
            checkpoints=max_steps, save_checkpoints=adjoint.save_checkpoints
        )
    else:
        hints = {}
    sol = _solve_ad(
        scene,
        jnp.asarray(F0, dtype),
        jnp.asarray(t0, dtype),
        ts,
        jnp.asarray(tol, dtype),
        jnp.asarray(entry_fraction, dtype),
        jnp.asarray(dtmin, dtype),
        max_steps=max_steps,
        adjoint=adjoint,
        formulation="impulse" if formulation is None else formulation,
        track_events=track_events,
    )
    if throw:
        _raise_if_failed(sol, hints=hints)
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
