"""Sweeps: one build per variant (fleet size, battery, H, flood elevation, seeds) fanned out on Dask.

``sweep`` is a Prefect flow whose task runner is ``prefect-dask``'s ``DaskTaskRunner``:
a local cluster by default (``n_workers`` processes, one thread each) or an existing
cluster by ``dask_address`` (``tcp://host:8786``).  Each variant is one task that builds
the scenario with the variant's overrides and publishes ``<output_root>/<name>-<label>/``;
the stages inside it are the same cached stage tasks as ``build-scenario``
(:func:`flows.prefect_flows.stage_task`), so variants that differ only in the fleet share
every stage up to radio.  The first variant runs alone to fill that cache, the others
then run in parallel.  The summary table (variant, strategy, objective, Jain, ...) is
written to ``<output_root>/sweep-<name>.csv`` and published as a table artifact.

Dask workers are separate processes: without a real server each would start its own
ephemeral Prefect API (measured: 47 s for 8 small tasks instead of 1.5 s), so a sweep on
Dask needs ``PREFECT_API_URL`` pointing at a running server; :func:`main` refuses
otherwise.  The default task runner of every other flow stays in-process.

    python -m flows.sweep SCENARIO --set fleet.drones=2,3,4,5 [--workers 2] [--dask-address ADDR]
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def variant_label(overrides: Mapping[str, Any]) -> str:
    """A dataset-name suffix for a variant: ``fleet.drones=4`` -> ``drones-4``."""
    parts = []
    for section, kv in sorted(overrides.items()):
        if isinstance(kv, Mapping):
            for k, v in sorted(kv.items()):
                parts.append(f"{k}-{v}")
        else:
            parts.append(f"{section}-{kv}")
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", "-".join(parts))[:40] or "base"


def grid(values: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """The cartesian product of ``{"fleet.drones": [2, 4], ...}`` as nested override dicts (sorted)."""
    import itertools

    keys = sorted(values)
    out = []
    for combo in itertools.product(*(values[k] for k in keys)):
        ov: dict[str, Any] = {}
        for key, v in zip(keys, combo, strict=True):
            section, name = key.split(".", 1)
            ov.setdefault(section, {})[name] = v
        out.append(ov)
    return out


def summary_rows(
    label: str, overrides: Mapping[str, Any], figures: Mapping[str, Any], path: str, stages_cached: int = 0
) -> list[dict]:
    """One row per strategy: variant, strategy, objective (Mbps), Jain index, mean total throughput, gap, cache use."""
    rows = []
    for strategy, f in sorted((figures.get("plan") or {}).items()):
        if not isinstance(f, Mapping):
            continue
        rows.append({
            "variant": label,
            "overrides": json_compact(overrides),
            "strategy": strategy,
            "objective_mbps": f.get("objective_mbps"),
            "jain_index": f.get("jain_index"),
            "mean_total_throughput_mbps": f.get("mean_total_throughput_mbps"),
            "gap": f.get("gap"),
            "stages_cached": stages_cached,
            "path": path,
        })
    return rows


def json_compact(x: Any) -> str:
    import json

    return json.dumps(x, sort_keys=True, separators=(",", ":"))


# --------------------------------------------------------------------------- Prefect
from prefect import flow, get_run_logger, task  # noqa: E402
from prefect.artifacts import create_table_artifact  # noqa: E402
from prefect.cache_policies import NO_CACHE  # noqa: E402

from flows import prefect_flows as _pf  # noqa: E402,F401  (sets the offline defaults before prefect loads)


class _TaskRunner:
    """Runs each stage as the cached :func:`~flows.prefect_flows.stage_task` (nested in the variant task)."""

    def __init__(self, sf: Any) -> None:
        self.sf = sf
        self.keys: dict[str, str] | None = None
        self.handles: dict[str, Any] = {}
        self.cached: list[str] = []

    def __call__(self, name: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        from flows import prefect_flows as pf
        from flows import registry

        if name not in pf.COMPUTED:
            return fn(*args, **kwargs)
        if self.keys is None:
            self.keys = pf.stage_keys(self.sf)
        upstream = [self.handles[u] for u in registry.stage(name).upstream]
        state = pf.stage_task.with_options(name=f"{name}-stage")(name, self.keys[name], self.sf, upstream,
                                                                 return_state=True)
        value = state.result()
        if state.name == "Cached":
            self.cached.append(name)
        self.handles[name] = pf._handle(name, self.keys[name], value, cached=state.name == "Cached")
        return value


@task(name="build-variant", cache_policy=NO_CACHE, persist_result=False, retries=0)
def build_variant(scenario: str, overrides: dict[str, Any], output_root: str | None, data_dir: str | None) -> dict:
    """Build and publish one variant (dataset ``<name>-<label>``); return its summary."""
    from flows.build import execute_build
    from pipeline.config import load_scenario

    base = load_scenario(scenario, data_dir=data_dir, output_root=output_root)
    label = variant_label(overrides)
    sf = load_scenario(scenario, data_dir=data_dir, output_root=output_root,
                       overrides={**overrides, "name": f"{base.scenario.name}-{label}"})
    runner = _TaskRunner(sf)
    res = execute_build(sf, runner)
    get_run_logger().info("variant %s: published %s, %d stages from cache", label, res["path"], len(runner.cached))
    return {"label": label, "overrides": overrides, "path": res["path"], "figures": res["figures"],
            "cached": runner.cached, "stage_seconds": res["stage_seconds"]}


@flow(name="sweep", validate_parameters=True, persist_result=False, log_prints=False)
def sweep(
    scenario: str,
    variants: list[dict[str, Any]],
    output_root: str | None = None,
    data_dir: str | None = None,
    warm_first: bool = True,
) -> list[dict[str, Any]]:
    """Build every variant (a list of nested override dicts); return the summary rows, sorted by variant."""
    from pipeline.config import load_scenario

    if not variants:
        from pipeline.errors import ConfigError

        raise ConfigError("a sweep needs at least one variant", field="variants")
    results = []
    rest = list(variants)
    if warm_first:  # fill the stage cache once, then fan out
        results.append(build_variant.submit(scenario, rest.pop(0), output_root, data_dir).result())
    futures = [build_variant.submit(scenario, ov, output_root, data_dir) for ov in rest]
    results += [f.result() for f in futures]
    rows = [r for res in results for r in summary_rows(res["label"], res["overrides"], res["figures"], res["path"],
                                                      len(res["cached"]))]
    rows.sort(key=lambda r: (r["variant"], r["strategy"]))
    sf = load_scenario(scenario, data_dir=data_dir, output_root=output_root)
    import pandas as pd

    table = pd.DataFrame(rows)
    out = Path(sf.output_root) / f"sweep-{sf.scenario.name}.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(out, index=False)
    create_table_artifact(rows, key=re.sub(r"[^a-z0-9-]+", "-", f"sweep-{sf.scenario.name}".lower()),
                          description=f"Sweep of {sf.scenario.name}: {len(variants)} variants")
    get_run_logger().info("sweep: %d variants, summary %s; cached stages per variant: %s", len(variants), out,
                          {r["label"]: len(r["cached"]) for r in results})
    return rows


def dask_task_runner(*, address: str | None = None, n_workers: int = 2) -> Any:
    """A ``DaskTaskRunner``: on the cluster at ``address``, else a local cluster of ``n_workers`` processes."""
    from prefect_dask import DaskTaskRunner

    if address:
        return DaskTaskRunner(address=address)
    return DaskTaskRunner(cluster_kwargs={"n_workers": n_workers, "threads_per_worker": 1, "processes": True,
                                          "dashboard_address": None, "host": "127.0.0.1"})


def run_sweep(
    scenario: str | Path,
    variants: list[dict[str, Any]],
    *,
    output_root: str | Path | None = None,
    data_dir: str | Path | None = None,
    dask_address: str | None = None,
    n_workers: int = 2,
) -> list[dict[str, Any]]:
    """Run :func:`sweep` on Dask (local cluster, or ``dask_address``); results cached beside the outputs."""
    from prefect.settings import PREFECT_RESULTS_LOCAL_STORAGE_PATH, temporary_settings

    from flows.prefect_flows import results_dir
    from pipeline.config import load_scenario

    sf = load_scenario(scenario, data_dir=data_dir, output_root=output_root)
    store = str(results_dir(sf.output_root).resolve())
    os.environ["PREFECT_RESULTS_LOCAL_STORAGE_PATH"] = store  # inherited by local Dask workers
    runner = dask_task_runner(address=dask_address, n_workers=n_workers)
    with temporary_settings({PREFECT_RESULTS_LOCAL_STORAGE_PATH: store}):
        return sweep.with_options(task_runner=runner)(
            str(Path(scenario).resolve()), variants,
            output_root=None if output_root is None else str(Path(output_root).resolve()),
            data_dir=None if data_dir is None else str(Path(data_dir).resolve()),
        )


def _parse_values(items: Sequence[str]) -> dict[str, list[Any]]:
    import tomllib

    out: dict[str, list[Any]] = {}
    for item in items:
        key, _, vals = item.partition("=")
        if "." not in key or not vals:
            raise SystemExit(f"--set {item!r}: expected SECTION.KEY=V1,V2,...")
        out[key] = [tomllib.loads(f"v = {v}")["v"] for v in vals.split(",")]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m flows.sweep", description="Build a grid of scenario variants on Dask.")
    p.add_argument("scenario", type=Path)
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=V1,V2",
                   help="values to sweep, e.g. --set fleet.drones=2,3,4,5 (several --set: their grid)")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--data-dir", type=Path, default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--dask-address", default=os.environ.get("UAVCOVER_DASK_ADDRESS"))
    args = p.parse_args(argv)
    if not os.environ.get("PREFECT_API_URL"):
        print("flows.sweep: set PREFECT_API_URL to a running Prefect server (Dask workers would each start "
              "their own ephemeral API otherwise)", file=sys.stderr)
        return 2
    rows = run_sweep(args.scenario, grid(_parse_values(args.set)) or [{}], output_root=args.out,
                     data_dir=args.data_dir, dask_address=args.dask_address, n_workers=args.workers)
    import pandas as pd

    print(pd.DataFrame(rows).drop(columns=["path", "overrides"]).to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
