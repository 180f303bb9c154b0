# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 3. Coverage: throughput, fairness, per-vehicle service
#
# The paper's coverage results (Section "Numerical results": total throughput, per-area
# throughput, the change map against the baseline, Jain's index 0.34 / 0.40) for every
# strategy of the build (`optimized`, `relaxed`, `baseline`, `stay`, `exact` where present),
# and the fairness over the whole horizon (issue 18): the sorted μ̄ profile (the leximin
# picture) and the per-step minimum μ̄, from a published build's tables and `manifest.json` only.
# Every per-vehicle distribution weights each (area, step) by its vehicles N(a,k).

# %% tags=["parameters"]
dataset_dir = "../out/default"
figures_dir = "figures/03_coverage"

# %%
# %matplotlib inline
from pathlib import Path

import pandas as pd

from pipeline import report
from pipeline.dataset.read import read_build  # checks every table and hash first

figures = Path(figures_dir)
figures.mkdir(parents=True, exist_ok=True)
build = read_build(dataset_dir)
reference = report.reference_strategy(build)
print("scenario:", report.scenario_name(build), "| strategies:", report.strategies(build),
      "| change maps against:", reference)

# %% [markdown]
# ## Total throughput per step

# %%
fig = report.fig_total_throughput(build)
report.save_figure(fig, figures / "total_throughput.png")
fig

# %% [markdown]
# ## Per-area throughput, one map per strategy (one colour scale for all; lighter = higher)
# Water and the flood outline are drawn on every map.

# %%
for s in report.served_strategies(build):
    fig = report.fig_area_throughput_map(build, s)
    report.save_figure(fig, figures / f"area_throughput_{s}.png")
    display(fig)  # noqa: F821 (IPython)

# %% [markdown]
# ## Change from the reference (baseline, else stay) to each other strategy
# Orange = worse, purple = better, on a symmetric-log scale so small changes show.

# %%
for s in report.compared_strategies(build):
    fig = report.fig_throughput_change_map(build, s, reference)
    report.save_figure(fig, figures / f"throughput_change_{s}.png")
    display(fig)  # noqa: F821 (IPython)

# %% [markdown]
# ## Jain's index per strategy, beside the paper's

# %%
wide = report.metrics_wide(build["metrics"])
display(wide)  # noqa: F821 (IPython)
fig = report.fig_jain(build)
report.save_figure(fig, figures / "jain_index.png")
fig

# %% [markdown]
# ## Distribution of μ̄(a,k) over vehicles (each (a,k) weighted by N(a,k))

# %%
fig = report.fig_per_vehicle_avg(build)
report.save_figure(fig, figures / "per_vehicle_avg.png")
fig

# %% [markdown]
# ## Fairness over the horizon: the sorted μ̄ profile (leximin) and the per-step minimum
# The servable pairs (a,k) of each strategy sorted by μ̄; the paper's objective (eq. 10) is
# the first value of each profile, leximin compares the profiles from the left.  S_m, the sum
# of the m smallest μ̄, for the worst 1 / 10 / 25 / 50 % of pairs, and each strategy's S_m
# over stay's (how much flying adds), where stay is in the build.

# %%
pairs = report.servable_mubar(build)
rows = {}
for s, p in pairs.groupby("strategy"):
    v, w = p["mubar_mbps"].to_numpy(), p["vehicles"].to_numpy()
    rows[s] = {"min (eq. 10)": v.min(), **{f"S {q:.0%}": report.smallest_sum(v, q) for q in (0.01, 0.1, 0.25, 0.5)},
               "p10 (weighted)": report.weighted_quantile(v, w, 0.1),
               "p50 (weighted)": report.weighted_quantile(v, w, 0.5)}
table = pd.DataFrame(rows).T
if "stay" in table.index:
    for q in ("S 1%", "S 10%", "S 25%", "S 50%"):
        table[f"{q} / stay"] = table[q] / table.loc["stay", q]
display(table)  # noqa: F821 (IPython)
fig = report.fig_mubar_profile(build, pairs)
report.save_figure(fig, figures / "mubar_profile.png")
display(fig)  # noqa: F821 (IPython)
fig = report.fig_min_mubar_per_step(build, pairs)
report.save_figure(fig, figures / "min_mubar_per_step.png")
fig
