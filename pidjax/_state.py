"""The records of the forward model: its states and its contact quantities.

`State1D` / `State2D` are the ODE states (pytrees of SI arrays);
`Contacts1D` / `Contacts2D` are what `Model1D.contacts` / `Model2D.contacts`
return for a state: every candidate contact's overlap, rate and constants,
read by name by the vector field, the energy, the step control and the
impulse-corrected model of the gradient solves.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
from jaxtyping import Array, Float


class Contacts1D(NamedTuple):
    """Every candidate contact of a 1D state (`Model1D.contacts`).

    Order: N left-wall contacts, N right-wall contacts, then the granule
    pairs i < j. Shapes (C,).

    Attributes:
        delta: overlap [m] (negative: gap).
        delta_dot: overlap rate [m/s] (positive while compressing).
        A: Hertz constant [N/m^(3/2)] (`hertz_constant`).
        m_eff: effective mass [kg].
        R_eff: effective radius [m].
        n: pair normal, +1 when j is right of i (walls: unused) [-].
    """

    delta: Array
    delta_dot: Array
    A: Array
    m_eff: Array
    R_eff: Array
    n: Array


class Contacts2D(NamedTuple):
    """Every candidate contact of a 2D state (`Model2D.contacts`).

    Order: 4 walls x N granules (left, right, floor, ceiling; wall-major),
    then the pairs i < j. Shapes (C,) or (C, 2).

    Attributes:
        delta, delta_dot: overlap [m] and its rate [m/s], as `Contacts1D`.
        slip: tangential velocity of the granule's contact point relative
            to the other body's [m/s] (Eq. 2).
        normal: unit normal from the (first) granule to the other body (C, 2).
        tangent: `perp(normal) = (-n_y, n_x)` (C, 2).
        A, m_eff, R_eff: as `Contacts1D`.
    """

    delta: Array
    delta_dot: Array
    slip: Array
    normal: Array
    tangent: Array
    A: Array
    m_eff: Array
    R_eff: Array


class State1D(eqx.Module):
    """State of a 1D PS + PID (SI units).

    Attributes:
        z, z_dot: PS displacement [m] and velocity [m/s].
        pos, vel: granule centres (lab frame) [m] and velocities [m/s], shape (N,).
        E_in: input work of the shock [J].
        P_ps: work done on the PS by the shock and the PID [J].
        W_vis: energy dissipated by contact damping [J].
    """

    z: Float[Array, ""]
    z_dot: Float[Array, ""]
    pos: Float[Array, " granules"]
    vel: Float[Array, " granules"]
    E_in: Float[Array, ""]
    P_ps: Float[Array, ""]
    W_vis: Float[Array, ""]


class State2D(eqx.Module):
    """State of a 2D PS + PID (SI units).

    Attributes:
        z, z_dot: PS displacement [m] and velocity [m/s].
        pos, vel: granule centres (lab frame) [m], velocities [m/s], shape (N, 2).
        spin: granule angular velocities [rad/s], shape (N,).
        E_in, P_ps, W_vis: as `State1D` [J].
        W_f: energy dissipated by friction [J].
    """

    z: Float[Array, ""]
    z_dot: Float[Array, ""]
    pos: Float[Array, "granules 2"]
    vel: Float[Array, "granules 2"]
    spin: Float[Array, " granules"]
    E_in: Float[Array, ""]
    P_ps: Float[Array, ""]
    W_vis: Float[Array, ""]
    W_f: Float[Array, ""]
