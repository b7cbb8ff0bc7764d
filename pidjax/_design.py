"""A container design problem: scene kind, design parameters, box and runs.

`_Problem` holds what the smoothed objective (`pidjax._smoothing`) and the
optimiser (`pidjax._optimize`) share: the paper scene kind, the parameters
(`PARAM_NAMES`: clearance `d0`, ceiling gap `dv` [m]) with their box and
fixed values, the objective, F0, the smoothing scatter, and the run settings
(a `RunConfig`). `_Problem.run` measures the objective at designs, one
`run_lanes` batch.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import _config
from ._batch import run_lanes
from ._metrics import METRIC_KEYS
from ._paper import _TABLE3, _TABLE4, paper_scene

PARAM_NAMES = ("d0", "dv")
# Sampled designs are clipped to [lo exp(-4 sigma), hi exp(4 sigma)]: a
# Gaussian leaves +-4 sigma with probability 6e-5, so the clip changes the
# smoothed objective by far less than its Monte Carlo error, and the clipped
# range is checked to be a valid scene when the study is set up.
_CLIP = 4.0


# --------------------------------------------------------------------------
# Scene kinds and parameters.


def _scene_kind(scene_kind) -> tuple[int, int]:
    if isinstance(scene_kind, int | np.integer):
        return int(scene_kind), 1
    try:
        n, config = scene_kind
        return int(n), int(config)
    except (TypeError, ValueError):
        raise ValueError(
            f"scene_kind must be n_granules or (n_granules, config), got {scene_kind!r}"
        ) from None


def _paper_value(n: int, name: str) -> float:
    if n in _TABLE3:
        return {"d0": _TABLE3[n][2]}[name]
    return {"d0": _TABLE4[n][2], "dv": _TABLE4[n][3]}[name]


def _check_params(n: int, params) -> tuple[str, ...]:
    if n not in _TABLE3 and n not in _TABLE4:
        raise ValueError(f"scene_kind: n_granules must be one of 1, 2, 3, 5, 8; got {n!r}")
    if isinstance(params, str):
        params = (params,)
    params = tuple(params)
    allowed = ("d0",) if n in _TABLE3 else PARAM_NAMES
    if (
        not params
        or len(set(params)) != len(params)
        or any(p not in allowed for p in params)
    ):
        raise ValueError(
            f"params must be distinct names from {allowed} for {n} granule(s), "
            f"got {params!r}"
        )
    return params


@functools.lru_cache(maxsize=16)
def _scene_builder(n: int, config: int, params: tuple, fixed: tuple):
    """Jitted map from a (lanes, P) array of designs [m] to stacked scenes."""
    fixed = dict(fixed)

    def one(p):
        kw = dict(fixed)
        kw.update({name: p[i] for i, name in enumerate(params)})
        return paper_scene(n, config, **kw)

    return jax.jit(jax.vmap(one))


class _Problem:
    """One design problem: scene kind, parameters, objective and run settings."""

    def __init__(
        self, scene_kind, *, objective, params, F0, sigma, bounds, fixed, run_kw,
        config=None,
    ):  # fmt: skip
        self.n, self.config = _scene_kind(scene_kind)
        self.params = _check_params(self.n, params)
        paper_scene(self.n, self.config)  # an unknown config is named as such
        if isinstance(objective, str):
            if objective not in METRIC_KEYS:
                raise ValueError(
                    f"objective must be one of {METRIC_KEYS}, got {objective!r}"
                )
            self.name = objective
            self.measure = lambda out, key=objective: out[key]
        elif callable(objective):
            self.name = getattr(objective, "__name__", "objective")
            self.measure = objective
        else:
            raise ValueError(
                f"objective must be a metric name or a callable, got {objective!r}"
            )
        F0 = float(F0)
        if not np.isfinite(F0) or F0 <= 0:
            raise ValueError(f"F0 must be a finite positive force [N], got {F0!r}")
        self.F0 = F0
        sigma = float(sigma)
        if not np.isfinite(sigma) or sigma <= 0 or sigma > 1:
            raise ValueError(f"sigma must be a relative scatter in (0, 1], got {sigma!r}")
        self.sigma = sigma
        fixed = dict(fixed or {})
        for k, v in fixed.items():
            if (
                k not in PARAM_NAMES
                or k in self.params
                or (self.n in _TABLE3 and k == "dv")
            ):
                raise ValueError(f"fixed: {k!r} is not a fixable parameter here")
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"fixed: {k} must be a positive length [m], got {v!r}")
        self.fixed = tuple(sorted((k, float(v)) for k, v in fixed.items()))
        self.bounds = self._bounds(bounds)
        self._settings(run_kw, config)
        self.build = _scene_builder(self.n, self.config, self.params, self.fixed)
        self._check_range()

    def _settings(self, run_kw, config) -> None:
        """The run settings: `config` (a `RunConfig`, None: the defaults) with
        the ones in `run_kw` (t_end, tol, ...; `UNSET`: the config's) in its
        place; `run_kw`'s other keys (mode, n_devices) go to `run_lanes`.
        `run_kw` keeps t_end, tol and the settings given, as recorded in the
        history and passed to `measure_grad`."""
        given = {k: v for k, v in run_kw.items() if v is not _config.UNSET}
        self.t_end = given.pop("t_end", None)
        settings = {k: v for k, v in given.items() if k in _config.FIELDS}
        self.run_config = _config.resolve(config, **settings)
        self.batch_kw = {k: v for k, v in given.items() if k not in _config.FIELDS}
        self.run_kw = dict(run_kw)
        if "tol" in self.run_kw:
            self.run_kw["tol"] = self.run_config.tol
        if config is not None:
            for k, v in self.run_config.as_dict().items():
                if k not in self.run_kw and v != getattr(_config.DEFAULT, k):
                    self.run_kw[k] = v

    def _bounds(self, bounds) -> np.ndarray:
        if bounds is None:  # default box: the paper's value / 8 ... x 4
            vals = [_paper_value(self.n, p) for p in self.params]
            return np.array([[v / 8.0, v * 4.0] for v in vals])
        if isinstance(bounds, dict):
            missing = [p for p in self.params if p not in bounds]
            if missing:
                raise ValueError(f"bounds: no (lo, hi) for {missing}")
            bounds = [bounds[p] for p in self.params]
        b = np.asarray(bounds, dtype=float).reshape(-1, 2)
        if b.shape[0] != len(self.params):
            raise ValueError(f"bounds: need one (lo, hi) per parameter, got {bounds!r}")
        if not np.all(np.isfinite(b)) or np.any(b[:, 0] <= 0) or np.any(b[:, 1] <= b[:, 0]):
            raise ValueError(
                f"bounds must be 0 < lo < hi [m] per parameter, got {bounds!r}"
            )
        return b

    def _check_range(self) -> None:
        """Every design the smoothing can sample is a valid scene (ValueError if not)."""
        lo, hi = self.clip_range()
        for corner in np.array(np.meshgrid(*zip(lo, hi))).reshape(len(self.params), -1).T:
            kw = dict(self.fixed)
            kw.update(dict(zip(self.params, corner.tolist())))
            try:
                paper_scene(self.n, self.config, **kw)
            except ValueError as e:
                raise ValueError(
                    f"bounds: the design {kw} (a box corner widened by {_CLIP} sigma) "
                    f"is not a valid scene: {e}{self._valid_box_hint()}"
                ) from None

    def _valid_box_hint(self) -> str:
        """A suggestion: the box shrunk about its geometric centre until every
        corner widened by the clip range is a valid scene ("" if none found)."""
        lo0, hi0 = np.log(self.bounds[:, 0]), np.log(self.bounds[:, 1])
        mid, half = (lo0 + hi0) / 2, (hi0 - lo0) / 2

        def valid(f):
            w = half * f + _CLIP * self.sigma
            for corner in (
                np.array(np.meshgrid(*zip(mid - w, mid + w)))
                .reshape(len(self.params), -1)
                .T
            ):
                kw = dict(self.fixed)
                kw.update(dict(zip(self.params, np.exp(corner).tolist())))
                try:
                    paper_scene(self.n, self.config, **kw)
                except ValueError:
                    return False
            return True

        if not valid(0.0):
            return f" (no box is valid at sigma = {self.sigma}: use a smaller sigma)"
        a, b = 0.0, 1.0
        for _ in range(30):
            a, b = ((a + b) / 2, b) if valid((a + b) / 2) else (a, (a + b) / 2)
        a *= 0.99  # a margin for the rounding of the printed box
        box = np.exp(np.stack([mid - half * a, mid + half * a], axis=1))
        text = ",".join(f"{x:.4g}" for x in box.ravel())
        return f"; a box that is valid at sigma = {self.sigma}: bounds {text} [m]"

    def clip_range(self):
        return (
            self.bounds[:, 0] * np.exp(-_CLIP * self.sigma),
            self.bounds[:, 1] * np.exp(_CLIP * self.sigma),
        )

    def run(self, designs, *, chunk: int | None = None, bar=None):
        """Measure `f` at designs (lanes, P) [m]: values (lanes,), ok (lanes,)."""
        designs = np.clip(np.atleast_2d(designs), *self.clip_range())
        n = designs.shape[0]
        chunk = chunk or n
        vals, oks = [], []
        for a in range(0, n, chunk):
            part = designs[a : a + chunk]
            scenes = self.build(jnp.asarray(part))
            out = run_lanes(
                scenes, np.full(part.shape[0], self.F0), pad_to=chunk, t_end=self.t_end,
                config=self.run_config, **self.batch_kw,
            )  # fmt: skip
            vals.append(np.asarray(self.measure(out), dtype=float))
            oks.append((out["result"] == 0) & np.isfinite(vals[-1]))
            if bar is not None:
                bar.update(part.shape[0])
        return np.concatenate(vals), np.concatenate(oks)


def _design_box(designs: np.ndarray) -> np.ndarray:
    """The smallest box (P, 2) holding designs (G, P) [m]; ValueError if not lengths."""
    if designs.size == 0 or not np.all(np.isfinite(designs)) or np.any(designs <= 0):
        raise ValueError(f"designs must be positive lengths [m], got {designs!r}")
    return np.stack([designs.min(0), designs.max(0) * (1 + 1e-12)], axis=1)


def _normals(seed, shape) -> np.ndarray:
    return np.random.default_rng(np.atleast_1d(seed).tolist()).standard_normal(shape)
