# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 2. UAV activity: how UAVs spend their time, and their missions
#
# The paper's figures "spent time" and "mission duration" (Section "Numerical results"),
# from a published build's `plans.parquet` and `manifest.json` only. A **mission** is a
# maximal run of non-recharge steps of one UAV; a recharge replenishes B minus the
# battery before it.

# %% tags=["parameters"]
dataset_dir = "../out/default"
figures_dir = "figures/02_uav_activity"

# %%
# %matplotlib inline
from pathlib import Path

from pipeline import report
from pipeline.dataset.read import read_build  # checks every table and hash first

figures = Path(figures_dir)
figures.mkdir(parents=True, exist_ok=True)
build = read_build(dataset_dir)
plans = build["plans"]
B = report.parameter(build, "battery_steps")
print("scenario:", report.scenario_name(build), "| strategies:", report.strategies(build),
      "| UAVs:", report.parameter(build, "drones"), "| B =", B)

# %% [markdown]
# ## Share of cover / travel / recharge per strategy
# Numbers over the recharge bars: mean battery units replenished per recharge.

# %%
shares = report.action_shares(plans)
shares["mean_recharge_units"] = report.recharge_units(plans, B).groupby("strategy")["units"].mean()
display(shares)  # noqa: F821 (IPython)
fig = report.fig_spent_time(build)
report.save_figure(fig, figures / "spent_time.png")
fig

# %% [markdown]
# ## Number of missions and the CDF of their durations

# %%
missions = report.mission_durations(plans)
display(missions.groupby("strategy")["steps"].describe())  # noqa: F821 (IPython)
fig = report.fig_missions(build)
report.save_figure(fig, figures / "missions.png")
fig
