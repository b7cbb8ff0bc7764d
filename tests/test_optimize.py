"""The smoothed design objective, its gradient estimators and the optimizer.

The study behind them: docs/design.md.

Closed forms first (the estimators and the optimizer on analytic objectives,
by replacing the simulation), then the real simulator: a no-impact case with
a closed-form answer, the score estimator against a finite difference of the
smoothed objective at a chaotic setting, one compilation per optimizer loop,
the CLI and the design-study script.
"""

import json
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import optax
import pytest

import pidjax
from pidjax import _batch, _optimize
from pidjax.cli import main as cli_main

ROOT = Path(__file__).resolve().parent.parent


def _analytic(monkeypatch, f):
    """Replace the simulations by f(log p) (vectorised over lanes)."""

    def run(self, designs, *, chunk=None, bar=None):
        designs = np.clip(np.atleast_2d(designs), *self.clip_range())
        vals = f(np.log(designs))
        return vals, np.ones(vals.shape, bool)

    monkeypatch.setattr(_optimize._Problem, "run", run)


# --------------------------------------------------------------------------
# Closed forms.


def test_reflection_map_is_identity_inside_and_mirrors_outside():
    x = jnp.array([-0.25, 0.0, 0.3, 0.999, 1.25, 2.5, 3.75])
    np.testing.assert_allclose(_optimize._tri(x), [0.25, 0.0, 0.3, 0.999, 0.75, 0.5, 0.25])


def test_score_estimator_unbiased_for_a_quadratic(monkeypatch):
    # f = a theta^2 + b theta: J = a (theta^2 + sigma^2) + b theta,
    # dJ/dtheta = 2 a theta + b.
    a, b, sigma = 3.0, -2.0, 0.1
    _analytic(monkeypatch, lambda th: a * th[:, 0] ** 2 + b * th[:, 0])
    theta = np.log(4e-4)
    g = pidjax.smoothed_gradient(1, [4e-4], sigma=sigma, pairs=4000, seed=1)
    exact = 2 * a * theta + b
    assert abs(g["grad"][0] - exact) < 4 * g["grad_se"][0]
    # Antithetic pairs cancel the even part exactly: each pair gives (2 a theta + b) eps^2,
    # so the per-pair std is |2 a theta + b| sqrt(2) (chi-square with one degree).
    assert np.std(g["per_pair"][:, 0]) == pytest.approx(abs(exact) * np.sqrt(2), rel=0.08)
    J = pidjax.smoothed_objective(1, [[4e-4]], sigma=sigma, samples=4000, seed=2)
    assert abs(J["value"][0] - (a * (theta**2 + sigma**2) + b * theta)) < 4 * J["se"][0]


def test_score_estimator_sees_the_trend_through_fast_oscillation(monkeypatch):
    # f = theta + A sin(theta / c), c << sigma: the smoothed slope is 1 + A/c cos(theta/c)
    # exp(-sigma^2 / 2c^2) = 1 to 1e-500, while the pathwise slope swings by +-A/c = +-10.
    A, c, sigma = 0.01, 1e-3, 0.05
    _analytic(monkeypatch, lambda th: th[:, 0] + A * np.sin(th[:, 0] / c))
    g = pidjax.smoothed_gradient(1, [4e-4], sigma=sigma, pairs=2000, seed=3)
    assert abs(g["grad"][0] - 1.0) < 4 * g["grad_se"][0]
    assert g["grad_se"][0] < 0.05  # bounded by std(f) / sigma / sqrt(pairs)


def test_optimizer_reaches_an_interior_optimum(monkeypatch):
    target = np.log(1.2e-3)
    _analytic(monkeypatch, lambda th: -((th[:, 0] - target) ** 2))
    h = pidjax.optimize_container(
        1, objective="r_pid", steps=60, pairs=2, start=[2e-4], bounds=[(1e-4, 3e-3)],
        optimizer=optax.adam(optax.cosine_decay_schedule(0.2, 60, 0.05)), progress=False,
    )  # fmt: skip
    assert np.log(h.final[0]) == pytest.approx(target, abs=0.05)
    assert h.simulations.tolist() == [4.0 * (k + 1) for k in range(60)]
    # The slope flattens at the optimum.
    assert np.mean(h.grad_norm[:5]) > 5 * np.mean(h.grad_norm[-5:])


def test_optimizer_stays_in_the_box(monkeypatch):
    # The unconstrained maximum (d0 = 1 m) lies far outside the box.
    _analytic(monkeypatch, lambda th: -((th[:, 0] - 0.0) ** 2))
    lo, hi = 1e-4, 1e-3
    h = pidjax.optimize_container(
        1, steps=40, pairs=1, start=[2e-4], bounds=[(lo, hi)], optimizer=optax.adam(0.1),
        progress=False,
    )  # fmt: skip
    assert np.all(h.design >= lo * (1 - 1e-12)) and np.all(h.design <= hi * (1 + 1e-12))
    assert h.averaged(10)[0] == pytest.approx(hi, rel=0.2)  # it sits at the upper wall


def test_minimize_and_two_parameters(monkeypatch):
    t0, t1 = np.log(5e-3), np.log(8e-3)
    _analytic(monkeypatch, lambda th: (th[:, 0] - t0) ** 2 + 2 * (th[:, 1] - t1) ** 2)
    h = pidjax.optimize_container(
        3, params=("d0", "dv"), maximize=False, steps=60, pairs=2,
        optimizer=optax.adam(optax.cosine_decay_schedule(0.2, 60, 0.05)), progress=False,
    )  # fmt: skip
    np.testing.assert_allclose(np.log(h.averaged(5)), [t0, t1], atol=0.06)
    assert h.design.shape == (60, 2) and h.grad.shape == (60, 2)


def test_history_round_trip(monkeypatch, tmp_path):
    _analytic(monkeypatch, lambda th: th[:, 0])
    path = tmp_path / "h.json"
    h = pidjax.optimize_container(1, steps=3, pairs=1, progress=False, out=path)
    back = pidjax.DesignHistory.load(path)
    np.testing.assert_array_equal(back.design, h.design)
    np.testing.assert_array_equal(back.grad_se, h.grad_se)  # NaN (one pair) survives
    assert back.params == ("d0",) and back.objective == "r_pid"
    json.loads(path.read_text())  # strict JSON: no NaN literals


def test_sigma_schedule_is_used_and_recorded(monkeypatch, tmp_path):
    # f = (theta - t0)^2: a pair's mean is (theta - t0)^2 + sigma^2 eps^2, so each
    # step's value reveals the sigma its runs used.
    t0 = np.log(1e-3)
    _analytic(monkeypatch, lambda th: (th[:, 0] - t0) ** 2)
    sched = [0.4, 0.2, 0.1, 0.05]
    kw = dict(steps=4, pairs=3, seed=5, sigma=0.05, bounds=[(1e-4, 1e-2)], progress=False)
    h = pidjax.optimize_container(1, sigma_schedule=sched, out=tmp_path / "h.json", **kw)
    np.testing.assert_array_equal(h.sigma, sched)
    assert h.settings["sigma"] == 0.05 and h.settings["sigma_schedule"] == sched
    for k, s in enumerate(sched):
        eps = _optimize._normals((5, k), (3, 1))[:, 0]
        expect = np.mean((np.log(h.design[k, 0]) - t0) ** 2 + s**2 * eps**2)
        assert h.value[k] == pytest.approx(expect, rel=1e-12)
    # A callable gives the same history; the saved file keeps the per-step sigma.
    h2 = pidjax.optimize_container(1, sigma_schedule=lambda k: sched[k], **kw)
    np.testing.assert_array_equal(h2.design, h.design)
    np.testing.assert_array_equal(
        pidjax.DesignHistory.load(tmp_path / "h.json").sigma, sched
    )
    # Without a schedule every step uses sigma; a history saved before the field
    # existed loads with sigma None.
    h3 = pidjax.optimize_container(1, **kw)
    np.testing.assert_array_equal(h3.sigma, [0.05] * 4)
    assert h3.settings["sigma_schedule"] is None
    d = h3.to_dict()
    del d["sigma"]
    (tmp_path / "old.json").write_text(json.dumps(d))
    assert pidjax.DesignHistory.load(tmp_path / "old.json").sigma is None


@pytest.mark.parametrize(
    "sched",
    [[0.3, 0.2], [0.3, 0.2, 0.0], [0.3, 1.5, 0.1], [0.3, float("nan"), 0.1], "0.3",
     ["a", "b", "c"], lambda k: -1.0],
)  # fmt: skip
def test_bad_sigma_schedule(sched):
    with pytest.raises(ValueError, match="sigma_schedule"):
        pidjax.optimize_container(1, steps=3, sigma_schedule=sched, progress=False)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(objective="nope"), "objective"),
        (dict(params=("dv",)), "params"),
        (dict(sigma=0.0), "sigma"),
        (dict(bounds=[(2e-3, 1e-3)]), "bounds"),
        (dict(steps=0), "steps"),
        (dict(start=[-1.0]), "start"),
        (dict(fixed={"dv": 1e-3}), "fixed"),
    ],
)
def test_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        pidjax.optimize_container(1, progress=False, **kw)


def test_box_whose_smoothing_leaves_valid_stacks_is_refused():
    # d0 up to 2R = 46 mm keeps the top granule in the groove; 40 mm e^(4 x 0.1) does not.
    with pytest.raises(ValueError, match="not a valid scene"):
        pidjax.optimize_container(3, bounds=[(2e-3, 40e-3)], sigma=0.1, progress=False)
    with pytest.raises(ValueError, match="scene_kind"):
        pidjax.optimize_container((4, 1), progress=False)


# --------------------------------------------------------------------------
# The real simulator.


def test_no_impact_smoothed_bandwidth_is_the_linear_one():
    # At 100 N the PS amplitude (0.05 mm) stays below d0 for every sampled clearance:
    # r_pid = 0 and bandwidth_ps = C / m_ps of the 18.8-kg PS
    # (docs/paper_reading.md#linear-references).
    kw = dict(params=("d0",), F0=100.0, sigma=0.05, t_end=10.0)
    J = pidjax.smoothed_objective(1, [[4e-4]], objective="bandwidth_ps", samples=2, **kw)
    assert J["value"][0] == pytest.approx(25.30 / 18.8, rel=1e-3)
    g = pidjax.smoothed_gradient(1, [4e-4], objective="r_pid", pairs=1, **kw)
    assert g["value"] == 0.0 and g["grad"][0] == 0.0


def _fd_of_J(kind, design, name, sigma, h, samples, **kw):
    pts = np.exp(np.log(design) + np.array([[h], [-h]]))
    J = pidjax.smoothed_objective(kind, pts, objective=name, sigma=sigma, samples=samples,
                                  seed=11, **kw)  # fmt: skip
    d = (J["values"][0] - J["values"][1]) / (2 * h)  # same perturbations on both sides
    pair = 0.5 * (d[: samples // 2] + d[samples // 2 :])
    return pair.mean(), pair.std(ddof=1) / np.sqrt(pair.size)


def test_score_gradient_matches_fd_of_smoothed_objective_chaotic_1_granule():
    # 1 granule, Config 1, 5 kN, 10 s: chaotic (a 1e-10 change grows to 1e-2 by 1.5 s).
    kw = dict(F0=5e3, t_end=10.0)
    g = pidjax.smoothed_gradient(1, [4e-4], objective="r_pid", sigma=0.05, pairs=32, seed=5,
                                 **kw)  # fmt: skip
    fd, fd_se = _fd_of_J(1, [4e-4], "r_pid", 0.05, 0.05, 32, **kw)  # the same batch shape
    z = (g["grad"][0] - fd) / np.hypot(g["grad_se"][0], fd_se)
    assert abs(z) < 3, (g["grad"], g["grad_se"], fd, fd_se)


@pytest.mark.slow
def test_score_gradient_matches_fd_of_smoothed_objective_chaotic_3_granules():
    kw = dict(F0=5e3, t_end=5.0, tol=1e-6)
    for name in ("r_pid", "bandwidth_ps"):
        g = pidjax.smoothed_gradient(3, [7e-3], objective=name, sigma=0.1, pairs=24, seed=5,
                                     **kw)  # fmt: skip
        fd, fd_se = _fd_of_J(3, [7e-3], name, 0.1, 0.1, 48, **kw)
        z = (g["grad"][0] - fd) / np.hypot(g["grad_se"][0], fd_se)
        assert abs(z) < 3, (name, g["grad"], g["grad_se"], fd, fd_se)


@pytest.mark.slow
def test_pathwise_estimator_on_the_same_designs_where_f_is_smooth():
    # 20 ms, ~4 impacts: f is smooth over the smoothing window, so the pathwise
    # ensemble and the score estimator agree with the FD of J (docs/design.md).
    kw = dict(F0=5e3, t_end=0.02, sigma=0.05, pairs=8, seed=3)
    pw = pidjax.smoothed_gradient(1, [4e-4], estimator="pathwise", **kw)
    sc = pidjax.smoothed_gradient(1, [4e-4], **kw)
    assert pw["value"] == pytest.approx(sc["value"], rel=1e-4)  # same designs
    fd, fd_se = _fd_of_J(1, [4e-4], "r_pid", 0.05, 0.05, 16, F0=5e3, t_end=0.02)
    for g in (pw, sc):
        assert abs(g["grad"][0] - fd) < 3 * np.hypot(g["grad_se"][0], fd_se)
    with pytest.raises(ValueError, match="estimator"):
        pidjax.smoothed_gradient(1, [4e-4], estimator="nope", **kw)


def test_optimizer_loop_compiles_once():
    kw = dict(F0=5e3, t_end=0.2, pairs=2, progress=False, sigma=0.05)
    pidjax.optimize_container(1, steps=1, **kw)  # compiles the batch shape
    before = _batch._runner.cache_info().misses
    h = pidjax.optimize_container(1, steps=3, **kw)  # the update asserts one trace
    assert _batch._runner.cache_info().misses == before
    assert h.failed[-1] == 0 and h.simulations[-1] == 12
    assert np.all(np.isfinite(h.value)) and np.all(h.value > 0)


def test_cli_optimize(tmp_path, capsys):
    out, png = tmp_path / "h.json", tmp_path / "h.png"
    rc = cli_main(
        ["optimize", "--granules", "1", "--F0", "100", "--steps", "2", "--pairs", "2",
         "--t-end", "0.2", "--json", "--out", str(out), "--plot", str(png)]
    )  # fmt: skip
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["simulations"] == 8 and res["failed"] == 0 and res["params"] == ["d0"]
    assert pidjax.DesignHistory.load(out).design.shape == (2, 1)
    assert png.stat().st_size > 10_000
    assert cli_main(["optimize", "--granules", "1", "--params", "dv"]) == 2
    assert "params" in capsys.readouterr().err
    rc = cli_main(
        ["optimize", "--granules", "1", "--F0", "100", "--steps", "2", "--pairs", "1",
         "--chains", "2", "--spread", "0.2", "--select-last", "1", "--t-end", "0.2",
         "--json", "--out", str(out), "--plot", str(png)]
    )  # fmt: skip
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["simulations"] == 8 and res["chains"] == 2 and len(res["chain_scores"]) == 2
    assert res["selected"] == int(np.argmax(res["chain_scores"]))
    back = pidjax.DesignHistory.load(out)
    assert len(back.chains) == 2 and back.settings["spread"] == 0.2
    starts = [c["design"][0][0] for c in back.chains]  # the paper's d0 x exp(-+0.2)
    np.testing.assert_allclose(starts, back.settings["start"][0] * np.exp([-0.2, 0.2]))
    assert res["start"] == back.settings["start"]


@pytest.mark.slow
def test_design_study_script_smoke(tmp_path):
    res = subprocess.run(
        [sys.executable, str(ROOT / "studies" / "optimize_clearance.py"), "--smoke",
         "--out", str(tmp_path), "--seed0", "3"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["failed_runs"] == 0
    rec = json.loads((tmp_path / "optimize_clearance.json").read_text())
    assert rec["settings"]["seed0"] == 3
    for study in rec["studies"]:
        for o in study["objectives"].values():
            for run in o["runs"]:  # runs counted: steps x 2 pairs x chains
                chains = 1 if len(study["params"]) == 1 else 2  # SMOKE's chains1, 2
                assert run["chains"] == chains
                assert len(run["chain_finals"]) == (chains if chains > 1 else 0)
                assert run["simulations"] == len(run["history"]["value"]) * 2 * 2 * chains
                assert run["history"]["sigma"][0] > rec["settings"]["sigma"]  # continuation
                assert run["history"]["settings"]["seed"] in (3, 4, 5)  # --seed0 3
    assert (tmp_path / "optimize_clearance.png").stat().st_size > 10_000


def test_design_study_presets_keep_the_optimizer_within_a_quarter_of_the_grid():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "optimize_clearance", ROOT / "studies" / "optimize_clearance.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for name, cfg in mod.PRESETS.items():
        grid, runs = mod.budget(cfg)
        assert grid == (cfg["grid1"] * cfg["samples1"], cfg["grid2"] ** 2 * cfg["samples2"])
        for i, r in zip((1, 2), runs):  # every chain's runs counted
            assert r == cfg[f"steps{i}"] * 2 * cfg[f"pairs{i}"] * cfg[f"chains{i}"]
        for g, r in zip(grid, runs):
            assert r <= 0.25 * g, name
        # Antithetic pairs: the grid's estimator pairs its samples.
        assert cfg["samples1"] % 2 == 0 and cfg["samples2"] % 2 == 0
        assert cfg["average"] <= min(cfg["steps1"], cfg["steps2"])
    assert mod.RESOLVED["samples1"] > mod.FULL["samples1"]


@pytest.mark.slow
def test_gradient_variance_script_smoke(tmp_path):
    res = subprocess.run(
        [sys.executable, str(ROOT / "studies" / "gradient_variance.py"), "--smoke",
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert (tmp_path / "gradient_variance.png").stat().st_size > 10_000


def _two_bumps(th):
    # J over log d0: the global maximum at 2 mm, a 15 % lower one at 0.5 mm,
    # the valley between them at 0.99 mm.
    x = th[:, 0]
    return np.exp(-(((x - np.log(2e-3)) / 0.35) ** 2)) + 0.85 * np.exp(
        -(((x - np.log(0.5e-3)) / 0.35) ** 2)
    )


def test_chains_keep_the_best_basin_and_count_every_run(monkeypatch, tmp_path):
    _analytic(monkeypatch, _two_bumps)
    kw = dict(
        steps=40, pairs=1, start=[0.99e-3], bounds=[(2e-4, 5e-3)], sigma=0.1,
        optimizer=optax.adam(optax.cosine_decay_schedule(0.15, 40, 0.1)),
        progress=False, seed=0,
    )  # fmt: skip
    h = pidjax.optimize_container(
        1, chains=6, select_last=10, out=tmp_path / "h.json", **kw
    )
    finals = np.array([c["final"][0] for c in h.chains])
    # From the valley the chains reach both basins (else this test shows nothing)...
    assert np.any(finals > 1.4e-3) and np.any(finals < 0.7e-3)
    # ...and the answer is the chain in the global one, chosen by its own values.
    assert h.final[0] == pytest.approx(2e-3, rel=0.15)
    scores = [np.mean(c["value"][-10:]) for c in h.chains]
    assert h.selected == int(np.argmax(scores))
    np.testing.assert_allclose([c["score"] for c in h.chains], scores, rtol=1e-12)
    np.testing.assert_array_equal(h.design, h.chains[h.selected]["design"])
    # Every chain's runs are counted, step by step.
    assert h.simulations.tolist() == [6 * 2.0 * (k + 1) for k in range(40)]
    # Chain 0 is the single-chain run with the same seed.
    one = pidjax.optimize_container(1, **kw)
    np.testing.assert_array_equal(h.chains[0]["design"], one.design)
    assert one.chains is None and one.selected == 0
    back = pidjax.DesignHistory.load(tmp_path / "h.json")
    assert back.selected == h.selected
    np.testing.assert_array_equal(back.chains[2]["design"], h.chains[2]["design"])


def test_chains_select_the_lowest_when_minimizing(monkeypatch):
    _analytic(monkeypatch, lambda th: -_two_bumps(th))
    h = pidjax.optimize_container(
        1, chains=6, maximize=False, steps=40, pairs=1, start=[0.99e-3],
        bounds=[(2e-4, 5e-3)], sigma=0.1, seed=0, progress=False,
        optimizer=optax.adam(optax.cosine_decay_schedule(0.15, 40, 0.1)),
    )  # fmt: skip
    finals = np.array([c["final"][0] for c in h.chains])
    assert np.any(finals < 0.7e-3)  # a chain in the other basin, not chosen
    assert h.selected == int(np.argmin([c["score"] for c in h.chains]))
    assert h.final[0] == pytest.approx(2e-3, rel=0.15)


@pytest.mark.parametrize(
    "bad", [dict(chains=0), dict(chains=1.5), dict(select_last=0), dict(select_last=9)]
)
def test_chains_reject_bad_settings(bad):
    with pytest.raises(ValueError, match="chains|select_last"):
        pidjax.optimize_container(1, steps=8, progress=False, **bad)


def test_chain_starts_spread_about_the_start_and_mirror_at_the_walls(monkeypatch):
    _analytic(monkeypatch, _two_bumps)
    h = pidjax.optimize_container(
        1, chains=3, spread=0.5, steps=2, pairs=1, start=[2.5e-4],
        bounds=[(2e-4, 5e-3)], sigma=0.1, progress=False,
    )  # fmt: skip
    lo = np.log(2e-4)
    below = lo + (lo - (np.log(2.5e-4) - 0.5))  # exp(-0.5) x 0.25 mm, mirrored at 0.2 mm
    np.testing.assert_allclose(
        [c["design"][0][0] for c in h.chains],
        [np.exp(below), 2.5e-4, 2.5e-4 * np.exp(0.5)],
        rtol=1e-12,
    )
    assert h.settings["start"] == [2.5e-4]
    with pytest.raises(ValueError, match="spread"):
        pidjax.optimize_container(1, chains=2, spread=-0.1, steps=2, progress=False)
    with pytest.raises(ValueError, match="spread"):
        pidjax.optimize_container(1, spread=0.1, steps=2, progress=False)
