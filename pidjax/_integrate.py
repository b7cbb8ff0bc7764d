"""`simulate`: integrate a scene's response to a shock with diffrax.

Default solver: `LawsonDopri5` (exact free flight, see `pidjax._solver`) with
the `ContactAwareController`; `LawsonDopri8` ("lawson8") is its 8th-order
sibling, `LawsonDopri85` ("lawson85") the two in one (8(7) in the bulk of
contacts, 5(4) at their edges). The classic diffrax solvers Dopri5, Tsit5
and Dopri8 are offered on the full vector field, with the same controller,
as baselines.

The solver and controller set-up is in `pidjax._stepping`, the checks of a
run in `pidjax._run_checks`, the differentiable solve (`adjoint=`) in
`pidjax._differentiable`; their names stay importable from here.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from . import _config
from ._config import MAX_OUTPUT_BYTES as MAX_OUTPUT_BYTES
from ._config import SOLVERS as SOLVERS
from ._config import UNSET, RunConfig, _require_finite_positive
from ._config import _require_count as _require_count
from ._config import _require_fraction as _require_fraction
from ._differentiable import _BUDGET_HINT as _BUDGET_HINT
from ._differentiable import _check_adjoint as _check_adjoint
from ._differentiable import _simulate_adjoint as _simulate_adjoint
from ._differentiable import _solve_ad as _solve_ad
from ._differentiable import _stop as _stop
from ._dynamics import FlatModel, HalfSineShock, make_model
from ._results import INVALID_INPUT as INVALID_INPUT
from ._results import RESULTS as RESULTS
from ._results import result_name as result_name
from ._run_checks import _INPUT_MESSAGES as _INPUT_MESSAGES
from ._run_checks import SAMPLES_PER_PS_PERIOD as SAMPLES_PER_PS_PERIOD
from ._run_checks import SamplingWarning as SamplingWarning
from ._run_checks import _check_run_args as _check_run_args
from ._run_checks import _has_initial_motion as _has_initial_motion
from ._run_checks import _input_flags as _input_flags
from ._run_checks import _moves_at_start as _moves_at_start
from ._run_checks import _output_channels as _output_channels
from ._run_checks import _ps_frequency as _ps_frequency
from ._run_checks import _raise_if_failed as _raise_if_failed
from ._scene import Scene1D, Scene2D
from ._solution import HERTZ_STRAIN_LIMIT as HERTZ_STRAIN_LIMIT
from ._solution import ContactStrainWarning as ContactStrainWarning
from ._solution import Solution as Solution
from ._solution import SolverStats as SolverStats
from ._solution import _solution as _solution
from ._solution import _warn_if_strained as _warn_if_strained
from ._stepping import _LAWSON as _LAWSON
from ._stepping import _PI_COEFFS as _PI_COEFFS
from ._stepping import _REJECT_ORDER_2D as _REJECT_ORDER_2D
from ._stepping import _controller_settings as _controller_settings
from ._stepping import _kink_coeff as _kink_coeff
from ._stepping import _make_controller as _make_controller
from ._stepping import _make_solver as _make_solver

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
