"""The differentiable solve: the one automatic differentiation runs through.

`simulate(..., adjoint=...)` checks its adjoint (`_check_adjoint`) and runs
`_simulate_adjoint`, which calls `_solve_ad`: the `LawsonDopri5` solve with
a diffrax adjoint, the impulse-corrected or the standard formulation, and
the `TangentController`, whose step ends carry the tangents of contact
events (the modes and their costs: `pidjax._adjoints`).
"""

from __future__ import annotations

import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from . import _adjoints
from ._adjoints import CheckpointAdjoint, adjoint_for
from ._dynamics import FlatModel, HalfSineShock, make_model
from ._impulse import ImpulseFlatModel, ImpulseFlatModel2D
from ._run_checks import _INPUT_MESSAGES, _input_flags, _raise_if_failed
from ._scene import Scene1D
from ._solution import _solution
from ._solver import LawsonDopri5
from ._stepping import _make_controller
from ._tangent import TangentController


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
