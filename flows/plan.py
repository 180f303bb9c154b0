"""``uavcover plan``: re-plan a published build with other fleet settings, publish a checkable build.

The instance is read through the checked reader (:mod:`pipeline.dataset.read`: every table
of the contract present, every hash as published); the new build carries the instance's
geography and instance tables unchanged and replaces its ``plans``, ``allocation``,
``service`` and ``metrics``.  The output folder may only be new or a previous build
(:func:`pipeline.dataset.publish.check_replaceable`), checked before anything is planned.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline.dataset.publish import MANIFEST, check_replaceable, check_root, publish
from pipeline.dataset.read import read_build
from pipeline.errors import InstanceError
from pipeline.planning.instance import Instance
from pipeline.planning.run import run_strategies

INSTANCE_TABLES = ("zones", "zone_links", "throughput", "vehicles")
PLAN_TABLES = ("plans", "allocation", "service", "metrics")


def load_instance_tables(folder: str | Path) -> dict[str, Any]:
    """Every table of the published build in ``folder`` but its plans, and its manifest (``"manifest"``)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InstanceError("instance folder not found", path=folder)
    missing = [t for t in INSTANCE_TABLES if not (folder / f"{t}.parquet").is_file()]
    if missing:
        raise InstanceError(
            f"missing instance table(s) {missing}; an instance needs {list(INSTANCE_TABLES)}", path=folder
        )
    if not (folder / MANIFEST).is_file():
        raise InstanceError("not a published build (manifest.json missing): 'uavcover plan' re-plans a build "
                            "published by 'uavcover build'", path=folder)
    build = read_build(folder)
    return {k: v for k, v in build.items() if k not in PLAN_TABLES}


def plan_instance_dir(
    instance: str | Path,
    *,
    strategies: Sequence[str],
    drones: int,
    battery_steps: int,
    window_steps: int,
    time_limit_s: float = 600.0,
    objective: str = "leximin",
    alpha: float = 1.0,
    workers: int | str = "auto",
    out: str | Path,
) -> Path:
    """Plan the build in ``instance`` for ``objective`` (``alpha`` for alpha-fair) and
    publish it, with the new plans, at ``out`` (atomically, validated).  ``workers``: the
    LPs ``optimized`` solves side by side (``planning.workers`` of a build)."""
    from pipeline.config import WORKERS_CAP, valid_workers
    from pipeline.planning.objectives import Objective
    from pipeline.planning.run import check_strategy
    from pipeline.planning.start import start_sites

    obj = Objective(objective, alpha)  # a bad objective or alpha: one line, before anything is read
    for name in strategies:
        check_strategy(name)
    if not (isinstance(time_limit_s, int | float) and math.isfinite(time_limit_s) and time_limit_s > 0):
        raise InstanceError(f"time limit must be a positive number of seconds, got {time_limit_s!r}",
                            field="time_limit_s")
    if not valid_workers(workers):
        raise InstanceError(f"workers must be \"auto\" or an integer from 1 to {WORKERS_CAP}, got {workers!r}",
                            field="workers")
    out = Path(out).resolve()
    check_root(out.parent)
    check_replaceable(out)  # before planning: never plan for minutes and then refuse
    instance = Path(instance)
    tables = load_instance_tables(instance)
    meta = tables.pop("manifest")
    inst = Instance.from_tables(
        tables["zones"], tables["zone_links"], tables["throughput"], tables["vehicles"],
        drones=drones, battery_steps=battery_steps, window_steps=window_steps,
        n_areas=len(tables["areas"]), steps=meta["parameters"].get("steps"),
    )
    res = run_strategies(inst, strategies, objective=obj, time_limit_s=time_limit_s, workers=workers)
    tables.update(plans=res.plans, allocation=res.allocation, service=res.service, metrics=res.metrics)
    params = dict(meta["parameters"])
    params.update(drones=drones, battery_steps=battery_steps, window_steps=window_steps, steps=inst.steps,
                  start_sites=[int(z) for z in start_sites(inst)], **obj.manifest())
    manifest = {
        "parameters": params,
        "instance": {"path": str(instance.resolve()), "scenario": meta.get("scenario"),
                     "published_utc": meta.get("published_utc"),
                     "tables": {t: meta["tables"][t]["sha256"] for t in INSTANCE_TABLES}},
        "strategies": list(strategies),
        "time_limit_s": time_limit_s,
        "figures": {"plan": res.figures},
        "planning": {**obj.manifest(), "time_limit_s": time_limit_s, "workers": workers,
                     "bounds": {n: f["bound_reason"] for n, f in res.figures.items() if f.get("bound_reason")}},
    }
    result = publish(out.parent, out.name, tables, manifest)
    return result.path
