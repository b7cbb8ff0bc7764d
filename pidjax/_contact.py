"""Contact laws (Eq. 2): Hertz normal force with delta^(1/4) damping, tanh-Coulomb friction.

Pure functions of overlap, overlap rate, slip and material constants. They know
nothing of geometry (which pairs touch) or of integration.

Normal law (Eq. 2), magnitude along the compression direction:

    N = A delta^(3/2) + gamma delta',   A = (4/3) E_eff sqrt(R_eff),
    gamma = alpha_n sqrt(m_eff A) delta^(1/4),

for delta > 0 and N = 0 otherwise. The total force is *not* clipped at zero:
Eq. 2 as printed lets the damping term pull slightly at the very end of a
restitution (the force still vanishes continuously, as delta^(1/4) delta').
The energy ledger stays exact because the dissipated power is the damping
term's own power `gamma delta'^2`.

Restitution. Scaling delta by `(m_eff v^2 / A)^(2/5)` and time by the matching
Hertz time turns the law into `x'' = -x^(3/2) - alpha_n x^(1/4) x'` with
`x(0) = 0, x'(0) = 1`: the coefficient of restitution depends on `alpha_n`
alone, not on impact speed or size. Integrating that equation (scipy, rtol
1e-12) gives `e = 0.99117` for the paper's `alpha_n = 6.313e-3` between two
granules. A granule hitting a wall of the identical-granule law (`m_eff = m/2`
in gamma) but much heavier than the granule sees `alpha_n / sqrt(2)`, hence
`e = 0.99375`. (`tests/test_contact_physics.py` checks both against simulated
impacts.)

Every power of delta goes through `_safe_pow`, so gradients stay finite at
contact onset (delta = 0), where `delta**0.25` has an infinite derivative.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import _fastmath

# Dimensionless Hertz contact time for alpha_n = 0: t_c = HERTZ_TIME * (m_eff^2 /
# (R_eff E_eff^2 v))^(1/5) (Johnson 1985, Sect. 11.4).
HERTZ_TIME = 2.8683


def _safe_pow(delta: Array, p: float) -> Array:
    """`delta**p` for delta > 0, else 0, with finite gradients at delta = 0.

    The double-where keeps the untaken branch's gradient finite (a plain
    `where(delta > 0, delta**p, 0)` gives 0 * inf = NaN at delta = 0).
    """
    pos = delta > 0
    safe = jnp.where(pos, delta, 1.0)
    quarters = 4.0 * p
    if quarters == int(quarters) and 0 < quarters <= 8:
        # Quarter powers (the contact law's 1/4, 5/4, 3/2) by square roots: a
        # general power is an exp and a log per element.
        whole, rest = divmod(int(quarters), 4)
        root = jnp.sqrt(safe)
        value = {0: 1.0, 1: jnp.sqrt(root), 2: root, 3: root * jnp.sqrt(root)}[rest]
        value = value * safe**whole if whole else value
        return jnp.where(pos, value, 0.0)
    return jnp.where(pos, safe**p, 0.0)


def hertz_constant(E_eff: ArrayLike, R_eff: ArrayLike) -> Array:
    """Hertz stiffness `A = (4/3) E_eff sqrt(R_eff)` of Eq. 2 [N/m^(3/2)]."""
    return (4.0 / 3.0) * E_eff * jnp.sqrt(R_eff)


# How a granule-wall contact is read (docs/paper_reading.md#wall-contact), as factors on the
# granule's R and m and on the two-granule E_eff of `effective_modulus`:
# "granule" (the paper's stated reading: the wall acts as an identical
# granule, R_eff = R/2, m_eff = m/2) or "rigid" (a rigid flat wall of the
# container: R_eff = R, m_eff = m, E_eff = E / (1 - nu^2), the rigid
# half-space's).
WALL_CONTACTS = {"granule": (0.5, 0.5, 1.0), "rigid": (1.0, 1.0, 2.0)}


def wall_constants(wall: str, R: ArrayLike, m: ArrayLike, E_eff: ArrayLike):
    """(R_eff [m], m_eff [kg], E_eff [Pa]) of granule-wall contacts under `wall`.

    `R`, `m`: the granules' radii and masses; `E_eff`: the two-granule
    modulus (`effective_modulus`). `wall` is a key of `WALL_CONTACTS`.
    """
    f_R, f_m, f_E = WALL_CONTACTS[wall]
    R, m = jnp.asarray(R), jnp.asarray(m)
    return f_R * R, f_m * m, jnp.broadcast_to(f_E * jnp.asarray(E_eff), R.shape)


def effective_modulus(E: ArrayLike, nu: ArrayLike) -> Array:
    """`E_eff` of two bodies of the same material: `E / (2 (1 - nu^2))` [Pa]."""
    return E / (2.0 * (1.0 - nu**2))


class NormalForce(eqx.Module):
    """Components of the Eq. 2 normal force, all along the compression direction.

    Attributes:
        total: `A delta^(3/2) + gamma delta'` [N] (zero out of contact).
        damping: `gamma delta'` [N].
        elastic: `A delta^(3/2)` [N], the Hertz force.
        elastic_energy: `(2/5) A delta^(5/2)` [J] (Eq. 3).
        dissipation: dissipated power `gamma delta'^2` [W] (Eq. 5), >= 0.
    """

    total: Float[Array, "..."]
    damping: Float[Array, "..."]
    elastic: Float[Array, "..."]
    elastic_energy: Float[Array, "..."]
    dissipation: Float[Array, "..."]


def normal_force(
    delta: ArrayLike,
    delta_dot: ArrayLike,
    A: ArrayLike,
    m_eff: ArrayLike,
    alpha_n: ArrayLike,
) -> NormalForce:
    """The inelastic Hertz normal force of Eq. 2.

    Args:
        delta: overlap `R_i + R_j - |u_j - u_i|` [m] (negative: no contact).
        delta_dot: overlap rate [m/s] (positive while compressing).
        A: Hertz constant [N/m^(3/2)], see `hertz_constant`.
        m_eff: effective mass of the damping coefficient [kg].
        alpha_n: dimensionless damping constant [-].

    Returns:
        A `NormalForce` with the force [N], its damping part [N], the elastic
        energy [J] and the dissipated power [W].
    """
    # delta^(3/2) and delta^(1/4) by square roots, not `**`: a general power
    # is an exp and a log per element, and on CPU it was half the cost of the
    # whole 2D vector field (3 granules: 0.96 vs 1.98 us per evaluation).
    # The double-where keeps gradients finite at delta = 0 (see `_safe_pow`).
    pos = delta > 0
    safe = jnp.where(pos, delta, 1.0)
    root = jnp.sqrt(safe)
    d32 = jnp.where(pos, safe * root, 0.0)
    gamma = alpha_n * jnp.sqrt(m_eff * A) * jnp.where(pos, jnp.sqrt(root), 0.0)
    damping = gamma * delta_dot
    elastic = A * d32
    return NormalForce(
        total=elastic + damping,
        damping=damping,
        elastic=elastic,
        elastic_energy=0.4 * A * d32 * jnp.where(pos, delta, 0.0),
        dissipation=damping * delta_dot,
    )


def damping_impulse(
    delta: ArrayLike, A: ArrayLike, m_eff: ArrayLike, alpha_n: ArrayLike
) -> Array:
    """`Q = (4/5) gamma delta^(5/4)` of Eq. 2's damping [N s], with `gamma =
    alpha_n sqrt(m_eff A)` [N s / m^(5/4)]: the damping force `gamma
    delta^(1/4) delta'` is `dQ/dt` (zero out of contact). Arguments as
    `normal_force`. The impulse-corrected velocities of the gradient solves
    (`pidjax._impulse`) integrate it instead of the force, whose Jacobian is
    unbounded at contact onset."""
    gamma = alpha_n * jnp.sqrt(m_eff * A)
    return 0.8 * gamma * _safe_pow(delta, 1.25)


def friction_magnitude(
    N: ArrayLike, slip: ArrayLike, mu: ArrayLike, k_s: ArrayLike, exp=_fastmath.exp
) -> Array:
    """Signed tangential force `mu |N| tanh(k_s slip)` of Eq. 2 [N].

    The force on the body whose contact point slips at `slip` [m/s] along the
    tangent is minus this value times the tangent; its dissipated power is
    `friction_magnitude * slip` >= 0. `exp`: the exponential of `_tanh`.
    """
    return mu * jnp.abs(N) * _tanh(k_s * slip, exp)


def _tanh(x: Array, exp=_fastmath.exp) -> Array:
    """`tanh(x)` as `1 - 2 / (exp(2 x) + 1)` [-], to within 4e-16 absolute.

    On CPU `jnp.tanh` in float64 costs twice an `exp` (0.15 vs 0.075 us for
    the 15 candidate contacts of 3 granules), and the vector field of a 2D
    scene evaluates it for every candidate at every stage. The form loses
    relative accuracy below |x| ~ 1e-8, not absolute: the friction force is
    off by at most 4e-16 of `mu |N|`, and the ledger stays exact, since the
    dissipated power is computed from the same force. Evaluated on |x|, so
    it is exactly odd (a mirrored slip gives the mirrored force, bit for bit),
    and clipped at |x| = 20, where tanh is 1 to float64 precision, so exp
    cannot overflow. `exp`: `_fastmath.exp` (inlined polynomial) or
    `jnp.exp` (libm: faster under `jax.jvp`, see `Model2D.tanh_exp`).
    """
    t = 1.0 - 2.0 / (exp(2.0 * jnp.minimum(jnp.abs(x), 20.0)) + 1.0)
    return jnp.where(x < 0, -t, t)


def hertz_contact_time(m_eff, R_eff, E_eff, v) -> Array:
    """Duration of an elastic Hertz impact at approach speed v [s]."""
    return HERTZ_TIME * (m_eff**2 / (R_eff * E_eff**2 * v)) ** 0.2


def hertz_max_overlap(m_eff, R_eff, E_eff, v) -> Array:
    """Largest overlap of an elastic Hertz impact at approach speed v [m]."""
    return (15.0 * m_eff * v**2 / (16.0 * E_eff * jnp.sqrt(R_eff))) ** 0.4
