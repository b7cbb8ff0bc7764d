"""Faults and hostile input: what must never pass silently or crash.

- Sweep chunks altered on disk are detected by their checksums and computed
  again; killed sweeps resume to the bitwise result of an uninterrupted run.
- Traced inputs meet the checks eager calls make (t0 < t_end, d0 > 0).
- Scenes driven by initial velocities, with a weak shock or none.
- Sample grids too large for memory are refused before anything runs.
- The command line checks outputs and options before any simulation, writes
  atomically, keeps `--json` valid JSON and maps every failure to an exit
  code.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _helpers import fs_for, restitution

import pidjax
from pidjax._integrate import INVALID_INPUT, result_name
from pidjax._results import result_message
from pidjax._scene import PAPER_ALPHA_N

slow = pytest.mark.slow
LANE_KW = dict(t_end=0.05, fs=fs_for(0.05), max_steps=20_000)
ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------
# Chunk content checks


def _small_sweep(out, **kw):
    args = dict(progress=False, chunk_size=1, out=out, **LANE_KW)
    args.update(kw)
    return pidjax.sweep(pidjax.paper_scene(1, 1), [5e3, 1e3], **args)


def test_altered_chunk_is_detected_and_recomputed(tmp_path):
    # A chunk whose values were changed in place (still valid HDF5) used to be
    # trusted: the assembled dataset carried the altered value, silently.
    ref = _small_sweep(tmp_path / "a")
    chunk = tmp_path / "a" / "chunks" / "chunk_00000.nc"
    with h5py.File(chunk, "r+") as f:
        f["bandwidth_ps"][0] = f["bandwidth_ps"][0] + 122.0
    with pytest.warns(pidjax._sweep.ChunkWarning, match=r"chunk_00000.nc.*bandwidth_ps"):
        again = _small_sweep(tmp_path / "a")
    for k in ref.data_vars:
        np.testing.assert_array_equal(again[k].values, ref[k].values, err_msg=k)
    # The recomputed chunk was written back: a third run reads it silently.
    third = _small_sweep(tmp_path / "a")
    np.testing.assert_array_equal(third["bandwidth_ps"].values, ref["bandwidth_ps"].values)


def test_stale_temporaries_are_removed(tmp_path):
    # A write killed between its temporary file and the rename leaves
    # `*.tmp<pid>` behind; the next run of the study removes it (and says so).
    ref = _small_sweep(tmp_path / "a")
    dead = 2**22 + 12345  # above the default pid_max: no such process
    stale = [
        tmp_path / "a" / "chunks" / f"chunk_00001.nc.tmp{dead}",
        tmp_path / "a" / f"sweep.nc.tmp{dead}",
    ]
    for p in stale:
        p.write_bytes(b"partial")
    with pytest.warns(pidjax._sweep.ChunkWarning, match="interrupted write"):
        again = _small_sweep(tmp_path / "a")
    assert not any(p.exists() for p in stale)
    np.testing.assert_array_equal(again["r_pid"].values, ref["r_pid"].values)


def test_broken_manifest_is_named(tmp_path):
    _small_sweep(tmp_path / "a")
    (tmp_path / "a" / "manifest.json").write_text('{"scenes\n": 1')
    with pytest.raises(
        ValueError, match=r"manifest\.json is not a readable sweep manifest"
    ):
        _small_sweep(tmp_path / "a")


@pytest.mark.parametrize(
    "scenes, F0, match",
    [
        (None, [100.0, 100.0], r"F0 holds repeated values \[100\.0\]"),
        ([{"config": 1}, {"config": 1}], [100.0], "same coordinates"),
    ],
)
def test_sweep_refuses_duplicate_coordinates(scenes, F0, match):
    s = pidjax.paper_scene(1, 1)
    entries = s if scenes is None else [(dict(c), s) for c in scenes]
    with pytest.raises(ValueError, match=match):
        pidjax.sweep(entries, F0, progress=False, **LANE_KW)


# --------------------------------------------------------------------------
# Traced inputs meet the eager checks


def _ok_at(t0):
    sol = pidjax.simulate(pidjax.paper_scene(1, 1), F0=5e3, t_end=0.2, t0=t0, fs=2000.0)
    return sol.ok, sol.ledger.E_in[-1]


@pytest.mark.parametrize("wrap", ["jit", pytest.param("vmap", marks=slow)])
def test_traced_t0_beyond_t_end_is_an_error(wrap):
    # Before: t0 = 0.5 s > t_end = 0.2 s under jit ran "successfully" with
    # E_in = 144 J, the pulse cut off at the horizon.
    with pytest.raises(Exception, match=r"t_end must exceed the shock duration t0"):
        if wrap == "jit":
            jax.block_until_ready(jax.jit(_ok_at)(jnp.asarray(0.5)))
        else:
            jax.block_until_ready(jax.vmap(_ok_at)(jnp.asarray([1e-3, 0.5])))


def _zero_clearance_flags(n):
    from pidjax._integrate import _INPUT_MESSAGES, _input_flags

    def flags(d0):
        return _input_flags(pidjax.paper_scene(n, 1, d0=d0), 5e3, 1e-3, 1e-9, 0.05, 1e-14)

    f = np.asarray(jax.jit(flags)(jnp.asarray(0.0)))
    return [m for m, bad in zip(_INPUT_MESSAGES, f) if bad]


@pytest.mark.parametrize("n", [1, 2, 3, 8])
def test_traced_zero_clearance_is_flagged(n):
    # Before: d0 = 0 (refused eagerly) passed every run-time check, so a
    # traced zero clearance ran with ok = True.
    bad = _zero_clearance_flags(n)
    assert bad and bad[0].startswith("container (traced: d0"), bad


def test_traced_zero_clearance_fails_its_lane():
    scenes = jax.vmap(lambda d: pidjax.paper_scene(1, 1, d0=d))(jnp.asarray([4e-4, 0.0]))
    out = pidjax.run_lanes(scenes, [5e3, 5e3], **LANE_KW)
    assert out["result"][0] == 0
    assert out["result"][1] == INVALID_INPUT
    assert result_name(out["result"][1]) == "invalid_input"
    assert result_message(out["result"][1]).startswith("An input of the run is invalid")


@slow
def test_traced_zero_clearance_is_an_error_in_simulate():
    with pytest.raises(Exception, match=r"container \(traced: d0"):
        jax.block_until_ready(
            jax.jit(lambda d: pidjax.simulate(pidjax.paper_scene(1, 1, d0=d), F0=5e3,
                                              **LANE_KW).ok)(jnp.asarray(0.0))
        )  # fmt: skip


# --------------------------------------------------------------------------
# Scenes driven by initial velocities

R_PAIR, M_PAIR, V_PAIR = 23e-3, 0.4, 0.25


def _head_on_pair():
    """Two granules 2 mm apart closing at 2 x 0.25 m/s in a 1 m container."""
    x = [0.5 - R_PAIR - 1e-3, 0.5 + R_PAIR + 1e-3]
    return pidjax.custom_scene(x, R_PAIR, M_PAIR, 1.0, velocities=[V_PAIR, -V_PAIR])


@pytest.fixture(scope="module")
def pair_runs():
    scene = _head_on_pair()
    return {
        F0: pidjax.simulate(scene, F0=F0, t_end=0.05, fs=2000.0, throw=False)
        for F0 in (0.0, 1e-9, 1e-3, 1.0)
    }


@pytest.mark.parametrize("F0", [0.0, 1e-9, 1e-3, 1.0])
def test_head_on_pair_restitution(pair_runs, F0):
    # Before: F0 = 1e-9 and 1e-3 N stopped with dt_min_reached before the
    # first impact (the error scales were those of the shock: 3e-14 m/s),
    # F0 = 0 was refused. The restitution is the damped Hertz law's, which
    # depends on alpha_n alone (Eq. 2 scaled; `restitution`), e = 0.99117.
    sol = pair_runs[F0]
    assert bool(sol.ok), result_name(sol.stats.result)
    assert int(sol.stats.impacts) == 1
    v = np.asarray(sol.velocities[-1])
    e = (v[1] - v[0]) / (2 * V_PAIR)
    assert e == pytest.approx(restitution(PAPER_ALPHA_N), abs=1e-6)
    # The pair's own energy is the budget: E(0) = 2 (m v^2 / 2), and the
    # centre-of-mass frame is at rest, so contact damping takes (1 - e^2) E(0).
    E0 = M_PAIR * V_PAIR**2
    assert float(sol.ledger.E_0) == pytest.approx(E0, rel=1e-12)
    assert float(sol.energy_residual) < 1e-8
    if F0 == 0.0:
        assert float(sol.ledger.W_vis[-1]) == pytest.approx(E0 * (1 - e**2), rel=1e-6)
        assert float(np.max(np.abs(sol.z))) == 0.0  # no force ever reaches the PS


def test_head_on_pair_weak_shock_matches_unit_shock(pair_runs):
    # F0 = 1 N succeeded before; the weak shocks must now agree with it.
    ref = np.asarray(pair_runs[1.0].velocities[-1])
    for F0 in (0.0, 1e-9, 1e-3):
        np.testing.assert_allclose(np.asarray(pair_runs[F0].velocities[-1]), ref, rtol=1e-7)


def _wall_shot(dim):
    r = 33.2e-3
    if dim == 1:
        return pidjax.custom_scene([r + 1e-3], r, 1.2, 2 * r + 1.8e-3, velocities=[-50.0])
    return pidjax.custom_scene(
        [[r + 1e-3, r]], r, 1.2, (2 * r + 1.8e-3, 2 * r), velocities=[[-50.0, 0.0]]
    )


@pytest.mark.parametrize("dim", [1, pytest.param(2, marks=slow)])
def test_fast_granule_into_a_wall(dim):
    # Before: dt_min_reached after 3 steps in 1D and 2D (F0 = 100 N set the
    # scales: 3e-3 m/s against a granule at 50 m/s).
    with pytest.warns(pidjax.ContactStrainWarning):  # 50 m/s: ~7 % strain
        sol = pidjax.simulate(
            _wall_shot(dim), F0=100.0, t_end=0.01, fs=20_000.0, throw=False
        )
    assert bool(sol.ok), result_name(sol.stats.result)
    assert int(sol.stats.impacts) >= 1
    assert float(sol.energy_residual) < 1e-7


def test_zero_shock_needs_initial_motion():
    with pytest.raises(
        ValueError, match=r"F0 must be finite and positive, got 0.0 \(F0 = 0"
    ):
        pidjax.simulate(pidjax.paper_scene(1, 1), F0=0.0, **LANE_KW)
    with pytest.raises(ValueError, match=r"F0 must be finite and positive"):
        pidjax.simulate(_head_on_pair(), F0=-1.0, **LANE_KW)


# --------------------------------------------------------------------------
# Sample grids too large for memory


@pytest.mark.parametrize("kw", [dict(t_end=0.2, fs=1e10), dict(t_end=1e9, fs=2000.0)])
def test_huge_sample_grid_is_refused_up_front(kw):
    # Before: fs = 1e10 Hz over 0.2 s was accepted and grew past 10.7 GB
    # before it was killed. 1 granule in 1D: 7 state channels + time + 6
    # ledger channels = 14 float64 per sample.
    size = (kw["t_end"] * kw["fs"] + 1) * 14 * 8 / 1e9
    msg = rf"fs = {kw['fs']:g} Hz over t_end = {kw['t_end']:g} s .* = {size:.4g} GB"
    with pytest.raises(ValueError, match=msg.replace("+", r"\+")):
        pidjax.simulate(pidjax.paper_scene(1, 1), F0=5e3, **kw)


def test_output_ceiling_can_be_raised_and_lowered():
    from pidjax._integrate import _check_run_args

    args = dict(F0=5e3, t0=1e-3, tol=1e-9, solver="lawson5", entry_fraction=0.05,
                dtmin=1e-14, max_steps=10, channels=14)  # fmt: skip
    n = _check_run_args(t_end=0.2, fs=1e10, max_output_bytes=1e12, **args)
    assert n == 2_000_000_001  # 224 GB: allowed once the ceiling is raised
    with pytest.raises(ValueError, match="above max_output_bytes = 1e-06 GB"):
        _check_run_args(t_end=0.05, fs=fs_for(0.05), max_output_bytes=1e3, **args)
    with pytest.raises(ValueError, match="max_output_bytes must be a positive number"):
        _check_run_args(t_end=0.05, fs=fs_for(0.05), max_output_bytes=0.0, **args)
    # A vmapped batch holds every lane's series at once.
    with pytest.raises(ValueError, match=r"x 4 lanes held at once"):
        pidjax.run_lanes(
            pidjax.stack_scenes([pidjax.paper_scene(1, 1)] * 4), [5e3] * 4, mode="vmap",
            t_end=10.0, fs=2000.0, max_output_bytes=4 * 20_001 * 14 * 8 - 1,
        )  # fmt: skip


# --------------------------------------------------------------------------
# Command line: checks before any simulation, exit codes, JSON


def _main(argv, capsys):
    from pidjax.cli import main

    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's own errors
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def no_solve(monkeypatch):
    """Any attempt to compile or run a simulation fails the test."""

    def refuse(*a, **k):
        raise AssertionError("a simulation started")

    monkeypatch.setattr(pidjax._integrate, "_solve", refuse)
    monkeypatch.setattr(pidjax._batch, "_runner", refuse)
    monkeypatch.setattr(pidjax._optimize, "_score_estimates", refuse)


_RUN = ["run", "--granules", "1", "--t-end", "0.5"]
_SWEEP = ["sweep", "--granules", "1", "--t-end", "0.5", "--F0", "100"]
_OPT = ["optimize", "--granules", "1", "--steps", "1"]
# ({tmp}: a fresh directory holding the file afile.txt)
_BAD_CLI = [
    # Outputs (before: tracebacks, exit 1, after the computation).
    ([*_RUN, "--plot", "/nonexistent/x.png"], "--plot: the directory '/nonexistent'"),
    ([*_RUN, "--animate", "/nonexistent/x.gif"], "--animate: the directory"),
    ([*_RUN, "--animate", "{tmp}/a.gif", "--fps", "0"], "--fps must be"),
    ([*_RUN, "--plot", "{tmp}/x.docx"], "--plot must end in one of"),
    ([*_RUN, "--plot", "{tmp}"], "is a directory"),
    ([*_RUN, "--plot", ""], "--plot must be a file path"),
    (
        [*_RUN, "--animate-span", "0.5,0.1", "--animate", "{tmp}/a.gif"],
        "START < STOP",
    ),
    ([*_SWEEP, "--out", "{tmp}/afile.txt"], "--out: .* exists and is not a directory"),
    ([*_SWEEP, "--out", "/proc/x"], "--out: cannot create the directory '/proc/x'"),
    ([*_SWEEP, "--out", ""], "--out must be a directory path"),
    ([*_OPT, "--out", "/nonexistent/x.json"], "--out: the directory"),
    # Numbers (before: `expected one argument`, or silently dropped items).
    ([*_RUN, "--d0", "-1e-3"], "d0 must be positive, got -0.001"),
    ([*_RUN, "--t0", "-1e-3"], "t0 must be finite and positive"),
    ([*_SWEEP, "--d0", "-1e-3,2e-3", "--out", "{tmp}/o"], "d0 must be positive"),
    (
        [*_SWEEP, "--configs", "1,,2", "--out", "{tmp}/o"],
        "argument --configs: empty",
    ),
    ([*_SWEEP, "--configs", "1,1", "--out", "{tmp}/o"], "--configs holds repeated"),
    (["sweep", "--F0", "100,100", "--out", "{tmp}/o"], "--F0 holds repeated"),
    ([*_SWEEP, "--d0", "", "--out", "{tmp}/o"], "argument --d0: empty item"),
    ([*_SWEEP, "--cpu-devices", "0", "--out", "{tmp}/o"], "--cpu-devices: must be"),
    ([*_OPT, "--lr", "nan"], "--lr must be a finite positive"),
    ([*_RUN, "--t-end", "1e9"], r"t_end = 1e\+09 s .* GB of output"),
    ([*_RUN, "--fs", "1e12", "--t-end", "0.5"], r"fs = 1e\+12 Hz .* GB of output"),
    ([*_RUN, "--fs", "2000", "--max-output-bytes", "1e3"], "above max_output_bytes"),
    # Causes (before: the bounds were blamed for an unknown config).
    (["optimize", "--granules", "1", "--config", "9"], "^pidjax: config must be one of"),
]


@pytest.mark.parametrize("argv, reason", _BAD_CLI, ids=[r[:24] for _, r in _BAD_CLI])
def test_bad_cli_input_exits_2_before_any_simulation(
    argv, reason, tmp_path, capsys, no_solve
):
    (tmp_path / "afile.txt").write_text("x")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc, out, err = _main(argv, capsys)
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert re.search(reason, err), err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_json_output_has_no_bare_nan(monkeypatch, capsys):
    # Before: a NaN measure was printed as the bare token NaN (not JSON).
    def nan_metrics(sol, **kw):
        m = dict(pidjax._metrics.metrics(sol, **kw))
        m["tb_ps"] = jnp.nan
        return m

    monkeypatch.setattr(pidjax, "metrics", nan_metrics)
    rc, out, _ = _main(["run", "--granules", "0", "--F0", "100", "--t-end", "1", "--json",
                        "--single"], capsys)  # fmt: skip

    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    body = json.loads(out, parse_constant=refuse)
    assert rc == 0 and body["tb_ps"] is None


def test_unwritable_output_is_exit_3_without_temporaries(tmp_path, capsys, monkeypatch):
    # A full disk while the figure is written: one line, exit 3, nothing left.
    from matplotlib.figure import Figure

    def full_disk(self, fname, **kw):
        Path(fname).write_bytes(b"\x89PNG partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", full_disk)
    png = tmp_path / "x.png"
    rc, _, err = _main(["run", "--granules", "0", "--F0", "100", "--t-end", "1",
                        "--plot", str(png)], capsys)  # fmt: skip
    assert rc == 3, err
    assert err.strip().splitlines()[-1].startswith("pidjax: the run failed: ")
    assert "No space left on device" in err and str(png) in err
    assert list(tmp_path.iterdir()) == []


def test_interrupted_figure_leaves_no_truncated_file(tmp_path, monkeypatch):
    # Before: a SIGTERM during `run --plot` left a 0-byte PNG. The figure is
    # now written to a temporary file and renamed, so an interruption (here a
    # SystemExit half-way through savefig, as a signal handler raises) leaves
    # the target absent, and the next write removes the orphan temporary.
    from matplotlib.figure import Figure

    from pidjax.plotting import time_history

    sol = pidjax.simulate(pidjax.paper_scene(0), F0=100.0, t_end=1.0, fs=2000.0)
    real = Figure.savefig

    def killed(self, fname, **kw):
        Path(fname).write_bytes(b"")
        raise SystemExit(143)

    png = tmp_path / "pid.png"
    monkeypatch.setattr(Figure, "savefig", killed)
    with pytest.raises(SystemExit):
        time_history(sol, path=png)
    assert not png.exists()
    orphan = tmp_path / "pid.png.tmp4194304999"  # a writer that died
    orphan.write_bytes(b"")
    monkeypatch.setattr(Figure, "savefig", real)
    time_history(sol, path=png)
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pid.png"]


def test_interrupted_animation_leaves_no_truncated_file(tmp_path, monkeypatch):
    # The GIF is written through a temporary file too: interrupted before its
    # rename, the target does not exist (before: written in place).
    from pidjax.plotting import animate

    sol = pidjax.simulate(pidjax.paper_scene(1, 2), F0=1e3, t_end=0.05, fs=2000.0)
    anim = animate(sol, None, max_frames=3)

    def killed(fd):
        raise SystemExit(143)

    monkeypatch.setattr(pidjax._atomic.os, "fsync", killed)
    gif = tmp_path / "pid.gif"
    with pytest.raises(SystemExit):
        anim.save(gif)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    anim.save(gif)
    assert gif.read_bytes()[:6] == b"GIF89a"


def test_interrupted_optimize_history_says_partial(tmp_path, monkeypatch):
    # Before: the history written after each step had no mark of completion,
    # so the file of a run killed after step 1 of 3 read as a finished study.
    calls = []

    def fake(prob, thetas, pairs, seeds, chunk=None, sigma=None):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        est = dict(value=1.0, value_se=0.1, grad=np.zeros(len(prob.params)),
                   grad_se=np.zeros(len(prob.params)), simulations=2, failed=0)  # fmt: skip
        return [est for _ in thetas]

    monkeypatch.setattr(pidjax._optimize, "_score_estimates", fake)
    out = tmp_path / "h.json"
    with pytest.raises(KeyboardInterrupt):
        pidjax.optimize_container((1, 1), steps=3, out=out, progress=False, t_end=0.05)
    body = json.loads(out.read_text())
    assert body["complete"] is False and body["steps_done"] == 1
    assert body["steps_planned"] == 3
    calls.clear()  # one step: the interruption never comes
    pidjax.optimize_container((1, 1), steps=1, out=out, progress=False, t_end=0.05)
    body = json.loads(out.read_text())
    assert body["complete"] is True and body["steps_done"] == 1
    assert isinstance(pidjax.DesignHistory.load(out), pidjax.DesignHistory)


def _tmpfs(path, size):
    path.mkdir()
    rc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                        capture_output=True)  # fmt: skip
    if rc.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")


def test_full_disk_during_a_sweep(tmp_path):
    # Before: h5netcdf's writer hit "No space left on device", then the
    # interpreter crashed (exit 139), leaving chunk and sweep.nc temporaries.
    ref = _small_sweep(tmp_path / "ref")  # also sizes the files
    chunk = (tmp_path / "ref" / "chunks" / "chunk_00000.nc").stat().st_size
    manifest = (tmp_path / "ref" / "manifest.json").stat().st_size
    assert chunk > 2 * 4096 > manifest
    disk = tmp_path / "disk"
    _tmpfs(disk, 8192)
    try:
        with pytest.raises(OSError, match=r"cannot write .*chunk_00000\.nc.*No space left"):
            _small_sweep(disk / "s")
        left = sorted(p.name for p in (disk / "s").rglob("*") if p.is_file())
        assert left == ["manifest.json"], left
    finally:
        subprocess.run(["umount", str(disk)], check=True)
    assert ref["ok"].values.all()


# --------------------------------------------------------------------------
# Messages naming the right cause


@pytest.mark.parametrize(
    "call, match",
    [
        # Before: "container must be finite, got [1.092, nan]".
        (lambda: pidjax.paper_scene(3, d0=1.0), r"d0 = 1.0 m is too wide .* 2 R = 0.046"),
        (lambda: pidjax.paper_scene(8, d0=0.04), r"d0 = 0.04 m is too wide"),
        # Before: "C = 25.3 N s/m makes the PS critically or over-damped".
        (lambda: pidjax.custom_scene([0.05], 0.02, 19.999, 0.1),
         r"masses: total granule mass 19.999 kg leaves the PS a mass .* = 0.001 kg"),
        # Before: IndexError; "F0s must be ..." for a NaN scale.
        (lambda: pidjax.metrics_ensemble(pidjax.paper_scene(1), F0=5e3, n=0),
         r"n must be a positive integer"),
        (lambda: pidjax.metrics_ensemble(pidjax.paper_scene(1), F0=5e3, scale=np.nan),
         r"scale must be a finite"),
        (lambda: pidjax.metrics_ensemble(pidjax.paper_scene(1), F0=-1.0), r"^F0 must be"),
        # Before: "bounds: the design ... is not a valid scene" for config 9.
        (lambda: pidjax.optimize_container((1, 9)), r"^config must be one of \[1, 2, 3\]"),
    ],
)  # fmt: skip
def test_messages_name_the_cause(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_too_wide_smoothing_suggests_valid_bounds():
    # Before: `pidjax optimize --sigma 0.15` (3 granules, default box) failed
    # with a NaN-container message and no way out. Now the message names the
    # clearance limit and a box valid at that sigma, which is then accepted.
    with pytest.raises(ValueError, match=r"too wide") as info:
        pidjax._optimize._Problem(3, objective="r_pid", params="d0", F0=5e3, sigma=0.15,
                                  bounds=None, fixed=None, run_kw={})  # fmt: skip
    found = re.search(r"bounds ([0-9.e-]+),([0-9.e-]+) \[m\]", str(info.value))
    assert found, str(info.value)
    lo, hi = float(found[1]), float(found[2])
    assert hi * np.exp(4 * 0.15) <= 2 * 23e-3 * (1 + 1e-3)
    pidjax._optimize._Problem(3, objective="r_pid", params="d0", F0=5e3, sigma=0.15,
                              bounds=[(lo, hi)], fixed=None, run_kw={})  # fmt: skip


# --------------------------------------------------------------------------
# Contacts beyond Hertz theory


def test_strain_beyond_hertz_is_reported_and_warned_once():
    # One granule under 1e7 N: the measured overlap reached 1.49 mm on R =
    # 33.2 mm (4.5 %), and nothing said so. The strain limit is 1 %
    # (`HERTZ_STRAIN_LIMIT`: contact radius a tenth of the radius).
    scene = pidjax.paper_scene(1, 1)
    with pytest.warns(pidjax.ContactStrainWarning, match=r"strain .* was 0.04") as rec:
        sol = pidjax.simulate(scene, F0=1e7, **LANE_KW)
    assert len([w for w in rec if w.category is pidjax.ContactStrainWarning]) == 1
    strain = float(sol.stats.max_strain)
    assert strain == pytest.approx(float(sol.stats.max_overlap) / 33.2e-3, rel=1e-12)
    assert 0.03 < strain < 0.06
    assert float(pidjax.metrics(sol)["max_strain"]) == strain
    # An ordinary shock stays silent (warnings are errors in this suite).
    quiet = pidjax.simulate(scene, F0=5e3, **LANE_KW)
    assert 0 < float(quiet.stats.max_strain) < 1e-2


# --------------------------------------------------------------------------
# Fault injection: a sweep killed at random moments, then a chunk corrupted

_KILL_SWEEP = [
    "sweep", "--granules", "1", "--configs", "1,2,3", "--F0", "1e3,5e3,1e4",
    "--ensemble", "2", "--t-end", "2", "--chunk-size", "1",
]  # fmt: skip


def _cli(out, *, wait=True):
    """The sweep as a subprocess: run to the end (a CompletedProcess with its
    output), or started (`wait=False`, a Popen without pipes, to be killed)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    argv = [sys.executable, "-m", "pidjax.cli", *_KILL_SWEEP, "--json", "--out", str(out)]
    if wait:
        return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    return subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip


def _data(path):
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return {k: ds[k].values.copy() for k in ds.data_vars}


@slow
def test_sweep_survives_random_kills_and_a_corruption(tmp_path):
    ref = _cli(tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr
    expected = _data(tmp_path / "ref" / "sweep.nc")
    out, chunks = tmp_path / "killed", tmp_path / "killed" / "chunks"
    rng = np.random.default_rng(7)
    kills = 0
    while kills < 5:
        before = len(list(chunks.glob("chunk_*.nc"))) if chunks.exists() else 0
        proc = _cli(out, wait=False)
        # Kill once this run has written a chunk of its own, a random moment
        # later: inside the chunk loop (its writes and renames), not in the
        # import or the compilation.
        while proc.poll() is None and len(list(chunks.glob("chunk_*.nc"))) <= before:
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.15))
        if proc.poll() is not None:
            proc.wait()
            break  # finished before the kill: nothing left to interrupt
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills += 1
    assert kills >= 5, f"only {kills} kills landed: the sweep finished too early"
    final = _cli(out)
    assert final.returncode == 0, final.stderr
    assert not list(out.rglob("*.tmp*"))
    got = _data(out / "sweep.nc")
    assert sorted(got) == sorted(expected)
    for k in expected:
        np.testing.assert_array_equal(got[k], expected[k], err_msg=k)
    # One chunk altered in place (valid HDF5, one value changed): reported
    # on stderr, recomputed, and the study is again bitwise the reference.
    with h5py.File(chunks / "chunk_00004.nc", "r+") as f:
        f["bandwidth_ps"][0] = f["bandwidth_ps"][0] * 1.5
    again = _cli(out)
    assert again.returncode == 0, again.stderr
    err = again.stderr
    assert "ChunkWarning" in err and "chunk_00004.nc" in err and "checksum" in err, err
    got = _data(out / "sweep.nc")
    for k in expected:
        np.testing.assert_array_equal(got[k], expected[k], err_msg=k)
