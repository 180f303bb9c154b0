"""The build's log: which figures a stage line shows (rounded), what --quiet and --verbose
change, and warnings that print above the live display instead of into it."""

from __future__ import annotations

import io
import logging
import warnings

import pytest
from rich.console import Console

from flows.progress import BuildLogging, LiveDisplay, PlainDisplay
from flows.stages import round_figure, summary_line

ROADS = {"links": 674, "nodes": 206, "road_length_km": 64.80012, "safe_destinations": 113,
         **{f"report_{k}": 1 for k in range(25)}}
PLAN = {"relaxed": {"objective_mbps": 0.16723276834053358, "jain_index": 0.22353841448606585,
                    "upper_bound": 0.16723278506381214, "gap": 1.0000000039145363e-07, "wall_s": 2.73},
        "baseline": {"objective_mbps": 0.0836444895941607, "gap": None}}


@pytest.mark.parametrize(("value", "text"), [(0.16723276834053358, "0.167"), (10778.44, "10,778"), (32319, "32,319"),
                                             (1e-07, "1e-07"), (64.80012, "64.8"), ("queue", "queue"), (True, "True")])
def test_round_figure(value, text) -> None:
    assert round_figure(value) == text


def test_stage_lines_show_a_few_rounded_figures() -> None:
    assert summary_line("roads", ROADS) == "links=674, road_length_km=64.8, safe_destinations=113"
    assert summary_line("plan", PLAN) == "relaxed objective=0.167 Mbit/s (gap 1e-07), baseline objective=0.0836 Mbit/s"
    assert summary_line("publish", {"tables": 12}) == "tables=12"


def _run(display_cls, *, quiet=False, verbose=False) -> str:
    err = io.StringIO()
    logger = logging.getLogger("uavcover")
    with pytest.MonkeyPatch.context() as mp, warnings.catch_warnings():
        warnings.simplefilter("always")  # each run shows its warning (not once per process)
        mp.setattr("sys.stderr", err)
        with BuildLogging(quiet=quiet, verbose=verbose):
            d = display_cls()
            d.note("starting Prefect (ephemeral API)")
            d.done("roads", 3.84, ROADS)
            d.done("plan", 3.0, PLAN, cached=True)
            logger.info("strategy relaxed: %s", PLAN["relaxed"])  # a planner detail
            logger.debug("stage roads  3.8 s  every figure")
            warnings.warn("1 population row(s) have no tract (left out)", UserWarning, stacklevel=1)
    return err.getvalue()


def test_default_log_is_one_line_per_stage_and_warnings() -> None:
    lines = [ln.split(" ", 1)[1] for ln in _run(PlainDisplay).splitlines()]  # without the time
    assert lines == [
        "starting Prefect (ephemeral API)",
        "roads       3.8 s  links=674, road_length_km=64.8, safe_destinations=113",
        "plan        3.0 s  cached  relaxed objective=0.167 Mbit/s (gap 1e-07), baseline objective=0.0836 Mbit/s",
        "WARNING UserWarning: 1 population row(s) have no tract (left out)",
    ]


def test_quiet_keeps_warnings_only_and_verbose_shows_the_details() -> None:
    quiet = _run(PlainDisplay, quiet=True).splitlines()
    assert len(quiet) == 1 and "WARNING UserWarning" in quiet[0]
    verbose = _run(PlainDisplay, verbose=True)
    assert "strategy relaxed: {'objective_mbps': 0.16723276834053358" in verbose and "every figure" in verbose
    assert "DEBUG" in verbose and len(verbose.splitlines()) == 6


def test_logging_is_restored_after_the_build() -> None:
    logger = logging.getLogger("uavcover")
    before = (list(logger.handlers), logger.level, logger.propagate, warnings.showwarning)
    _run(PlainDisplay)
    assert (list(logger.handlers), logger.level, logger.propagate, warnings.showwarning) == before


def test_a_warning_prints_above_the_live_table_not_into_it() -> None:
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=140, color_system=None)
    with BuildLogging():
        with LiveDisplay(console=console) as d:
            d.start("zones")
            logging.getLogger("uavcover").warning("2 zones cannot be reached and left within the battery: [3, 9]")
            d.done("zones", 0.3, {"zones": 12, "recharge_sites": 2})
    text = out.getvalue()
    last_table = text.rsplit("hazard", 1)[-1]
    assert "WARNING 2 zones cannot be reached" in text
    assert "cannot be reached" not in last_table  # the final table is clean
    warning_line = next(ln for ln in text.splitlines() if "cannot be reached" in ln)
    assert "zones" not in warning_line.split("WARNING", 1)[0]  # a line of its own, not inside a table row
