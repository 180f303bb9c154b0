"""One end-to-end build per traffic engine (queue, uxsim, matsim, counts) on one tiny
real-format input: MATSim's "equil" network (real MATSim network and events files) as
the roads, with a flood layer and census tracts written here as GeoJSON.

The network (23 links, a ring about 25 km across, coordinates in metres, taken as
EPSG:32610) is read as the roads table, one road link per MATSim link, ``source_id`` the
MATSim link id. A flood box of 6 km around node 12 (0, 0) covers the middle of the
links that meet there; the tracts split the ring at x = -8000 m.  Every build publishes,
validates and passes the independent plan checker; the traffic each engine puts on the
roads is checked against what it must be.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pytest
import shapely
from bad_inputs import to_toml
from plan_checker import check_dataset_dir

from flows.cli import main
from pipeline.traffic.matsim import link_occupancy_from_events, matsim_counts, read_network

CRS = "EPSG:32610"
STEP_S = 3600.0
STEPS = 14  # 0..50400 s: the equil events run from 21510 s to 48419 s


def _scenario(tmp: Path, name: str, traffic: dict) -> Path:
    d = {
        "name": name,
        "description": f"equil network, {traffic['engine']} engine",
        "crs": CRS,
        "data_dir": str(tmp / "data"),
        "output_root": str(tmp / "out"),
        "region": {"bbox": [-21000.0, -11000.0, 6000.0, 7000.0], "bbox_crs": CRS},
        "hazard": {"method": "layer", "flood_layer": "flood.geojson"},
        "people": {"tracts": "tracts.geojson", "geoid_column": "GEOID", "population_column": "population"},
        "roads": {"path": "network.xml.gz", "min_distance_from_flood_m": 200.0},
        "traffic": traffic,
        "time": {"steps": STEPS, "step_minutes": STEP_S / 60},
        "areas": {"n_areas": 6},
        "zones": {"n_zones": 6, "n_recharge": 2, "zone_link_max_m": 20000.0},
        "fleet": {"drones": 2, "battery_steps": 6, "window_steps": 3},
        "planning": {"strategies": ["baseline"], "time_limit_s": 30},
    }
    path = tmp / f"{name}.toml"
    path.write_text(to_toml(d))
    return path


@pytest.fixture(scope="module")
def equil(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The data folder: the equil network and events (copied), a flood layer, tracts."""
    tmp = tmp_path_factory.mktemp("equil")
    data = tmp / "data"
    data.mkdir()
    for f in ("network.xml.gz", "events.xml.gz"):
        shutil.copy(shared_data / "matsim" / "equil" / f, data / f)
    gpd.GeoDataFrame({"depth_m": [1.5]}, geometry=[shapely.box(-3000, -3000, 3000, 3000)], crs=CRS).to_file(
        data / "flood.geojson", driver="GeoJSON"
    )
    gpd.GeoDataFrame(
        {"GEOID": ["06075000100", "06075000200"], "population": [1000, 3000]},
        geometry=[shapely.box(-21000, -11000, -8000, 7000), shapely.box(-8000, -11000, 6000, 7000)],
        crs=CRS,
    ).to_file(data / "tracts.geojson", driver="GeoJSON")
    return tmp


def _build(tmp: Path, name: str, traffic: dict) -> Path:
    assert main(["build", str(_scenario(tmp, name, traffic)), "--no-prefect", "--quiet"]) == 0
    out = tmp / "out" / name
    assert check_dataset_dir(out) == []
    return out


def _published(out: Path) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    roads = gpd.read_parquet(out / "roads.parquet")
    vehicles = pd.read_parquet(out / "vehicles.parquet")
    return roads, vehicles, json.loads((out / "manifest.json").read_text())


def test_roads_are_the_matsim_links(equil: Path) -> None:
    out = _build(equil, "equil-matsim", {"engine": "matsim", "matsim_network": "network.xml.gz",
                                         "matsim_events": "events.xml.gz"})
    roads, vehicles, man = _published(out)
    net = read_network(equil / "data" / "network.xml.gz")
    assert roads["source_id"].tolist() == net.links["link_id"].tolist()  # "1".."23", file order
    assert roads["link_id"].tolist() == list(range(23))
    np.testing.assert_array_equal(roads["length_m"], net.links["length_m"])
    # the matsim engine: N(a,k) is the events' occupancy summed per area, exactly
    occ = link_occupancy_from_events(net, equil / "data" / "events.xml.gz", step_s=STEP_S,
                                     horizon_s=STEPS * STEP_S)
    per_link = occ["vehicles"].to_numpy().reshape(23, STEPS)
    expected = np.zeros((6, STEPS))
    np.add.at(expected, roads["area_id"].to_numpy(), per_link)
    got = vehicles.pivot(index="area_id", columns="step", values="vehicles").to_numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    assert man["figures"]["traffic"]["engine"] == "matsim"
    assert man["figures"]["traffic"]["vehicle_hours"] == pytest.approx(per_link.sum() * STEP_S / 3600)
    assert per_link.sum() > 0


def test_counts_build_matches_by_matsim_id_and_refuses_unknown_ids(equil: Path, capsys) -> None:
    data = equil / "data"
    matsim_counts(data / "network.xml.gz", data / "events.xml.gz", step_minutes=STEP_S / 60,
                  out_path=data / "counts.parquet", horizon_s=STEPS * STEP_S)
    out = _build(equil, "equil-counts", {"engine": "counts", "counts": "counts.parquet"})
    roads, vehicles, man = _published(out)
    counts = pd.read_parquet(data / "counts.parquet")
    per_link = counts.pivot(index="link_id", columns="step", values="vehicles").reindex(roads["source_id"])
    expected = np.zeros((6, STEPS))
    np.add.at(expected, roads["area_id"].to_numpy(), per_link.to_numpy())
    got = vehicles.pivot(index="area_id", columns="step", values="vehicles").to_numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    assert man["figures"]["traffic"]["counts_ids"] == 23
    assert man["figures"]["traffic"]["counts_links_counted"] == 23
    # our own numbering is not an id: "0" is no MATSim link here, "24" neither
    (data / "bad.csv").write_text("link_id,step,vehicles\n1,0,2.0\n0,0,1.0\n24,3,1.0\n")
    capsys.readouterr()
    code = main(["build", str(_scenario(equil, "equil-bad", {"engine": "counts", "counts": "bad.csv"})),
                 "--no-prefect", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert "bad.csv" in err and "2 link id(s) match no road (2 rows), e.g. ['0', '24']" in err
    assert "roads.source_id (here like '1', '2', '3')" in err
    assert not (equil / "out" / "equil-bad").exists()


@pytest.mark.parametrize("engine", ["queue", "uxsim"])
def test_simulated_evacuation_on_the_matsim_roads(equil: Path, engine: str) -> None:
    """Evacuees of the flooded tract (the flood box is 36 km² of its 252 km²: 3000 x 1/7
    = 428.57 people, 256.6 vehicles of 1.67) leave from the flooded links and all arrive."""
    traffic = {"engine": engine, "persons_per_vehicle": 1.67}
    if engine == "uxsim":
        traffic["uxsim_deltan"] = 1
    out = _build(equil, f"equil-{engine}", traffic)
    _, vehicles, man = _published(out)
    fig = man["figures"]["traffic"]
    assert man["figures"]["people"]["evacuees"] == pytest.approx(3000 * 36 / 252)
    assert fig["persons_placed"] == pytest.approx(3000 * 36 / 252)
    assert fig["vehicles"] == round(3000 * 36 / 252 / 1.67)  # 257
    assert fig["arrived_at_end"] == fig["vehicles"] and fig["waiting_at_end"] == 0
    assert vehicles["vehicles"].sum() * STEP_S / 3600 == pytest.approx(fig["vehicle_hours"])
    assert fig["vehicle_hours"] > 0
