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
# # 04 The energy ledger: where the input energy goes
#
# The shock puts `E_in` into the PS. At every instant it is either stored (PS
# energy `E_PS`; granule kinetic, rotational and contact energy `E_PID`) or has
# been dissipated by one of three mechanisms: the PS's viscous damping `W_PS`,
# the contact damping of the impacts `W_vis`, and friction between rough granules
# and walls `W_f` (2D only). `sol.ledger` holds each of these channels over time
# (Eq. 3-6), integrated with the motion so that they add up to `E_in`.
#
# We compare one granule (1D, Config 1) with the eight-granule 2D stack of Table 4
# at F0 = 5 kN. About a minute on a 2-core CPU; `PIDJAX_SMOKE=1` for a tiny
# version; the key figure goes to `PIDJAX_FIG_DIR` (default `../docs/figures`).

# %%
import os
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # pidjax needs float64

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import pidjax  # noqa: E402

SMOKE = os.environ.get("PIDJAX_SMOKE") == "1"
FIG_DIR = Path(
    os.environ.get("PIDJAX_FIG_DIR", tempfile.gettempdir() if SMOKE else "../docs/figures")
)
T_END = 2.0 if SMOKE else 10.0  # horizon [s]
F0 = 5e3  # shock amplitude [N]

# %%
sols = {
    "1 granule (1D)": pidjax.simulate(pidjax.paper_scene(1, config=1), F0=F0, t_end=T_END),
    "8 granules (2D)": pidjax.simulate(pidjax.paper_scene(8), F0=F0, t_end=T_END),
}
CHANNELS = [  # (ledger attribute, label): dissipated first, then stored
    ("W_PS", "dissipated: PS damping $W_{PS}$"),
    ("W_vis", "dissipated: contact damping $W_{vis}$"),
    ("W_f", "dissipated: friction $W_f$"),
    ("E_PS", "stored: PS $E_{PS}$"),
    ("E_PID", "stored: granules $E_{PID}$"),
]

# %% [markdown]
# ## The ledger over time, in % of the input energy

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4.3), sharey=True, layout="constrained")
for ax, (name, sol) in zip(axes, sols.items(), strict=True):
    led = sol.ledger
    E_in = float(led.E_in[-1])
    ts = np.asarray(sol.ts)
    shares = [100 * np.asarray(getattr(led, key)) / E_in for key, _ in CHANNELS]
    ax.stackplot(ts, shares, labels=[label for _, label in CHANNELS], alpha=0.85)
    ax.set_xscale("symlog", linthresh=0.01)
    ax.set_xlim(0, T_END)
    ax.set_ylim(0, 101)
    ax.set_xlabel("time [s] (linear below 10 ms, logarithmic above)")
    ax.set_title(f"{name}, F0 = {F0:g} N, E_in = {E_in:.3g} J", fontsize=10)
axes[0].set_ylabel("share of $E_{in}$ [%]")
handles, labels = axes[0].get_legend_handles_labels()
fig.legend(handles, labels, loc="outside lower center", ncols=5, fontsize=8)
fig.savefig(FIG_DIR / "nb_04_energy_ledger.png", dpi=150)

# %% [markdown]
# ## At the end of the record
#
# `r_pid` (Eq. 6) is the PID's share, `W_vis + W_f`; the balance residual is the
# largest mismatch of the five channels against `E_in` over the record.

# %%
print(f"{'':18s}" + "".join(f"{key:>9s}" for key, _ in CHANNELS)
      + f"{'r_pid':>9s}{'residual':>10s}")  # fmt: skip
for name, sol in sols.items():
    led = sol.ledger
    E_in = float(led.E_in[-1])
    shares = [100 * float(getattr(led, key)[-1]) / E_in for key, _ in CHANNELS]
    row = "".join(f"{x:8.2f}%" for x in shares)
    m = pidjax.metrics(sol)
    print(f"{name:18s}{row}{float(m['r_pid']):8.2f}%{float(m['energy_residual']):10.1e}")

# %% [markdown]
# When is the energy dissipated? The time by which each mechanism has done half of
# its final work.

# %%
for name, sol in sols.items():
    ts = np.asarray(sol.ts)
    parts = []
    for key in ("W_PS", "W_vis", "W_f"):
        w = np.asarray(getattr(sol.ledger, key))
        if w[-1] > 0:
            parts.append(f"{key} half-way at {ts[np.argmax(w >= w[-1] / 2)]:.3f} s")
    print(f"{name}: " + ", ".join(parts))
