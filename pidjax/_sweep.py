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

Interruption. With `out=DIR`, lanes run in chunks, each written atomically
(temporary file, then rename) to `DIR/chunks/`; `DIR/manifest.json` records
the study. Re-running the same study skips every chunk already on disk, so a
sweep killed at any moment finishes without recomputing or duplicating a lane.
The assembled dataset goes to `DIR/sweep.nc`.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from pathlib import Path

import jax
import jax.tree_util as jtu
import numpy as np

from ._batch import LANE_KEYS, ensemble_F0, run_lanes, stack_scenes
from ._integrate import SamplingWarning, _check_run_args, _ps_frequency, _require_count
from ._metrics import METRIC_KEYS
from ._scene import Scene1D, Scene2D

# run_lanes' defaults of the run arguments that sweep checks on entry.
_RUN_DEFAULTS = dict(
    t0=1e-3, solver="lawson5", entry_fraction=0.05, dtmin=1e-14, max_steps=4_000_000
)


def _scene_fingerprint(scene) -> list:
    return [np.asarray(x).round(15).tolist() for x in jtu.tree_leaves(scene)]


def _manifest(entries, F0, members, run_kw) -> dict:
    scenes = [_scene_fingerprint(s) for _, s in entries]
    body = {
        "scenes": [coords for coords, _ in entries],
        "scene_hash": hashlib.sha256(json.dumps(scenes).encode()).hexdigest(),
        "F0": [float(f) for f in F0],
        "members": members,
        "run": run_kw,
    }
    return body


def _atomic_write_dataset(ds, path: Path) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    ds.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


def _read_chunk(path: Path, lanes: np.ndarray):
    import xarray as xr

    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds = ds.load()
    except Exception:  # unreadable (e.g. killed by a foreign writer): recompute
        return None
    if not np.array_equal(ds["lane"].values, lanes):
        return None
    return ds


def _wait_for_chunk(path: Path, lanes: np.ndarray, timeout: float = 7 * 24 * 3600.0):
    """Process 0 of a multi-host sweep waits for another process's chunk."""
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        if path.exists():
            ds = _read_chunk(path, lanes)
            if ds is not None:
                return ds
        time.sleep(1.0)
    raise TimeoutError(f"chunk {path} did not appear within {timeout} s")


def sweep(
    scenes,
    F0,
    *,
    ensemble: int = 1,
    scale: float = 1e-10,
    seed: int = 0,
    out=None,
    chunk_size: int | None = None,
    progress: bool = True,
    t_end: float = 10.0,
    fs: float = 2000.0,
    tol: float = 1e-9,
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
        scale: relative F0 perturbation of the ensemble [-].
        seed: seed of the perturbations.
        out: directory for resumable chunks and the final `sweep.nc`; None
            keeps everything in memory.
        chunk_size: lanes per chunk (default: 4 per device).
        progress: show a progress bar (chunks, lanes per second, time left).
        t_end: horizon [s]; fs: sampling rate [Hz]; tol: solver tolerance.
        **run_kw: passed to `run_lanes` (`t0`, `solver`, `mode`, `n_devices`...).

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
    import xarray as xr

    from . import __version__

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
    try:
        scale_c = float(scale)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scale must be a finite number >= 0, got {scale!r}") from exc
    if not np.isfinite(scale_c) or scale_c < 0:
        raise ValueError(f"scale must be finite and >= 0, got {scale!r}")
    if chunk_size is not None:
        _require_count("chunk_size", chunk_size)
    unknown = set(run_kw) - set(_RUN_DEFAULTS) - {"mode", "n_devices", "envelope", "decay"}
    if unknown:
        raise TypeError(f"sweep got unexpected keyword arguments {sorted(unknown)}")
    checked = {**_RUN_DEFAULTS, **{k: v for k, v in run_kw.items() if k in _RUN_DEFAULTS}}
    _check_run_args(
        F0=None, t_end=t_end, fs=fs, tol=tol, **checked,
        f_ps=max(_ps_frequency(s) or 0.0 for _, s in entries) or None,
    )  # fmt: skip
    stacked_all = stack_scenes([s for _, s in entries])  # validates one kind
    n_s, n_f, n_m = len(entries), F0.size, ensemble
    n_lanes = n_s * n_f * n_m
    # Lane order: scene-major, then F0, then member.
    i_s, i_f, i_m = np.unravel_index(np.arange(n_lanes), (n_s, n_f, n_m))
    F0_members = np.stack([ensemble_F0(f, n_m, scale, seed) for f in F0])  # (n_f, n_m)
    lane_F0 = F0_members[i_f, i_m]
    run = dict(t_end=t_end, fs=fs, tol=tol, **run_kw)
    chunk_size = chunk_size or 4 * jax.local_device_count()

    out_dir = None if out is None else Path(out)
    if out_dir is not None:
        (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
        manifest = _manifest(entries, F0, n_m, {**run, "scale": scale, "seed": seed})
        mpath = out_dir / "manifest.json"
        if mpath.exists():
            old = json.loads(mpath.read_text())
            if old != json.loads(json.dumps(manifest)):
                raise ValueError(
                    f"out: {out_dir} holds a different sweep (manifest.json differs); "
                    "use a new directory"
                )
        else:
            tmp = mpath.with_name("manifest.json.tmp")
            tmp.write_text(json.dumps(manifest, indent=1))
            os.replace(tmp, mpath)

    chunks = [
        np.arange(a, min(a + chunk_size, n_lanes)) for a in range(0, n_lanes, chunk_size)
    ]
    # Multi-host (after jax.distributed.initialize): process p runs chunks
    # p, p + P, p + 2P, ... into the shared directory; process 0 assembles.
    proc, n_proc = jax.process_index(), jax.process_count()
    if n_proc > 1 and out_dir is None:
        raise ValueError("out: a multi-process sweep needs a shared output directory")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_lanes, unit="lane", desc=f"chunks 0/{len(chunks)}")
    results = []
    t_start = time.perf_counter()
    for ci, lanes in enumerate(chunks):
        path = None if out_dir is None else out_dir / "chunks" / f"chunk_{ci:05d}.nc"
        ds_c = _read_chunk(path, lanes) if path is not None and path.exists() else None
        if ds_c is None and ci % n_proc != proc:
            ds_c = _wait_for_chunk(path, lanes) if proc == 0 else None
            if ds_c is None:
                continue  # another process's chunk
        if ds_c is None:
            sub = jtu.tree_map(lambda x, idx=i_s[lanes]: x[idx], stacked_all)
            with warnings.catch_warnings():  # said once, on entry
                warnings.simplefilter("ignore", SamplingWarning)
                res = run_lanes(sub, lane_F0[lanes], pad_to=chunk_size, **run)
            ds_c = xr.Dataset(
                {k: ("lane", v) for k, v in res.items()}, coords={"lane": lanes}
            )
            if path is not None:
                _atomic_write_dataset(ds_c, path)
        results.append(ds_c)
        if bar is not None:
            bar.set_description(f"chunks {ci + 1}/{len(chunks)}")
            bar.update(lanes.size)
    if bar is not None:
        bar.close()
    if proc != 0:
        return None  # process 0 assembles the study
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
    data["F0_lane"] = (("scene", "F0", "member"), lane_F0.reshape(shape))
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
    coord_names = sorted({k for c, _ in entries for k in c})
    coords = {
        "scene": np.arange(n_s),
        "F0": F0,
        "member": np.arange(n_m),
        **{
            k: ("scene", [c.get(k, np.nan if k != "label" else "") for c, _ in entries])
            for k in coord_names
        },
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
                for k, v in run.items()
            },
        }
    )
    ds["F0"].attrs["units"] = "N"
    for k, unit in (("bandwidth", "rad/s"), ("decay_time", "s"), ("r_", "%")):
        for name in ds.data_vars:
            if name.startswith(k):
                ds[name].attrs["units"] = unit
    if out_dir is not None:
        _atomic_write_dataset(ds, out_dir / "sweep.nc")
    return ds
