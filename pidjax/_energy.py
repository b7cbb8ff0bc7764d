"""The energy ledger of Eq. 3-6 and its balance residual.

`E_in(t) = E_PS + E_PID + W_PS + W_vis + W_f` holds exactly for the model;
the residual of the computed terms is the simulator's accuracy measure.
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

    def residual(self) -> Float[Array, " times"]:
        """`E_in - (E_PS + E_PID + W_PS + W_vis + W_f)` at every sample [J]."""
        return self.E_in - (self.E_PS + self.E_PID + self.W_PS + self.W_vis + self.W_f)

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
    """Max over time of |balance residual| / E_in at the end (Eq. 3-6) [-]."""
    return jnp.max(jnp.abs(ledger.residual())) / ledger.E_in[-1]
