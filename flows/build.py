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

from flows import registry, stages
from flows.inputs import manifest_inputs, resolve_inputs
from pipeline import __version__
from pipeline.config import ScenarioFile
from pipeline.dataset.publish import check_replaceable, check_root, file_sha256, publish, scenario_lock
from pipeline.dataset.tables import zone_link_lines
from pipeline.errors import ConfigError
from schemas import empty_table

log = logging.getLogger("uavcover")

#: a runner calls ``fn(*args)`` for stage ``name``; it may cache, log, show progress
Runner = Callable[..., Any]

#: the stages run, in order (the registry's)
STAGES = registry.STAGE_NAMES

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


def run_stages(sf: ScenarioFile, runner: Runner, on_stage=None) -> tuple[dict[str, Any], dict[str, float]]:
    """Run the computing stages of :data:`flows.registry.STAGES` in order; return results and seconds.

    Each stage gets the scenario and the results of its ``upstream`` stages (by name, in
    the registry's order); a stage whose ``runs(scenario)`` is false is left out.
    """
    results: dict[str, Any] = {}
    timings: dict[str, float] = {}
    for st in registry.STAGES:
        if st.fn is None or not st.runs(sf.scenario):
            continue
        t0 = time.perf_counter()
        try:
            out = runner(st.name, st.fn, sf, *(results[u] for u in st.upstream))
        except ConfigError as exc:  # a setting the stage refused: name the file and section
            if exc.path is None:
                exc.path = str(sf.path)
                if exc.field and "." not in exc.field and st.section:
                    exc.field = f"{st.section}.{exc.field}"
            raise
        secs = time.perf_counter() - t0
        timings[st.name] = round(secs, 3)
        results[st.name] = out
        figs = getattr(out, "figures", {}) or {}
        log.debug("stage %-8s %6.1f s  %s", st.name, secs, _figures_line(figs))  # every figure: --verbose
        if on_stage is not None:
            on_stage(st.name, secs, figs)
    return results, timings


def _tables(results: Mapping[str, Any]) -> dict[str, Any]:
    """The contract's tables from the stages' results."""
    hz, pe, rd, ar, zo, ra = (results[n] for n in ("hazard", "people", "roads", "areas", "zones", "radio"))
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
    if "plan" in results:
        pl = results["plan"]
        tables.update(plans=pl.plans, allocation=pl.allocation, service=pl.service, metrics=pl.metrics)
    else:  # every build holds every table: no planning, no rows
        tables.update({t: empty_table(t) for t in ("plans", "allocation", "service", "metrics")})
    return tables


def planning_notes(s: Any, plan_figures: Mapping[str, Any]) -> dict[str, Any]:
    """``manifest.planning``: the objective, and under ``bounds`` why each strategy
    without a certified bound has none (its ``upper_bound``/``gap`` metrics are left out)."""
    return {
        "objective": s.planning.objective,
        "alpha": float(s.planning.alpha),
        "time_limit_s": float(s.planning.time_limit_s),
        "workers": s.planning.workers,
        "bounds": {name: f["bound_reason"] for name, f in plan_figures.items()
                   if isinstance(f, Mapping) and f.get("bound_reason")},
    }


def _execute(sf: ScenarioFile, runner: Runner, on_stage) -> dict[str, Any]:
    s = sf.scenario
    synthetic = stages.ensure_synthetic_city(sf)
    inputs = resolve_inputs(sf, stages.input_files(sf))  # every file a reader opens, VRT sources checked
    results, timings = run_stages(sf, runner, on_stage)
    figures = {name: getattr(out, "figures", {}) or {} for name, out in results.items()}
    ar, ra = results["areas"], results["radio"]
    tables = _tables(results)

    manifest = {
        "scenario": s.name,
        "description": s.description,
        "parameters": {**s.manifest_parameters(steps=ar.steps), "radio": ra.parameters,
                       "start_sites": stages.start_sites_parameter(sf, ar, results["zones"], ra)},
        "settings": s.model_dump(mode="json"),
        "scenario_file": {"path": str(sf.path), "sha256": file_sha256(sf.path)},
        "data_dir": str(sf.data_dir),
        "inputs": manifest_inputs(inputs),
        "synthetic": synthetic,
        "versions": versions(),
        "stage_seconds": timings,
        # the stages served by the stage cache (flows.cache) rather than computed by this build
        "stages_from_cache": list(getattr(runner, "cached", [])),
        "figures": figures,
        "planning": planning_notes(s, figures.get("plan", {})),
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
