"""`simulate`: integrate a scene's response to a shock with diffrax.

Default solver: `LawsonDopri5` (exact free flight, see `pidjax._solver`) with
the `ContactAwareController`. The classic diffrax solvers Dopri5, Tsit5 and
Dopri8 are offered on the full vector field, with the same controller, as
baselines.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._controller import ContactAwareController
from ._dynamics import FlatModel, HalfSineShock, make_model
from ._energy import Ledger, balance_residual, ledger_from_states
from ._scene import Scene1D, Scene2D
from ._solver import LawsonDopri5

SOLVERS = ("lawson5", "dopri5", "tsit5", "dopri8")


class SolverStats(eqx.Module):
    """Solver statistics of a run.

    Attributes:
        steps: accepted steps.
        rejected_steps: rejected step attempts.
        impacts: contact onsets (per contact; a granule hitting a wall is one).
        max_overlap: largest overlap at a step end [m].
        max_impact_speed: largest closing speed at an onset [m/s].
        result: diffrax result code (`diffrax.RESULTS`).
    """

    steps: Array
    rejected_steps: Array
    impacts: Array
    max_overlap: Array
    max_impact_speed: Array
    result: diffrax.RESULTS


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
        """Max over time of |E_in - (E_PS + E_PID + W_PS + W_vis + W_f)| / E_in [-]."""
        return balance_residual(self.ledger)


def result_name(result) -> str:
    """The name of a diffrax result code, e.g. "successful", "max_steps_reached"."""
    names = {int(item._value): name for name, item in diffrax.RESULTS._name_to_item.items()}
    return names.get(int(result._value), f"unknown({int(result._value)})")


def _make_solver(name: str):
    if name == "lawson5":
        return LawsonDopri5(), diffrax.ODETerm(lambda t, y, m: m.interaction(t, y))
    full = diffrax.ODETerm(lambda t, y, m: m.vector_field(t, y))
    classic = {"dopri5": diffrax.Dopri5, "tsit5": diffrax.Tsit5, "dopri8": diffrax.Dopri8}
    return classic[name](), full


@eqx.filter_jit
def _solve(scene, F0, t0, ts, tol, entry_fraction, dtmin, *, solver_name, max_steps):
    model = make_model(scene, HalfSineShock(F0=F0, t0=t0))
    flat, y0 = FlatModel.build(model)
    solver, term = _make_solver(solver_name)
    m_eff, R_eff, E_eff = model.contact_constants()
    controller = ContactAwareController(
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
    states = jax.vmap(flat.unravel)(sol.ys)
    *_, impacts, max_overlap, max_speed = sol.controller_state
    stats = SolverStats(
        steps=sol.stats["num_accepted_steps"],
        rejected_steps=sol.stats["num_rejected_steps"],
        impacts=impacts,
        max_overlap=max_overlap,
        max_impact_speed=max_speed,
        result=sol.result,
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
        scene=scene,
        F0=F0,
        t0=t0,
    )


def _require_finite_positive(name, value):
    try:
        v = float(value)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return  # traced: checked by the caller's own transforms
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be finite and positive, got {value!r}")


def simulate(
    scene: Scene1D | Scene2D,
    *,
    F0,
    t_end: float = 10.0,
    t0=1e-3,
    fs: float = 2000.0,
    tol=1e-9,
    solver: str = "lawson5",
    entry_fraction=0.05,
    dtmin=1e-14,
    max_steps: int = 4_000_000,
    throw: bool = True,
    allow_float32: bool = False,
) -> Solution:
    """Integrate the PS + PID response to the half-sine shock (Eq. 1-2).

    Args:
        scene: from `paper_scene` or `custom_scene`.
        F0: shock amplitude [N] (may be a JAX scalar: vmap and grad over it).
        t_end: horizon [s].
        t0: shock duration [s].
        fs: sampling rate of the returned series [Hz]; samples at 0, 1/fs, ...
        tol: tolerance on the nondimensional local error (positions against the
            largest Hertz overlap, velocities against the post-shock PS
            velocity, energies against the input energy scale) [-].
        solver: "lawson5" (default: exact free flight), or the diffrax
            baselines "dopri5", "tsit5", "dopri8" on the full vector field.
        entry_fraction: first step into a contact, as a fraction of the Hertz
            contact time at the closing speed [-].
        dtmin: smallest step [s]; a run that needs a smaller one fails with
            `diffrax.RESULTS.dt_min_reached`.
        max_steps: step budget; a run that exhausts it fails with
            `diffrax.RESULTS.max_steps_reached`.
        throw: raise `RuntimeError` if the solve failed (when not traced). With
            `throw=False` the result code is in `sol.stats.result` and `sol.ok`.
        allow_float32: permit float32 (not shown accurate; see README).

    Returns:
        A `Solution` sampled at `fs` on [0, t_end].

    Raises:
        ValueError: bad arguments (non-finite or non-positive F0, t0, t_end,
            fs, tol; t_end <= t0; unknown solver; float32 without
            allow_float32; fewer than 2 samples).
        RuntimeError: the solve failed and `throw=True`.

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
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    for name, val in (("F0", F0), ("t0", t0), ("t_end", t_end), ("fs", fs), ("tol", tol)):
        _require_finite_positive(name, val)
    _require_finite_positive("entry_fraction", entry_fraction)
    _require_finite_positive("dtmin", dtmin)
    try:
        t0_c = float(t0)
    except (TypeError, jax.errors.ConcretizationTypeError):
        t0_c = None
    if t0_c is not None and t_end <= t0_c:
        raise ValueError(f"t_end = {t_end} s must exceed the shock duration t0 = {t0} s")
    n = int(round(t_end * fs)) + 1
    if n < 2:
        raise ValueError(f"fs = {fs} Hz gives fewer than 2 samples over t_end = {t_end} s")
    ts = jnp.linspace(0.0, t_end, n)
    dtype = jnp.result_type(float)
    sol = _solve(
        scene,
        jnp.asarray(F0, dtype),
        jnp.asarray(t0, dtype),
        ts,
        jnp.asarray(tol, dtype),
        jnp.asarray(entry_fraction, dtype),
        jnp.asarray(dtmin, dtype),
        solver_name=solver,
        max_steps=max_steps,
    )
    if throw:
        try:
            ok = bool(sol.ok)
        except jax.errors.ConcretizationTypeError:
            ok = True  # traced: the result code travels in sol.stats.result
        if not ok:
            raise RuntimeError(
                f"simulate failed: {result_name(sol.stats.result)} after "
                f"{int(sol.stats.steps)} accepted steps (max_steps={max_steps}); "
                "the Solution would be truncated. Pass throw=False to inspect it."
            )
    return sol
