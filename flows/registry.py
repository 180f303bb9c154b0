"""The build's stages in one table: name, function, upstream, settings, input files.

Everything that walks the stages reads this table and nothing else:

* the runner (:func:`flows.build.execute_build`) calls ``stage.fn(scenario, *upstream
  results)`` in this order, the upstream results picked by name from ``stage.upstream``;
* the cache keys (:func:`flows.prefect_flows.stage_keys`) hash the content of
  ``stage.files``, the values of ``stage.settings``, the upstream stages' keys and the
  code the stage really runs (:func:`flows.digest.code_digest` of ``stage.fn``);
* the progress display (:data:`flows.progress.DEFAULT_STAGES`) shows :data:`STAGE_NAMES`;
* a stage's unqualified settings errors are reported under ``stage.section``.

Adding a stage is adding a row here (and its function in :mod:`flows.stages`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from flows import stages
from pipeline.config import Scenario


def _always(_: Scenario) -> bool:
    return True


def _planning_on(s: Scenario) -> bool:
    return bool(s.planning.enabled and s.planning.strategies)


@dataclass(frozen=True)
class Stage:
    """One stage of the build.

    Attributes
    ----------
    name:
        The stage's name (logs, progress display, cache keys, Prefect subflow).
    fn:
        The stage function, called ``fn(scenario_file, *upstream_results)``; ``None`` for
        ``publish`` (the build calls :func:`pipeline.dataset.publish.publish` itself).
    upstream:
        The stages whose results ``fn`` takes, in its argument order.
    settings:
        The settings that matter to the stage: a section (``"hazard"``) or one key
        (``"fleet.battery_steps"``); they enter its cache key.
    files:
        The input-file setting keys the stage reads (see :func:`flows.stages.input_files`).
    section:
        The settings section an unqualified error of the stage belongs to.
    cached:
        Whether the stage's result is cached (``publish`` writes the dataset: never).
    runs:
        Whether the stage runs for a scenario (``plan`` only when planning is enabled).
    """

    name: str
    fn: Callable[..., Any] | None
    upstream: tuple[str, ...] = ()
    settings: tuple[str, ...] = ()
    files: tuple[str, ...] = ()
    section: str | None = None
    cached: bool = True
    runs: Callable[[Scenario], bool] = _always


STAGES: tuple[Stage, ...] = (
    Stage(
        "hazard", stages.stage_hazard,
        settings=("crs", "region", "hazard"),
        files=("region.polygon", "hazard.dem", "hazard.water_surface", "hazard.source_polygon",
               "hazard.flood_layer"),
        section="hazard",
    ),
    Stage(
        "people", stages.stage_people, upstream=("hazard",),
        settings=("people",), files=("people.tracts", "people.population"), section="people",
    ),
    Stage(
        "roads", stages.stage_roads, upstream=("hazard",),
        # roads sample the DEM for the safe destinations (hazard.dem is read here too)
        settings=("roads",), files=("roads.path", "roads.destinations", "hazard.dem"), section="roads",
    ),
    Stage(
        "traffic", stages.stage_traffic, upstream=("people", "hazard", "roads"),
        settings=("traffic", "time"),
        files=("traffic.matsim_network", "traffic.matsim_events", "traffic.counts"),
        section="traffic",
    ),
    Stage(
        "areas", stages.stage_areas, upstream=("hazard", "roads", "traffic"),
        settings=("areas", "time"), section="areas",
    ),
    Stage(
        # the zones stage chooses recharge sites with the battery: fleet.battery_steps, not drones
        "zones", stages.stage_zones, upstream=("hazard", "areas"),
        settings=("zones", "fleet.battery_steps"), files=("zones.recharge_sites",), section="zones",
    ),
    Stage(
        "radio", stages.stage_radio, upstream=("areas", "zones"),
        settings=("radio",), files=("radio.snr_table",), section="radio",
    ),
    Stage(
        "plan", stages.stage_plan, upstream=("areas", "zones", "radio"),
        settings=("fleet", "planning", "time"), section="planning", runs=_planning_on,
    ),
    Stage("publish", None, section="publish", cached=False),
)

#: the stages by name
BY_NAME: dict[str, Stage] = {s.name: s for s in STAGES}
#: every stage shown and run, in build order
STAGE_NAMES: tuple[str, ...] = tuple(s.name for s in STAGES)
#: the stages whose results are cached
CACHED_STAGES: tuple[str, ...] = tuple(s.name for s in STAGES if s.cached)


def stage(name: str) -> Stage:
    """The registry row of ``name`` (KeyError naming the stages there are)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"no stage {name!r}; stages: {list(STAGE_NAMES)}") from None


def _check() -> None:
    """Every upstream is an earlier stage (the table is in build order)."""
    seen: set[str] = set()
    for s in STAGES:
        missing = [u for u in s.upstream if u not in seen]
        if missing:
            raise RuntimeError(f"stage {s.name}: upstream {missing} is not an earlier stage")
        seen.add(s.name)


_check()
