"""What ``uavcover build`` runs: load the scenario, check its inputs, build through Prefect or directly.

Kept apart from :mod:`flows.build` (the one build code path) so that the Prefect wiring
(:mod:`flows.prefect_flows`, which calls :func:`flows.build.execute_build`) and the plain
build never import each other.  Both read and fill the same stage cache
(:mod:`flows.cache`, ``<output_root>/.stage-cache``).

A build with overrides that change a setting publishes under a derived name
(``default-drones-10``) or the ``name`` given, never over the base build
(:mod:`flows.variants`); the build says which, in one line, before it starts.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from flows import stages
from flows.build import execute_build
from flows.cache import CachingRunner, StageCache, cache_dir
from flows.inputs import resolve_inputs
from flows.variants import resolve_variant

log = logging.getLogger("uavcover")


def run_build(
    scenario: str | Path,
    *,
    output_root: str | Path | None = None,
    data_dir: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    name: str | None = None,
    quiet: bool = True,
    use_prefect: bool = False,
    verbose: bool = False,
) -> dict[str, Any]:
    """Load the scenario file and build it (through Prefect when ``use_prefect``)."""
    variant = resolve_variant(scenario, data_dir=data_dir, output_root=output_root, overrides=overrides, name=name)
    sf = variant.sf
    _setup_logging(quiet)
    if variant.how != "base":
        log.info("%s", variant.note())
    # fail fast on missing or escaping inputs, before a Prefect server is started for nothing
    stages.ensure_synthetic_city(sf)
    resolve_inputs(sf, stages.input_files(sf))
    if use_prefect:
        try:
            from flows.prefect_flows import build_scenario_flow, user_errors_without_traceback
        except ImportError:  # the Prefect wiring is optional for a plain build
            pass
        else:
            if not verbose:
                user_errors_without_traceback()
            return build_scenario_flow(
                str(scenario),
                output_root=None if output_root is None else str(output_root),
                data_dir=None if data_dir is None else str(data_dir),
                overrides=dict(overrides or {}),
                name=name,
                quiet=quiet,
            )
    runner = CachingRunner(sf, StageCache(cache_dir(sf.output_root)))
    summary = execute_build(sf, runner)
    summary.update(cached=runner.cached, keys=dict(runner.keys or {}), name=sf.scenario.name, variant=variant.how)
    return summary


def _setup_logging(quiet: bool) -> None:
    if not log.handlers:
        h = logging.StreamHandler()
        h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
        log.addHandler(h)
    log.setLevel(logging.INFO)
    log.propagate = False
