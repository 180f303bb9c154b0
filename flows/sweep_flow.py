"""The ``sweep`` Prefect flow: one ``build-variant`` task per variant on a Dask task runner.

See :mod:`flows.sweep` (the command, the grid, the table and the figure).  The stages of
each variant run as the cached stage tasks of :mod:`flows.prefect_flows` inside the
variant's task; the stage cache is the flow's (``cache_dir`` parameter, default
``<output_root>/.stage-cache``), so every Dask worker, local or remote, reads and fills the
same records: nothing depends on a worker's environment.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact, create_table_artifact
from prefect.cache_policies import NO_CACHE

from flows import prefect_flows as pf
from flows import registry
from flows.cache import cache_dir as default_cache_dir
from flows.sweep_table import check_variants, sweep_table, variant_rows, write_outputs
from flows.variants import overrides_text, resolve_variant, variant_label, variant_name
from pipeline.config import ScenarioFile, load_scenario


class _TaskRunner:
    """Runs each stage as the cached :func:`~flows.prefect_flows.stage_task` (nested in the variant task)."""

    def __init__(self, sf: ScenarioFile, cache: str) -> None:
        self.sf = sf
        self.cache = cache
        self.keys: dict[str, str] | None = None
        self.handles: dict[str, Any] = {}
        self.cached: list[str] = []

    def __call__(self, name: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        if name not in pf.COMPUTED:
            return fn(*args, **kwargs)
        if self.keys is None:
            self.keys = pf.stage_keys(self.sf)
        upstream = [self.handles[u] for u in registry.stage(name).upstream]
        h = pf.run_stage_task(name, self.keys[name], self.sf, upstream, self.cache)
        if h.cached:
            self.cached.append(name)
        self.handles[name] = h
        return h.value


def _variant_task_name(parameters: dict[str, Any]) -> str:
    return f"build {overrides_text(parameters.get('overrides') or {}) or 'base'}"


def _run_name() -> str:
    from prefect.runtime import task_run

    return _variant_task_name(task_run.parameters)


@task(name="build-variant", task_run_name=_run_name, cache_policy=NO_CACHE, persist_result=False, retries=0)
def build_variant(scenario: str, overrides: dict[str, Any], output_root: str | None, data_dir: str | None,
                  cache: str) -> dict:
    """Build and publish one variant (dataset ``<name>-<label>``); return its summary."""
    from flows.build import execute_build

    base = load_scenario(scenario, data_dir=data_dir, output_root=output_root)
    variant = resolve_variant(scenario, data_dir=data_dir, output_root=output_root, overrides=overrides,
                              name=variant_name(base.scenario.name, overrides))
    runner = _TaskRunner(variant.sf, cache)
    res = execute_build(variant.sf, runner)
    label = variant_label(overrides)
    get_run_logger().info("variant %s: published %s, %d stages from cache", label, res["path"], len(runner.cached))
    return {"label": label, "overrides": overrides, "path": res["path"], "cached": runner.cached,
            "stage_seconds": res["stage_seconds"]}


def _keys_of(variants: list[dict[str, Any]]) -> list[str]:
    keys: set[str] = set()
    for ov in variants:
        stack = [("", ov)]
        while stack:
            prefix, d = stack.pop()
            for k, v in d.items():
                if isinstance(v, dict):
                    stack.append((f"{prefix}{k}.", v))
                else:
                    keys.add(f"{prefix}{k}")
    return sorted(keys)


def _artifacts(name: str, table: Any, files: dict[str, Path], n: int) -> None:
    key = re.sub(r"[^a-z0-9-]+", "-", f"sweep-{name}".lower()).strip("-")
    records = table.drop(columns=["path"]).to_dict("records")
    create_table_artifact(records, key=key, description=f"Sweep of {name}: {n} variants")
    lines = [f"# Sweep of `{name}` ({n} variants)", ""]
    lines += [f"- {kind}: `{p}`" for kind, p in sorted(files.items())]
    create_markdown_artifact("\n".join(lines), key=f"{key}-files", description=f"Sweep of {name}: files")


@flow(name="sweep", validate_parameters=True, persist_result=False, log_prints=False)
def sweep(
    scenario: str,
    variants: list[dict[str, Any]],
    output_root: str | None = None,
    data_dir: str | None = None,
    cache_dir: str | None = None,
    warm_first: bool = True,
) -> list[dict[str, Any]]:
    """Build every variant (a list of nested override dicts); write the table and figure; return the rows."""
    from pipeline.errors import ConfigError

    if not variants:
        raise ConfigError("a sweep needs at least one variant", field="variants")
    check_variants(scenario, variants, output_root=output_root, data_dir=data_dir)
    sf = load_scenario(scenario, data_dir=data_dir, output_root=output_root)
    cache = str(Path(cache_dir) if cache_dir else default_cache_dir(sf.output_root))
    results = []
    rest = list(variants)
    if warm_first:  # fill the stage cache once, then fan out
        results.append(build_variant.submit(scenario, rest.pop(0), output_root, data_dir, cache).result())
    futures = [build_variant.submit(scenario, ov, output_root, data_dir, cache) for ov in rest]
    results += [f.result() for f in futures]
    rows = [r for res in results for r in variant_rows(res["label"], res["overrides"], res["path"],
                                                      len(res["cached"]))]
    keys = _keys_of(variants)
    table = sweep_table(rows, keys)
    files = write_outputs(table, keys, Path(sf.output_root), sf.scenario.name)
    _artifacts(sf.scenario.name, table, files, len(variants))
    get_run_logger().info("sweep: %d variants, table %s; cached stages per variant: %s", len(variants),
                          files["parquet"], {r["label"]: len(r["cached"]) for r in results})
    return table.to_dict("records")


def dask_task_runner(*, address: str | None = None, n_workers: int = 2) -> Any:
    """A ``DaskTaskRunner``: on the cluster at ``address``, else a local cluster of ``n_workers`` processes.

    The local workers share this machine's cores: each gets ``UAVCOVER_PLAN_WORKERS`` =
    max(1, usable cores // ``n_workers``) (:func:`local_plan_workers`), the LPs its
    ``optimized`` planner solves side by side when ``planning.workers`` is ``"auto"``, so
    that 2 builds on 2 cores do not run 4 LPs.  A remote cluster's workers keep their own
    environment (set the variable there, or ``planning.workers`` in the scenario)."""
    from prefect_dask import DaskTaskRunner

    from pipeline.planning.workers import WORKERS_ENV

    if address:
        return DaskTaskRunner(address=address)
    env = {WORKERS_ENV: str(local_plan_workers(n_workers))}
    return DaskTaskRunner(cluster_kwargs={"n_workers": n_workers, "threads_per_worker": 1, "processes": True,
                                          "dashboard_address": None, "host": "127.0.0.1", "env": env})


def local_plan_workers(n_workers: int) -> int:
    """The planner's ``workers`` in each of ``n_workers`` local Dask processes: their share of the usable cores."""
    from pipeline.planning.workers import usable_cores

    return max(1, usable_cores() // max(1, n_workers))
