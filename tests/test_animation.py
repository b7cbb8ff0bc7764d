"""`pidjax.plotting.animate`: frames written, bounded, and granules drawn where they are."""

import math

import numpy as np
import pytest
from PIL import Image
from scipy.integrate import cumulative_trapezoid

import pidjax
from pidjax.plotting import animate, frame_indices


@pytest.fixture(scope="module")
def sol_1d():
    # Two granules, Config 3 (touching), 1 kN: they move apart and hit the walls.
    return pidjax.simulate(pidjax.paper_scene(2, 3), F0=1e3, t_end=0.5)


def _check_artists(anim, sol):
    """Every frame's circles and container sit where the Solution says (in mm)."""
    scene = sol.scene
    pos = 1e3 * np.asarray(sol.positions)
    z = 1e3 * np.asarray(sol.z)
    radii = 1e3 * np.asarray(scene.radii)
    for k in range(len(anim)):
        anim.update(k)
        j = anim.frame_indices[k]
        assert anim.container.get_x() == pytest.approx(z[j], rel=0, abs=1e-12)
        for g, c in enumerate(anim.granules):
            if scene.ndim == 1:
                want = (pos[j, g], radii.max())  # centres on the channel's mid-line
            else:
                want = tuple(pos[j, g])
            assert c.center == pytest.approx(want, rel=0, abs=1e-12)
            assert c.radius == pytest.approx(radii[g], rel=1e-15)


def test_gif_frames_and_positions_1d(sol_1d, tmp_path):
    path = tmp_path / "a.gif"
    anim = animate(sol_1d, path, max_frames=25)
    n = np.asarray(sol_1d.ts).size  # 1001 samples at 2 kHz over 0.5 s
    stride = math.ceil(n / 25)
    assert list(anim.frame_indices) == list(range(0, n, stride))
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert im.n_frames == len(anim) == 25
    _check_artists(anim, sol_1d)
    # The container moves with the PS: its first and largest displacement differ.
    xs = []
    for k in range(len(anim)):
        anim.update(k)
        xs.append(anim.container.get_x())
    assert np.ptp(xs) > 0.1  # mm


def test_window_and_html(sol_1d, tmp_path):
    path = tmp_path / "a.html"
    anim = animate(sol_1d, path, t_span=(0.1, 0.11), max_frames=1000)
    t = np.asarray(sol_1d.ts)[anim.frame_indices]
    assert t[0] == pytest.approx(0.1) and t[-1] == pytest.approx(0.11)
    assert len(anim) == 21  # every sample: the window holds fewer than max_frames
    text = path.read_text()
    assert text.startswith("<!DOCTYPE html>") and "data:image/gif;base64," in text
    assert "data:image/gif;base64," in anim._repr_html_()


@pytest.mark.slow  # a 2D solve of its own (~20 s); .ci/run runs it
def test_positions_2d(tmp_path):
    scene = pidjax.custom_scene(
        [[0.02, 0.02], [0.06, 0.05]],
        0.015,
        0.1,
        (0.08, 0.07),
        velocities=[[0.3, 0.2], [0, 0]],
    )
    sol = pidjax.simulate(scene, F0=2e3, t_end=0.2)
    anim = animate(sol, tmp_path / "b.gif", max_frames=12)
    with Image.open(tmp_path / "b.gif") as im:
        assert im.n_frames == 12
    _check_artists(anim, sol)
    # Spokes: rim at the rotation angle, the integral of the spin (scipy's trapezoid).
    theta = cumulative_trapezoid(
        np.asarray(sol.spins), np.asarray(sol.ts), axis=0, initial=0
    )
    assert np.ptp(theta) > 0.1  # the granules do turn [rad]
    for k in (0, 5, 11):
        anim.update(k)
        j = anim.frame_indices[k]
        for g, line in enumerate(anim.spokes):
            (x0, x1), (y0, y1) = line.get_data()
            r = 1e3 * float(sol.scene.radii[g])
            assert (x0, y0) == pytest.approx(tuple(1e3 * np.asarray(sol.positions[j, g])))
            assert x1 - x0 == pytest.approx(r * np.cos(theta[j, g]), abs=1e-9)
            assert y1 - y0 == pytest.approx(r * np.sin(theta[j, g]), abs=1e-9)


def test_frame_indices_bounded():
    for n, m in [(20001, 150), (10, 150), (151, 150), (1, 1)]:
        idx = frame_indices(n, max_frames=m)
        assert len(idx) <= m and idx[0] == 0 and np.all(np.diff(idx) > 0)
        assert idx[-1] >= n - math.ceil(n / m)  # reaches the end within one stride
    with pytest.raises(ValueError, match="max_frames"):
        frame_indices(10, max_frames=0)
    with pytest.raises(ValueError, match="t_span"):
        frame_indices(10, ts=np.arange(10.0), t_span=(20.0, 30.0))
    with pytest.raises(ValueError, match=r"\.gif or \.html"):
        animate(None, "x.mp4")
