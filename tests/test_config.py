"""Scenario files: the shipped ones parse with the paper's values; bad ones name key and file."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import PROJECT_ROOT

from pipeline.config import load_scenario
from pipeline.errors import ConfigError

SCEN = PROJECT_ROOT / "scenarios"


def test_default_scenario_has_paper_values() -> None:
    s = load_scenario(SCEN / "default.toml").scenario
    assert (s.areas.n_areas, s.zones.n_zones, s.zones.n_recharge) == (500, 100, 7)
    assert s.zones.zone_link_max_m == 1000.0
    assert (s.fleet.drones, s.fleet.battery_steps, s.fleet.window_steps) == (20, 20, 30)
    assert (s.time.steps, s.time.step_minutes) == (150, 10.0)
    assert (s.zones.altitude_m, s.radio.ue_height_m, s.radio.frequency_ghz) == (50.0, 1.5, 1.8)
    assert (s.radio.tx_power_dbm, s.radio.noise_dbm) == (30.0, -121.45)
    params = s.manifest_parameters()
    for key in ("steps", "step_minutes", "drones", "battery_steps", "window_steps", "zone_link_max_m",
                "uav_altitude_m", "ue_height_m", "frequency_ghz", "tx_power_dbm", "noise_dbm",
                "resource_blocks"):
        assert key in params


def test_san_francisco_paths_resolve_to_shared_data(shared_data: Path) -> None:
    sf = load_scenario(SCEN / "san-francisco.toml")
    assert sf.data_dir == (shared_data / "sf").resolve()
    dem = sf.input_path(sf.scenario.hazard.dem, "hazard.dem")
    assert dem is not None and dem.is_file()


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


MINIMAL = """
name = "t"
[region]
bbox = [0, 0, 1, 1]
[hazard]
dem = "dem.tif"
[people]
tracts = "t.gpkg"
[roads]
path = "r.osm"
"""


def test_minimal_file_takes_defaults(tmp_path: Path) -> None:
    s = load_scenario(_write(tmp_path, MINIMAL)).scenario
    assert s.fleet.drones == 20 and s.traffic.engine == "queue"


@pytest.mark.parametrize(
    ("extra", "key", "words"),
    [
        ("[fleet]\ndronez = 3\n", "fleet.dronez", "unknown key"),
        ("[fleet]\ndrones = 'many'\n", "fleet.drones", "integer"),
        ("[fleet]\ndrones = 0\n", "fleet.drones", "greater than or equal to 1"),
        ("[radio]\nfrequency_ghz = -1.8\n", "radio.frequency_ghz", "greater than 0"),
        ("[time]\nsteps = 10\n[fleet]\nwindow_steps = 30\n", "<top>", "exceeds"),
        ("[traffic]\nengine = 'sumo'\n", "traffic.engine", "queue"),
        ("colour = 'red'\n", "colour", "unknown key"),
        # contract 2: an old or unknown strategy or objective names the new ones
        ("[planning]\nstrategies = ['dual']\n", "planning.strategies", "'optimized' or 'stay'"),
        ("[planning]\nobjective = 'maxmin'\n", "planning.objective", "'leximin', 'paper' or 'alpha-fair'"),
        ("[planning]\nalpha = -1\n", "planning.alpha", "greater than or equal to 0"),
    ],
)
def test_bad_values_name_key_and_file(tmp_path: Path, extra: str, key: str, words: str) -> None:
    # append the extra keys: top-level ones must come before the first table
    text = extra + MINIMAL if not extra.startswith("[") else MINIMAL + extra
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert str(path.name) in msg and key in msg and words in msg
    assert "\n" not in msg


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(_write(tmp_path, "name = [unclosed"))
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "nope.toml")


def test_input_path_may_not_escape_data_dir(tmp_path: Path) -> None:
    sf = load_scenario(_write(tmp_path, MINIMAL))
    with pytest.raises(ConfigError, match="leaves the data folder"):
        sf.input_path("../../etc/passwd", "roads.path")
    assert sf.input_path("sub/ok.osm", "roads.path") == (tmp_path / "sub" / "ok.osm").resolve()


def test_planning_defaults_are_contract_2s() -> None:
    from flows.cli import OBJECTIVE_CHOICES, STRATEGY_CHOICES
    from pipeline.config import PlanningSettings
    from pipeline.planning.objectives import OBJECTIVES
    from pipeline.planning.run import DEFAULT_STRATEGIES, STRATEGIES

    p = PlanningSettings()
    assert (tuple(p.strategies), p.objective, p.alpha) == (DEFAULT_STRATEGIES, "leximin", 1.0)
    assert STRATEGY_CHOICES == STRATEGIES and OBJECTIVE_CHOICES == OBJECTIVES
