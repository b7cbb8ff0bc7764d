"""Time and memory of value-and-gradient of the metrics against a forward run.

For each case (1 granule Config 1 over 10 s, 3 granules over 1 s, 5 kN):

- `simulate`: `pidjax.simulate` + `metrics` (the production forward run);
- `simulate_ad`: the gradient-friendly solve (impulse formulation in 1D,
  event-tracking controller with 1e-4 entry steps) + `metrics`, values only;
- `fwd-1p`, `fwd-3p`: `measure_grad(mode="forward")` in 1 and 3 parameters;
- `rev-Nck`: `measure_grad(mode="reverse")`, 3 parameters, one measure
  (a single backward pass), N diffrax checkpoints.

Time: median of `--reps` runs after compilation (wall clock, CPU). Memory:
XLA's compile-time `memory_analysis()` of the jitted computation
(arguments + outputs + temporaries: what the buffers need), not the process
RSS. Prints a table; `--out` writes JSON.

    python benchmarks/bench_grad.py            # the table of docs/gradients.md
    python benchmarks/bench_grad.py --smoke    # tiny horizons (test_gradients.py)
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import pidjax  # noqa: E402
from pidjax._gradients import _measure_grad, _MeasureFn  # noqa: E402


def scene1(d0, E, alpha_n):
    return pidjax.paper_scene(1, 1, d0=d0, E=E, alpha_n=alpha_n)


def scene3(d0, dv, mu):
    return pidjax.paper_scene(3, 1, d0=d0, dv=dv, mu=mu)


CASES = {
    "1 granule": (scene1, {"d0": 4e-4, "E": 200e9, "alpha_n": 6.313e-3}),
    "3 granules": (scene3, {"d0": 7e-3, "dv": 11.4e-3, "mu": 0.099}),
}


HEAD = (
    f"{'case':11s} {'run':15s} {'steps':>7s} {'compile s':>9s} {'time s':>9s} "
    f"{'memory MiB':>10s} {'/ simulate':>10s} {'/ simulate_ad':>13s}"
)


class _Rows(list):
    """Rows of the table, printed as they come: `ratio` to the case's first row
    (`simulate`), `ratio_ad` to its second (`simulate_ad`)."""

    def append(self, r):
        r["ratio"] = r["time_s"] / (self[0]["time_s"] if self else r["time_s"])
        base_ad = self[1]["time_s"] if len(self) > 1 else r["time_s"]
        r["ratio_ad"] = r["time_s"] / base_ad if self else None  # JSON null
        super().append(r)
        ad = "" if r["ratio_ad"] is None else f"{r['ratio_ad']:.2f}"
        print(
            f"{r['case']:11s} {r['run']:15s} {r['steps']:7d} {r['compile_s']:9.1f} "
            f"{r['time_s']:9.4f} {r['mem_mib']:10.2f} {r['ratio']:10.2f} "
            f"{ad:>13s}",
            flush=True,
        )


def _compile(fn, *args):
    """(compiled, compile seconds, MiB of arguments + outputs + temporaries)."""
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t
    ma = compiled.memory_analysis()
    mib = float("nan")
    if ma is not None:
        mib = (
            ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes
        ) / 2**20
    return compiled, compile_s, mib


def _time(fn, reps):
    jax.block_until_ready(fn())  # warm-up
    runs = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t)
    return statistics.median(runs)


def bench_case(name, t_end, reps, F0=5e3, tol=1e-9, smoke=False):
    scene_fn, params = CASES[name]
    dtype = jnp.result_type(float)
    params = {k: jnp.asarray(v, dtype) for k, v in params.items()}
    rows = _Rows()

    def fwd_run(p):
        sol = pidjax.simulate(scene_fn(**p), F0=F0, t_end=t_end, tol=tol, throw=False)
        m = pidjax.metrics(sol)
        return m["r_pid"], m["bandwidth_ps"], sol.stats.steps

    def ad_run(p):
        sol = pidjax.simulate(
            scene_fn(**p), F0=F0, t_end=t_end, tol=tol, adjoint="forward", throw=False
        )
        m = pidjax.metrics(sol)
        return m["r_pid"], m["bandwidth_ps"], sol.stats.steps

    for label, f in (("simulate", fwd_run), ("simulate_ad", ad_run)):
        j, c, mib = _compile(f, params)
        t = _time(lambda j=j: j(params), reps)
        steps = int(j(params)[2])
        rows.append(dict(case=name, run=label, compile_s=c, time_s=t,
                         mem_mib=mib, steps=steps))  # fmt: skip

    def grad_row(label, names, mode, measures, checkpoints=None):
        p = {k: params[k] for k in names}
        fixed = {k: v for k, v in params.items() if k not in names}
        kw = dict(tol=tol)
        if checkpoints is not None:
            kw["checkpoints"] = checkpoints
        f = _MeasureFn(
            lambda **q: scene_fn(**q, **fixed), F0, float(t_end), measures, "energy",
            tuple(sorted(dict(kw, mode=mode).items())),
        )  # fmt: skip
        j, c, mib = _compile(lambda q: _measure_grad(f, q, mode), p)
        t = _time(lambda: j(p), reps)
        g = j(p)
        rows.append(dict(case=name, run=label, compile_s=c, time_s=t,
                         mem_mib=mib, steps=int(g.steps)))  # fmt: skip

    names = list(params)
    both = ("r_pid", "bandwidth_ps")
    grad_row("fwd-1p", names[:1], "forward", both)
    if not smoke:
        grad_row("fwd-3p", names, "forward", both)
    grad_row("rev-default-ck", names, "reverse", ("r_pid",))
    if not smoke:
        grad_row("rev-1000ck", names, "reverse", ("r_pid",), checkpoints=1000)
    return rows


def ablation(t_end=0.1, tol=1e-9, F0=5e3, d0=4e-4):
    """d r_pid / d d0 of 1 granule by formulation and step-end treatment vs FD.

    Central differences of each variant's own values, relative steps
    1e-3 .. 1e-9 by 10; the best-agreeing successive pair is the estimate.
    """
    import numpy as np

    variants = (
        ("standard, frozen grid", dict(formulation="standard", track_events=False)),
        ("impulse, frozen grid", dict(formulation="impulse", track_events=False)),
        ("impulse, tracking", dict(formulation="impulse", track_events=True)),
    )
    out = {}
    sf = lambda d0: pidjax.paper_scene(1, 1, d0=d0)  # noqa: E731
    for label, kw in variants:
        g = lambda x, kw=kw: pidjax.measure_grad(  # noqa: E731
            sf, {"d0": x}, F0=F0, t_end=t_end, measures=("r_pid",), tol=tol, **kw
        )
        g0 = g(d0)
        fd = []
        for e in range(3, 10):
            h = d0 * 10.0**-e
            fd.append(
                (float(g(d0 + h).values["r_pid"]) - float(g(d0 - h).values["r_pid"]))
                / (2 * h)
            )
        fd = np.array(fd)
        k = int(np.argmin(np.abs(np.diff(fd)) / np.abs(fd[1:])))
        out[label] = dict(
            pathwise=float(g0.grads["r_pid"]["d0"]), fd=fd.tolist(),
            fd_best=float(fd[k + 1]), steps=int(g0.steps), impacts=int(g0.impacts),
        )  # fmt: skip
        r = out[label]
        print(f"{label:24s} pathwise {r['pathwise']:12.5e}  FD {r['fd_best']:12.5e}  "
              f"rel.err {(r['pathwise'] - r['fd_best']) / abs(r['fd_best']):10.2e}  "
              f"steps {r['steps']}  impacts {r['impacts']}")  # fmt: skip
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny horizons, 1 rep")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", default=None, help="JSON output path")
    ap.add_argument("--t1", type=float, default=10.0, help="1-granule horizon [s]")
    ap.add_argument("--t3", type=float, default=1.0, help="3-granule horizon [s]")
    ap.add_argument("--ablation", action="store_true", help="formulation ablation only")
    a = ap.parse_args(argv)
    if a.ablation:
        res = ablation()
        if a.out:
            with open(a.out, "w") as fh:
                json.dump(res, fh, indent=1)
        return
    horizons = {"1 granule": a.t1, "3 granules": a.t3}
    reps = a.reps
    if a.smoke:
        horizons = {"1 granule": 0.02}
        reps = 1
    print(HEAD, flush=True)
    rows = []
    for name, t_end in horizons.items():
        rows += bench_case(name, t_end, reps, smoke=a.smoke)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(dict(horizons=horizons, reps=reps, rows=rows), fh, indent=1)


if __name__ == "__main__":
    main()
