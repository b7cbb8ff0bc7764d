"""`Solution`: what a run returns, built from diffrax's solution.

The sampled series, the energy ledger, the solver statistics (from the
contact-aware controller's final `ControllerState`) and the contact-strain
check of a run; shared by the fast and the differentiable solves
(`pidjax._integrate`) and the batched lanes.
"""

from __future__ import annotations

import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._energy import Ledger, balance_residual, ledger_from_states
from ._scene import Scene1D, Scene2D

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


def _solution(sol, ys, flat, model, *, ts, F0, t0):
    """A `Solution` from a diffrax solution, its saved flat states `ys` (one
    row per sample time) and the contact-aware controller's final state."""
    states = jax.vmap(flat.unravel)(ys)
    cs = sol.controller_state  # a `ControllerState`
    impacts, max_overlap, max_speed = cs.impacts, cs.max_overlap, cs.max_speed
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
