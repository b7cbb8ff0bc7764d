"""Ensembles: perturbation families, standard errors, the plateau, `pidjax run`'s JSON.

Truths used: a PS whose granule never touches a wall is linear, so every
chaotic measure is the same for every member (zero spread, zero SE) and the
bandwidth is C / m_ps (Sect. 3); the standard error of a mean over independent
members is the spread of such means; inside the plateau the ensemble
statistics do not depend on the perturbation size.
"""

import json

import numpy as np
import pytest

import pidjax
from pidjax._ensemble import (
    CHAOTIC_KEYS,
    member_inputs,
    plateau_window,
    summarize,
)
from pidjax.cli import main

T_END = 10.0
# One granule in Config 3 at 5 kN: many impacts, chaotic, a cheap 1D run.
CHAOTIC_SCENE = (1, 3)
CHAOTIC_F0 = 5e3
# One granule, Config 1, at 5 N: the PS moves 0.06 mm, the clearance is
# 0.4 mm, so the granule never touches a wall.
QUIET_F0 = 5.0
N = 8
# Ensembles run one `simulate` call per member (batch="loop"): the whole file
# then shares one compilation with the CLI tests, and one more for the plateau.
LOOP = dict(batch="loop", t_end=T_END)


def _no_impacts_check(ens):
    assert ens["failed"] == 0 and ens["impacts"]["max"] == 0
    for k in CHAOTIC_KEYS:
        e = ens[k]
        assert e["n"] == N
        assert e["std"] <= 1e-12 * abs(e["mean"]) + 1e-15, k
        assert e["se"] <= 1e-12 * abs(e["mean"]) + 1e-15, k
    # The linear 18.8 kg PS: C / m_ps (energy envelope bias 6.5e-5, record 8e-5).
    assert ens["bandwidth_ps"]["mean"] == pytest.approx(25.30 / 18.8, rel=5e-4)


@pytest.mark.parametrize("perturb, scale", [("F0", 1e-4), ("positions", 1e-6)])
def test_scene_without_impacts_has_zero_spread_and_zero_se(perturb, scale):
    ens = pidjax.metrics_ensemble(
        pidjax.paper_scene(1, 1), F0=QUIET_F0, n=N, perturb=perturb, scale=scale, **LOOP
    )
    _no_impacts_check(ens)
    # The members did differ: E_in ~ F0^2 spreads under an F0 jitter.
    if perturb == "F0":
        assert ens["E_in"]["std"] == pytest.approx(2 * scale * ens["E_in"]["mean"], rel=0.6)


def test_member_inputs_perturb_what_they_name():
    scene = pidjax.paper_scene(3, 1)
    scenes, F0s = member_inputs(scene, 5e3, perturb="F0", scale=1e-3, n=400, seed=3)
    rel = F0s / 5e3 - 1
    assert np.std(rel) == pytest.approx(1e-3, rel=0.15) and abs(np.mean(rel)) < 2e-4
    assert all(s is scene for s in scenes)
    scenes, F0s = member_inputs(scene, 5e3, perturb="positions", scale=2e-6, n=6)
    assert np.all(F0s == 5e3)
    p0 = np.asarray(scene.positions)
    for s in scenes:
        d = np.asarray(s.positions) - p0
        assert 0 < np.abs(d).max() < 2e-5  # micrometres, not more
        # Still an admissible layout: raises if a granule overlaps or leaves.
        pidjax.custom_scene(np.asarray(s.positions), s.radii, s.masses, s.size)
    scenes, _ = member_inputs(scene, 5e3, perturb="mu", scale=1e-2, n=300)
    mu = np.array([float(s.material.mu) for s in scenes])
    assert np.std(mu / 0.099 - 1) == pytest.approx(1e-2, rel=0.15)
    # The first members do not depend on the count.
    a, _ = member_inputs(scene, 5e3, perturb="positions", scale=1e-6, n=2, seed=5)
    b, _ = member_inputs(scene, 5e3, perturb="positions", scale=1e-6, n=5, seed=5)
    np.testing.assert_array_equal(a[1].positions, b[1].positions)


def test_bad_perturbation_arguments_name_themselves():
    scene = pidjax.paper_scene(1, 1)
    with pytest.raises(ValueError, match="perturb must be one of"):
        pidjax.metrics_ensemble(scene, F0=100.0, perturb="colour")
    with pytest.raises(ValueError, match="scale must be a finite number >= 0"):
        pidjax.metrics_ensemble(scene, F0=100.0, scale=-1.0)
    with pytest.raises(ValueError, match="target_se"):
        pidjax.metrics_ensemble(scene, F0=100.0, target_se=0.0)
    with pytest.raises(ValueError, match="scales must be strictly increasing"):
        pidjax.plateau(scene, F0=100.0, scales=[1e-4, 1e-6])
    with pytest.raises(ValueError, match="n must be a positive integer >= 2"):
        pidjax.plateau(scene, F0=100.0, scales=[1e-4, 1e-3], n=1)


def test_summary_statistics_and_plateau_window_on_known_numbers():
    s = summarize([1.0, 2.0, 3.0, 4.0, np.nan], ok=[True, True, True, True, True])
    assert s["n"] == 4 and s["mean"] == 2.5
    assert s["std"] == pytest.approx(np.sqrt(5.0 / 3.0))
    assert s["se"] == pytest.approx(np.sqrt(5.0 / 3.0) / 2.0)
    assert np.isnan(summarize([1.0])["se"])

    def row(mean, std, n=100):
        return {"x": {"mean": mean, "std": std, "se": std / np.sqrt(n), "n": n,
                      "se_std": std / np.sqrt(2 * (n - 1))}}  # fmt: skip

    # Below the plateau: a collapsed spread (rows 0, 1); above it: a drift (5).
    table = [row(1.0, 0.01), row(1.05, 0.1), row(2.0, 1.0), row(2.1, 1.05),
             row(1.95, 0.95), row(3.0, 1.0)]  # fmt: skip
    assert plateau_window(table, ["x"], 3.0) == (2, 4)
    # Members that have not separated agree with each other too, with a
    # smaller spread: the plateau is the window whose spread has saturated.
    low = [row(1.0, 0.01), row(1.0, 0.01), row(2.0, 1.0), row(2.05, 1.0)]
    assert plateau_window(low, ["x"], 3.0) == (2, 3)
    assert plateau_window([row(0.0, 1.0), row(5.0, 1.0)], ["x"], 3.0) is None


def test_target_se_sizes_the_ensemble_and_says_if_it_was_met():
    quiet = pidjax.metrics_ensemble(
        pidjax.paper_scene(1, 1), F0=QUIET_F0, n=N, target_se=0.03, **LOOP
    )
    assert quiet["target"]["met"] and quiet["n_members"] == N
    loud = pidjax.metrics_ensemble(
        pidjax.paper_scene(*CHAOTIC_SCENE), F0=CHAOTIC_F0, n=N, target_se=1e-6,
        max_members=2 * N, **LOOP,
    )  # fmt: skip
    assert not loud["target"]["met"] and loud["n_members"] == 2 * N
    assert loud["bandwidth_ps"]["n"] == 2 * N


def test_two_scales_inside_the_plateau_agree():
    # 1e-4 and 1e-2 lie inside this scene's plateau (docs/measures.md).
    p = pidjax.plateau(
        pidjax.paper_scene(*CHAOTIC_SCENE), F0=CHAOTIC_F0, scales=[1e-4, 1e-2], n=32,
        t_end=T_END,
    )  # fmt: skip
    mid, hi = p["table"]
    for k in ("bandwidth_ps", "r_pid", "tb_ps", "decay_time_ps"):
        se = np.hypot(mid[k]["se"], hi[k]["se"])
        assert abs(mid[k]["mean"] - hi[k]["mean"]) <= 2.5 * se, k
        assert mid[k]["std"] > 0 and mid[k]["n"] == 32
    assert (p["plateau_start"], p["plateau_end"]) == (1e-4, 1e-2)
    assert p["energy_residual_max"] < 1e-8 and p["failed"] == 0


@pytest.mark.slow
def test_reported_se_is_the_spread_of_independent_ensemble_means():
    # 48 ensembles of 8 members: the std of 48 means is known to ~10 %.
    means, ses = [], []
    for seed in range(48):
        e = pidjax.metrics_ensemble(
            pidjax.paper_scene(*CHAOTIC_SCENE), F0=CHAOTIC_F0, n=N, seed=1000 + seed,
            **LOOP,
        )  # fmt: skip
        means.append([e[k]["mean"] for k in ("bandwidth_ps", "r_pid", "tb_ps")])
        ses.append([e[k]["se"] for k in ("bandwidth_ps", "r_pid", "tb_ps")])
    spread = np.std(np.array(means), axis=0, ddof=1)
    reported = np.sqrt(np.mean(np.array(ses) ** 2, axis=0))
    np.testing.assert_allclose(spread / reported, 1.0, atol=0.3)


def test_cli_run_json_holds_ensemble_means_with_se_std_and_members(capsys):
    argv = ["run", "--granules", "1", "--config", "3", "--F0", "5e3", "--t-end",
            str(T_END), "--json", "--members", "4"]  # fmt: skip
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    ens = pidjax.metrics_ensemble(pidjax.paper_scene(1, 3), F0=5e3, n=4, **LOOP)
    assert out["n_members"] == 4 and out["ok"] is True
    for k in CHAOTIC_KEYS:
        assert out[k] == pytest.approx(ens[k]["mean"], rel=1e-12), k
        assert out[f"{k}_se"] == pytest.approx(ens[k]["se"], rel=1e-9), k
        assert out[f"{k}_std"] == pytest.approx(ens[k]["std"], rel=1e-9), k
        assert out[f"{k}_std"] > 0
    members = ens["energy_residual"]["members"]
    assert out["energy_residual"] == pytest.approx(np.max(members), rel=1e-12)
    for k in pidjax.METRIC_KEYS:
        assert k in out

    assert main([*argv[:-2], "--single"]) == 0
    one = json.loads(capsys.readouterr().out)
    sol = pidjax.simulate(pidjax.paper_scene(1, 3), F0=5e3, t_end=T_END)
    assert one["n_members"] == 1 and "one sample" in one["note"]
    assert one["bandwidth_ps"] == pytest.approx(
        float(pidjax.metrics(sol)["bandwidth_ps"]), rel=1e-12
    )
    assert one["bandwidth_ps_se"] is None


def test_cli_run_text_says_mean_se_and_members(capsys):
    argv = ["run", "--granules", "1", "--F0", str(QUIET_F0), "--t-end", str(T_END),
            "--members", "3"]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "bandwidth_ps = 1.345 ± " in text and "rad/s (3 members" in text
    assert main([*argv, "--single"]) == 0
    assert "one sample of a chaotic system" in capsys.readouterr().out


def test_decay_time_first_and_last_crossings_on_a_rebounding_energy():
    # Piecewise-linear energy, breakpoints on the grid: linear interpolation
    # is exact, so the crossings of 1/e are known in closed form.
    ts = np.linspace(0.0, 6.0, 601)
    E = np.interp(ts, [0.0, 2.0, 3.0, 5.0, 6.0], [1.0, 0.0, 0.6, 0.0, 0.0])
    first = 2.0 * (1.0 - np.exp(-1.0))
    last = 3.0 + 2.0 * (1.0 - np.exp(-1.0) / 0.6)
    assert float(pidjax.decay_time(E, ts, decay="first")) == pytest.approx(first, abs=1e-12)
    assert float(pidjax.decay_time(E, ts)) == pytest.approx(last, abs=1e-12)
    # Without the rebound both readings agree; a record that ends above 1/e
    # has no last crossing yet, but a first one.
    plain = np.exp(-ts)
    both = [float(pidjax.decay_time(plain, ts, decay=d)) for d in ("first", "last")]
    assert both[0] == both[1] == pytest.approx(1.0, abs=1e-4)
    ends_high = np.where(ts < 4.0, E, 0.6)
    assert np.isnan(float(pidjax.decay_time(ends_high, ts)))
    assert float(pidjax.decay_time(ends_high, ts, decay="first")) == pytest.approx(first)
    with pytest.raises(ValueError, match="decay must be"):
        pidjax.decay_time(E, ts, decay="middle")


def test_wall_reading_is_a_named_choice_with_the_stated_constants():
    E, nu, R, m = 200e9, 0.3, 23.0e-3, 0.4
    E_pair = E / (2 * (1 - nu**2))  # two identical granules
    for wall, (R_w, m_w, E_w) in {
        "granule": (R / 2, m / 2, E_pair),
        "rigid": (R, m, E / (1 - nu**2)),  # a rigid half-space: the sphere's E*
    }.items():
        scene = pidjax.paper_scene(3, 1, wall=wall)
        model = pidjax.make_model(scene, pidjax.HalfSineShock(F0=5e3, t0=1e-3))
        m_eff, R_eff, E_eff = (np.asarray(x) for x in model.contact_constants())
        walls = slice(0, 4 * 3)  # 4 walls x 3 granules, then the 3 pairs
        np.testing.assert_allclose(R_eff[walls], R_w, rtol=1e-14)
        np.testing.assert_allclose(m_eff[walls], m_w, rtol=1e-14)
        np.testing.assert_allclose(E_eff[walls], E_w, rtol=1e-14)
        np.testing.assert_allclose(R_eff[12:], R / 2, rtol=1e-14)  # pairs unchanged
        np.testing.assert_allclose(E_eff[12:], E_pair, rtol=1e-14)
    with pytest.raises(ValueError, match="wall must be"):
        pidjax.paper_scene(1, 1, wall="soft")


@pytest.mark.slow
@pytest.mark.parametrize("script", ["plateau_tables", "wall_reading"])
def test_measure_scripts_smoke(script, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    sweeps = Path(__file__).resolve().parent.parent / "studies"
    out = tmp_path / "out.json"
    res = subprocess.run(
        [sys.executable, str(sweeps / f"{script}.py"), "--smoke", "--out", str(out)],
        capture_output=True, text=True, cwd=sweeps, timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    results = json.loads(out.read_text())
    assert results and all(r["failed"] == 0 for r in results.values())
