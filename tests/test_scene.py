"""Scenes: validation of `custom_scene` / `paper_scene`, and the paper's topologies.

Truths: Tables 3-4 of the paper and docs/paper_reading.md#initial-topologies (gap
triples, stack layout), derived again here in numpy from R, d0 and dv.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from _helpers import M_PS, M_TOTAL, fs_for, paper_run

import pidjax

R1, M1, D01 = 33.2e-3, 1.2, 0.4e-3
R2, M2, D02 = 26.3e-3, 0.6, 6.0e-3


def _model(scene):
    shock = pidjax.HalfSineShock(F0=jnp.asarray(5e3), t0=jnp.asarray(1e-3))
    return pidjax.make_model(scene, shock)


# --------------------------------------------------------------------------
# 8. Validation


def _ok1d(**overrides):
    """A valid 1D scene's arguments (one granule, Config 1), with overrides."""
    kw = dict(positions=[R1 + D01], radii=R1, masses=M1, container=2 * R1 + 2 * D01)
    kw.update(overrides)
    return kw


def _ok2d(**overrides):
    kw = dict(
        positions=[[0.02, 0.02], [0.06, 0.02]],
        radii=0.01,
        masses=0.1,
        container=(0.1, 0.05),
    )
    kw.update(overrides)
    return kw


def _call(kw):
    kw = dict(kw)
    return pidjax.custom_scene(
        kw.pop("positions"), kw.pop("radii"), kw.pop("masses"), kw.pop("container"), **kw
    )


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    "overrides, match",
    [
        # Non-finite or non-positive radius, mass, container, M, K, E.
        (dict(radii=-R1), "radii must be positive"),
        (dict(radii=0.0), "radii must be positive"),
        (dict(radii=NAN), "radii must be finite"),
        (dict(masses=-1.0), "masses must be positive"),
        (dict(masses=INF), "masses must be finite"),
        (dict(container=-0.1), "container must be positive"),
        (dict(container=NAN), "container must be finite"),
        (dict(M=0.0), "M must be positive"),
        (dict(M=-20.0), "M must be positive"),
        (dict(M=INF), "M must be finite"),
        (dict(K=-8e4), "K must be positive"),
        (dict(K=NAN), "K must be finite"),
        (dict(E=0.0), "E must be positive"),
        (dict(E=INF), "E must be finite"),
        (dict(C=-1.0), "C must be non-negative"),
        (dict(alpha_n=-1e-3), "alpha_n must be non-negative"),
        (dict(mu=NAN), "mu must be finite"),
        (dict(k_s=-1.0), "k_s must be non-negative"),
        # Poisson's ratio in (-1, 0.5).
        (dict(nu=0.5), r"nu must be finite and in \(-1, 0.5\)"),
        (dict(nu=0.7), r"nu must be finite and in \(-1, 0.5\)"),
        (dict(nu=-1.0), r"nu must be finite and in \(-1, 0.5\)"),
        (dict(nu=NAN), r"nu must be finite and in \(-1, 0.5\)"),
        # Non-finite layout.
        (dict(positions=[NAN]), "positions must be finite"),
        (dict(velocities=[INF]), "velocities must be finite"),
        # Shapes.
        (dict(radii=[R1, R1]), r"radii must be a scalar or shape \(1,\)"),
        (dict(masses=[M1, M1]), r"masses must be a scalar or shape \(1,\)"),
        (dict(velocities=[0.0, 0.0]), "velocities must have the shape of positions"),
        (dict(spins=[0.0]), "a 1D scene has no rotation"),
        # Mixed 1D/2D: positions (N,) with a (d1, d2) container.
        (dict(container=(0.1, 0.1)), r"mixed 1D/2D"),
        # Layout.
        (dict(positions=[R1 - 1e-4]), "outside the container along x"),
        (dict(positions=[R1 + 2 * D01 + 1e-4]), "outside the container along x"),
        # Total granule mass >= M.
        (dict(M=M1), "total granule mass"),
        (dict(M=1.0), "total granule mass"),
        # Overdamped PS: C^2 >= 4 K m_ps (m_ps = 18.8 kg: C >= 2452.3 N s/m).
        (dict(C=2 * np.sqrt(8e4 * M_PS) + 1e-6), "critically or over-damped"),
        (dict(C=1e5), "critically or over-damped"),
    ],
)
def test_custom_scene_1d_validation(overrides, match):
    with pytest.raises(ValueError, match=match):
        _call(_ok1d(**overrides))


def test_custom_scene_just_underdamped_is_accepted():
    scene = _call(_ok1d(C=2 * np.sqrt(8e4 * M_PS) * (1 - 1e-9)))
    assert float(scene.ps.m) == pytest.approx(M_PS, rel=1e-14)


@pytest.mark.parametrize(
    "overrides, match",
    [
        # Mixed 1D/2D: positions (N, 2) with a scalar container, or (N, 3).
        (dict(container=0.1), r"mixed 1D/2D"),
        (dict(container=(0.1, 0.05, 0.05)), r"mixed 1D/2D"),
        (dict(positions=[[0.02, 0.02, 0.0]]), r"positions must have shape \(N,\) for 1D"),
        (dict(positions=np.zeros((1, 2, 2)) + 0.02), r"positions must have shape"),
        (dict(velocities=[0.0, 0.0]), "velocities must have the shape of positions"),
        (dict(spins=[0.0, 0.0, 0.0]), r"spins must have shape \(2,\)"),
        (dict(spins=[0.0, NAN]), "spins must be finite"),
        # Overlapping granules.
        (dict(positions=[[0.02, 0.02], [0.0399, 0.02]]), "granules 0 and 1 overlap"),
        (dict(positions=[[0.02, 0.02], [0.025, 0.025]]), "granules 0 and 1 overlap"),
        # Outside the box, along x and along y.
        (
            dict(positions=[[0.02, 0.02], [0.0951, 0.02]]),
            "granule 1 .* outside the container along x",
        ),
        (
            dict(positions=[[0.02, 0.0099], [0.06, 0.02]]),
            "granule 0 .* outside the container along y",
        ),
        (
            dict(positions=[[0.02, 0.02], [0.06, 0.0401]]),
            "granule 1 .* outside the container along y",
        ),
        (dict(container=(0.1, -0.05)), "container must be positive"),
        (dict(masses=[0.1, 19.95]), "total granule mass"),
    ],
)
def test_custom_scene_2d_validation(overrides, match):
    with pytest.raises(ValueError, match=match):
        _call(_ok2d(**overrides))


def test_touching_granules_and_walls_are_accepted():
    # Zero overlap is legal: granules against each other and against walls.
    scene = _call(_ok2d(positions=[[0.01, 0.01], [0.03, 0.01]]))
    assert scene.n_granules == 2 and scene.ndim == 2
    ov = np.asarray(_model(scene).overlaps(_model(scene).initial_state()))
    assert np.max(ov) == pytest.approx(0.0, abs=1e-17)


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((4,), {}, "n_granules must be one of 0, 1, 2, 3, 5, 8"),
        ((-1,), {}, "n_granules must be one of"),
        ((1, 4), {}, r"config must be one of \[1, 2, 3\]"),
        ((1, 0), {}, "config must be one of"),
        ((2, 7), {}, r"config must be one of \[1, 2, 3, 4, 5, 6\]"),
        ((3, 2), {}, "config must be 1 for the 3-granule stack"),
        ((8, 3), {}, "config must be 1 for the 8-granule stack"),
        ((1,), dict(d0=-1e-3), "d0 must be positive"),
        ((2,), dict(d0=NAN), "d0 must be finite"),
        ((5,), dict(dv=0.0), "dv must be positive"),
        ((1,), dict(dv=1e-3), "has no ceiling"),
        ((0,), dict(d0=1e-3), "the PID-less scene has no container"),
        ((1,), dict(E=-1.0), "E must be positive"),
        ((3,), dict(nu=0.5), "nu must be finite"),
        ((1,), dict(C=1e4), "critically or over-damped"),
    ],
)
def test_paper_scene_validation(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        pidjax.paper_scene(*args, **kwargs)


# --------------------------------------------------------------------------
# 9. Paper topologies (Table 3-4, docs/paper_reading.md#initial-topologies)


def test_pidless_scene():
    s = pidjax.paper_scene(0)
    assert s.n_granules == 0 and s.ndim == 1
    assert float(s.ps.m) == M_TOTAL


@pytest.mark.parametrize("config, gaps", [(1, (1, 1)), (2, (2, 0)), (3, (0, 2))])
def test_one_granule_configs(config, gaps):
    s = pidjax.paper_scene(1, config)
    assert isinstance(s, pidjax.Scene1D)
    assert float(s.length) == pytest.approx(67.2e-3, abs=1e-15)  # Table 3, all configs
    x = float(s.positions[0])
    assert x - R1 == pytest.approx(gaps[0] * D01, abs=1e-15)
    assert 67.2e-3 - x - R1 == pytest.approx(gaps[1] * D01, abs=1e-15)
    assert float(s.radii[0]) == R1 and float(s.masses[0]) == M1
    assert float(s.ps.m) == pytest.approx(M_PS, rel=1e-14)
    np.testing.assert_array_equal(s.velocities, 0.0)


# docs/paper_reading.md#two-granules: (left wall | between | right wall) in units of d0.
TWO_GAPS = {
    1: (0.0, 1.0, 0.0),
    2: (0.0, 0.5, 0.5),
    3: (0.5, 0.5, 0.0),
    4: (0.5, 0.0, 0.5),
    5: (0.0, 0.0, 1.0),
    6: (1.0, 0.0, 0.0),
}


@pytest.mark.parametrize("config", sorted(TWO_GAPS))
def test_two_granule_configs(config):
    s = pidjax.paper_scene(2, config)
    d1 = float(s.length)
    assert d1 == pytest.approx(111.2e-3, abs=1e-15)  # Table 3: 4R + d0
    x1, x2 = (float(v) for v in s.positions)
    measured = (x1 - R2, x2 - x1 - 2 * R2, d1 - x2 - R2)
    np.testing.assert_allclose(
        measured, np.array(TWO_GAPS[config]) * D02, rtol=0, atol=1e-15
    )
    assert float(s.ps.m) == pytest.approx(M_PS, rel=1e-14)


def test_two_granule_mirror_configs():
    # Configs 2/3 and 5/6 are mirror images; 1 and 4 are symmetric.
    for a, b in ((2, 3), (5, 6), (1, 1), (4, 4)):
        pa, pb = (
            np.asarray(pidjax.paper_scene(2, a).positions),
            np.asarray(pidjax.paper_scene(2, b).positions),
        )
        np.testing.assert_allclose(pa, (111.2e-3 - pb)[::-1], rtol=0, atol=1e-15)


# Table 4: (m, R, d0, dv, rows); docs/paper_reading.md#stacks sizes (d1, d2) [m] to 0.05 mm.
TABLE4 = {
    3: (0.4, 23.0e-3, 7.0e-3, 11.4e-3, (2, 1), (99.0e-3, 95.0e-3)),
    5: (0.24, 19.4e-3, 7.0e-3, 29.9e-3, (3, 2), (130.4e-3, 100.0e-3)),
    8: (0.15, 16.6e-3, 5.0e-3, 22.6e-3, (3, 2, 3), (109.6e-3, 110.1e-3)),
}


def _stack_reference(R, d0, dv, rows):
    """Stack layout derived again: rows along x, each upper granule in a groove."""
    pitch = 2 * R + d0
    rise = np.sqrt((2 * R) ** 2 - (pitch / 2) ** 2)
    pos = []
    for level, count in enumerate(rows):
        x_first = R + (rows[0] - count) * pitch / 2
        pos += [(x_first + k * pitch, R + level * rise) for k in range(count)]
    d1 = rows[0] * 2 * R + (rows[0] - 1) * d0
    d2 = 2 * R + (len(rows) - 1) * rise + dv
    return np.array(pos), d1, d2, rise


@pytest.mark.parametrize("n", sorted(TABLE4))
def test_stack_geometry(n):
    m, R, d0, dv, rows, (d1_tab, d2_tab) = TABLE4[n]
    s = pidjax.paper_scene(n)
    assert isinstance(s, pidjax.Scene2D) and s.n_granules == n
    d1, d2 = (float(v) for v in s.size)
    assert d1 == pytest.approx(d1_tab, abs=0.05e-3)
    assert d2 == pytest.approx(d2_tab, abs=0.05e-3)
    pos_ref, d1_ref, d2_ref, rise = _stack_reference(R, d0, dv, rows)
    assert d1 == pytest.approx(d1_ref, rel=1e-14) and d2 == pytest.approx(d2_ref, rel=1e-14)
    # Row spacing of docs/paper_reading.md#stacks: 37.6, 31.32, 27.16 mm.
    assert rise == pytest.approx({3: 37.6e-3, 5: 31.32e-3, 8: 27.16e-3}[n], abs=0.01e-3)
    # Same granules, in any order.
    pos = np.asarray(s.positions)
    key = lambda p: np.lexsort((p[:, 0], np.round(p[:, 1], 9)))  # noqa: E731
    np.testing.assert_allclose(pos[key(pos)], pos_ref[key(pos_ref)], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(s.radii, R)
    np.testing.assert_array_equal(s.masses, m)
    assert float(s.ps.m) == pytest.approx(M_PS, rel=1e-12)  # 6 % mass ratio
    np.testing.assert_array_equal(s.spins, 0.0)


@pytest.mark.parametrize("n", sorted(TABLE4))
def test_stack_contacts_at_zero_overlap(n):
    m, R, d0, dv, rows, _ = TABLE4[n]
    s = pidjax.paper_scene(n)
    pos = np.asarray(s.positions)
    d1, d2 = (float(v) for v in s.size)
    # Independent distances: every touching pair at exactly 2R, the others apart.
    dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    iu = np.triu_indices(n, 1)
    gaps = dist[iu] - 2 * R
    touching = np.abs(gaps) < 1e-12
    # Rows of d0: neighbours in a row d0 apart.
    n_touch = sum(2 * (rows[k + 1]) for k in range(len(rows) - 1))
    if n == 8:  # the top row's end granules sit on one middle granule each
        n_touch = 4 + 4
    assert touching.sum() == n_touch
    assert np.max(np.abs(gaps[touching])) < 1e-15
    assert np.all(gaps[~touching] >= d0 - 1e-15)
    np.testing.assert_allclose(np.sort(gaps[~touching])[: rows[0] - 1], d0, atol=1e-15)
    # The model sees the same: no overlap anywhere, zero at the touching pairs.
    model = _model(s)
    ov = np.asarray(model.overlaps(model.initial_state()))
    assert ov.max() <= 1e-15
    assert np.sum(np.abs(ov) < 1e-15) >= n_touch
    # Walls: bottom row on the floor; side walls touched by the bottom row (and
    # the 8-granule top row); top row dv below the ceiling.
    bottom = np.isclose(pos[:, 1], R, atol=1e-15)
    assert bottom.sum() == rows[0]
    assert np.min(pos[:, 0] - R) == pytest.approx(0.0, abs=1e-15)
    assert np.min(d1 - pos[:, 0] - R) == pytest.approx(0.0, abs=1e-15)
    assert np.min(d2 - pos[:, 1] - R) == pytest.approx(dv, abs=1e-15)


def test_paper_scene_d0_dv_override():
    s = pidjax.paper_scene(3, d0=10e-3, dv=5e-3)
    pos_ref, d1_ref, d2_ref, _ = _stack_reference(23.0e-3, 10e-3, 5e-3, (2, 1))
    np.testing.assert_allclose(s.size, [d1_ref, d2_ref], rtol=1e-14)
    s1 = pidjax.paper_scene(1, 2, d0=1e-3)
    assert float(s1.length) == pytest.approx(2 * R1 + 2e-3, rel=1e-14)
    assert float(s1.positions[0]) == pytest.approx(R1 + 2e-3, rel=1e-14)


def test_1d_scenes_have_no_spin_and_no_friction_channel():
    for n, c in ((1, 1), (2, 3)):
        s = pidjax.paper_scene(n, c)
        assert isinstance(s, pidjax.Scene1D) and not hasattr(s, "spins")
        y = _model(s).initial_state()
        assert isinstance(y, pidjax.State1D)
        assert not hasattr(y, "W_f") and not hasattr(y, "spin")
    y2 = _model(pidjax.paper_scene(3)).initial_state()
    assert hasattr(y2, "W_f") and y2.spin.shape == (3,)
    # A 1D run: no spins, a zero friction channel, and velocities along x only.
    sol = paper_run(1, 1, F0=5e3, t_end=0.05, fs=fs_for(0.05))
    assert sol.spins is None
    np.testing.assert_array_equal(sol.ledger.W_f, 0.0)
    assert sol.positions.shape == (4001, 1)
