"""`sweep`: a parameter study as a labelled dataset, written in resumable chunks.

Results are an `xarray.Dataset` stored as netCDF-4 (via h5netcdf): the
field's convention for labelled arrays, one self-describing file per study,
read by MATLAB, Python and the netCDF tools alike. Dimensions are `scene`
(with coordinates `config`, `d0`, `dv`, `label`), `F0` [N] and `member`
(ensemble); every measure of `pidjax.metrics` is a data variable, with its
ensemble mean, standard deviation, standard error of the mean and member
count (`<key>_mean`, `<key>_std`, `<key>_se` over the members that
succeeded with a finite value, NaN below two; `n_members`: the members that
succeeded per point), each lane's
diffrax `result` code and an `ok` flag. A failed lane has NaN measures and its
result code: reported, never silently wrong, never fatal to the sweep.

The file explains itself (CF conventions): every variable and coordinate has
`units` and `long_name`, `result` its `flag_values` / `flag_meanings`; the
scene axis carries each scene's physical constants (granule radius and mass,
container length and height, the PS's `ps_mass`, `ps_stiffness`,
`ps_damping`, the material's `E`, `nu`, `alpha_n`, `mu`, `k_s`; `config`,
`d0`, `dv` of a `paper_scene` layout, recognised from its geometry), the
attribute `granules` every granule's radius, mass, initial centre and
velocity (JSON), and the attributes every run setting, `source` (versions)
and `history` (when, and the call or command line that made it). The same
whether the study came from the API or from `pidjax sweep`.

Interruption. With `out=DIR`, lanes run in chunks, each written atomically
(temporary file, then rename) to `DIR/chunks/`; `DIR/manifest.json` records
the study. Re-running the same study skips every chunk already on disk, so a
sweep killed at any moment finishes without recomputing or duplicating a lane.
The assembled dataset goes to `DIR/sweep.nc`. The files are handled by
`pidjax._chunks`, the dataset's labels made by `pidjax._sweep_labels`.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.tree_util as jtu
import numpy as np

from . import _config
from ._batch import (
    LANE_KEYS,
    _lanes_held,
    ensemble_F0,
    pick_mode,
    run_lanes,
    stack_scenes,
)
from ._chunks import ChunkWarning as ChunkWarning
from ._chunks import (
    _atomic_write_dataset,
    _manifest,
    _open_out_dir,
    _read_chunk,
    _wait_for_chunk,
    _with_checksums,
)
from ._config import RunConfig
from ._ensemble import DEFAULT_SIZE, check_scale
from ._integrate import (
    ContactStrainWarning,
    SamplingWarning,
    _check_run_args,
    _output_channels,
    _ps_frequency,
    _require_count,
    _warn_if_strained,
)
from ._labels import want_progress
from ._metrics import METRIC_KEYS
from ._scene import Scene1D, Scene2D
from ._sweep_labels import _describe, _granules_json, _scene_coords, _scene_physics
from ._sweep_labels import _paper_layout as _paper_layout

# The run settings a study records with their defaults (`RunConfig`'s) when
# not given; t_end, fs and tol are recorded always.
_RUN_DEFAULTS = {
    k: getattr(_config.DEFAULT, k)
    for k in ("t0", "solver", "entry_fraction", "dtmin", "max_steps")
}


def _check_distinct(entries, F0) -> None:
    """ValueError if two scenes share their coordinates or F0 repeats a value:
    the dataset would hold duplicate coordinates (ambiguous `.sel`)."""
    values, counts = np.unique(F0, return_counts=True)
    if np.any(counts > 1):
        raise ValueError(f"F0 holds repeated values {values[counts > 1].tolist()}: {F0}")
    seen = {}
    for i, (coords, _) in enumerate(entries):
        if not coords:
            continue  # labelled by its index
        key = json.dumps(coords, sort_keys=True, default=str)
        if key in seen:
            raise ValueError(
                f"scenes: scenes {seen[key]} and {i} have the same coordinates {coords}"
            )
        seen[key] = i


def _changed(config, exclude=()) -> dict:
    """The settings of `config` that differ from `RunConfig()`'s."""
    return {
        k: v
        for k, v in config.as_dict().items()
        if k not in exclude and v != getattr(_config.DEFAULT, k)
    }


def _effective_run(run: dict) -> dict:
    """Every run setting of the study, defaults included (None ones left out)."""
    full = {**_RUN_DEFAULTS, "mode": "map", "envelope": _config.DEFAULT.envelope, **run}
    return {k: v for k, v in full.items() if v is not None}


def _api_call(n_scenes, F0, ensemble, scale, seed, out, chunk_size, run) -> str:
    """The Python call of a study, as the dataset's `history` records it."""
    args = [f"{n_scenes} scene{'' if n_scenes == 1 else 's'}",
            f"F0=[{', '.join(f'{f:g}' for f in F0)}]", f"ensemble={ensemble}",
            f"scale={scale!r}", f"seed={seed!r}"]  # fmt: skip
    if out is not None:
        args.append(f"out={str(out)!r}")
    if chunk_size is not None:
        args.append(f"chunk_size={chunk_size}")
    args += [f"{k}={v!r}" for k, v in run.items()]
    return f"pidjax.sweep({', '.join(args)})"


class _Settings(NamedTuple):
    """The run settings of a study, resolved (`_study_settings`)."""

    config: RunConfig
    chunk_size: int
    run_kw: dict  # the keywords for `run_lanes` and the manifest, mode resolved
    run: dict  # t_end, fs, tol and `run_kw`: what the study records
    called: dict  # the settings as called, for `history`
    mode_requested: str
    mode_used: str


class _Plan(NamedTuple):
    """The lanes of a study and where their chunks go (`_lane_plan`)."""

    stacked: object  # every scene, stacked along a lane axis
    scene_of_lane: np.ndarray
    lane_F0: np.ndarray  # [N]
    chunks: list  # lane indices of each chunk
    out_dir: Path | None
    proc: int
    n_proc: int


def _check_study(scenes, F0, ensemble, scale, chunk_size, run_kw):
    """The checks of `sweep`'s own arguments, before anything runs.

    Returns `(entries, given, F0)`: the scenes as `(coords, scene)` pairs
    (their coords given a default `label`), the coords the caller gave, and
    F0 as a 1-D array [N]. ValueError (TypeError for something that is not a
    scene, or an unknown keyword) naming the argument and the value.
    """
    if not isinstance(scenes, list | tuple):
        scenes = [scenes]
    if len(scenes) == 0:
        raise ValueError("scenes must hold at least one scene, got an empty list")
    entries = [s if isinstance(s, tuple) else ({}, s) for s in scenes]
    for i, entry in enumerate(entries):
        if (
            len(entry) != 2
            or not isinstance(entry[0], dict)
            or not isinstance(entry[1], Scene1D | Scene2D)
        ):
            raise TypeError(
                f"scenes[{i}] must be a Scene1D / Scene2D or a (coords dict, scene) "
                f"pair, got {entry!r:.200}"
            )
    _check_distinct(entries, [])
    given = [dict(coords) for coords, _ in entries]  # the dataset's labels
    for i, (coords, _) in enumerate(entries):
        coords.setdefault("label", f"scene {i}")
    try:
        F0 = np.atleast_1d(np.asarray(F0, dtype=float))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"F0 must be a non-empty list of forces [N], got {F0!r}") from exc
    if F0.ndim != 1 or F0.size == 0 or not np.all(np.isfinite(F0)) or np.any(F0 <= 0):
        raise ValueError(f"F0 must be a non-empty list of finite positive forces, got {F0}")
    if isinstance(ensemble, bool) or not isinstance(ensemble, int | np.integer):
        raise ValueError(f"ensemble must be an integer >= 1, got {ensemble!r}")
    if ensemble < 1:
        raise ValueError(f"ensemble must be >= 1, got {ensemble}")
    _check_distinct(entries, F0)
    check_scale(scale)
    if chunk_size is not None:
        _require_count("chunk_size", chunk_size)
    unknown = set(run_kw) - set(_config.FIELDS) - {"mode", "n_devices"}
    if unknown:
        raise TypeError(f"sweep got unexpected keyword arguments {sorted(unknown)}")
    return entries, given, F0


def _study_settings(config, chunk_size, run_kw, *, t_end, fs, tol) -> _Settings:
    """The run settings of a study: `config` with fs, tol and the settings of
    `run_kw` in its place (`RunConfig`'s checks), the chunk size (default 4
    lanes per device) and the batching mode that runs (`pick_mode` on the
    lanes per device of a chunk)."""
    chunk_size = chunk_size or 4 * jax.local_device_count()
    n_dev = run_kw.get("n_devices")
    if isinstance(n_dev, bool) or not isinstance(n_dev, int) or n_dev < 1:
        n_dev = jax.local_device_count()  # a bad value is run_lanes' error
    n_dev = min(n_dev, chunk_size)
    settings = {k: v for k, v in run_kw.items() if k in _config.FIELDS}
    config = _config.resolve(config, fs=fs, tol=tol, **settings)
    if config is not _config.DEFAULT:  # a given config's own settings are recorded
        run_kw = {**_changed(config, exclude=("fs", "tol")), **run_kw}
    fs, tol = config.fs, config.tol
    called = dict(t_end=t_end, fs=fs, tol=tol, **run_kw)  # as called, for `history`
    mode_requested = run_kw.get("mode", "auto")
    mode_used = pick_mode(mode_requested, -(-chunk_size // n_dev))
    if "mode" in run_kw:  # the manifest records the mode that runs
        run_kw = {**run_kw, "mode": mode_used}
    run = dict(t_end=t_end, fs=fs, tol=tol, **run_kw)
    return _Settings(config, chunk_size, run_kw, run, called, mode_requested, mode_used)


def _lane_plan(entries, F0, n_m, scale, seed, settings: _Settings, out) -> _Plan:
    """The lanes of a study (scene-major, then F0, then member, with each
    member's perturbed F0 [N]), their chunks, and the output directory with
    its manifest (`_open_out_dir`: ValueError if it holds a different
    study)."""
    stacked = stack_scenes([s for _, s in entries])  # validates one kind
    n_s, n_f = len(entries), F0.size
    n_lanes = n_s * n_f * n_m
    # Lane order: scene-major, then F0, then member.
    i_s, i_f, i_m = np.unravel_index(np.arange(n_lanes), (n_s, n_f, n_m))
    F0_members = np.stack([ensemble_F0(f, n_m, scale, seed) for f in F0])  # (n_f, n_m)
    lane_F0 = F0_members[i_f, i_m]
    out_dir = None if out is None else Path(out)
    if out_dir is not None:
        recorded = {k: v for k, v in settings.run.items() if k != "max_output_bytes"}
        manifest = _manifest(entries, F0, n_m, {**recorded, "scale": scale, "seed": seed})
        _open_out_dir(out_dir, manifest, stacklevel=3)  # warnings: sweep's caller
    size = settings.chunk_size
    chunks = [np.arange(a, min(a + size, n_lanes)) for a in range(0, n_lanes, size)]
    # Multi-host (after jax.distributed.initialize): process p runs chunks
    # p, p + P, p + 2P, ... into the shared directory; process 0 assembles.
    proc, n_proc = jax.process_index(), jax.process_count()
    if n_proc > 1 and out_dir is None:
        raise ValueError("out: a multi-process sweep needs a shared output directory")
    return _Plan(stacked, i_s, lane_F0, chunks, out_dir, proc, n_proc)


def _run_chunks(plan: _Plan, settings: _Settings, *, t_end, progress):
    """Every chunk of this process, read from disk where a valid one is
    there (resumption), else computed by `run_lanes` and written; process 0
    waits for the chunks of the others. Returns the chunks' lane datasets
    and the `time.perf_counter()` at the start [s]."""
    import xarray as xr

    chunks, proc, n_proc = plan.chunks, plan.proc, plan.n_proc
    bar = None
    if want_progress(progress):
        from tqdm.auto import tqdm

        n_lanes = sum(lanes.size for lanes in chunks)
        bar = tqdm(total=n_lanes, unit="lane", desc=f"chunks 0/{len(chunks)}")
    results = []
    t_start = time.perf_counter()
    for ci, lanes in enumerate(chunks):
        path = (
            None if plan.out_dir is None else plan.out_dir / "chunks" / f"chunk_{ci:05d}.nc"
        )
        on_disk = path is not None and path.exists()
        # stacklevel 4: a ChunkWarning names the caller of `sweep`
        ds_c = _read_chunk(path, lanes, stacklevel=4) if on_disk else None
        if ds_c is None and ci % n_proc != proc:
            ds_c = _wait_for_chunk(path, lanes, stacklevel=4) if proc == 0 else None
            if ds_c is None:
                continue  # another process's chunk
        if ds_c is None:
            sub = jtu.tree_map(
                lambda x, idx=plan.scene_of_lane[lanes]: x[idx], plan.stacked
            )
            with warnings.catch_warnings():  # said once, on entry / at the end
                warnings.simplefilter("ignore", SamplingWarning)
                warnings.simplefilter("ignore", ContactStrainWarning)
                res = run_lanes(
                    sub, plan.lane_F0[lanes], pad_to=settings.chunk_size, t_end=t_end,
                    config=settings.config, mode=settings.mode_used,
                    **{k: v for k, v in settings.run_kw.items() if k == "n_devices"},
                )  # fmt: skip
            ds_c = xr.Dataset(
                {k: ("lane", v) for k, v in res.items()}, coords={"lane": lanes}
            )
            if path is not None:
                _atomic_write_dataset(_with_checksums(ds_c), path)
        results.append(ds_c)
        if bar is not None:
            bar.set_description(f"chunks {ci + 1}/{len(chunks)}")
            bar.update(lanes.size)
    if bar is not None:
        bar.close()
    return results, t_start


def _assemble(results, entries, given, F0, n_m, plan: _Plan, settings: _Settings, *,
              scale, seed, t_start, call):  # fmt: skip
    """The study's dataset from its chunks: the measures on (scene, F0,
    member), NaN where a lane failed, their ensemble statistics, the
    coordinates and the attributes (`_describe`, `history` = `call`)."""
    import xarray as xr

    from . import __version__

    n_s, n_f = len(entries), F0.size
    lanes_ds = xr.concat(results, dim="lane")
    shape = (n_s, n_f, n_m)
    ok = (lanes_ds["result"].values == 0).reshape(shape)
    data = {}
    for k in LANE_KEYS:
        v = lanes_ds[k].values.reshape(shape)
        if k in METRIC_KEYS:
            v = np.where(ok, v, np.nan)
        data[k] = (("scene", "F0", "member"), v)
    data["ok"] = (("scene", "F0", "member"), ok)
    data["F0_lane"] = (("scene", "F0", "member"), plan.lane_F0.reshape(shape))
    data["n_members"] = (("scene", "F0"), ok.sum(axis=-1))
    for k in METRIC_KEYS:
        v = data[k][1]
        with warnings.catch_warnings():  # all members failed: NaN, said by `ok`
            warnings.simplefilter("ignore", RuntimeWarning)
            data[f"{k}_mean"] = (("scene", "F0"), np.nanmean(v, axis=-1))
            data[f"{k}_std"] = (
                ("scene", "F0"),
                np.nanstd(v, axis=-1, ddof=1) if n_m > 1 else np.zeros(v.shape[:2]),
            )
            # Standard error of the mean over the members that count (finite).
            count = np.sum(np.isfinite(v), axis=-1)
            data[f"{k}_se"] = (
                ("scene", "F0"),
                np.where(count > 1, data[f"{k}_std"][1] / np.sqrt(np.maximum(count, 1)),
                         np.nan),
            )  # fmt: skip
    described = [
        _scene_coords(i, c, s) for i, (c, (_, s)) in enumerate(zip(given, entries))
    ]
    coord_names = sorted({k for c in described for k in c})
    coords = {
        "scene": np.arange(n_s),
        "F0": F0,
        "member": np.arange(n_m),
        **{
            k: ("scene", [c.get(k, np.nan if k != "label" else "") for c in described])
            for k in coord_names
        },
        **_scene_physics([s for _, s in entries]),
    }
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(
        {
            "pidjax_version": __version__,
            "jax_version": jax.__version__,
            "ensemble_scale": scale,
            "ensemble_seed": seed,
            "n_granules": int(entries[0][1].n_granules),
            "wall_time_s": time.perf_counter() - t_start,
            **{
                k: (v if isinstance(v, int | float | str) else str(v))
                for k, v in _effective_run(
                    {**settings.run, "mode": settings.mode_used}
                ).items()
            },
            "mode_requested": settings.mode_requested,
        }
    )
    ds.attrs["granules"] = _granules_json([s for _, s in entries])
    return _describe(ds, call=call)


def sweep(
    scenes,
    F0,
    *,
    ensemble: int = 1,
    scale: float = DEFAULT_SIZE["F0"],
    seed: int = 0,
    out=None,
    chunk_size: int | None = None,
    progress: bool | None = None,
    t_end: float = 10.0,
    fs: float = _config.UNSET,
    tol: float = _config.UNSET,
    history: str | None = None,
    config: RunConfig | None = None,
    **run_kw,
):
    """Run a study over scenes x F0 x ensemble members.

    Args:
        scenes: a scene, a list of scenes, or a list of `(coords, scene)`
            pairs where `coords` is a dict of labels for the scene axis (for
            example `{"config": 2, "d0": 4e-4}`). All scenes must be of one
            kind (dimension and granule count): they run in one compilation.
        F0: shock amplitudes [N].
        ensemble: members per (scene, F0); member 0 is unperturbed, the others
            use `F0 (1 + scale xi)` with xi standard normal.
        scale: relative F0 perturbation of the ensemble [-] (default 1e-4,
            `pidjax._ensemble.DEFAULT_SIZE`: on the plateau of the paper's
            scenes, where the members sample the whole trajectory; a far
            smaller one, such as 1e-10, keeps the members together through
            the first seconds, where most of the energy is dissipated, and
            biases the statistics: docs/measures.md).
        seed: seed of the perturbations.
        out: directory for resumable chunks and the final `sweep.nc`; None
            keeps everything in memory.
        chunk_size: lanes per chunk (default: 4 per device).
        progress: show a progress bar on stderr (chunks, lanes per second,
            time left): True / False; None (default) only if stderr is a
            terminal, so logs and notebook outputs stay clean.
        t_end: horizon [s]; fs: sampling rate [Hz] (default 2000); tol:
            solver tolerance (default 1e-9).
        history: the command that made the study, recorded with the time in
            the dataset's `history` attribute (default: this Python call).
        config: a `pidjax.RunConfig` of the run settings (None: the
            defaults); fs, tol and the settings in `run_kw` override it.
        **run_kw: passed to `run_lanes`: run settings (`t0`, `solver`,
            `envelope`, ... as `RunConfig`) and `mode`, `n_devices`.
            `mode` defaults to "auto": the faster batching mode for the
            platform (`pidjax._batch.pick_mode`; "map" on CPU); the mode
            used is the dataset's `mode` attribute, the one asked for
            `mode_requested`.

    Raises:
        ValueError: bad arguments, naming argument and value, before anything
            runs or is written: F0, ensemble (an integer >= 1), scale (finite,
            >= 0), chunk_size (an integer >= 1), the run arguments (as
            `simulate`), scenes of more than one kind, a different study in
            `out`.
        TypeError: `scenes` holds something that is not a scene.

    Returns:
        The `xarray.Dataset` described in this module's docstring. In a
        multi-process run (after `jax.distributed.initialize`) every process
        computes its share of the chunks into `out`; process 0 waits for the
        others, assembles and returns the dataset, the others return None.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> ds = pidjax.sweep(pidjax.paper_scene(1), [50.0, 100.0], t_end=10.0,
        ...                   progress=False)
        >>> [round(float(b), 3) for b in ds["bandwidth_ps"].sel(member=0, scene=0)]
        [1.346, 1.346]
    """
    entries, given, F0 = _check_study(scenes, F0, ensemble, scale, chunk_size, run_kw)
    settings = _study_settings(config, chunk_size, run_kw, t_end=t_end, fs=fs, tol=tol)
    # Here, not in a step: a SamplingWarning names the caller of `sweep`.
    _check_run_args(
        F0=None, t_end=t_end, config=settings.config,
        f_ps=max(_ps_frequency(s) or 0.0 for _, s in entries) or None,
        channels=_output_channels(entries[0][1]),
        copies=_lanes_held(settings.mode_used, settings.chunk_size, None,
                           settings.run_kw.get("n_devices")),
    )  # fmt: skip
    plan = _lane_plan(entries, F0, ensemble, scale, seed, settings, out)
    results, t_start = _run_chunks(plan, settings, t_end=t_end, progress=progress)
    if plan.proc != 0:
        return None  # process 0 assembles the study
    call = history or _api_call(len(entries), F0, ensemble, scale, seed, out,
                                settings.chunk_size, settings.called)  # fmt: skip
    ds = _assemble(results, entries, given, F0, ensemble, plan, settings,
                   scale=scale, seed=seed, t_start=t_start, call=call)  # fmt: skip
    if plan.out_dir is not None:
        _atomic_write_dataset(ds, plan.out_dir / "sweep.nc")
    _warn_if_strained(np.where(ds["ok"].values, ds["max_strain"].values, 0.0))
    return ds
