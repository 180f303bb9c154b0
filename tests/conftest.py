"""Shared test fixtures: where the real shared data lives, small generated cities."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
# UAVCOVER_SHARED_DATA: for test runs from a copy of the project (``make mutate``,
# scripts/plant_bugs.py), where ../shared is not beside the copy
SHARED_DATA = Path(os.environ.get("UAVCOVER_SHARED_DATA") or PROJECT_ROOT.parent / "shared" / "data")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` beside the project (present in CI; never copied here)."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"shared data folder not found at {SHARED_DATA}: tests need ../shared/data")
    return SHARED_DATA


SMALL_SCENARIO = """
name = "small"
description = "tiny synthetic city for tests"
data_dir = "{data}"
output_root = "{out}"
[synthetic]
enabled = true
scale = 0.25
[hazard]
dem = "dem.tif"
flood_elevation_m = 3.0
[people]
tracts = "tracts.gpkg"
population = "population.csv"
[roads]
path = "roads.osm"
[time]
steps = 24
[areas]
n_areas = 40
[zones]
n_zones = 12
n_recharge = 2
zone_link_max_m = 700.0
[fleet]
drones = 3
battery_steps = 6
window_steps = 4
[planning]
strategies = ["relaxed", "baseline"]
time_limit_s = 60
"""


def write_small_scenario(folder: Path, *, data: Path | None = None, out: Path | None = None) -> Path:
    """A tiny synthetic-city scenario (scale 0.25, 24 steps, 40 areas, 12 zones, 3 UAVs)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "small.toml"
    path.write_text(SMALL_SCENARIO.format(data=data or folder / "city", out=out or folder / "out"))
    return path


@pytest.fixture(scope="session")
def small_build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One published build of the tiny scenario (plain runner), shared by read-only tests."""
    from flows.build import execute_build
    from pipeline.config import load_scenario

    folder = tmp_path_factory.mktemp("small-build")
    sf = load_scenario(write_small_scenario(folder))
    result = execute_build(sf)
    return Path(result["path"])


# the real-Prefect-server fixture, shared by test_prefect_server.py and test_sweep.py
from conftest_prefect import prefect_server  # noqa: E402,F401
