"""Reliability: bad input is refused by name, traced bad values never pass as
results, and random valid layouts run within the energy bound.

- Validation of `custom_scene`, `paper_scene`, `simulate`, `run_lanes` and
  `sweep`: each bad value a ValueError naming the argument and the value
  (`tests/test_scene.py` and `tests/test_simulate.py` cover some; these are
  the rest). The sampling rate: what pidjax does with one too low to see the
  pulse.
- Traced bad values (inside jit, vmap, grad, where validation cannot look):
  the desired behaviour is an error (`eqx.error_if`) or a run marked failed,
  never a silent result.
- The energy ledger of a scene that does not start at rest.
- Property tests (hypothesis) over random valid 1D and 2D layouts.

The gaps found here were strict xfails naming the fix; all are fixed, and
each test's comment says what happened before.
"""

from __future__ import annotations

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _hard_helpers import (
    M_PS,
    assert_hard,
    corrected_residual,
    fs_for,
    input_energy,
    run,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import pidjax

slow = pytest.mark.slow
NAN, INF = float("nan"), float("inf")
R1, M1, D01 = 33.2e-3, 1.2, 0.4e-3


# The printed form of each bad value, as `repr` of a Python float or of a
# JAX array shows it.
_SHOWN = {NAN: "nan", INF: "inf", -INF: "-inf", -0.5: r"-0\.5", 0.0: r"0\.", 0.7: r"0\.7"}


def _raises_naming(name, value, call):
    """`call()` raises a ValueError naming the argument and showing the value."""
    with pytest.raises(ValueError) as info:
        call()
    msg = str(info.value)
    assert re.search(rf"\b{re.escape(name)}\b", msg), msg
    if value in _SHOWN or (isinstance(value, float) and np.isnan(value)):
        shown = "nan" if np.isnan(value) else _SHOWN[value]
        assert re.search(shown, msg), msg


# --------------------------------------------------------------------------
# custom_scene


def _scene1d(**kw):
    args = dict(positions=[R1 + D01], radii=R1, masses=M1, container=2 * R1 + 2 * D01)
    args.update(kw)
    return pidjax.custom_scene(
        args.pop("positions"), args.pop("radii"), args.pop("masses"),
        args.pop("container"), **args,
    )  # fmt: skip


def _scene2d(**kw):
    args = dict(
        positions=[[0.03, 0.03], [0.08, 0.05], [0.05, 0.09]],
        radii=0.02,
        masses=0.3,
        container=(0.15, 0.12),
    )
    args.update(kw)
    return pidjax.custom_scene(
        args.pop("positions"), args.pop("radii"), args.pop("masses"),
        args.pop("container"), **args,
    )  # fmt: skip


POSITIVE = ("radii", "masses", "container", "M", "K", "E")  # > 0 and finite
NON_NEGATIVE = ("C", "alpha_n", "mu", "k_s")  # >= 0 and finite


def _custom_cases():
    for name in POSITIVE:
        for bad in (NAN, INF, -INF, -0.5, 0.0):
            yield name, bad
    for name in NON_NEGATIVE:
        for bad in (NAN, INF, -INF, -0.5):
            yield name, bad
    for bad in (NAN, INF, -INF, 0.5, 0.7, -1.0, -1.5):
        yield "nu", bad


@pytest.mark.parametrize("dim", [1, 2])
@pytest.mark.parametrize("name, bad", list(_custom_cases()))
def test_custom_scene_refuses_bad_values(dim, name, bad):
    make = _scene1d if dim == 1 else _scene2d
    if name == "container":
        value = bad if dim == 1 else (0.15, bad)
    else:
        value = bad
    _raises_naming(name, bad, lambda: make(**{name: value}))


@pytest.mark.parametrize("dim", [1, 2])
@pytest.mark.parametrize("name", ["positions", "velocities", "spins"])
@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_custom_scene_refuses_non_finite_layout(dim, name, bad):
    if name == "spins" and dim == 1:
        pytest.skip("1D scenes have no spins")
    if dim == 1:
        value = {"positions": [bad], "velocities": [bad]}[name]
        _raises_naming(name, bad, lambda: _scene1d(**{name: value}))
    else:
        value = {
            "positions": [[0.03, bad], [0.08, 0.05], [0.05, 0.09]],
            "velocities": [[0.0, 0.0], [bad, 0.0], [0.0, 0.0]],
            "spins": [0.0, 0.0, bad],
        }[name]
        _raises_naming(name, bad, lambda: _scene2d(**{name: value}))


@pytest.mark.parametrize("name", ["C", "alpha_n", "mu", "k_s"])
def test_custom_scene_accepts_zero_constants(name):
    # The non-negative constants may be zero: an undamped PS, elastic
    # contacts, no friction, a friction law that never engages (tanh(0)).
    scene = _scene2d(**{name: 0.0})
    assert float(getattr(scene.ps if name == "C" else scene.material, name)) == 0.0


@pytest.mark.parametrize(
    "kw, match",
    [
        # One bad entry among good ones.
        (dict(masses=[0.3, -0.3, 0.3]), "masses must be positive"),
        (dict(radii=[0.02, 0.0, 0.02]), "radii must be positive"),
        (dict(radii=[0.02, 0.02, NAN]), "radii must be finite"),
        # Overlap and out of the box, by a little more than round-off.
        (dict(positions=[[0.03, 0.03], [0.07 - 1e-9, 0.03], [0.05, 0.09]]), "overlap"),
        (dict(positions=[[0.02 - 1e-9, 0.03], [0.08, 0.05], [0.05, 0.09]]), "outside"),
        (dict(positions=[[0.03, 0.03], [0.08, 0.05], [0.05, 0.1 + 1e-9]]), "outside"),
        # Shapes.
        (dict(radii=[0.02, 0.02]), r"radii must be a scalar or shape \(3,\)"),
        (dict(masses=np.full((3, 1), 0.3)), r"masses must be a scalar or shape \(3,\)"),
        (dict(velocities=np.zeros((3, 3))), "velocities must have the shape"),
        (dict(spins=np.zeros((3, 1))), r"spins must have shape \(3,\)"),
        (dict(container=(0.15, 0.12, 0.1)), "mixed 1D/2D"),
        (dict(container=np.full((2, 1), 0.15)), "mixed 1D/2D"),
        # Total granule mass >= M.
        (dict(M=0.85), "total granule mass"),
        (dict(masses=[0.3, 0.3, 19.4]), "total granule mass"),
    ],
)
def test_custom_scene_2d_layout_and_shapes(kw, match):
    with pytest.raises(ValueError, match=match):
        _scene2d(**kw)


def test_custom_scene_touching_within_round_off_is_accepted():
    # Zero overlap up to round-off (1e-9 R) is "no pre-compression".
    _scene2d(positions=[[0.02, 0.02], [0.06 - 1e-12, 0.02], [0.05, 0.09]])


def test_custom_scene_ragged_positions_named():
    with pytest.raises(ValueError, match="positions"):
        _scene2d(positions=[[0.03, 0.03], [0.08], [0.05, 0.09]])


# --------------------------------------------------------------------------
# paper_scene


@pytest.mark.parametrize(
    "args, kw, name, bad",
    [
        ((1, 1), dict(d0=NAN), "d0", NAN),
        ((1, 2), dict(d0=INF), "d0", INF),
        ((2, 3), dict(d0=0.0), "d0", 0.0),
        ((2, 5), dict(d0=-0.5), "d0", -0.5),
        ((3, 1), dict(d0=-INF), "d0", -INF),
        ((5, 1), dict(dv=NAN), "dv", NAN),
        ((8, 1), dict(dv=INF), "dv", INF),
        ((3, 1), dict(dv=-0.5), "dv", -0.5),
        ((1, 1), dict(E=NAN), "E", NAN),
        ((2, 1), dict(K=0.0), "K", 0.0),
        ((3, 1), dict(C=-0.5), "C", -0.5),
        ((5, 1), dict(alpha_n=INF), "alpha_n", INF),
        ((8, 1), dict(mu=-0.5), "mu", -0.5),
        ((3, 1), dict(k_s=NAN), "k_s", NAN),
        ((2, 6), dict(nu=0.7), "nu", 0.7),
        ((1, 3), dict(M=1.0), "masses", 1.0),  # 1.2 kg granule: total >= M
        ((8, 1), dict(M=1.0), "masses", 1.0),
    ],
)
def test_paper_scene_refuses_bad_values(args, kw, name, bad):
    _raises_naming(name, bad, lambda: pidjax.paper_scene(*args, **kw))


@pytest.mark.parametrize("n, config", [(1, 0), (1, 4), (2, 0), (2, 7), (3, 2), (0, 2)])
def test_paper_scene_refuses_unknown_configs(n, config):
    with pytest.raises(ValueError, match="config|no container"):
        if n == 0:
            pidjax.paper_scene(0, d0=1e-3)
        else:
            pidjax.paper_scene(n, config)


@pytest.mark.parametrize(
    "args, kw, name",
    [
        ((1, 1), dict(d0=np.array([1e-3, 2e-3])), "d0"),
        ((2, 3), dict(d0=[1e-3]), "d0"),
        ((3, 1), dict(d0=np.full((1, 1), 7e-3)), "d0"),
        ((5, 1), dict(dv=np.array([0.03, 0.03])), "dv"),
        ((1, 1), dict(E=np.array([2e11, 2e11])), "E"),
        ((3, 1), dict(mu=[0.1, 0.2]), "mu"),
    ],
)
def test_paper_scene_refuses_array_arguments(args, kw, name):
    # (d0 of shape (2,) used to turn the 1-granule scene into a Scene2D.)
    with pytest.raises(ValueError, match=rf"{name} must be a scalar, got shape"):
        pidjax.paper_scene(*args, **kw)


# --------------------------------------------------------------------------
# simulate

SCENE1 = None


def _scene1():
    global SCENE1
    if SCENE1 is None:
        SCENE1 = pidjax.paper_scene(1, 1)
    return SCENE1


def _sim_cases():
    for name in ("F0", "t0", "t_end", "fs", "tol", "entry_fraction", "dtmin"):
        for bad in (NAN, INF, -INF, -0.5, 0.0):
            yield name, bad


@pytest.mark.parametrize("name, bad", list(_sim_cases()))
def test_simulate_refuses_bad_values(name, bad):
    kw = dict(F0=100.0, t_end=0.05, fs=fs_for(0.05))
    kw[name] = bad
    _raises_naming(name, bad, lambda: pidjax.simulate(_scene1(), **kw))


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(t_end=1e-3), "must exceed the shock duration"),
        (dict(t_end=0.2, t0=0.3), "must exceed the shock duration"),
        (dict(t_end=0.0015, fs=100.0), "fewer than 2 samples"),
        (dict(solver="RK4"), "solver must be one of"),
        (dict(solver=None), "solver must be one of"),
    ],
)
def test_simulate_refuses_bad_combinations(kw, match):
    args = dict(F0=100.0, t_end=0.05, fs=fs_for(0.05))
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        pidjax.simulate(_scene1(), **args)


def test_simulate_refuses_non_scene():
    with pytest.raises(TypeError, match="scene must be a Scene1D or Scene2D"):
        pidjax.simulate("scene", F0=100.0, t_end=0.05, fs=fs_for(0.05))


@pytest.mark.parametrize("name", ["F0", "t0", "t_end", "fs", "tol", "dtmin"])
def test_simulate_refuses_array_arguments(name):
    # (An F0 or t0 of shape (2,) used to fail later in a broadcasting error
    # that named neither.)
    kw = dict(F0=100.0, t_end=0.05, fs=fs_for(0.05))
    kw[name] = np.array([1.0, 2.0]) * (kw.get(name) or 1e-3)
    with pytest.raises(ValueError, match=rf"{name} must be a scalar, got shape \(2,\)"):
        pidjax.simulate(_scene1(), **kw)


@pytest.mark.parametrize("name, bad", [("tol", 1.0), ("tol", 5.0), ("entry_fraction", 1.5)])
def test_simulate_refuses_fractions_above_one(name, bad):
    kw = dict(F0=100.0, t_end=0.05, fs=fs_for(0.05), **{name: bad})
    with pytest.raises(ValueError, match=rf"{name} must be below 1 .*got {bad}"):
        pidjax.simulate(_scene1(), **kw)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, None, "10"])
def test_simulate_refuses_bad_max_steps(bad):
    # (0, -1, 2.5 used to fail inside diffrax, after compiling.)
    with pytest.raises(ValueError, match=r"max_steps must be a positive integer"):
        pidjax.simulate(_scene1(), F0=100.0, t_end=0.05, fs=fs_for(0.05), max_steps=bad)


@pytest.mark.parametrize(
    "adjoint", [None, pytest.param("forward", marks=pytest.mark.slow)]
)  # the forward-mode case compiles a program of its own (.ci/run runs it)
def test_a_run_out_of_steps_raises_and_names_it(adjoint):
    # F0 = 5 kN over 0.05 s takes hundreds of steps; 20 cannot reach t_end.
    kw = dict(F0=5e3, t_end=0.05, fs=fs_for(0.05), max_steps=20)
    if adjoint:
        kw["adjoint"] = adjoint
    with pytest.raises(RuntimeError, match=r"simulate failed: max_steps_reached after"):
        pidjax.simulate(_scene1(), **kw)
    sol = pidjax.simulate(_scene1(), throw=False, **kw)
    assert not bool(sol.ok) and int(sol.stats.steps) <= 20


# Sampling rate. The steps do not depend on the sample times (dense output),
# so a low fs loses no accuracy, only what the series shows.


def test_sampling_rate_does_not_change_the_integration():
    # Ledger at t = 0.05 s from a run sampled at 2 kHz over 2 s and from one
    # sampled at 80 kHz over 0.05 s: the same steps, but for the last one
    # (clipped to t_end in the second; measured difference 1.4e-9 relative).
    a, _ = run(_scene1(), F0=5e3, t_end=2.0, fs=2000.0)
    b, _ = run(_scene1(), F0=5e3, t_end=0.05)
    k = 100
    assert float(a.ts[k]) == pytest.approx(0.05, abs=1e-15)
    for name in ("E_in", "E_PS", "E_PID", "W_PS", "W_vis"):
        x, y = float(getattr(a.ledger, name)[k]), float(getattr(b.ledger, name)[-1])
        assert x == pytest.approx(y, rel=1e-7, abs=1e-15), name


def test_sampling_below_the_pulse_still_integrates_it():
    # fs = 500 Hz < 1/t0: no sample falls inside the 1 ms pulse, yet E_in is
    # its closed form (the pulse is a step boundary of the controller). No
    # warning (warnings are errors here): the measures do not need the pulse
    # sampled (next test).
    sol, _ = run(_scene1(), F0=100.0, t_end=8.0, fs=500.0)
    ts = np.asarray(sol.ts)
    assert not np.any((ts > 0) & (ts < 1e-3))
    assert float(sol.ledger.E_in[-1]) == pytest.approx(
        input_energy(M_PS, F0=100.0), rel=1e-9
    )


@pytest.mark.parametrize(
    "kw, warns",
    [
        (dict(t_end=8.0, fs=500.0), False),  # 48.2 samples per PS period; fs t0 = 0.5
        (dict(t_end=0.05, fs=fs_for(0.05), t0=1e-5), False),  # fs t0 = 0.8
        (dict(t_end=10.0, fs=400.0), True),  # 38.6 per period
        (dict(t_end=40.0, fs=100.0), True),  # 9.6 per period
    ],
)
def test_sampling_rate_too_low_for_the_measures_is_flagged(kw, warns):
    # fs only sets the output grid (above), so a warning, not an error; its
    # rule is what the measures of `metrics` need: 40 samples per period of
    # the PS (10.37 Hz here: 415 Hz; measurements in `_check_run_args`). A
    # pulse with no sample inside (fs t0 < 1) is no reason to warn: E_in is
    # exact and no measure needs the pulse sampled. (The earlier expectation,
    # that fs = 500 Hz be flagged for taking no sample inside the 1 ms pulse,
    # was wrong for that reason.) Warnings are errors in this configuration,
    # so the silent cases are checked too.
    f_ps = np.sqrt(8e4 / M_PS) / (2 * np.pi)
    assert (kw["fs"] < 40 * f_ps) == warns
    if warns:
        with pytest.warns(pidjax._integrate.SamplingWarning, match=r"samples per period"):
            pidjax.simulate(_scene1(), F0=100.0, **kw)
    else:
        pidjax.simulate(_scene1(), F0=100.0, **kw)


def test_sampling_warning_in_run_lanes_and_sweep():
    with pytest.warns(pidjax._integrate.SamplingWarning, match=r"samples per period"):
        pidjax.run_lanes(_lanes(), [100.0, 200.0], t_end=10.0, fs=400.0, max_steps=20_000)
    with pytest.warns(pidjax._integrate.SamplingWarning) as record:
        _sweep(t_end=10.0, fs=400.0, F0=[100.0, 200.0, 300.0])  # 2 chunks: warned once
    assert len(record) == 1


# --------------------------------------------------------------------------
# run_lanes and sweep (validation; one compiled lane program: 2 lanes of the
# 1-granule scene, 4001 samples, max_steps 20000)

LANE_KW = dict(t_end=0.05, fs=fs_for(0.05), max_steps=20_000)


def _lanes(n=2):
    return pidjax.stack_scenes([pidjax.paper_scene(1, 1)] * n)


def _sweep(**kw):
    args = dict(progress=False, chunk_size=2, **LANE_KW)
    args.update(kw)
    scenes = args.pop("scenes", pidjax.paper_scene(1, 1))
    F0 = args.pop("F0", [5e3, 1e3])
    return pidjax.sweep(scenes, F0, **args)


def test_run_lanes_valid_baseline():
    out = pidjax.run_lanes(_lanes(), [5e3, 1e3], **LANE_KW)
    assert np.all(out["result"] == 0)
    assert np.all(out["energy_residual"] < 1e-8)


@pytest.mark.parametrize("mode", ["MAP", "pmap", ""])
def test_run_lanes_refuses_unknown_mode(mode):
    with pytest.raises(ValueError, match="mode must be"):
        pidjax.run_lanes(_lanes(), [5e3, 1e3], mode=mode, **LANE_KW)


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(F0s=[5e3, NAN]), "F0"),
        (dict(F0s=[5e3, -1e3]), "F0"),
        (dict(F0s=[5e3, 1e3, 2e3]), "F0"),  # one F0 per lane
        (dict(t_end=5e-4, fs=8e6), "t_end"),
        (dict(t_end=-1.0), "t_end"),
        (dict(fs=0.0), "fs"),
        (dict(tol=-1e-9), "tol"),
        (dict(tol=NAN), "tol"),
        (dict(solver="rk4"), "solver"),
        (dict(dtmin=-1.0), "dtmin"),
        (dict(entry_fraction=0.0), "entry_fraction"),
        (dict(F0s=[[5e3, 1e3]]), "F0"),
        (dict(t0=np.array([1e-3, 1e-3])), "t0"),
        (dict(max_steps=0), "max_steps"),
        (dict(max_steps=2.5), "max_steps"),
        (dict(pad_to=0), "pad_to"),
    ],
)
def test_run_lanes_refuses_bad_arguments(kw, name):
    args = dict(LANE_KW)
    F0s = kw.pop("F0s", [5e3, 1e3])
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        pidjax.run_lanes(_lanes(), F0s, **args)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(F0=[]), "F0 must be a non-empty list"),
        (dict(F0=[5e3, NAN]), "F0 must be a non-empty list of finite positive"),
        (dict(F0=[5e3, -1.0]), "F0 must be a non-empty list of finite positive"),
        (dict(F0=[[5e3]]), "F0 must be a non-empty list"),
        (dict(ensemble=0), "ensemble must be >= 1"),
        (dict(ensemble=-2), "ensemble must be >= 1"),
        (dict(scenes=[pidjax.paper_scene(1), pidjax.paper_scene(2)]), "one kind"),
        (dict(scenes=[pidjax.paper_scene(3), pidjax.paper_scene(5)]), "one kind"),
    ],
)
def test_sweep_refuses_bad_arguments(kw, match):
    with pytest.raises(ValueError, match=match):
        _sweep(**kw)


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(ensemble=2.5), "ensemble"),
        (dict(ensemble=2, scale=NAN), "scale"),
        (dict(chunk_size=-1), "chunk_size"),
        (dict(t_end=-1.0), "t_end"),
        (dict(fs=NAN), "fs"),
        (dict(tol=NAN), "tol"),
        (dict(scenes=[1.0, 2.0]), "scenes"),
        (dict(ensemble=2, scale=-1e-10), "scale"),
        (dict(chunk_size=2.5), "chunk_size"),
        (dict(max_steps=0), "max_steps"),
        (dict(solver="rk4"), "solver"),
        (dict(t0=0.1), "t_end"),  # t_end = 0.05 s < t0
        (dict(scenes=[]), "scenes"),
    ],
)
def test_sweep_refuses_bad_arguments_by_name(kw, name):
    with pytest.raises((ValueError, TypeError), match=name):
        _sweep(**kw)


# --------------------------------------------------------------------------
# Traced bad values: an optimiser drives a parameter out of range inside
# jit / vmap / grad, where the scene's validation cannot look


def _traced_run(d0, E, C, nu, alpha_n, K, M, F0):
    scene = pidjax.paper_scene(1, 1, d0=d0, E=E, C=C, nu=nu, alpha_n=alpha_n, K=K, M=M)
    sol = pidjax.simulate(scene, F0=F0, **LANE_KW)
    leaves = (sol.z, sol.z_dot, sol.positions, sol.velocities, *jax.tree.leaves(sol.ledger))
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
    return sol.ok, finite, sol.energy_residual


_TRACED = jax.jit(_traced_run)
_GOOD = dict(d0=0.4e-3, E=200e9, C=25.3, nu=0.3, alpha_n=6.313e-3, K=8e4, M=20.0, F0=5e3)


# Each raises eqx's runtime error naming the first bad input (`_input_flags`).
# (Before: d0 < 0 ran "successfully" with the granule 0.1 mm inside both
# walls, residual 600 %; E = 0 let the granule pass through the wall; C < 0
# and nu >= 0.5 ran silently; E < 0, K < 0, alpha_n < 0, M below the granule
# mass and a NaN F0 ended with dt_min / max_steps codes naming nothing.)
@pytest.mark.parametrize(
    "name, bad",
    [
        ("d0", -1e-4),
        ("E", 0.0),
        ("E", -200e9),
        ("C", -25.3),
        ("C", 1e4),  # overdamped: C^2 > 4 K m_ps
        ("nu", 0.7),
        ("alpha_n", -0.5),
        ("K", -8e4),
        ("M", 1.0),
        ("F0", NAN),
        ("F0", -5e3),
    ],
)
def test_traced_bad_value_is_an_error_or_a_failed_run(name, bad):
    ok, finite, res = _TRACED(**{k: jnp.asarray(v) for k, v in _GOOD.items()})
    assert bool(ok) and bool(finite) and float(res) < 1e-8  # the valid baseline
    args = {k: jnp.asarray(v) for k, v in {**_GOOD, name: bad}.items()}
    named = rf"\b{name}\b.*\(traced"
    if name == "d0":
        named += r" layout\): a granule overlaps a wall"
    with pytest.raises(Exception, match=named):
        _TRACED(**args)


def _moved_lane_batch():
    """Two lanes; lane 1's granule starts 0.1 mm inside the left wall."""
    stacked = _lanes()
    pos = stacked.positions.at[1, 0].set(R1 - 1e-4)
    return pidjax.Scene1D(
        ps=stacked.ps, material=stacked.material, radii=stacked.radii,
        masses=stacked.masses, length=stacked.length, positions=pos,
        velocities=stacked.velocities,
    )  # fmt: skip


@pytest.mark.parametrize(
    "mode", ["map", pytest.param("vmap", marks=pytest.mark.slow)]
)  # the vmapped batch compiles a program of its own (.ci/run runs it)
def test_bad_lane_is_marked_failed(mode):
    # One bad lane neither stops the batch nor passes as a result (before:
    # lane 1 "successful", residual 1470 %).
    out = pidjax.run_lanes(_moved_lane_batch(), [5e3, 5e3], mode=mode, **LANE_KW)
    assert out["result"][0] == 0 and out["energy_residual"][0] < 1e-8
    assert out["result"][1] == pidjax._integrate.INVALID_INPUT
    assert pidjax._integrate.result_name(out["result"][1]) == "invalid_input"


def test_bad_lane_is_nan_in_a_sweep():
    # A scene built around the validation (the constructor, not custom_scene)
    # with its granule inside the left wall: its lane is reported failed, with
    # NaN measures, and the valid scene's lane is unaffected.
    good = pidjax.paper_scene(1, 1)
    bad = pidjax.Scene1D(
        ps=good.ps, material=good.material, radii=good.radii, masses=good.masses,
        length=good.length, positions=good.positions - 5e-4, velocities=good.velocities,
    )  # fmt: skip
    ds = _sweep(scenes=[good, bad], F0=[5e3])
    assert ds["ok"].values[:, 0, 0].tolist() == [True, False]
    assert ds["result"].values[1, 0, 0] == pidjax._integrate.INVALID_INPUT
    assert np.isnan(ds["r_pid"].values[1, 0, 0])
    assert np.isfinite(ds["r_pid"].values[0, 0, 0])


@slow
def test_grad_at_a_bad_clearance_is_not_silent():
    # d r_pid / d d0 with d0 driven negative by an optimiser step. Measured:
    # a finite gradient (-19.9) of a run reported successful.
    def loss(d0):
        sol = pidjax.simulate(pidjax.paper_scene(1, 1, d0=d0), F0=5e3, **LANE_KW)
        return pidjax.metrics(sol)["r_pid"], sol.ok

    f = jax.jit(jax.value_and_grad(loss, has_aux=True))
    (value, ok), g = f(jnp.asarray(0.4e-3))
    assert bool(ok) and np.isfinite(float(g))
    try:
        (value, ok), g = f(jnp.asarray(-1e-4))
    except Exception as exc:
        assert re.search("d0|overlap|outside|layout", str(exc)), str(exc)
        return
    assert not bool(ok)


def test_run_time_check_is_transparent_to_forward_mode():
    # `simulate` itself has no forward mode (diffrax's default adjoint is a
    # custom_vjp, before these checks too); forward-mode users (the
    # pidjax._gradients solves) see the check as _solve applies it: the
    # tangent passes through unchanged, d(x_0)/d(d0) = 1 for Config 1.
    from pidjax._integrate import _INPUT_MESSAGES, _input_flags

    def checked(d0):
        scene = pidjax.paper_scene(1, 1, d0=d0)
        flags = _input_flags(scene, 5e3, 1e-3, 1e-9, 0.05, 1e-14)
        return eqx.branched_error_if(
            scene.positions, jnp.any(flags), jnp.argmax(flags), _INPUT_MESSAGES
        )

    x, t = jax.jit(lambda d0: jax.jvp(checked, (d0,), (jnp.ones_like(d0),)))(
        jnp.asarray(0.4e-3)
    )
    assert float(x[0]) == pytest.approx(R1 + 0.4e-3, rel=1e-15)
    assert float(t[0]) == 1.0
    with pytest.raises(Exception, match=r"traced layout"):
        jax.jit(lambda d0: jax.jvp(checked, (d0,), (jnp.ones_like(d0),)))(
            jnp.asarray(-1e-4)
        )


# --------------------------------------------------------------------------
# The ledger of a scene that does not start at rest


def test_energy_residual_counts_initial_motion():
    # Centred granule drifting at 1 mm/s: 50 um in 0.05 s, no wall reached.
    scene = _scene1d(velocities=[1e-3])
    sol, _ = run(scene, F0=100.0, t_end=0.05)
    assert int(sol.stats.impacts) == 0
    # (Before: energy_residual was E_PID(0) / E_in = 5.6e-3 for this exact run,
    # the ledger assuming a start at rest.)
    assert corrected_residual(sol) < 1e-12  # the physics is exact (numpy) ...
    assert float(sol.energy_residual) < 1e-12  # ... and so is the reported residual
    # The normalisation counts the energy at the start: E_in + E(0).
    E0 = 0.5 * M1 * 1e-3**2
    assert float(sol.ledger.E_0) == pytest.approx(E0, rel=1e-12)


# --------------------------------------------------------------------------
# Property tests: random valid layouts, masses and F0
#
# One scene shape per test (2 granules in 1D, 3 in 2D) and 4001 samples, so
# each compiles once. Bounds: residual 1e-7 (tol 1e-9, horizons <= 0.2 s;
# measured <= 2e-9 on the paper scenes); no tunnelling against the chain bound
# (total granule mass, smallest radius) and the input energy.

PROPERTY = settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
RHO = 7850.0
gap = st.one_of(st.just(0.0), st.floats(1e-6, 5e-3))
log_F0 = st.floats(1.0, 5.0).map(lambda x: 10.0**x)


@st.composite
def layouts_1d(draw):
    r = [draw(st.floats(5e-3, 3e-2)) for _ in range(2)]
    m = [RHO * 4 / 3 * np.pi * ri**3 * draw(st.floats(0.5, 1.5)) for ri in r]
    g = [draw(gap) for _ in range(3)]
    x = [g[0] + r[0], g[0] + 2 * r[0] + g[1] + r[1]]
    L = x[1] + r[1] + g[2]
    return pidjax.custom_scene(x, r, m, L, alpha_n=draw(st.floats(0.0, 0.5)))


@st.composite
def layouts_2d(draw):
    """3 granules, one per third of the box along x (so none overlap), each
    anywhere inside its cell, or snapped to a wall or the floor."""
    r = [draw(st.floats(8e-3, 2e-2)) for _ in range(3)]
    m = [RHO * 4 / 3 * np.pi * ri**3 * draw(st.floats(0.5, 1.5)) for ri in r]
    w = 2 * max(r) + draw(st.floats(0.0, 0.02))
    d1, d2 = 3 * w, 2 * max(r) + draw(st.floats(0.0, 0.05))
    pos = []
    for k, rk in enumerate(r):
        fx, fy = draw(st.floats(0, 1)), draw(st.sampled_from([0.0, 1.0, 0.5, 0.3]))
        pos.append([k * w + rk + fx * (w - 2 * rk), rk + fy * (d2 - 2 * rk)])
    return pidjax.custom_scene(
        pos, r, m, (d1, d2),
        mu=draw(st.floats(0.0, 0.5)), k_s=draw(st.sampled_from([250.0, 1e3, 1e4])),
        alpha_n=draw(st.floats(0.0, 0.5)),
    )  # fmt: skip


def _property_check(scene, F0, t_end):
    sol, _ = run(scene, F0=F0, t_end=t_end)  # raises RuntimeError if it failed
    m = assert_hard(sol, F0=F0, res_bound=1e-7, chain=True)
    if m.impacts:
        assert m.max_overlap > 0


@given(scene=layouts_1d(), F0=log_F0, t_end=st.floats(0.05, 0.2))
@PROPERTY
def test_random_1d_layouts(scene, F0, t_end):
    _property_check(scene, F0, t_end)


@given(scene=layouts_2d(), F0=log_F0, t_end=st.floats(0.05, 0.2))
@PROPERTY
def test_random_2d_layouts(scene, F0, t_end):
    _property_check(scene, F0, t_end)
