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


# --------------------------------------------------------------------------
# The paper's topologies (docs/paper_reading.md#initial-topologies).

# Table 3: (m [kg], R [m], d0 [m]) for 1 and 2 granules.
_TABLE3 = {1: (1.2, 33.2e-3, 0.4e-3), 2: (0.6, 26.3e-3, 6.0e-3)}
# Table 4: (m [kg], R [m], d0 [m], dv [m], rows) for 3, 5, 8 granules.
_TABLE4 = {
    3: (0.4, 23.0e-3, 7.0e-3, 11.4e-3, (2, 1)),
    5: (0.24, 19.4e-3, 7.0e-3, 29.9e-3, (3, 2)),
    8: (0.15, 16.6e-3, 5.0e-3, 22.6e-3, (3, 2, 3)),
}

# Two-granule gap triples (left wall | between | right wall) in units of d0;
# inferred from the text (docs/paper_reading.md#two-granules): Configs 1 and 4
# symmetric, Config 4 has the touching pair centred.
TWO_GRANULE_GAPS = {
    1: (0.0, 1.0, 0.0),
    2: (0.0, 0.5, 0.5),
    3: (0.5, 0.5, 0.0),
    4: (0.5, 0.0, 0.5),
    5: (0.0, 0.0, 1.0),
    6: (1.0, 0.0, 0.0),
}
# One-granule gaps (left | right) in units of d0 (Sect. 2, Table 3).
ONE_GRANULE_GAPS = {1: (1.0, 1.0), 2: (2.0, 0.0), 3: (0.0, 2.0)}


# Readings of the missing figure of the Table 4 stacks
# (docs/paper_reading.md#stacks); "groove" is the default.
STACK_LAYOUTS = ("groove", "touching", "lattice")


def _stack_rise(R, d0, layout):
    """Height [m] between the centres of two successive rows of a stack."""
    pitch = 2 * R + d0
    if layout == "groove":
        # A granule resting on two neighbours `pitch` apart.
        return jnp.sqrt((2 * R) ** 2 - (pitch / 2) ** 2)
    if layout == "touching":
        # A granule resting on two touching neighbours.
        return jnp.sqrt(3.0) * R
    # "lattice": `2 R + d0` from each of the two below.
    return jnp.sqrt(3.0) / 2 * pitch


def _stack_layout(R, d0, dv, rows, layout="groove"):
    """Positions and container size of the Table 4 stacks (docs/paper_reading.md#stacks).

    The container is the same for every reading: `d1 = 2 R n0 + (n0 - 1) d0`
    (n0 granules in the bottom row) and `d2 = 2 R + (levels - 1) h + dv`, with
    the groove row spacing `h = sqrt((2R)^2 - ((2R + d0)/2)^2)`. Every row is
    centred along x, and the bottom row touches the floor.

    - "groove": the bottom row touches both side walls with `d0` between
      neighbours; each upper granule sits in the groove of the two below it
      and touches both; a row as long as the bottom row (the 8-granule top
      row) touches the side walls too. `dv` from the top row to the ceiling.
    - "touching": the granules of a row touch each other, so the bottom row's
      free length `(n0 - 1) d0` is split equally between the two side walls;
      each upper granule sits in the groove of two touching granules below
      (rows `sqrt(3) R` apart); the ceiling gap is `dv - (levels - 1)
      (sqrt(3) R - h)`.
    - "lattice": every pair of neighbours is `d0` apart, across rows too: the
      rows of "groove", each upper granule `2 R + d0` from the two below it
      (rows `(sqrt(3)/2) (2R + d0)` apart); the ceiling gap is
      `dv - (levels - 1) ((sqrt(3)/2) (2R + d0) - h)`.

    Returns:
        positions (N, 2) [m], size (d1, d2) [m], and the ceiling gap [m].
    """
    n_bottom = rows[0]
    d1 = 2 * R * n_bottom + (n_bottom - 1) * d0
    d2 = R + (len(rows) - 1) * _stack_rise(R, d0, "groove") + R + dv
    pitch = 2 * R if layout == "touching" else 2 * R + d0
    rise = _stack_rise(R, d0, layout)
    xs, ys = [], []
    for level, count in enumerate(rows):
        y = R + level * rise
        # Centred, `d1 / 2 - (count - 1) pitch / 2`, in each reading's own
        # closed form (the one docs/paper_reading.md states).
        if layout == "touching":
            offset = R + (n_bottom - 1) * d0 / 2 + (n_bottom - count) * R
        else:
            offset = R + (n_bottom - count) * pitch / 2
        for k in range(count):
            xs.append(offset + k * pitch)
            ys.append(y)
    positions = jnp.stack([jnp.stack(xs), jnp.stack(ys)], axis=-1)
    ceiling = d2 - (R + (len(rows) - 1) * rise) - R
    return positions, jnp.stack([d1, d2]), ceiling


def _check_stack_clearance(d0, R, n_granules) -> None:
    """ValueError if the stack's upper granules cannot rest in the groove of
    the two below: their centres `2 R + d0` apart must be within `4 R`."""
    d = _concrete(d0)
    if d is not None and d > 2 * R:
        raise ValueError(
            f"d0 = {float(d)} m is too wide for the {n_granules}-granule stack: the "
            f"upper granules rest on two below them only for d0 <= 2 R = {2 * R} m"
        )


def _check_stack_ceiling(ceiling, layout, n_granules, dv) -> None:
    """ValueError if a reading leaves the top row above the ceiling."""
    c = _concrete(ceiling)
    if c is not None and c < 0:
        raise ValueError(
            f"dv = {float(_concrete(dv))} m is too small for layout {layout!r} of the "
            f"{n_granules}-granule stack: its top row would overlap the ceiling by "
            f"{-float(c):.3e} m (the container is the 'groove' reading's)"
        )


def paper_scene(
    n_granules: int, config: int = 1, *, d0=None, dv=None, layout=None, **kwargs
) -> Scene:
    """One of the paper's PS + PID scenes (Sect. 2, Tables 1-4; docs/paper_reading.md).

    Args:
        n_granules: 0 (the PID-less PS of mass M = 20 kg), 1, 2 (1D), 3, 5, 8 (2D).
        config: initial topology: 1-3 for one granule, 1-6 for two granules,
            1 for the 3-, 5- and 8-granule stacks.
        d0: clearance [m] (default Table 3 / Table 4); may be a JAX scalar, so
            that sweeps vmap and differentiate over it.
        dv: gap between the top row and the ceiling [m] (2D stacks only); with
            `d0` it sizes the container, `d2 = 2 R + (levels - 1) h + dv`.
        layout: reading of the stacks' missing figure (2D stacks only; one of
            `pidjax._scene.STACK_LAYOUTS`, default "groove";
            docs/paper_reading.md#stacks).
            Every reading has Table 4's container, `d1 = 2 R n0 + (n0 - 1) d0`
            (n0 granules in the bottom row) and `d2` above with the groove row
            spacing `h = sqrt((2R)^2 - ((2R + d0)/2)^2)`; every row is centred
            along x, the bottom row touches the floor, nothing overlaps.
            "groove": the bottom row touches both side walls, `d0` between
            neighbours in a row, each upper granule in the groove of the two
            below it (touching both), `dv` to the ceiling. "touching": the
            granules of a row touch each other, the bottom row's free length
            `(n0 - 1) d0` split equally between the side walls, each upper
            granule in the groove of two touching ones (rows `sqrt(3) R`
            apart); the ceiling gap is less than `dv`, by `(levels - 1)
            (sqrt(3) R - h)`. "lattice": every pair of neighbours `d0` apart,
            across rows too (the rows of "groove", rows `(sqrt(3)/2)
            (2R + d0)` apart); the ceiling gap is less than `dv`, by
            `(levels - 1) ((sqrt(3)/2) (2R + d0) - h)`.
        **kwargs: material and PS constants passed on to `custom_scene`
            (`E`, `nu`, `alpha_n`, `mu`, `k_s`, `M`, `K`, `C`, `wall`).

    Returns:
        A `Scene1D` (n_granules <= 2) or `Scene2D`.

    Raises:
        ValueError: for an unknown granule count, config or layout, a layout
            for a 1D scene, or bad values.

    Example:
        >>> import pidjax
        >>> pidjax.paper_scene(1, config=2).positions.tolist()  # touching +x wall
        [0.0344]
    """
    if layout is not None and n_granules not in _TABLE4:
        raise ValueError(
            f"layout: only the 2D stacks (3, 5, 8 granules) have a layout reading, "
            f"got layout={layout!r} for {n_granules} granule(s)"
        )
    if n_granules == 0:
        if d0 is not None or dv is not None:
            raise ValueError("d0, dv: the PID-less scene has no container")
        # No granules: a 1D scene with empty arrays and a nominal container.
        return custom_scene(
            jnp.zeros((0,)), jnp.zeros((0,)), jnp.zeros((0,)), 1.0, **kwargs
        )
    if n_granules in (1, 2):
        if dv is not None:
            raise ValueError(f"dv: the {n_granules}-granule PID is 1D and has no ceiling")
        m, R, d0_default = _TABLE3[n_granules]
        d0 = d0_default if d0 is None else d0
        _check_scalar("d0", d0)
        _check_finite_positive("d0", d0)
        d0 = _as_f(d0)
        gaps_table = ONE_GRANULE_GAPS if n_granules == 1 else TWO_GRANULE_GAPS
        if config not in gaps_table:
            raise ValueError(
                f"config must be one of {sorted(gaps_table)} for {n_granules} "
                f"granule(s), got {config!r}"
            )
        gaps = [g * d0 for g in gaps_table[config]]
        if n_granules == 1:
            # Table 3: d1 = 2R + 2 d0 for every config.
            positions = jnp.stack([gaps[0] + R])
            length = 2 * R + gaps[0] + gaps[1]
        else:
            # Table 3: d1 = 4R + d0; the free length along x is exactly d0.
            positions = jnp.stack([gaps[0] + R, gaps[0] + 3 * R + gaps[1]])
            length = 4 * R + gaps[0] + gaps[1] + gaps[2]
        if _concrete(d0) is None:
            # A traced d0 = 0 (refused above when concrete) would touch both
            # walls with no overlap, which the run-time layout check allows:
            # a NaN container makes `simulate`'s check name it instead.
            length = jnp.where(d0 == 0, jnp.nan, length)
        return custom_scene(positions, R, m, length, **kwargs)
    if n_granules in _TABLE4:
        if config != 1:
            raise ValueError(
                f"config must be 1 for the {n_granules}-granule stack, got {config!r}"
            )
        layout = "groove" if layout is None else layout
        if not isinstance(layout, str) or layout not in STACK_LAYOUTS:
            raise ValueError(
                f"layout must be one of {', '.join(map(repr, STACK_LAYOUTS))}, "
                f"got {layout!r}"
            )
        m, R, d0_default, dv_default, rows = _TABLE4[n_granules]
        d0 = d0_default if d0 is None else d0
        dv = dv_default if dv is None else dv
        for name, value in (("d0", d0), ("dv", dv)):
            _check_scalar(name, value)
            _check_finite_positive(name, value)
        _check_stack_clearance(d0, R, n_granules)
        positions, size, ceiling = _stack_layout(R, _as_f(d0), _as_f(dv), rows, layout)
        _check_stack_ceiling(ceiling, layout, n_granules, dv)
        if _concrete(d0) is None or _concrete(dv) is None:  # as for 1 and 2 granules
            bad = (_as_f(d0) == 0) | (_as_f(dv) == 0)
            if layout != "groove":  # a traced dv too small for the reading
                bad = bad | (ceiling < 0)
            size = jnp.where(bad, jnp.nan, size)
        return custom_scene(positions, R, m, size, **kwargs)
    raise ValueError(f"n_granules must be one of 0, 1, 2, 3, 5, 8; got {n_granules!r}")


def sweep_scenes(granules, configs, d0s, dvs):
    """The `(coords, scene)` list of a paper study: configs x d0 x dv.

    Args:
        granules: granule count of `paper_scene` (0: the PS alone).
        configs: initial topologies (Config numbers).
        d0s, dvs: clearances and ceiling gaps [m], or None (the paper's).

    Returns:
        A list of `(coords, paper_scene(granules, config, d0=d0, dv=dv))` in
        the order configs, then d0, then dv, for `pidjax.sweep`; `coords`
        holds the values given (`config`, `d0`, `dv`), and `sweep` adds the
        label and the scene's physical constants, as for any other caller.
    """
    entries = []
    for c in configs:
        for d0 in d0s or [None]:
            for dv in dvs or [None]:
                coords = {"config": c} if granules > 0 else {}  # no PID: no topology
                if d0 is not None:
                    coords["d0"] = d0
                if dv is not None:
                    coords["dv"] = dv
                entries.append((coords, paper_scene(granules, c, d0=d0, dv=dv)))
    return entries
