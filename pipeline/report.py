"""Figures and a Markdown summary that reproduce the paper's results from a published build.

Reference: Malandrino et al., "Planning UAV Activities for Efficient User Coverage in
Disaster Areas", Sections "Reference scenario" and "Numerical results" (figures
"areas and zones", "spent time", "mission duration", "total throughput", "per-area
throughput under the baseline" and "red/green change map", and Jain's index 0.34 / 0.40).

This module reads ONLY what a build publishes (the Parquet tables and ``manifest.json`` of
``schemas/CONTRACT.md``), through the checked reader
:mod:`pipeline.dataset.read`: it imports no planner or stage code, so that notebooks and
downstream users can use it on any build (the default city, San Francisco, a sweep
variant).  Every figure is a function ``fig_xxx(build, ...) -> Figure`` where ``build``
is the mapping returned by :func:`read_build` (table name -> DataFrame, plus
``"manifest"`` -> dict); the notebooks call the same functions.

:func:`render_report` renders every figure to PNG and writes ``summary.md``.  Figures are
made without pyplot (``matplotlib.figure.Figure``): no global state, always rendered by
matplotlib's Agg backend when saved (headless), displayed inline by Jupyter when a cell
returns one (after ``%matplotlib inline``).  It never writes into the published dataset folder: the default output
folder is ``<dataset parent>/<dataset name>-report/``.

Definitions used here (the contract's, see also ``pipeline.planning.metrics``):

* a **mission** is a maximal run of consecutive non-recharge steps of one UAV in
  ``plans`` (runs cut by the horizon count, with the steps they have inside it);
* a recharge at step k **replenishes** ``B - battery before k`` battery units (the
  battery before step 0 is B);
* the per-area throughput of a strategy is ``x_a = Σ_k throughput_mbps(a,k)``
  (Mbit/s summed over steps), the quantity of Jain's index.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import geopandas as gpd
import matplotlib as mpl
import matplotlib.colors as mcolors
import numpy as np
import pandas as pd
import shapely
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from pipeline.dataset import read as dataset_read  # the one checked reader of a build
from pipeline.errors import InputError, InstanceError  # the project's error types only
from pipeline.planning import metrics
from pipeline.planning.instance import Instance, Plan

ACTIONS = ("cover", "travel", "recharge")
#: display order and labels of the strategies (contract 2 names; the paper's "Base" and "Relax")
STRATEGY_ORDER = ("optimized", "relaxed", "baseline", "stay", "exact")
STRATEGY_LABEL = {"optimized": "Optimized", "relaxed": "Relax", "baseline": "Base", "stay": "Stay",
                  "exact": "Exact"}
#: colour-blind safe colours (Okabe & Ito 2008) and a line style of its own for each strategy,
#: so a strategy looks the same in every figure whatever subset a build holds
STRATEGY_COLOR = {"optimized": "#0072B2", "relaxed": "#E69F00", "baseline": "#009E73", "stay": "#555555",
                  "exact": "#CC79A7"}
STRATEGY_LINESTYLE = {"optimized": "-", "relaxed": "--", "baseline": "-.", "stay": ":", "exact": (0, (5, 1, 1, 1))}
_EXTRA_COLORS = ("#56B4E9", "#D55E00", "#F0E442", "#000000")
#: strategies that are references, not optimised plans: the change maps compare the others with them
REFERENCES = ("baseline", "stay")
#: map layers: open water (as ``docs/figures/sf_ingest_map.png``) and the flood outline
WATER_COLOR = "#c9d7e3"
FLOOD_EDGE = "#0b3d91"

#: the paper's reference-scenario figures ("Reference scenario", "Numerical results")
PAPER: dict[str, Any] = {
    "people_affected": 172_000,
    "drones": 20,
    "battery_steps": 20,
    "window_steps": 30,
    "steps": 150,
    "step_minutes": 10,
    "areas": 500,
    "zones": 100,
    "recharge_sites": 7,
    "zone_link_max_m": 1000,
    "jain_index": {"baseline": 0.34, "relaxed": 0.40},
}

#: (figure file stem, figure function name) of the build-wide figures, in the order of the report;
#: the per-strategy maps follow them (:func:`figure_plan`)
FIGURES: tuple[tuple[str, str], ...] = (
    ("scenario_map", "fig_scenario_map"),
    ("areas", "fig_areas"),
    ("zones", "fig_zones"),
    ("vehicles", "fig_vehicles"),
    ("spent_time", "fig_spent_time"),
    ("missions", "fig_missions"),
    ("total_throughput", "fig_total_throughput"),
    ("jain_index", "fig_jain"),
    ("per_vehicle_avg", "fig_per_vehicle_avg"),
    ("mubar_profile", "fig_mubar_profile"),
    ("min_mubar_per_step", "fig_min_mubar_per_step"),
)


# ============================================================================ reading
def read_build(dataset_dir: str | os.PathLike[str], *, check: bool = True) -> dict[str, Any]:
    """Read a published build through the checked reader (:func:`pipeline.dataset.read.read_build`).

    Every table of the contract must be there, listed in the manifest and hash as
    published, before anything is drawn; ``check`` validates each table's schema too.

    Returns
    -------
    dict
        ``{table name: DataFrame (GeoDataFrame for geometric tables), ..., "manifest": dict}``.

    Raises
    ------
    InputError
        The folder or its manifest is missing.
    SchemaError
        A table is missing, unlisted, changed after publishing, unreadable or breaks the contract.
    """
    return dataset_read.read_build(dataset_dir, check_schema=check)


def _table(build: Mapping[str, Any], name: str, columns: Sequence[str] = ()) -> pd.DataFrame:
    """The table ``name`` of a build, with ``columns``; InputError naming what is there."""
    if name not in build:
        have = sorted(k for k in build if k != "manifest")
        raise InputError(f"table {name!r} is not in this build; tables present: {have}", field=name)
    df = build[name]
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(f"columns {missing} missing; columns present: {list(df.columns)}", field=name)
    return df


def scenario_name(build: Mapping[str, Any]) -> str:
    """The scenario's name (``manifest.json: scenario``), or ``"?"`` when absent."""
    return str(build.get("manifest", {}).get("scenario", "?"))


def parameter(build: Mapping[str, Any], key: str, default: Any = None) -> Any:
    """``manifest.json: parameters[key]`` (``default`` when absent)."""
    return build.get("manifest", {}).get("parameters", {}).get(key, default)


def _ordered(found: set[str]) -> list[str]:
    known = [s for s in STRATEGY_ORDER if s in found]
    return known + sorted(found - set(known))


def strategies(build: Mapping[str, Any]) -> list[str]:
    """The strategies in ``plans`` (or ``service``), in :data:`STRATEGY_ORDER`, then any others."""
    name = "plans" if "plans" in build else "service"
    return _ordered(set(_table(build, name, ["strategy"])["strategy"].astype(str)))


def served_strategies(build: Mapping[str, Any]) -> list[str]:
    """The strategies with rows in ``service`` (those the throughput and μ̄ figures can draw)."""
    return _ordered(set(_table(build, "service", ["strategy"])["strategy"].astype(str)))


def reference_strategy(build: Mapping[str, Any]) -> str | None:
    """What the change maps compare with: ``baseline`` if it has service rows, else ``stay``, else None."""
    served = served_strategies(build)
    return next((s for s in REFERENCES if s in served), None)


def compared_strategies(build: Mapping[str, Any]) -> list[str]:
    """The strategies a change map is drawn for: every served strategy but the reference."""
    ref = reference_strategy(build)
    return [s for s in served_strategies(build) if s != ref] if ref is not None else []


def optimised_strategy(build: Mapping[str, Any]) -> str:
    """The main optimised strategy: ``optimized`` if present, else ``exact``, else ``relaxed``."""
    found = strategies(build)
    for s in ("optimized", "exact", "relaxed"):
        if s in found:
            return s
    raise InputError(f"no optimised strategy (optimized, exact or relaxed); strategies present: {found}",
                     field="plans.strategy")


def _step_hours(build: Mapping[str, Any]) -> float:
    """Length of one step in hours (``parameters.step_minutes``; the paper: 10 min)."""
    minutes = parameter(build, "step_minutes")
    if minutes is None:
        raise InputError("manifest.json lacks parameters.step_minutes", field="parameters.step_minutes")
    return float(minutes) / 60.0


def _battery_steps(build: Mapping[str, Any]) -> int:
    """B (``parameters.battery_steps``); else the largest ``battery_after`` in plans."""
    b = parameter(build, "battery_steps")
    if b is not None:
        return int(b)
    return int(_table(build, "plans", ["battery_after"])["battery_after"].max())


def _label(strategy: str) -> str:
    return STRATEGY_LABEL.get(strategy, strategy)


def _color(strategy: str, i: int = 0) -> str:
    """The strategy's colour (:data:`STRATEGY_COLOR`); others take the rest of the palette by position."""
    return STRATEGY_COLOR.get(strategy, _EXTRA_COLORS[i % len(_EXTRA_COLORS)])


def _linestyle(strategy: str, i: int = 0) -> Any:
    """The strategy's line style: curves stay distinguishable where they overlap, and in grey print."""
    return STRATEGY_LINESTYLE.get(strategy, ("-", "--", ":", "-.")[i % 4])


def _subplots(nrows: int = 1, ncols: int = 1, **kw: Any) -> tuple[Figure, Any]:
    """A new Figure and its axes, without pyplot: no global figure state, rendered by Agg
    on ``savefig`` (headless), and displayed inline by Jupyter when returned in a cell."""
    fig = Figure(figsize=kw.pop("figsize", None), layout=kw.pop("layout", "constrained"))
    return fig, fig.subplots(nrows, ncols, **kw)


# ============================================================================ derived quantities
def action_shares(plans: pd.DataFrame) -> pd.DataFrame:
    """Fraction of UAV-steps spent in each action, per strategy.

    Returns a DataFrame indexed by ``strategy`` with columns ``cover``, ``travel``,
    ``recharge`` (each row sums to 1).
    """
    counts = pd.crosstab(plans["strategy"].astype(str), plans["action"].astype(str))
    counts = counts.reindex(columns=list(ACTIONS), fill_value=0)
    return counts.div(counts.sum(axis=1), axis=0).astype(float)


def _per_strategy_plans(plans: pd.DataFrame) -> list[tuple[str, Plan]]:
    """(strategy, :class:`~pipeline.planning.instance.Plan`) for each strategy of a
    ``plans`` table, in sorted strategy order."""
    names = plans["strategy"].astype(str)
    return [(s, Plan.from_frame(plans[names == s])) for s in sorted(names.unique())]


def recharge_units(plans: pd.DataFrame, battery_steps: int) -> pd.DataFrame:
    """Battery units replenished by every recharge (:func:`pipeline.planning.metrics.recharge_units`
    per strategy): one row per recharge action, ``strategy``, ``drone``, ``step``, ``units``."""
    parts = [metrics.recharge_units(p, battery_steps, strategy=s) for s, p in _per_strategy_plans(plans)]
    return pd.concat(parts, ignore_index=True) if parts else metrics.recharge_units(
        Plan.from_frame(plans.iloc[:0]), battery_steps)


def mission_durations(plans: pd.DataFrame) -> pd.DataFrame:
    """Every mission, a maximal run of consecutive non-recharge steps of one UAV
    (:func:`pipeline.planning.metrics.mission_lengths` per strategy): ``strategy``,
    ``drone``, ``start_step``, ``steps``, sorted by (strategy, drone, start_step)."""
    parts = [metrics.mission_lengths(p, strategy=s) for s, p in _per_strategy_plans(plans)]
    cols = ["strategy", "drone", "start_step", "steps"]
    if not parts:
        return metrics.mission_lengths(Plan.from_frame(plans.iloc[:0]))[cols]
    return pd.concat(parts, ignore_index=True)[cols]


def area_throughput(service: pd.DataFrame, strategy: str) -> pd.Series:
    """x_a = Σ_k throughput_mbps(a,k) of one strategy (Mbit/s summed over steps), by area_id."""
    s = service[service["strategy"].astype(str) == strategy]
    if s.empty:
        raise InputError(f"no service rows for strategy {strategy!r}", field="service.strategy")
    return s.groupby("area_id")["throughput_mbps"].sum().sort_index()


#: Jain's fairness index (R. Jain et al. 1984): the metrics' own function
jain_index = metrics.jain_index


def metrics_wide(metrics: pd.DataFrame) -> pd.DataFrame:
    """``metrics.parquet`` as a table: one row per metric, one column per strategy."""
    m = metrics.assign(strategy=metrics["strategy"].astype(str), metric=metrics["metric"].astype(str))
    wide = m.pivot(index="metric", columns="strategy", values="value")
    order = [s for s in STRATEGY_ORDER if s in wide.columns] + sorted(set(wide.columns) - set(STRATEGY_ORDER))
    first = list(dict.fromkeys(m["metric"]))  # the order the build wrote them
    return wide.reindex(index=first, columns=order)


# ============================================================================ map furniture
def nice_length_m(span_m: float) -> float:
    """A round scale-bar length (1, 2 or 5 × 10^n m) of at most about a fifth of ``span_m``."""
    if not np.isfinite(span_m) or span_m <= 0:
        return 1.0
    target = span_m / 5.0
    exp = math.floor(math.log10(target))
    for m in (5.0, 2.0, 1.0):
        if m * 10**exp <= target:
            return m * 10**exp
    return 10**exp


def add_scale_bar(ax: Axes, *, location: tuple[float, float] = (0.05, 0.05)) -> float:
    """Draw a scale bar (projected CRS, metres) with a km/m label; return its length in m."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    length = nice_length_m(abs(x1 - x0))
    bx = x0 + location[0] * (x1 - x0)
    by = y0 + location[1] * (y1 - y0)
    ax.plot([bx, bx + length], [by, by], color="black", linewidth=3, solid_capstyle="butt", zorder=10)
    label = f"{length / 1000:g} km" if length >= 1000 else f"{length:g} m"
    ax.text(bx + length / 2, by + 0.015 * (y1 - y0), label, ha="center", va="bottom", fontsize=8, zorder=10,
            bbox={"facecolor": "white", "alpha": 0.6, "edgecolor": "none", "pad": 1})
    return length


def add_north_arrow(ax: Axes, *, location: tuple[float, float] = (0.93, 0.86)) -> None:
    """Draw a north arrow (grid north of the projected CRS) with an "N" in axes coordinates."""
    x, y = location
    ax.annotate("N", xy=(x, y + 0.1), xytext=(x, y), xycoords="axes fraction", textcoords="axes fraction",
                ha="center", va="center", fontsize=10, fontweight="bold", zorder=10,
                arrowprops={"facecolor": "black", "width": 3, "headwidth": 9, "headlength": 8})


def _map_axes(ax: Axes, crs: Any) -> None:
    ax.set_aspect("equal")
    name = getattr(crs, "name", None) or str(crs)
    ax.set_xlabel(f"x (m), {name}", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.ticklabel_format(useOffset=False, style="plain")
    add_scale_bar(ax)
    add_north_arrow(ax)


def _plot_lines(ax: Axes, gdf: gpd.GeoDataFrame, **kw: Any) -> None:
    """LineStrings as one LineCollection (fast for tens of thousands of links)."""
    if gdf.empty:
        return
    xy = gdf.geometry.reset_index(drop=True).get_coordinates()
    pts, idx = xy[["x", "y"]].to_numpy(), xy.index.to_numpy()
    splits = np.flatnonzero(np.diff(idx)) + 1
    segs = np.split(pts, splits)
    ax.add_collection(LineCollection(segs, **kw))


def _frame(ax: Axes, *gdfs: gpd.GeoDataFrame) -> None:
    """Set the axes limits to the union of the layers' bounds, with a 3 % margin."""
    b = np.array([g.total_bounds for g in gdfs if g is not None and not g.empty])
    if b.size == 0:
        return
    x0, y0 = b[:, 0].min(), b[:, 1].min()
    x1, y1 = b[:, 2].max(), b[:, 3].max()
    mx, my = 0.03 * max(x1 - x0, 1.0), 0.03 * max(y1 - y0, 1.0)
    ax.set_xlim(x0 - mx, x1 + mx)
    ax.set_ylim(y0 - my, y1 + my)


# ============================================================================ 1. scenario
def fig_scenario_map(build: Mapping[str, Any]) -> Figure:
    """Flood extent over the tracts coloured by evacuees, with the road network."""
    tracts = _table(build, "tracts", ["geometry", "evacuees"])
    flood = _table(build, "flood", ["geometry"])
    roads = _table(build, "roads", ["geometry"])
    fig, ax = _subplots(figsize=(8, 7), layout="constrained")
    tracts.plot(ax=ax, column="evacuees", cmap="cividis", edgecolor="white", linewidth=0.3,
                legend=True, legend_kwds={"label": "evacuees per tract", "shrink": 0.7})
    _plot_lines(ax, roads, colors="0.25", linewidths=0.4, alpha=0.7)
    flood.plot(ax=ax, facecolor=(0.12, 0.44, 0.82, 0.22), edgecolor="none", hatch="///", zorder=3)
    water = add_water_and_flood(ax, build, legend=False) if "areas" in build else []
    _frame(ax, roads, flood)
    ax.legend(handles=[Patch(facecolor=(0.12, 0.44, 0.82, 0.22), edgecolor=FLOOD_EDGE, hatch="///",
                             label="flood extent"), *water[:1],
                       Line2D([], [], color="0.25", lw=0.8, label="roads")], loc="upper left", fontsize=8)
    total = float(tracts["evacuees"].sum())
    ax.set_title(f"{scenario_name(build)}: flood extent, evacuees by tract ({total:,.0f} in all), roads")
    _map_axes(ax, tracts.crs)
    return fig


def fig_areas(build: Mapping[str, Any]) -> Figure:
    """The areas a (paper: "Areas ... different colors correspond to different areas")."""
    areas = _table(build, "areas", ["area_id", "geometry"])
    roads = _table(build, "roads", ["geometry", "area_id"])
    fig, ax = _subplots(figsize=(8, 7), layout="constrained")
    cmap = mpl.colormaps.get_cmap("tab20")
    colors = cmap(areas["area_id"].to_numpy() % cmap.N)
    areas.plot(ax=ax, color=colors, edgecolor="white", linewidth=0.4, alpha=0.55)
    rc = cmap(roads["area_id"].to_numpy() % cmap.N)
    _plot_lines(ax, roads, colors=rc, linewidths=0.7)
    add_water_and_flood(ax, build)
    _frame(ax, areas, roads)
    ax.set_title(f"{scenario_name(build)}: {len(areas)} areas (colour = area) and their road links")
    _map_axes(ax, areas.crs)
    return fig


def fig_zones(build: Mapping[str, Any]) -> Figure:
    """Zones and zone links (paper figure "zones").

    Blue dots: zones; blue segments: links in L between zones; red dots: recharge sites;
    red segments: links from a recharge site to the zones reachable in one step.
    """
    zones = _table(build, "zones", ["zone_id", "x_m", "y_m", "is_recharge"])
    links = _table(build, "zone_links", ["from_zone", "to_zone"])
    areas = build.get("areas")
    xy = zones.sort_values("zone_id")[["x_m", "y_m"]].to_numpy(dtype=float)
    rech = zones.sort_values("zone_id")["is_recharge"].to_numpy(dtype=bool)
    f = links["from_zone"].to_numpy(dtype=int)
    t = links["to_zone"].to_numpy(dtype=int)
    undirected = f < t  # both directions are listed: draw each pair once
    from_site = rech[f] | rech[t]
    fig, ax = _subplots(figsize=(8, 7), layout="constrained")
    if areas is not None:
        areas.plot(ax=ax, facecolor="0.93", edgecolor="0.8", linewidth=0.3)
    blue = undirected & ~from_site
    red = undirected & from_site
    ax.add_collection(LineCollection(list(np.stack([xy[f[blue]], xy[t[blue]]], axis=1)), colors="tab:blue",
                                     linewidths=0.6, alpha=0.6, label="zone links"))
    ax.add_collection(LineCollection(list(np.stack([xy[f[red]], xy[t[red]]], axis=1)), colors="tab:red",
                                     linewidths=0.9, alpha=0.8, label="links from recharge sites"))
    ax.scatter(xy[~rech, 0], xy[~rech, 1], s=18, color="tab:blue", zorder=5, label=f"zones ({(~rech).sum()})")
    ax.scatter(xy[rech, 0], xy[rech, 1], s=50, color="tab:red", edgecolor="black", zorder=6,
               label=f"recharge sites ({rech.sum()})")
    layers = add_water_and_flood(ax, build, legend=False) if areas is not None else []
    _frame(ax, zones, *([areas] if areas is not None else []))
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles + layers, loc="upper left", fontsize=8)
    ax.set_title(f"{scenario_name(build)}: {len(zones)} zones, {int(undirected.sum())} zone links, "
                 f"{int(rech.sum())} recharge sites")
    _map_axes(ax, zones.crs)
    return fig


def fig_vehicles(build: Mapping[str, Any]) -> Figure:
    """Vehicles in the areas over time: Σ_a N(a,k) against the step, in hours."""
    veh = _table(build, "vehicles", ["step", "vehicles"])
    total = veh.groupby("step")["vehicles"].sum().sort_index()
    hours = total.index.to_numpy(dtype=float) * _step_hours(build)
    fig, ax = _subplots(figsize=(7, 4), layout="constrained")
    ax.plot(hours, total.to_numpy(), color="tab:purple", lw=1.6)
    ax.fill_between(hours, total.to_numpy(), color="tab:purple", alpha=0.15)
    ax.set_xlabel("time since the start (h)")
    ax.set_ylabel("Σ_a N(a,k): vehicles in the areas")
    ax.set_title(f"{scenario_name(build)}: vehicles over time (peak {total.max():,.0f})")
    ax.grid(alpha=0.3)
    return fig


# ============================================================================ 2. UAV activity
def fig_spent_time(build: Mapping[str, Any]) -> Figure:
    """Share of UAV-steps in cover / travel / recharge per strategy (paper Fig. "spent time").

    The numbers over the recharge bars are the mean battery units replenished per recharge.
    """
    plans = _table(build, "plans", ["strategy", "drone", "step", "action", "battery_after"])
    strats = strategies(build)
    shares = action_shares(plans).reindex(strats)
    units = recharge_units(plans, _battery_steps(build)).groupby("strategy")["units"].mean()
    fig, ax = _subplots(figsize=(7, 4.2), layout="constrained")
    width = 0.8 / len(strats)
    x = np.arange(len(ACTIONS))
    for i, s in enumerate(strats):
        pos = x - 0.4 + width * (i + 0.5)
        bars = ax.bar(pos, shares.loc[s].to_numpy(), width, color=_color(s, i), label=_label(s))
        if s in units.index and np.isfinite(units[s]):
            rb = bars[ACTIONS.index("recharge")]
            ax.text(rb.get_x() + rb.get_width() / 2, rb.get_height() + 0.01, f"{units[s]:.1f}",
                    ha="center", va="bottom", fontsize=9)
    ax.set_xticks(x, list(ACTIONS))
    ax.set_ylabel("fraction of UAV-steps")
    ax.set_ylim(0, min(1.0, float(np.nanmax(shares.to_numpy())) + 0.12))
    ax.legend()
    ax.set_title(f"{scenario_name(build)}: actions by strategy (over recharge: mean units replenished)")
    ax.grid(axis="y", alpha=0.3)
    return fig


def _ecdf(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of the empirical CDF for a ``where="post"`` step plot, starting at 0."""
    v = np.sort(np.asarray(values, dtype=float))
    return np.r_[v[:1], v], np.r_[0.0, np.arange(1, v.size + 1) / max(v.size, 1)]


def fig_missions(build: Mapping[str, Any]) -> Figure:
    """Number of missions and the CDF of mission durations per strategy (paper Fig. "mission duration")."""
    plans = _table(build, "plans", ["strategy", "drone", "step", "action", "battery_after"])
    strats = strategies(build)
    m = mission_durations(plans)
    fig, (ax0, ax1) = _subplots(1, 2, figsize=(10, 4), layout="constrained", width_ratios=(1, 2))
    counts = m.groupby(m["strategy"].astype(str)).size().reindex(strats, fill_value=0)
    ax0.bar([_label(s) for s in strats], counts.to_numpy(), color=[_color(s, i) for i, s in enumerate(strats)])
    for i, c in enumerate(counts.to_numpy()):
        ax0.text(i, c, f"{c}", ha="center", va="bottom", fontsize=9)
    ax0.set_ylabel("number of missions")
    ax0.set_ylim(0, max(1, int(counts.max())) * 1.15)
    ax0.set_title("missions")
    minutes = float(parameter(build, "step_minutes", 1.0))
    for i, s in enumerate(strats):
        d = m.loc[m["strategy"].astype(str) == s, "steps"].to_numpy()
        if d.size:
            v, p = _ecdf(d)
            ax1.step(v, p, where="post", color=_color(s, i), lw=1.8, ls=_linestyle(s, i),
                     label=f"{_label(s)} (mean {d.mean():.1f} steps)")
    ax1.xaxis.set_major_locator(mpl.ticker.MaxNLocator(integer=True))
    ax1.set_xlabel(f"mission duration (steps of {minutes:g} min)")
    ax1.set_ylabel("CDF")
    ax1.set_ylim(0, 1.02)
    ax1.grid(alpha=0.3)
    ax1.legend(loc="best", fontsize=8, framealpha=0.8)
    ax1.set_title("mission duration")
    fig.suptitle(f"{scenario_name(build)}: UAV missions by strategy")
    return fig


def _land_and_water(build: Mapping[str, Any]) -> tuple[Any, Any]:
    """(land, water) to draw: land = the union of the areas (they partition the study region's
    land once clipped, see :func:`pipeline.coverage.areas.area_polygons`), water = the rest of the
    box the published layers span, less strips narrower than 2 % of the box (a build publishes
    no water table: this is the water as the areas show it).  A build whose areas cover the
    whole region has no water."""
    areas = _table(build, "areas", ["geometry"])
    land = shapely.union_all(np.asarray(areas.geometry.values))
    layers = [build[n] for n in ("areas", "tracts", "flood", "roads") if n in build and not build[n].empty]
    b = np.array([g.total_bounds for g in layers])
    box = shapely.box(b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max())
    # opened by 1 % of the box: the thin wedges between a projected lon/lat region and its
    # bounding box are not water
    w = 0.01 * max(b[:, 2].max() - b[:, 0].min(), b[:, 3].max() - b[:, 1].min())
    water = shapely.difference(box, land).buffer(-w, join_style="mitre").buffer(w, join_style="mitre")
    water = shapely.intersection(water, box).difference(land)
    if water.is_empty or water.area < 1e-3 * box.area:
        water = None
    return land, water


def add_water_and_flood(ax: Axes, build: Mapping[str, Any], *, legend: bool = True) -> list[Any]:
    """Open water (pale blue-grey, under everything) and the flood outline (dark blue, on top)
    on a map; returns the legend handles drawn (a legend is added in the upper left if asked)."""
    handles: list[Any] = []
    _, water = _land_and_water(build)
    if water is not None:
        gpd.GeoSeries([water]).plot(ax=ax, facecolor=WATER_COLOR, edgecolor="none", zorder=0)
        handles.append(Patch(facecolor=WATER_COLOR, edgecolor="none", label="open water"))
    flood = build.get("flood")
    if flood is not None and not flood.empty:
        flood.boundary.plot(ax=ax, color=FLOOD_EDGE, linewidth=1.0, zorder=6)
        handles.append(Line2D([], [], color=FLOOD_EDGE, lw=1.2, label="flood outline"))
    if legend and handles:
        ax.legend(handles=handles, loc="upper left", fontsize=8, framealpha=0.8)
    return handles


# ============================================================================ 3. coverage
def fig_total_throughput(build: Mapping[str, Any]) -> Figure:
    """Total throughput Σ_a throughput_mbps(a,k) per step, per strategy (paper Fig. "thp")."""
    service = _table(build, "service", ["strategy", "step", "throughput_mbps"])
    h = _step_hours(build)
    fig, ax = _subplots(figsize=(7, 4), layout="constrained")
    for i, s in enumerate(served_strategies(build)):
        tot = service[service["strategy"].astype(str) == s].groupby("step")["throughput_mbps"].sum().sort_index()
        ax.plot(tot.index.to_numpy() * h, tot.to_numpy(), color=_color(s, i), lw=1.5, ls=_linestyle(s, i),
                label=f"{_label(s)} (mean {tot.mean():,.0f} Mbit/s)")
    ax.set_xlabel("time since the start (h)")
    ax.set_ylabel("total throughput (Mbit/s)")
    ax.set_title(f"{scenario_name(build)}: total throughput per step")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _area_values(build: Mapping[str, Any], strategy: str) -> gpd.GeoDataFrame:
    areas = _table(build, "areas", ["area_id", "geometry"])
    service = _table(build, "service", ["strategy", "area_id", "step", "throughput_mbps"])
    x = area_throughput(service, strategy)
    return areas.assign(x_mbps=areas["area_id"].map(x).fillna(0.0).astype(float))


def fig_area_throughput_map(build: Mapping[str, Any], strategy: str = "baseline") -> Figure:
    """Per-area throughput x_a = Σ_k throughput(a,k) under ``strategy`` (paper: lighter = higher).

    cividis (colour-blind safe), one scale for every strategy of the build (the largest x_a
    of any strategy), so the maps of two strategies compare by eye; water and the flood outline.
    """
    gdf = _area_values(build, strategy)
    service = _table(build, "service", ["strategy", "area_id", "throughput_mbps"])
    vmax = float(service.groupby([service["strategy"].astype(str), "area_id"])["throughput_mbps"].sum().max())
    norm = mcolors.Normalize(vmin=0.0, vmax=vmax if np.isfinite(vmax) and vmax > 0 else 1.0)
    fig, ax = _subplots(figsize=(8, 7), layout="constrained")
    gdf.plot(ax=ax, column="x_mbps", cmap="cividis", norm=norm, edgecolor="0.5", linewidth=0.2, zorder=1)
    fig.colorbar(mpl.cm.ScalarMappable(norm=norm, cmap="cividis"), ax=ax, shrink=0.7,
                 label="Σ_k throughput(a,k)\n(Mbit/s × steps; one scale for all strategies)")
    add_water_and_flood(ax, build)
    _frame(ax, gdf)
    ax.set_title(f"{scenario_name(build)}: per-area throughput, {_label(strategy)} ({strategy})")
    _map_axes(ax, gdf.crs)
    return fig


def change_norm(delta: np.ndarray) -> mcolors.SymLogNorm:
    """A symmetric-log norm centred at 0 for a change map: ±the largest |Δ|, linear within
    the 10th percentile of the non-zero |Δ| (so a change of a few units is as visible as a
    change of thousands; a linear ±14,000 scale made 31 worse areas look unchanged)."""
    d = np.abs(np.asarray(delta, dtype=float))
    d = d[np.isfinite(d) & (d > 0)]
    lim = float(d.max()) if d.size else 1.0
    thresh = float(np.quantile(d, 0.1, method="lower")) if d.size else 1.0
    thresh = min(max(thresh, lim * 1e-6), lim)
    return mcolors.SymLogNorm(linthresh=thresh, linscale=0.5, vmin=-lim, vmax=lim, base=10)


def change_ticks(norm: mcolors.SymLogNorm) -> np.ndarray:
    """Colorbar ticks of a change map: 0, ±the linear threshold, ±each power of ten above it, ±the limit."""
    lim, t = float(norm.vmax or 1.0), float(norm.linthresh)
    decades = 10.0 ** np.arange(math.ceil(math.log10(t)), math.floor(math.log10(lim)) + 1)
    pos = np.unique(np.r_[t, decades[(decades > 1.5 * t) & (decades < lim / 1.5)], lim])
    return np.r_[-pos[::-1], 0.0, pos]


#: the change maps' diverging colour map: orange = worse, purple = better (colour-blind safe)
CHANGE_CMAP = "PuOr"


def fig_throughput_change_map(build: Mapping[str, Any], strategy: str | None = None,
                              reference: str | None = None) -> Figure:
    """Change of per-area throughput from ``reference`` to ``strategy`` (the paper's red/green map).

    ``strategy`` defaults to :func:`optimised_strategy`, ``reference`` to
    :func:`reference_strategy` (baseline, else stay).  Colours: :data:`CHANGE_CMAP` (PuOr,
    orange = worse, white = unchanged, purple = better) on :func:`change_norm`'s symmetric-log
    scale; water and the flood outline.
    """
    strategy = strategy or optimised_strategy(build)
    reference = reference or reference_strategy(build)
    if reference is None:
        raise InputError("no reference strategy (baseline or stay) with service rows", field="service.strategy")
    areas = _table(build, "areas", ["area_id", "geometry"])
    service = _table(build, "service", ["strategy", "area_id", "step", "throughput_mbps"])
    delta = area_throughput(service, strategy).sub(area_throughput(service, reference), fill_value=0.0)
    gdf = areas.assign(delta_mbps=areas["area_id"].map(delta).fillna(0.0).astype(float))
    norm = change_norm(gdf["delta_mbps"].to_numpy())
    fig, ax = _subplots(figsize=(8.4, 7), layout="constrained")
    gdf.plot(ax=ax, column="delta_mbps", cmap=CHANGE_CMAP, norm=norm, edgecolor="0.55", linewidth=0.2, zorder=1)
    cb = fig.colorbar(mpl.cm.ScalarMappable(norm=norm, cmap=CHANGE_CMAP), ax=ax, shrink=0.7, pad=0.02,
                      ticks=change_ticks(norm))
    cb.ax.yaxis.set_major_formatter(mpl.ticker.FuncFormatter(lambda v, _: f"{v:,.3g}"))
    cb.set_label(f"Δ Σ_k throughput, {strategy} − {reference}\n(Mbit/s × steps, symmetric log; "
                 f"linear within ±{norm.linthresh:.3g})", fontsize=8)
    better = int((gdf["delta_mbps"] > 0).sum())
    worse = int((gdf["delta_mbps"] < 0).sum())
    add_water_and_flood(ax, build)
    _frame(ax, gdf)
    ax.set_title(f"{scenario_name(build)}: {reference} → {strategy}: {better} areas better (purple), "
                 f"{worse} worse (orange)", fontsize=10)
    _map_axes(ax, areas.crs)
    return fig


def _metric_values(build: Mapping[str, Any], metric: str) -> dict[str, float]:
    """{strategy: value} of one metric (strategies without that row are absent)."""
    if "metrics" not in build:
        return {}
    m = build["metrics"]
    m = m[m["metric"].astype(str) == metric]
    return {str(s): float(v) for s, v in zip(m["strategy"], m["value"].to_numpy(dtype=float))}


def jain_from_service(build: Mapping[str, Any], strategy: str) -> float:
    """The contract's Jain index of one strategy recomputed from ``service`` (areas with vehicles)."""
    veh = _table(build, "vehicles", ["area_id", "vehicles"])
    with_vehicles = veh.groupby("area_id")["vehicles"].max() > 0
    x = area_throughput(_table(build, "service"), strategy).reindex(with_vehicles.index, fill_value=0.0)
    return float(jain_index(x[with_vehicles].to_numpy()))


def fig_jain(build: Mapping[str, Any]) -> Figure:
    """Jain's index per strategy (``metrics.parquet``) beside the paper's 0.34 / 0.40.

    A strategy without a ``jain_index`` row gets the value recomputed from ``service``
    (hatched, "from service").  ``jain_index_per_vehicle`` (Jain of Σ_k throughput / Σ_k N),
    where the build reports it, is the diamond.
    """
    got = _metric_values(build, "jain_index")
    per_vehicle = _metric_values(build, "jain_index_per_vehicle")
    served = set(served_strategies(build))
    strats = _ordered(set(got) | served)
    vals, derived = [], []
    for s in strats:
        derived.append(s not in got)
        vals.append(got[s] if s in got else jain_from_service(build, s))
    x = np.arange(len(strats))
    fig, ax = _subplots(figsize=(1.2 * len(strats) + 3.5, 4), layout="constrained")
    for xi, s, v, d in zip(x, strats, vals, derived):
        ax.bar(xi - 0.2, v, 0.4, color=_color(s, int(xi)), hatch="xx" if d else None, edgecolor="black" if d else None)
        ax.text(xi - 0.2, v, f"{v:.2f}" + ("*" if d else ""), ha="center", va="bottom", fontsize=9)
    paper = [PAPER["jain_index"].get(s, np.nan) for s in strats]
    ax.bar(x + 0.2, paper, 0.4, color="white", edgecolor="black", hatch="//", label="paper")
    for xi, v in zip(x, paper):
        if np.isfinite(v):
            ax.text(xi + 0.2, v, f"{v:.2f}", ha="center", va="bottom", fontsize=9)
    pv = [(xi, per_vehicle[s]) for xi, s in zip(x, strats) if s in per_vehicle]
    if pv:
        ax.plot([p[0] - 0.2 for p in pv], [p[1] for p in pv], "D", color="black", ms=6, ls="none",
                label="per-vehicle Jain (jain_index_per_vehicle)")
    handles, _ = ax.get_legend_handles_labels()
    handles.insert(0, Patch(facecolor="0.6", label=f"this build ({scenario_name(build)})"))
    if any(derived):
        handles.append(Patch(facecolor="white", edgecolor="black", hatch="xx",
                             label="* no metrics row: from service.parquet"))
    ax.set_xticks(x, [_label(s) for s in strats])
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("Jain's fairness index")
    ax.legend(handles=handles, loc="upper left", fontsize=8)
    ax.set_title(f"{scenario_name(build)}: Jain's index of per-area throughput")
    return fig


def weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """The q-quantile of ``values`` weighted by ``weights`` (inverted CDF: the smallest value
    whose cumulative weight reaches q of the total); NaN when the weights sum to 0."""
    v, w = np.asarray(values, dtype=float), np.asarray(weights, dtype=float)
    order = np.argsort(v, kind="stable")
    cw = np.cumsum(w[order])
    if cw.size == 0 or cw[-1] <= 0:
        return float("nan")
    i = int(np.searchsorted(cw, q * cw[-1] * (1 - 1e-12), side="left"))
    return float(v[order][min(i, v.size - 1)])


def _weighted_steps(values: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted values and their cumulative weight share: the points of a weighted profile/CDF."""
    order = np.argsort(values, kind="stable")
    v, w = values[order], weights[order]
    return v, np.cumsum(w) / w.sum()


def _symlog_threshold(values: np.ndarray) -> float:
    """A linear threshold for a symlog axis: the power of ten at or below the smallest positive value."""
    pos = values[np.isfinite(values) & (values > 0)]
    return float(10.0 ** math.floor(math.log10(pos.min()))) if pos.size else 1.0


def _log_scale(values: np.ndarray) -> tuple[str, dict[str, float]]:
    """("log", {}) when every finite value is positive, else ("symlog", {"linthresh": ...}) so zeros show."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size and (v > 0).all():
        return "log", {}
    return "symlog", {"linthresh": _symlog_threshold(v)}


def fig_per_vehicle_avg(build: Mapping[str, Any]) -> Figure:
    """CDF of μ̄(a,k), the per-vehicle average throughput, per strategy, weighted by N(a,k).

    Over the (area, step) pairs where μ̄ is defined (``per_vehicle_avg_mbps`` not null), each
    weighted by its vehicles N(a,k): the y axis is the share of vehicle-steps, so a corner of an
    area crossed by 0.005 vehicles no longer stretches the curve past 10^4 Mbit/s.
    """
    service = _table(build, "service", ["strategy", "vehicles", "per_vehicle_avg_mbps"])
    H = parameter(build, "window_steps", "?")
    fig, ax = _subplots(figsize=(7, 4), layout="constrained")
    lo = []
    for i, s in enumerate(served_strategies(build)):
        rows = service[service["strategy"].astype(str) == s]
        v = rows["per_vehicle_avg_mbps"].to_numpy(dtype=float, na_value=np.nan)
        w = rows["vehicles"].to_numpy(dtype=float)
        ok = np.isfinite(v) & (w > 0)
        if ok.any():
            xs, ps = _weighted_steps(v[ok], w[ok])
            lo.append(xs)
            med = weighted_quantile(v[ok], w[ok], 0.5)
            ax.step(np.r_[xs[:1], xs], np.r_[0.0, ps], where="post", color=_color(s, i), lw=1.6,
                    ls=_linestyle(s, i), label=f"{_label(s)} (weighted median {med:.3g} Mbit/s)")
    scale, kw = _log_scale(np.concatenate(lo) if lo else np.zeros(1))
    ax.set_xscale(scale, **kw)
    ax.set_xlabel("μ̄(a,k): per-vehicle average throughput (Mbit/s)")
    ax.set_ylabel("CDF: share of vehicle-steps\n(each (a,k) weighted by N(a,k))")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"{scenario_name(build)}: distribution of μ̄ over vehicles (window H = {H} steps)")
    return fig


# ============================================================================ 4. μ̄ over the horizon (leximin)
def planning_instance(build: Mapping[str, Any]) -> Instance:
    """The published build's T(a,z), N(a,k), zones, links, D, B, H as an
    :class:`~pipeline.planning.instance.Instance` (the contract's servable rule and μ̄ live there)."""
    areas = build.get("areas")
    try:
        return Instance.from_tables(
            _table(build, "zones", ["zone_id", "is_recharge"]),
            _table(build, "zone_links", ["from_zone", "to_zone"]),
            _table(build, "throughput", ["area_id", "zone_id", "throughput_mbps"]),
            _table(build, "vehicles", ["area_id", "step", "vehicles"]),
            drones=int(parameter(build, "drones", 1)), battery_steps=_battery_steps(build),
            window_steps=int(parameter(build, "window_steps", 1)),
            n_areas=len(areas) if areas is not None else None,
        )
    except InstanceError as exc:
        raise InputError(f"the build's tables do not make a planning instance: {exc}", field="manifest") from None


def servable_mubar(build: Mapping[str, Any], instance: Instance | None = None) -> pd.DataFrame:
    """μ̄(a,k) of every strategy on the contract's servable (a,k) pairs.

    μ̄ (eq. 9) recomputed from ``service.throughput_mbps`` by
    :meth:`~pipeline.planning.instance.Instance.mubar_mbps`, on the pairs of
    :meth:`~pipeline.planning.instance.Instance.servable`.  Columns ``strategy``,
    ``area_id``, ``step``, ``vehicles`` (N(a,k)), ``mubar_mbps``; one row per (strategy,
    servable pair), sorted by (strategy, area_id, step).
    """
    inst = instance or planning_instance(build)
    service = _table(build, "service", ["strategy", "area_id", "step", "throughput_mbps"])
    A, K = inst.N.shape
    a_idx, k_idx = np.nonzero(inst.servable())
    parts = []
    for s in served_strategies(build):
        rows = service[service["strategy"].astype(str) == s]
        thr = np.zeros((A, K))
        ok = (rows["step"].to_numpy() < K) & (rows["area_id"].to_numpy() < A)
        thr[rows["area_id"].to_numpy()[ok], rows["step"].to_numpy()[ok]] = rows["throughput_mbps"].to_numpy()[ok]
        mb = inst.mubar_mbps(thr)
        parts.append(pd.DataFrame({"strategy": s, "area_id": a_idx.astype(np.int32), "step": k_idx.astype(np.int32),
                                   "vehicles": inst.N[a_idx, k_idx], "mubar_mbps": mb[a_idx, k_idx]}))
    cols = ["strategy", "area_id", "step", "vehicles", "mubar_mbps"]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=cols)


def smallest_sum(mubar: np.ndarray, share: float) -> float:
    """S_m: the sum of the m smallest μ̄ over the servable pairs, m = ⌈share · pairs⌉ (issue 18)."""
    v = np.sort(np.asarray(mubar, dtype=float))
    return float(v[: max(1, math.ceil(share * v.size))].sum()) if v.size else float("nan")


def fig_mubar_profile(build: Mapping[str, Any], pairs: pd.DataFrame | None = None) -> Figure:
    """The sorted μ̄ profile of each strategy (the leximin picture).

    The servable pairs (a,k) of each strategy sorted by μ̄(a,k), smallest first; the x axis is
    the cumulative share of vehicle-steps (each pair weighted by N(a,k)), the y axis μ̄ on a
    symmetric-log scale.  Leximin prefers the curve that is higher at its left end (the first
    level, the paper's eq. (10), is its very first value).
    """
    pairs = servable_mubar(build) if pairs is None else pairs
    fig, ax = _subplots(figsize=(7.5, 4.5), layout="constrained")
    for i, s in enumerate(_ordered(set(pairs["strategy"].astype(str)))):
        p = pairs[pairs["strategy"].astype(str) == s]
        v, w = p["mubar_mbps"].to_numpy(dtype=float), p["vehicles"].to_numpy(dtype=float)
        if not v.size or w.sum() <= 0:
            continue
        vs, cw = _weighted_steps(v, w)
        ax.step(np.r_[0.0, cw], np.r_[vs, vs[-1]], where="post", color=_color(s, i), lw=1.6, ls=_linestyle(s, i),
                label=f"{_label(s)}: min {vs[0]:.3g}, p10 {weighted_quantile(v, w, 0.1):.3g}, "
                      f"p50 {weighted_quantile(v, w, 0.5):.3g}")
    scale, kw = _log_scale(pairs["mubar_mbps"].to_numpy(dtype=float))
    ax.set_yscale(scale, **kw)
    ax.set_xlim(0, 1)
    ax.set_xlabel("cumulative share of vehicle-steps (servable pairs (a,k) sorted by μ̄, weighted by N(a,k))",
                  fontsize=8)
    ax.set_ylabel("μ̄(a,k) (Mbit/s per vehicle)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="upper left", fontsize=8, title="μ̄ (Mbit/s), vehicle-weighted", title_fontsize=8)
    ax.set_title(f"{scenario_name(build)}: sorted μ̄ profile per strategy (leximin order)")
    return fig


def min_mubar_per_step(pairs: pd.DataFrame) -> pd.DataFrame:
    """min over areas of μ̄(a,k) per (strategy, step), over the servable pairs: one column per strategy."""
    wide = pairs.groupby([pairs["strategy"].astype(str), "step"])["mubar_mbps"].min().unstack(0)
    return wide.reindex(columns=_ordered(set(wide.columns))).sort_index()


def fig_min_mubar_per_step(build: Mapping[str, Any], pairs: pd.DataFrame | None = None) -> Figure:
    """Per step k, the minimum of μ̄(a,k) over the areas a with (a,k) servable, per strategy.

    The paper's objective (eq. 10) is the lowest point of each curve; the rest of the curve is
    what eq. (10) leaves undecided and leximin decides.  Steps without a servable pair are gaps.
    """
    pairs = servable_mubar(build) if pairs is None else pairs
    wide = min_mubar_per_step(pairs)
    h = _step_hours(build)
    fig, ax = _subplots(figsize=(7.5, 4.2), layout="constrained")
    for i, s in enumerate(wide.columns):
        y = wide[s].to_numpy(dtype=float)
        if not np.isfinite(y).any():
            continue
        ax.plot(wide.index.to_numpy() * h, y, color=_color(s, i), lw=1.4, ls=_linestyle(s, i),
                label=f"{_label(s)} (eq. 10: {np.nanmin(y):.3g})")
    scale, kw = _log_scale(wide.to_numpy(dtype=float).ravel())
    ax.set_yscale(scale, **kw)
    ax.set_xlabel("time since the start (h)")
    ax.set_ylabel("min over areas of μ̄(a,k)\n(Mbit/s per vehicle, servable pairs)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(f"{scenario_name(build)}: per-step minimum μ̄ over areas")
    return fig


# ============================================================================ report
def default_report_dir(dataset_dir: str | os.PathLike[str]) -> Path:
    """``<dataset parent>/<dataset name>-report/``: beside the build, never inside it."""
    d = Path(dataset_dir).resolve()
    return d.parent / f"{d.name}-report"


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 120) -> Path:
    """Save ``fig`` as PNG (rendered by matplotlib's Agg) and return the path."""
    path = Path(path)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def figure_plan(build: Mapping[str, Any]) -> list[tuple[str, Callable[[], Figure]]]:
    """(file stem, figure maker) of every figure of a build's report, in report order.

    The build-wide figures of :data:`FIGURES`, then ``area_throughput_<strategy>`` for each
    strategy with service rows and ``throughput_change_<strategy>`` for each of them but the
    reference (:func:`reference_strategy`, baseline or stay) against it.
    """
    plan: list[tuple[str, Callable[[], Figure]]] = []
    for stem, name in FIGURES:
        plan.append((stem, functools.partial(globals()[name], build)))
    for s in served_strategies(build):
        plan.append((f"area_throughput_{s}", functools.partial(fig_area_throughput_map, build, s)))
    ref = reference_strategy(build)
    for s in compared_strategies(build):
        plan.append((f"throughput_change_{s}", functools.partial(fig_throughput_change_map, build, s, ref)))
    return plan


def render_figures(build: Mapping[str, Any], out_dir: str | os.PathLike[str],
                   names: Sequence[str] | None = None) -> list[Path]:
    """Render the figures ``names`` (stems of :func:`figure_plan`; default all) to ``out_dir/<stem>.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plan = figure_plan(build)
    unknown = sorted(set(names or ()) - {stem for stem, _ in plan})
    if unknown:
        raise InputError(f"unknown figures {unknown}; figures: {[stem for stem, _ in plan]}", field="names")
    paths = []
    for stem, make in plan:
        if names is None or stem in names:
            paths.append(save_figure(make(), out / f"{stem}.png"))
    return paths


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, float | np.floating):
        return f"{float(v):,.0f}" if abs(float(v)) >= 1000 else f"{float(v):.4g}"
    return f"{v:,}" if isinstance(v, int | np.integer) else str(v)


def mubar_summary_table(build: Mapping[str, Any], pairs: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per strategy, over the servable pairs: eq. (10)'s min μ̄, the vehicle-weighted p10 / p50 of μ̄,
    S_m for the worst 1 / 10 / 25 / 50 % of pairs and, where ``stay`` is in the build, each S_m
    over stay's (how much flying adds; issue 18)."""
    pairs = servable_mubar(build) if pairs is None else pairs
    rows: dict[str, dict[str, float]] = {}
    for s in _ordered(set(pairs["strategy"].astype(str))):
        p = pairs[pairs["strategy"].astype(str) == s]
        v, w = p["mubar_mbps"].to_numpy(dtype=float), p["vehicles"].to_numpy(dtype=float)
        rows[s] = {"min μ̄ (eq. 10)": float(v.min()) if v.size else float("nan"),
                   "p10 μ̄ (weighted)": weighted_quantile(v, w, 0.1),
                   "p50 μ̄ (weighted)": weighted_quantile(v, w, 0.5),
                   **{f"S worst {q:.0%}": smallest_sum(v, q) for q in SM_SHARES}}
    table = pd.DataFrame.from_dict(rows, orient="index")
    if "stay" in table.index:
        for q in SM_SHARES:
            table[f"S worst {q:.0%} / stay"] = table[f"S worst {q:.0%}"] / table.loc["stay", f"S worst {q:.0%}"]
    return table


#: the shares of the servable pairs whose S_m the summary reports (issue 18: 1, 10, 25, 50 %)
SM_SHARES = (0.01, 0.1, 0.25, 0.5)


def _mubar_summary(build: Mapping[str, Any]) -> list[str]:
    """The summary's μ̄ section (:func:`mubar_summary_table`), transposed: one column per strategy."""
    lines = ["", "## μ̄ over the servable pairs (recomputed from `service`; μ̄ in Mbit/s per vehicle)", ""]
    table = mubar_summary_table(build).T
    if table.empty:
        return lines + ["(no strategy with service rows)"]
    cols = list(table.columns)
    lines += ["| quantity | " + " | ".join(cols) + " |", "| --- | " + " | ".join("---:" for _ in cols) + " |"]
    lines += [f"| {q} | " + " | ".join(_fmt(float(row[c])) for c in cols) + " |" for q, row in table.iterrows()]
    return lines


def summary_markdown(build: Mapping[str, Any], figures: Sequence[str | os.PathLike[str]] = ()) -> str:
    """The Markdown summary: scenario, sizes, metrics per strategy beside the paper's numbers."""
    man = build.get("manifest", {})
    lines = [f"# uavcover report: scenario `{scenario_name(build)}`", ""]
    lines += [f"- contract version: {man.get('contract_version', '?')}",
              f"- published (UTC): {man.get('published_utc', '?')}", ""]
    zones = build.get("zones")
    tracts = build.get("tracts")
    links = build.get("zone_links")
    affected = (float((tracts["population"] * tracts["flooded_fraction"]).sum()) if tracts is not None else None)
    rows = [
        ("people in flooded part of tracts", affected, PAPER["people_affected"]),
        ("evacuees", float(tracts["evacuees"].sum()) if tracts is not None else None, None),
        ("areas A", len(build["areas"]) if "areas" in build else None, PAPER["areas"]),
        ("zones Z", len(zones) if zones is not None else None, PAPER["zones"]),
        ("recharge sites (R)", int(zones["is_recharge"].sum()) if zones is not None else None,
         PAPER["recharge_sites"]),
        ("zone links L (both directions)", len(links) if links is not None else None, None),
        ("zone link max (m)", parameter(build, "zone_link_max_m"), PAPER["zone_link_max_m"]),
        ("steps K", parameter(build, "steps"), PAPER["steps"]),
        ("step (min)", parameter(build, "step_minutes"), PAPER["step_minutes"]),
        ("UAVs D", parameter(build, "drones"), PAPER["drones"]),
        ("battery B (steps)", parameter(build, "battery_steps"), PAPER["battery_steps"]),
        ("window H (steps)", parameter(build, "window_steps"), PAPER["window_steps"]),
        ("road links", len(build["roads"]) if "roads" in build else None, None),
    ]
    lines += ["## Scenario", "", "| quantity | this build | paper |", "| --- | ---: | ---: |"]
    lines += [f"| {q} | {_fmt(v)} | {_fmt(p)} |" for q, v, p in rows]
    lines += ["", "## Metrics per strategy (`metrics.parquet`)", ""]
    if "metrics" in build:
        wide = metrics_wide(build["metrics"])
        cols = list(wide.columns)
        lines += ["| metric | " + " | ".join(cols) + " | paper |",
                  "| --- | " + " | ".join("---:" for _ in cols) + " | --- |"]
        for metric, row in wide.iterrows():
            paper = ""
            if metric == "jain_index":
                paper = ", ".join(f"{k} {v:.2f}" for k, v in PAPER["jain_index"].items())
            lines.append(f"| {metric} | " + " | ".join(_fmt(float(row[c])) for c in cols) + f" | {paper} |")
    else:
        lines.append("(no metrics table in this build)")
    lines += _mubar_summary(build)
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    return "\n".join(lines) + "\n"


def render_report(dataset_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None) -> Path:
    """Render every figure to PNG and write ``summary.md``; return the output folder.

    The output folder is ``out_dir`` if given, else ``<dataset parent>/<dataset name>-report/``
    (a published build is never modified: an ``out_dir`` inside the build is refused).
    Figures: ``<stem>.png`` for each stem of :data:`FIGURES`; the summary: scenario,
    sizes and the per-strategy metrics beside the paper's numbers.
    """
    dataset = Path(dataset_dir).resolve()
    out = default_report_dir(dataset) if out_dir is None else Path(out_dir).resolve()
    if out == dataset or dataset in out.parents:
        raise InputError("report folder is inside the published build; a build must not be modified: "
                         "choose --out elsewhere", path=out, field="out")
    build = read_build(dataset)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"report folder cannot be created ({exc.strerror})", path=out, field="out") from None
    paths = render_figures(build, out)
    (out / "summary.md").write_text(summary_markdown(build, paths), encoding="utf-8")
    return out
