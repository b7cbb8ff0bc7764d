# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 05 Design: choosing the clearance
#
# How large should the gap `d0` between the granule and the walls be? Too large,
# and the granule never touches the walls; too small, and it rides with the
# container. Because the dynamics is chaotic, a measure such as the PID's share
# of the dissipation `r_pid` jumps from one design to the next; the optimiser
# therefore works on its *smoothed* value `J(d0)`, the mean over designs scattered
# by a relative `sigma` around `d0`, estimated from a few runs per step with
# antithetic pairs, and moves `log d0` with optax's Adam inside a box.
#
# Small case: one granule (Table 3, Config 1) at F0 = 5 kN, maximising `r_pid`.
# About a minute on a 2-core CPU; `PIDJAX_SMOKE=1` for a tiny version; the key
# figure goes to `PIDJAX_FIG_DIR` (default `../docs/figures`).

# %%
import os
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # pidjax needs float64

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import pidjax  # noqa: E402
import pidjax.plotting  # noqa: E402

SMOKE = os.environ.get("PIDJAX_SMOKE") == "1"
FIG_DIR = Path(
    os.environ.get("PIDJAX_FIG_DIR", tempfile.gettempdir() if SMOKE else "../docs/figures")
)
T_END = 2.0 if SMOKE else 10.0  # horizon [s]
F0 = 5e3  # shock amplitude [N]
KIND = (1, 1)  # (granules, config) of paper_scene

# %% [markdown]
# ## The landscape: smoothed r_pid against the clearance
#
# Every design uses the same perturbations (common random numbers), so the curve
# is smooth where the underlying dynamics is not.

# %%
d0_grid = np.geomspace(0.05e-3, 1.6e-3, 3 if SMOKE else 12)  # [m]
land = pidjax.smoothed_objective(
    KIND, d0_grid[:, None], objective="r_pid", F0=F0, samples=2 if SMOKE else 8,
    t_end=T_END,
)  # fmt: skip
for d0, v, se in zip(d0_grid, land["value"], land["se"], strict=True):
    print(f"d0 = {1e3 * d0:6.3f} mm   J = {v:6.2f} +- {se:4.2f} %")

# %% [markdown]
# ## The optimiser, from the paper's clearance (0.4 mm)

# %%
hist = pidjax.optimize_container(
    KIND, objective="r_pid", params=("d0",), F0=F0, steps=2 if SMOKE else 25,
    pairs=1 if SMOKE else 4, verify=1 if SMOKE else 8, progress=False, t_end=T_END,
)  # fmt: skip
print(f"d0: {1e3 * hist.design[0, 0]:.3f} mm -> {1e3 * hist.final[0]:.3f} mm "
      f"after {len(hist.value)} steps, {int(hist.simulations[-1])} simulations, "
      f"{hist.wall_time_s:.1f} s")  # fmt: skip
print(f"J: {hist.value[0]:.2f} -> {hist.value[-1]:.2f} % (estimates at the first and "
      "last step's designs)")  # fmt: skip
print("failed simulations:", int(hist.failed[-1]))

# %% [markdown]
# The answer: `verify=8` re-measured J and its gradient at the final design with
# 16 fresh runs, and `convergence()` says whether the run has converged: no
# significant gradient (|z| <= 2) and a design that moved less than sigma over
# the last steps.

# %%
ans = hist.answer
print(f"answer: d0 = {1e3 * ans['design'][0]:.3f} mm, J = {ans['value']:.3f} "
      f"+- {ans['value_se']:.2g} % ({ans['simulations']} fresh runs)")  # fmt: skip
print(f"gradient there: {ans['grad'][0]:.3g} +- {ans['grad_se'][0]:.2g} % per unit ln d0")
print("verdict:", ans["convergence"]["verdict"])

# %%
fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
v, se = np.asarray(land["value"]), np.asarray(land["se"])
ax.fill_between(1e3 * d0_grid, v - 2 * se, v + 2 * se, color="0.85", label="±2 SE")
ax.plot(1e3 * d0_grid, v, "k-", lw=1, label="smoothed $r_{PID}$, grid")
path = ax.scatter(1e3 * hist.design[:, 0], hist.value, c=np.arange(len(hist.value)),
                  cmap="viridis", zorder=3, s=18, label="optimiser steps")  # fmt: skip
ax.errorbar(1e3 * hist.answer["design"][0], hist.answer["value"],
            yerr=2 * np.nan_to_num(hist.answer["value_se"]), fmt="*", ms=12, color="C3",
            mec="k", capsize=3, zorder=4, label="answer, re-measured ±2 SE")  # fmt: skip
fig.colorbar(path, ax=ax, label="optimiser step")
ax.axvline(0.4, color="C3", ls=":", lw=1, label="paper's d0 (Table 3)")
ax.set_xscale("log")
ax.set_xlabel("clearance $d_0$ [mm]")
ax.set_ylabel("$r_{PID}$ [%]")
ax.set_title(f"One granule, Config 1, F0 = {F0:g} N: clearance design", fontsize=10)
ax.legend(fontsize=8)
fig.savefig(FIG_DIR / "nb_05_design.png", dpi=150)

# %% [markdown]
# The optimiser's own record: the estimate per step, the design, the gradient.

# %%
fig = pidjax.plotting.design_history(hist)
