"""The files of a resumable sweep: its manifest and its chunks.

With `out=DIR`, `sweep` records the study in `DIR/manifest.json` and writes
each chunk of lanes atomically (temporary file, then rename) to
`DIR/chunks/`, with a sha256 checksum of every variable; a chunk that is
unreadable, holds other lanes or fails its checksums is computed again.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from pathlib import Path

import jax
import jax.tree_util as jtu
import numpy as np

from . import _atomic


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


class ChunkWarning(UserWarning):
    """A chunk on disk failed its content check and is computed again."""


def _checksum(values) -> str:
    """sha256 of an array's dtype, shape and bytes (a chunk variable's content)."""
    a = np.ascontiguousarray(values)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _with_checksums(ds):
    """`ds` with the attribute `sha256_<name>` for each variable and the lanes."""
    for name in [*ds.data_vars, "lane"]:
        ds.attrs[f"sha256_{name}"] = _checksum(ds[name].values)
    return ds


def _atomic_write_dataset(ds, path: Path) -> None:
    """netCDF to memory, then an atomic plain write (`pidjax._atomic`): a full
    disk is an `OSError` naming the file, with no temporary left (HDF5's own
    file writer crashed the interpreter after "No space left on device")."""
    _atomic.write_bytes(path, bytes(ds.to_netcdf(engine="h5netcdf")))


def _remove_stale_temporaries(out_dir: Path) -> list:
    """Delete `*.tmp<pid>` files whose writers no longer run (a killed write)."""
    return _atomic.remove_stale(out_dir) + _atomic.remove_stale(out_dir / "chunks")


def _read_chunk(path: Path, lanes: np.ndarray, stacklevel: int = 3):
    """The chunk at `path` if it is readable, holds `lanes` and its content
    matches the checksums written with it; else None (and a `ChunkWarning`
    when its content was altered, `stacklevel` as `warnings.warn`'s), so
    that it is computed again."""
    import xarray as xr

    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds = ds.load()
    except Exception:  # unreadable (e.g. killed by a foreign writer): recompute
        return None
    if not np.array_equal(ds["lane"].values, lanes):
        return None
    for name in [*ds.data_vars, "lane"]:
        stored = ds.attrs.get(f"sha256_{name}")
        if stored != _checksum(ds[name].values):
            why = "has no checksum" if stored is None else "does not match its checksum"
            warnings.warn(
                f"sweep: {path}: variable {name!r} {why} (the file was altered or "
                "written by another program); computing the chunk again",
                ChunkWarning,
                stacklevel=stacklevel,
            )
            return None
    return ds


def _read_manifest(path: Path) -> dict:
    """The study recorded in `path`; ValueError naming the file if it is not one."""
    try:
        body = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(
            f"out: {path} is not a readable sweep manifest ({exc}); "
            "use a new directory, or delete this one to start the study afresh"
        ) from exc
    if not isinstance(body, dict):
        raise ValueError(f"out: {path} is not a sweep manifest (a JSON object)")
    return body


def _wait_for_chunk(
    path: Path, lanes: np.ndarray, timeout: float = 7 * 24 * 3600.0, stacklevel: int = 3
):
    """Process 0 of a multi-host sweep waits for another process's chunk
    (`timeout` [s]; `stacklevel`: `_read_chunk`'s)."""
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        if path.exists():
            ds = _read_chunk(path, lanes, stacklevel=stacklevel)
            if ds is not None:
                return ds
        time.sleep(1.0)
    raise TimeoutError(f"chunk {path} did not appear within {timeout} s")


def _open_out_dir(out_dir: Path, manifest: dict, stacklevel: int = 2) -> None:
    """Make `out_dir/chunks`, remove the temporaries of interrupted writes
    (a `ChunkWarning` each, `stacklevel` as `warnings.warn`'s, counted from
    the caller) and record the study in `out_dir/manifest.json`; ValueError
    if the directory holds a different study."""
    (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
    mpath = out_dir / "manifest.json"
    if jax.process_count() == 1:  # another host's writers cannot be seen
        for tmp in _remove_stale_temporaries(out_dir):
            warnings.warn(
                f"sweep: removed {tmp}, left by an interrupted write",
                ChunkWarning,
                stacklevel=stacklevel + 1,
            )
    if mpath.exists():
        old = _read_manifest(mpath)
        if old != json.loads(json.dumps(manifest)):
            raise ValueError(
                f"out: {out_dir} holds a different sweep (manifest.json differs); "
                "use a new directory"
            )
    else:
        _atomic.write_text(mpath, json.dumps(manifest, indent=1))
