"""The contract as code: good tables pass, bad ones are refused naming the column; publishing
is whole or nothing and `validate_dataset` catches edited or incomplete builds."""

from __future__ import annotations

import json
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pytest
from shapely.geometry import LineString, Point, box

from pipeline.dataset.publish import publish, read_table, table_content_sha256, validate_dataset
from pipeline.errors import PublishError, SchemaError
from schemas import TABLES, empty_table, validate

CRS = "EPSG:32610"


def good_tables() -> dict[str, pd.DataFrame]:
    zones = gpd.GeoDataFrame(
        {
            "zone_id": np.array([0, 1], dtype=np.int32),
            "x_m": [0.0, 500.0],
            "y_m": [0.0, 0.0],
            "altitude_m": [50.0, 50.0],
            "is_recharge": [True, False],
        },
        geometry=[Point(0, 0), Point(500, 0)],
        crs=CRS,
    )
    areas = gpd.GeoDataFrame(
        {
            "area_id": np.array([0, 1], dtype=np.int32),
            "x_m": [250.0, 750.0],
            "y_m": [250.0, 250.0],
            "road_length_m": [100.0, 120.0],
        },
        geometry=[box(0, 0, 500, 500), box(500, 0, 1000, 500)],
        crs=CRS,
    )
    zone_links = pd.DataFrame(
        {"from_zone": np.array([0, 1], dtype=np.int32), "to_zone": np.array([1, 0], dtype=np.int32),
         "distance_m": [500.0, 500.0]}
    )
    throughput = pd.DataFrame(
        {
            "area_id": np.array([0, 1], dtype=np.int32),
            "zone_id": np.array([0, 1], dtype=np.int32),
            "distance_m": [300.0, 300.0],
            "path_loss_db": [70.0, 70.0],
            "snr_db": [80.0, 80.0],
            "cqi": np.array([15, 15], dtype=np.int8),
            "throughput_mbps": [93.3, 93.3],
        }
    )
    vehicles = pd.DataFrame(
        {"area_id": np.array([0, 0, 1, 1], dtype=np.int32), "step": np.array([0, 1, 0, 1], dtype=np.int32),
         "vehicles": [3.0, 2.5, 0.0, 1.0]}
    )
    return {"zones": zones, "areas": areas, "zone_links": zone_links, "throughput": throughput,
            "vehicles": vehicles}


def full_tables() -> dict[str, pd.DataFrame]:
    """Every contract table: :func:`good_tables`, one flood polygon, tract and road, no plans yet."""
    t = good_tables()
    t["zone_links"] = gpd.GeoDataFrame(t["zone_links"], geometry=[LineString([(0, 0), (500, 0)]),
                                                                  LineString([(500, 0), (0, 0)])], crs=CRS)
    t["flood"] = gpd.GeoDataFrame({"depth_m_max": [1.5]}, geometry=[box(0, 0, 400, 200)], crs=CRS)
    t["tracts"] = gpd.GeoDataFrame(
        {"geoid": pd.Series(["06075010100"], dtype="str"), "population": np.array([1000], dtype=np.int64),
         "flooded_fraction": [0.08], "evacuees": [80.0]}, geometry=[box(0, 0, 1000, 1000)], crs=CRS)
    t["roads"] = gpd.GeoDataFrame(
        {"link_id": np.array([0], dtype=np.int64), "u": np.array([1], dtype=np.int64),
         "v": np.array([2], dtype=np.int64), "length_m": [100.0], "freespeed_mps": [13.9], "lanes": [1.0],
         "capacity_veh_per_h": [1800.0], "area_id": np.array([0], dtype=np.int32)},
        geometry=[LineString([(200, 250), (300, 250)])], crs=CRS)
    t.update({n: empty_table(n) for n in ("plans", "allocation", "service", "metrics")})
    return t


#: the parameters the contract requires in every manifest
PARAMS = {"steps": 2, "step_minutes": 10.0, "drones": 1, "battery_steps": 4, "window_steps": 1,
          "zone_link_max_m": 1000.0, "uav_altitude_m": 50.0, "ue_height_m": 1.5, "frequency_ghz": 1.8,
          "tx_power_dbm": 30.0, "noise_dbm": -121.45, "resource_blocks": 100,
          "objective": "leximin", "alpha": 1.0, "start_sites": [0], "radio_model": "paper-literal"}


def manifest(**extra: object) -> dict:
    return {"parameters": {**PARAMS, **extra}}


def test_good_tables_validate() -> None:
    for name, df in full_tables().items():
        validate(name, df)


@pytest.mark.parametrize(
    ("table", "mutate", "field", "words"),
    [
        ("zones", lambda d: d.drop(columns=["altitude_m"]), "zones.altitude_m", "column missing"),
        ("zones", lambda d: d.assign(zone_id=d["zone_id"].astype("int64")), "zones.zone_id", "expected int32"),
        ("zones", lambda d: d.assign(zone_id=np.array([0, 2], dtype=np.int32)), "zones.zone_id", "0..1"),
        ("throughput", lambda d: d.assign(cqi=np.array([0, 15], dtype=np.int8)), "throughput.cqi", "below the minimum"),
        ("throughput", lambda d: d.assign(throughput_mbps=[np.inf, 1.0]), "throughput.throughput_mbps", "infinite"),
        ("vehicles", lambda d: d.assign(vehicles=[-1.0, 0, 0, 0]), "vehicles.vehicles", "below the minimum"),
        ("vehicles", lambda d: d.assign(step=np.zeros(4, dtype=np.int32)), "vehicles.area_id,step", "duplicate"),
        ("vehicles", lambda d: d.assign(vehicles=[np.nan, 0, 0, 0]), "vehicles.vehicles", "null"),
        ("areas", lambda d: d.to_crs("EPSG:4326"), "areas.geometry", "not projected"),
        ("areas", lambda d: d.set_geometry([Point(0, 0), Point(1, 1)], crs=CRS), "areas.geometry", "geometry types"),
    ],
)
def test_bad_tables_are_refused_naming_the_column(table, mutate, field, words) -> None:
    df = mutate(good_tables()[table])
    with pytest.raises(SchemaError) as err:
        validate(table, df)
    assert field in str(err.value) and words in str(err.value)


def test_plans_action_values_and_string_dtype() -> None:
    plans = pd.DataFrame(
        {
            "strategy": pd.Series(["baseline"] * 2, dtype="string"),
            "drone": np.array([0, 0], dtype=np.int32),
            "step": np.array([0, 1], dtype=np.int32),
            "action": pd.Series(["cover", "fly"], dtype="string"),
            "zone_id": np.array([0, 0], dtype=np.int32),
            "to_zone": np.array([0, 0], dtype=np.int32),
            "battery_after": np.array([19, 18], dtype=np.int32),
        }
    )
    with pytest.raises(SchemaError, match=r"plans\.action.*'fly'"):
        validate("plans", plans)


def test_publish_then_validate_then_tamper(tmp_path: Path) -> None:
    res = publish(tmp_path, "demo", full_tables(), manifest())
    assert res.path == tmp_path / "demo"
    summary = validate_dataset(res.path)
    assert summary["tables"]["vehicles"] == 4
    man = json.loads((res.path / "manifest.json").read_text())
    assert set(man["tables"]) == set(TABLES)
    # same content, same hash (independent of the file's metadata)
    assert man["tables"]["zones"]["sha256"] == table_content_sha256(read_table(res.path, "zones"))

    # a table with a column removed: validate names table and column
    df = pd.read_parquet(res.path / "throughput.parquet").drop(columns=["snr_db"])
    df.to_parquet(res.path / "throughput.parquet", index=False)
    with pytest.raises(SchemaError, match=r"throughput\.snr_db.*column missing"):
        validate_dataset(res.path)


def test_hand_edited_value_is_reported(tmp_path: Path) -> None:
    res = publish(tmp_path, "demo", full_tables(), manifest())
    df = pd.read_parquet(res.path / "vehicles.parquet")
    df.loc[0, "vehicles"] = 99.0
    df.to_parquet(res.path / "vehicles.parquet", index=False)
    with pytest.raises(SchemaError, match="changed after publishing"):
        validate_dataset(res.path)


def test_invalid_table_publishes_nothing_and_keeps_previous(tmp_path: Path) -> None:
    first = publish(tmp_path, "demo", full_tables(), manifest(run=1))
    before = (first.path / "manifest.json").read_text()
    bad = full_tables()
    bad["vehicles"] = bad["vehicles"].assign(vehicles=[-5.0, 0, 0, 0])
    with pytest.raises(SchemaError):
        publish(tmp_path, "demo", bad, manifest(run=2))
    assert (first.path / "manifest.json").read_text() == before
    assert not any((tmp_path / ".staging").iterdir())


def test_republish_swaps_and_keeps_history(tmp_path: Path) -> None:
    publish(tmp_path, "demo", full_tables(), manifest(run=1))
    res = publish(tmp_path, "demo", full_tables(), manifest(run=2))
    man = json.loads((res.path / "manifest.json").read_text())
    assert man["parameters"]["run"] == 2
    assert res.previous is not None and res.previous.is_dir()
    old = json.loads((res.previous / "manifest.json").read_text())
    assert old["parameters"]["run"] == 1


def test_cross_table_reference_checked(tmp_path: Path) -> None:
    t = full_tables()
    t["throughput"] = t["throughput"].assign(zone_id=np.array([0, 7], dtype=np.int32))
    with pytest.raises(SchemaError, match=r"throughput\.zone_id.*not in zones"):
        publish(tmp_path, "demo", t, manifest())
    assert not (tmp_path / "demo").exists()


def test_unwritable_root_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(PublishError, match="output root"):
        publish(blocker / "root", "demo", full_tables(), manifest())


def test_every_contract_table_has_a_schema() -> None:
    assert set(TABLES) == {"flood", "tracts", "roads", "areas", "zones", "zone_links", "throughput",
                           "vehicles", "plans", "allocation", "service", "metrics"}
