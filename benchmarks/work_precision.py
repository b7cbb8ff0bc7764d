"""Work-precision benchmark: error against wall time, pidjax vs baselines.

Methods:

- pidjax `simulate` with solvers lawson5 (default), lawson8, dopri5, tsit5,
  dopri8 at a ladder of tolerances;
- the paper's scheme (classical RK4, dt1 = 2e-5 s free flight, dt2 = 3e-8 s in
  contact, smooth switch; `benchmarks/_baselines.py`, numba), at the paper's steps
  and a few scaled ones;
- scipy `solve_ivp` (DOP853, LSODA, Radau) on the same independent numba
  right-hand side, split at the end of the pulse, at a ladder of rtol.

Reference: pidjax lawson5 at tol = 1e-13 (checked against dopri8 at 1e-13);
where a pidjax run fails (max_steps / dt_min), the next of REF_CHAIN.
Error measures, per run, on the 2 kHz samples:

- energy residual `max_t |E_in - (E_PS + E_PID + W_PS + W_vis + W_f)| / E_in`;
- PS velocity error over the first 0.2 s: `max |z' - z'_ref| / max |z'_ref|`;
- decay-time error `|tau - tau_ref| / tau_ref` (`decay_time_ps`, i.e.
  `pidjax.decay_time(E_PS + C z z'/2, ts)`);
- bandwidth error `|bw - bw_ref| / bw_ref` (`bandwidth_ps`).

The decay time and bandwidth of these chaotic runs cannot be compared below
the chaos floor: an ensemble of reference-tolerance runs with F0 perturbed by
relative +-1e-10, +-1e-9, +-1e-8 gives their spread, drawn as a band.

Timing: each setting runs once (the first call: compile + run), then
`--repeats` times; the table gives the median and `compile = first - median`
(nonzero only on the first use of a compiled function). All methods run in the
same process, interleaved by case, so ratios are measured in the same run.

    python benchmarks/work_precision.py                 # full run (docs/)
    python benchmarks/work_precision.py --smoke --out /tmp/wp   # < 90 s
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
import warnings
from dataclasses import dataclass

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pidjax  # noqa: E402


def _source_stamp():
    """(git commit, sha256 of pidjax/*.py): which pidjax a run measured."""
    import glob
    import hashlib
    import subprocess

    pkg = os.path.dirname(os.path.abspath(pidjax.__file__))
    h = hashlib.sha256()
    for f in sorted(glob.glob(os.path.join(pkg, "*.py"))):
        with open(f, "rb") as fh:
            h.update(fh.read())
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=pkg, capture_output=True,
            text=True, check=False,
        ).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "."], cwd=pkg, capture_output=True,
            text=True, check=False,
        ).stdout.strip()  # fmt: skip
    except OSError:
        commit, dirty = "", ""
    return (commit or "unknown") + ("+dirty" if dirty else ""), h.hexdigest()[:12]


SOURCE_AT_IMPORT = _source_stamp()

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _baselines as B  # noqa: E402

FS = 2000.0  # sampling rate of every method's output [Hz]
VEL_WINDOW = 0.2  # velocity error window [s]
REF_TOL = 1e-13
# Reference: the first of these that succeeds; the reference check: the first
# other one that succeeds (kind, solver or scipy method, tol or rtol).
REF_CHAIN = (("pidjax", "lawson5", REF_TOL), ("pidjax", "dopri8", REF_TOL),
             ("scipy", "DOP853", 1e-13))  # fmt: skip
REF_CHECKS = (("pidjax", "dopri8", REF_TOL), ("pidjax", "dopri8", 1e-12),
              ("scipy", "DOP853", 1e-13), ("pidjax", "lawson5", REF_TOL),
              ("pidjax", "dopri8", 1e-11))  # fmt: skip
# Step budget of every pidjax run (simulate's default is 4e6): the largest
# successful run here takes about 1.5e5 steps; a run that stalls fails faster.
# (--smoke: 5e4; its runs take at most about 1.5e4.)
MAX_STEPS = 1_000_000
# pidjax settings the cross-check tries, tightest first: the first that succeeds.
XCHECK_PIDJAX = (("lawson5", 1e-13), ("lawson5", 1e-12), ("dopri8", 1e-12),
                 ("dopri8", 1e-11), ("lawson5", 1e-9))  # fmt: skip
PERTURB = (-1e-8, -1e-9, -1e-10, 1e-10, 1e-9, 1e-8)
GOAL_RES, GOAL_S = 1e-8, 0.04  # the speed goal: residual <= 1e-8 in <= 0.04 s


@dataclass
class Case:
    key: str
    label: str
    granules: int
    config: int
    F0: float
    t_end: float

    def scene(self):
        return pidjax.paper_scene(self.granules, self.config)

    def problem(self, F0=None):
        F0 = self.F0 if F0 is None else F0
        if self.granules == 1:
            return B.one_granule(self.config, F0)
        return B.three_granule(F0)


FULL_CASES = [
    Case("g1c1_100", "1 granule, Config 1, 100 N, 10 s", 1, 1, 100.0, 10.0),
    Case("g1c1_5k", "1 granule, Config 1, 5 kN, 10 s", 1, 1, 5e3, 10.0),
    Case("g1c2_100", "1 granule, Config 2, 100 N, 10 s", 1, 2, 100.0, 10.0),
    Case("g1c2_5k", "1 granule, Config 2, 5 kN, 10 s", 1, 2, 5e3, 10.0),
    Case("g3_5k", "3 granules (2D, friction), 5 kN, 2 s", 3, 1, 5e3, 2.0),
]
SMOKE_CASES = [
    Case("g1c1_5k", "1 granule, Config 1, 5 kN, 0.2 s (smoke)", 1, 1, 5e3, 0.2),
    Case("g3_5k", "3 granules (2D, friction), 5 kN, 0.1 s (smoke)", 3, 1, 5e3, 0.1),
]

FULL_SETTINGS = {
    # Decades for every solver; the two Lawson solvers (the ones README
    # recommends) also at half decades, so the matched-accuracy comparison is
    # not decided by where a decade happens to fall (3 granules: lawson8 gave
    # residual 1.6e-10 at 1e-9 and 1.9e-11 at 1e-10, against the paper's 5.2e-11).
    "pidjax": {
        s: sorted(
            [1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12]
            + ([3e-9, 3e-10, 3e-11] if s.startswith("lawson") else []),
            reverse=True,
        )
        for s in pidjax.SOLVERS
    },
    # (dt1, dt2): the paper's, then coarser and finer by the same factor.
    "rk4": [(2e-5, 3e-7), (2e-5, 1e-7), (2e-5, 3e-8), (6.67e-6, 1e-8)],
    "scipy": {
        "DOP853": [1e-6, 1e-8, 1e-10, 1e-12],
        "LSODA": [1e-6, 1e-8, 1e-10],
        "Radau": [1e-6, 1e-8],
    },
}
SMOKE_SETTINGS = {
    "pidjax": {"lawson5": [1e-9, 1e-11]},
    "rk4": [(2e-5, 3e-8)],
    "scipy": {"DOP853": [1e-8], "LSODA": [1e-8]},
}


def _ts(t_end):
    return np.linspace(0.0, t_end, int(round(t_end * FS)) + 1)


def _timed(fn, repeats, budget=1.5, most=15, good=lambda out: True):
    """(last result, median wall s, compile s = first - median, runs, median CPU s).

    After the first call, `repeats` timed calls, and more (up to `most`) while
    the timed calls took less than `budget` s in all: cheap runs get more
    repeats, which damps the noise of a shared 2-core machine. A first call
    whose result is not `good` (a failed solve) is not repeated: its time is
    returned, with 0 runs. The CPU time (`time.process_time`, all threads of
    this process) is what the run cost regardless of what else the machine runs.
    """
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    first, first_cpu = time.perf_counter() - t, time.process_time() - c
    if not good(out):
        return out, first, 0.0, 0, first_cpu
    walls, cpus = [], []
    while len(walls) < repeats or (
        repeats > 1 and len(walls) < most and sum(walls) < budget
    ):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    med = statistics.median(walls)
    return out, med, max(first - med, 0.0), len(walls), statistics.median(cpus)


# --------------------------------------------------------------------------
# Runs and their measures.


def _pidjax_run(case, solver, tol, F0=None):
    sol = pidjax.simulate(
        case.scene(),
        F0=case.F0 if F0 is None else F0,
        t_end=case.t_end,
        tol=tol,
        solver=solver,
        fs=FS,
        throw=False,
        max_steps=MAX_STEPS,
    )
    jax.block_until_ready(sol.z_dot)
    return sol


def _result(sol):
    """'successful' or the diffrax failure (e.g. max_steps_reached)."""
    try:
        from pidjax._integrate import result_name

        return result_name(sol.stats.result)
    except ImportError:  # pragma: no cover - private helper moved
        return "successful" if bool(sol.ok) else "failed"


def _pidjax_measures(sol):
    m = pidjax.metrics(sol)
    return {
        "z_dot": np.asarray(sol.z_dot),
        "residual": float(m["energy_residual"]),
        "decay": float(m["decay_time_ps"]),
        "bandwidth": float(m["bandwidth_ps"]),
        "steps": int(sol.stats.steps),
        "rejected": int(sol.stats.rejected_steps),
        "nfev": None,
        "impacts": int(sol.stats.impacts),
        "ok": bool(sol.ok),
        "result": _result(sol),
    }


def _baseline_measures(prob, run):
    ts = run.ts
    L = B.ledger(prob, run.ys)
    ripple = 0.5 * prob.C * run.z * run.z_dot
    finite = bool(np.all(np.isfinite(run.ys)))
    decay = float(pidjax.decay_time(L["E_PS"] + ripple, ts)) if finite else math.nan
    env = pidjax.ps_energy_envelope(L["E_PS"], prob.m_ps)
    bw = float(pidjax.rms_bandwidth(env, FS, envelope=None)) if finite else math.nan
    return {
        "z_dot": run.z_dot,
        "residual": B.energy_residual(prob, run.ys) if finite else math.nan,
        "decay": decay,
        "bandwidth": bw,
        "steps": run.steps if run.steps >= 0 else None,
        "rejected": None,
        "nfev": run.nfev,
        "impacts": None,
        "ok": bool(run.extra.get("ok", True)) and finite,
    }


def _errors(meas, ref, ts):
    w = ts <= min(VEL_WINDOW, ts[-1]) + 1e-12
    zr = ref["z_dot"][w]
    vel = float(np.max(np.abs(meas["z_dot"][w] - zr)) / np.max(np.abs(zr)))
    rel = lambda a, b: abs(a - b) / abs(b) if math.isfinite(a) else math.nan  # noqa: E731
    return {
        "vel_err": vel,
        "decay_err": rel(meas["decay"], ref["decay"]),
        "bw_err": rel(meas["bandwidth"], ref["bandwidth"]),
    }


def _row(method, setting, timing, meas, ref, ts):
    wall, comp, runs, cpu = timing
    row = {"method": method, "setting": setting, "wall_s": wall, "compile_s": comp}
    row["runs"] = runs
    row["cpu_s"] = cpu
    row.update({k: meas[k] for k in ("residual", "steps", "rejected", "nfev", "impacts")})
    row.update(_errors(meas, ref, ts))
    row["ok"] = bool(meas.get("ok", True))
    row["result"] = meas.get("result")
    return row


def _failed_row(method, setting, message):
    nan = math.nan
    return {
        "method": method,
        "setting": setting,
        "wall_s": nan,
        "compile_s": nan,
        "cpu_s": nan,
        "runs": 0,
        "residual": nan,
        "steps": None,
        "rejected": None,
        "nfev": None,
        "impacts": None,
        "vel_err": nan,
        "decay_err": nan,
        "bw_err": nan,
        "ok": False,
        "error": message,
    }


# --------------------------------------------------------------------------
# One case.


_MEASURE_CACHE = {}


def _measure(case, kind, name, tol, F0=None):
    """Measures of one untimed run: pidjax (`name` = solver) or scipy (method).
    Cached, so a failing reference candidate is not run twice."""
    key = (case.key, case.t_end, kind, name, tol, F0)
    if key not in _MEASURE_CACHE:
        _MEASURE_CACHE[key] = _measure_uncached(case, kind, name, tol, F0)
    return _MEASURE_CACHE[key]


def _measure_uncached(case, kind, name, tol, F0):
    if kind == "pidjax":
        return _pidjax_measures(_pidjax_run(case, name, tol, F0=F0))
    prob = case.problem(F0)
    return _baseline_measures(
        prob, B.scipy_solve(prob, _ts(case.t_end), method=name, rtol=tol)
    )


def _label(kind, name, tol):
    return f"{kind} {name} {'tol' if kind == 'pidjax' else 'rtol'}={tol:g}"


def run_case(case, settings, repeats, log):
    ts = _ts(case.t_end)
    log(f"\n== {case.label}")
    out = {"case": case.__dict__, "reference_failures": [], "reference_check_failures": []}

    # Reference: the first of REF_CHAIN that succeeds (failures are kept).
    for spec in REF_CHAIN:
        t = time.perf_counter()
        ref = _measure(case, *spec)
        if ref["ok"]:
            break
        out["reference_failures"].append(f"{_label(*spec)}: {ref.get('result', 'failed')}")
        log(f"reference {_label(*spec)} failed: {ref.get('result', 'failed')}")
    else:
        raise RuntimeError(f"{case.label}: no reference run succeeded")
    ref_spec = spec
    log(
        f"reference {_label(*spec)}: {time.perf_counter() - t:.2f} s (first call), "
        f"residual {ref['residual']:.2e}, decay {ref['decay']:.5f} s, "
        f"bandwidth {ref['bandwidth']:.5f} rad/s, impacts {ref['impacts']}"
    )
    out["reference"] = {k: v for k, v in ref.items() if k != "z_dot"}
    out["reference"]["label"] = _label(*spec)

    # Reference check: the first other method of REF_CHECKS that succeeds.
    for spec in REF_CHECKS:
        if spec == ref_spec:
            continue
        chk = _measure(case, *spec)
        if chk["ok"]:
            rc = {"label": _label(*spec), **_errors(chk, ref, ts)}
            break
        msg = f"{_label(*spec)}: {chk.get('result', 'failed')}"
        out["reference_check_failures"].append(msg)
        log(f"reference check {msg}")
    else:
        nan = math.nan
        rc = {"label": "none succeeded", "vel_err": nan, "decay_err": nan, "bw_err": nan}
    rc["residual"] = chk["residual"]
    out["reference_check"] = rc
    log(
        f"reference check {rc['label']}: vel {rc['vel_err']:.1e}, "
        f"decay {rc['decay_err']:.1e}, bandwidth {rc['bw_err']:.1e}"
    )

    # Chaos floor: the reference method with F0 perturbed.
    ens = []
    for eps in settings["perturb"]:
        m = _measure(case, *ref_spec, F0=case.F0 * (1 + eps))
        ens.append({"eps": eps, "ok": m["ok"], **_errors(m, ref, ts)})
    out["floor"] = {
        k: max((e[k] for e in ens), default=math.nan)
        for k in ("vel_err", "decay_err", "bw_err")
    }
    out["ensemble"] = ens
    # Bands below which differences are not meaningful: for the velocity, the
    # reference's own error (the reference check; the 0.2-s velocity responds
    # linearly to a perturbation, so the ensemble gives no floor); for decay
    # time and bandwidth, the larger of the chaos spread and that.
    out["band"] = {
        "vel_err": rc["vel_err"],
        "decay_err": max(out["floor"]["decay_err"], rc["decay_err"]),
        "bw_err": max(out["floor"]["bw_err"], rc["bw_err"]),
    }
    log(
        f"chaos floor over F0*(1+eps), eps in {list(settings['perturb'])}: "
        + ", ".join(f"{k} {v:.1e}" for k, v in out["floor"].items())
    )

    rows = []
    for solver, tols in settings["pidjax"].items():
        for tol in tols:
            sol, *timing = _timed(
                lambda: _pidjax_run(case, solver, tol),  # noqa: B023
                repeats,
                good=lambda sol: bool(sol.ok),
            )
            rows.append(
                _row(
                    f"pidjax {solver}",
                    f"tol={tol:g}",
                    timing,
                    _pidjax_measures(sol),
                    ref,
                    ts,
                )
            )
            log(_fmt_row(rows[-1]))
    prob = case.problem()
    for dt1, dt2 in settings["rk4"]:
        run, *timing = _timed(lambda: B.paper_rk4(prob, ts, dt1=dt1, dt2=dt2), repeats)  # noqa: B023
        tag = " (paper)" if (dt1, dt2) == (2e-5, 3e-8) else ""
        meas = _baseline_measures(prob, run)
        setting = f"dt1={dt1:g}, dt2={dt2:g}{tag}"
        rows.append(_row("paper RK4 (numba)", setting, timing, meas, ref, ts))
        log(_fmt_row(rows[-1]))
    f = B.make_rhs(prob)  # compile the numba right-hand side outside the timings
    t = time.perf_counter()
    f(0.0, prob.y0())
    out["scipy_rhs_compile_s"] = time.perf_counter() - t
    for method, rtols in settings["scipy"].items():
        for rtol in rtols:
            try:
                run, *timing = _timed(
                    lambda: B.scipy_solve(prob, ts, method=method, rtol=rtol),  # noqa: B023
                    repeats,
                )
            except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
                # Radau's finite-difference Jacobian can overflow in a deep contact.
                log(f"scipy {method} rtol={rtol:g} failed: {exc}")
                rows.append(_failed_row(f"scipy {method}", f"rtol={rtol:g}", str(exc)))
                continue
            meas = _baseline_measures(prob, run)
            rows.append(_row(f"scipy {method}", f"rtol={rtol:g}", timing, meas, ref, ts))
            log(_fmt_row(rows[-1]))
    out["rows"] = rows
    return out


# --------------------------------------------------------------------------
# Physics cross-check: the independent implementation against pidjax.


def crosscheck(log, window=0.2):
    """PS velocity over [0, window] s, 1 granule Config 1, 5 kN (and 3 granules).

    The independent model integrated by scipy DOP853 at rtol 1e-13 (1D) and
    1e-12 (2D), and by the paper's RK4, against pidjax lawson5 at tol 1e-13
    (or the first setting of XCHECK_PIDJAX that succeeds).
    """
    res = {}
    for key, case, rtol in (
        ("g1c1_5k", Case("x", "x", 1, 1, 5e3, window), 1e-13),
        ("g3_5k", Case("x", "x", 3, 1, 5e3, window / 2), 1e-12),
    ):
        ts = _ts(case.t_end)
        failed = []
        for solver, tol in XCHECK_PIDJAX:
            sol = _pidjax_run(case, solver, tol)
            if bool(sol.ok):
                break
            failed.append(f"{solver} tol={tol:g}: {_result(sol)}")
            log(f"cross-check {key}: pidjax {failed[-1]}")
        zr = np.asarray(sol.z_dot)
        prob = case.problem()
        d = {
            "window_s": case.t_end,
            "pidjax": f"{solver} tol={tol:g}",
            "pidjax_tol": tol,
            "pidjax_failed": failed,
            "pidjax_residual": float(sol.energy_residual),
        }
        tight = B.scipy_solve(prob, ts, method="DOP853", rtol=rtol)
        for name, run in (
            (f"scipy DOP853 rtol={rtol:g}", tight),
            ("paper RK4", B.paper_rk4(prob, ts)),
        ):
            err = float(np.max(np.abs(run.z_dot - zr)) / np.max(np.abs(zr)))
            d[name] = {"vel_err": err, "residual": B.energy_residual(prob, run.ys)}
        L = B.ledger(prob, tight.ys)
        for k in ("W_vis", "W_f", "W_PS", "E_in"):
            a, b = float(L[k][-1]), float(getattr(sol.ledger, k)[-1])
            d[f"{k}_rel_diff"] = abs(a - b) / abs(b) if b != 0 else abs(a - b)
        res[key] = d
        log(f"cross-check {key} over {case.t_end} s: " + json.dumps(d))
    return res


# --------------------------------------------------------------------------
# Output.


def _g(x, fmt=".2e"):
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "nan"
    return format(x, fmt)


def _fmt_row(r):
    steps = "-" if r["steps"] is None else str(r["steps"])
    if r["rejected"]:
        steps += f" (+{r['rejected']} rej)"
    why = f" ({r['result']})" if r.get("result") not in (None, "successful") else ""
    setting = r["setting"] + ("" if r["ok"] else f" **FAILED**{why}")
    return (
        f"| {r['method']} | {setting} | {r['wall_s']:.4f} "
        f"| {r.get('cpu_s', math.nan):.4f} | {r['runs']} "
        f"| {r['compile_s']:.2f} | {_g(r['residual'])} | {_g(r['vel_err'])} "
        f"| {_g(r['decay_err'])} | {_g(r['bw_err'])} | {steps} | {_g(r['nfev'], 'd')} |"
    )


HEADER = (
    "| method | setting | median wall s | median CPU s | n | compile s | residual "
    "| velocity err (0.2 s) | decay-time err | bandwidth err | steps | f evals |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)

# Accuracy criteria of the summary: (measure, bound).
CRITERIA = (("residual", GOAL_RES), ("residual", 1e-10), ("vel_err", 1e-6))
GROUPS = (
    ("pidjax (any solver)", "pidjax"),
    ("pidjax lawson5", "pidjax lawson5"),
    ("paper RK4", "paper RK4"),
    ("scipy", "scipy"),
)


def _best(rows, prefix, key, bound):
    ok = [r for r in rows if r["method"].startswith(prefix) and r["ok"] and r[key] <= bound]
    return min(ok, key=lambda r: r["wall_s"]) if ok else None


def _ratios(slow, fast):
    """'wall ratio (CPU ratio)' of two rows."""
    txt = f"{slow['wall_s'] / fast['wall_s']:.1f}"
    if slow.get("cpu_s") and fast.get("cpu_s"):
        txt += f" (CPU x{slow['cpu_s'] / fast['cpu_s']:.1f})"
    return txt


def summary(case_out):
    """Per criterion: the fastest setting of each group and its time ratio to the
    fastest pidjax setting (same run, same machine)."""
    rows = case_out["rows"]
    lines, table = [], {}
    for key, bound in CRITERIA:
        best = {g: _best(rows, p, key, bound) for g, p in GROUPS}
        table[f"{key}<={bound:g}"] = {
            g: None
            if b is None
            else {k: b[k] for k in ("method", "setting", "wall_s", key)}
            for g, b in best.items()
        }
        pj = best["pidjax (any solver)"]
        parts = []
        for g, b in best.items():
            if b is None:
                parts.append(f"{g}: none")
                continue
            ratio = f", x{_ratios(b, pj)}" if pj and b is not pj else ""
            parts.append(f"{g}: {b['setting']} {b['wall_s']:.3f} s{ratio}")
            if g.startswith("pidjax (any"):
                parts[-1] = f"{g}: {b['method'][7:]} {b['setting']} {b['wall_s']:.3f} s"
        lines.append(f"{key} <= {bound:g}: " + "; ".join(parts))
    case_out["summary"] = table
    return lines


def _matched(case, rows):
    """The fastest pidjax run at least as accurate as the paper's own setting,
    by energy residual and by PS velocity error (the trajectory criterion:
    a coarse scheme can balance energy well and still be off the path)."""
    paper = next((r for r in rows if "(paper)" in r["setting"]), None)
    if paper is None:
        return []
    goal = 20 if case["granules"] == 1 else 10
    out = []
    for key, name in (("residual", "residual"), ("vel_err", "velocity error (0.2 s)")):
        bound = paper[key]
        pj = _best(rows, "pidjax", key, bound)
        if pj is None:
            out.append(
                f"{case['label']}: no pidjax setting matches the paper's {name} {bound:.1e}"
            )
            continue
        out.append(
            f"{case['label']}, matched {name} <= {bound:.1e} (the paper's scheme, "
            f"{paper['wall_s']:.3f} s): pidjax {pj['method'][7:]} {pj['setting']} "
            f"{pj['wall_s']:.3f} s, x{_ratios(paper, pj)} (goal x{goal})"
        )  # fmt: skip
    return out


def goal_check(results):
    """The speed goal: 1 granule, 10 s, residual <= 1e-8 in <= 0.04 s, >= 20x faster
    than the paper's scheme and than scipy's best."""
    lines = []
    for c in results["cases"]:
        case = c["case"]
        if case["F0"] < 5e3:
            continue
        rows = c["rows"]
        lines.extend(_matched(case, rows))
        if case["granules"] != 1:
            continue
        pj = _best(rows, "pidjax", "residual", GOAL_RES)
        lw = _best(rows, "pidjax lawson5", "residual", GOAL_RES)
        paper = next((r for r in rows if "(paper)" in r["setting"]), None)
        sp = _best(rows, "scipy", "residual", GOAL_RES)
        if pj is None:
            lines.append(f"{case['label']}: no pidjax setting reaches residual <= 1e-8")
            continue
        txt = (
            f"{case['label']}: fastest pidjax at residual <= {GOAL_RES:g} is "
            f"{pj['method']} {pj['setting']}, {pj['wall_s']:.3f} s "
            f"({'meets' if pj['wall_s'] <= GOAL_S else 'misses'} the {GOAL_S} s goal)"
        )
        if lw is not None and lw is not pj:
            txt += f"; the default lawson5 needs {lw['setting']}, {lw['wall_s']:.3f} s"
        if paper is not None:
            txt += (
                f"; the paper's scheme {paper['wall_s']:.3f} s (residual "
                f"{paper['residual']:.1e}): x{_ratios(paper, pj)}"
            )
        if sp is not None:
            txt += (
                f"; scipy's best {sp['method'][6:]} {sp['setting']} {sp['wall_s']:.3f} s: "
                f"x{_ratios(sp, pj)} (goal: x20)"
            )
        lines.append(txt)
    return lines


def write_markdown(path, results, meta):
    out = [
        "# Work-precision benchmark",
        "",
        "Generated by `python benchmarks/work_precision.py"
        + (" --smoke" if meta["smoke"] else "")
        + f"` on {meta['date']} ({meta['machine']}); jax {jax.__version__}, "
        f"numba {meta['numba']}, scipy {meta['scipy']}; medians of n >= "
        f"{meta['repeats']} timed runs after a first call (n: column; cheap runs get "
        f"more, up to 15 or 1.5 s); whole run {meta['total_s']:.0f} s. pidjax at "
        f"commit {meta.get('pidjax_commit', '?')} (sources sha256 "
        f"{meta.get('pidjax_sha', '?')}"
        + (
            "; pidjax sources on disk changed during the run: the run used the "
            "modules imported at its start, whose hash this is"
            if meta.get("pidjax_changed_during_run")
            else ""
        )
        + ").",
        "",
        "Errors against each case's reference (pidjax lawson5 at tol = 1e-13; where "
        "that fails, the next of pidjax dopri8 tol = 1e-13 and scipy DOP853 rtol = "
        "1e-13 on the independent model that succeeds), on 2 kHz samples: energy "
        "residual `max_t |E_in - (E_PS + E_PID + W_PS + W_vis + W_f)| / E_in`; PS "
        "velocity `max |z' - z'_ref| / max |z'_ref|` over the first 0.2 s; relative "
        "decay-time (`decay_time_ps`) and bandwidth (`bandwidth_ps`) errors. "
        "Compile s = first call minus the median (nonzero only where a function is "
        "first compiled). Steps: accepted (+ rejected); f evals where counted. "
        "`scipy` runs call the numba right-hand side through Python; "
        "`paper RK4` is the whole loop in numba (`benchmarks/_baselines.py`). "
        "n = timed runs behind the median. Floors: for the velocity, the "
        "reference's own error (another solver at a tight tol, e.g. dopri8 at "
        "1e-13, against the reference); for decay time "
        "and bandwidth, the larger of that and the spread over runs with F0 "
        "perturbed by relative +-1e-10, +-1e-9, +-1e-8 (chaos).",
        "",
        "## The speed goal",
        "",
        *[f"- {s}" for s in results["goal"]],
        "",
    ]
    for c in results["cases"]:
        case = c["case"]
        ref, chk, fl = c["reference"], c["reference_check"], c["floor"]
        out += [
            f"## {case['label']}",
            "",
            f"Reference {ref['label']}: residual {ref['residual']:.1e}, "
            f"decay time {ref['decay']:.5f} s, bandwidth {ref['bandwidth']:.5f} rad/s, "
            f"{_g(ref['impacts'], 'd')} impacts, {_g(ref['steps'], 'd')} steps"
            + "".join(f"; reference failed: {f}" for f in c.get("reference_failures", []))
            + f". Reference check {chk['label']}"
            + "".join(f" (after {f})" for f in c.get("reference_check_failures", []))
            + " differs by "
            f"{chk['vel_err']:.1e} (velocity), {chk['decay_err']:.1e} (decay), "
            f"{chk['bw_err']:.1e} (bandwidth). Chaos floor (F0 perturbed by "
            f"1e-10 ... 1e-8): velocity {fl['vel_err']:.1e}, decay time "
            f"{fl['decay_err']:.1e}, bandwidth {fl['bw_err']:.1e}. Errors below "
            f"{c['band']['vel_err']:.0e} (velocity), {c['band']['decay_err']:.0e} "
            f"(decay time), {c['band']['bw_err']:.0e} (bandwidth) are not meaningful.",
            "",
            HEADER,
            *[_fmt_row(r) for r in c["rows"]],
            "",
            *[f"- {s}" for s in c["summary_lines"]],
            "",
        ]
    out += ["## Physics cross-check (independent implementation vs pidjax)", ""]
    for k, d in results["crosscheck"].items():
        out.append(
            f"- `{k}` over the first {d['window_s']} s, against pidjax "
            f"{d.get('pidjax', 'lawson5 tol=1e-13')}"
            + "".join(f" (after {f})" for f in d.get("pidjax_failed", []))
            + ": "
            + "; ".join(
                f"{n}: velocity {v['vel_err']:.1e}, residual {v['residual']:.1e}"
                for n, v in d.items()
                if isinstance(v, dict)
            )
            + "; final ledger relative differences "
            + ", ".join(
                f"{n[:-9]} {v:.1e}" for n, v in d.items() if n.endswith("_rel_diff")
            )
        )
    out.append("")
    with open(path, "w") as fh:
        fh.write("\n".join(out))


STYLE = {
    "pidjax lawson5": ("C0", "o"),
    "pidjax lawson8": ("C7", "h"),
    "pidjax lawson85": ("C8", "p"),
    "pidjax dopri5": ("C1", "s"),
    "pidjax tsit5": ("C2", "^"),
    "pidjax dopri8": ("C3", "D"),
    "paper RK4 (numba)": ("k", "*"),
    "scipy DOP853": ("C4", "v"),
    "scipy LSODA": ("C5", "P"),
    "scipy Radau": ("C6", "X"),
}


def plot(path, results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    cases = results["cases"]
    measures = [
        ("residual", "energy residual"),
        ("vel_err", "velocity error, first 0.2 s"),
        ("decay_err", "decay-time error"),
        ("bw_err", "bandwidth error"),
    ]
    fig, axes = plt.subplots(
        len(measures),
        len(cases),
        figsize=(3.6 * len(cases), 2.9 * len(measures)),
        squeeze=False,
        sharex="col",
    )
    for j, c in enumerate(cases):
        rows = c["rows"]
        for i, (key, label) in enumerate(measures):
            ax = axes[i][j]
            for method, (col, mk) in STYLE.items():
                rs = [r for r in rows if r["method"] == method]
                if not rs:
                    continue
                x = [r["wall_s"] for r in rs]
                y = [max(r[key], 1e-17) if math.isfinite(r[key]) else np.nan for r in rs]
                ax.plot(x, y, color=col, marker=mk, ms=5, lw=1, label=method)
                for r, xx, yy in zip(rs, x, y):
                    if "(paper)" in r["setting"]:
                        ax.plot(xx, yy, "o", mfc="none", mec="r", ms=12)
            fl = c["band"].get(key)
            if fl is not None and math.isfinite(fl) and fl > 0:
                ax.axhspan(1e-17, fl, color="0.85", zorder=0, label="floor (chaos / ref.)")
            if (
                key == "residual"
                and c["case"]["key"].startswith("g1")
                and c["case"]["F0"] >= 5e3
            ):
                ax.axhline(GOAL_RES, color="r", ls=":", lw=1)
                ax.axvline(GOAL_S, color="r", ls=":", lw=1)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.yaxis.set_minor_formatter(NullFormatter())
            ys = [r[key] for r in rows if math.isfinite(r[key]) and r[key] > 0]
            if fl is not None and math.isfinite(fl) and fl > 0:
                ys.append(fl)
            if ys:
                ax.set_ylim(min(ys) / 5, max(ys) * 5)
            ax.grid(True, which="major", lw=0.3)
            if j == 0:
                ax.set_ylabel(label)
            if i == 0:
                ax.set_title(c["case"]["label"], fontsize=9)
            if i == len(measures) - 1:
                ax.set_xlabel("median wall time [s]")
    h, lab = axes[0][0].get_legend_handles_labels()
    for ax in axes.ravel():
        hh, ll = ax.get_legend_handles_labels()
        for a, b in zip(hh, ll):
            if b not in lab:
                h.append(a)
                lab.append(b)
    fig.legend(h, lab, loc="lower center", ncol=min(len(lab), 9), fontsize=8)
    fig.suptitle(
        "pidjax vs the paper's RK4 (numba) and scipy: error against median wall time\n"
        "red ring: the paper's dt1 = 2e-5 s, dt2 = 3e-8 s; red dotted: the speed goal "
        "(residual 1e-8 in 0.04 s); grey: floor (chaos / reference)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.04, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="short horizons, few settings")
    ap.add_argument("--out", default=None, help="output folder (default docs/)")
    ap.add_argument("--repeats", type=int, default=None, help="timed runs (default 3)")
    ap.add_argument(
        "--from-json", default=None, help="rewrite the table and figure from a saved run"
    )
    args = ap.parse_args(argv)
    if args.from_json:
        with open(args.from_json) as fh:
            results = json.load(fh)
        for c in results["cases"]:
            c["summary_lines"] = summary(c)
        results["goal"] = goal_check(results)
        out_dir = args.out or os.path.dirname(os.path.abspath(args.from_json))
        os.makedirs(out_dir, exist_ok=True)
        name = os.path.splitext(os.path.basename(args.from_json))[0]
        write_markdown(os.path.join(out_dir, name + ".md"), results, results["meta"])
        plot(os.path.join(out_dir, name + ".png"), results)
        return
    # Radau's finite-difference Jacobian overflows inside stiff contacts; the
    # run's failure or error is recorded in the table, the warnings add nothing.
    warnings.filterwarnings("ignore", category=RuntimeWarning, module="scipy")
    t_start = time.perf_counter()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out_dir = args.out or os.path.join(root, "docs")
    os.makedirs(out_dir, exist_ok=True)
    repeats = args.repeats or (1 if args.smoke else 3)
    cases = SMOKE_CASES if args.smoke else FULL_CASES
    settings = dict(SMOKE_SETTINGS if args.smoke else FULL_SETTINGS)
    settings["perturb"] = (-1e-9, 1e-9) if args.smoke else PERTURB
    global MAX_STEPS
    MAX_STEPS = 50_000 if args.smoke else MAX_STEPS

    def log(s):
        print(s, flush=True)

    log(HEADER)
    results = {"cases": [run_case(c, settings, repeats, log) for c in cases]}
    for c in results["cases"]:
        c["summary_lines"] = summary(c)
    results["goal"] = goal_check(results)
    results["crosscheck"] = crosscheck(log)
    import numba
    import scipy

    meta = {
        "smoke": args.smoke,
        "repeats": repeats,
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{os.cpu_count()} CPU cores",
        "numba": numba.__version__,
        "scipy": scipy.__version__,
        "total_s": time.perf_counter() - t_start,
        "pidjax_commit": SOURCE_AT_IMPORT[0],
        "pidjax_sha": SOURCE_AT_IMPORT[1],
        "pidjax_changed_during_run": _source_stamp()[1] != SOURCE_AT_IMPORT[1],
    }
    results["meta"] = meta
    name = "work_precision_smoke" if args.smoke and args.out is None else "work_precision"
    write_markdown(os.path.join(out_dir, name + ".md"), results, meta)
    plot(os.path.join(out_dir, name + ".png"), results)
    with open(os.path.join(out_dir, name + ".json"), "w") as fh:
        json.dump(results, fh, indent=1, default=float)
    log("")
    with open(os.path.join(out_dir, name + ".md")) as fh:
        log(fh.read())
    log(f"total {time.perf_counter() - t_start:.1f} s")


if __name__ == "__main__":
    main()
