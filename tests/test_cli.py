"""`pidjax` command line: help with units and defaults, --json, exit codes."""

import functools
import json

import pytest
from PIL import Image

import pidjax
from pidjax.cli import main


def _help(capsys, *argv):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def test_help_shows_units_defaults_and_exit_codes(capsys):
    top = _help(capsys)
    for text in ("run", "sweep", "exit codes", "2  bad input", "3  a failed run"):
        assert text in top
    run = _help(capsys, "run")
    for text in (
        "shock amplitude [N] (default: 5000.0)",
        "horizon [s] (default: 10.0)",
        "shock duration [s] (default: 0.001)",
        "sampling rate [Hz] (default: 2000.0)",
        "solver tolerance [-] (default: 1e-09)",
        "clearance [m]",
        "--animate",
        "animation frame rate [1/s] (default: 15.0)",
        "exit codes",
    ):
        assert text in " ".join(run.split()), text
    sweep = _help(capsys, "sweep")
    for text in (
        "shock amplitudes [N]",
        "(default: 10,50,100,500,1000,2500,5000,7500,10000)",
        "horizon [s] (default: 10.0)",
        "comma list of clearances [m]",
        "members per (scene, F0) [-] (default: 1)",
        "exit codes",
    ):
        assert text in " ".join(sweep.split()), text


def test_run_json_matches_the_linear_oscillator(capsys):
    # The PID-less PS is a damped linear oscillator: decay time M/C, bandwidth C/M.
    rc = main(["run", "--granules", "0", "--F0", "100", "--t-end", "10", "--json"])
    out = json.loads(capsys.readouterr().out)  # exactly one JSON object
    assert rc == 0 and out["ok"] is True and out["result"] == "successful"
    assert out["decay_time_ps"] == pytest.approx(20.0 / 25.30, rel=1e-3)
    assert out["bandwidth_ps"] == pytest.approx(25.30 / 20.0, rel=1e-3)
    assert out["energy_residual"] < 1e-8


def test_run_animate_writes_the_gif(tmp_path, capsys):
    gif = tmp_path / "pid.gif"
    argv = ["run", "--granules", "1", "--config", "2", "--F0", "1e3", "--t-end", "0.5"]
    rc = main([*argv, "--json", "--animate", str(gif), "--frames", "10"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["animation"] == str(gif)
    with Image.open(gif) as im:
        assert im.n_frames == 10


def test_sweep_json(tmp_path, capsys):
    argv = ["sweep", "--granules", "0", "--F0", "100,200", "--t-end", "10"]
    rc = main([*argv, "--out", str(tmp_path / "s"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["lanes"] == 2 and out["failed"] == 0
    assert (tmp_path / "s" / "sweep.nc").exists()
    assert out["max_energy_residual"] < 1e-8


@pytest.mark.parametrize(
    "argv, reason",
    [
        (["run", "--F0", "abc"], "--F0"),
        (["run", "--granules", "4"], "n_granules"),
        (["run", "--granules", "1", "--config", "7"], "config"),
        (["run", "--F0", "-5"], "F0"),
        (["run", "--t-end", "0.5", "--animate", "x.mp4"], "--animate"),
        (["run", "--solver", "rk4"], "--solver"),
        (["sweep", "--F0", "1,x", "--out", "o"], "--F0"),
        (["sweep", "--granules", "1"], "--out"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_exits_2_with_one_line(argv, reason, capsys):
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's own errors
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("pidjax") and reason in err


def test_failed_solve_exits_3(monkeypatch, capsys):
    # A real failure: a smallest step (10 ms) longer than the 1 ms shock pulse.
    monkeypatch.setattr(pidjax, "simulate", functools.partial(pidjax.simulate, dtmin=1e-2))
    rc = main(["run", "--granules", "0", "--F0", "100", "--t-end", "10", "--json"])
    captured = capsys.readouterr()
    out = json.loads(captured.out)  # results are still printed
    assert rc == 3 and out["ok"] is False and out["result"] == "dt_min_reached"
    assert captured.err.strip().splitlines() == [
        "pidjax: the solve failed (dt_min_reached)"
    ]
