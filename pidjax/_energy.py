"""The energy ledger of Eq. 3-6 and its balance residual.

`E_in(t) + E(0) = E_PS + E_PID + W_PS + W_vis + W_f` holds exactly for the
model, with `E(0) = E_PS(0) + E_PID(0)` the energy at the start (zero for a
scene at rest without pre-compression, the paper's case; the kinetic energy
of granules given initial velocities otherwise). The residual of the computed
terms is the simulator's accuracy measure.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


class Ledger(eqx.Module):
    """Energy time series of a run (Eq. 3-6), each shape (times,) [J].

    Attributes:
        E_in: input work of the shock, `int F z' dt`.
        E_PS: PS energy `m z'^2/2 + K z^2/2`.
        E_PID: granule kinetic + rotational + elastic energy.
        W_PS: energy dissipated by the PS damping, `int C z'^2 dt`
            (from the work-energy theorem of the PS, see `pidjax._dynamics`).
        W_vis: energy dissipated by contact damping.
        W_f: energy dissipated by friction (zero in 1D).
    """

    E_in: Float[Array, " times"]
    E_PS: Float[Array, " times"]
    E_PID: Float[Array, " times"]
    W_PS: Float[Array, " times"]
    W_vis: Float[Array, " times"]
    W_f: Float[Array, " times"]

    @property
    def E_0(self):
        """Energy at the start, `E_PS(0) + E_PID(0)` [J] (0 for a scene at rest)."""
        return self.E_PS[..., 0] + self.E_PID[..., 0]

    def residual(self) -> Float[Array, " times"]:
        """`E_in + E(0) - (E_PS + E_PID + W_PS + W_vis + W_f)` at every sample [J]."""
        stored = self.E_PS + self.E_PID + self.W_PS + self.W_vis + self.W_f
        return self.E_in + self.E_0[..., None] - stored

    @property
    def W_PID(self):
        """`W_vis + W_f` (Eq. 5) [J]."""
        return self.W_vis + self.W_f


def ledger_from_states(model, states) -> Ledger:
    """The ledger of a time series of states (leading axis: time)."""
    E_PS = jax.vmap(model.ps_energy)(states)
    E_PID = jax.vmap(model.pid_energy)(states)
    W_f = states.W_f if hasattr(states, "W_f") else jnp.zeros_like(states.E_in)
    return Ledger(
        E_in=states.E_in,
        E_PS=E_PS,
        E_PID=E_PID,
        W_PS=states.P_ps - E_PS,
        W_vis=states.W_vis,
        W_f=W_f,
    )


def balance_residual(ledger: Ledger) -> Array:
    """Max over time of |balance residual| over the energy budget (Eq. 3-6) [-].

    `max_t |E_in + E(0) - (E_PS + E_PID + W_PS + W_vis + W_f)| / (E_in(t_end)
    + E(0))`: relative to all the energy the run had to account for, the
    input work plus the energy at the start (`Ledger.E_0`); for a scene at
    rest, `E_in(t_end)` as in the paper. Leading axes (a batch of ledgers)
    are kept.
    """
    budget = ledger.E_in[..., -1] + ledger.E_0
    return jnp.max(jnp.abs(ledger.residual()), axis=-1) / budget
