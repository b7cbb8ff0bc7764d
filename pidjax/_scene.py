"""Scenes: the primary structure (PS), the container and the granules of a PID.

A scene says where the granules and the walls are, what they are made of, and
validates it. It knows nothing of contact laws or integration. Structure
(dimension, granule count) is static; every number is an array leaf, so that
`vmap` over layouts and `grad` with respect to clearances need no recompilation.

Coordinates: granule positions are measured in metres from the container's
lower-left corner at t = 0 (the PS starts at rest at z = 0, so this is also the
lab frame then). x is along the PS motion, y across it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

# Table 1 and Table 2 of the paper (SI units).
PAPER_M = 20.0  # total mass of PS + PID [kg]
PAPER_K = 8e4  # PS stiffness [N/m]
PAPER_C = 25.30  # PS damping [N s/m]
PAPER_E = 200e9  # Young's modulus [Pa]
PAPER_NU = 0.3  # Poisson's ratio [-]
PAPER_ALPHA_N = 6.313e-3  # dimensionless damping constant of Eq. 2 [-]
PAPER_MU = 0.099  # slipping friction coefficient [-]
PAPER_K_S = 250.0  # tanh smoothing of the friction law [s/m]
PAPER_RHO = 7850.0  # granule density [kg/m^3]

# Relative tolerance on overlaps in the initial layout: "no pre-compression"
# (Sect. 2) is checked to this fraction of the radius, to forgive rounding.
OVERLAP_TOL = 1e-9


class Material(eqx.Module):
    """Granule material and contact constants (Eq. 2, Table 2).

    Attributes:
        E: Young's modulus [Pa].
        nu: Poisson's ratio [-].
        alpha_n: dimensionless normal damping constant of Eq. 2 [-].
        mu: slipping friction coefficient [-] (2D scenes only).
        k_s: friction smoothing parameter of the tanh law [s/m] (2D scenes only).
        wall: how a granule-wall contact is read (static): "granule" (the
            paper's: an identical granule, R_eff = R/2, m_eff = m/2) or
            "rigid" (a rigid flat wall: R_eff = R, m_eff = m,
            E_eff = E / (1 - nu^2)); `pidjax._contact.WALL_CONTACTS`.
    """

    E: Float[Array, ""]
    nu: Float[Array, ""]
    alpha_n: Float[Array, ""]
    mu: Float[Array, ""]
    k_s: Float[Array, ""]
    wall: str = eqx.field(static=True, default="granule")


class PrimaryStructure(eqx.Module):
    """The linear PS of Eq. 1: `m z'' + C z' + K z = F + F_d`.

    Attributes:
        m: PS mass carrying the container, `M - sum(granule masses)` [kg].
        K: stiffness [N/m].
        C: viscous damping [N s/m].
    """

    m: Float[Array, ""]
    K: Float[Array, ""]
    C: Float[Array, ""]


class Scene1D(eqx.Module):
    """A 1D PID (Sect. 2): granules on the x axis, no friction, no rotation.

    Attributes:
        ps: the primary structure.
        material: granule material (friction constants unused in 1D).
        radii: granule radii, shape (N,) [m].
        masses: granule masses, shape (N,) [kg].
        length: container length d1 [m].
        positions: initial granule centres from the left wall, shape (N,) [m].
        velocities: initial granule velocities, shape (N,) [m/s].
    """

    ps: PrimaryStructure
    material: Material
    radii: Float[Array, " granules"]
    masses: Float[Array, " granules"]
    length: Float[Array, ""]
    positions: Float[Array, " granules"]
    velocities: Float[Array, " granules"]

    @property
    def n_granules(self) -> int:
        return self.radii.shape[0]

    @property
    def ndim(self) -> int:
        return 1


class Scene2D(eqx.Module):
    """A 2D PID (Sect. 2, 5): granules in the plane, Coulomb-tanh friction, rotation.

    Attributes:
        ps: the primary structure.
        material: granule material and contact constants.
        radii: granule radii, shape (N,) [m].
        masses: granule masses, shape (N,) [kg].
        size: container length and height (d1, d2), shape (2,) [m].
        positions: initial centres from the lower-left corner, shape (N, 2) [m].
        velocities: initial velocities, shape (N, 2) [m/s].
        spins: initial angular velocities, shape (N,) [rad/s].
    """

    ps: PrimaryStructure
    material: Material
    radii: Float[Array, " granules"]
    masses: Float[Array, " granules"]
    size: Float[Array, "2"]
    positions: Float[Array, "granules 2"]
    velocities: Float[Array, "granules 2"]
    spins: Float[Array, " granules"]

    @property
    def n_granules(self) -> int:
        return self.radii.shape[0]

    @property
    def ndim(self) -> int:
        return 2


Scene = Scene1D | Scene2D


# --------------------------------------------------------------------------
# Validation: concrete values raise ValueError naming the argument; traced
# values (inside jit / vmap / grad) cannot be inspected and are left alone.


def _concrete(x):
    """The value of `x` as a numpy array, or None if it is a JAX tracer."""
    try:
        return np.asarray(x, dtype=float)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    except TypeError:
        return None


def _check_finite_positive(name: str, value, *, allow_zero: bool = False) -> None:
    v = _concrete(value)
    if v is None:
        return
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    bad = v < 0 if allow_zero else v <= 0
    if np.any(bad):
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be {kind}, got {value!r}")


def _check_scalar(name: str, value) -> None:
    """ValueError unless `value` is a scalar (a Python number or a 0-d array)."""
    if jnp.ndim(value) != 0:
        raise ValueError(
            f"{name} must be a scalar, got shape {jnp.shape(value)}: {value!r}"
        )


def _check_finite(name: str, value) -> None:
    v = _concrete(value)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {value!r}")


def _check_layout(positions, radii, size, *, ndim: int) -> None:
    """Granules inside the container and not overlapping (beyond rounding)."""
    p, r, s = _concrete(positions), _concrete(radii), _concrete(size)
    if p is None or r is None or s is None:
        return
    p = p.reshape(-1, ndim)
    s = s.reshape(ndim)
    tol = OVERLAP_TOL * (float(r.max()) if r.size else 1.0)
    for i in range(p.shape[0]):
        for k in range(ndim):
            lo, hi = p[i, k] - r[i], p[i, k] + r[i]
            if lo < -tol or hi > s[k] + tol:
                axis = "xy"[k]
                raise ValueError(
                    f"positions: granule {i} at {p[i].tolist()} m (radius {r[i]} m) "
                    f"is outside the container along {axis} (size {s.tolist()} m)"
                )
    for i in range(p.shape[0]):
        for j in range(i + 1, p.shape[0]):
            dist = float(np.linalg.norm(p[i] - p[j]))
            if dist < r[i] + r[j] - tol:
                raise ValueError(
                    f"positions: granules {i} and {j} overlap by "
                    f"{r[i] + r[j] - dist:.3e} m (centres {dist:.6e} m apart, "
                    f"radii {r[i]} and {r[j]} m)"
                )


def _as_f(x) -> Array:
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _granule_arrays(positions, radii, masses, container, velocities, spins):
    """The layout's arrays as floats of consistent shapes, and its dimension:
    `(ndim, positions, radii, masses, container, velocities, spins)`.
    ValueError for ragged or mis-shaped input and mixed 1D/2D arguments."""
    try:
        positions = _as_f(positions)
    except (TypeError, ValueError) as exc:  # ragged lists, non-numbers
        raise ValueError(
            f"positions must be an array of shape (N,) or (N, 2) [m], got {positions!r} "
            f"({exc})"
        ) from exc
    if positions.ndim == 1:
        ndim = 1
    elif positions.ndim == 2 and positions.shape[1] == 2:
        ndim = 2
    else:
        raise ValueError(
            f"positions must have shape (N,) for 1D or (N, 2) for 2D, "
            f"got shape {positions.shape}"
        )
    n = positions.shape[0]
    radii = jnp.broadcast_to(_as_f(radii), (n,)) if jnp.ndim(radii) == 0 else _as_f(radii)
    masses = (
        jnp.broadcast_to(_as_f(masses), (n,)) if jnp.ndim(masses) == 0 else _as_f(masses)
    )
    if radii.shape != (n,):
        raise ValueError(f"radii must be a scalar or shape ({n},), got shape {radii.shape}")
    if masses.shape != (n,):
        raise ValueError(
            f"masses must be a scalar or shape ({n},), got shape {masses.shape}"
        )
    container = _as_f(container)
    if ndim == 1 and container.shape not in ((), (1,)):
        raise ValueError(
            "container must be a scalar length d1 for 1D positions of shape (N,), "
            f"got shape {container.shape} (mixed 1D/2D arguments)"
        )
    if ndim == 2 and container.shape != (2,):
        raise ValueError(
            "container must be (d1, d2) for 2D positions of shape (N, 2), "
            f"got shape {container.shape} (mixed 1D/2D arguments)"
        )
    if velocities is None:
        velocities = jnp.zeros_like(positions)
    velocities = _as_f(velocities)
    if velocities.shape != positions.shape:
        raise ValueError(
            f"velocities must have the shape of positions {positions.shape}, "
            f"got {velocities.shape}"
        )
    if ndim == 1 and spins is not None:
        raise ValueError("spins: a 1D scene has no rotation; pass spins only in 2D")
    if ndim == 2:
        spins = jnp.zeros((n,)) if spins is None else _as_f(spins)
        if spins.shape != (n,):
            raise ValueError(f"spins must have shape ({n},), got {spins.shape}")

    return ndim, positions, radii, masses, container, velocities, spins


def _ps_mass(radii, masses, container, positions, velocities, spins, *, M, K, C, E,
             nu, alpha_n, mu, k_s):  # fmt: skip
    """The PS mass `M - sum(masses)` [kg], after checking every size and
    constant: finite, positive where the physics needs it, `nu` in (-1, 0.5),
    granules lighter than M, and an underdamped PS."""
    for name, val in (("radii", radii), ("masses", masses), ("container", container)):
        _check_finite_positive(name, val)
    for name, val in (("M", M), ("K", K), ("C", C), ("E", E), ("nu", nu)):
        _check_scalar(name, val)
    for name, val in (("alpha_n", alpha_n), ("mu", mu), ("k_s", k_s)):
        _check_scalar(name, val)
    for name, val in (("M", M), ("K", K), ("E", E)):
        _check_finite_positive(name, val)
    for name, val in (("C", C), ("alpha_n", alpha_n), ("mu", mu), ("k_s", k_s)):
        _check_finite_positive(name, val, allow_zero=True)
    _check_finite("positions", positions)
    _check_finite("velocities", velocities)
    if spins is not None:
        _check_finite("spins", spins)
    nu_c = _concrete(nu)
    if nu_c is not None and not (np.isfinite(nu_c) and -1.0 < nu_c < 0.5):
        raise ValueError(f"nu must be finite and in (-1, 0.5), got {nu!r}")
    total, M_c = _concrete(jnp.sum(masses)), _concrete(M)
    if total is not None and M_c is not None and total >= M_c:
        raise ValueError(
            f"masses: total granule mass {float(total)} kg must be below M = {M} kg"
        )
    m_ps = _as_f(M) - jnp.sum(masses)
    ks, cs, ms = _concrete(K), _concrete(C), _concrete(m_ps)
    if ks is not None and cs is not None and ms is not None and cs**2 >= 4 * ks * ms:
        # Granules holding most of M, with a C that the whole mass M would
        # keep underdamped: the cause is the little PS mass they leave.
        if total is not None and total > 0.5 * M_c and cs**2 < 4 * ks * M_c:
            raise ValueError(
                f"masses: total granule mass {float(total)} kg leaves the PS a mass "
                f"M - sum(masses) = {float(ms):.4g} kg, below C^2 / (4 K) = "
                f"{float(cs**2 / (4 * ks)):.4g} kg, the least that keeps it underdamped "
                f"(C = {C} N s/m, K = {K} N/m)"
            )
        raise ValueError(
            f"C = {C} N s/m makes the PS critically or over-damped "
            f"(C^2 >= 4 K m_ps, m_ps = M - sum(masses) = {float(ms):.4g} kg); "
            "pidjax models an underdamped PS"
        )
    return m_ps


def custom_scene(
    positions,
    radii,
    masses,
    container,
    *,
    velocities=None,
    spins=None,
    M: float = PAPER_M,
    K: float = PAPER_K,
    C: float = PAPER_C,
    E: float = PAPER_E,
    nu: float = PAPER_NU,
    alpha_n: float = PAPER_ALPHA_N,
    mu: float = PAPER_MU,
    k_s: float = PAPER_K_S,
    wall: str = "granule",
) -> Scene:
    """Build a scene from any granule layout.

    Args:
        positions: granule centres from the container's lower-left corner [m]:
            shape (N,) for a 1D scene, (N, 2) for a 2D scene.
        radii: granule radii, scalar or shape (N,) [m].
        masses: granule masses, scalar or shape (N,) [kg].
        container: container length d1 [m] (1D), or (d1, d2) [m] (2D).
        velocities: initial granule velocities [m/s], same shape as positions
            (default at rest).
        spins: initial angular velocities [rad/s], shape (N,) (2D only).
        M: total mass of PS + PID [kg]; the PS mass is `M - sum(masses)`.
        K: PS stiffness [N/m].
        C: PS damping [N s/m].
        E: Young's modulus [Pa].
        nu: Poisson's ratio [-].
        alpha_n: normal damping constant of Eq. 2 [-].
        mu: friction coefficient [-] (2D).
        k_s: friction smoothing [s/m] (2D).
        wall: granule-wall contact reading, "granule" (default, the paper's
            stated identical-granule wall) or "rigid" (a rigid flat wall).

    Returns:
        A `Scene1D` or `Scene2D`.

    Raises:
        ValueError: naming the argument and value, for non-finite or non-positive
            sizes, masses or constants, wrong shapes, mixed 1D/2D arguments,
            overlapping granules, granules outside the container, total granule
            mass >= M, or an overdamped PS.

    Example:
        >>> import pidjax
        >>> s = pidjax.custom_scene([0.0332 + 4e-4], 0.0332, 1.2, 0.0672)
        >>> s.n_granules, s.ndim
        (1, 1)
    """
    ndim, positions, radii, masses, container, velocities, spins = _granule_arrays(
        positions, radii, masses, container, velocities, spins
    )
    m_ps = _ps_mass(radii, masses, container, positions, velocities, spins,
                    M=M, K=K, C=C, E=E, nu=nu, alpha_n=alpha_n, mu=mu, k_s=k_s)  # fmt: skip
    _check_layout(positions, radii, container, ndim=ndim)
    if wall not in ("granule", "rigid"):
        raise ValueError(f"wall must be 'granule' or 'rigid', got {wall!r}")

    ps = PrimaryStructure(m=m_ps, K=_as_f(K), C=_as_f(C))
    material = Material(
        E=_as_f(E), nu=_as_f(nu), alpha_n=_as_f(alpha_n), mu=_as_f(mu), k_s=_as_f(k_s),
        wall=wall,
    )  # fmt: skip
    if ndim == 1:
        return Scene1D(
            ps=ps,
            material=material,
            radii=radii,
            masses=masses,
            length=container.reshape(()),
            positions=positions,
            velocities=velocities,
        )
    return Scene2D(
        ps=ps,
        material=material,
        radii=radii,
        masses=masses,
        size=container,
        positions=positions,
        velocities=velocities,
        spins=spins,
    )
