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
# # 3. Coverage: throughput, fairness, per-vehicle service
#
# The paper's coverage results (Section "Numerical results": total throughput, per-area
# throughput under the baseline, the red/green change map, Jain's index 0.34 / 0.40),
# from a published build's `service.parquet`, `metrics.parquet`, `areas.parquet` and
# `manifest.json` only.

# %% tags=["parameters"]
dataset_dir = "../out/default"
figures_dir = "figures/03_coverage"

# %%
# %matplotlib inline
from pathlib import Path

from pipeline import report
from pipeline.dataset.read import read_build  # checks every table and hash first

figures = Path(figures_dir)
figures.mkdir(parents=True, exist_ok=True)
build = read_build(dataset_dir)
optimised = report.optimised_strategy(build)
print("scenario:", report.scenario_name(build), "| strategies:", report.strategies(build),
      "| compared with the baseline:", optimised)

# %% [markdown]
# ## Total throughput per step

# %%
fig = report.fig_total_throughput(build)
report.save_figure(fig, figures / "total_throughput.png")
fig

# %% [markdown]
# ## Per-area throughput under the baseline (lighter = higher)

# %%
fig = report.fig_area_throughput_map(build, "baseline")
report.save_figure(fig, figures / "area_throughput_baseline.png")
fig

# %% [markdown]
# ## Change from the baseline to the optimised strategy (red = worse, green = better)

# %%
fig = report.fig_throughput_change_map(build, optimised)
report.save_figure(fig, figures / "throughput_change.png")
fig

# %% [markdown]
# ## Jain's index per strategy, beside the paper's

# %%
wide = report.metrics_wide(build["metrics"])
display(wide)  # noqa: F821 (IPython)
fig = report.fig_jain(build)
report.save_figure(fig, figures / "jain_index.png")
fig

# %% [markdown]
# ## Distribution of μ̄(a,k), the per-vehicle average throughput

# %%
fig = report.fig_per_vehicle_avg(build)
report.save_figure(fig, figures / "per_vehicle_avg.png")
fig
