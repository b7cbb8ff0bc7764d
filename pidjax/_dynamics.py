"""Equations of motion (Eq. 1) of the PS + PID, split into free flight and contact.

The state is a pure pytree: the PS displacement and velocity, the granules'
lab-frame positions and velocities (and spins in 2D), and the energy-ledger
channels. A 1D scene's state has no y, no spin and no friction channel.

The vector field is split as `f(t, y) = L y + g(t, y)`:

- `L y`, *free flight*: the PS as an unforced damped linear oscillator and
  granules in uniform motion. Its flow is known exactly
  (`pidjax._free_flight`); the Lawson solver integrates only `g` in the frame
  that moves with it, so nothing needs integrating between impacts.
- `g(t, y)`, *interaction*: the shock F(t), the contact forces (Eq. 2) and
  their reaction F_d on the container, and the ledger rates.

Ledger channels (Eq. 3-6), integrated with the motion so the balance is exact
to solver accuracy:

- `E_in`: `dE_in/dt = F z'` (input work of the shock).
- `P_ps`: `dP_ps/dt = (F + F_d) z'`, the work done on the PS by the shock and
  the PID. By the PS's work-energy theorem `W_PS = P_ps - E_PS`
  (= int C z'^2 dt); integrating P_ps rather than `C z'^2` keeps this channel
  constant in free flight, where the Lawson solver takes long steps.
- `W_vis`: viscous (Eq. 2 damping) dissipation.
- `W_f`: friction dissipation (2D only).

Walls (docs/paper_reading.md#wall-contact): by default a granule-wall
contact is a contact with an identical granule (R_eff = R/2, m_eff = m/2,
same E_eff); the scene's
`material.wall = "rigid"` reads it as a rigid flat wall instead (R_eff = R,
m_eff = m, E_eff = E / (1 - nu^2); `_contact.WALL_CONTACTS`). The side walls
move with z, floor and ceiling are fixed in y but move with z in x.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _fastmath
from ._contact import (
    effective_modulus,
    friction_magnitude,
    hertz_constant,
    hertz_max_overlap,
    normal_force,
    wall_constants,
)
from ._free_flight import FlatModel as FlatModel
from ._free_flight import FreeFlow as FreeFlow
from ._free_flight import free_flow_state as free_flow_state
from ._free_flight import ps_flow_factors as ps_flow_factors
from ._free_flight import ps_free_flow as ps_free_flow
from ._scene import Scene1D, Scene2D
from ._state import Contacts1D as Contacts1D
from ._state import Contacts2D as Contacts2D
from ._state import State1D as State1D
from ._state import State2D as State2D


class HalfSineShock(eqx.Module):
    """The shock `F(t) = F0 sin(pi/t0 min(t, t0))` for t <= t0, zero after [N].

    Attributes:
        F0: amplitude [N].
        t0: duration [s].
    """

    F0: Float[Array, ""]
    t0: Float[Array, ""]

    def __call__(self, t):
        """Force at time t [s] -> [N]."""
        # The phase is clipped at pi so that its sine stays in range after the pulse.
        phase = jnp.pi / self.t0 * jnp.minimum(t, self.t0)
        return jnp.where(t < self.t0, self.F0 * _fastmath.sincos(phase)[0], 0.0)


def _pairs(n: int):
    i, j = np.triu_indices(n, 1)
    return jnp.asarray(i, dtype=int), jnp.asarray(j, dtype=int)


def _pair_incidence(n: int) -> np.ndarray:
    """(pairs, granules) matrix: +1 at the pair's first granule, -1 at its second.

    Summing pair forces onto granules as a small matrix product instead of
    scatter-adds: on CPU the scatters cost more than the rest of the vector
    field together.
    """
    i, j = np.triu_indices(n, 1)
    B = np.zeros((i.size, n))
    B[np.arange(i.size), i] = 1.0
    B[np.arange(i.size), j] = -1.0
    return B


def wall_reaction(per_contact, n_granules):
    """The x-reaction of the granules on the walls, minus the x-sum of the
    wall contacts' vectors in `per_contact` ((C, 2), as `assemble_contacts`):
    what the PS receives [N for forces, N s for impulses]."""
    walls = per_contact[: 4 * n_granules].reshape(4, n_granules, 2)
    return -jnp.sum(walls[..., 0])


def assemble_contacts(per_contact, tangential, radii):
    """Sum per-contact quantities of a 2D scene onto its granules and the PS.

    Args:
        per_contact: (C, 2) vectors on the first body of each candidate
            contact (wall-major walls, then pairs i < j, as
            `Model2D.contacts`), e.g. forces [N] or impulses [N s].
        tangential: (C,) tangential magnitudes (friction [N] or its impulse
            [N s]), acting at the rim.
        radii: (N,) granule radii [m].

    Returns:
        (N, 2) sums on the granules (a pair's second body takes minus its
        vector), the x-reaction of the granules on the walls (minus the walls'
        x-sum: what the PS receives), and the torques `-R sum tangential` (N,)
        (a pair's friction turns both granules the same way).
    """
    N = radii.shape[0]
    n_w = 4 * N
    walls = per_contact[:n_w].reshape(4, N, 2)
    B = _pair_incidence(N)
    total = jnp.sum(walls, axis=0) + B.T @ per_contact[n_w:]
    reaction = wall_reaction(per_contact, N)
    t_walls = jnp.sum(tangential[:n_w].reshape(4, N), axis=0)
    torque = -radii * (t_walls + jnp.abs(B).T @ tangential[n_w:])
    return total, reaction, torque


class _ModelBase(eqx.Module):
    """What both dimensions share: the PS, the shock, scales and energies."""

    scene: eqx.AbstractVar[Scene1D | Scene2D]
    shock: eqx.AbstractVar[HalfSineShock]

    @property
    def total_mass(self):
        return self.scene.ps.m + jnp.sum(self.scene.masses)

    def shock_velocity(self):
        """PS velocity after the shock with the granules co-moving [m/s]."""
        return 2.0 * jnp.abs(self.shock.F0) * self.shock.t0 / (jnp.pi * self.total_mass)

    def initial_speed(self):
        """Largest granule speed at t = 0, spin times radius included [m/s]
        (0 for a scene at rest)."""
        s = self.scene
        speeds = [jnp.abs(s.velocities).reshape(-1)]
        if hasattr(s, "spins"):
            speeds.append(jnp.abs(s.spins * s.radii))
        return jnp.max(jnp.concatenate(speeds), initial=0.0)

    def initial_kinetic_energy(self):
        """Kinetic energy of the granules at t = 0, rotation included [J]."""
        s = self.scene
        v2 = s.velocities**2 if s.velocities.ndim == 1 else jnp.sum(s.velocities**2, -1)
        E = 0.5 * jnp.sum(s.masses * v2)
        if hasattr(s, "spins"):
            E = E + 0.5 * jnp.sum(0.4 * s.masses * s.radii**2 * s.spins**2)
        return E

    def velocity_scale(self):
        """The larger of the post-shock PS velocity (`shock_velocity`) and the
        scene's own largest speed at t = 0 (`initial_speed`) [m/s]: a scene
        driven by initial velocities (a bare collision, a drop test) has its
        own scale, however weak the shock."""
        return jnp.maximum(self.shock_velocity(), self.initial_speed())

    def length_scale(self):
        """Length that position errors are measured against [m].

        The largest Hertz overlap of a granule hitting a wall at the velocity
        scale: errors in position are then errors in overlap, hence in force
        and elastic energy. Without granules, the PS amplitude.
        """
        s = self.scene
        V = self.velocity_scale()
        if s.n_granules == 0:
            return V / jnp.sqrt(s.ps.K / s.ps.m)
        E_eff = effective_modulus(s.material.E, s.material.nu)
        R_w, _, E_w = wall_constants(s.material.wall, s.radii, s.masses, E_eff)
        # The granule's own mass, not the contact's reduced one: the scale the
        # step control and its tolerances were measured with (a normaliser of
        # errors, not the physics, which `contacts` holds).
        return jnp.min(hertz_max_overlap(s.masses, R_w, E_w, V))

    def energy_scale(self):
        """Kinetic energy of the whole system at the shock's velocity scale
        plus the granules' kinetic energy at t = 0 [J]: the energy the run
        has to account for, shock or initial motion."""
        shock = 0.5 * self.total_mass * self.shock_velocity() ** 2
        return shock + self.initial_kinetic_energy()

    def ps_energy(self, y):
        """`E_PS = m z'^2/2 + K z^2/2` (Eq. 3) [J]."""
        ps = self.scene.ps
        return 0.5 * ps.m * y.z_dot**2 + 0.5 * ps.K * y.z**2

    def ps_acceleration_bound(self, y):
        """Bound on |z''| over any later free flight from y [m/s^2]."""
        ps = self.scene.ps
        E = self.ps_energy(y)
        return (ps.K * jnp.sqrt(2 * E / ps.K) + ps.C * jnp.sqrt(2 * E / ps.m)) / ps.m


class Model1D(_ModelBase):
    """Eq. 1 for a 1D scene: granules on x, no friction, no rotation."""

    scene: Scene1D
    shock: HalfSineShock

    def initial_state(self) -> State1D:
        s = self.scene
        zero = jnp.zeros(())
        return State1D(
            z=zero, z_dot=zero, pos=s.positions, vel=s.velocities,
            E_in=zero, P_ps=zero, W_vis=zero,
        )  # fmt: skip

    def contacts(self, y: State1D) -> Contacts1D:
        """Overlaps, overlap rates and constants of every potential contact."""
        s = self.scene
        R, m = s.radii, s.masses
        E_eff = effective_modulus(s.material.E, s.material.nu)
        i, j = _pairs(s.n_granules)
        d_left = R - (y.pos - y.z)
        d_right = R - (y.z + s.length - y.pos)
        dx = y.pos[j] - y.pos[i]
        n = jnp.where(dx >= 0, 1.0, -1.0)
        d_pair = R[i] + R[j] - jnp.abs(dx)
        delta = jnp.concatenate([d_left, d_right, d_pair])
        delta_dot = jnp.concatenate(
            [-(y.vel - y.z_dot), y.vel - y.z_dot, -(y.vel[j] - y.vel[i]) * n]
        )
        R_w, m_w, E_w = wall_constants(s.material.wall, R, m, E_eff)
        R_eff = jnp.concatenate([R_w, R_w, R[i] * R[j] / (R[i] + R[j])])
        m_eff = jnp.concatenate([m_w, m_w, m[i] * m[j] / (m[i] + m[j])])
        A = hertz_constant(_contact_moduli(E_w, E_eff, 2, i.shape[0]), R_eff)
        return Contacts1D(delta, delta_dot, A, m_eff, R_eff, n)

    _candidates = contacts  # an alias, kept for callers of the private name

    def contact_gaps(self, y: State1D):
        """Gaps (negative overlaps) [m] and their rates [m/s] of every candidate."""
        c = self.contacts(y)
        return -c.delta, -c.delta_dot

    def contact_constants(self):
        """(m_eff [kg], R_eff [m], E_eff [Pa]) of every candidate contact."""
        c = self.contacts(self.initial_state())
        return c.m_eff, c.R_eff, _moduli_of(self.scene, 2)

    def gap_acceleration_bound(self, y0, y1, h):
        """Bound on |gap''| of every candidate over the next step [m/s^2].

        Walls: the PS's free-flight bound plus the PS and granule accelerations
        seen over the last step (the shock, other contacts). Pairs: the
        granules' accelerations over the last step.
        """
        N = self.scene.n_granules
        i, j = _pairs(N)
        acc = jnp.abs(y1.vel - y0.vel) / h
        acc_ps = jnp.abs(y1.z_dot - y0.z_dot) / h + self.ps_acceleration_bound(y1)
        wall = acc_ps + acc
        return 2.0 * jnp.concatenate([wall, wall, acc[i] + acc[j]])

    def linear_part(self, y: State1D) -> State1D:
        """Free-flight vector field `L y` (used by non-Lawson solvers)."""
        ps = self.scene.ps
        zero = jnp.zeros(())
        return State1D(
            z=y.z_dot, z_dot=-(ps.K * y.z + ps.C * y.z_dot) / ps.m,
            pos=y.vel, vel=jnp.zeros_like(y.vel),
            E_in=zero, P_ps=zero, W_vis=zero,
        )  # fmt: skip

    def interaction(self, t, y: State1D) -> State1D:
        """Shock, contact forces and ledger rates `g(t, y)`."""
        s = self.scene
        N = s.n_granules
        c = self.contacts(y)
        nf = normal_force(c.delta, c.delta_dot, c.A, c.m_eff, s.material.alpha_n)
        f_left, f_right, f_pair = nf.total[:N], nf.total[N : 2 * N], nf.total[2 * N :]
        force = f_left - f_right
        force = force - _pair_incidence(N).T @ (f_pair * c.n)
        F_d = jnp.sum(f_right - f_left)  # reaction of the granules on the walls
        F = self.shock(t)
        zero = jnp.zeros(())
        return State1D(
            z=zero, z_dot=(F + F_d) / s.ps.m,
            pos=jnp.zeros_like(y.pos), vel=force / s.masses,
            E_in=F * y.z_dot, P_ps=(F + F_d) * y.z_dot,
            W_vis=jnp.sum(nf.dissipation),
        )  # fmt: skip

    def pid_energy(self, y: State1D):
        """`E_PID`: kinetic plus elastic energy of the granules (Eq. 3) [J]."""
        s = self.scene
        c = self.contacts(y)
        nf = normal_force(c.delta, c.delta_dot, c.A, c.m_eff, s.material.alpha_n)
        return 0.5 * jnp.sum(s.masses * y.vel**2) + jnp.sum(nf.elastic_energy)

    def overlaps(self, y: State1D):
        """Overlap of every candidate contact [m] (negative: gap)."""
        return self.contacts(y).delta

    def momentum(self, y: State1D):
        """x-momentum of PS + granules [kg m/s]."""
        return self.scene.ps.m * y.z_dot + jnp.sum(self.scene.masses * y.vel)

    def error_scales(self) -> State1D:
        """Per-channel absolute scales of the error norm (SI)."""
        L, V, E = self.length_scale(), self.velocity_scale(), self.energy_scale()
        N = self.scene.n_granules
        return State1D(
            z=L, z_dot=V, pos=jnp.full((N,), L), vel=jnp.full((N,), V),
            E_in=E, P_ps=E, W_vis=E,
        )  # fmt: skip


# 2D walls, in the order of `Model2D.contacts`: outward normal (from the
# granule to the wall) and tangent t = perp(n) = (-n_y, n_x).
_WALL_NORMALS = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
_WALL_TANGENTS = np.stack([-_WALL_NORMALS[:, 1], _WALL_NORMALS[:, 0]], axis=1)


class Model2D(_ModelBase):
    """Eq. 1 for a 2D scene: translation in the plane, spin, tanh-Coulomb friction."""

    scene: Scene2D
    shock: HalfSineShock
    # The exponential in the friction law's tanh (`_contact._tanh`): the
    # inlined polynomial `_fastmath.exp` for value runs; `jnp.exp` (libm) for
    # the gradient solves (`make_model(..., tanh_exp=jnp.exp)`; the impulse
    # models read it too): under `jax.jvp` XLA recomputed the polynomial in
    # each consumer of its value and tangent, and the forward-mode 3-granule
    # solve took x1.16 the time (`python benchmarks/bench_ab.py a0e252c
    # --granules 3 --t-end 0.3 --tols 1e-9 --run jvp`).
    tanh_exp: Callable = eqx.field(static=True, default=_fastmath.exp)

    def initial_state(self) -> State2D:
        s = self.scene
        zero = jnp.zeros(())
        return State2D(
            z=zero, z_dot=zero, pos=s.positions, vel=s.velocities, spin=s.spins,
            E_in=zero, P_ps=zero, W_vis=zero, W_f=zero,
        )  # fmt: skip

    @property
    def inertia(self):
        """Moments of inertia `(2/5) m R^2` [kg m^2]."""
        return 0.4 * self.scene.masses * self.scene.radii**2

    def contacts(self, y: State2D) -> Contacts2D:
        """Every potential contact: 4 walls x N granules (left, right, floor,
        ceiling; wall-major), then the pairs i < j (see `Contacts2D`)."""
        s = self.scene
        R, m = s.radii, s.masses
        d1, d2 = s.size[0], s.size[1]
        N = s.n_granules
        E_eff = effective_modulus(s.material.E, s.material.nu)
        px, py = y.pos[:, 0], y.pos[:, 1]
        rel = y.vel - jnp.stack([y.z_dot, 0.0])  # velocity relative to the walls
        dist = jnp.stack([px - y.z, y.z + d1 - px, py, d2 - py])  # (4, N)
        normals = jnp.asarray(_WALL_NORMALS)
        tangents = jnp.asarray(_WALL_TANGENTS)
        # d(dist)/dt = -n . rel, so delta' = n . rel; the slip is t . rel + R
        # omega (wall spin is zero). The walls' n and t are +-1 and 0 in x or
        # y, so both are written out instead of as (4, 2) @ (2, N) dots: the
        # same values, and `simulate` took x0.96 the time per attempt with the
        # same attempts (3 granules, lawson85, tol 1.5e-10, 2 s: `python
        # benchmarks/bench_ab.py 66acf0e --granules 3 --t-end 2 --tols 1.5e-10
        # --solver lawson85`).
        rx, ry = rel[:, 0], rel[:, 1]
        w_delta_dot = jnp.stack([-rx, rx, -ry, ry])  # (4, N), = normals @ rel.T
        w_slip = jnp.stack([-ry, ry, rx, -rx]) + R * y.spin  # = tangents @ rel.T
        i, j = _pairs(N)
        d = y.pos[j] - y.pos[i]
        r = jnp.sqrt(jnp.sum(d**2, axis=-1))
        n_p = d / jnp.where(r > 0, r, 1.0)[:, None]
        t_p = jnp.stack([-n_p[:, 1], n_p[:, 0]], axis=-1)
        rel_p = y.vel[i] - y.vel[j]
        delta = jnp.concatenate([(R - dist).reshape(-1), R[i] + R[j] - r])
        delta_dot = jnp.concatenate(
            [w_delta_dot.reshape(-1), jnp.sum(rel_p * n_p, axis=-1)]
        )
        slip = jnp.concatenate(
            [
                w_slip.reshape(-1),
                jnp.sum(rel_p * t_p, axis=-1) + R[i] * y.spin[i] + R[j] * y.spin[j],
            ]
        )
        normal = jnp.concatenate([jnp.repeat(normals, N, axis=0), n_p])
        tangent = jnp.concatenate([jnp.repeat(tangents, N, axis=0), t_p])
        R_w, m_w, E_w = wall_constants(s.material.wall, R, m, E_eff)
        R_eff = jnp.concatenate([jnp.tile(R_w, 4), R[i] * R[j] / (R[i] + R[j])])
        m_eff = jnp.concatenate([jnp.tile(m_w, 4), m[i] * m[j] / (m[i] + m[j])])
        A = hertz_constant(_contact_moduli(E_w, E_eff, 4, i.shape[0]), R_eff)
        return Contacts2D(delta, delta_dot, slip, normal, tangent, A, m_eff, R_eff)

    _candidates = contacts  # an alias, kept for callers of the private name

    def contact_gaps(self, y: State2D):
        """Gaps (negative overlaps) [m] and their rates [m/s] of every candidate."""
        c = self.contacts(y)
        return -c.delta, -c.delta_dot

    def contact_constants(self):
        """(m_eff [kg], R_eff [m], E_eff [Pa]) of every candidate contact."""
        c = self.contacts(self.initial_state())
        return c.m_eff, c.R_eff, _moduli_of(self.scene, 4)

    def gap_acceleration_bound(self, y0, y1, h):
        """Bound on |gap''| of every candidate over the next step [m/s^2].

        As `Model1D.gap_acceleration_bound`; for granule pairs in 2D the
        curvature of uniform relative motion only opens the gap (the distance
        is convex in time), so only the accelerations count.
        """
        N = self.scene.n_granules
        i, j = _pairs(N)
        acc = jnp.sqrt(jnp.sum((y1.vel - y0.vel) ** 2, axis=-1)) / h
        acc_ps = jnp.abs(y1.z_dot - y0.z_dot) / h + self.ps_acceleration_bound(y1)
        wall_x = acc_ps + acc
        walls = jnp.concatenate([wall_x, wall_x, acc, acc])
        return 2.0 * jnp.concatenate([walls, acc[i] + acc[j]])

    def linear_part(self, y: State2D) -> State2D:
        """Free-flight vector field `L y` (used by non-Lawson solvers)."""
        ps = self.scene.ps
        zero = jnp.zeros(())
        return State2D(
            z=y.z_dot, z_dot=-(ps.K * y.z + ps.C * y.z_dot) / ps.m,
            pos=y.vel, vel=jnp.zeros_like(y.vel), spin=jnp.zeros_like(y.spin),
            E_in=zero, P_ps=zero, W_vis=zero, W_f=zero,
        )  # fmt: skip

    def interaction(self, t, y: State2D) -> State2D:
        """Shock, contact forces with friction, torques and ledger rates."""
        s = self.scene
        R = s.radii
        c = self.contacts(y)
        nf = normal_force(c.delta, c.delta_dot, c.A, c.m_eff, s.material.alpha_n)
        fr = friction_magnitude(
            nf.total, c.slip, s.material.mu, s.material.k_s, self.tanh_exp
        )
        # Force on the first body of each contact: -N n - f t (Eq. 2).
        force_c = -nf.total[:, None] * c.normal - fr[:, None] * c.tangent
        force, F_d, torque = assemble_contacts(force_c, fr, R)
        F = self.shock(t)
        zero = jnp.zeros(())
        return State2D(
            z=zero, z_dot=(F + F_d) / s.ps.m,
            pos=jnp.zeros_like(y.pos), vel=force / s.masses[:, None],
            spin=torque / self.inertia,
            E_in=F * y.z_dot, P_ps=(F + F_d) * y.z_dot,
            W_vis=jnp.sum(nf.dissipation), W_f=jnp.sum(fr * c.slip),
        )  # fmt: skip

    def pid_energy(self, y: State2D):
        """`E_PID`: kinetic, rotational and elastic energy of the granules [J]."""
        s = self.scene
        c = self.contacts(y)
        nf = normal_force(c.delta, c.delta_dot, c.A, c.m_eff, s.material.alpha_n)
        kin = 0.5 * jnp.sum(s.masses[:, None] * y.vel**2)
        rot = 0.5 * jnp.sum(self.inertia * y.spin**2)
        return kin + rot + jnp.sum(nf.elastic_energy)

    def overlaps(self, y: State2D):
        """Overlap of every candidate contact [m] (negative: gap)."""
        return self.contacts(y).delta

    def momentum(self, y: State2D):
        """x-momentum of PS + granules [kg m/s]."""
        return self.scene.ps.m * y.z_dot + jnp.sum(self.scene.masses * y.vel[:, 0])

    def error_scales(self) -> State2D:
        """Per-channel absolute scales of the error norm (SI)."""
        s = self.scene
        L, V, E = self.length_scale(), self.velocity_scale(), self.energy_scale()
        N = s.n_granules
        return State2D(
            z=L, z_dot=V, pos=jnp.full((N, 2), L), vel=jnp.full((N, 2), V),
            spin=V / s.radii, E_in=E, P_ps=E, W_vis=E, W_f=E,
        )  # fmt: skip


def _contact_moduli(E_w, E_eff, n_walls, n_pairs):
    """E_eff [Pa] of every candidate: n_walls x N wall contacts, then the pairs."""
    pairs = jnp.broadcast_to(E_eff, (n_pairs,))
    return jnp.concatenate([jnp.tile(E_w, n_walls), pairs])


def _moduli_of(scene, n_walls):
    E_eff = effective_modulus(scene.material.E, scene.material.nu)
    _, _, E_w = wall_constants(scene.material.wall, scene.radii, scene.masses, E_eff)
    n = scene.n_granules
    return _contact_moduli(E_w, E_eff, n_walls, n * (n - 1) // 2)


def make_model(scene, shock: HalfSineShock, *, tanh_exp=None):
    """The model for a scene's type: `Model1D` or `Model2D` (`tanh_exp`: see
    `Model2D.tanh_exp`; None for its default; 1D scenes have no friction)."""
    if isinstance(scene, Scene1D):
        return Model1D(scene=scene, shock=shock)
    if isinstance(scene, Scene2D):
        extra = {} if tanh_exp is None else {"tanh_exp": tanh_exp}
        return Model2D(scene=scene, shock=shock, **extra)
    raise TypeError(f"scene must be a Scene1D or Scene2D, got {type(scene).__name__}")
