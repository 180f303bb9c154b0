"""The build of one scenario: run the stages in order, then publish, all at once.

``execute_build`` is the one code path: it runs each stage of :mod:`flows.stages`
through a *runner* (a plain call, or a Prefect task with caching: see
:mod:`flows.prefect_flows`), assembles the manifest and publishes the tables with
:func:`pipeline.dataset.publish.publish`.  ``flows.run.run_build`` is what ``uavcover build`` calls.
"""

from __future__ import annotations

import importlib.metadata as md
import logging
import platform
import time
from collections.abc import Callable, Mapping
from typing import Any

from flows import stages
from pipeline import __version__
from pipeline.config import ScenarioFile
from pipeline.dataset.publish import check_replaceable, check_root, file_sha256, publish, scenario_lock
from pipeline.dataset.tables import zone_link_lines
from pipeline.errors import ConfigError
from schemas import empty_table

log = logging.getLogger("uavcover")

#: a runner calls ``fn(*args)`` for stage ``name``; it may cache, log, show progress
Runner = Callable[..., Any]

STAGES = ("hazard", "people", "roads", "traffic", "areas", "zones", "radio", "plan", "publish")

MAIN_PACKAGES = (
    "numpy", "scipy", "pandas", "pyarrow", "geopandas", "shapely", "pyproj", "pyogrio", "rasterio",
    "scikit-learn", "osmnx", "networkx", "lxml", "highspy", "cvxpy", "clarabel", "prefect", "uxsim",
)


def plain_runner(name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Run a stage directly."""
    return fn(*args, **kwargs)


def versions() -> dict[str, str]:
    out = {"uavcover": __version__, "python": platform.python_version()}
    for p in MAIN_PACKAGES:
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            pass
    return out


def _figures_line(figs: Mapping[str, Any]) -> str:
    parts = []
    for k, v in figs.items():
        if isinstance(v, float):
            parts.append(f"{k}={v:.4g}")
        elif isinstance(v, int | str):
            parts.append(f"{k}={v}")
    return ", ".join(parts)


#: the settings section a stage's unqualified errors belong to
_STAGE_SECTION = {"hazard": "hazard", "people": "people", "roads": "roads", "traffic": "traffic",
                  "areas": "areas", "zones": "zones", "radio": "radio", "plan": "planning"}


def execute_build(sf: ScenarioFile, runner: Runner = plain_runner, *, on_stage=None) -> dict[str, Any]:
    """Run every stage of ``sf`` through ``runner`` and publish; return a summary.

    The output root is checked, the scenario's lock taken and the target checked to hold
    nothing but a previous build first, so that a second concurrent build of the same
    scenario, or a build over a user's folder, is refused before it computes anything.
    ``on_stage(name, seconds, figures)`` is called after each stage (progress display).
    """
    check_root(sf.output_root)
    with scenario_lock(sf.output_root, sf.scenario.name, sf.scenario.publish.lock_timeout_s):
        check_replaceable(sf.output_root / sf.scenario.name)
        return _execute(sf, runner, on_stage)


def _execute(sf: ScenarioFile, runner: Runner, on_stage) -> dict[str, Any]:
    s = sf.scenario
    timings: dict[str, float] = {}
    figures: dict[str, Any] = {}

    def run(name: str, fn: Callable[..., Any], *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            out = runner(name, fn, *args)
        except ConfigError as exc:  # a setting the stage refused: name the file and section
            if exc.path is None:
                exc.path = str(sf.path)
                if exc.field and "." not in exc.field and name in _STAGE_SECTION:
                    exc.field = f"{_STAGE_SECTION[name]}.{exc.field}"
            raise
        secs = time.perf_counter() - t0
        timings[name] = round(secs, 3)
        figs = getattr(out, "figures", {}) or {}
        figures[name] = figs
        log.debug("stage %-8s %6.1f s  %s", name, secs, _figures_line(figs))  # every figure: --verbose
        if on_stage is not None:
            on_stage(name, secs, figs)
        return out

    synthetic = stages.ensure_synthetic_city(sf)
    inputs = stages.input_files(sf)
    hz = run("hazard", stages.stage_hazard, sf)
    pe = run("people", stages.stage_people, sf, hz)
    rd = run("roads", stages.stage_roads, sf, hz)
    tr = run("traffic", stages.stage_traffic, sf, pe, hz, rd)
    ar = run("areas", stages.stage_areas, sf, hz, rd, tr)
    zo = run("zones", stages.stage_zones, sf, hz, ar)
    ra = run("radio", stages.stage_radio, sf, ar, zo)
    tables: dict[str, Any] = {
        "flood": hz.flood,
        "tracts": pe.tracts[["geoid", "geometry", "population", "flooded_fraction", "evacuees"]],
        "roads": rd.links.assign(area_id=ar.link_area),
        "areas": ar.areas,
        "zones": zo.zones,
        "zone_links": zone_link_lines(zo.zones, zo.zone_links),
        "throughput": ra.throughput,
        "vehicles": ar.vehicles,
    }
    if s.planning.enabled and s.planning.strategies:
        pl = run("plan", stages.stage_plan, sf, ar, zo, ra)
        tables.update(plans=pl.plans, allocation=pl.allocation, service=pl.service, metrics=pl.metrics)
    else:  # every build holds every table: no planning, no rows
        tables.update({t: empty_table(t) for t in ("plans", "allocation", "service", "metrics")})

    manifest = {
        "scenario": s.name,
        "description": s.description,
        "parameters": {**s.manifest_parameters(steps=ar.steps), "radio": ra.parameters},
        "settings": s.model_dump(mode="json"),
        "scenario_file": {"path": str(sf.path), "sha256": file_sha256(sf.path)},
        "data_dir": str(sf.data_dir),
        "inputs": {k: {"path": str(p), "sha256": file_sha256(p)} for k, p in inputs.items() if p.is_file()},
        "synthetic": synthetic,
        "versions": versions(),
        "stage_seconds": timings,
        "figures": figures,
        "crs": sf.crs,
        "crs_source": sf.crs_source,
    }
    t0 = time.perf_counter()
    res = runner(  # the publish stage goes through the runner too (Prefect: the 'publish' subflow)
        "publish",
        publish,
        sf.output_root,
        s.name,
        tables,
        manifest,
        keep_history=s.publish.keep_history,
        lock_timeout_s=s.publish.lock_timeout_s,
    )
    timings["publish"] = round(time.perf_counter() - t0, 3)
    log.debug("published %s (%d tables) in %.1f s", res.path, len(tables), timings["publish"])
    if on_stage is not None:
        on_stage("publish", timings["publish"], {"tables": len(tables)})
    return {"path": str(res.path), "stage_seconds": timings, "figures": figures}
