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
# # 1. The scenario: flood, evacuees, roads, areas, zones, vehicles
#
# Reproduces the paper's reference-scenario figures (Malandrino et al., "Planning UAV
# Activities for Efficient User Coverage in Disaster Areas", Section "Reference scenario")
# from a **published build** only: its Parquet tables and `manifest.json`
# (see `CONTRACT.md`). Works on any build: the default synthetic city, San Francisco,
# a sweep variant. Set `dataset_dir` (papermill-style parameters cell below).

# %% tags=["parameters"]
dataset_dir = "../out/default"
figures_dir = "figures/01_scenario"

# %%
# %matplotlib inline
from pathlib import Path

import pandas as pd

from pipeline import report
from pipeline.dataset.read import read_build  # checks every table and hash first

figures = Path(figures_dir)
figures.mkdir(parents=True, exist_ok=True)
build = read_build(dataset_dir)
manifest = build["manifest"]
print("scenario:", report.scenario_name(build), "| contract", manifest.get("contract_version"))
pd.Series({name: len(df) for name, df in build.items() if name != "manifest"}, name="rows").to_frame()

# %% [markdown]
# ## Flood extent, tracts coloured by evacuees, and the road network

# %%
tracts = build["tracts"]
affected = float((tracts["population"] * tracts["flooded_fraction"]).sum())
print(f"people in the flooded part of tracts: {affected:,.0f} (paper: 172,000); "
      f"evacuees: {tracts['evacuees'].sum():,.0f}")
fig = report.fig_scenario_map(build)
report.save_figure(fig, figures / "scenario_map.png")
fig

# %% [markdown]
# ## Areas (paper: "different colors correspond to different areas")

# %%
fig = report.fig_areas(build)
report.save_figure(fig, figures / "areas.png")
fig

# %% [markdown]
# ## Zones, recharge sites and zone links
# Blue dots: zones; blue segments: links in L; red dots: recharge sites; red segments:
# links from a recharge site.

# %%
zones = build["zones"]
print(f"{len(zones)} zones, {int(zones['is_recharge'].sum())} recharge sites, "
      f"{len(build['zone_links']) // 2} zone links (paper: 100 zones, 7 sites, links < 1 km)")
fig = report.fig_zones(build)
report.save_figure(fig, figures / "zones.png")
fig

# %% [markdown]
# ## Vehicles over time: Σ_a N(a,k)

# %%
fig = report.fig_vehicles(build)
report.save_figure(fig, figures / "vehicles.png")
fig
