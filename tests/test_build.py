"""End to end on the tiny synthetic city: build, publish, validate, check plans independently."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import geopandas as gpd
import pandas as pd
import pytest
from conftest import write_small_scenario
from plan_checker import check_dataset_dir

from flows.cli import main
from pipeline.dataset.tables import field_metadata
from schemas import CONTRACT_FILE, TABLES


def test_build_publishes_every_contract_table(small_build: Path) -> None:
    names = {p.stem for p in small_build.glob("*.parquet")}
    assert names == set(TABLES)
    man = json.loads((small_build / "manifest.json").read_text())
    assert man["contract_version"] and set(man["tables"]) == set(TABLES)
    for key in ("steps", "step_minutes", "drones", "battery_steps", "window_steps", "zone_link_max_m",
                "uav_altitude_m", "ue_height_m", "frequency_ghz", "tx_power_dbm", "noise_dbm",
                "resource_blocks"):
        assert key in man["parameters"], key
    p = man["parameters"]  # contract 2
    assert p["objective"] == "leximin" and p["alpha"] == 1.0 and len(p["start_sites"]) == p["drones"]
    assert set(man["stage_seconds"]) >= {"hazard", "people", "roads", "traffic", "areas", "zones",
                                         "radio", "plan"}
    for k, v in man["inputs"].items():
        assert len(v["sha256"]) == 64, k
    # self-describing: the contract's text and each column's description and unit travel with the data
    assert (small_build / "CONTRACT.md").read_bytes() == CONTRACT_FILE.read_bytes()
    assert field_metadata(small_build / "throughput.parquet")["snr_db"]["unit"] == "dB"
    assert gpd.read_parquet(small_build / "zone_links.parquet").geom_type.unique().tolist() == ["LineString"]
    assert man["synthetic"]["generated"] is True and "data_dir" not in man["synthetic"]


def test_published_plans_pass_the_independent_checker(small_build: Path) -> None:
    assert check_dataset_dir(small_build) == []


def test_vehicles_match_the_roads_and_areas(small_build: Path) -> None:
    veh = pd.read_parquet(small_build / "vehicles.parquet")
    areas = pd.read_parquet(small_build / "areas.parquet")
    assert veh["area_id"].nunique() == len(areas) and veh["step"].nunique() == 24
    assert veh["vehicles"].sum() > 0
    tracts = pd.read_parquet(small_build / "tracts.parquet")
    assert tracts["evacuees"].sum() > 1000


def test_cli_validate_passes_then_names_table_and_column(small_build: Path, tmp_path: Path, capsys) -> None:
    assert main(["validate", str(small_build)]) == 0
    copy = tmp_path / "copy"
    shutil.copytree(small_build, copy)
    df = gpd.read_parquet(copy / "zones.parquet")
    df.drop(columns=["altitude_m"]).to_parquet(copy / "zones.parquet")
    capsys.readouterr()
    assert main(["validate", str(copy)]) == 2
    err = capsys.readouterr().err.strip()
    assert "zones.altitude_m" in err and "column missing" in err and "\n" not in err


def test_cli_build_bad_setting_is_one_line(tmp_path: Path, capsys) -> None:
    scen = write_small_scenario(tmp_path)
    code = main(["build", str(scen), "--no-prefect", "--set", "fleet.drones=0"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "fleet.drones" in err and str(scen.name) in err and "\n" not in err
    assert not (tmp_path / "out" / "small").exists()


def test_cli_plan_on_a_published_instance(small_build: Path, tmp_path: Path) -> None:
    out = tmp_path / "planned"
    assert main(["plan", str(small_build), "--strategy", "baseline", "--strategy", "stay", "--drones", "2",
                 "--battery-steps", "5", "--window-steps", "3", "--objective", "alpha-fair", "--alpha", "2",
                 "--out", str(out)]) == 0
    assert check_dataset_dir(out, battery_steps=5, window_steps=3) == []
    plans = pd.read_parquet(out / "plans.parquet")
    assert plans["drone"].nunique() == 2 and set(plans["strategy"]) == {"baseline", "stay"}
    man = json.loads((out / "manifest.json").read_text())
    p = man["parameters"]
    assert (p["objective"], p["alpha"], len(p["start_sites"])) == ("alpha-fair", 2.0, 2)
    # no bound for either: no upper_bound/gap rows, and the manifest says why
    metrics = pd.read_parquet(out / "metrics.parquet")
    assert not set(metrics["metric"]) & {"upper_bound", "gap"}
    assert set(man["planning"]["bounds"]) == {"baseline", "stay"}


@pytest.mark.parametrize("bad", [["--drones", "0"], ["--battery-steps", "1"], ["--window-steps", "99"]])
def test_cli_plan_bad_fleet_settings(small_build: Path, tmp_path: Path, capsys, bad) -> None:
    args = {"--drones": "2", "--battery-steps": "5", "--window-steps": "3"}
    args[bad[0]] = bad[1]
    argv = ["plan", str(small_build), "--strategy", "baseline", "--out", str(tmp_path / "x")]
    for k, v in args.items():
        argv += [k, v]
    assert main(argv) == 2
    assert "instance error" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
