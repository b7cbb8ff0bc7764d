"""Pathwise derivatives (`pidjax.measure_grad`) against central finite differences.

Smooth regime only: 1 granule, Config 1, 5 kN, 0.05 s (10 impacts), tol
1e-11. The finite differences difference the same numerical function (the
values `measure_grad` returns, so no second compilation); their step is not
chosen by hand but by step halving: the estimate is taken where two
successive steps agree best, and that agreement must itself be within the
tolerance, or the test fails for want of a resolved difference quotient.
"""

import json
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

import pidjax

T1 = 0.05  # s
TOL = 1e-11
P1 = {"d0": 4e-4, "F0": 5e3, "E": 200e9, "alpha_n": 6.313e-3}
M1 = ("r_pid", "r_ps", "bandwidth_ps")
REL = 1e-4  # pathwise vs central differences, relative


def scene1(d0, E, alpha_n):
    return pidjax.paper_scene(1, 1, d0=d0, E=E, alpha_n=alpha_n)


def grad1(params, mode="forward", measures=M1 + ("E_in",)):
    return pidjax.measure_grad(
        scene1, params, t_end=T1, measures=measures, tol=TOL, mode=mode
    )


def central_fd(values, p0, name, measures, rel_steps):
    """Central differences of `values(params) -> dict` in `name`, by step halving.

    Returns measure -> (estimate, disagreement of the three best-agreeing
    successive steps, relative: the larger of their two successive gaps).

    Three, not two: below the steps where the differences are resolved they
    are noise (the adaptive grid moves the values by ~1e-9), and among 13
    noisy pairs two can agree by chance. Measured on the 3-granule stack,
    d r_pid / d d0: the estimates at relative steps 4.9e-7 and 2.4e-7 agreed
    to 2e-6 at 18.3849, 0.4 % below the resolved 18.4583 of steps 1e-3 ..
    2.5e-4 (which agree to 7e-6), and the pair won.
    """
    ests = []
    for r in rel_steps:
        h = abs(p0[name]) * r
        vp = values({**p0, name: p0[name] + h})
        vm = values({**p0, name: p0[name] - h})
        ests.append({m: (float(vp[m]) - float(vm[m])) / (2 * h) for m in measures})
    out = {}
    for m in measures:
        d = np.array([e[m] for e in ests])
        gaps = np.abs(np.diff(d)) / np.maximum(np.abs(d[1:]), 1e-300)
        spread = np.maximum(gaps[:-1], gaps[1:])  # over steps k, k + 1, k + 2
        k = int(np.argmin(spread))
        out[m] = (d[k + 1], spread[k])
    return out


HALVING = tuple(1e-3 * 0.5**k for k in range(14))  # relative steps 1e-3 .. 1.2e-7


@pytest.fixture(scope="module")
def base1():
    g = grad1(P1)
    assert bool(g.ok)
    assert 5 <= int(g.impacts) <= 20  # a few impacts: the smooth regime
    return g


@pytest.mark.parametrize("name", ["d0", "F0", "E", "alpha_n"])
def test_forward_matches_central_differences_1d(base1, name):
    fd = central_fd(lambda p: grad1(p).values, P1, name, M1, HALVING)
    for m in M1:
        est, spread = fd[m]
        pw = float(base1.grads[m][name])
        assert spread < REL, (m, name, est, spread)  # the FD itself is resolved
        assert abs(pw - est) <= REL * abs(est), (m, name, pw, est, spread)


def test_input_energy_derivative_in_F0_is_exact(base1):
    # The PS does not touch the granule during the 1 ms pulse (first impact
    # after it), so E_in is quadratic in F0: dE_in/dF0 = 2 E_in / F0.
    E_in = float(base1.values["E_in"])
    assert float(base1.grads["E_in"]["F0"]) == pytest.approx(2 * E_in / P1["F0"], rel=1e-8)
    assert float(base1.grads["E_in"]["d0"]) == 0.0


def _ps_amplitude(F0, t0=1e-3):
    """First peak of z of the PS alone (m = M - m_granule) under the half-sine [m].

    Independent of pidjax: scipy on the linear ODE, rtol 1e-12, then the
    turning point of the closed-form free response.
    """
    m, K, C = 20.0 - 1.2, 8e4, 25.30

    def rhs(t, y):
        return [y[1], (F0 * np.sin(np.pi * t / t0) - K * y[0] - C * y[1]) / m]

    z0, v0 = scipy.integrate.solve_ivp(rhs, (0, t0), [0.0, 0.0], rtol=1e-12, atol=1e-16).y[
        :, -1
    ]
    beta, wd = C / (2 * m), np.sqrt(K / m - (C / (2 * m)) ** 2)
    # Free response after t0: z = e^{-beta s}(z0 cos + (v0 + beta z0)/wd sin);
    # z' = 0 at tan(wd s) = (v0) / (wd z0 + beta (v0 + beta z0) / wd).
    s = np.arctan2(v0, wd * z0 + beta * (v0 + beta * z0) / wd) / wd
    return np.exp(-beta * s) * (
        z0 * np.cos(wd * s) + (v0 + beta * z0) / wd * np.sin(wd * s)
    )


@pytest.mark.parametrize("offset", [0.0, -1e-9, 1e-9, -1e-6])
def test_finite_gradients_at_contact_onset(offset):
    # The clearance equals the PS amplitude: the wall just grazes the granule.
    A = _ps_amplitude(P1["F0"])
    g = grad1({**P1, "d0": A * (1 + offset)})
    assert bool(g.ok)
    assert int(g.impacts) <= 1
    for m in M1 + ("E_in",):
        for name in P1:
            assert np.isfinite(float(g.grads[m][name])), (offset, m, name)
    # Just past grazing the granule takes nearly nothing: r_pid ~ 0.
    assert float(g.values["r_pid"]) < 1e-3


def test_bad_arguments():
    with pytest.raises(ValueError, match="mode"):
        pidjax.measure_grad(scene1, P1, t_end=T1, mode="sideways")
    with pytest.raises(ValueError, match="impacts"):
        pidjax.measure_grad(scene1, P1, t_end=T1, measures=["impacts"])
    with pytest.raises(ValueError, match="F0"):
        pidjax.measure_grad(scene1, {"d0": 4e-4, "E": 2e11, "alpha_n": 6e-3}, t_end=T1)


# Reverse mode against forward mode: the same numerical method differentiated
# two ways. The two are separately compiled programs whose round-off differs,
# and the adaptive grid follows it (1 granule: 1670 vs 1676 steps, r_pid
# 2e-10 apart), so they agree to the grid's noise: measured <= 7e-6 (<= 1e-13
# where the two grids came out identical). Before step sizes were rounded to
# 24 bits and reverse mode got one checkpoint per step attempt, the backward
# pass's recomputed steps were not the steps taken: d r_ps / d d0 was
# 3e-4 .. 8 % off.
REL_MODES = 5e-5


@pytest.mark.slow
def test_reverse_equals_forward_1d(base1):
    g = grad1(P1, mode="reverse")
    for m in M1 + ("E_in",):
        assert float(g.values[m]) == pytest.approx(float(base1.values[m]), rel=1e-8)
        for name in P1:
            f, r = float(base1.grads[m][name]), float(g.grads[m][name])
            if m == "E_in" and name != "F0":
                assert r == f == 0.0
            else:
                assert r == pytest.approx(f, rel=REL_MODES), (m, name)


@pytest.mark.slow
def test_reverse_with_few_checkpoints_equals_forward_1d():
    # 4 checkpoints: the backward pass recomputes long runs of steps in its own
    # compiled loop. On a frozen grid (no event tracking) these were 2.7x off
    # (wrong sign) before step sizes were rounded to 24 bits, 4e-13 after.
    def sf(d0):
        return pidjax.paper_scene(1, 1, d0=d0)

    kw = dict(t_end=T1, measures=("r_pid", "r_ps"), tol=TOL, track_events=False)
    p = {"d0": P1["d0"], "F0": P1["F0"]}
    f = pidjax.measure_grad(sf, p, mode="forward", **kw)
    r = pidjax.measure_grad(sf, p, mode="reverse", checkpoints=4, **kw)
    for m in kw["measures"]:
        for name in p:
            a, b = float(f.grads[m][name]), float(r.grads[m][name])
            assert b == pytest.approx(a, rel=REL_MODES), (m, name)


@pytest.mark.slow
def test_jacfwd_through_simulate_differentiable(base1):
    import jax

    def bw(d0):
        sol = pidjax.simulate(
            pidjax.paper_scene(1, 1, d0=d0), F0=P1["F0"], t_end=T1, tol=TOL,
            adjoint="forward",
        )  # fmt: skip
        return pidjax.metrics(sol)["bandwidth_ps"]

    # Not bitwise: another program (F0 concrete, one tangent) rounds differently
    # and the adaptive grid follows (measured 4e-6 relative).
    d = float(jax.jacfwd(bw)(P1["d0"]))
    assert d == pytest.approx(float(base1.grads["bandwidth_ps"]["d0"]), rel=2e-5)


def scene3(d0, dv, mu):
    return pidjax.paper_scene(3, 1, d0=d0, dv=dv, mu=mu)


P3 = {"d0": 7e-3, "dv": 11.4e-3, "mu": 0.099}
M3 = ("r_pid", "r_ps")


# tol 1e-11, as for 1 granule: at 1e-10 the central differences themselves moved
# by 1.2e-4 (d r_pid / d mu) when a change of round-off moved the step grid,
# while the pathwise value moved by 6e-6.
TOL3 = 1e-11


def grad3(params, t_end=0.05):
    return pidjax.measure_grad(scene3, params, F0=5e3, t_end=t_end, measures=M3, tol=TOL3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mu", "d0"])
def test_stack_matches_central_differences_2d(name):
    # 3 granules, 5 kN, 0.05 s: 4 impacts, no ceiling contact.
    g = grad3(P3)
    assert bool(g.ok) and int(g.impacts) >= 2
    fd = central_fd(lambda p: grad3(p).values, P3, name, M3, HALVING)
    for m, (est, spread) in fd.items():
        assert spread < REL, (m, est, spread)
        assert abs(float(g.grads[m][name]) - est) <= REL * abs(est), (m, est)


@pytest.mark.slow
def test_reverse_equals_forward_2d():
    # The stack of the test above, friction and rotation included.
    f = grad3(P3)
    r = pidjax.measure_grad(
        scene3, P3, F0=5e3, t_end=0.05, measures=M3, tol=TOL3, mode="reverse"
    )
    for m in M3:
        assert float(r.values[m]) == pytest.approx(float(f.values[m]), rel=1e-8)
        for name in P3:
            a, b = float(f.grads[m][name]), float(r.grads[m][name])
            assert b == pytest.approx(a, rel=REL_MODES), (m, name)


# Top granule against the ceiling (dv = 1 mm, 0.02 s, 12 impacts): 1.4 % off
# before the friction impulses of `ImpulseFlatModel2D`; since then 3e-6 .. 1.5e-4
# (6e-5 at the final code), and the central differences themselves moved by 1e-4
# between variants of the gradient solve that give the same ODE solution (tol
# 1e-11), so the bound here is 5e-4: it tells the bias (1e-2) from that noise.
REL_CEILING = 5e-4


# d0 there: d r_pid / d d0 was 6.5e-4 off (central differences' own spread
# 6.3e-5) until an exit predicted within `EVENT_REACH` steps moved the step ends
# while other contacts were closed; since then 8.6e-5 (measured).
@pytest.mark.slow
@pytest.mark.parametrize("name", ["dv", "d0"])
def test_with_ceiling_contact_matches_central_differences_2d(name):
    p = {**P3, "dv": 1e-3}
    g = grad3(p, t_end=0.02)
    assert bool(g.ok) and int(g.impacts) >= 5
    fd = central_fd(lambda q: grad3(q, t_end=0.02).values, p, name, M3, HALVING)
    for m, (est, _) in fd.items():
        assert abs(float(g.grads[m][name]) - est) <= REL_CEILING * abs(est), (m, est)


R_G, M_G = 0.023, 0.4  # radius [m] and mass [kg] of one paper granule
P2D = {"d0": 2e-3, "dv": 3e-3, "mu": 0.099}


def scene1_2d(d0, dv, mu):
    # One granule in a 2D box, 1 mm above the floor, moving up at 0.3 m/s:
    # within 0.05 s it meets the ceiling (clearance dv + 1 mm) and the side
    # walls (d0 each side) driven by the shock; no stack, no resting touch.
    size = (2 * R_G + 2 * d0, 2 * R_G + dv + 1e-3)
    return pidjax.custom_scene(
        jnp.array([[R_G + d0, R_G + 1e-3]]), R_G, M_G, size,
        velocities=jnp.array([[0.0, 0.3]]), spins=jnp.array([0.0]), mu=mu,
    )  # fmt: skip


def grad1_2d(params):
    return pidjax.measure_grad(scene1_2d, params, F0=5e3, t_end=T1, measures=M3, tol=TOL3)


# d r_ps / d d0 was 1.6e-4 off here (a strict xfail, r_pid 6e-6; 1.3e-2 before
# the friction impulses) until the steps of a free flight carried the tangent
# of the onset ahead (`TangentController.onset_ahead`): the step entering a
# floor contact moved with the last wall event, so its stages slid against the
# onset. Since then (with `EVENT_REACH` = 4) 5.1e-5 (r_ps, where the
# differences' own spread is 2.6e-5) and 3.6e-6 (r_pid) in d0, 1.8e-6 and
# 8.2e-7 in dv (measured).
@pytest.mark.slow
@pytest.mark.parametrize("name", ["d0", "dv"])
def test_single_granule_2d_matches_central_differences(name):
    g = grad1_2d(P2D)
    assert bool(g.ok) and int(g.impacts) >= 3
    fd = central_fd(lambda q: grad1_2d(q).values, P2D, name, M3, HALVING[:10])
    for m, (est, spread) in fd.items():
        assert spread < REL, (m, est, spread)
        assert abs(float(g.grads[m][name]) - est) <= REL * abs(est), (m, est)


@pytest.mark.slow
def test_bench_grad_smoke(tmp_path):
    script = Path(__file__).parents[1] / "benchmarks" / "bench_grad.py"
    out = subprocess.run(
        [sys.executable, str(script), "--smoke", "--out", str(tmp_path / "b.json")],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "/ simulate_ad" in out.stdout
    rows = json.loads((tmp_path / "b.json").read_text())["rows"]
    assert [r["run"] for r in rows[:2]] == ["simulate", "simulate_ad"]
    assert rows[0]["ratio_ad"] is None and rows[1]["ratio_ad"] == 1.0
    for r in rows[2:]:  # both ratios of every gradient row, from its own times
        assert r["ratio"] == pytest.approx(r["time_s"] / rows[0]["time_s"])
        assert r["ratio_ad"] == pytest.approx(r["time_s"] / rows[1]["time_s"])


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("d0", -1e-4, r"d0, dv \(traced layout"),
        pytest.param(
            "alpha_n", -1.0, r"alpha_n, mu, k_s \(traced", marks=pytest.mark.slow
        ),  # a compilation of its own; the d0 case covers the mechanism
    ],
)
def test_bad_traced_values_raise_not_nan(name, value, message):
    # An optimiser can drive a traced parameter out of range: the solve must
    # say which input is wrong (the run-time checks of `simulate`), never
    # return NaN gradients silently.
    with pytest.raises(eqx.EquinoxRuntimeError, match=message):
        grad1({**P1, name: value})


def _fold_jacobian(margin, monkeypatch):
    """d(physical velocities)/d(transformed velocities) of the 2D impulse model
    at the worst state for the fold: two paper granules at the largest overlap
    of a 3 m/s impact, sticking (zero slip, so sech^2 = 1)."""
    import jax

    import pidjax._impulse as G
    from pidjax._contact import effective_modulus, hertz_max_overlap
    from pidjax._dynamics import HalfSineShock, make_model

    monkeypatch.setattr(G, "FOLD_MARGIN", margin)
    scene = pidjax.custom_scene(
        jnp.array([[0.03, 0.03], [0.08, 0.03]]), R_G, M_G, (0.2, 0.2), mu=0.099
    )
    model = make_model(scene, HalfSineShock(F0=jnp.asarray(0.0), t0=jnp.asarray(1e-3)))
    imp, y0 = G.ImpulseFlatModel2D.build(model)
    E_eff = effective_modulus(scene.material.E, scene.material.nu)
    delta = float(hertz_max_overlap(M_G / 2, R_G / 2, E_eff, 3.0))
    s = imp.flat.unravel(y0)
    s = eqx.tree_at(
        lambda q: q.pos, s, jnp.array([[0.03, 0.03], [0.03 + 2 * R_G - delta, 0.03]])
    )

    def velocities(v):
        q = eqx.tree_at(lambda q: (q.vel, q.spin), s, (v[:4].reshape(2, 2), v[4:]))
        p = imp.to_physical_tree(jax.flatten_util.ravel_pytree(q)[0])
        return jnp.concatenate([p.vel.reshape(-1), p.spin])

    return np.asarray(jax.jacfwd(velocities)(jnp.zeros(6)))


def test_friction_impulses_do_not_fold(monkeypatch):
    # With B(Q) = Q the map u -> v has a negative eigenvalue at this state (it
    # folds: 3 granules at 1e5 N gave NaN); capped, every eigenvalue stays in
    # [1 - FOLD_MARGIN, 1].
    import pidjax._impulse as G

    eig = np.linalg.eigvals(_fold_jacobian(G.FOLD_MARGIN, monkeypatch)).real
    assert eig.min() >= 1 - G.FOLD_MARGIN - 1e-12 and eig.max() <= 1 + 1e-12
    assert np.linalg.eigvals(_fold_jacobian(1e300, monkeypatch)).real.min() < 0


def _fold_systems(n=10, count=6, seed=3):
    """Random `I - M^-1 S^T diag(b) S` with the fold factor at FOLD_MARGIN."""
    import pidjax._impulse as G

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        m = rng.uniform(0.05, 20.0, n)  # masses and inertias span 400x
        S = rng.standard_normal((15, n))
        b = rng.uniform(0.0, 1.0, 15) * (rng.uniform(size=15) < 0.5)  # open contacts
        G_sym = (S / np.sqrt(m)).T @ (b[:, None] * (S / np.sqrt(m)))
        b *= G.FOLD_MARGIN / np.linalg.eigvalsh(G_sym).max()
        out.append(
            (np.eye(n) - (S.T @ (b[:, None] * S)) / m[:, None], rng.standard_normal(n))
        )
    return out


def test_fold_solve_matches_lapack_with_its_derivatives():
    # The unpivoted elimination of the friction-impulse system against
    # LAPACK (numpy), its JVP and VJP against jnp.linalg.solve's, at the
    # worst fold factor the impulse cap allows.
    import jax

    from pidjax._impulse import _fold_solve

    for A, b in _fold_systems():
        ref = np.linalg.solve(A, b)
        x = np.asarray(_fold_solve(jnp.asarray(A), jnp.asarray(b)))
        assert np.max(np.abs(x - ref)) <= 1e-14 * np.max(np.abs(ref))
        dA = np.random.default_rng(0).standard_normal(A.shape)
        db = np.random.default_rng(1).standard_normal(b.shape)
        args, tans = (jnp.asarray(A), jnp.asarray(b)), (jnp.asarray(dA), jnp.asarray(db))
        _, t = jax.jvp(_fold_solve, args, tans)
        _, t_ref = jax.jvp(jnp.linalg.solve, args, tans)
        assert np.max(np.abs(t - t_ref)) <= 1e-13 * np.max(np.abs(t_ref))
        ct = jnp.asarray(np.random.default_rng(2).standard_normal(b.shape))
        g = jax.vjp(_fold_solve, *args)[1](ct)
        g_ref = jax.vjp(jnp.linalg.solve, *args)[1](ct)
        for u, v in zip(g, g_ref):
            assert np.max(np.abs(u - v)) <= 1e-13 * np.max(np.abs(v))


@pytest.mark.slow
def test_impulse_2d_field_is_the_physical_field_in_other_coordinates():
    # The impulse-corrected state is a change of variables, so the time
    # derivative of its map back, d/dt to_physical(yt) = J(yt) F_imp(yt), must
    # be the physical vector field at to_physical(yt), ledger included: at
    # every sampled state of a 3-granule run with a contact closed (friction
    # sliding and sticking, walls and pairs), to round-off.
    import jax

    import pidjax._impulse as G
    from pidjax._dynamics import FlatModel, HalfSineShock, make_model

    scene = pidjax.paper_scene(3, 1)
    sol = pidjax.simulate(scene, F0=5e3, t_end=0.3, tol=1e-9, fs=1000)
    model = make_model(scene, HalfSineShock(F0=5e3, t0=sol.t0), tanh_exp=jnp.exp)
    flat, y0 = FlatModel.build(model)
    imp, _ = G.ImpulseFlatModel2D.build(model)
    checked = 0
    for k in range(sol.ts.shape[0]):
        y = eqx.tree_at(
            lambda q: (q.z, q.z_dot, q.pos, q.vel, q.spin),
            flat.unravel(y0),
            (sol.z[k], sol.z_dot[k], sol.positions[k], sol.velocities[k], sol.spins[k]),
        )
        if not bool(jnp.any(model._candidates(y)[0] > 0)):
            continue
        yt = imp.from_physical(jax.flatten_util.ravel_pytree(y)[0])
        t = sol.ts[k]
        phys, rate = jax.jvp(imp.to_physical, (yt,), (imp.vector_field(t, yt),))
        ref = flat.vector_field(t, phys)
        assert np.max(np.abs(rate - ref)) <= 1e-12 * np.max(np.abs(ref)), k
        checked += 1
    assert checked >= 3


@pytest.mark.slow
def test_impulse_2d_matches_simulate_at_fast_impacts():
    # 3 granules at 1e5 N (55 impacts in 0.05 s): the gradient solve is the same
    # ODE solution as `simulate` and keeps its ledger.
    scene = pidjax.paper_scene(3, 1)
    a = pidjax.metrics(pidjax.simulate(scene, F0=1e5, t_end=0.05, tol=1e-10))
    sol = pidjax.simulate(scene, F0=1e5, t_end=0.05, tol=1e-10, adjoint="forward")
    b = pidjax.metrics(sol)
    assert bool(sol.ok) and int(b["impacts"]) == int(a["impacts"]) >= 40
    assert float(b["energy_residual"]) < 1e-9
    for k in ("r_pid", "r_ps"):
        assert float(b[k]) == pytest.approx(float(a[k]), rel=1e-5), k
