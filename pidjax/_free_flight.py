"""Exact free flight of the PS + PID, and the flat-state model the solver steps.

In free flight (`L y` of `pidjax._dynamics`) the PS is an unforced damped
linear oscillator and the granules move uniformly: the flow is known in
closed form (`ps_free_flow`, `free_flow_state`). `FlatModel` wraps a
`Model1D` / `Model2D` to act on one flat state vector, with that flow as
`FreeFlow`.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float

from . import _fastmath


def ps_flow_factors(h, m, K, C):
    """`(e^(-beta h), cos(omega_d h), sin(omega_d h))` of the unforced PS over
    durations h [s] (any shape; beta = C / 2m [1/s], omega_d the damped
    frequency [rad/s]): what `ps_free_flow` needs of h. Computing them for all
    of a step's stage durations at once vectorises the exp and sincos."""
    beta = C / (2.0 * m)
    wd = jnp.sqrt(K / m - beta**2)
    s, c = _fastmath.sincos(wd * h)
    return _fastmath.exp(-beta * h), c, s


def ps_free_flow(z, z_dot, h, m, K, C, factors=None):
    """Exact flow of the unforced PS `m z'' + C z' + K z = 0` over time h [s].

    Underdamped (checked when the scene is built). Works for negative h.
    `factors`: `ps_flow_factors(h, m, K, C)` if already computed.
    """
    beta = C / (2.0 * m)
    w0sq = K / m
    wd = jnp.sqrt(w0sq - beta**2)
    e, c, s = ps_flow_factors(h, m, K, C) if factors is None else factors
    z1 = e * (z * c + (z_dot + beta * z) / wd * s)
    v1 = e * (z_dot * c - (w0sq * z + beta * z_dot) / wd * s)
    return z1, v1


def free_flow_state(y, h, m, K, C):
    """Exact free-flight flow of a state (or a tangent vector: it is linear) over h [s].

    The PS follows the unforced oscillator, granules move uniformly, spins and
    ledger channels stay constant.
    """
    z, v = ps_free_flow(y.z, y.z_dot, h, m, K, C)
    return eqx.tree_at(lambda s: (s.z, s.z_dot, s.pos), y, (z, v, y.pos + y.vel * h))


class FreeFlow(eqx.Module):
    """Exact free-flight flow on the flat state vector (see `FlatModel`).

    Linear in y, so it maps tangent vectors too. The granule positions are
    the slice `[pos_start, pos_start + n_pos)` of the flat state, their
    velocities the slice of the same length from `vel_start`. Static slices,
    not an index array: under `jax.vmap` XLA's CPU backend compiles a gather
    by an index array to scalar loads, lane by lane, in every stage and every
    sample of the batched solve.
    """

    m: Float[Array, ""]
    K: Float[Array, ""]
    C: Float[Array, ""]
    pos_start: int = eqx.field(static=True)
    n_pos: int = eqx.field(static=True)
    vel_start: int = eqx.field(static=True)

    def __call__(self, y, h, factors=None):
        """The flat state after free flight over h [s] (`factors`: the PS's
        `ps_flow_factors` of h, if already computed, see `factors`)."""
        z, v = ps_free_flow(y[0], y[1], h, self.m, self.K, self.C, factors)
        p, n, u = self.pos_start, self.n_pos, self.vel_start
        y = y.at[p : p + n].add(h * y[u : u + n])
        return y.at[0].set(z).at[1].set(v)

    def factors(self, hs):
        """`ps_flow_factors` of the durations hs [s] (an array), for `__call__`."""
        return ps_flow_factors(hs, self.m, self.K, self.C)


class FlatModel(eqx.Module):
    """A model acting on one flat state vector instead of the `State` pytree.

    diffrax then handles a single array per step instead of one per field:
    the step loop's per-step overhead, not the physics, dominates the cost of
    this small system, so fewer, larger operations make the solve faster.
    Layout: `jax.flatten_util.ravel_pytree` of the State (z, z_dot first).
    """

    model: eqx.Module  # a `Model1D` or `Model2D` (`pidjax._dynamics`)
    flow: FreeFlow
    unravel: object = eqx.field(static=True)

    @classmethod
    def build(cls, model):
        """The flat model and its flat initial state."""
        y0 = model.initial_state()
        y0_flat, unravel = ravel_pytree(y0)
        # Offsets from the static shapes (ravel_pytree's order is the leaves').
        marks = eqx.tree_at(lambda s: (s.pos, s.vel), jtu.tree_map(lambda _: 0, y0), (1, 2))
        sizes = [int(np.size(leaf)) for leaf in jtu.tree_leaves(y0)]
        starts = np.cumsum([0] + sizes[:-1])
        where = dict(zip(jtu.tree_leaves(marks), zip(starts, sizes)))
        (pos_start, n_pos), (vel_start, _) = where[1], where[2]
        ps = model.scene.ps
        flow = FreeFlow(
            m=ps.m, K=ps.K, C=ps.C,
            pos_start=int(pos_start), n_pos=n_pos, vel_start=int(vel_start),
        )  # fmt: skip
        return cls(model=model, flow=flow, unravel=unravel), y0_flat

    @property
    def scene(self):
        return self.model.scene

    def interaction(self, t, y):
        return ravel_pytree(self.model.interaction(t, self.unravel(y)))[0]

    def vector_field(self, t, y):
        lin = ravel_pytree(self.model.linear_part(self.unravel(y)))[0]
        return lin + self.interaction(t, y)

    def free_flow(self, y, h):
        return self.flow(y, h)

    def contact_gaps(self, y):
        return self.model.contact_gaps(self.unravel(y))

    def gap_acceleration_bound(self, y0, y1, h):
        return self.model.gap_acceleration_bound(self.unravel(y0), self.unravel(y1), h)

    def error_scales(self):
        return ravel_pytree(self.model.error_scales())[0]
