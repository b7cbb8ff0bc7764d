"""Ensembles of perturbed runs: means with standard errors, and the plateau check.

The 2D stacks (and one granule at some amplitudes) are chaotic: trajectories
from inputs a relative 1e-10 apart separate as ``exp(lambda t)`` with lambda
~ 10 1/s, so one run's bandwidth is one sample of a distribution. A reported
measure is therefore the mean over an ensemble of runs with a perturbed input,
with its standard error ``SE = std / sqrt(n)``.

Perturbation families (``perturb=``), member k drawing ``xi_k ~ N(0, 1)``
(independently per coordinate for the positions):

- ``"F0"``: the shock amplitude, ``F0 (1 + size xi_k)``; ``size`` relative [-].
- ``"positions"``: every initial granule coordinate displaced by ``size xi``
  [m], then projected onto the admissible layouts (inside the container, no
  overlap: granules resting on a wall or on each other stay in contact), so
  that no member starts pre-compressed.
- a scalar scene parameter (``PARAMETERS``: ``"K"``, ``"C"``, ``"m_ps"``,
  ``"E"``, ``"nu"``, ``"alpha_n"``, ``"mu"``, ``"k_s"``): the value times
  ``(1 + size xi_k)``; ``size`` relative [-].

Every member is perturbed (none runs the nominal input): a nominal member
would be shared by every ensemble of a scene, and ensembles drawn with
different seeds would not be independent.

The size matters. Too small a perturbation keeps the members together through
the first ~0.5 s, where most of the energy is dissipated, so the ensemble
samples only the late tail: biased mean, too small a spread. Too large a
perturbation changes the input the measure depends on (one granule near
183 N: a relative 1e-2 in F0 moves the mean). Between the two the statistics
do not depend on the size: the *plateau*, which `plateau` measures per scene
(docs/measures.md gives the tables from which `DEFAULT_SIZE` was chosen).

The members' inputs and statistics are in `pidjax._members`, the plateau
check in `pidjax._plateau`; this module runs the ensembles, and the names of
both are importable from it too.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from . import _config
from ._batch import pick_mode, run_lanes, stack_scenes
from ._integrate import _moves_at_start, _require_count, _require_finite_positive
from ._members import CHAOTIC_KEYS as CHAOTIC_KEYS
from ._members import DEFAULT_SIZE as DEFAULT_SIZE
from ._members import PARAMETERS as PARAMETERS
from ._members import PERTURBATIONS as PERTURBATIONS
from ._members import UNITS as UNITS
from ._members import _check_perturb as _check_perturb
from ._members import _project_layout as _project_layout
from ._members import check_scale as check_scale
from ._members import member_inputs as member_inputs
from ._members import summarize as summarize
from ._metrics import METRIC_KEYS
from ._plateau import DEFAULT_SCALES as DEFAULT_SCALES
from ._plateau import PLATEAU_KEYS as PLATEAU_KEYS
from ._plateau import _agree as _agree
from ._plateau import format_plateau as format_plateau
from ._plateau import plateau as plateau
from ._plateau import plateau_window as plateau_window


def _target_met(stats, keys, target) -> bool:
    """Whether every measure of `keys` has n >= 2 and `se <= target |mean|`."""
    for k in keys:
        s = stats[k]
        if s["n"] < 2 or not s["se"] <= target * abs(s["mean"]):
            return False
    return True


def metrics_ensemble(
    scene,
    *,
    F0,
    n: int = 8,
    scale: float | None = None,
    seed: int = 0,
    perturb: str = "F0",
    target_se: float | None = None,
    max_members: int | None = None,
    target_keys=("bandwidth_ps", "r_pid", "tb_ps"),
    batch: str = "lanes",
    return_first: bool = False,
    **kwargs,
) -> dict:
    """Measures of an ensemble of perturbed runs: mean, spread and standard error.

    Runs members with a perturbed input (module docstring: `perturb`,
    `scale`) and summarises every measure of `pidjax.metrics`. With
    `target_se`, members are added in batches of `n` until the standard error
    of every measure in `target_keys` is at most `target_se` times its mean,
    or `max_members` have run.

    Args:
        scene: a scene from `paper_scene` / `custom_scene`.
        F0: nominal shock amplitude [N].
        n: members (with `target_se`: the batch size) [-].
        scale: perturbation size, relative [-] (F0, parameters) or absolute
            [m] (positions); default `DEFAULT_SIZE[perturb]` (1e-4 for F0).
        seed: seed of the perturbations.
        perturb: the perturbed input, one of `PERTURBATIONS`.
        target_se: relative standard error to reach [-] (e.g. 0.03), or None
            for exactly `n` members.
        max_members: cap on members with `target_se` (default 8 n).
        target_keys: the measures the target applies to.
        batch: "lanes" (`run_lanes`: members side by side on every local
            device, one compilation per device) or "loop" (one `simulate`
            call per member on the default device: one compilation, shared
            with `simulate`, so small ensembles start sooner).
        return_first: also return member 0's `Solution` under "first"
            (batch="loop" only).
        **kwargs: passed to `run_lanes` / `simulate` (t_end [s], default 10;
            fs, tol, ...; `envelope` goes to `metrics`). With batch="lanes",
            `mode` defaults to "auto" (`pidjax._batch.pick_mode`: the faster
            batching mode for the platform, "map" on CPU).

    Returns:
        `{key: {"mean", "std", "se", "n", "min", "max", "members"}}` for every
        key of `pidjax.metrics` ("members" has shape (members,); failed
        members are excluded from the statistics, NaN measures too), and
        `"failed"` (failed members), `"n_members"` (members run),
        `"result"` (each member's result code, as `run_lanes`), `"mode"`
        (the batching mode that ran: "map" or "vmap"; "loop" with
        batch="loop"), `"perturb"`, `"scale"`, `"seed"` and `"target"`: None, or
        `{"rel_se", "keys", "max_members", "met"}`.

    Raises:
        ValueError: a bad perturb, scale, n, target_se or max_members (named),
            and the run arguments as `run_lanes`.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> e = pidjax.metrics_ensemble(pidjax.paper_scene(0), F0=5e3, n=2, t_end=10.0)
        >>> round(float(e["bandwidth_ps"]["mean"]), 3), e["bandwidth_ps"]["n"]
        (1.265, 2)
    """
    size, n, cap = _check_ensemble_args(
        scene,
        F0,
        n=n,
        scale=scale,
        perturb=perturb,
        target_se=target_se,
        max_members=max_members,
        target_keys=target_keys,
        batch=batch,
        return_first=return_first,
        kwargs=kwargs,
    )
    kwargs.setdefault("t_end", 10.0)
    if batch == "lanes":
        kwargs["mode"] = _lanes_mode(kwargs, n)
    scenes, F0s = member_inputs(scene, F0, perturb=perturb, scale=size, n=cap, seed=seed)
    outs, first = _run_members(
        scenes,
        F0s,
        n=n,
        batch=batch,
        target_se=target_se,
        target_keys=target_keys,
        kwargs=kwargs,
    )
    summary = _ensemble_summary(
        outs,
        mode=kwargs["mode"] if batch == "lanes" else "loop",
        perturb=perturb,
        size=size,
        seed=seed,
    )
    summary["target"] = None
    if target_se is not None:
        summary["target"] = {
            "rel_se": float(target_se),
            "keys": list(target_keys),
            "max_members": cap,
            "met": _target_met(summary, target_keys, float(target_se)),
        }
    if return_first:
        summary["first"] = first
    return summary


def _check_ensemble_args(
    scene,
    F0,
    *,
    n,
    scale,
    perturb,
    target_se,
    max_members,
    target_keys,
    batch,
    return_first,
    kwargs,
):
    """ValueError naming the first bad argument of `metrics_ensemble`.

    Returns:
        `(size, n, cap)`: the perturbation size (relative [-] or [m]), the
        members per batch and the most members that may run.
    """
    if F0 != 0 or not _moves_at_start(scene):  # F0 = 0: a bare collision
        _require_finite_positive("F0", F0)
    size = _check_perturb(perturb, scale)
    n = _require_count("n", n)
    if target_se is not None:
        t = float(target_se)
        if not (math.isfinite(t) and t > 0):
            raise ValueError(f"target_se must be a finite number > 0, got {target_se!r}")
        cap = 8 * n if max_members is None else _require_count("max_members", max_members)
        unknown = [k for k in target_keys if k not in METRIC_KEYS]
        if unknown:
            raise ValueError(f"target_keys: unknown measures {unknown}")
    else:
        cap = n
    if batch not in ("lanes", "loop"):
        raise ValueError(f"batch must be 'lanes' or 'loop', got {batch!r}")
    if return_first and batch != "loop":
        raise ValueError("return_first: only with batch='loop' (lanes return no series)")
    if batch == "loop" and "mode" in kwargs:
        raise ValueError(f"mode: only with batch='lanes', got mode={kwargs['mode']!r}")
    return size, n, cap


def _lanes_mode(kwargs, n) -> str:
    """The batching mode of `n` lanes: `kwargs["mode"]` (default "auto") as
    `pick_mode` reads it for the lanes per local device."""
    n_dev = kwargs.get("n_devices")
    if isinstance(n_dev, bool) or not isinstance(n_dev, int) or n_dev < 1:
        n_dev = jax.local_device_count()  # a bad value is run_lanes' error
    return pick_mode(kwargs.get("mode", "auto"), -(-n // min(n_dev, n)))


def _run_members(scenes, F0s, *, n, batch, target_se, target_keys, kwargs):
    """Runs the members in batches of `n` until `target_se` is met or all have run.

    Returns:
        The batches' outputs (`run_lanes`' layout, one dict per batch) and
        member 0's `Solution` (batch="loop"; None with batch="lanes").
    """
    cap = len(scenes)
    outs = []
    done = 0
    first = None
    while done < cap:
        k = min(n, cap - done)
        if batch == "lanes":
            lanes = stack_scenes(scenes[done : done + k])
            outs.append(run_lanes(lanes, F0s[done : done + k], pad_to=n, **kwargs))
        else:
            out_k, sol0 = _run_loop(scenes[done : done + k], F0s[done : done + k], kwargs)
            first = sol0 if first is None else first
            outs.append(out_k)
        done += k
        if target_se is None:
            break
        ok = np.concatenate([o["result"] for o in outs]) == 0
        stats = {
            key: summarize(np.concatenate([o[key] for o in outs]), ok)
            for key in target_keys
        }
        if _target_met(stats, target_keys, float(target_se)):
            break
    return outs, first


def _ensemble_summary(outs, *, mode, perturb, size, seed) -> dict:
    """The batches joined: the run's bookkeeping and `summarize` of every measure."""
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    ok = out["result"] == 0
    summary = {
        "failed": int(np.sum(~ok)),
        "n_members": int(ok.size),
        "result": out["result"].astype(int),
        "mode": mode,
        "perturb": perturb,
        "scale": size,
        "seed": seed,
    }
    for k in METRIC_KEYS:
        summary[k] = {**summarize(out[k], ok), "members": out[k]}
    return summary


def _run_loop(scenes, F0s, kwargs):
    """Members one `simulate` call each: `run_lanes`' output layout, and member 0."""
    # The package's name, read at call time: a wrapped `pidjax.simulate`
    # (a test's, a user's) then runs every member.
    from . import simulate
    from ._metrics import metrics

    kw = dict(kwargs)
    config = kw["config"] if kw.get("config") is not None else _config.DEFAULT
    envelope = kw.pop("envelope", None) or config.envelope
    decay = kw.pop("decay", None) or config.decay
    rows, first = [], None
    for sc, f in zip(scenes, F0s, strict=True):
        sol = simulate(sc, F0=float(f), throw=False, **kw)
        first = sol if first is None else first
        m = metrics(sol, envelope=envelope, decay=decay)
        row = {k: float(m[k]) for k in METRIC_KEYS}
        row["result"] = float(sol.stats.result._value)
        row["max_overlap"] = float(sol.stats.max_overlap)
        row["max_impact_speed"] = float(sol.stats.max_impact_speed)
        rows.append(row)
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}, first
