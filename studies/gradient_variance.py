"""Which gradient estimator tracks the slope of the smoothed objective, and its variance.

The smoothed objective J(theta) = E[f(exp(theta + sigma eps))], theta = log d0,
f = r_pid [%] of one run at horizon T (`pidjax.smoothed_objective`). Three
estimates of dJ/dtheta [% per unit log d0], at each horizon T:

- FD: the central finite difference of J itself, (J(theta + h) - J(theta - h)) / 2h,
  each J from the same M perturbations (common random numbers): the reference.
- score: the antithetic Gaussian-smoothing estimator (`pidjax.smoothed_gradient`),
  K pairs, forward runs only.
- pathwise: the ensemble mean of df/dtheta = d0 df/dd0 at the same 2K designs,
  from forward-mode derivatives through the solve (`pidjax._gradients.measure_fn`,
  docs/gradients.md; one compilation for every horizon: t_end is traced).

Setting: 1 granule, Config 1, F0 = 5 kN, d0 = 0.4 mm, sigma = 0.05. Then the
unbiasedness table at converged horizons: score vs FD (and pathwise for
1 granule) for r_pid and bandwidth_ps, 1 granule (10 s) and 3 granules (5 s).

python studies/gradient_variance.py            # full (~10 min on 2 cores)
python studies/gradient_variance.py --smoke    # tiny (tests)

Writes docs/figures/gradient_variance.png and docs/gradient_variance.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import pidjax  # noqa: E402
from pidjax._gradients import measure_fn  # noqa: E402
from pidjax._integrate import SamplingWarning  # noqa: E402
from pidjax._optimize import _normals  # noqa: E402  (the designs of smoothed_gradient)

ROOT = Path(__file__).resolve().parent.parent
D0 = 4e-4  # Table 3, 1 granule [m]
N_SAMPLES = 64  # r_pid needs only the ledger's last value: one shape for every horizon

FULL = dict(
    horizons=[0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0],
    sigma=0.05,
    h=0.05,
    pairs=32,
    fd_samples=64,
    table_pairs=64,
    table_fd=128,
    table_path_pairs=16,
    table3_pairs=32,
    table3_fd=64,
)
SMOKE = dict(
    FULL,
    horizons=[0.02, 0.05],
    pairs=2,
    fd_samples=4,
    table_pairs=0,
)

_SCENE_FN = lambda d0: pidjax.paper_scene(1, 1, d0=d0)  # noqa: E731


@jax.jit
def _pathwise(d0, T):
    """r_pid(T), d r_pid / d d0 [%/m], ok, impacts of one run (forward mode)."""
    f = measure_fn(_SCENE_FN, F0=5e3, t_end=T, measures=["r_pid"], n_samples=N_SAMPLES)
    vals, tans, aux = jax.jvp(f, ({"d0": d0},), ({"d0": jnp.ones_like(d0)},), has_aux=True)
    return vals["r_pid"], tans["r_pid"], aux["ok"], aux["impacts"]


def _stats(per_pair):
    per_pair = np.asarray(per_pair, dtype=float)
    per_pair = per_pair[np.isfinite(per_pair)]
    n = per_pair.size
    return float(np.mean(per_pair)), float(np.std(per_pair, ddof=1) / np.sqrt(n)), n


def fd_slope(kind, design, *, name, params, sigma, h, samples, fixed=None, **kw):
    """Central difference of J along each parameter, common random numbers: (P,) x 2."""
    design = np.asarray(design, dtype=float)
    slopes, ses = [], []
    for i in range(design.size):
        step = np.zeros(design.size)
        step[i] = h
        pts = np.exp(np.log(design) + np.stack([step, -step]))
        J = pidjax.smoothed_objective(
            kind, pts, objective=name, params=params, sigma=sigma, samples=samples,
            seed=11, fixed=fixed, **kw,
        )  # fmt: skip
        d = (J["values"][0] - J["values"][1]) / (2 * h)  # per sample, same eps
        half = samples // 2
        m, se, _ = _stats(0.5 * (d[:half] + d[half:]))  # antithetic pair means
        slopes.append(m)
        ses.append(se)
    return np.array(slopes), np.array(ses)


def pathwise_pairs(theta, sigma, pairs, seed, T):
    """Pair means of df/dtheta at the designs of `smoothed_gradient` (same seed)."""
    eps = _normals(seed, (pairs, 1))[:, 0]
    d0s = np.exp(np.concatenate([theta + sigma * eps, theta - sigma * eps]))
    g, imp = [], []
    for d in d0s:
        _, dr, ok, n_imp = _pathwise(jnp.asarray(d), jnp.asarray(T))
        g.append(float(dr) * d if bool(ok) else np.nan)
        imp.append(float(n_imp))
    g = np.array(g)
    return 0.5 * (g[:pairs] + g[pairs:]), g, float(np.mean(imp))


def horizon_study(cfg, log):
    # r_pid needs only the ledger's last value, which the solver integrates on its
    # own steps: the coarse sampling (64 samples per horizon) does not touch it.
    warnings.filterwarnings("ignore", category=SamplingWarning)
    rows = []
    theta = np.log(D0)
    for T in cfg["horizons"]:
        t = time.perf_counter()
        run = dict(t_end=T, fs=(N_SAMPLES - 1) / T)  # one compiled shape for all T
        sc = pidjax.smoothed_gradient(
            1,
            [D0],
            objective="r_pid",
            sigma=cfg["sigma"],
            pairs=cfg["pairs"],
            seed=3,
            **run,
        )
        fd, fd_se = fd_slope(
            1, [D0], name="r_pid", params=("d0",), sigma=cfg["sigma"], h=cfg["h"],
            samples=cfg["fd_samples"], **run,
        )  # fmt: skip
        pw_pairs, pw_samples, impacts = pathwise_pairs(
            theta, cfg["sigma"], cfg["pairs"], 3, T
        )
        pw, pw_se, _ = _stats(pw_pairs)
        score_pp = sc["per_pair"][:, 0]
        row = {
            "T": T,
            "impacts": impacts,
            "J": sc["value"],
            "fd": float(fd[0]),
            "fd_se": float(fd_se[0]),
            "score": float(sc["grad"][0]),
            "score_se": float(sc["grad_se"][0]),
            "score_pair_std": float(np.std(score_pp, ddof=1)),
            "pathwise": pw,
            "pathwise_se": pw_se,
            "pathwise_pair_std": float(np.nanstd(pw_pairs, ddof=1)),
            "pathwise_max_abs": float(np.nanmax(np.abs(pw_samples))),
            "simulations": sc["simulations"] + 2 * cfg["fd_samples"] + 2 * cfg["pairs"],
            "wall_s": time.perf_counter() - t,
        }
        rows.append(row)
        log(
            f"T={T:5.2f} s impacts {impacts:5.1f}: "
            f"FD {row['fd']:.4g} +- {row['fd_se']:.2g}, "
            f"score {row['score']:.4g} +- {row['score_se']:.2g}, pathwise "
            f"{pw:.4g} +- {pw_se:.2g} ({row['wall_s']:.0f} s)"
        )
    return rows


def table(cfg, log):
    """Score (and pathwise) against FD of J at converged horizons."""
    out = []
    cases = [
        dict(kind=1, design=[D0], params=("d0",), sigma=cfg["sigma"], T=10.0, tol=1e-9,
             pairs=cfg["table_pairs"], fd=cfg["table_fd"], label="1 granule, Config 1"),
        dict(kind=3, design=[7e-3], params=("d0",), sigma=0.1, T=5.0, tol=1e-6,
             pairs=cfg["table3_pairs"], fd=cfg["table3_fd"],
             label="3 granules (dv = 11.4 mm)"),
    ]  # fmt: skip
    for c in cases:
        for name in ("r_pid", "bandwidth_ps"):
            t = time.perf_counter()
            kw = dict(t_end=c["T"], tol=c["tol"])
            sc = pidjax.smoothed_gradient(
                c["kind"], c["design"], objective=name, params=c["params"],
                sigma=c["sigma"], pairs=c["pairs"], seed=5, **kw,
            )  # fmt: skip
            fd, fd_se = fd_slope(
                c["kind"], c["design"], name=name, params=c["params"], sigma=c["sigma"],
                h=c["sigma"], samples=c["fd"], **kw,
            )  # fmt: skip
            row = {
                "case": c["label"],
                "measure": name,
                "T": c["T"],
                "sigma": c["sigma"],
                "design_m": c["design"],
                "J": sc["value"],
                "J_se": sc["value_se"],
                "fd": float(fd[0]),
                "fd_se": float(fd_se[0]),
                "score": float(sc["grad"][0]),
                "score_se": float(sc["grad_se"][0]),
                "z_score": float(
                    (sc["grad"][0] - fd[0]) / np.hypot(sc["grad_se"][0], fd_se[0])
                ),
                "simulations": sc["simulations"] + 2 * c["fd"],
            }
            if c["kind"] == 1 and name == "r_pid":
                pp, _, imp = pathwise_pairs(
                    np.log(D0), c["sigma"], cfg["table_path_pairs"], 5, c["T"]
                )
                pw, pw_se, _ = _stats(pp)
                row.update(
                    pathwise=pw,
                    pathwise_se=pw_se,
                    z_pathwise=float((pw - fd[0]) / np.hypot(pw_se, fd_se[0])),
                    impacts=imp,
                )
            row["wall_s"] = time.perf_counter() - t
            out.append(row)
            log(
                f"{c['label']}, {name}, T={c['T']} s: FD {row['fd']:.4g} +- "
                f"{row['fd_se']:.2g}, score {row['score']:.4g} +- {row['score_se']:.2g} "
                f"(z = {row['z_score']:.2f})"
                + (
                    f", pathwise {row['pathwise']:.3g} +- {row['pathwise_se']:.2g}"
                    if "pathwise" in row
                    else ""
                )  # fmt: skip
            )
    return out


def figure(rows, path):
    T = np.array([r["T"] for r in rows])
    imp = np.array([r["impacts"] for r in rows])
    get = lambda k: np.array([r[k] for r in rows])  # noqa: E731
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3), constrained_layout=True)
    ax = axes[0]
    fd, fd_se = get("fd"), get("fd_se")
    ax.fill_between(T, fd - 2 * fd_se, fd + 2 * fd_se, color="0.8", label="FD of J, +-2 SE")
    ax.plot(T, fd, "k-")
    ax.errorbar(T * 0.97, get("score"), 2 * get("score_se"), fmt="o", ms=4, capsize=2,
                label="score (antithetic)")  # fmt: skip
    pw, pw_se = get("pathwise"), get("pathwise_se")
    lo, hi = 2.5 * min(fd.min(), get("score").min(), -0.5), 1.5
    on = (pw - 2 * pw_se > lo) & (pw + 2 * pw_se < hi)
    ax.errorbar(T[on] * 1.03, pw[on], 2 * pw_se[on], fmt="s", ms=4, capsize=2,
                color="C3", label="pathwise (ensemble mean)")  # fmt: skip
    for t_off, v in zip(T[~on], pw[~on]):  # off scale: the value, printed at the edge
        y = hi if v > 0 else lo
        ax.plot(t_off * 1.03, y, "^" if v > 0 else "v", color="C3", ms=7)
        ax.annotate(
            f"pathwise {v:.1e}", (t_off, y), xytext=(-4, -12 if v > 0 else 6),
            textcoords="offset points", fontsize=7, color="C3", ha="right",
        )  # fmt: skip
    ax.set_ylim(lo, hi)
    ax.set_xscale("log")
    ax.set_xlabel("horizon T [s]")
    ax.set_ylabel("dJ/d log d0 [%]")
    ax.set_title("estimates of the smoothed slope (+-2 SE)", fontsize=10)
    ax.legend(fontsize=8, loc="lower left")
    for ax, x, xl in ((axes[1], T, "horizon T [s]"), (axes[2], imp, "impacts (mean)")):
        ax.loglog(x, get("score_pair_std"), "o-", label="score")
        ax.loglog(x, get("pathwise_pair_std"), "s-", color="C3", label="pathwise")
        ax.loglog(x, np.abs(fd) + 1e-300, "k--", lw=0.8, label="|FD slope|")
        ax.set_xlabel(xl)
        ax.set_ylabel("std of one pair's estimate [%]")
        ax.legend(fontsize=8)
    axes[1].set_title("variance against horizon", fontsize=10)
    axes[2].set_title("variance against impact count", fontsize=10)
    fig.suptitle(
        "1 granule, Config 1, F0 = 5 kN, d0 = 0.4 mm, sigma = 5 %: "
        "gradients of the smoothed r_pid(T)"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny, fast version (tests)")
    ap.add_argument("--replot", default=None, help="only redraw the figure from this JSON")
    ap.add_argument("--out", default=None, help="output directory (default docs/)")
    args = ap.parse_args(argv)
    cfg = SMOKE if args.smoke else FULL
    out = Path(args.out) if args.out else ROOT / "docs"
    fig_path = (out if args.out else out / "figures") / "gradient_variance.png"
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    if args.replot:
        figure(json.loads(Path(args.replot).read_text())["horizons"], fig_path)
        return None
    t = time.perf_counter()
    rows = horizon_study(cfg, log)
    figure(rows, fig_path)
    out.mkdir(parents=True, exist_ok=True)
    result = {"settings": cfg, "horizons": rows}
    (out / "gradient_variance.json").write_text(json.dumps(result, indent=1))
    result["table"] = table(cfg, log) if cfg["table_pairs"] else []
    result["wall_s"] = time.perf_counter() - t
    (out / "gradient_variance.json").write_text(json.dumps(result, indent=1))
    print(json.dumps({"figure": str(fig_path), "wall_s": round(result["wall_s"], 1)}))
    return result


if __name__ == "__main__":
    main()
