"""The labels of a sweep's dataset: scene coordinates and CF attributes.

`_scene_coords` labels each scene (`config`, `d0`, `dv` of a `paper_scene`
layout, recognised from its geometry by `_paper_layout`, and a `label` in
words), `_scene_physics` gives its physical constants, `_granules_json`
every granule, and `_describe` the `units`, `long_name`, result flags,
`history` and `source` of the netCDF conventions.
"""

from __future__ import annotations

import json

import jax
import numpy as np


def _round(x: float) -> float:
    return float(f"{float(x):.12g}")  # a length recovered from sums, without the dust


def _paper_layout(scene):
    """`(config, d0, dv)` of a layout of `paper_scene` (dv None in 1D), or None.

    d0 and dv follow from the container and the granules (Tables 3, 4); the
    scene is that layout if `paper_scene` with them puts the granules at the
    same places, at rest, with the same radii and masses.
    """
    from ._paper import _TABLE3, _TABLE4, ONE_GRANULE_GAPS, TWO_GRANULE_GAPS, paper_scene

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
    from ._paper import _TABLE3, _TABLE4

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
