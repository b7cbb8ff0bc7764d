"""The readings of the 2D stacks' layout: `paper_scene(n, layout=...)`.

Truths: Table 4 of the paper, the geometry of docs/paper_reading.md#stacks
derived again here in numpy, hand-computed positions, and mirror symmetry.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _helpers import M_PS

import pidjax

# Table 4: (m, R, d0, dv, rows), and its rounded (d1, d2) [m].
TABLE4 = {
    3: (0.4, 23.0e-3, 7.0e-3, 11.4e-3, (2, 1), (99.0e-3, 95.0e-3)),
    5: (0.24, 19.4e-3, 7.0e-3, 29.9e-3, (3, 2), (130.4e-3, 100.0e-3)),
    8: (0.15, 16.6e-3, 5.0e-3, 22.6e-3, (3, 2, 3), (109.6e-3, 110.1e-3)),
}
ALTERNATIVES = ("touching", "lattice")
# Neighbour pairs of the stacks: in-row neighbours, and each upper granule on
# the two below it (one for the ends of the 8-granule top row).
NEIGHBOUR_PAIRS = {3: 1 + 2, 5: 2 + 1 + 4, 8: 2 + 1 + 2 + 4 + 4}


def _container(R, d0, dv, rows):
    """Table 4's container from R, d0, dv: the groove reading's formula."""
    h = np.sqrt((2 * R) ** 2 - ((2 * R + d0) / 2) ** 2)
    return rows[0] * 2 * R + (rows[0] - 1) * d0, 2 * R + (len(rows) - 1) * h + dv


def _gaps(pos, R):
    """Surface gaps [m] of every granule pair."""
    dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    return dist[np.triu_indices(len(pos), 1)] - 2 * R


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((1,), dict(layout="groove"), "layout: only the 2D stacks .* for 1 granule"),
        ((2, 4), dict(layout="touching"), "layout: only the 2D stacks"),
        ((0,), dict(layout="lattice"), "layout: only the 2D stacks"),
        ((3,), dict(layout="tight"), "layout must be one of 'groove', 'touching', "
                                     "'lattice', got 'tight'"),
        ((5,), dict(layout=2), "layout must be one of .* got 2"),
        ((3,), dict(layout="lattice", dv=1e-3),
         "dv = 0.001 m is too small for layout 'lattice' of the 3-granule stack"),
        ((8,), dict(layout="touching", dv=1e-3), "too small for layout 'touching'"),
    ],
)  # fmt: skip
def test_layout_validation(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        pidjax.paper_scene(*args, **kwargs)


@pytest.mark.parametrize("n", sorted(TABLE4))
def test_default_layout_is_groove(n):
    a, b = pidjax.paper_scene(n), pidjax.paper_scene(n, layout="groove")
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.size, b.size)


@pytest.mark.parametrize("layout", ALTERNATIVES)
@pytest.mark.parametrize("n", sorted(TABLE4))
def test_layout_keyword_moves_granules_not_container(n, layout):
    groove, other = pidjax.paper_scene(n), pidjax.paper_scene(n, layout=layout)
    np.testing.assert_array_equal(other.size, groove.size)
    moved = np.max(np.abs(np.asarray(other.positions) - np.asarray(groove.positions)))
    assert moved > 1e-3  # metres: the readings differ by millimetres


@pytest.mark.parametrize("layout", ("groove",) + ALTERNATIVES)
@pytest.mark.parametrize("n", sorted(TABLE4))
def test_layout_fits_table4_without_overlap(n, layout):
    m, R, d0, dv, rows, (d1_tab, d2_tab) = TABLE4[n]
    s = pidjax.paper_scene(n, layout=layout)
    assert isinstance(s, pidjax.Scene2D) and s.n_granules == n
    np.testing.assert_array_equal(s.radii, R)
    np.testing.assert_array_equal(s.masses, m)
    assert float(s.ps.m) == pytest.approx(M_PS, rel=1e-12)
    d1, d2 = (float(v) for v in s.size)
    np.testing.assert_allclose((d1, d2), _container(R, d0, dv, rows), rtol=1e-14)
    assert d1 == pytest.approx(d1_tab, abs=0.05e-3)
    assert d2 == pytest.approx(d2_tab, abs=0.05e-3)
    pos = np.asarray(s.positions)
    walls = np.concatenate([pos[:, 0] - R, d1 - pos[:, 0] - R, pos[:, 1] - R,
                            d2 - pos[:, 1] - R])  # fmt: skip
    gaps = _gaps(pos, R)
    assert walls.min() >= -1e-15 and gaps.min() >= -1e-15  # no pre-compression
    # Bottom row on the floor.
    assert np.sum(np.abs(pos[:, 1] - R) < 1e-15) == rows[0]
    # Each reading's neighbour pairs: touching (0) or d0 apart.
    near = np.sort(gaps)[: NEIGHBOUR_PAIRS[n]]
    far = np.sort(gaps)[NEIGHBOUR_PAIRS[n] :]
    if layout == "touching":
        np.testing.assert_allclose(near, 0.0, atol=1e-15)
        assert np.all(far > 1e-3)
        # The bottom row's free length (n0 - 1) d0, half at each side wall.
        side = (rows[0] - 1) * d0 / 2
        assert np.min(pos[:, 0] - R) == pytest.approx(side, abs=1e-15)
        assert np.min(d1 - pos[:, 0] - R) == pytest.approx(side, abs=1e-15)
    if layout == "lattice":
        np.testing.assert_allclose(near, d0, atol=1e-15)
        assert np.all(far > d0 + 1e-3)
        assert np.min(pos[:, 0] - R) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("layout", ("groove",) + ALTERNATIVES)
@pytest.mark.parametrize("n", sorted(TABLE4))
def test_layout_mirror_symmetric(n, layout):
    """Every reading is symmetric about x = d1 / 2: the mirror image is the
    same set of granules."""
    s = pidjax.paper_scene(n, layout=layout)
    pos = np.asarray(s.positions)
    mirror = pos * [-1, 1] + [float(s.size[0]), 0.0]
    key = lambda p: np.lexsort((np.round(p[:, 0], 12), np.round(p[:, 1], 12)))  # noqa: E731
    np.testing.assert_allclose(pos[key(pos)], mirror[key(mirror)], rtol=0, atol=1e-15)


def test_three_granule_top_positions_by_hand():
    """R = 23 mm, d0 = 7 mm, dv = 11.4 mm. Touching: the bottom pair at
    x = 26.5, 72.5 mm, the top granule above their contact at
    y = R + sqrt(3) R = 23 + 39.8372 mm. Lattice: the bottom pair at 23 and
    76 mm, the top granule 53 mm from both, y = 23 + 45.8993 mm. Ceiling gaps:
    d2 = 95.0039 mm minus y + R."""
    t = np.asarray(pidjax.paper_scene(3, layout="touching").positions)
    lat = np.asarray(pidjax.paper_scene(3, layout="lattice").positions)
    np.testing.assert_allclose(t[:2], [[26.5e-3, 23e-3], [72.5e-3, 23e-3]], atol=1e-15)
    np.testing.assert_allclose(t[2], [49.5e-3, 62.8372e-3], atol=1e-7)
    np.testing.assert_allclose(lat[:2], [[23e-3, 23e-3], [76e-3, 23e-3]], atol=1e-15)
    np.testing.assert_allclose(lat[2], [49.5e-3, 68.8993e-3], atol=1e-7)
    assert 95.0039e-3 - 62.8372e-3 - 23e-3 == pytest.approx(9.1667e-3, abs=2e-7)


@pytest.mark.parametrize("layout", ALTERNATIVES)
def test_layout_traced_d0_dv(layout):
    """vmap and grad over d0, dv: the top granule moves as the hand geometry
    says (touching: x by d0 / 2, y not; lattice: x by d0 / 2, y by sqrt(3)/2),
    and the container as Table 4's formula."""

    def top(d0, dv):
        s = pidjax.paper_scene(3, d0=d0, dv=dv, layout=layout)
        return jnp.concatenate([s.positions[2], s.size])

    jac = jax.jacfwd(top, argnums=(0, 1))(7e-3, 11.4e-3)
    R, d0 = 23e-3, 7e-3
    pitch = 2 * R + d0
    dh = (pitch / 4) / np.sqrt((2 * R) ** 2 - (pitch / 2) ** 2)  # -dh/dd0, groove
    dy = 0.0 if layout == "touching" else np.sqrt(3) / 2
    np.testing.assert_allclose(jac[0], [0.5, dy, 1.0, -dh], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(jac[1], [0.0, 0.0, 0.0, 1.0], atol=1e-15)
    d0s = jnp.array([5e-3, 7e-3, 9e-3])
    batched = jax.vmap(lambda d: top(d, 11.4e-3))(d0s)
    for d, row in zip(d0s, batched):
        np.testing.assert_allclose(row, top(float(d), 11.4e-3), rtol=1e-15, atol=0)


def test_layout_traced_dv_too_small_is_nan():
    """A traced dv the reading cannot fit (refused when concrete) gives a NaN
    container, which `simulate`'s layout check names."""
    sizes = jax.vmap(lambda dv: pidjax.paper_scene(3, dv=dv, layout="lattice").size)(
        jnp.array([1e-3, 11.4e-3])
    )
    assert np.all(np.isnan(sizes[0])) and np.all(np.isfinite(sizes[1]))
