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

from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _helpers import fs_for, restitution

import pidjax
from pidjax._integrate import INVALID_INPUT, result_name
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


@pytest.mark.parametrize("wrap", ["jit", "vmap"])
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
    sol = pidjax.simulate(_wall_shot(dim), F0=100.0, t_end=0.01, fs=20_000.0, throw=False)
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
