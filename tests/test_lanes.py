"""Batched lanes: the lane-shared conditional, the batching-mode picker and
its record in sweeps and ensembles, the refusal of unknown modes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pidjax
from pidjax._batch import LANE_KEYS, pick_mode
from pidjax._lanes import lane_cond


def _branches(calls):
    def costly(v):
        jax.debug.callback(lambda: calls.append(1))
        return 2.0 * v + 1.0

    return costly, lambda v: -v


@pytest.mark.parametrize("x", [[-1.0, 2.0, -3.0, 4.0], [-1.0, -2.0, -3.0, -4.0]])
def test_lane_cond_gives_each_lane_its_own_branch(x):
    x = jnp.asarray(x)
    costly, cheap = _branches([])
    got = jax.vmap(lambda v: lane_cond(v > 0, costly, cheap, v))(x)
    expected = np.where(np.asarray(x) > 0, 2.0 * np.asarray(x) + 1.0, -np.asarray(x))
    np.testing.assert_array_equal(np.asarray(got), expected)
    # Outside vmap: lax.cond's value.
    assert float(lane_cond(x[1] > 0, costly, cheap, x[1])) == expected[1]


def test_lane_cond_skips_the_branch_no_lane_needs():
    # vmap turns lax.cond into a select: its costly branch runs for every
    # batch, needed or not. lane_cond runs it only when some lane needs it.
    none_need = jnp.asarray([-1.0, -2.0, -3.0])
    some_need = jnp.asarray([-1.0, 2.0, -3.0])
    for cond, expected in ((jax.lax.cond, (1, 1)), (lane_cond, (0, 1))):
        counts = []
        for x in (none_need, some_need):
            calls = []
            costly, cheap = _branches(calls)
            f = jax.jit(jax.vmap(lambda v, c=cond, a=costly, b=cheap: c(v > 0, a, b, v)))
            jax.block_until_ready(f(x))
            jax.effects_barrier()
            counts.append(min(len(calls), 1))
        assert tuple(counts) == expected, cond


def test_pick_mode_rule():
    # The rule measured on CPU (docs/batching.md): the per-device loop at every
    # batch size; accelerators batch from two lanes per device.
    for lanes in (1, 4, 16, 64):
        assert pick_mode("auto", lanes, "cpu") == "map"
    assert pick_mode("auto", 1, "gpu") == "map"
    assert pick_mode("auto", 2, "gpu") == "vmap"
    assert pick_mode("auto", 64, "tpu") == "vmap"
    assert pick_mode("auto", 8) == pick_mode("auto", 8, jax.local_devices()[0].platform)
    for mode in ("map", "vmap"):  # an explicit mode is kept on any platform
        assert pick_mode(mode, 16, "cpu") == mode
        assert pick_mode(mode, 16, "gpu") == mode


@pytest.mark.parametrize("mode", ["MAP", "pmap", "", None, 1])
def test_pick_mode_refuses_unknown_mode(mode):
    with pytest.raises(ValueError, match="mode must be 'map', 'vmap' or 'auto'"):
        pick_mode(mode, 4)


def _fake_run_lanes(seen):
    def run_lanes(scenes, F0s, **kw):
        seen.append(kw.get("mode"))
        n = np.asarray(F0s).shape[0]
        out = {k: np.ones(n) for k in LANE_KEYS}
        out["result"] = np.zeros(n)
        out["max_strain"] = np.zeros(n)
        return out

    return run_lanes


@pytest.mark.parametrize("mode", [None, "auto", "map", "vmap"])
def test_sweep_runs_and_records_the_picked_mode(monkeypatch, mode):
    seen = []
    monkeypatch.setattr(pidjax._sweep, "run_lanes", _fake_run_lanes(seen))
    kw = {} if mode is None else {"mode": mode}
    ds = pidjax.sweep(pidjax.paper_scene(1), [50.0, 100.0], t_end=0.3, progress=False, **kw)
    per_device = -(-4 * jax.local_device_count() // jax.local_device_count())
    expected = pick_mode(mode or "auto", per_device)
    assert set(seen) == {expected}
    assert ds.attrs["mode"] == expected
    assert ds.attrs["mode_requested"] == (mode or "auto")


@pytest.mark.parametrize("mode", [None, "auto", "map", "vmap"])
def test_metrics_ensemble_runs_and_returns_the_picked_mode(monkeypatch, mode):
    seen = []
    monkeypatch.setattr(pidjax._ensemble, "run_lanes", _fake_run_lanes(seen))
    kw = {} if mode is None else {"mode": mode}
    e = pidjax.metrics_ensemble(pidjax.paper_scene(1), F0=100.0, n=4, t_end=0.3, **kw)
    expected = pick_mode(mode or "auto", -(-4 // min(jax.local_device_count(), 4)))
    assert seen == [expected]
    assert e["mode"] == expected


def test_bad_mode_is_refused_before_running(monkeypatch):
    seen = []
    monkeypatch.setattr(pidjax._sweep, "run_lanes", _fake_run_lanes(seen))
    monkeypatch.setattr(pidjax._ensemble, "run_lanes", _fake_run_lanes(seen))
    with pytest.raises(ValueError, match="mode must be"):
        pidjax.sweep(pidjax.paper_scene(1), [50.0], t_end=0.3, mode="pmap", progress=False)
    with pytest.raises(ValueError, match="mode must be"):
        pidjax.metrics_ensemble(pidjax.paper_scene(1), F0=100.0, n=2, t_end=0.3, mode="x")
    with pytest.raises(ValueError, match="mode: only with batch='lanes'"):
        pidjax.metrics_ensemble(
            pidjax.paper_scene(1), F0=100.0, n=2, t_end=0.3, batch="loop", mode="map"
        )
    assert seen == []
