"""Whole-run physics of `pidjax.simulate` (Eq. 1-6, docs/paper_reading.md).

- Energy balance on every paper scene, and its fall with the tolerance.
- The no-impact run against the closed-form response of the 18.8 kg PS.
- Mirror symmetry of a 2D scene in y.
- x-momentum of PS + granules changed only by the external forces.
- The shock pulse is never missed, for every tolerance and solver.
- Argument validation of `simulate` (float32 refused, in a subprocess).

Truths come from `tests/_helpers.py` (closed forms, scipy) or from the
symmetry and conservation laws themselves, never from pidjax's output.
"""

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest
from _helpers import (
    C_PS,
    K_PS,
    M_PS,
    M_TOTAL,
    fs_for,
    half_sine_response,
    input_energy,
    paper_run,
)
from scipy.integrate import cumulative_simpson

import pidjax

PAPER_SCENES = [(0, 1), *[(1, c) for c in (1, 2, 3)], *[(2, c) for c in range(1, 7)]]
PAPER_SCENES += [(3, 1), (5, 1), (8, 1)]
FAST_SCENES = [(1, 1), (2, 1), (3, 1)]
GRANULE_MASS = {0: 0.0, 1: 1.2, 2: 0.6, 3: 0.4, 5: 0.24, 8: 0.15}


def _scene_params(scenes):
    return [
        pytest.param(
            n, c, id=f"{n}g-c{c}", marks=() if (n, c) in FAST_SCENES else pytest.mark.slow
        )
        for n, c in scenes
    ]


# --------------------------------------------------------------------------
# 3. Energy balance (Eq. 3-6)


@pytest.mark.parametrize("n, config", _scene_params(PAPER_SCENES))
@pytest.mark.parametrize(
    "tol, bound", [(1e-9, 1e-6), (1e-11, 1e-8)], ids=["default", "tight"]
)
def test_energy_balance_on_paper_scenes(n, config, tol, bound):
    sol = paper_run(n, config, F0=5e3, t_end=2.0, tol=tol)
    assert bool(sol.ok)
    assert float(sol.energy_residual) <= bound
    led = sol.ledger
    # The residual's own definition, recomputed from the ledger terms.
    res = np.asarray(led.E_in) - (
        np.asarray(led.E_PS) + np.asarray(led.E_PID) + np.asarray(led.W_PS)
        + np.asarray(led.W_vis) + np.asarray(led.W_f)
    )  # fmt: skip
    assert np.max(np.abs(res)) / float(led.E_in[-1]) <= bound
    # Dissipation channels only grow (to the residual's level).
    scale = bound * float(led.E_in[-1])
    for w in (led.W_PS, led.W_vis, led.W_f):
        assert np.all(np.diff(np.asarray(w)) >= -scale)
    if n >= 1 and (n, config) != (2, 4):
        # (Config 4 at 5 kN: the PS amplitude 2 F0 t0/(pi m_ps w) = 2.6 mm stays
        # below the d0/2 = 3 mm wall gaps, so nothing touches.)
        assert int(sol.stats.impacts) > 0
    if n >= 3:
        assert float(led.W_f[-1]) > 0  # 2D: friction dissipates


def test_energy_residual_falls_with_tolerance():
    res = [float(paper_run(1, 1, tol=tol).energy_residual) for tol in (1e-7, 1e-9, 1e-11)]
    assert res[0] > res[1] > res[2]
    assert res[2] < 1e-3 * res[0]


@pytest.mark.slow
@pytest.mark.parametrize("n", (2, 3, 8))
def test_energy_residual_falls_with_tolerance_other_scenes(n):
    res = [float(paper_run(n, 1, tol=tol).energy_residual) for tol in (1e-7, 1e-9, 1e-11)]
    assert res[0] > res[1] > res[2]
    assert res[2] < 1e-3 * res[0]


@pytest.mark.slow
def test_pidless_scene_input_energy():
    # Scene 0: no granules, so the residual is identically E_in - P_ps = 0; the
    # input energy is checked against the closed form of the 20 kg PS instead.
    sol = paper_run(0, 1, F0=5e3, t_end=2.0)
    assert float(sol.ledger.E_in[-1]) == pytest.approx(
        input_energy(M_TOTAL, F0=5e3), rel=1e-9
    )
    z_ref, _ = half_sine_response(np.asarray(sol.ts), M_TOTAL, F0=5e3)
    np.testing.assert_allclose(sol.z, z_ref, rtol=0, atol=1e-8 * np.abs(z_ref).max())


# --------------------------------------------------------------------------
# 4. No impact: the PS is the linear oscillator of 18.8 kg


def test_half_sine_closed_form_matches_solve_ivp():
    # The reference itself, against an independent numerical integration.
    from scipy.integrate import solve_ivp

    F0, t0 = 100.0, 1e-3

    def rhs(t, y):
        F = F0 * np.sin(np.pi * t / t0) if t < t0 else 0.0
        return [y[1], (F - K_PS * y[0] - C_PS * y[1]) / M_PS]

    kw = dict(method="DOP853", rtol=1e-12, atol=1e-20)
    a = solve_ivp(rhs, (0.0, t0), [0.0, 0.0], dense_output=True, **kw)
    b = solve_ivp(rhs, (t0, 2.0), a.y[:, -1], dense_output=True, **kw)
    t = np.concatenate([np.linspace(0, t0, 50), np.linspace(t0, 2.0, 2000)])
    ref = np.where(t <= t0, a.sol(np.minimum(t, t0))[0], b.sol(np.maximum(t, t0))[0])
    z, _ = half_sine_response(t, M_PS, F0=F0, t0=t0)
    assert np.max(np.abs(z - ref)) < 1e-10 * np.max(np.abs(ref))


@pytest.mark.slow
def test_lawson8_converges_to_lawson5_on_the_stack():
    # The 8th-order Lawson pair against the default one at a tighter
    # tolerance, on the 3-granule stack before chaos separates runs (0.1 s):
    # the PS velocity agrees, and the residual falls with tol.
    ref = paper_run(3, 1, t_end=0.1, tol=1e-12)
    res = []
    for tol in (1e-7, 1e-9, 1e-11):
        sol = paper_run(3, 1, t_end=0.1, tol=tol, solver="lawson8")
        assert bool(sol.ok) and int(sol.stats.impacts) >= 2
        res.append(float(sol.energy_residual))
    assert res[0] > res[1] > res[2] and res[2] < 1e-10, res
    err = np.max(np.abs(sol.z_dot - ref.z_dot)) / np.max(np.abs(ref.z_dot))
    assert err < 1e-7, err


def test_no_impact_run_is_the_linear_response():
    d0 = 0.4e-3
    sol = paper_run(1, 1, F0=100.0, t_end=2.0)
    ts = np.asarray(sol.ts)
    z_ref, v_ref = half_sine_response(ts, M_PS, F0=100.0)
    assert np.abs(z_ref).max() < 0.2 * d0  # the premise: no wall is reached
    np.testing.assert_allclose(sol.z, z_ref, rtol=0, atol=1e-8 * np.abs(z_ref).max())
    np.testing.assert_allclose(sol.z_dot, v_ref, rtol=0, atol=1e-8 * np.abs(v_ref).max())
    # The granule does not move: centred, d0 from each wall, at rest.
    np.testing.assert_allclose(sol.positions, 33.2e-3 + d0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(sol.velocities, 0.0)
    assert int(sol.stats.impacts) == 0
    assert float(sol.stats.max_overlap) == 0.0
    np.testing.assert_array_equal(sol.ledger.W_vis, 0.0)
    assert float(sol.ledger.E_in[-1]) == pytest.approx(
        input_energy(M_PS, F0=100.0), rel=1e-9
    )


# --------------------------------------------------------------------------
# 5. Mirror symmetry in y


def _mirror(n):
    scene = pidjax.paper_scene(n, 1)
    d1, d2 = (float(s) for s in scene.size)
    pos = np.array(scene.positions)
    pos[:, 1] = d2 - pos[:, 1]
    R, m = float(scene.radii[0]), float(scene.masses[0])
    return scene, pidjax.custom_scene(pos, R, m, (d1, d2)), d2


@pytest.mark.parametrize("n", [3, pytest.param(5, marks=pytest.mark.slow)])
def test_mirror_symmetry_in_y(n):
    # Over 0.2 s at tol 1e-11 the two runs agree to the round-off floor
    # amplified by the granular chaos (measured, 3 granules: z 8e-10, positions
    # 6e-11 m, velocities and spins 2e-6 of their peaks; at tol 1e-9 the
    # solver's own differing step sequences reach 3e-4 by 0.2 s).
    scene, mirrored, d2 = _mirror(n)
    t_end = 0.2
    kw = dict(F0=5e3, t_end=t_end, fs=fs_for(t_end), tol=1e-11)
    a, b = pidjax.simulate(scene, **kw), pidjax.simulate(mirrored, **kw)
    P, Q = np.asarray(a.positions), np.array(b.positions)
    V, W = np.asarray(a.velocities), np.array(b.velocities)
    Q[..., 1] = d2 - Q[..., 1]
    W[..., 1] = -W[..., 1]
    assert np.ptp(P[..., 1]) > 1e-3 and np.abs(a.spins).max() > 1.0  # y and spin do move
    np.testing.assert_allclose(b.z, a.z, rtol=0, atol=1e-8 * np.abs(a.z).max())
    np.testing.assert_allclose(Q, P, rtol=0, atol=1e-9)
    np.testing.assert_allclose(W, V, rtol=0, atol=1e-4 * np.abs(V).max())
    np.testing.assert_allclose(b.spins, -a.spins, rtol=0, atol=1e-4 * np.abs(a.spins).max())
    for name in ("E_PID", "W_vis", "W_f"):
        x, y = getattr(a.ledger, name), getattr(b.ledger, name)
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-6 * float(a.ledger.E_in[-1]))


# --------------------------------------------------------------------------
# 6. Momentum: d/dt (m_ps z' + sum m_i u_i') = F(t) - K z - C z'


@pytest.mark.parametrize(
    "n, t_end, bound",
    # Bounds: the run's error (1 granule: 1.3e-9 at tol 1e-9, 3e-11 at 1e-11) or
    # the Simpson rule on 4001 samples (3 granules over 0.2 s: 9e-9).
    [(1, 0.05, 2e-8), (2, 0.05, 2e-8), (3, 0.2, 1e-7)],
)
def test_momentum_changes_only_by_external_forces(n, t_end, bound):
    F0, t0 = 5e3, 1e-3
    sol = paper_run(n, 1, F0=F0, t_end=t_end, fs=fs_for(t_end))
    assert int(sol.stats.impacts) >= 4
    ts, z, zd = np.asarray(sol.ts), np.asarray(sol.z), np.asarray(sol.z_dot)
    u = np.asarray(sol.velocities)
    ux = u if u.ndim == 2 else u[..., 0]
    p = M_PS * zd + ux.sum(axis=1) * GRANULE_MASS[n]
    # int_0^t F = (F0 t0/pi)(1 - cos(pi t/t0)) during the pulse, 2 F0 t0/pi after.
    impulse = np.where(
        ts < t0, F0 * t0 / np.pi * (1 - np.cos(np.pi * ts / t0)), 2 * F0 * t0 / np.pi
    )
    rhs = impulse - K_PS * cumulative_simpson(z, x=ts, initial=0.0) - C_PS * (z - z[0])
    err = np.abs(p - p[0] - rhs).max() / (2 * F0 * t0 / np.pi)
    assert err < bound
    # The granules' own momentum does change (impacts transfer momentum).
    assert np.ptp(ux.sum(axis=1) * GRANULE_MASS[n]) > 0.1 * 2 * F0 * t0 / np.pi


def test_model_momentum_is_the_x_momentum():
    sol = paper_run(3, 1, F0=5e3, t_end=0.2, fs=fs_for(0.2))
    model = pidjax.make_model(
        sol.scene, pidjax.HalfSineShock(F0=jnp.asarray(5e3), t0=jnp.asarray(1e-3))
    )
    k = 2000
    y = model.initial_state()
    y = type(y)(
        z=sol.z[k], z_dot=sol.z_dot[k], pos=sol.positions[k], vel=sol.velocities[k],
        spin=sol.spins[k], E_in=y.E_in, P_ps=y.P_ps, W_vis=y.W_vis, W_f=y.W_f,
    )  # fmt: skip
    expected = M_PS * float(sol.z_dot[k]) + 0.4 * float(np.sum(sol.velocities[k, :, 0]))
    assert float(model.momentum(y)) == pytest.approx(expected, rel=1e-12)


# --------------------------------------------------------------------------
# 7. The shock pulse is never missed

TOLS = tuple(10.0**-k for k in range(2, 13))


@pytest.mark.parametrize("solver", pidjax.SOLVERS)
@pytest.mark.parametrize(
    "F0, t0, factor",
    [(100.0, 1e-3, 1.0), (1e4, 1e-5, 3.0), (10.0, 1e-2, 1.0)],
    ids=["1ms", "10us", "10ms"],
)
def test_shock_is_never_missed(solver, F0, t0, factor):
    # No impact (the PS amplitude stays below d0 for these pulses), so E_in has
    # the closed form of the 18.8 kg oscillator. Every tolerance from 1e-2 to
    # 1e-12. tol bounds the local error of each step against the input-energy
    # scale, so the pulse's few steps may add up: measured |E_in error| / tol
    # <= 0.21 (1 ms, the paper's pulse), <= 1.3 (10 us), <= 0.044 (10 ms).
    scene = pidjax.paper_scene(1, 1)
    E_ref = input_energy(M_PS, F0=F0, t0=t0)
    t_end = 0.5
    z_ref, _ = half_sine_response(np.linspace(0, t_end, 4001), M_PS, F0=F0, t0=t0)
    assert np.abs(z_ref).max() < 0.4e-3
    for tol in TOLS:
        sol = pidjax.simulate(
            scene, F0=F0, t0=t0, t_end=t_end, fs=fs_for(t_end), tol=tol, solver=solver
        )
        assert int(sol.stats.impacts) == 0
        E_in = float(sol.ledger.E_in[-1])
        assert abs(E_in / E_ref - 1) <= factor * tol, (tol, E_in, E_ref)
        z = np.asarray(sol.z)
        assert np.abs(z).max() == pytest.approx(
            np.abs(z_ref).max(), rel=max(100 * tol, 1e-9)
        )
        assert np.abs(z - z_ref).max() <= max(100 * tol, 1e-9) * np.abs(z_ref).max()


# --------------------------------------------------------------------------
# 8. Validation of simulate's arguments


@pytest.fixture(scope="module")
def scene1():
    return pidjax.paper_scene(1, 1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(F0=0.0), "F0 must be finite and positive"),
        (dict(F0=-5.0), "F0 must be finite and positive"),
        (dict(F0=float("nan")), "F0 must be finite and positive"),
        (dict(F0=float("inf")), "F0 must be finite and positive"),
        (dict(F0=100.0, t_end=1e-3), "must exceed the shock duration"),
        (dict(F0=100.0, t_end=5e-4), "must exceed the shock duration"),
        (dict(F0=100.0, t_end=0.5, t0=0.5), "must exceed the shock duration"),
        (dict(F0=100.0, solver="rk4"), "solver must be one of"),
        (dict(F0=100.0, solver="Lawson5"), "solver must be one of"),
        (dict(F0=100.0, tol=0.0), "tol must be finite and positive"),
        (dict(F0=100.0, tol=float("nan")), "tol must be finite and positive"),
        (dict(F0=100.0, t0=-1e-3), "t0 must be finite and positive"),
        (dict(F0=100.0, fs=0.0), "fs must be finite and positive"),
        (dict(F0=100.0, t_end=float("inf")), "t_end must be finite and positive"),
    ],
)
def test_simulate_validation(scene1, kwargs, match):
    with pytest.raises(ValueError, match=match):
        pidjax.simulate(scene1, **kwargs)


def test_simulate_refuses_float32():
    # In a subprocess: disabling x64 here would change every other test.
    code = textwrap.dedent(
        """
        import jax
        jax.config.update("jax_enable_x64", False)
        import pidjax
        scene = pidjax.paper_scene(1, 1)
        try:
            pidjax.simulate(scene, F0=100.0, t_end=0.1)
        except ValueError as exc:
            assert "float64" in str(exc), str(exc)
            print("REFUSED")
        else:
            print("ACCEPTED")
        """
    )
    env = {**os.environ, "JAX_ENABLE_X64": "0", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "REFUSED"


# --------------------------------------------------------------------------
# Controller bound (a bug found while writing the tests above: the bound was a
# force, not an acceleration; fixed in pidjax._dynamics)


def test_ps_acceleration_bound_is_an_acceleration():
    scene = pidjax.paper_scene(1, 1)
    model = pidjax.make_model(
        scene, pidjax.HalfSineShock(F0=jnp.asarray(5e3), t0=jnp.asarray(1e-3))
    )
    z0, v0 = 1e-3, 0.1
    y = model.initial_state()
    y = type(y)(
        z=jnp.asarray(z0), z_dot=jnp.asarray(v0), pos=y.pos, vel=y.vel,
        E_in=y.E_in, P_ps=y.P_ps, W_vis=y.W_vis,
    )  # fmt: skip
    bound = float(model.ps_acceleration_bound(y))
    # Free flight from (z0, v0) over two periods, in closed form: z'' = -(K z + C z')/m.
    beta, wd = C_PS / (2 * M_PS), np.sqrt(K_PS / M_PS - (C_PS / (2 * M_PS)) ** 2)
    s = np.linspace(0, 4 * np.pi / wd, 20001)
    e, co, si = np.exp(-beta * s), np.cos(wd * s), np.sin(wd * s)
    q = (v0 + beta * z0) / wd
    z = e * (z0 * co + q * si)
    v = e * ((wd * q - beta * z0) * co - (wd * z0 + beta * q) * si)
    acc = np.abs(K_PS * z + C_PS * v) / M_PS
    assert bound >= acc.max()  # it is a bound ...
    assert bound <= 2.0 * acc.max()  # ... and an acceleration, not a force
