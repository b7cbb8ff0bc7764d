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
# # 03 Sweeps: a small Fig. 3 and Fig. 7 study
#
# The paper's Figs. 3 and 7 plot the nonlinear bandwidth, the decay time and
# their product against the input energy. `pidjax.sweep` runs such a study
# (scenes x F0 x ensemble members) in one compilation per scene kind, writes it to
# a folder in resumable chunks, and assembles a netCDF dataset `sweep.nc`. Here
# we run a reduced version of each figure and read the results back from disk
# with xarray, as a later run (or another machine) would.
#
# About a minute on a 2-core CPU; `PIDJAX_SMOKE=1` for a tiny version; the
# key figure goes to `PIDJAX_FIG_DIR` (default `../docs/figures`).

# %%
import os
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # pidjax needs float64

import xarray as xr  # noqa: E402

import pidjax  # noqa: E402
import pidjax.plotting  # noqa: E402

SMOKE = os.environ.get("PIDJAX_SMOKE") == "1"
FIG_DIR = Path(
    os.environ.get("PIDJAX_FIG_DIR", tempfile.gettempdir() if SMOKE else "../docs/figures")
)
OUT = Path(tempfile.mkdtemp(prefix="pidjax_sweeps_"))  # the studies' folders
T_END = 2.0 if SMOKE else 10.0  # horizon [s]

# %% [markdown]
# ## Fig. 3: one granule, Configs 1-3
#
# Scenes are given as `(coords, scene)` pairs: the coords label the scene axis of
# the dataset.

# %%
F0s = [100.0, 1e3, 5e3] if SMOKE else [10.0, 100.0, 500.0, 1e3, 2.5e3, 5e3, 1e4]
scenes = [({"config": c, "label": f"Config {c}"}, pidjax.paper_scene(1, config=c))
          for c in (1, 2, 3)]  # fmt: skip
pidjax.sweep(scenes, F0s, ensemble=1 if SMOKE else 3, out=OUT / "fig3", t_end=T_END,
             progress=False)  # fmt: skip

# %% [markdown]
# Read back from disk. Dimensions `scene`, `F0`, `member`; every measure per
# member, its ensemble `_mean` and `_std`, the result code and `ok` per lane.

# %%
ds3 = xr.load_dataset(OUT / "fig3" / "sweep.nc")
print("bandwidth_ps [rad/s], ensemble mean (scene x F0 [N]):")
print(ds3["bandwidth_ps_mean"].to_pandas().set_axis(ds3["label"].values).round(4))
print("failed lanes:", int((~ds3["ok"]).sum()), "of", ds3["ok"].size)
ds3  # noqa: B018 (the cell's value: the dataset's summary)

# %%
fig = pidjax.plotting.time_bandwidth_figure(
    ds3, title="One granule, Configs 1-3 (Fig. 3 style)"
)
fig.savefig(FIG_DIR / "nb_03_sweeps.png", dpi=150)

# %% [markdown]
# ## Fig. 7: the three-granule stack, PS and system
#
# The 2D stack (Table 4) with friction and rotation. `variants=("ps", "sys")`
# draws the measures of the PS and of the integrated PS + PID system.

# %%
F0s7 = [500.0, 5e3] if SMOKE else [100.0, 1e3, 2.5e3, 5e3, 1e4]
pidjax.sweep([({"label": "3 granules"}, pidjax.paper_scene(3))], F0s7,
             ensemble=1 if SMOKE else 2, out=OUT / "fig7", t_end=T_END,
             progress=False)  # fmt: skip
ds7 = xr.load_dataset(OUT / "fig7" / "sweep.nc")
table = ds7[["bandwidth_ps_mean", "bandwidth_sys_mean", "r_pid_mean"]].isel(scene=0)
print(table.reset_coords(drop=True).to_pandas().round(4))
fig = pidjax.plotting.time_bandwidth_figure(
    ds7, variants=("ps", "sys"), title="Three granules (Fig. 7 style)"
)
