"""The build's stages as plain functions of (scenario, upstream results).

This is the only place that reads settings and hands them, as plain keyword arguments,
to the ``pipeline`` stage functions; ``flows.build`` wraps each stage in a Prefect task
(cached by its inputs).  Every stage returns a small dataclass whose ``figures`` dict is
what the build logs and records in the manifest.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd
import shapely

from pipeline import bounds
from pipeline.config import ScenarioFile
from pipeline.errors import ConfigError, InputError

log = logging.getLogger("uavcover")
#: what every build shows (a display line), not a detail for --verbose
progress_log = logging.getLogger("uavcover.progress")


# --------------------------------------------------------------------------- results
@dataclass
class HazardOut:
    region: Any
    flood: gpd.GeoDataFrame
    water: gpd.GeoDataFrame
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class PeopleOut:
    tracts: gpd.GeoDataFrame
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class RoadsOut:
    links: gpd.GeoDataFrame
    nodes: gpd.GeoDataFrame
    destinations: np.ndarray
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class TrafficOut:
    link_vehicles: np.ndarray  # float64 [L, K], rows in links order
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class AreasOut:
    areas: gpd.GeoDataFrame
    link_area: np.ndarray  # int32 [L]
    vehicles: pd.DataFrame
    steps: int  # K, the horizon resolved (time.horizon): the steps of ``vehicles``
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class ZonesOut:
    zones: gpd.GeoDataFrame
    zone_links: pd.DataFrame
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class RadioOut:
    throughput: pd.DataFrame
    parameters: dict[str, Any]
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class PlanOut:
    plans: pd.DataFrame
    allocation: pd.DataFrame
    service: pd.DataFrame
    metrics: pd.DataFrame
    figures: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- summaries
#: the few figures of a stage that its one progress line shows, in order (every figure is
#: in the manifest's ``figures`` and in the ``--verbose`` log)
SUMMARY_FIGURES: dict[str, tuple[str, ...]] = {
    "hazard": ("flooded_area_km2", "flooded_share_of_land", "flood_polygons"),
    "people": ("tracts", "population", "evacuees"),
    "roads": ("links", "road_length_km", "safe_destinations"),
    "traffic": ("engine", "vehicles", "arrived_at_end", "vehicle_hours"),
    "areas": ("areas", "areas_with_vehicles", "peak_vehicles"),
    "zones": ("zones", "recharge_sites", "zone_links", "unusable_zones"),
    "radio": ("pairs_with_T", "T_max_mbps"),
    "publish": ("tables",),
}


def round_figure(v: Any) -> str:
    """A figure for a log line: 3 significant digits, whole numbers above 1000 with separators."""
    if isinstance(v, bool) or isinstance(v, str):
        return str(v)
    if isinstance(v, int | np.integer):
        return f"{int(v):,}"
    if isinstance(v, float | np.floating):
        f = float(v)
        if not np.isfinite(f):
            return str(f)
        return f"{f:,.0f}" if abs(f) >= 1000 else f"{f:.3g}"
    return str(v)


def summary_line(stage: str, figures: Mapping[str, Any]) -> str:
    """The figures of one stage's progress line, e.g. ``links=674, road_length_km=64.8``.

    ``plan``: one ``strategy objective=... Mbit/s`` part per strategy (with its gap when known).
    """
    if stage == "plan":
        parts = []
        for name, figs in figures.items():
            if isinstance(figs, Mapping) and isinstance(figs.get("objective_mbps"), int | float):
                text = f"{name} objective={round_figure(float(figs['objective_mbps']))} Mbit/s"
                if isinstance(figs.get("gap"), int | float):
                    text += f" (gap {round_figure(float(figs['gap']))})"
                parts.append(text)
        return ", ".join(parts)
    keys = SUMMARY_FIGURES.get(stage, tuple(figures)[:4])
    return ", ".join(f"{k}={round_figure(figures[k])}" for k in keys if k in figures)


# --------------------------------------------------------------------------- inputs
def input_files(sf: ScenarioFile) -> dict[str, Path]:
    """Every input file the scenario names, by setting key (resolved, checked to stay in data_dir)."""
    s = sf.scenario
    keys = {
        "region.polygon": s.region.polygon,
        "hazard.dem": s.hazard.dem if s.hazard.method == "dem" else None,
        "hazard.water_surface": s.hazard.water_surface if s.hazard.method == "dem" else None,
        "hazard.source_polygon": s.hazard.source_polygon,
        "hazard.flood_layer": s.hazard.flood_layer if s.hazard.method == "layer" else None,
        "people.tracts": s.people.tracts,
        "people.population": s.people.population,
        "roads.path": s.roads.path,
        "roads.destinations": s.roads.destinations,
        "traffic.matsim_network": s.traffic.matsim_network if s.traffic.engine == "matsim" else None,
        "traffic.matsim_events": s.traffic.matsim_events if s.traffic.engine == "matsim" else None,
        "traffic.counts": s.traffic.counts if s.traffic.engine == "counts" else None,
        "zones.recharge_sites": s.zones.recharge_sites,
        "radio.snr_table": s.radio.snr_table,
    }
    out: dict[str, Path] = {}
    for key, name in keys.items():
        p = sf.input_path(name, key)
        if p is None:
            continue
        if not p.exists():
            raise InputError(f"input file not found (setting {key})", path=p, field=key)
        out[key] = p
    return out


def synthetic_city_ready(sf: ScenarioFile) -> bool:
    """True unless the scenario's synthetic city is enabled and missing or stale in data_dir."""
    syn = sf.scenario.synthetic
    if not syn.enabled:
        return True
    meta = sf.data_dir / "city.json"
    if not meta.is_file():
        return False
    try:
        m = json.loads(meta.read_text())
        from pipeline.ingest.synthetic import CITY_VERSION

        same = m.get("seed") == syn.seed and float(m.get("scale", -1)) == float(syn.scale)
        return bool(same and m.get("city_version", 1) == CITY_VERSION)
    except (ValueError, TypeError, AttributeError):
        return False


def ensure_synthetic_city(sf: ScenarioFile) -> dict[str, Any]:
    """Generate the synthetic city into data_dir when enabled and missing or stale.

    Returns the manifest's ``synthetic`` record: ``{}`` when disabled, ``{"generated":
    False}`` when the city was already there, else ``{"generated": True, ...summary}``
    (the folder is the manifest's ``data_dir``).
    """
    if not sf.scenario.synthetic.enabled:
        return {}
    if synthetic_city_ready(sf):
        return {"generated": False}
    syn = sf.scenario.synthetic
    from pipeline.ingest.synthetic import generate_city

    t0 = time.perf_counter()
    files = generate_city(sf.data_dir, seed=syn.seed, scale=syn.scale)
    progress_log.info("generated the synthetic city in %s (%.1f s)", sf.data_dir, time.perf_counter() - t0)
    return {"generated": True, **{k: v for k, v in files.summary().items() if not isinstance(v, str)}}


def _file(sf: ScenarioFile, name: str | None, key: str) -> Path:
    """The input file setting ``key`` names (resolved in data_dir); ConfigError when it names none."""
    path = sf.input_path(name, key)
    if path is None:
        raise ConfigError("required input file not given", path=sf.path, field=key)
    return path


def _region(sf: ScenarioFile) -> Any:
    from pipeline.ingest.region import study_region

    r = sf.scenario.region
    if r.bbox is not None:
        return study_region(bbox=r.bbox, bbox_crs=r.bbox_crs, crs=sf.crs)
    if r.polygon is not None:
        return study_region(polygon_path=sf.input_path(r.polygon, "region.polygon"), crs=sf.crs)
    meta = sf.data_dir / "city.json"
    if not meta.is_file():
        raise ConfigError("[region] gives no bbox and the data folder has no city.json", path=sf.path, field="region")
    m = json.loads(meta.read_text())
    return study_region(bbox=m["bbox_m"], bbox_crs=m["crs"], crs=sf.crs)


# --------------------------------------------------------------------------- stages
def stage_hazard(sf: ScenarioFile) -> HazardOut:
    """Stage 1: the flood extent (and the open water), clipped to the study region."""
    from pipeline.ingest import hazard

    h = sf.scenario.hazard
    region = _region(sf)
    if h.method == "dem":
        src = None
        if h.source_polygon:
            from pipeline.ingest._vector import polygons_only, read_vector, to_projected

            p = _file(sf, h.source_polygon, "hazard.source_polygon")
            g = polygons_only(to_projected(read_vector(p, what="flood source"), sf.crs, p), p, "flood source")
            src = shapely.union_all(g.geometry.to_numpy())
        res = hazard.flood_from_dem(
            _file(sf, h.dem, "hazard.dem"),
            crs=sf.crs,
            region=region,
            flood_elevation_m=h.flood_elevation_m if h.water_surface is None else None,
            water_surface_path=sf.input_path(h.water_surface, "hazard.water_surface"),
            sea_level_m=h.sea_level_m,
            source_polygon=src,
            resolution_m=h.resolution_m,
            dem_tile=h.dem_tile,
        )
        flood, water = res.flood, res.water
        figures = {
            "flooded_area_km2": res.flooded_area_m2 / 1e6,
            "region_area_km2": res.region_area_m2 / 1e6,
            "flooded_share_of_region": res.region_share,
            "flooded_share_of_land": res.land_share,
            "dem_resolution_m": res.resolution_m,
            "dem_void_cells": res.void_cells,
            "flood_polygons": len(flood),
        }
    else:
        flood = hazard.read_flood_layer(
            _file(sf, h.flood_layer, "hazard.flood_layer"),
            crs=sf.crs,
            region=region,
            layer=h.flood_layer_name,
            depth_column=h.depth_column,
        )
        water = gpd.GeoDataFrame(geometry=[], crs=sf.crs)
        figures = {
            "flooded_area_km2": float(flood.area.sum()) / 1e6,
            "region_area_km2": region.area / 1e6,
            "flooded_share_of_region": float(flood.area.sum()) / region.area,
            "flood_polygons": len(flood),
        }
    if len(flood) == 0:
        why = (f": no land below the flood elevation ({h.flood_elevation_m:g} m) is connected to open water "
               "(ground <= hazard.sea_level_m); check that the DEM is in metres" if h.method == "dem" else "")
        raise InputError(f"the flood does not reach the study region: nothing to evacuate{why}", field="hazard")
    return HazardOut(region=region, flood=flood, water=water, figures=figures)


def stage_people(sf: ScenarioFile, hz: HazardOut) -> PeopleOut:
    """Stage 2: tracts, population, flooded share and evacuees."""
    from pipeline.ingest import population

    p = sf.scenario.people
    res = population.load_tracts(
        _file(sf, p.tracts, "people.tracts"),
        crs=sf.crs,
        geoid_column=p.geoid_column,
        population_path=sf.input_path(p.population, "people.population"),
        population_column=p.population_column,
        population_geoid_column=p.population_geoid_column,
        geoid_prefix=p.geoid_prefix,
        geoid_width=p.geoid_width,
        layer=p.layer,
        region=hz.region,
        max_unjoined_share=p.max_unjoined_share,
        max_overlap_share=p.max_overlap_share,
    )
    tracts = population.evacuees(res.tracts, hz.flood, hz.water if len(hz.water) else None)
    figures = {
        "tracts": len(tracts),
        "tracts_joined": int(res.joined),
        "population": int(tracts["population"].sum()),
        "evacuees": float(tracts["evacuees"].sum()),
        "tracts_flooded": int((tracts["flooded_fraction"] > 0).sum()),
        "tracts_without_population": len(res.tracts_without_population),
        "population_rows_without_tract": len(res.population_without_tract),
    }
    bounds.at_least(
        figures["evacuees"], p.min_evacuees, what="evacuees (people living in the flooded land)",
        setting="people.min_evacuees",
        detail=(f"{figures['population']:,} people live in the region's {len(tracts)} tracts, "
                f"{figures['tracts_flooded']} of them touched by the flood"),
    )
    return PeopleOut(tracts=tracts, figures=figures)


def stage_roads(sf: ScenarioFile, hz: HazardOut) -> RoadsOut:
    """Stage 3: drivable links (largest strongly connected component) and safe destinations."""
    from pipeline.ingest import roads
    from pipeline.traffic import matsim

    s, r = sf.scenario, sf.scenario.roads
    road_path = _file(sf, r.path, "roads.path")
    net: Any
    if road_path is not None and matsim.is_network_file(road_path):  # its links as they are, by MATSim id
        net = matsim.roads_from_network(matsim.read_network(road_path), crs=sf.crs)
    else:
        net = roads.load_roads(
            road_path,
            crs=sf.crs,
            region=hz.region,
            snap_tolerance_m=r.snap_tolerance_m,
            encoding=r.encoding,
            layer=r.layer,
        )
    elev = None
    flood_elev = None
    if s.hazard.method == "dem" and s.hazard.flood_elevation_m is not None:
        from pipeline.ingest.hazard import sample_elevation_m

        elev = sample_elevation_m(
            _file(sf, s.hazard.dem, "hazard.dem"),
            net.nodes["x_m"].to_numpy(),
            net.nodes["y_m"].to_numpy(),
            sf.crs,
            dem_tile=s.hazard.dem_tile,
        )
        flood_elev = s.hazard.flood_elevation_m
    points = None
    if r.destinations:
        from pipeline.ingest._vector import read_vector, to_projected

        dp = _file(sf, r.destinations, "roads.destinations")
        points = to_projected(read_vector(dp, what="destinations"), sf.crs, dp)
    dest = roads.safe_destinations(
        net.nodes,
        flood=hz.flood,
        node_elevation_m=elev,
        flood_elevation_m=flood_elev,
        margin_m=r.safe_margin_m,
        min_distance_from_flood_m=r.min_distance_from_flood_m,
        points=points,
    )
    figures = {
        "links": len(net.links),
        "nodes": len(net.nodes),
        "road_length_km": float(net.links["length_m"].sum()) / 1e3,
        "safe_destinations": int(len(dest)),
        **{f"report_{k}": v for k, v in net.report.items() if isinstance(v, int | float)},
    }
    return RoadsOut(links=net.links, nodes=net.nodes, destinations=np.asarray(dest), figures=figures)


def _link_origins(links: gpd.GeoDataFrame, tracts: gpd.GeoDataFrame, flood: gpd.GeoDataFrame) -> np.ndarray:
    """int[L]: the tract whose flooded part holds each link's midpoint, else -1."""
    mid = shapely.line_interpolate_point(links.geometry.values, 0.5, normalized=True)
    flooded = gpd.overlay(
        tracts[["geometry"]].assign(tract=np.arange(len(tracts))),
        gpd.GeoDataFrame(geometry=[shapely.union_all(flood.geometry.values)], crs=flood.crs),
        how="intersection",
        keep_geom_type=True,
    )
    out = np.full(len(links), -1, dtype=np.int64)
    if len(flooded) == 0:
        return out
    pts = gpd.GeoDataFrame(geometry=mid, crs=links.crs)
    hit = gpd.sjoin(pts, flooded, how="inner", predicate="within")
    hit = hit[~hit.index.duplicated(keep="first")]
    out[hit.index.to_numpy()] = hit["tract"].to_numpy()
    return out


@dataclass
class TrafficInput:
    """The network and the demand handed to a traffic engine."""

    network: Any
    demand: Any
    figures: dict[str, Any] = field(default_factory=dict)


def traffic_input(sf: ScenarioFile, pe: PeopleOut, hz: HazardOut, rd: RoadsOut) -> TrafficInput:
    """Evacuees on the flooded links of their tract, as vehicles routed to safe destinations."""
    from pipeline.ingest.roads import link_arrays
    from pipeline.traffic import demand as dm
    from pipeline.traffic.engine import Network

    t = sf.scenario.traffic
    arr = link_arrays(rd.links, rd.nodes["node_id"].to_numpy())
    net = Network(
        u=arr["u_index"],
        v=arr["v_index"],
        length_m=arr["length_m"],
        freespeed_mps=arr["freespeed_mps"],
        lanes=arr["lanes"],
        capacity_veh_per_h=arr["capacity_veh_per_h"],
        n_nodes=len(arr["node_id"]),
    )
    dest_index = np.searchsorted(arr["node_id"], rd.destinations)
    tree = dm.routing_tree(net, dest_index)
    origin_tract = _link_origins(rd.links, pe.tracts, hz.flood)
    persons, unplaced = dm.persons_per_link(pe.tracts["evacuees"].to_numpy(), origin_tract, arr["length_m"])
    _check_placed(float(persons.sum()), float(unplaced.sum()), t.max_unplaced_share)
    bounds.within_limit(
        float(persons.sum()) / t.persons_per_vehicle, bounds.MAX_VEHICLES, what="vehicles the evacuation would move",
        limit_name="MAX_VEHICLES", field="traffic.persons_per_vehicle",
        hint=f"{persons.sum():,.0f} evacuees at {t.persons_per_vehicle:g} persons per vehicle",
    )
    bounds.within_limit(
        float(len(arr["length_m"])) * sf.scenario.time.steps, bounds.MAX_LINK_STEPS,
        what=f"link-steps of the traffic result ({len(arr['length_m']):,} links x {sf.scenario.time.steps} steps)",
        limit_name="MAX_LINK_STEPS", field="time.steps",
    )
    nz = np.flatnonzero(persons > 0)
    demand = dm.build_demand(
        nz,
        persons[nz],
        net,
        tree,
        persons_per_vehicle=t.persons_per_vehicle,
        departure=t.departure,
        response_mean_s=t.mean_response_min * 60.0,
        seed=t.seed,
    )
    figures = {
        "persons_placed": float(persons.sum()),
        "persons_unplaced": float(unplaced.sum()),
        "vehicles": int(demand.n_vehicles),
        "vehicles_excluded_unreachable": int(demand.report.get("excluded_vehicles", 0)),
    }
    bounds.at_least(
        figures["vehicles"], t.min_vehicles, what="vehicles leaving the flood", setting="traffic.min_vehicles",
        detail=f"{figures['persons_placed']:,.0f} evacuees at {t.persons_per_vehicle:g} persons per vehicle",
    )
    return TrafficInput(network=net, demand=demand, figures=figures)


def _check_placed(placed: float, unplaced: float, max_share: float) -> None:
    """Evacuees that no flooded road of their tract can take: one WARNING line, or a stop above ``max_share``."""
    total = placed + unplaced
    share = unplaced / total if total > 0 else 0.0
    where = ("their tract has no road link whose midpoint lies in the flooded land (a flood or DEM in the "
             "wrong unit, a sea_level_m too high, or roads that miss the flood)")
    bounds.share_at_most(unplaced, total, max_share, what="evacuees cannot be placed on a road",
                         setting="traffic.max_unplaced_share", detail=where)
    if round(unplaced) >= 1:
        log.warning("%s of %s evacuees (%.1f %%) cannot be placed on a road and are left out: %s",
                    f"{unplaced:,.0f}", f"{total:,.0f}", 100 * share, where)


def run_engine(sf: ScenarioFile, ti: TrafficInput, engine: str | None = None, progress=None) -> Any:
    """Run the scenario's traffic engine (or ``engine``) on ``ti``; check conservation."""
    s, t = sf.scenario, sf.scenario.traffic
    engine = engine or t.engine
    step_s = s.time.step_minutes * 60.0
    horizon_s = s.time.steps * step_s
    if engine == "queue":
        from pipeline.traffic.queue_model import simulate_queue

        res = simulate_queue(
            ti.network,
            ti.demand,
            horizon_s=horizon_s,
            record_step_s=step_s,
            dt_s=t.dt_s,
            effective_vehicle_length_m=t.effective_vehicle_length_m,
            flow_capacity_factor=t.flow_capacity_factor,
            storage_capacity_factor=t.storage_capacity_factor,
            seed=t.seed,
            progress=progress,
        )
    elif engine == "uxsim":
        from pipeline.traffic.uxsim_engine import simulate_uxsim

        res = simulate_uxsim(
            ti.network, ti.demand, horizon_s=horizon_s, record_step_s=step_s, deltan=t.uxsim_deltan,
            effective_vehicle_length_m=t.effective_vehicle_length_m, seed=t.seed, progress=progress,
        )
    else:
        raise ConfigError(f"unknown traffic engine {engine!r}", path=sf.path, field="traffic.engine")
    res.check_conservation()
    return res


def stage_traffic(sf: ScenarioFile, pe: PeopleOut, hz: HazardOut, rd: RoadsOut, progress=None) -> TrafficOut:
    """Stage 4: the evacuation on the network → time-average vehicles per link per step."""
    s, t = sf.scenario, sf.scenario.traffic
    if t.engine in ("matsim", "counts"):
        return _imported_traffic(sf, rd, s.time.step_minutes * 60.0)
    ti = traffic_input(sf, pe, hz, rd)
    res = run_engine(sf, ti, progress=progress)
    figures = {
        "engine": t.engine,
        **ti.figures,
        "arrived_at_end": int(res.arrived[-1]),
        "on_network_at_end": int(res.on_network[-1]),
        "waiting_at_end": int(res.waiting[-1]),
        "vehicle_hours": res.vehicle_hours(),
        "wall_s": float(res.report.get("wall_s", float("nan"))),
    }
    for key in ("max_occupancy_ratio", "max_outflow_ratio"):  # the queue model reports them, UXsim not (NaN)
        ratio = np.asarray(getattr(res, key), dtype=np.float64)
        if ratio.size and np.isfinite(ratio).any():
            figures[key] = float(np.nanmax(ratio))
    for key in ("platoons", "vehicles_simulated", "rounding_difference"):
        if key in res.report:
            figures[f"uxsim_{key}"] = res.report[key]
    return TrafficOut(link_vehicles=res.link_vehicles, figures=figures)


def _required_input(sf: ScenarioFile, name: str | None, key: str) -> Path:
    p = sf.input_path(name, key)
    if p is None:
        raise ConfigError(f"setting {key} is needed by traffic.engine = {sf.scenario.traffic.engine!r}",
                          path=sf.path, field=key)
    return p


def _imported_traffic(sf: ScenarioFile, rd: RoadsOut, step_s: float) -> TrafficOut:
    """Traffic brought in, matched to the roads by ``roads.source_id`` (never by our link_id).

    ``counts``: a link-count table (:mod:`pipeline.traffic.link_counts`).  ``matsim``: the
    time-average vehicles per MATSim link from a MATSim events file on its network, the
    same table computed on the fly; the roads must carry that network's link ids (roads
    read from the same ``network.xml``).
    """
    from pipeline.traffic import matsim
    from pipeline.traffic.link_counts import counts_on_roads, read_link_counts

    t, steps = sf.scenario.traffic, sf.scenario.time.steps
    figures: dict[str, Any] = {"engine": t.engine}
    if t.engine == "matsim":
        source = _required_input(sf, t.matsim_events, "traffic.matsim_events")
        network = matsim.read_network(_required_input(sf, t.matsim_network, "traffic.matsim_network"))
        table = matsim.link_occupancy_from_events(network, source, step_s=step_s, horizon_s=steps * step_s)
        figures["matsim_links"] = len(network.links)
        figures["matsim_vehicle_hours"] = float(table["vehicles"].sum() * step_s / 3600)
        table = table[table["vehicles"] > 0]
    else:
        source = _required_input(sf, t.counts, "traffic.counts")
        table = read_link_counts(source, step_s=step_s)
    lv, rep = counts_on_roads(
        table, rd.links["source_id"].to_numpy(), rd.links["length_m"].to_numpy(), steps=steps, source=source
    )
    figures.update({f"counts_{k}": v for k, v in rep.items()})
    figures["vehicle_hours"] = float(lv.sum() * step_s / 3600)
    return TrafficOut(link_vehicles=lv, figures=figures)


def stage_areas(sf: ScenarioFile, hz: HazardOut, rd: RoadsOut, tr: TrafficOut) -> AreasOut:
    """Stage 5a: k-means areas over the links, their polygons, N(a,k)."""
    from pipeline.coverage import areas

    s = sf.scenario
    mid = shapely.line_interpolate_point(rd.links.geometry.values, 0.5, normalized=True)
    xy = np.column_stack([shapely.get_x(mid), shapely.get_y(mid)])
    length = rd.links["length_m"].to_numpy()
    labels = areas.kmeans_areas(xy, length, s.areas.n_areas, seed=s.areas.seed)
    water = shapely.union_all(hz.water.geometry.values) if len(hz.water) else None
    # the areas partition the land: open water is cut out, so maps and the table agree
    polys = areas.area_polygons(xy, labels, hz.region, link_length_m=length, crs=sf.crs, water=water)
    link_area = areas.link_area_ids(xy, labels, polys)
    veh = areas.vehicles_per_area(tr.link_vehicles, link_area, s.areas.n_areas)
    steps, k_last = areas.clearance_steps(veh, window_steps=s.fleet.window_steps, max_steps=s.time.steps)
    if s.time.horizon == "fixed":
        steps = s.time.steps
    veh = veh[veh["step"] < steps].reset_index(drop=True)
    n_by_area = veh.groupby("area_id")["vehicles"].sum()
    figures = {
        "areas": len(polys),
        "mean_area_km2": float(polys.area.mean()) / 1e6,
        "areas_with_vehicles": int((n_by_area > 0).sum()),
        "peak_vehicles": float(veh.groupby("step")["vehicles"].sum().max()),
        "horizon": s.time.horizon,
        "steps": int(steps),
        "last_step_with_vehicles": k_last,
    }
    return AreasOut(areas=polys, link_area=np.asarray(link_area, dtype=np.int32), vehicles=veh, steps=int(steps),
                    figures=figures)


def stage_zones(sf: ScenarioFile, hz: HazardOut, ar: AreasOut) -> ZonesOut:
    """Stage 5b: zones, recharge sites on dry land, zone links L."""
    from pipeline.coverage import zones as zn

    s, z = sf.scenario, sf.scenario.zones
    axy = ar.areas[["x_m", "y_m"]].to_numpy()
    weight = ar.vehicles.groupby("area_id")["vehicles"].sum().reindex(ar.areas["area_id"], fill_value=0).to_numpy()
    zones = zn.place_zones(
        axy, weight, z.n_zones, seed=z.seed, altitude_m=z.altitude_m, rule=z.rule, region=hz.region, crs=sf.crs
    )
    zxy = zones[["x_m", "y_m"]].to_numpy()
    pts = shapely.points(zxy)
    wet_parts = np.r_[hz.flood.geometry.values, hz.water.geometry.values] if len(hz.water) else hz.flood.geometry.values
    wet = shapely.union_all(wet_parts)
    dry = ~shapely.contains(wet, pts) if wet is not None and not wet.is_empty else np.ones(len(zxy), bool)
    given = None
    if z.recharge_sites:
        from pipeline.ingest._vector import read_vector, to_projected

        p = _file(sf, z.recharge_sites, "zones.recharge_sites")
        g = to_projected(read_vector(p, what="recharge sites"), sf.crs, p)
        given = np.column_stack([g.geometry.x, g.geometry.y])
    is_rech, rep = zn.choose_recharge_sites(
        zxy,
        z.n_recharge,
        dry_mask=dry,
        battery_steps=s.fleet.battery_steps,
        zone_link_max_m=z.zone_link_max_m,
        given_sites_xy=given,
    )
    zones = zones.assign(is_recharge=np.asarray(is_rech, dtype=bool))
    links = zn.zone_links(zxy, z.zone_link_max_m)
    _, comp = zn.zone_graph_components(len(zones), links)
    usable = len(zones) - len(rep.unusable_zones)
    bounds.share_at_least(
        usable, len(zones), z.min_usable_share, what="zones are usable", setting="zones.min_usable_share",
        detail=(f"a zone is usable when a UAV can fly there from a recharge site, cover it and fly back within "
                f"the battery (2 e(z) + 1 <= B = {s.fleet.battery_steps}); {len(links)} zone links under "
                f"zones.zone_link_max_m = {z.zone_link_max_m:g} m, {comp['n_components']} zone-graph components"),
    )
    figures = {
        "zones": len(zones),
        "recharge_sites": int(np.sum(is_rech)),
        "zone_links": len(links),
        "zone_graph_components": comp["n_components"],
        "unusable_zones": len(rep.unusable_zones),
        "max_earliest_reach_steps": rep.max_e,
        "dry_zones": int(dry.sum()),
    }
    if rep.unusable_zones:
        log.warning("%d zones cannot be reached and left within the battery: %s",
                    len(rep.unusable_zones), rep.unusable_zones[:20])
    return ZonesOut(zones=zones, zone_links=links, figures=figures)


def stage_radio(sf: ScenarioFile, ar: AreasOut, zo: ZonesOut) -> RadioOut:
    """Stage 6: T(a,z) for every pair with T > 0, under the scenario's radio model."""
    from pipeline.coverage import radio

    s, r = sf.scenario, sf.scenario.radio
    params = r.parameters()
    table_path = sf.input_path(r.snr_table, "radio.snr_table")
    table = radio.load_snr_table(table_path) if table_path is not None else None
    zxyz = zo.zones[["x_m", "y_m", "altitude_m"]].to_numpy()
    thr = radio.throughput_table(ar.areas[["x_m", "y_m"]].to_numpy(), zxyz, params, snr_table=table)
    manifest = radio.radio_parameters(params, uav_altitude_m=s.zones.altitude_m, snr_table=table)
    t = thr["throughput_mbps"]
    figures = {
        "radio_model": params.model,
        "pairs_with_T": len(thr),
        "pairs_total": len(ar.areas) * len(zo.zones),
        "T_max_mbps": float(t.max()) if len(thr) else 0.0,
        "T_mean_mbps": float(t.mean()) if len(thr) else 0.0,
    }
    return RadioOut(throughput=thr, parameters=manifest, figures=figures)


def plan_instance(sf: ScenarioFile, ar: AreasOut, zo: ZonesOut, ra: RadioOut):
    """The planning :class:`~pipeline.planning.instance.Instance` of the stages' outputs."""
    from pipeline.planning.instance import Instance

    s = sf.scenario
    return Instance.from_tables(
        zo.zones,
        zo.zone_links,
        ra.throughput,
        ar.vehicles,
        drones=s.fleet.drones,
        battery_steps=s.fleet.battery_steps,
        window_steps=s.fleet.window_steps,
        n_areas=len(ar.areas),
        steps=ar.steps,
    )


def start_sites_parameter(sf: ScenarioFile, ar: AreasOut, zo: ZonesOut, ra: RadioOut) -> list[int]:
    """``parameters.start_sites`` (contract 2): each UAV's start site, the same for every strategy."""
    from pipeline.planning.start import start_sites

    return [int(z) for z in start_sites(plan_instance(sf, ar, zo, ra))]


def stage_plan(sf: ScenarioFile, ar: AreasOut, zo: ZonesOut, ra: RadioOut) -> PlanOut:
    """Stage 7: every strategy's plan, spectrum allocation, service and metrics, for the
    scenario's objective (``planning.objective``, ``planning.alpha``)."""
    from pipeline.planning.objectives import Objective
    from pipeline.planning.run import run_strategies

    s = sf.scenario
    inst = plan_instance(sf, ar, zo, ra)
    objective = Objective(s.planning.objective, s.planning.alpha)
    out = run_strategies(inst, s.planning.strategies, objective=objective, time_limit_s=s.planning.time_limit_s,
                         workers=s.planning.workers)
    return PlanOut(plans=out.plans, allocation=out.allocation, service=out.service, metrics=out.metrics,
                   figures=out.figures)
