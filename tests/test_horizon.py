"""``time.horizon = "clearance"``: the horizon ends H steps after the last vehicle has left.

The rule on hand-made N(a,k), the setting, and a tiny build whose traffic is a link-count
table with vehicles in steps 0-5 only, so that the resolved horizon is known exactly:
K = 5 + 1 + H = 10 of the 24 steps the scenario allows.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from conftest import write_small_scenario
from plan_checker import check_dataset_dir

from pipeline.config import load_scenario
from pipeline.coverage.areas import clearance_steps
from pipeline.errors import ConfigError

#: one worker runs the module: its module-scoped build is made once (under
#: ``--dist loadgroup`` a module split over both workers built it twice)
pytestmark = pytest.mark.xdist_group("horizon")


def _vehicles(n_by_step: dict[int, float], steps: int, n_areas: int = 3) -> pd.DataFrame:
    rows = [(a, k, n_by_step.get(k, 0.0) if a == 1 else 0.0) for a in range(n_areas) for k in range(steps)]
    return pd.DataFrame(rows, columns=["area_id", "step", "vehicles"])


def test_clearance_is_h_steps_after_the_last_vehicle():
    veh = _vehicles({0: 5.0, 3: 0.5, 5: 0.01}, steps=24)
    # the last step with a vehicle is 5: K = 5 + 1 + H
    assert clearance_steps(veh, window_steps=4, max_steps=24) == (10, 5)
    assert clearance_steps(veh, window_steps=1, max_steps=24) == (7, 5)


def test_clearance_never_exceeds_the_steps_simulated():
    veh = _vehicles({0: 1.0, 22: 2.0}, steps=24)
    assert clearance_steps(veh, window_steps=4, max_steps=24) == (24, 22)


def test_no_vehicle_at_all_leaves_one_window():
    assert clearance_steps(_vehicles({}, steps=24), window_steps=4, max_steps=24) == (4, -1)


def test_horizon_setting(tmp_path: Path):
    path = write_small_scenario(tmp_path)
    assert load_scenario(path).scenario.time.horizon == "fixed"
    sf = load_scenario(path, overrides={"time": {"horizon": "clearance"}})
    assert sf.scenario.time.horizon == "clearance"
    with pytest.raises(ConfigError) as err:
        load_scenario(path, overrides={"time": {"horizon": "never"}})
    assert "time.horizon" in str(err.value) and "clearance" in str(err.value)


@pytest.fixture(scope="module")
def clearance_build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny city, traffic from a count table: 3 links hold vehicles in steps 0-5."""
    from flows import stages
    from flows.build import execute_build

    folder = tmp_path_factory.mktemp("clearance")
    path = write_small_scenario(folder)
    base = load_scenario(path)
    stages.ensure_synthetic_city(base)
    # counts are matched to the roads by roads.source_id (the OSM way and direction)
    links = stages.stage_roads(base, stages.stage_hazard(base)).links["source_id"].to_numpy()
    counts = pd.DataFrame(
        [(str(link).split(";")[0], k, 2.0 + k) for link in links[[0, len(links) // 2, -1]] for k in range(6)],
        columns=["link_id", "step", "vehicles"],
    )
    counts.to_csv(base.data_dir / "counts.csv", index=False)
    sf = load_scenario(path, overrides={"traffic": {"engine": "counts", "counts": "counts.csv"},
                                        "time": {"horizon": "clearance"}})
    return Path(execute_build(sf)["path"])


def test_a_clearance_build_plans_over_the_resolved_horizon(clearance_build: Path):
    man = json.loads((clearance_build / "manifest.json").read_text())
    assert man["settings"]["time"]["steps"] == 24 and man["settings"]["fleet"]["window_steps"] == 4
    assert man["parameters"]["steps"] == 10  # 5 + 1 + H
    assert man["figures"]["areas"]["last_step_with_vehicles"] == 5
    veh = pd.read_parquet(clearance_build / "vehicles.parquet")
    assert sorted(veh["step"].unique()) == list(range(10))
    # the counts: 3 links x (2 + k) vehicles at step k, all of them in some area
    per_step = veh.groupby("step")["vehicles"].sum()
    assert per_step.tolist() == pytest.approx([3 * (2.0 + k) for k in range(6)] + [0.0] * 4, abs=1e-9)
    plans = pd.read_parquet(clearance_build / "plans.parquet")
    assert plans.groupby(["strategy", "drone"])["step"].agg(["min", "max", "count"]).drop_duplicates() \
        .values.tolist() == [[0, 9, 10]]
    service = pd.read_parquet(clearance_build / "service.parquet")
    assert service["step"].max() == 9
    assert check_dataset_dir(clearance_build) == []
