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
The assembled dataset goes to `DIR/sweep.nc`.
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

from . import _atomic, _config
from ._batch import (
    LANE_KEYS,
    _lanes_held,
    ensemble_F0,
    pick_mode,
    run_lanes,
    stack_scenes,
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

# The run settings a study records with their defaults (`RunConfig`'s) when
# not given; t_end, fs and tol are recorded always.
_RUN_DEFAULTS = {
    k: getattr(_config.DEFAULT, k)
    for k in ("t0", "solver", "entry_fraction", "dtmin", "max_steps")
}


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


def _read_chunk(path: Path, lanes: np.ndarray):
    """The chunk at `path` if it is readable, holds `lanes` and its content
    matches the checksums written with it; else None (and a `ChunkWarning`
    when its content was altered), so that it is computed again."""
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
                stacklevel=3,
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


def _round(x: float) -> float:
    return float(f"{float(x):.12g}")  # a length recovered from sums, without the dust


def _paper_layout(scene):
    """`(config, d0, dv)` of a layout of `paper_scene` (dv None in 1D), or None.

    d0 and dv follow from the container and the granules (Tables 3, 4); the
    scene is that layout if `paper_scene` with them puts the granules at the
    same places, at rest, with the same radii and masses.
    """
    from ._scene import _TABLE3, _TABLE4, ONE_GRANULE_GAPS, TWO_GRANULE_GAPS, paper_scene

    n = scene.n_granules
    if n not in _TABLE3 and n not in _TABLE4:
        return None
    R, pos = np.asarray(scene.radii), np.asarray(scene.positions)
    if n in _TABLE3:
        # d1 = 2R + 2 d0 (one granule), 4R + d0 (two granules).
        d0 = (float(scene.length) - 2 * R.sum()) / (2 if n == 1 else 1)
        gaps = ONE_GRANULE_GAPS if n == 1 else TWO_GRANULE_GAPS
        candidates = [(c, d0, None) for c in gaps]
    else:
        d1, d2 = np.asarray(scene.size)
        n_bottom = _TABLE4[n][4][0]
        d0 = (d1 - 2 * R[0] * n_bottom) / (n_bottom - 1)
        candidates = [(1, d0, d2 - (pos[:, 1].max() + R[0]))]
    for config, d0_c, dv_c in candidates:
        if not d0_c > 0 or (dv_c is not None and not dv_c > 0):
            continue
        try:
            ref = paper_scene(n, config, d0=_round(d0_c),
                              dv=None if dv_c is None else _round(dv_c))  # fmt: skip
        except ValueError:
            continue
        same = all(
            np.shape(a) == np.shape(b) and np.allclose(a, b, rtol=1e-9, atol=1e-12)
            for a, b in (
                (ref.positions, scene.positions), (ref.radii, scene.radii),
                (ref.masses, scene.masses), (ref.velocities, scene.velocities),
            )
        )  # fmt: skip
        if same:
            return config, _round(d0_c), None if dv_c is None else _round(dv_c)
    return None


def _scene_coords(i: int, given: dict, scene) -> dict:
    """The scene axis' labels of one scene: `config`, `d0`, `dv` of a paper
    layout (config 0, d0 and dv NaN otherwise) and a `label` in words, each
    unless the caller gave it."""
    from ._scene import _TABLE3, _TABLE4

    n = scene.n_granules
    layout = _paper_layout(scene)
    config, d0, dv = layout if layout is not None else (0, np.nan, None)
    coords = {"config": config, "d0": d0, "dv": np.nan if dv is None else dv}
    if n == 0:
        label = "no PID"
    elif layout is None:
        label = f"scene {i}: {n} granule{'' if n == 1 else 's'}, custom layout"
    else:
        paper = _TABLE3[n][2:3] if n in _TABLE3 else _TABLE4[n][2:4]
        label = f"Config {config}" if n in _TABLE3 else f"{n} granules"
        for name, value, default in zip(("d0", "dv"), (d0, dv), paper):
            if value is not None and abs(value - default) > 1e-9 * default:
                label += f", {name} = {1e3 * value:g} mm"
    coords["label"] = label
    coords.update(given)
    return coords


def _scene_physics(scenes) -> dict:
    """Coordinates on the scene axis holding each scene's physical constants.

    Granules of one scene that share a radius (mass) give it as
    `granule_radius` (`granule_mass`), NaN where they differ; every granule's
    own values are in the dataset's `granules` attribute (`_granules_json`).
    No granule dimension: it would multiply `to_dataframe()` rows.
    """

    def col(get):
        return np.array([float(np.asarray(get(s), dtype=float)) for s in scenes])

    def shared(x):
        x = np.asarray(x, dtype=float)
        return float(x[0]) if x.size and np.all(x == x[0]) else np.nan

    two_d = scenes[0].ndim == 2
    return {
        "granule_radius": ("scene", col(lambda s: shared(s.radii))),
        "granule_mass": ("scene", col(lambda s: shared(s.masses))),
        "container_length": ("scene", col(lambda s: s.size[0] if two_d else s.length)),
        "container_height": ("scene", col(lambda s: s.size[1] if two_d else np.nan)),
        "ps_mass": ("scene", col(lambda s: s.ps.m)),
        "ps_stiffness": ("scene", col(lambda s: s.ps.K)),
        "ps_damping": ("scene", col(lambda s: s.ps.C)),
        **{
            k: ("scene", col(lambda s, k=k: getattr(s.material, k)))
            for k in ("E", "nu", "alpha_n", "mu", "k_s")
        },  # fmt: skip
    }


def _granules_json(scenes) -> str:
    """Every scene's granules as JSON: radii [m], masses [kg], initial centres
    from the container's lower-left corner [m] and velocities [m/s]."""
    rows = [
        {
            "radii": np.asarray(s.radii).tolist(),
            "masses": np.asarray(s.masses).tolist(),
            "positions": np.asarray(s.positions).tolist(),
            "velocities": np.asarray(s.velocities).tolist(),
        }
        for s in scenes
    ]
    return json.dumps(rows)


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


# (units, long_name) of the coordinates; the variables' are in _labels.MEASURES.
_COORDS = {
    "scene": ("1", "scene index"),
    "F0": ("N", "shock amplitude: peak of the half-sine force on the PS"),
    "member": ("1", "ensemble member (0: the unperturbed F0)"),
    "config": ("1", "initial topology: the paper's Config number (0: not a paper layout)"),
    "label": (None, "scene label"),
    "d0": ("m", "clearance d0 of the paper's layout (NaN: not a paper layout)"),
    "dv": (
        "m",
        "gap between the top row and the ceiling dv (NaN: 1D or not a paper layout)",
    ),
    "granule_radius": ("m", "granule radius (NaN: radii differ, see attribute granules)"),
    "granule_mass": ("kg", "granule mass (NaN: masses differ, see attribute granules)"),
    "container_length": ("m", "container length d1 (inside, along x)"),
    "container_height": ("m", "container height d2 (inside, along y; NaN in 1D)"),
    "ps_mass": ("kg", "PS mass m carrying the container (M minus the granules)"),
    "ps_stiffness": ("N/m", "PS stiffness K"),
    "ps_damping": ("N s/m", "PS viscous damping C"),
    "E": ("Pa", "Young's modulus of the granules and walls"),
    "nu": ("1", "Poisson's ratio of the granules and walls"),
    "alpha_n": ("1", "dimensionless normal damping constant of Eq. 2"),
    "mu": ("1", "slipping friction coefficient (2D only)"),
    "k_s": ("s/m", "tanh smoothing of the friction law (2D only)"),
}
_RUN_UNITS = {
    "t_end": "s", "t0": "s", "fs": "Hz", "tol": "1", "dtmin": "s", "entry_fraction": "1",
    "max_steps": "1", "ensemble_scale": "1", "wall_time_s": "s",
}  # fmt: skip


def _describe(ds, *, call: str):
    """CF attributes: `units` and `long_name` on every variable and coordinate
    (those the caller named get their name as long_name), the result codes'
    `flag_values` / `flag_meanings`, and the study's `history` and `source`."""
    import datetime

    import diffrax

    from . import __version__
    from ._labels import MEASURES, STATISTICS
    from ._results import code_names

    def put(var, units, long_name):
        if units is not None:
            var.attrs.setdefault("units", units)
        var.attrs.setdefault("long_name", long_name)

    for name in ds.coords:
        put(ds[name], *_COORDS.get(name, (None, name)))
    for name in ds.data_vars:
        base, stat = name, None
        for suffix in STATISTICS:
            if name.endswith(suffix) and name[: -len(suffix)] in MEASURES:
                base, stat = name[: -len(suffix)], suffix
        if base not in MEASURES:
            ds[name].attrs.setdefault("long_name", name)
            continue
        units, long_name = MEASURES[base]
        if stat is not None:
            prefix, cell_methods = STATISTICS[stat]
            long_name = f"{prefix} {long_name[0].lower()}{long_name[1:]}"
            if cell_methods:
                ds[name].attrs.setdefault("cell_methods", cell_methods)
        put(ds[name], units, long_name)
    codes = code_names()  # the stored codes of `pidjax.RESULTS`
    attrs = dict(ds["result"].attrs)
    ds["result"] = ds["result"].fillna(-1).astype(np.int32)  # codes: integers
    ds["result"].attrs.update(
        attrs,
        flag_values=np.array(sorted(codes), dtype=np.int32),
        flag_meanings=" ".join(codes[c] for c in sorted(codes)),
    )
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    ds.attrs.update(
        Conventions="CF-1.10",
        title=f"pidjax sweep: {ds.sizes['scene']} scene(s) x {ds.sizes['F0']} F0 x "
        f"{ds.sizes['member']} member(s), {ds.attrs['n_granules']} granule(s)",
        source=f"pidjax {__version__} (jax {jax.__version__}, diffrax "
        f"{getattr(diffrax, '__version__', '?')})",
        history=f"{now}: {call} (pidjax {__version__})",
        references="Li, Mojahed, Chen, Bergman, Vakakis: Assessing the dissipative "
        "capacity of particle impact dampers based on their nonlinear bandwidth "
        "characteristics",
        run_settings_units="; ".join(f"{k}: {u}" for k, u in _RUN_UNITS.items()),
    )
    return ds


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
    _check_distinct(entries, [])
    given = [dict(coords) for coords, _ in entries]  # the dataset's labels (below)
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
    _check_run_args(
        F0=None, t_end=t_end, config=config,
        f_ps=max(_ps_frequency(s) or 0.0 for _, s in entries) or None,
        channels=_output_channels(entries[0][1]),
        copies=_lanes_held(mode_used, chunk_size, None, run_kw.get("n_devices")),
    )  # fmt: skip
    stacked_all = stack_scenes([s for _, s in entries])  # validates one kind
    n_s, n_f, n_m = len(entries), F0.size, ensemble
    n_lanes = n_s * n_f * n_m
    # Lane order: scene-major, then F0, then member.
    i_s, i_f, i_m = np.unravel_index(np.arange(n_lanes), (n_s, n_f, n_m))
    F0_members = np.stack([ensemble_F0(f, n_m, scale, seed) for f in F0])  # (n_f, n_m)
    lane_F0 = F0_members[i_f, i_m]
    run = dict(t_end=t_end, fs=fs, tol=tol, **run_kw)

    out_dir = None if out is None else Path(out)
    if out_dir is not None:
        (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
        recorded = {k: v for k, v in run.items() if k != "max_output_bytes"}
        manifest = _manifest(entries, F0, n_m, {**recorded, "scale": scale, "seed": seed})
        mpath = out_dir / "manifest.json"
        if jax.process_count() == 1:  # another host's writers cannot be seen
            for tmp in _remove_stale_temporaries(out_dir):
                warnings.warn(
                    f"sweep: removed {tmp}, left by an interrupted write",
                    ChunkWarning,
                    stacklevel=2,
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

    chunks = [
        np.arange(a, min(a + chunk_size, n_lanes)) for a in range(0, n_lanes, chunk_size)
    ]
    # Multi-host (after jax.distributed.initialize): process p runs chunks
    # p, p + P, p + 2P, ... into the shared directory; process 0 assembles.
    proc, n_proc = jax.process_index(), jax.process_count()
    if n_proc > 1 and out_dir is None:
        raise ValueError("out: a multi-process sweep needs a shared output directory")
    bar = None
    if want_progress(progress):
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
            with warnings.catch_warnings():  # said once, on entry / at the end
                warnings.simplefilter("ignore", SamplingWarning)
                warnings.simplefilter("ignore", ContactStrainWarning)
                res = run_lanes(
                    sub, lane_F0[lanes], pad_to=chunk_size, t_end=t_end, config=config,
                    mode=mode_used,
                    **{k: v for k, v in run_kw.items() if k == "n_devices"},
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
                for k, v in _effective_run({**run, "mode": mode_used}).items()
            },
            "mode_requested": mode_requested,
        }
    )
    ds.attrs["granules"] = _granules_json([s for _, s in entries])
    ds = _describe(ds, call=history or _api_call(len(entries), F0, ensemble, scale, seed,
                                                 out, chunk_size, called))  # fmt: skip
    if out_dir is not None:
        _atomic_write_dataset(ds, out_dir / "sweep.nc")
    _warn_if_strained(np.where(ok, ds["max_strain"].values, 0.0))
    return ds
