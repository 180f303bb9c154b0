"""Self-describing datasets: the contract ships with the code and into every build, every
column says what it is and in which unit (in the code and in each Parquet field), and
zone_links carries its geometry."""

from __future__ import annotations

import json
import re
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import shapely
from conftest import PROJECT_ROOT
from report_fixture import make_small_dataset

from pipeline.dataset.read import read_build
from pipeline.dataset.tables import field_metadata, table_content_sha256, zone_link_lines
from pipeline.errors import SchemaError
from schemas import (
    CONTRACT_FILE,
    CONTRACT_SHA256,
    CONTRACT_VERSION,
    REQUIRED_TABLES,
    TABLES,
    contract_sha256,
    empty_table,
    validate,
    validate_manifest,
)

SHARED_CONTRACT = PROJECT_ROOT.parent / "shared" / "CONTRACT.md"

#: the unit a column's name promises (STYLE: units in names)
SUFFIX_UNIT = {"_m": "m", "_mps": "m/s", "_db": "dB", "_mbps": "Mbit/s", "_veh_per_h": "veh/h", "_m_max": "m"}


@pytest.fixture(scope="module")
def published(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_small_dataset(tmp_path_factory.mktemp("contract") / "out")


# ----------------------------------------------------------------------------- the contract's text
def test_the_shipped_contract_equals_the_shared_one() -> None:
    if not SHARED_CONTRACT.is_file():
        pytest.skip("no ../shared/CONTRACT.md beside the project (a plain clone): nothing to drift from")
    assert CONTRACT_FILE.read_bytes() == SHARED_CONTRACT.read_bytes(), (
        "schemas/CONTRACT.md differs from ../shared/CONTRACT.md: copy it, revisit schemas/ and "
        "CONTRACT_VERSION, then update CONTRACT_SHA256"
    )


def test_the_code_implements_the_shipped_text() -> None:
    assert contract_sha256() == CONTRACT_SHA256
    assert re.fullmatch(r"\d+(\.\d+)*", CONTRACT_VERSION)


def test_every_column_the_contract_names_is_in_the_schema() -> None:
    """The contract's table of tables, read off its text: each named column has a ColumnSpec."""
    rows = re.findall(r"^\| `(\w+)\.parquet` \|[^|]*\| (.*) \|$", CONTRACT_FILE.read_text(), flags=re.M)
    assert {name for name, _ in rows} == set(TABLES)
    for name, columns in rows:
        while re.search(r"\([^()]*\)", columns):  # drop "(type: values ...)" asides
            columns = re.sub(r"\([^()]*\)", "", columns)
        named = set(re.findall(r"`(\w+)`", columns))
        assert named, name
        assert named <= {c.name for c in TABLES[name].columns}, (name, named - {c.name for c in TABLES[name].columns})


# ----------------------------------------------------------------------------- descriptions and units
@pytest.mark.parametrize("table", sorted(TABLES))
def test_every_column_has_a_description_and_the_unit_its_name_says(table: str) -> None:
    for spec in TABLES[table].columns:
        assert spec.description.strip() and spec.unit.strip(), f"{table}.{spec.name}"
        for suffix, unit in SUFFIX_UNIT.items():
            if spec.name.endswith(suffix):
                assert spec.unit == unit, f"{table}.{spec.name}: unit {spec.unit!r}, name says {unit!r}"
        if spec.name.endswith("_id") or spec.name in ("from_zone", "to_zone", "drone", "geoid", "u", "v"):
            assert spec.unit == "id", f"{table}.{spec.name}"


def test_a_published_build_carries_the_contract_and_its_field_metadata(published: Path) -> None:
    assert (published / "CONTRACT.md").read_bytes() == CONTRACT_FILE.read_bytes()
    man = json.loads((published / "manifest.json").read_text())
    assert man["files"] == {"CONTRACT.md": CONTRACT_SHA256}
    assert man["contract_version"] == CONTRACT_VERSION
    for name in REQUIRED_TABLES:
        path = published / TABLES[name].filename
        meta = field_metadata(path)
        for spec in TABLES[name].columns:
            assert meta[spec.name] == {"description": spec.description, "unit": spec.unit}, (name, spec.name)
        file_meta = json.loads(pq.read_schema(path).metadata[b"uavcover"])
        assert file_meta == {"table": name, "description": TABLES[name].description,
                             "contract_version": CONTRACT_VERSION}
        # the metadata is not content: the hash is the data's alone
        df = gpd.read_parquet(path) if TABLES[name].geometric else pd.read_parquet(path)
        assert table_content_sha256(df) == man["tables"][name]["sha256"]


def test_geoparquet_metadata_survives_beside_ours(published: Path) -> None:
    geo = json.loads(pq.read_schema(published / "zones.parquet").metadata[b"geo"])
    assert geo["primary_column"] == "geometry"
    assert gpd.read_parquet(published / "zones.parquet").crs.to_epsg() == 32610


def test_zone_links_are_lines_from_zone_to_zone(published: Path) -> None:
    build = read_build(published, ["zones", "zone_links"])
    zl, zones = build["zone_links"], build["zones"].set_index("zone_id")
    assert isinstance(zl, gpd.GeoDataFrame) and zl.crs == zones.crs and len(zl) == 24
    start = shapely.get_point(zl.geometry.values, 0)
    end = shapely.get_point(zl.geometry.values, -1)
    assert (shapely.get_x(start) == zones.loc[zl["from_zone"], "x_m"].to_numpy()).all()
    assert (shapely.get_y(end) == zones.loc[zl["to_zone"], "y_m"].to_numpy()).all()
    assert zl.geometry.length.to_numpy() == pytest.approx(zl["distance_m"].to_numpy())


def test_zone_link_lines_helper_matches_hand_made_lines() -> None:
    zones = gpd.GeoDataFrame({"zone_id": np.array([0, 1, 2], dtype=np.int32), "x_m": [0.0, 300.0, 300.0],
                              "y_m": [0.0, 0.0, 400.0]}, geometry=shapely.points([(0, 0), (300, 0), (300, 400)]),
                             crs="EPSG:32610")
    links = pd.DataFrame({"from_zone": np.array([0, 2], dtype=np.int32), "to_zone": np.array([2, 1], dtype=np.int32),
                          "distance_m": [500.0, 400.0]})
    out = zone_link_lines(zones, links)
    assert [list(g.coords) for g in out.geometry] == [[(0.0, 0.0), (300.0, 400.0)], [(300.0, 400.0), (300.0, 0.0)]]
    assert out.geometry.length.tolist() == [500.0, 400.0] and out.crs.to_epsg() == 32610
    validate("zone_links", out)


# ----------------------------------------------------------------------------- the manifest
GOOD = {"contract_version": CONTRACT_VERSION, "tables": {"zones": {"sha256": "a" * 64}},
        "parameters": {k: 1 for k in ("steps", "step_minutes", "drones", "battery_steps", "window_steps",
                                      "zone_link_max_m", "uav_altitude_m", "ue_height_m", "frequency_ghz",
                                      "tx_power_dbm", "noise_dbm", "resource_blocks")}
        | {"objective": "leximin", "alpha": 1.0, "start_sites": [0], "radio_model": "m2135-umi-los"}}


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda m: m.update(tables=["zones"]), "tables: expected an object keyed by table name, got a JSON array"),
        (lambda m: m.pop("parameters"), "manifest.json lacks 'parameters'"),
        (lambda m: m["parameters"].pop("noise_dbm"), "parameters: parameters ['noise_dbm'] missing"),
        (lambda m: m.update(contract_version=7), "contract_version: built for contract 7"),
        (lambda m: m.update(contract_version="one"), "is not a version"),
        (lambda m: m.update(contract_version="1.1.0"), "built for contract 1.1.0; this code reads contract 2"),
        (lambda m: m["tables"].update(zones="abc"), "tables.zones: expected an object holding"),
        (lambda m: m.update(files=["CONTRACT.md"]), "files: expected an object of file name -> sha256"),
    ],
)
def test_manifest_checks_name_the_key(edit, words: str) -> None:
    man = json.loads(json.dumps(GOOD))
    validate_manifest(man)
    edit(man)
    with pytest.raises(SchemaError) as err:
        validate_manifest(man)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_contract_2_parameters_are_required_from_version_2(monkeypatch: pytest.MonkeyPatch) -> None:
    import schemas.contract as contract

    monkeypatch.setattr(contract, "CONTRACT_VERSION", "2")
    man = json.loads(json.dumps(GOOD)) | {"contract_version": "2"}
    for key in ("objective", "alpha", "start_sites", "radio_model"):
        man["parameters"].pop(key)
    with pytest.raises(SchemaError, match=r"\['objective', 'alpha', 'start_sites', 'radio_model'\] missing"):
        validate_manifest(man)
    man["parameters"].update(objective="leximin", alpha=1.0, start_sites=[0], radio_model="m2135-umi-los")
    validate_manifest(man)
    for key, bad, words in [("objective", "maxmin", "not one of"), ("alpha", -1, "number >= 0"),
                            ("start_sites", [0, 1], "2 start sites for 1 UAVs")]:
        wrong = json.loads(json.dumps(man))
        wrong["parameters"][key] = bad
        with pytest.raises(SchemaError, match=words):
            validate_manifest(wrong)


@pytest.mark.parametrize("table", sorted(TABLES))
def test_empty_tables_are_valid_contract_tables(table: str) -> None:
    df = empty_table(table, "EPSG:32610")
    assert len(df) == 0 and [c.name for c in TABLES[table].columns] == list(df.columns)
    validate(table, df)
