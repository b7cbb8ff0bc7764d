"""The paper's scenes: the PS + PID topologies of Sect. 2, Tables 3 and 4.

One and two granules in a 1D container (Table 3, Configs 1-3 and 1-6), and
the 3-, 5- and 8-granule stacks in a 2D container (Table 4), with the readings
of the stacks' missing figure (docs/paper_reading.md#initial-topologies).
Every scene is built by `custom_scene`, which validates it.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._scene import (
    Scene,
    _as_f,
    _check_finite_positive,
    _check_scalar,
    _concrete,
    custom_scene,
)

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
            `pidjax._paper.STACK_LAYOUTS`, default "groove";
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
