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
# # 01 Quick start: one particle impact damper under a shock
#
# A 20 kg linear primary structure (PS, `m z'' + C z' + K z = F + F_d`) carries a
# box with one steel granule (the paper's Table 3, Config 2: the granule touches
# the right wall). A 1 ms half-sine shock of amplitude F0 hits the PS. We run it,
# see where the input energy went, draw the paper's Fig. 4-style time history
# (energies, PS velocity, wavelet spectrum), and measure the nonlinear bandwidth
# with its spread over an ensemble of micro-perturbed runs (the dynamics is
# chaotic, so a single run's bandwidth carries a spread).
#
# Runs in about a minute on a 2-core CPU. `PIDJAX_SMOKE=1` runs a tiny version
# (CI); the key figure goes to `PIDJAX_FIG_DIR` (default `../docs/figures`, or a
# temporary folder when smoke-sized). Run it from `notebooks/`.

# %%
import os
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # pidjax needs float64

import pidjax  # noqa: E402
import pidjax.plotting  # noqa: E402

SMOKE = os.environ.get("PIDJAX_SMOKE") == "1"
FIG_DIR = Path(
    os.environ.get("PIDJAX_FIG_DIR", tempfile.gettempdir() if SMOKE else "../docs/figures")
)
T_END = 2.0 if SMOKE else 10.0  # horizon [s]; 10 s is converged (README)
N_ENSEMBLE = 2 if SMOKE else 8

# %% [markdown]
# ## One run

# %%
scene = pidjax.paper_scene(1, config=2)  # Table 3: one granule at the +x wall
F0 = 100.0  # shock amplitude [N]
sol = pidjax.simulate(scene, F0=F0, t_end=T_END)
print("granule radius [m]:", float(scene.radii[0]), " container length [m]:",
      float(scene.length))  # fmt: skip
print("solver:", int(sol.stats.steps), "accepted steps,", int(sol.stats.impacts), "impacts")

# %% [markdown]
# ## Where the input energy went (Eq. 3-6)
#
# The ledger is integrated with the motion, so the balance
# `E_in = E_PS + E_PID + W_PS + W_vis + W_f` holds to the solver's accuracy.

# %%
led = sol.ledger
E_in = float(led.E_in[-1])
print(f"input energy E_in = {E_in:.4g} J")
for name, value in [
    ("dissipated by the PS damping, W_PS", led.W_PS[-1]),
    ("dissipated by contact damping, W_vis", led.W_vis[-1]),
    ("dissipated by friction, W_f (0 in 1D)", led.W_f[-1]),
    ("still in the PS, E_PS", led.E_PS[-1]),
    ("still in the granule, E_PID", led.E_PID[-1]),
]:
    print(f"  {name:40s} {100 * float(value) / E_in:8.3f} %")
print(f"balance residual: {float(sol.energy_residual):.2e} (relative to E_in)")

# %% [markdown]
# ## Fig. 4-style time history
#
# (a) energies in % of E_in, with the PID-less decay `exp(-C t/M)` dashed;
# (b) PS velocity; (c) normalised Morlet wavelet spectrum of the PS velocity.

# %%
fig = pidjax.plotting.time_history(
    sol, title=f"1 granule, Config 2, F0 = {F0:g} N (Fig. 4 style)"
)
fig.savefig(FIG_DIR / "nb_01_quick_start.png", dpi=150)  # shown inline at the cell's end

# %% [markdown]
# ## The measures (Eq. 7) and their ensemble spread
#
# `metrics` gives the nonlinear RMS bandwidth, decay time and their product for
# the PS (and the integrated system). `metrics_ensemble` reruns the scene with F0
# perturbed by a relative 1e-4 (on the plateau, docs/measures.md) and reports
# mean, standard error, standard deviation and range.

# %%
m = pidjax.metrics(sol)
ens = pidjax.metrics_ensemble(scene, F0=F0, n=N_ENSEMBLE, t_end=T_END)
units = {"bandwidth_ps": "rad/s", "bandwidth_sys": "rad/s", "decay_time_ps": "s",
         "decay_time_sys": "s", "r_pid": "%", "r_ps": "%"}  # fmt: skip
print(f"{'measure':16s} {'single run':>12s} {'mean':>12s} {'SE':>10s} {'std':>10s}  unit")
for key, unit in units.items():
    e = ens[key]
    print(f"{key:16s} {float(m[key]):12.5g} {float(e['mean']):12.5g} "
          f"{float(e['se']):10.2g} {float(e['std']):10.2g}  {unit}")  # fmt: skip
print("time-bandwidth product (PS):", round(float(m["tb_ps"]), 4),
      " linear PS: exactly 1")  # fmt: skip
print("failed ensemble members:", ens["failed"])
