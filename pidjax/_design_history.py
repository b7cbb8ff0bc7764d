"""`DesignHistory`: the record of an optimisation, its answer and verdict.

One row per optimizer step (design, estimate of J and of its gradient, run
counts), the chains of a multi-chain run, and the re-measurement at the
final design; `convergence()` judges from the record whether the design has
converged (a gradient within noise, or pinned at a wall, and a design that
stopped moving). Saved to and loaded from JSON.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from . import _atomic


def _plain(x):
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, np.generic):
        return _plain(x.item())
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


@dataclasses.dataclass
class DesignHistory:
    """The record of `optimize_container`: one row per optimizer step.

    Attributes:
        objective: name of the measure; `maximize`: its sense.
        params: parameter names; `bounds` (P, 2) their box [m].
        design: (steps, P) the design evaluated at each step [m].
        value: (steps,) the estimate of J there (mean of the step's runs)
            [unit of the measure]; `value_se` its standard error.
        grad: (steps, P) the estimate of dJ/d(log p) [unit]; `grad_se` its
            standard error; `grad_norm` (steps,) its Euclidean norm.
        simulations: (steps,) cumulative number of runs, every ensemble
            member and antithetic sample counted; `failed` (steps,) the
            cumulative count of failed runs (left out of the estimates).
        final: (P,) the design after the last update [m].
        settings: the study's settings (scene kind, F0, sigma, pairs, run).
        wall_time_s: wall time of the loop [s].
        sigma: (steps,) the smoothing scatter (std of log p) [-] each step's
            runs used: `settings["sigma"]` throughout unless `optimize_container`
            got a `sigma_schedule`; None in histories written before it existed.
        chains: None for a single chain; else one dict per chain of a
            multi-chain run: its `seed`, `design` (steps, P) [m], `value`
            (steps,), `final` (P,) [m], and the `score` (mean value over its
            last `select_last` steps) and `score_se` the selection compared.
            The rows above are those of the chain `selected`; `simulations`
            and `failed` count every chain's runs.
        selected: index of the chain the rows above belong to (0 for one).
        answer: None, or the re-measurement at `final` (`optimize_container`'s
            `verify`): `design` (P,) [m], `value` and `value_se` (J there, from
            fresh runs) [unit of the measure], `grad` and `grad_se` (P,)
            dJ/d(log p) there [unit], `simulations`, `failed`, `seed`, and the
            `convergence` verdict of `convergence()`.
    """

    objective: str
    maximize: bool
    params: tuple
    bounds: np.ndarray
    design: np.ndarray
    value: np.ndarray
    value_se: np.ndarray
    grad: np.ndarray
    grad_se: np.ndarray
    grad_norm: np.ndarray
    simulations: np.ndarray
    failed: np.ndarray
    final: np.ndarray
    settings: dict
    wall_time_s: float = 0.0
    sigma: np.ndarray | None = None
    chains: list | None = None
    selected: int = 0
    answer: dict | None = None

    def averaged(self, last: int) -> np.ndarray:
        """Geometric mean of the last `last` evaluated designs [m].

        Iterate averaging (Polyak-Ruppert): with noisy gradients the iterates
        of a constant or slowly decaying step size scatter about the optimum;
        their mean in log p is a steadier answer than the last one.
        """
        last = max(1, min(int(last), len(self.value)))
        return np.exp(np.mean(np.log(self.design[-last:]), axis=0))

    def convergence(self, last: int | None = None, z: float = 2.0) -> dict:
        """Whether the run converged: gradient significance and recent change.

        The gradient is the one re-measured at `final` (`answer`) if there is
        one, else the mean of the last `last` steps' estimates (standard
        error: the root sum of their squared errors / `last`). A component is
        significant if |grad / se| > `z`, unless the design sits on that
        box wall (within sigma / 4 in log) and the gradient points out of the
        box: the optimum of the box is on its wall. The design has settled
        if it moved less than sigma (the smoothing's relative scatter, the
        scale J resolves) over the last `last` updates.

        Args:
            last: steps looked at (default `settings["select_last"]`, or a
                third of the steps; at least 1).
            z: significance threshold on |grad| / se [-].

        Returns:
            dict: `verdict` (text), `converged` (bool; False where the
            gradient has no standard error), `last_steps`, `grad_from`
            ("answer" or "last steps"), `grad`, `grad_se`, `grad_z` (P,)
            [unit of the measure, -], `significant` (P,) bools, `at_wall`
            (P,) "lo" / "hi" / None, `design_change` (P,) |log| change over
            the last steps [-], `value_trend` and `value_trend_se` (mean of
            the later half of the last steps' values minus the earlier
            half's) [unit of the measure], `sigma` [-].
        """
        n = len(self.value)
        if last is None:
            last = self.settings.get("select_last") or max(1, n // 3)
        last = int(max(1, min(last, n)))
        sigma = float(self.settings.get("sigma", np.nan))
        if self.answer is not None:
            g = np.asarray(self.answer["grad"], dtype=float)
            se = np.asarray(self.answer["grad_se"], dtype=float)
            source = "answer"
        else:
            g = np.nanmean(self.grad[-last:], axis=0)
            se = np.sqrt(np.nansum(np.asarray(self.grad_se[-last:]) ** 2, axis=0)) / last
            source = "last steps"
        with np.errstate(divide="ignore", invalid="ignore"):
            gz = np.where(g == 0, 0.0, g / se)  # an exactly flat J: z = 0
        up = 1.0 if self.maximize else -1.0  # the direction that improves J
        log_p, (lo, hi) = np.log(self.final), np.log(np.asarray(self.bounds)).T
        wall = [
            "lo" if lp - a < sigma / 4 else "hi" if b - lp < sigma / 4 else None
            for lp, a, b in zip(log_p, lo, hi)
        ]
        outward = np.array(
            [(w == "hi" and up * gi > 0) or (w == "lo" and up * gi < 0)
             for w, gi in zip(wall, g)]
        )  # fmt: skip
        significant = (np.abs(gz) > z) & ~outward
        change = np.abs(log_p - np.log(self.design[-last]))
        v = np.asarray(self.value[-last:], dtype=float)
        vse = np.asarray(self.value_se[-last:], dtype=float)
        half = len(v) // 2
        if half >= 1:
            a, b = v[: len(v) - half], v[len(v) - half :]
            trend = float(np.nanmean(b) - np.nanmean(a))
            trend_se = float(
                np.sqrt(np.nansum(vse[len(v) - half :] ** 2) / half**2
                        + np.nansum(vse[: len(v) - half] ** 2) / (len(v) - half) ** 2)
            )  # fmt: skip
        else:
            trend, trend_se = np.nan, np.nan
        names = list(self.params)
        if not np.all(np.isfinite(gz) | outward):
            verdict = (
                "undetermined: the gradient has no standard error (one antithetic "
                "pair, or failed runs); re-measure with more pairs"
            )
            converged = False
        elif significant.any():
            parts = ", ".join(f"{p}: z = {zi:+.1f}" for p, zi, s_ in
                              zip(names, gz, significant) if s_)  # fmt: skip
            verdict = f"not converged: the gradient is still significant ({parts})"
            converged = False
        elif np.any(change > sigma):
            parts = ", ".join(f"{p}: {100 * c:.0f} %" for p, c in zip(names, change))
            verdict = (
                f"not converged: the design still moves ({parts} over the last {last} "
                f"steps, more than sigma = {100 * sigma:g} %)"
            )
            converged = False
        else:
            verdict = (
                f"converged: no significant gradient (|z| <= {z:g}) and the design "
                f"moved less than sigma = {100 * sigma:g} % over the last {last} steps"
            )
            converged = True
            walls = [f"{p} on the {'upper' if w == 'hi' else 'lower'} wall"
                     for p, w in zip(names, wall) if w]  # fmt: skip
            if walls:
                verdict += f"; {', '.join(walls)} of the box: the optimum may lie beyond"
        return {
            "verdict": verdict,
            "converged": converged,
            "last_steps": last,
            "grad_from": source,
            "grad": g,
            "grad_se": se,
            "grad_z": gz,
            "significant": significant,
            "at_wall": wall,
            "design_change": change,
            "value_trend": trend,
            "value_trend_se": trend_se,
            "sigma": sigma,
        }

    def to_dict(self) -> dict:
        """Plain Python values (lists, floats; NaN as None), ready for JSON."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def save(self, path, *, complete: bool = True, planned: int | None = None) -> Path:
        """Write the history as JSON (atomically: temporary file, then rename).

        `complete=False` marks a history written while the optimizer runs:
        the file says `"complete": false` and how many of the `planned`
        steps it holds, so a run interrupted after it reads as partial.
        """
        path = Path(path)
        body = self.to_dict()
        body["complete"] = bool(complete)
        body["steps_done"] = len(self.value)
        if planned is not None:
            body["steps_planned"] = int(planned)
        _atomic.write_text(path, json.dumps(body, indent=1))
        return path

    @classmethod
    def load(cls, path) -> DesignHistory:
        """Read a history written by `save`."""
        d = json.loads(Path(path).read_text())
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name not in d and f.default is not dataclasses.MISSING:
                continue  # a field added later (e.g. sigma): keep its default
            v = d[f.name]
            if f.name == "params":
                v = tuple(v)
            elif f.name == "chains" and v is not None:
                v = [
                    {k: np.asarray(x, dtype=float) if isinstance(x, list) else x
                     for k, x in c.items()}
                    for c in v
                ]  # fmt: skip
            elif isinstance(v, list):
                v = np.asarray(v, dtype=float)  # None (NaN in the file) -> nan
            kw[f.name] = v
        return cls(**kw)
