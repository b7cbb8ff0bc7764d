"""Batched runs: many lanes (scenes x F0 x ensemble members) in one compilation.

A *lane* is one simulation: a scene (any layout of one scene kind: same
dimension and granule count) and one F0. Lanes are stacked into one pytree and
run by a single jitted function that returns only the measures of
`pidjax.metrics` (lean output: no time series leave the device).

Two batching modes (`mode=`):

- `"map"` (default on CPU): each device runs its lanes one after another in
  its own loop (`lax.map`); lanes are split across the local devices, each
  slice committed to its device (`jax.device_put`) and run there
  concurrently. A lane costs its own steps only: no lane waits for the
  slowest. This follows the measured trap of vmapped adaptive solves on CPU
  (every lane runs to the longest lane's step count, and the output buffer in
  the batched loop carry is copied at every step).
- `"vmap"`: lanes advance together in one vectorized loop per device, the
  classic JAX batch (`_solve(..., batched=True)`: the controller's and the
  solver's conditionals skip their costly branch whenever no lane needs it,
  `pidjax._lanes`); meant for accelerators.
- `"auto"` (`pick_mode`): the faster of the two for the device platform, by
  a rule from measurements (docs/batching.md). On CPU that is "map" at every
  batch size measured (1-64 lanes of 1 and 3 granules; jax 0.4.31 and
  0.12.1): a vmapped lane-step costs more than a lane-step of the loop (no
  SIMD gain over lanes of a few contacts, both branches of every per-lane
  choice), every lane waits for the slowest, and a step's samples are
  written for as many samples as the lane with the most in that step. On
  other platforms (GPU, TPU) "vmap" from 2 lanes per device: a loop of one
  lane at a time leaves such a device idle (not measured here: no
  accelerator was available).

Sweep ensembles (`ensemble_F0`): member k of a lane runs with
`F0 * (1 + scale * xi_k)`, xi_0 = 0 and xi_k standard normal (seeded). The
ensembles of `pidjax._ensemble` (`metrics_ensemble`, `plateau`) perturb any
of several inputs and report standard errors.
"""

from __future__ import annotations

import concurrent.futures
import functools
import weakref

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from . import _config
from ._config import UNSET, RunConfig
from ._integrate import (
    _check_run_args,
    _input_flags,
    _output_channels,
    _ps_frequency,
    _solve,
    _warn_if_strained,
)
from ._metrics import METRIC_KEYS, metrics
from ._results import RESULTS, as_results, stored_code
from ._scene import Scene1D, Scene2D

LANE_KEYS = METRIC_KEYS + ("result", "max_overlap", "max_impact_speed", "max_strain")


def stack_scenes(scenes):
    """Stack scenes of one kind (same type and granule count) along a lane axis."""
    kinds = {(type(s).__name__, s.n_granules) for s in scenes}
    if len(kinds) != 1:
        raise ValueError(
            f"scenes must share one kind (dimension and granule count), got {sorted(kinds)}"
        )
    return jtu.tree_map(lambda *xs: jnp.stack(xs), *scenes)


def _lane(
    scene, F0, t0, ts, tol, entry_fraction, dtmin, *, solver, max_steps, envelope,
    decay="last", batched=False,
):  # fmt: skip
    # Invalid lane inputs (e.g. a clearance driven negative) do not raise,
    # which would stop the whole batch: the lane is marked invalid_input.
    bad = jnp.any(_input_flags(scene, F0, t0, tol, entry_fraction, dtmin, ts[-1]))
    sol = _solve(
        scene,
        F0,
        t0,
        ts,
        tol,
        entry_fraction,
        dtmin,
        solver_name=solver,
        max_steps=max_steps,
        check_inputs=False,
        batched=batched,
    )
    out = metrics(sol, envelope=envelope, decay=decay)
    result = RESULTS.where(bad, RESULTS.invalid_input, as_results(sol.stats.result))
    out["result"] = stored_code(result)
    out["max_overlap"] = sol.stats.max_overlap
    out["max_impact_speed"] = sol.stats.max_impact_speed
    out["max_strain"] = sol.stats.max_strain
    return {k: jnp.asarray(out[k], dtype=jnp.result_type(float)) for k in LANE_KEYS}


@functools.lru_cache(maxsize=32)
def _runner(
    mode: str, solver: str, max_steps: int, envelope: str, shapes: tuple,
    decay: str = "last",
):  # fmt: skip
    """The jitted per-device batch function for one static configuration (cached).

    `shapes` (scene kind, lanes per device, record length) is part of the key
    only: each scene kind and batch shape compiles once, and its lane function
    is checked to be traced once (`eqx.debug.assert_max_traces`), so varying
    layouts, clearances and F0 never recompile.
    """
    del shapes
    lane = eqx.debug.assert_max_traces(
        functools.partial(
            _lane,
            solver=solver,
            max_steps=max_steps,
            envelope=envelope,
            decay=decay,
            batched=mode == "vmap",
        ),
        max_traces=1,
    )

    def per_device(scenes, F0s, t0, ts, tol, entry, dtmin):
        if mode == "map":
            one = lambda s_f: lane(s_f[0], s_f[1], t0, ts, tol, entry, dtmin)  # noqa: E731
            return jax.lax.map(one, (scenes, F0s))
        return jax.vmap(lambda s, f: lane(s, f, t0, ts, tol, entry, dtmin))(scenes, F0s)

    return jax.jit(per_device)


MODES = ("map", "vmap", "auto")
# Runners (`_runner`) already traced, so that threads may call them at once.
_TRACED = weakref.WeakSet()


def pick_mode(mode: str = "auto", lanes_per_device: int = 1, platform: str | None = None):
    """The batching mode `run_lanes` uses: `mode` itself if "map" or "vmap";
    for "auto", the faster one for the platform (module docstring): "map" on
    CPU, "vmap" elsewhere from 2 lanes per device.

    Args:
        mode: "map", "vmap" or "auto".
        lanes_per_device: lanes each device runs at once [-].
        platform: a JAX platform name ("cpu", "gpu", "tpu"...); default
            that of the first local device.

    Raises:
        ValueError: an unknown mode.
    """
    if not isinstance(mode, str) or mode not in MODES:
        raise ValueError(f"mode must be 'map', 'vmap' or 'auto', got {mode!r}")
    if mode != "auto":
        return mode
    platform = platform or jax.local_devices()[0].platform
    return "map" if platform == "cpu" or lanes_per_device < 2 else "vmap"


def _lanes_held(mode, n_lanes, pad_to, n_devices) -> int:
    """Lanes whose series are in memory at once: one per device in "map",
    every (padded) lane in "vmap"."""
    total = max(n_lanes, pad_to if isinstance(pad_to, int) else 0)
    devices = n_devices if isinstance(n_devices, int) and n_devices > 0 else None
    return total if mode == "vmap" else min(devices or jax.local_device_count(), total)


def _check_stacked(scenes, mode) -> None:
    """`run_lanes`' checks of its mode and of its scenes: stacked along a
    leading lane axis (`stack_scenes`); ValueError / TypeError naming them."""
    if not isinstance(mode, str) or mode not in MODES:
        raise ValueError(f"mode must be 'map', 'vmap' or 'auto', got {mode!r}")
    if not isinstance(scenes, Scene1D | Scene2D):
        raise TypeError(
            f"scenes must be stacked scenes (stack_scenes), got {type(scenes).__name__}"
        )
    if jnp.ndim(scenes.ps.m) != 1:
        raise ValueError(
            "scenes must be stacked along a leading lane axis (stack_scenes), got "
            f"PS mass of shape {jnp.shape(scenes.ps.m)}"
        )


def _pad_lanes(scenes, F0s, mode, n_devices, pad_to):
    """The lanes padded (the last one repeated) to `pad_to` and to a multiple
    of the devices used, so that every device gets the same count; returns
    `(scenes, F0s, n_dev, mode)` with the devices used and the mode that
    runs (`pick_mode` on the lanes per device)."""
    n = F0s.shape[0]
    total = max(n, pad_to or 0)
    n_dev = min(n_devices or jax.local_device_count(), total)
    mode = pick_mode(mode, -(-total // n_dev))
    pad = total - n + (-total) % n_dev
    if pad:  # repeat the last lane so every device gets the same count
        scenes = jtu.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]), scenes
        )
        F0s = np.concatenate([F0s, np.repeat(F0s[-1:], pad)])
    return scenes, F0s, n_dev, mode


def _run_on_devices(scenes, F0s, n_dev, mode, config, t_end, n_samples) -> dict:
    """The measures of padded lanes (`_pad_lanes`), an equal slice on each of
    the first `n_dev` local devices, as numpy arrays keyed by `LANE_KEYS`;
    `t_end` [s], `n_samples` the record length."""
    t0, tol, entry_fraction, dtmin = (
        config.t0,
        config.tol,
        config.entry_fraction,
        config.dtmin,
    )
    solver, max_steps, envelope, decay = (
        config.solver, config.max_steps, config.envelope, config.decay
    )  # fmt: skip
    per = F0s.shape[0] // n_dev
    kind = (type(scenes).__name__, scenes.radii.shape[1:], scenes.material.wall)
    run = _runner(mode, solver, max_steps, envelope, (kind, per, n_samples), decay)
    f = jnp.result_type(float)
    shared = (
        jnp.asarray(t0, f),
        jnp.linspace(0.0, t_end, n_samples),
        jnp.asarray(tol, f),
        jnp.asarray(entry_fraction, f),
        jnp.asarray(dtmin, f),
    )
    # Each device gets its own loop: its slice of lanes is committed to it and
    # the same jitted function is called there, from a thread of its own, so
    # that devices run concurrently. Every device runs the identical program,
    # so results do not depend on the device count. (An SPMD shard_map of the same loop
    # compiled to a different program, whose round-off the chaotic dynamics
    # amplified: not identical to one device.)
    devices = jax.local_devices()[:n_dev]
    args = []
    for k, dev in enumerate(devices):
        sl = slice(k * per, (k + 1) * per)
        local = jtu.tree_map(lambda x, sl=sl: x[sl], scenes)
        args.append(jax.device_put((local, jnp.asarray(F0s[sl], f), *shared), dev))
    if n_dev == 1:
        parts = [run(*args[0])]
    else:
        # One thread per device: XLA's CPU client runs a program this small
        # inline, on the calling thread, so calls dispatched from one thread
        # run one after another (measured: 2 devices, 16 lanes, CPU time =
        # wall time). Traced once first: first calls racing in two threads
        # would each trace.
        if run not in _TRACED:
            run.lower(*args[0])
            _TRACED.add(run)
        with concurrent.futures.ThreadPoolExecutor(n_dev) as pool:
            parts = list(pool.map(lambda a: jax.block_until_ready(run(*a)), args))
    return {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in parts[0]}


def run_lanes(
    scenes,
    F0s,
    *,
    t_end: float,
    t0: float = UNSET,
    fs: float = UNSET,
    tol: float = UNSET,
    solver: str = UNSET,
    entry_fraction: float = UNSET,
    dtmin: float = UNSET,
    max_steps: int = UNSET,
    envelope: str = UNSET,
    decay: str = UNSET,
    mode: str = "map",
    n_devices: int | None = None,
    pad_to: int | None = None,
    max_output_bytes: float = UNSET,
    config: RunConfig | None = None,
) -> dict:
    """Run a batch of lanes and return their measures.

    Args:
        scenes: stacked scenes (`stack_scenes`), leading axis = lanes.
        F0s: shock amplitudes [N], shape (lanes,).
        t_end, t0, fs, tol, solver, entry_fraction, dtmin, max_steps: as
            `simulate` (t_end [s], t0 [s], fs [Hz]); unset: `config`'s.
        envelope: PS envelope of the bandwidth, as `metrics` (default "energy").
        decay: 1/e crossing of the decay times, "last" (default) or "first"
            (`metrics`).
        mode: "map" (per-device loops), "vmap" (vectorized lanes) or
            "auto" (`pick_mode`: the faster for the platform).
        n_devices: devices to shard lanes over (default: all local devices,
            capped at the lane count).
        pad_to: pad the batch to this many lanes (repeating the last one), so
            that batches of different sizes share one compilation.
        max_output_bytes: ceiling on the estimated series held at once (one
            lane per device with "map", every lane with "vmap"), as
            `simulate` [bytes].
        config: a `pidjax.RunConfig` of the run settings (None: the
            defaults); the keywords above, where given, override it.

    Returns:
        A dict of numpy arrays of shape (lanes,), keyed by `LANE_KEYS`
        (`metrics` keys plus the `result` code, `pidjax.RESULTS` as a stored
        integer (`pidjax._results.stored_code`), `max_overlap` [m],
        `max_impact_speed` [m/s], `max_strain` [-]; a lane beyond Hertz
        theory's range gives one `ContactStrainWarning`). A failed lane
        keeps its result code; it is never dropped and never stops the
        others. A lane whose scene or F0 is invalid
        (`pidjax._run_checks._input_flags`: e.g. a granule inside a wall, a
        non-finite constant) gets the code of `RESULTS.invalid_input`,
        `INVALID_INPUT` (100, "invalid_input" for `result_name`), and
        measures that mean nothing.

    Raises:
        ValueError: bad arguments, naming argument and value (as `simulate`;
            F0s must be a 1-D array with one finite positive force per lane).
        TypeError: `scenes` is not a stacked scene.
    """
    _check_stacked(scenes, mode)
    config = _config.resolve(
        config, t0=t0, fs=fs, tol=tol, solver=solver, entry_fraction=entry_fraction,
        dtmin=dtmin, max_steps=max_steps, envelope=envelope, decay=decay,
        max_output_bytes=max_output_bytes,
    )  # fmt: skip
    # Here, not in a step: a SamplingWarning names the caller of `run_lanes`.
    n_samples = _check_run_args(
        F0=F0s, t_end=t_end, config=config, lanes=int(scenes.ps.m.shape[0]),
        f_ps=_ps_frequency(scenes), channels=_output_channels(scenes),
        copies=_lanes_held(
            pick_mode(mode, int(scenes.ps.m.shape[0])), int(scenes.ps.m.shape[0]),
            pad_to, n_devices,
        ),
    )  # fmt: skip
    for name, value in (("n_devices", n_devices), ("pad_to", pad_to)):
        if value is not None:
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(
                    f"{name} must be a positive integer or None, got {value!r}"
                )
    F0s = np.asarray(F0s, dtype=float)
    n = F0s.shape[0]
    scenes, F0s, n_dev, mode = _pad_lanes(scenes, F0s, mode, n_devices, pad_to)
    out = _run_on_devices(scenes, F0s, n_dev, mode, config, t_end, n_samples)
    out = {k: np.asarray(v)[:n] for k, v in out.items()}
    _warn_if_strained(np.where(out["result"] == 0, out["max_strain"], 0.0))
    return out


def ensemble_F0(F0, n: int, scale: float, seed: int = 0) -> np.ndarray:
    """Micro-perturbed copies of F0: `F0 (1 + scale xi)`, xi_0 = 0, others N(0, 1)."""
    xi = np.random.default_rng(seed).standard_normal(n)
    xi[0] = 0.0
    return float(F0) * (1.0 + scale * xi)
