"""What ``uavcover build`` runs: load the scenario, check its inputs, build through Prefect or directly.

Kept apart from :mod:`flows.build` (the one build code path) so that the Prefect wiring
(:mod:`flows.prefect_flows`, which calls :func:`flows.build.execute_build`) and the plain
build never import each other.  The build's log is :class:`flows.progress.BuildLogging`:
one line per stage, warnings as they come, details only with ``verbose``.  Both read and
fill the same stage cache (:mod:`flows.cache`, ``<output_root>/.stage-cache``).

A build with overrides that change a setting publishes under a derived name
(``default-drones-10``) or the ``name`` given, never over the base build
(:mod:`flows.variants`); the build says which, in one line, before it starts.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from flows import stages
from flows.build import execute_build
from flows.cache import CachingRunner, StageCache, cache_dir
from flows.inputs import resolve_inputs
from flows.progress import BuildLogging, PlainDisplay, make_display, progress_log
from flows.variants import resolve_variant
from pipeline.dataset.publish import check_replaceable


def run_build(
    scenario: str | Path,
    *,
    output_root: str | Path | None = None,
    data_dir: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    name: str | None = None,
    live: bool = False,
    quiet: bool = False,
    use_prefect: bool = False,
    verbose: bool = False,
) -> dict[str, Any]:
    """Load the scenario file and build it (through Prefect when ``use_prefect``).

    ``name``: publish under this name (see :mod:`flows.variants`); ``live``: the rich live
    display when stderr is a terminal; ``quiet``: show warnings and errors only;
    ``verbose``: every figure, the planner's details and Prefect's own logs.
    """
    variant = resolve_variant(scenario, data_dir=data_dir, output_root=output_root, overrides=overrides, name=name)
    sf = variant.sf
    with BuildLogging(verbose=verbose, quiet=quiet) as build_log:
        if variant.how != "base":
            progress_log.info("%s", variant.note())
        # fail fast, before a Prefect server is started for nothing: a user's folder at the
        # target, missing or escaping inputs (once the synthetic city, if any, is there)
        check_replaceable(sf.output_root / sf.scenario.name)
        if stages.synthetic_city_ready(sf):
            resolve_inputs(sf, stages.input_files(sf))
        show_live = live and not quiet and not verbose
        if use_prefect:
            try:
                from flows.prefect_flows import build_scenario_flow, user_errors_without_traceback
            except ImportError:  # the Prefect wiring is optional for a plain build
                pass
            else:
                build_log.attach_prefect()
                if not verbose:
                    user_errors_without_traceback()
                return build_scenario_flow(
                    str(scenario),
                    output_root=None if output_root is None else str(output_root),
                    data_dir=None if data_dir is None else str(data_dir),
                    overrides=dict(overrides or {}),
                    name=name,
                    quiet=not show_live,
                )
        display = make_display(live=show_live)
        runner = CachingRunner(sf, StageCache(cache_dir(sf.output_root)), inner=_display_runner(display))

        def on_stage(stage: str, seconds: float, figures: Mapping[str, Any]) -> None:
            display.done(stage, seconds, figures, cached=stage in runner.cached)

        with display:
            summary = execute_build(sf, runner, on_stage=on_stage)
        summary.update(cached=runner.cached, keys=dict(runner.keys or {}), name=sf.scenario.name, variant=variant.how)
        return summary


def _display_runner(display: PlainDisplay) -> Callable[..., Any]:
    """A plain runner that marks each stage running on ``display`` (its end is ``on_stage``)."""

    def run(name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        display.start(name)
        if name == "traffic" and display.live:
            return fn(*args, progress=lambda f: display.progress("traffic", f), **kwargs)
        return fn(*args, **kwargs)

    return run
