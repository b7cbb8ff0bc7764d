"""Batched lanes and sweeps: batch equals a loop, sharded equals unsharded,
one compilation per scene kind, failed lanes reported, interrupted sweeps resume."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import jax
import numpy as np
import pytest
import xarray as xr

import pidjax

T_END = 0.3  # short horizons: these tests check plumbing, not physics
# Batched and single runs are compiled into different XLA programs that round
# differently; an adaptive solver's step decisions then differ and the chaotic
# dynamics amplifies the difference (measured: 1e-8 after 0.05 s, 3e-4 after
# 1 s). So batch-vs-loop is compared over a short window, to a tolerance.
T_SHORT = 0.05
KEYS = ("bandwidth_ps", "bandwidth_sys", "r_pid", "r_ps")
ATOL = {"r_pid": 1e-4, "r_ps": 1e-4}  # percent of E_in


@pytest.fixture(scope="module")
def lanes():
    scenes = [pidjax.paper_scene(1, c) for c in (1, 2, 3)]
    return pidjax.stack_scenes(scenes), np.array([5e3, 1e3, 2.5e3]), scenes


def _assert_lanes_are_single_runs(out, scenes, F0s):
    """Each lane's measures equal one `simulate` of its scene and F0 over the
    short window; returns the single runs' metrics for further checks."""
    refs = []
    for i, (scene, F0) in enumerate(zip(scenes, F0s)):
        ref = pidjax.metrics(pidjax.simulate(scene, F0=F0, t_end=T_SHORT))
        for k in KEYS:
            np.testing.assert_allclose(
                out[k][i], float(ref[k]), rtol=1e-7, atol=ATOL.get(k, 0), err_msg=k
            )
        assert abs(out["energy_residual"][i] - float(ref["energy_residual"])) < 1e-8
        refs.append(ref)
    assert np.all(out["result"] == 0)
    return refs


def test_map_batch_equals_loop_of_single_runs(lanes):
    stacked, F0s, scenes = lanes
    out = pidjax.run_lanes(stacked, F0s, t_end=T_SHORT)
    refs = _assert_lanes_are_single_runs(out, scenes, F0s)
    for i, ref in enumerate(refs):
        assert out["steps"][i] == pytest.approx(float(ref["steps"]), rel=0.05)


def test_vmap_batch_equals_map_batch(lanes):
    stacked, F0s, _ = lanes
    a = pidjax.run_lanes(stacked, F0s, t_end=T_SHORT, mode="map")
    b = pidjax.run_lanes(stacked, F0s, t_end=T_SHORT, mode="vmap")
    for k in KEYS:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-7, atol=ATOL.get(k, 0), err_msg=k)


def test_vmap_lanes_equal_single_simulate_runs(lanes):
    # The batched lanes (vmap, with the lane-shared conditionals of
    # pidjax._lanes) against one `simulate` per lane: the same measures to
    # round-off over the short window (same compilation as the test above).
    stacked, F0s, scenes = lanes
    out = pidjax.run_lanes(stacked, F0s, t_end=T_SHORT, mode="vmap")
    refs = _assert_lanes_are_single_runs(out, scenes, F0s)
    for i, ref in enumerate(refs):
        assert out["impacts"][i] == float(ref["impacts"])


def test_one_compilation_per_scene_kind(lanes):
    # The lane function is wrapped in eqx.debug.assert_max_traces(max_traces=1):
    # new layouts, clearances and F0 of the same kind must not retrace.
    stacked, F0s, _ = lanes
    pidjax.run_lanes(stacked, F0s, t_end=T_END)
    other = pidjax.stack_scenes(
        [pidjax.paper_scene(1, 1, d0=d) for d in (3e-4, 5e-4, 6e-4)]
    )
    pidjax.run_lanes(other, F0s * 1.1, t_end=T_END)


def test_stack_scenes_refuses_mixed_kinds():
    with pytest.raises(ValueError, match="one kind"):
        pidjax.stack_scenes([pidjax.paper_scene(1), pidjax.paper_scene(2)])


def test_failed_lane_is_reported_not_fatal():
    scenes = [(dict(config=1), pidjax.paper_scene(1, 1))]
    # F0 = 10 N never touches a wall (a few hundred steps); 5 kN needs thousands.
    ds = pidjax.sweep(scenes, [10.0, 5e3], t_end=T_END, max_steps=2000, progress=False)
    ok = ds["ok"].sel(member=0, scene=0).values
    assert ok.tolist() == [True, False]
    assert np.isnan(ds["bandwidth_ps"].sel(member=0, scene=0, F0=5e3))
    assert ds["result"].sel(member=0, scene=0, F0=5e3) != 0
    assert np.isfinite(ds["bandwidth_ps"].sel(member=0, scene=0, F0=10.0))


def test_ensemble_spread_and_dataset_layout(tmp_path):
    ds = pidjax.sweep(
        [({"config": 1}, pidjax.paper_scene(1, 1))],
        [5e3],
        ensemble=3,
        scale=1e-10,
        t_end=T_END,
        out=tmp_path,
        progress=False,
    )
    assert dict(ds.sizes) == {"scene": 1, "F0": 1, "member": 3}
    F0_lane = ds["F0_lane"].values.ravel()
    assert F0_lane[0] == 5e3 and np.all(np.abs(F0_lane / 5e3 - 1) < 1e-8)
    assert ds.attrs["pidjax_version"] == pidjax.__version__
    # The batching mode the picker chose for this device and chunk is the
    # one recorded (on CPU the rule's "map").
    per_device = -(-4 * jax.local_device_count() // jax.local_device_count())
    assert ds.attrs["mode"] == pidjax._batch.pick_mode("auto", per_device)
    assert ds.attrs["mode_requested"] == "auto"
    disk = xr.open_dataset(tmp_path / "sweep.nc", engine="h5netcdf")
    np.testing.assert_array_equal(disk["bandwidth_ps"].values, ds["bandwidth_ps"].values)
    disk.close()
    np.testing.assert_allclose(
        ds["bandwidth_ps_mean"].values, ds["bandwidth_ps"].mean("member").values
    )


_SWEEP_SCRIPT = textwrap.dedent(
    """
    import sys, jax
    jax.config.update("jax_enable_x64", True)
    import pidjax
    scenes = [({"config": c}, pidjax.paper_scene(1, c)) for c in (1, 2)]
    pidjax.sweep(scenes, [100.0, 1e3, 5e3], t_end=0.3, out=sys.argv[1], chunk_size=1,
                 progress=False)
    """
)


@pytest.mark.slow
def test_sweep_killed_three_times_resumes_without_loss_or_duplicates(tmp_path):
    out = tmp_path / "sweep"
    script = tmp_path / "run.py"
    script.write_text(_SWEEP_SCRIPT)
    rng = np.random.default_rng(1)
    n_chunks = 6
    kills = 0
    for _ in range(3):
        proc = subprocess.Popen([sys.executable, str(script), str(out)])
        # Wait until at least one more chunk is on disk, then kill at a random moment.
        before = len(list((out / "chunks").glob("chunk_*.nc"))) if out.exists() else 0
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            done = len(list((out / "chunks").glob("chunk_*.nc"))) if out.exists() else 0
            if done > before:
                break
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 0.3))
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            kills += 1
        proc.wait()
    assert kills >= 1
    subprocess.run([sys.executable, str(script), str(out)], check=True)
    chunks = sorted((out / "chunks").glob("chunk_*.nc"))
    assert [p.name for p in chunks] == [f"chunk_{i:05d}.nc" for i in range(n_chunks)]
    lanes = np.concatenate(
        [xr.open_dataset(p, engine="h5netcdf")["lane"].values for p in chunks]
    )
    assert sorted(lanes.tolist()) == list(range(n_chunks))
    ds = xr.open_dataset(out / "sweep.nc", engine="h5netcdf")
    assert bool(ds["ok"].all())
    # Same numbers as an uninterrupted run of the same study (same chunking,
    # hence the same compiled program).
    ref = pidjax.sweep(
        [({"config": c}, pidjax.paper_scene(1, c)) for c in (1, 2)],
        [100.0, 1e3, 5e3],
        t_end=0.3,
        chunk_size=1,
        progress=False,
    )
    np.testing.assert_array_equal(ds["bandwidth_ps"].values, ref["bandwidth_ps"].values)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["F0"] == [100.0, 1e3, 5e3]
    ds.close()


@pytest.mark.slow  # a subprocess with two CPU devices (~17 s); .ci/run runs it
def test_sharded_equals_unsharded_on_two_cpu_devices(tmp_path):
    code = textwrap.dedent(
        """
        import os
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        import pidjax
        assert jax.local_device_count() == 2
        scenes = pidjax.stack_scenes([pidjax.paper_scene(1, c) for c in (1, 2, 3)])
        F0s = np.array([5e3, 1e3, 2.5e3])
        a = pidjax.run_lanes(scenes, F0s, t_end=0.5, n_devices=2)
        b = pidjax.run_lanes(scenes, F0s, t_end=0.5, n_devices=1)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        print("identical")
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "identical" in res.stdout
