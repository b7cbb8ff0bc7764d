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
# # 02 Topologies: every one- and two-granule layout at one shock
#
# The paper's 1D PIDs start from different initial topologies: one granule
# centred or touching a wall (Configs 1-3, Table 3), two granules in six
# arrangements of the gaps between the walls and each other (Configs 1-6). At the
# same shock the topology decides whether the granules ever collide and how much
# energy they take. We run all nine side by side, then animate one of them: the
# granules (true radii) in the container, which moves with the PS.
#
# Under a minute on a 2-core CPU; `PIDJAX_SMOKE=1` for a tiny version;
# the key figure goes to `PIDJAX_FIG_DIR` (default `../docs/figures`).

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
F0 = 1e3  # shock amplitude [N]

# %% [markdown]
# ## All nine layouts

# %%
cases = [(1, c) for c in (1, 2, 3)] + [(2, c) for c in range(1, 7)]
runs = {}
for n, c in cases:
    sol = pidjax.simulate(pidjax.paper_scene(n, config=c), F0=F0, t_end=T_END)
    runs[n, c] = (sol, pidjax.metrics(sol))

print(f"F0 = {F0:g} N, {T_END:g} s")
print(f"{'granules':>8s} {'config':>6s} {'impacts':>8s} {'r_pid %':>8s} "
      f"{'bandwidth rad/s':>16s} {'decay s':>8s} {'T-B':>6s}")  # fmt: skip
for (n, c), (_sol, m) in runs.items():
    print(f"{n:8d} {c:6d} {int(m['impacts']):8d} {float(m['r_pid']):8.2f} "
          f"{float(m['bandwidth_ps']):16.4f} {float(m['decay_time_ps']):8.4f} "
          f"{float(m['tb_ps']):6.3f}")  # fmt: skip
print("linear PS (no PID): bandwidth C/M = 1.265 rad/s, decay M/C = 0.7905 s, T-B = 1")

# %% [markdown]
# PS velocity of each layout. Panels are labelled with the PID's share of the
# dissipation `r_pid` and the PS bandwidth.

# %%
fig, axes = plt.subplots(3, 3, figsize=(10, 6.5), sharex=True, sharey=True,
                         constrained_layout=True)  # fmt: skip
for ax, ((n, c), (sol, m)) in zip(axes.flat, runs.items(), strict=True):
    ax.plot(np.asarray(sol.ts), 1e3 * np.asarray(sol.z_dot), lw=0.5)
    ax.set_title(f"{n} granule{'s' if n > 1 else ''}, Config {c}: "
                 f"r_pid {float(m['r_pid']):.1f} %, "
                 f"{float(m['bandwidth_ps']):.3f} rad/s", fontsize=8)  # fmt: skip
for ax in axes[-1]:
    ax.set_xlabel("time [s]")
for ax in axes[:, 0]:
    ax.set_ylabel("z' [mm/s]")
fig.suptitle(f"PS velocity, every one- and two-granule topology, F0 = {F0:g} N")
fig.savefig(FIG_DIR / "nb_02_topologies.png", dpi=150)

# %% [markdown]
# ## The granules in the moving container
#
# Two granules, Config 5, over the first half second: the container's left wall
# sits at the PS displacement z(t); circles have the granules' true radii. The
# object shows itself as an animated GIF; `.save("pid.gif")` writes it, and
# `pidjax run --granules 2 --config 5 --F0 1e3 --animate pid.gif` does the same
# from the command line.

# %%
sol5 = runs[2, 5][0]
anim = pidjax.plotting.animate(
    sol5, t_span=(0.0, 0.5), max_frames=40 if SMOKE else 150, fps=15,
    title=f"2 granules, Config 5, F0 = {F0:g} N",
)  # fmt: skip
print(f"{len(anim)} frames, one every {int(np.diff(anim.frame_indices)[0])} samples")
anim  # noqa: B018 (the cell's value: shown as an animated GIF)
