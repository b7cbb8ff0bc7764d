"""Container design study: 3 granules at F0 = 5 kN, grid vs optimizer.

The paper's optimum: docs/paper_reading.md#what-the-paper-reports.

Maximizes the smoothed eventual PID dissipation r_pid [%] and, separately, the
smoothed PS bandwidth bandwidth_ps [rad/s] over d0 (dv at the paper's 11.4 mm),
then over (d0, dv). The objective is `pidjax.smoothed_objective`: the mean of
the measure over designs log-normally scattered by sigma around the design
(antithetic pairs, common random numbers across the grid). The brute-force
grid evaluates it with `samples` runs per point; the optimizer
(`pidjax.optimize_container`, Adam on the box-mapped variables, score
gradients from `pairs` antithetic pairs per step) starts from three designs
and may spend at most 25 % of the grid's runs per start. Every run is
counted: grid points x samples, optimizer steps x 2 pairs x chains. The
optimizer's final designs and the grid's best design are re-measured with the
grid's own estimator (`verify` fresh runs each, an independent seed, the
same perturbations at every design), counted separately as verification.

Continuation in the smoothing (`sigma_schedule` of `optimize_container`):
each optimizer holds a larger scatter `sigma_start` for the first `hold`
fraction of its steps, shrinks it geometrically to sigma = 0.15 by the
`decay_end` fraction, and spends the remaining steps, hence the averaged
answer, at sigma = 0.15: the objective J the grid evaluates. A wider smoothing
early sees further (the gradient's signal grows with sigma, its noise falls
as 1 / sigma) and flattens the secondary maxima and flat regions where
constant-sigma starts stalled (docs/design.md).

The optimizer seeds (`seed0` + start index) are held out: the settings were
chosen in development runs with seeds 7-9, 17-19, 57-59 and 67-69.

python studies/optimize_clearance.py            # full study (~6 min, 2 shared cores)
python studies/optimize_clearance.py --smoke    # tiny version (tests, < 60 s)
python studies/optimize_clearance.py --seed0 37 --out DIR  # a replicate, other seeds
python studies/optimize_clearance.py --preset resolved --out DIR  # ~21 min
python studies/optimize_clearance.py --preset chains --out DIR --seed0 77  # ~21 min

The `chains` preset runs two chains per start over d0 (`optimize_container`'s
`chains`, `spread`: the answer the chain with the better last steps) and
changes momentum, rate and continuation (CHAINS below); its seeds 77-79,
87-89 and 97-99 are held out from the development runs (seeds 7, 17, 57,
67) that chose them.

Writes docs/figures/optimize_clearance.png and docs/optimize_clearance.json
(or --out DIR), and prints a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

import pidjax  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OBJECTIVES = {"r_pid": "r_pid [%]", "bandwidth_ps": "bandwidth_ps [rad/s]"}
PAPER = {"d0": 7.0e-3, "dv": 11.4e-3}  # Table 4, 3 granules (pidjax._paper)

FULL = dict(
    t_end=5.0,  # converged: 5 -> 10 s moves r_pid by < 0.1 points, bandwidth by < 0.3 %
    tol=1e-6,  # energy residual ~1e-4; J checked against tol 1e-9 (tolerance_check)
    sigma=0.15,  # gradient SNR grows with sigma; 15 % is a design tolerance
    box={"d0": (2e-3, 25e-3), "dv": (2e-3, 25e-3)},  # d0 e^(4 sigma) < 2R: a stack
    grid1=12,
    samples1=32,
    grid2=6,
    samples2=16,
    steps1=24,
    pairs1=2,
    steps2=18,
    pairs2=4,
    lr1=0.25,  # Adam's rate on log p, cosine-decayed to a tenth over the steps
    lr2=0.35,
    b1_1=0.9,  # Adam's momentum (optax's default)
    b1_2=0.9,
    # Continuation: sigma_start for the first `hold` fraction of the steps,
    # geometric decay to sigma by the `decay_end` fraction, sigma after that.
    # d0: 0.3 -> 0.15 over steps 0-12, steps 12-23 at 0.15; (d0, dv): 0.5 up to
    # step 7, -> 0.15 by step 14, steps 14-17 at 0.15 (docs/design.md: chosen on
    # development runs with seeds 7-9, 17-19, 57-59 and 67-69).
    sigma_start1=0.3,
    hold1=0.0,
    decay_end1=0.5,
    sigma_start2=0.5,
    hold2=0.4,
    decay_end2=0.75,
    chains1=1,  # independent chains per start (optimize_container(chains=...))
    chains2=1,
    spread1=0.0,  # their starts: the start scaled by exp(+-spread) (optimize_container)
    spread2=0.0,
    average=8,  # the answer: geometric mean of the last 8 iterates
    verify=256,  # fresh runs per design for the comparison (counted apart)
    seed0=27,  # optimizer seeds 27, 28, 29: held out from the development runs
    starts1=[[2.5e-3], [7.0e-3], [20e-3]],
    starts2=[[2.5e-3, 20e-3], [7.0e-3, 11.4e-3], [20e-3, 3e-3]],
    tol_check=32,
)
# A grid sized to resolve the 2 % criterion, and optimizers with 25 % of it.
# One run's measure scatters by ~16 % of J (r_pid) and ~30 % (bandwidth_ps)
# over the design tolerance (docs/design.md), so FULL's 32 runs per point
# carry a standard error of 2-4.4 % of J: the grid cannot say which of its
# points is best to 2 %, nor can 256 verification runs say whether an answer
# is within 2 % of it. Here 512 runs per point (d0) and 128 (d0, dv) bring
# the grid's standard error to 0.5-1.7 % of J (d0) and 0.7 % / 2.2 % at the
# best point ((d0, dv), r_pid / bandwidth_ps), and 1024 verification runs
# per design resolve a ratio to 0.2-1.6 % (measured, docs/design.md). The
# optimizer settings are FULL's, scaled a priori (not tuned on any run of
# this preset): 2x the steps, 8x (d0) and 4x ((d0, dv)) the antithetic pairs
# per step, so 48 x 32 = 1536 = 25 % of 12 x 512 and 36 x 32 = 1152 = 25 %
# of 36 x 128; the answer averages the last third of the iterates (16), as
# FULL's 8 of 24; the continuation keeps its fractions of the steps.
RESOLVED = dict(
    FULL,
    samples1=512,
    samples2=128,
    steps1=48,
    pairs1=16,
    steps2=36,
    pairs2=16,
    average=16,
    verify=1024,
)
# RESOLVED's grid, budget and verification, with its optimizers' two failure
# modes addressed (docs/design.md, "Leaving a basin"):
# - over d0, J is bimodal (the peak at 12.6 mm, a secondary maximum on the
#   25-mm wall behind a valley at 19.9 mm), and Adam's momentum (0.9) carried
#   full-rate steps over the peak into the wall's basin: momentum 0.5 (it
#   turns within ~2 steps of the gradient's reversal); a narrower early
#   smoothing (0.2, not 0.3: at 0.3 the smoothed J rises towards the wall
#   past the peak); and two chains of 8 pairs each (the same runs per step)
#   started at the start scaled by exp(-+0.3), so that a start in the valley
#   has a chain on either side of it, the answer the chain whose last
#   `average` step values are higher;
# - over (d0, dv), the bandwidth's ridge rises slowly towards the wall: a
#   higher rate (0.5, not 0.35), and the wide smoothing held for 20 % of the
#   steps and shrunk by half of them (not 40 % and 75 %), so that more steps
#   climb the ridge at the final sigma.
# Chosen on development seeds 7, 17, 57, 67 (+0, +1, +2 per start) and
# checked on held-out seeds 77, 87, 97.
CHAINS = dict(
    RESOLVED,
    pairs1=8,
    chains1=2,
    spread1=0.3,
    b1_1=0.5,
    sigma_start1=0.2,
    lr2=0.5,
    hold2=0.2,
    decay_end2=0.5,
    seed0=77,  # held out (also 87, 97)
)
PRESETS = {"full": FULL, "resolved": RESOLVED, "chains": CHAINS}
SMOKE = dict(
    FULL,
    t_end=0.5,
    grid1=3,
    samples1=4,
    grid2=2,
    samples2=4,
    steps1=2,
    pairs1=2,
    steps2=2,
    pairs2=2,
    chains2=2,  # the multi-chain path, exercised by the smoke test
    average=1,
    verify=4,
    tol_check=0,
)


def budget(cfg):
    """Runs (grid, one optimizer start) of the d0 and the (d0, dv) studies [-]."""
    grid = (cfg["grid1"] * cfg["samples1"], cfg["grid2"] ** 2 * cfg["samples2"])
    opt = tuple(cfg[f"steps{i}"] * 2 * cfg[f"pairs{i}"] * cfg[f"chains{i}"] for i in (1, 2))
    return grid, opt


def _grid(cfg, params):
    axes = [
        np.geomspace(*cfg["box"][p], cfg["grid1" if len(params) == 1 else "grid2"])
        for p in params
    ]
    mesh = np.meshgrid(*axes, indexing="ij")
    return axes, np.stack([m.ravel() for m in mesh], axis=1)


def study(cfg, params, objectives, run_kw, log):
    """Grid + optimizer runs for one parameter set; returns a JSON-able record."""
    one = len(params) == 1
    samples = cfg["samples1" if one else "samples2"]
    steps, pairs = (cfg["steps1"], cfg["pairs1"]) if one else (cfg["steps2"], cfg["pairs2"])
    chains = cfg["chains1" if one else "chains2"]
    spread = cfg["spread1" if one else "spread2"]
    lr = cfg["lr1" if one else "lr2"]
    b1 = cfg["b1_1" if one else "b1_2"]
    schedule = sigma_schedule(cfg, steps, one)
    starts = cfg["starts1" if one else "starts2"]
    fixed = {} if "dv" in params else {"dv": PAPER["dv"]}
    chunk = 2 * cfg["pairs2"]
    axes, designs = _grid(cfg, params)
    t = time.perf_counter()
    # One set of grid runs serves both objectives: a run yields every measure.
    grid = _grid_all(designs, params, objectives, samples, fixed, chunk, cfg, run_kw)
    grid_time = time.perf_counter() - t
    n_grid = designs.shape[0] * samples
    log(f"{params}: grid {designs.shape[0]} points x {samples} runs in {grid_time:.0f} s")
    rec = {
        "params": list(params),
        "fixed": fixed,
        "axes": [a.tolist() for a in axes],
        "designs": designs.tolist(),
        "grid_simulations": n_grid,
        "grid_wall_s": grid_time,
        "objectives": {},
    }
    for name in objectives:
        value, se = grid[name]["value"], grid[name]["se"]
        best = int(np.nanargmax(value))
        runs = []
        for k, start in enumerate(starts):
            t = time.perf_counter()
            h = pidjax.optimize_container(
                3, objective=name, params=params, F0=5e3, steps=steps, pairs=pairs,
                start=start, bounds=[cfg["box"][p] for p in params], fixed=fixed,
                sigma=cfg["sigma"], sigma_schedule=schedule, seed=cfg["seed0"] + k,
                optimizer=optax.adam(optax.cosine_decay_schedule(lr, steps, 0.1), b1=b1),
                chains=chains, spread=spread, select_last=cfg["average"],
                progress=False, **run_kw,
            )  # fmt: skip
            runs.append((h, time.perf_counter() - t))
        finals = np.array([h.averaged(cfg["average"]) for h, _ in runs])
        # Verification: fresh runs (an independent seed) at the grid's best design
        # and at the optimizer's answers, so that neither value carries the
        # selection bias of a maximum over noisy estimates.
        check = np.concatenate([designs[best][None], finals])
        ver = _grid_all(
            check, params, [name], cfg["verify"], fixed, chunk, cfg, run_kw, seed=2
        )[name]
        ref, ref_se = float(ver["value"][0]), float(ver["se"][0])
        ref_pairs = ver["pairs"][0]
        out = {
            "grid_value": value.tolist(),
            "grid_se": se.tolist(),
            "grid_best_design": designs[best].tolist(),
            "grid_best_value": float(value[best]),
            "grid_best_se": float(se[best]),
            "grid_best_verified": ref,
            "grid_best_verified_se": ref_se,
            "runs": [],
        }
        for (h, wall), fin, v, s, vp in zip(
            runs, finals, ver["value"][1:], ver["se"][1:], ver["pairs"][1:]
        ):
            sims = int(h.simulations[-1])
            out["runs"].append(
                {
                    "start": h.settings["start"],
                    "final": fin.tolist(),
                    "final_value": float(v),
                    "final_se": float(s),
                    "ratio_to_grid_best": float(v / ref),
                    "ratio_se": float(np.hypot(s / ref, v * ref_se / ref**2)),
                    "ratio_se_paired": _paired_ratio_se(vp, ref_pairs),
                    "within_2pct": bool(v >= 0.98 * ref),
                    "ratio_to_grid_max_raw": float(v / value[best]),
                    "simulations": sims,
                    "fraction_of_grid": sims / n_grid,
                    "verification_simulations": cfg["verify"],
                    "failed": int(h.failed[-1]),
                    "chains": h.settings["chains"],
                    "selected": h.selected,
                    "chain_finals": [c["final"].tolist() for c in h.chains or []],
                    "chain_scores": [c["score"] for c in h.chains or []],
                    "wall_s": wall,
                    "history": h.to_dict(),
                }
            )
            start_mm = np.round(np.array(h.settings["start"]) * 1e3, 2).tolist()
            tail = ""
            if h.chains is not None:
                tail = (
                    "; chains (final mm, score): "
                    + ", ".join(
                        f"({np.round(c['final'] * 1e3, 1).tolist()}, {c['score']:.3f})"
                        for c in h.chains
                    )
                    + f", selected {h.selected}"
                )
            log(
                f"  {name}: start {start_mm} mm -> "
                f"{np.round(fin * 1e3, 2).tolist()} mm, J = {v:.3f} +- {s:.3f} "
                f"(grid best {value[best]:.3f} +- {se[best]:.3f}, verified "
                f"{ref:.3f} +- {ref_se:.3f}, at "
                f"{np.round(designs[best] * 1e3, 2).tolist()} mm), {sims} runs "
                f"= {100 * sims / n_grid:.0f} % of the grid, {wall:.0f} s; ratio "
                f"{v / ref:.3f} +- {out['runs'][-1]['ratio_se_paired']:.3f}{tail}"
            )
        rec["objectives"][name] = out
    return rec


def sigma_schedule(cfg, steps, one):
    """Continuation: the smoothing scatter per optimizer step [-] (module docstring)."""
    s0, s1 = cfg["sigma_start1" if one else "sigma_start2"], cfg["sigma"]
    a = cfg["hold1" if one else "hold2"] * steps
    b = cfg["decay_end1" if one else "decay_end2"] * steps
    x = np.clip((np.arange(steps) - a) / max(b - a, 1e-9), 0.0, 1.0)
    return (s0 * (s1 / s0) ** x).tolist()


def _paired_ratio_se(a, b):
    """Standard error [-] of mean(a) / mean(b) from per-pair means a, b (same
    perturbations, so their covariance enters: the delta method)."""
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = a.size
    if n < 2:
        return float("nan")
    r = a.mean() / b.mean()
    c = np.cov(a, b)
    var = (c[0, 0] + r**2 * c[1, 1] - 2 * r * c[0, 1]) / n
    return float(np.sqrt(max(var, 0.0)) / abs(b.mean()))


def _grid_all(designs, params, names, samples, fixed, chunk, cfg, run_kw, seed=1):
    """`smoothed_objective` for several measures from one set of runs."""
    store = {}

    def all_measures(out):
        store.setdefault("outs", []).append({k: out[k] for k in names})
        return out[names[0]]

    J = pidjax.smoothed_objective(
        3, designs, objective=all_measures, params=params, F0=5e3, sigma=cfg["sigma"],
        samples=samples, seed=seed, fixed=fixed, chunk=chunk, **run_kw,
    )  # fmt: skip
    G = designs.shape[0]
    res = {}
    for k in names:
        vals = np.concatenate([o[k] for o in store["outs"]]).reshape(G, samples)
        vals = np.where(np.isfinite(J["values"]), vals, np.nan)
        pair = 0.5 * (vals[:, : samples // 2] + vals[:, samples // 2 :])
        res[k] = {
            "pairs": pair,
            "value": np.nanmean(pair, axis=1),
            "se": np.nanstd(pair, axis=1, ddof=1) / np.sqrt(np.sum(np.isfinite(pair), 1)),
        }
    return res


def tolerance_check(cfg, run_kw, log):
    """The smoothed objective at the paper's design with tol 1e-7 and 1e-9."""
    res = {}
    for tol in (run_kw["tol"], 1e-9):
        J = _grid_all(
            np.array([[PAPER["d0"], PAPER["dv"]]]), ("d0", "dv"), list(OBJECTIVES),
            cfg["tol_check"], {}, 2 * cfg["pairs2"], cfg, {**run_kw, "tol": tol},
        )  # fmt: skip
        res[f"{tol:g}"] = {
            k: [float(v["value"][0]), float(v["se"][0])] for k, v in J.items()
        }
        log(
            f"tol {tol:g}: "
            + ", ".join(f"{k} {v[0]:.3f} +- {v[1]:.3f}" for k, v in res[f"{tol:g}"].items())
        )
    return res


def _mm_ticks(axis):
    """Plain millimetre labels on a log axis."""
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    axis.set_major_locator(FixedLocator([2, 3, 5, 7, 10, 15, 20, 30]))
    axis.set_major_formatter(ScalarFormatter())
    axis.set_minor_formatter(NullFormatter())


def figure(records, path, rec_sigma):
    """Grid J and the optimizer paths; open markers: steps at a wider sigma."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 9), constrained_layout=True)
    colors = ["C1", "C2", "C3"]
    for col, name in enumerate(OBJECTIVES):
        for row, rec in enumerate(records):
            ax = axes[row, col]
            o = rec["objectives"][name]
            val, se = np.array(o["grid_value"]), np.array(o["grid_se"])
            if len(rec["params"]) == 1:
                x = np.array(rec["axes"][0]) * 1e3
                ax.fill_between(
                    x, val - 2 * se, val + 2 * se, color="0.85", label="grid +-2 SE"
                )
                ax.plot(x, val, "k.-", label="grid J")
                for k, run in enumerate(o["runs"]):
                    h = run["history"]
                    d = np.array(h["design"])[:, 0] * 1e3
                    val_h = np.array(h["value"], dtype=float)
                    # The study's start: a chain of a spread start began beside it.
                    tag = " (best chain)" if run.get("chain_finals") else ""
                    lab = f"Adam from {run['start'][0] * 1e3:.1f} mm{tag}"
                    ax.plot(d, val_h, "-", lw=0.8, color=colors[k], label=lab)
                    wide = np.array(h["sigma"]) > rec_sigma * (1 + 1e-9)
                    ax.plot(d[wide], val_h[wide], "o", ms=3, mfc="none", color=colors[k])
                    ax.plot(d[~wide], val_h[~wide], "o", ms=3, color=colors[k])
                    ax.plot(run["final"][0] * 1e3, run["final_value"], "*", ms=12,
                            color=colors[k], mec="k", clip_on=False)  # fmt: skip
                ax.axvline(
                    PAPER["d0"] * 1e3, color="0.5", ls="--", lw=0.8, label="paper d0"
                )
                ax.set_xscale("log")
                _mm_ticks(ax.xaxis)
                ax.set_xlabel("d0 [mm] (dv = 11.4 mm)")
                ax.set_ylabel(f"smoothed {OBJECTIVES[name]}")
                ax.legend(fontsize=7)
            else:
                x, y = (np.array(a) * 1e3 for a in rec["axes"])
                Z = val.reshape(len(x), len(y)).T
                cs = ax.contourf(x, y, Z, levels=14, cmap="viridis")
                fig.colorbar(cs, ax=ax, label=f"smoothed {OBJECTIVES[name]}")
                for k, run in enumerate(o["runs"]):
                    d = np.array(run["history"]["design"]) * 1e3
                    wide = np.array(run["history"]["sigma"]) > rec_sigma * (1 + 1e-9)
                    ax.plot(d[:, 0], d[:, 1], "-", lw=1, color=colors[k])
                    ax.plot(d[wide, 0], d[wide, 1], "o", ms=3, mfc="none", color=colors[k])
                    ax.plot(d[~wide, 0], d[~wide, 1], "o", ms=3, color=colors[k], mec="w")
                    ax.plot(
                        *(np.array(run["final"]) * 1e3),
                        "*",
                        ms=13,
                        color=colors[k],
                        mec="k",
                        clip_on=False,  # answers on the box wall: the marker whole
                    )
                bd = np.array(o["grid_best_design"]) * 1e3
                ax.plot(
                    *bd, "wX", ms=10, mec="k", label="grid best", clip_on=False, zorder=5
                )
                ax.plot(
                    PAPER["d0"] * 1e3, PAPER["dv"] * 1e3, "ws", ms=8, mec="k", label="paper"
                )
                ax.set_xscale("log")
                ax.set_yscale("log")
                _mm_ticks(ax.xaxis)
                _mm_ticks(ax.yaxis)
                ax.set_xlabel("d0 [mm]")
                ax.set_ylabel("dv [mm]")
                ax.legend(fontsize=7, loc="upper right")
            n_opt = o["runs"][0]["simulations"]
            ax.set_title(
                f"{name}: grid {rec['grid_simulations']} runs, "
                f"optimizer {n_opt} runs/start",
                fontsize=9,
            )
    fig.suptitle(
        f"3 granules, F0 = 5 kN: smoothed objective (grid, sigma = {rec_sigma:g}) and "
        "Adam paths (open: continuation steps at a wider sigma)"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny, fast version (tests)")
    ap.add_argument("--out", default=None, help="output directory (default docs/)")
    ap.add_argument(
        "--seed0", type=int, default=None,
        help="first optimizer seed (default 27; a replicate of the study with others)",
    )  # fmt: skip
    ap.add_argument(
        "--preset", choices=sorted(PRESETS), default="full",
        help="full: the committed study (~6 min); resolved: a grid that resolves "
        "the 2 %% criterion and optimizers with 25 %% of it (~21 min)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    cfg = SMOKE if args.smoke else PRESETS[args.preset]
    if args.seed0 is not None:
        cfg = dict(cfg, seed0=args.seed0)
    out = Path(args.out) if args.out else ROOT / "docs"
    fig_path = (out if args.out else out / "figures") / "optimize_clearance.png"
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    run_kw = {"t_end": cfg["t_end"], "tol": cfg["tol"]}
    t = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for params in (("d0",), ("d0", "dv")):
        records.append(study(cfg, params, list(OBJECTIVES), run_kw, log))
        partial = {"settings": cfg, "studies": records}
        (out / "optimize_clearance.partial.json").write_text(json.dumps(partial, indent=1))
    checks = tolerance_check(cfg, run_kw, log) if cfg["tol_check"] else {}
    figure(records, fig_path, cfg["sigma"])
    result = {
        "settings": {k: v for k, v in cfg.items()},
        "studies": records,
        "tolerance_check": checks,
        "wall_s": time.perf_counter() - t,
        "paper_design": PAPER,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "optimize_clearance.json").write_text(json.dumps(result, indent=1))
    runs = [run for r in records for o in r["objectives"].values() for run in o["runs"]]
    summary = {
        "figure": str(fig_path),
        "wall_s": round(result["wall_s"], 1),
        "grid_simulations": [r["grid_simulations"] for r in records],
        "all_within_2pct": all(run["within_2pct"] for run in runs),
        "within_2pct": sum(run["within_2pct"] for run in runs),
        "starts": len(runs),
        "max_fraction_of_grid": max(run["fraction_of_grid"] for run in runs),
        "failed_runs": sum(run["failed"] for run in runs),
    }
    print(json.dumps(summary))
    return result


if __name__ == "__main__":
    main()
