"""The build as Prefect 3 flows: one flow per stage, a parent ``build-scenario`` flow, caching by inputs.

Layout (what the Prefect UI shows for one build)::

    build-scenario                      parent flow (scenario path, output root, overrides)
      ├─ hazard   └─ hazard-stage       one subflow per stage, each running ONE cached task
      ├─ people   └─ people-stage
      ├─ roads    └─ roads-stage
      ├─ traffic  └─ traffic-stage
      ├─ areas    └─ areas-stage        ("areas-and-zones": two subflows, two keys, so that a
      ├─ zones    └─ zones-stage         change of battery re-runs zones but not areas)
      ├─ radio    └─ radio-stage
      ├─ plan     └─ plan-stage
      └─ publish  └─ publish-dataset    never cached (it writes the dataset)

The stage bodies are :mod:`flows.stages`; the one code path is
:func:`flows.build.execute_build`, which calls each stage through a *runner*:
:class:`PrefectRunner` here sends it to its subflow.  Stage flows are subflows (Prefect
flows cannot be cached themselves), so the caching sits on the task inside each.

Cache keys (:func:`flows.cache.stage_keys`) are built from INPUTS only: the sha256 of the
content of every file the stage's readers open (a shapefile's ``.dbf``, a ``.vrt``'s
sources: :mod:`flows.inputs`), the settings that matter to the stage (e.g. zones:
``[zones]`` and ``fleet.battery_steps``, which chooses the recharge sites; not
``fleet.drones``), the keys of the upstream stages, the code the stage runs (derived from
its imports: :mod:`flows.digest`) and the versions of the main dependencies.  No file
paths, names or times: re-running an unchanged scenario reuses every stage, and changing
only ``fleet.drones`` re-runs only ``plan`` and ``publish``.

The cache belongs to the flow, not to the process: results are stored as data
(Parquet, ``.npy``, JSON; never pickles: :mod:`flows.cache`) in the folder given by the
flow's ``cache_dir`` parameter, by default ``<output_root>/.stage-cache`` of the scenario
the flow loads.  Prefect persists no result (``persist_result=False``, no Prefect cache
policy), so the CLI, a served deployment, a work-pool worker and a Dask task building the
same scenario read and fill the same records whatever their Prefect settings.  Retries:
none for the stages (deterministic: the same inputs fail the same way); the publish task
retries twice (5 s apart) only when another build holds the scenario's publish lock.

Big values (GeoDataFrames, arrays) never become flow parameters: between flows a stage
result travels as a :class:`StageResult` whose public fields (stage, key, cached) are
what the API records, the value riding in a private attribute in memory.
"""

from __future__ import annotations

import os

# Offline, quiet defaults: set before prefect is imported (its settings are read at import).
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "90")
os.environ.setdefault("PREFECT_UI_ENABLED", "false")

import contextlib  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from collections.abc import Callable, Iterator, Mapping  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, cast  # noqa: E402

from prefect import flow, get_run_logger, task  # noqa: E402
from prefect.artifacts import create_markdown_artifact, create_table_artifact  # noqa: E402
from prefect.cache_policies import NO_CACHE  # noqa: E402
from prefect.states import Completed  # noqa: E402
from pydantic import BaseModel, PrivateAttr  # noqa: E402

from flows import registry  # noqa: E402
from flows.build import _figures_line, execute_build  # noqa: E402
from flows.cache import StageCache, cache_dir, cached_call, stage_keys  # noqa: E402
from flows.progress import PlainDisplay, make_display  # noqa: E402
from flows.variants import overrides_text, resolve_variant  # noqa: E402
from pipeline.config import ScenarioFile  # noqa: E402
from pipeline.errors import PublishError  # noqa: E402

__all__ = ["build_scenario", "build_scenario_flow", "stage_keys", "stage_task", "PrefectRunner", "StageResult"]

#: the stages shown and run, in order (see :mod:`flows.registry`)
STAGE_NAMES = registry.STAGE_NAMES
#: the cached stages that compute (every stage but publish)
COMPUTED = tuple(s.name for s in registry.STAGES if s.cached and s.fn is not None)


# --------------------------------------------------------------------------- handles
class StageResult(BaseModel):
    """A stage's result passed between flows: the API records stage, key, cached; the value stays in memory."""

    stage: str
    key: str
    cached: bool = False
    seconds: float = 0.0
    _value: Any = PrivateAttr(default=None)

    @property
    def value(self) -> Any:
        return self._value


def _handle(stage: str, key: str, value: Any, *, cached: bool = False, seconds: float = 0.0) -> StageResult:
    h = StageResult(stage=stage, key=key, cached=cached, seconds=round(seconds, 3))
    h._value = value
    return h


#: progress callbacks by stage, set by the runner for the duration of a build (in-process)
_PROGRESS: dict[str, Callable[[float], None]] = {}
#: the display of the build in progress (set by :func:`build_scenario_flow`)
_DISPLAY: list[PlainDisplay] = []


# --------------------------------------------------------------------------- tasks and flows
@task(name="stage", cache_policy=NO_CACHE, persist_result=False, retries=0, log_prints=False)
def stage_task(stage: str, key: str, sf: ScenarioFile, upstream: list[StageResult], cache: str) -> Any:
    """Run one stage of :mod:`flows.stages` on the upstream stages' values, through the stage
    cache in folder ``cache`` (:mod:`flows.cache`); a hit ends in the state ``Cached``."""
    fn = registry.stage(stage).fn
    if fn is None:
        raise ValueError(f"stage {stage!r} has no function")
    args = [sf, *(u.value for u in upstream)]
    cb = _PROGRESS.get(stage)
    kwargs = {"progress": cb} if cb is not None and "progress" in inspect.signature(fn).parameters else {}
    value, hit = cached_call(StageCache(cache), stage, key, fn, *args, **kwargs)
    h = _handle(stage, key, value, cached=hit)
    return Completed(name="Cached", data=h, message="from the stage cache") if hit else h


def run_stage_task(stage: str, key: str, sf: ScenarioFile, upstream: list[StageResult], cache: str) -> StageResult:
    """Call :func:`stage_task` (named ``<stage>-stage``) and return its handle."""
    state = stage_task.with_options(name=f"{stage}-stage")(stage, key, sf, upstream, cache, return_state=True)
    return cast(StageResult, state.result())


def _run_stage_flow(stage: str, sf: ScenarioFile, key: str, upstream: list[StageResult], cache: str) -> StageResult:
    logger = get_run_logger()
    t0 = time.perf_counter()
    h = run_stage_task(stage, key, sf, upstream, cache)
    secs = time.perf_counter() - t0
    figs = getattr(h.value, "figures", {}) or {}
    logger.info("%s %s in %.1f s (key %s): %s", stage, "cached" if h.cached else "computed", secs, key[:12],
                _figures_line(figs) or json.dumps(figs, default=str)[:500])
    return _handle(stage, key, h.value, cached=h.cached, seconds=secs)


def _make_stage_flow(stage: str) -> Any:
    def body(sf: ScenarioFile, key: str, upstream: list[StageResult], cache: str) -> StageResult:
        return _run_stage_flow(stage, sf, key, upstream, cache)

    body.__name__ = f"{stage}_flow"
    body.__doc__ = f"Stage flow '{stage}': runs the cached task {stage}-stage (see flows.stages.stage_{stage})."
    return flow(name=stage, flow_run_name=stage, validate_parameters=False, persist_result=False, retries=0,
                log_prints=False)(body)


STAGE_FLOWS: dict[str, Any] = {name: _make_stage_flow(name) for name in COMPUTED}


def _lock_held(task: Any, task_run: Any, state: Any) -> bool:
    """Retry the publish only when another build holds the scenario's lock."""
    try:
        state.result()
    except PublishError as exc:
        return "holds the lock" in str(exc)
    except Exception:
        return False
    return False


@task(name="publish-dataset", cache_policy=NO_CACHE, persist_result=False, retries=2, retry_delay_seconds=5,
      retry_condition_fn=_lock_held)
def publish_task(payload: StageResult) -> Any:
    """Stage, validate, hash and atomically publish the tables (never cached: it writes the dataset)."""
    fn, args, kwargs = payload.value
    return fn(*args, **kwargs)


@flow(name="publish", flow_run_name="publish", validate_parameters=False, persist_result=False, retries=0,
      log_prints=False)
def publish_flow(dataset: str, output_root: str, payload: StageResult) -> StageResult:
    """Stage flow 'publish': write ``output_root/dataset`` (see :func:`pipeline.dataset.publish.publish`)."""
    t0 = time.perf_counter()
    res = publish_task(payload)
    get_run_logger().info("published %s in %.1f s", getattr(res, "path", res), time.perf_counter() - t0)
    return _handle("publish", payload.key, res, seconds=time.perf_counter() - t0)


class PrefectRunner:
    """An :data:`flows.build.Runner` that sends each stage to its Prefect subflow.

    Keys are computed at the first stage (after the synthetic city exists); a stage's
    upstream handles are those of the registry's ``upstream`` stages.
    ``cached`` lists the stages served from the cache, ``handles`` every stage's handle.
    """

    def __init__(self, sf: ScenarioFile, display: PlainDisplay | None = None, cache: str | Path | None = None) -> None:
        self.sf = sf
        self.cache = str(cache or cache_dir(sf.output_root))
        self.display = display or PlainDisplay(STAGE_NAMES)
        self.keys: dict[str, str] | None = None
        self.handles: dict[str, StageResult] = {}

    @property
    def cached(self) -> list[str]:
        return [s for s, h in self.handles.items() if h.cached]

    def __call__(self, name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        if self.keys is None:
            self.keys = stage_keys(self.sf)
        self.display.start(name)
        if name == "publish":
            payload = _handle("publish", self.keys.get("plan", self.keys["radio"]), (fn, args, kwargs))
            h = publish_flow(str(self.sf.scenario.name), str(self.sf.output_root), payload)
        else:
            if name not in STAGE_FLOWS:
                raise KeyError(f"no Prefect flow for stage {name!r}; stages: {list(STAGE_FLOWS)}")
            upstream = [self.handles[u] for u in registry.stage(name).upstream]
            if name == "traffic":
                _PROGRESS["traffic"] = lambda f: self.display.progress("traffic", f)
            try:
                h = STAGE_FLOWS[name](self.sf, self.keys[name], upstream, self.cache)
            finally:
                _PROGRESS.pop("traffic", None)
        self.handles[name] = h
        self.display.done(name, h.seconds, getattr(h.value, "figures", {}) or {}, cached=h.cached)
        return h.value


def _artifact_key(text: str) -> str:
    return re.sub(r"[^a-z0-9-]+", "-", text.lower()).strip("-")[:60] or "build"


def _publish_artifacts(name: str, runner: PrefectRunner, summary: Mapping[str, Any]) -> None:
    rows = []
    for stage, h in runner.handles.items():
        figs = getattr(h.value, "figures", {}) or {}
        rows.append({"stage": stage, "seconds": h.seconds, "cached": h.cached, "key": h.key[:12],
                     "figures": _figures_line(figs)[:300]})
    create_table_artifact(rows, key=_artifact_key(f"{name}-stages"), description=f"Stages of build {name}")
    lines = [f"# Build `{name}`", "", f"Published: `{summary['path']}`", "", str(summary.get("note", "")), "",
             f"Stages from cache: {', '.join(runner.cached) or 'none'}", ""]
    plan = runner.handles.get("plan")
    if plan is not None and hasattr(plan.value, "metrics"):
        m = plan.value.metrics
        wide = m.pivot(index="metric", columns="strategy", values="value")
        lines += ["| metric | " + " | ".join(map(str, wide.columns)) + " |",
                  "|---|" + "---|" * len(wide.columns)]
        for metric, row in wide.iterrows():
            lines.append(f"| {metric} | " + " | ".join(f"{v:.6g}" for v in row.to_numpy()) + " |")
    create_markdown_artifact("\n".join(lines), key=_artifact_key(f"{name}-metrics"),
                             description=f"Metrics of build {name}")


def _scenario_name(scenario: str) -> str:
    """The ``name`` of a scenario file, read cheaply (the file's stem when unreadable)."""
    try:
        return str(tomllib.loads(Path(scenario).read_text(encoding="utf-8")).get("name") or Path(scenario).stem)
    except (OSError, ValueError):
        return Path(scenario).stem


def build_run_name(parameters: Mapping[str, Any]) -> str:
    """The flow run's name: ``default``, ``default · drones=20``, ``named-build · drones=20``."""
    name = parameters.get("name") or _scenario_name(str(parameters.get("scenario", "build")))
    ov = overrides_text(parameters.get("overrides") or {})
    return f"{name} · {ov}" if ov else str(name)


def _run_name() -> str:
    from prefect.runtime import flow_run

    return build_run_name(flow_run.parameters)


@flow(name="build-scenario", flow_run_name=_run_name, validate_parameters=True, persist_result=False, retries=0,
      log_prints=False)
def build_scenario(
    scenario: str,
    output_root: str | None = None,
    data_dir: str | None = None,
    overrides: dict[str, Any] | None = None,
    name: str | None = None,
    cache_dir: str | None = None,
    quiet: bool = True,
) -> dict[str, Any]:
    """Build one scenario file: every stage flow, then publish; return the build summary.

    Parameters are plain (a deployment carries them): the scenario TOML path, the output
    root and data folder (default: the file's own), ``--set`` style overrides as a nested
    dict, the dataset ``name`` (default: the scenario's, or for overrides that change a
    setting a derived ``<name>-<label>``: a variant never replaces the base build, see
    :mod:`flows.variants`), and the stage cache folder (default
    ``<output_root>/.stage-cache``).  Returns ``{"path", "stage_seconds", "figures",
    "cached", "keys", "name", "variant"}``.
    """
    variant = resolve_variant(scenario, data_dir=data_dir, output_root=output_root, overrides=overrides,
                              name=name)
    sf = variant.sf
    logger = get_run_logger()
    if variant.how != "base" and not _DISPLAY:  # from the CLI (a display is set), run_build said it already
        logger.info("%s", variant.note())
    display = _DISPLAY[-1] if _DISPLAY else PlainDisplay(STAGE_NAMES)
    runner = PrefectRunner(sf, display, cache=cache_dir)
    summary = execute_build(sf, runner)
    summary["cached"] = runner.cached
    summary["keys"] = dict(runner.keys or {})
    summary["name"] = sf.scenario.name
    summary["variant"] = variant.how
    summary["note"] = variant.note()
    logger.info("build %s: %d stages from cache (%s)", sf.scenario.name, len(runner.cached),
                ", ".join(runner.cached) or "none")
    _publish_artifacts(sf.scenario.name, runner, summary)
    return summary


# --------------------------------------------------------------------------- CLI entry
class _NoUserErrorTraceback:
    """Logging filter: a user mistake (UavcoverError) is logged without its traceback.

    Prefect logs a failing flow or task run's exception with its traceback; for a user
    error the CLI's one line says everything (``--verbose`` keeps the traceback).
    """

    def filter(self, record) -> bool:  # noqa: A003 - logging's name
        from pipeline.errors import UavcoverError

        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, UavcoverError):
            record.exc_info = None
            record.exc_text = None
        return True


def user_errors_without_traceback() -> None:
    """Install :class:`_NoUserErrorTraceback` on Prefect's run loggers (idempotent)."""
    import logging

    for name in ("prefect.flow_runs", "prefect.task_runs", "prefect.flow_engine", "prefect.task_engine"):
        lg = logging.getLogger(name)
        if not any(isinstance(f, _NoUserErrorTraceback) for f in lg.filters):
            lg.addFilter(_NoUserErrorTraceback())


@contextlib.contextmanager
def _quiet_prefect_console(live: bool) -> Iterator[None]:
    import logging

    names = ("prefect", "prefect.flow_runs", "prefect.task_runs", "uavcover")
    old = {n: logging.getLogger(n).level for n in names}
    try:
        if live:
            for n in names:
                logging.getLogger(n).setLevel(logging.WARNING)
        yield
    finally:
        for n, lv in old.items():
            logging.getLogger(n).setLevel(lv)


def build_scenario_flow(
    scenario: str,
    *,
    output_root: str | None = None,
    data_dir: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    name: str | None = None,
    cache_dir: str | None = None,
    quiet: bool = True,
) -> dict[str, Any]:
    """What ``uavcover build`` calls: run :func:`build_scenario` with a progress display.

    Uses ``PREFECT_API_URL`` when set, else Prefect's ephemeral API.  The stage cache is
    the flow's (its ``cache_dir`` parameter).  With ``quiet=False`` on a terminal: the rich
    live display.
    """
    display = make_display(live=not quiet, stages=STAGE_NAMES)
    with display, _quiet_prefect_console(display.live):
        display.note("starting Prefect" + ("" if os.environ.get("PREFECT_API_URL") else " (ephemeral API)"))
        _DISPLAY.append(display)
        try:
            return build_scenario(scenario, output_root=output_root, data_dir=data_dir,
                                  overrides=dict(overrides or {}), name=name, cache_dir=cache_dir, quiet=quiet)
        finally:
            _DISPLAY.pop()
