"""Tests of the embedded synthetic coastal city (pipeline.ingest.synthetic).

Every check reads the files back with ordinary readers (rasterio, geopandas, pandas,
osmnx) and recomputes what it checks independently of the generator's own code.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import geopandas as gpd
import networkx as nx
import numpy as np
import osmnx as ox
import pandas as pd
import pytest
import rasterio
from lxml import etree
from scipy import ndimage

from pipeline.errors import ConfigError, InputError
from pipeline.ingest.synthetic import FILE_NAMES, generate_city

DRIVABLE = {"primary", "secondary", "tertiary", "residential"}
EIGHT = np.ones((3, 3), bool)


@pytest.fixture(scope="module")
def city_small(tmp_path_factory):
    return generate_city(tmp_path_factory.mktemp("city_small"), seed=0, scale=0.25)


@pytest.fixture(scope="module")
def city_full(tmp_path_factory):
    return generate_city(tmp_path_factory.mktemp("city_full"), seed=0, scale=1.0)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _read_dem(path: Path):
    with rasterio.open(path) as src:
        return src.read(1), src.transform, src


def _flood_independent(elev: np.ndarray, nodata: float, level_m: float, structure=None) -> np.ndarray:
    """Land cells below ``level_m`` connected to sea cells (elev == 0) touching the edge."""
    valid = elev != nodata
    sea = valid & (elev == 0.0)
    low = valid & (elev < level_m)
    lab, _ = ndimage.label(low, structure=structure)
    border = np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    border_sea = np.concatenate([sea[0], sea[-1], sea[:, 0], sea[:, -1]])
    wet_labels = np.unique(border[border_sea & (border > 0)])
    return np.isin(lab, wet_labels) & valid & (elev > 0.0)


def _cell_tract(tracts_utm: gpd.GeoDataFrame, transform, shape) -> np.ndarray:
    """Tract index of each cell centre by a point-in-polygon spatial join (-1: none)."""
    rows, cols = np.indices(shape)
    xs, ys = rasterio.transform.xy(transform, rows.ravel(), cols.ravel())
    pts = gpd.GeoDataFrame(geometry=gpd.points_from_xy(xs, ys), crs=tracts_utm.crs)
    joined = gpd.sjoin(pts, tracts_utm[["geometry"]].reset_index(drop=True), predicate="within", how="left")
    joined = joined[~joined.index.duplicated(keep="first")]
    idx = joined["index_right"].fillna(-1).to_numpy().astype(int)
    return idx.reshape(shape)


# ---------------------------------------------------------------------------- determinism


def test_same_seed_gives_identical_bytes_other_seed_differs(tmp_path):
    a = generate_city(tmp_path / "a", seed=3, scale=0.25)
    b = generate_city(tmp_path / "b", seed=3, scale=0.25)
    c = generate_city(tmp_path / "c", seed=4, scale=0.25)
    for key, name in FILE_NAMES.items():
        assert _sha256(a.out_dir / name) == _sha256(b.out_dir / name), name
        if key != "metadata":  # metadata differs anyway (seed); check the data files
            assert _sha256(a.out_dir / name) != _sha256(c.out_dir / name), name
    numbers = [{k: v for k, v in x.summary().items() if not isinstance(v, str)} for x in (a, b)]
    assert numbers[0] == numbers[1]


# ---------------------------------------------------------------------------- files load


def test_dem_is_projected_float32_with_nodata_voids_and_sea_zero(city_small):
    with rasterio.open(city_small.dem) as src:
        elev = src.read(1)
        assert src.crs.is_projected and src.crs.to_epsg() == 32610
        assert src.nodata == -9999.0 and src.dtypes[0] == "float32"
        assert src.res == (30.0, 30.0)
        assert "TIFFTAG_DATETIME" not in src.tags()
        left, bottom, right, top = src.bounds
    assert 540_000 <= left < right <= 550_000 and 4_170_000 <= bottom < top <= 4_178_000
    voids = elev == -9999.0
    assert 1 <= voids.sum() <= 30  # a few small voids
    sea = elev == 0.0
    # voids are on land: never next to a sea cell
    assert not (ndimage.binary_dilation(voids, EIGHT) & sea).any()
    # the bay is on the east and north edges
    assert sea[:, -1].all() and sea[0, :].all() and not sea[:, 0].all()
    land = ~sea & ~voids
    assert elev[land].min() > 0.0 and 150.0 <= elev[land].max() <= 260.0


def test_tracts_and_population_files(city_small):
    tracts = gpd.read_file(city_small.tracts, layer="tracts")
    assert tracts.crs.to_epsg() == 4326
    assert "GEOID" in tracts.columns
    geoid = tracts["GEOID"].astype(str)
    assert geoid.str.fullmatch(r"06999\d{6}").all() and geoid.is_unique
    assert len(tracts) == city_small.n_tracts >= 8
    pop = pd.read_csv(city_small.population, dtype={"GEOID": str})
    assert list(pop.columns) == ["GEOID", "P001001"]
    assert pop["GEOID"].str.fullmatch(r"06999\d{6}").all()  # leading zero kept
    assert pd.api.types.is_integer_dtype(pop["P001001"])
    # every row joins a tract and every tract has a row: the project's own data warns nothing
    assert sorted(pop["GEOID"]) == sorted(geoid) and len(pop) == len(tracts)
    assert (pop["P001001"] > 0).all()
    assert int(pop["P001001"].sum()) == city_small.population_total
    # tracts tile the land: they cover almost every land cell, and hardly any sea
    elev, transform, _ = _read_dem(city_small.dem)
    idx = _cell_tract(tracts.to_crs(32610), transform, elev.shape)
    land = elev != 0.0
    assert (idx[land] >= 0).mean() > 0.99
    assert (idx[~land] >= 0).sum() < 0.05 * land.sum()


def test_metadata_is_sorted_and_consistent(city_small):
    text = city_small.metadata.read_text()
    meta = json.loads(text)
    assert text == json.dumps(meta, sort_keys=True, indent=2) + "\n"
    assert meta["seed"] == 0 and meta["scale"] == 0.25 and meta["crs"] == "EPSG:32610"
    with rasterio.open(city_small.dem) as src:
        assert meta["bbox_m"] == pytest.approx(list(src.bounds[:2]) + list(src.bounds[2:]))
    assert meta["counts"]["n_tracts"] == city_small.n_tracts
    summary = city_small.summary()
    json.dumps(summary)
    assert summary["dem"] == str(city_small.dem) and summary["n_nodes"] == city_small.n_nodes


def test_osm_xml_structure(city_small):
    root = etree.parse(str(city_small.roads)).getroot()
    assert root.tag == "osm" and root.get("version") == "0.6"
    ids = [int(n.get("id")) for n in root.iter("node")]
    assert min(ids) > 0 and ids == sorted(ids) and len(set(ids)) == len(ids)
    assert all(len(n.get("lat").split(".")[1]) == 7 for n in root.iter("node"))
    known = set(ids)
    assert all(int(nd.get("ref")) in known for nd in root.iter("nd"))
    tags = [{t.get("k"): t.get("v") for t in w.iter("tag")} for w in root.iter("way")]
    kinds = {t.get("highway", "railway=" + t.get("railway", "")) for t in tags}
    assert {"residential", "footway", "cycleway", "railway=rail"} <= kinds
    assert any(t.get("oneway") == "yes" for t in tags)
    res = [t for t in tags if t.get("highway") == "residential"]
    assert any("maxspeed" not in t for t in res) and any("lanes" not in t for t in res)
    speeds = {t["maxspeed"] for t in tags if "maxspeed" in t}
    assert any(s.endswith(" mph") for s in speeds) and any(s.isdigit() for s in speeds)


# ---------------------------------------------------------------------------- roads


def _drivable_graph(path: Path) -> nx.MultiDiGraph:
    G = ox.graph_from_xml(path, simplify=False, retain_all=True)
    drop = [(u, v, k) for u, v, k, hw in G.edges(keys=True, data="highway") if hw not in DRIVABLE]
    G.remove_edges_from(drop)
    G.remove_nodes_from([n for n in list(G.nodes) if G.degree(n) == 0])
    return G


def test_full_scale_roads_load_and_reach_flood_band_and_high_ground(city_full):
    G_all = ox.graph_from_xml(city_full.roads, simplify=False, retain_all=True)
    G = _drivable_graph(city_full.roads)
    assert G.number_of_edges() >= 10_000
    assert G.number_of_edges() == city_full.n_directed_links
    assert G_all.number_of_edges() > G.number_of_edges()  # non-drivable ways present
    assert nx.is_strongly_connected(G)
    elev, transform, _ = _read_dem(city_full.dem)
    nodes = ox.graph_to_gdfs(G, edges=False).to_crs(32610)
    r, c = rasterio.transform.rowcol(transform, nodes.geometry.x.to_numpy(), nodes.geometry.y.to_numpy())
    z = elev[np.asarray(r), np.asarray(c)]
    assert not (z == 0.0).any()  # no road node in the sea
    flooded = _flood_independent(elev, -9999.0, 3.0)
    in_flood = flooded[np.asarray(r), np.asarray(c)]
    assert in_flood.mean() > 0.1  # the low band is served
    assert (z > 50.0).sum() > 200  # and so is the high ground
    assert 3_000 <= len(nodes) <= 8_000


def test_small_scale_is_small(city_small):
    G = _drivable_graph(city_small.roads)
    assert 300 <= G.number_of_edges() <= 1_500
    assert nx.is_strongly_connected(G)


# ---------------------------------------------------------------------------- flood


def _flooded_population(city) -> tuple[float, float]:
    elev, transform, _ = _read_dem(city.dem)
    flooded = _flood_independent(elev, -9999.0, 3.0)
    land = elev != 0.0
    tracts = gpd.read_file(city.tracts, layer="tracts").to_crs(32610)
    pop = pd.read_csv(city.population, dtype={"GEOID": str}).set_index("GEOID")["P001001"]
    idx = _cell_tract(tracts, transform, elev.shape)
    n = len(tracts)
    land_cells = np.bincount(idx[land & (idx >= 0)], minlength=n)
    wet_cells = np.bincount(idx[flooded & (idx >= 0)], minlength=n)
    share = wet_cells / np.maximum(land_cells, 1)
    people = pop.loc[tracts["GEOID"].astype(str)].to_numpy()
    return float(np.sum(people * share)), float(flooded.sum() / land.sum())


def test_flooded_population_calibrated_at_full_scale(city_full):
    people, land_share = _flooded_population(city_full)
    assert people == pytest.approx(170_000, rel=0.10)
    assert 0.15 <= land_share <= 0.25
    tracts = gpd.read_file(city_full.tracts, layer="tracts").to_crs(32610)
    area_km2 = tracts.area.to_numpy() / 1e6
    assert np.median(area_km2) == pytest.approx(2.5, abs=1.0) and area_km2.max() < 5.0


def test_people_scale_with_area(city_small):
    people, land_share = _flooded_population(city_small)
    assert people == pytest.approx(170_000 * 0.25**2, rel=0.10)
    assert 0.15 <= land_share <= 0.25


@pytest.mark.parametrize("structure", [None, EIGHT], ids=["4-conn", "8-conn"])
def test_one_inland_hollow_below_3m_not_connected_to_sea(city_full, structure):
    elev, transform, _ = _read_dem(city_full.dem)
    valid = elev != -9999.0
    sea = valid & (elev == 0.0)
    lab, n = ndimage.label(valid & (elev < 3.0), structure=structure)
    sea_labels = np.unique(lab[sea])
    dry_low = [k for k in range(1, n + 1) if k not in sea_labels]
    assert len(dry_low) == 1
    hollow = lab == dry_low[0]
    assert hollow.sum() >= 20 and elev[hollow].max() < 3.0 and elev[hollow].min() > 0.0
    # it is inland: far from the sea, and the flood does not reach it
    dist_cells = ndimage.distance_transform_edt(~sea)
    assert dist_cells[hollow].min() * 30.0 > 500.0
    assert not (_flood_independent(elev, -9999.0, 3.0, structure) & hollow).any()
    # but a higher flood (above its rim) would not be stopped by connectivity alone
    rim = ndimage.binary_dilation(hollow, EIGHT, iterations=2) & ~hollow
    assert elev[rim & valid].min() >= 3.0


# ---------------------------------------------------------------------------- errors


def test_bad_arguments_raise_pipeline_errors(tmp_path):
    with pytest.raises(ConfigError, match="scale"):
        generate_city(tmp_path / "x", scale=0.0)
    with pytest.raises(ConfigError, match="seed"):
        generate_city(tmp_path / "x", seed=-1)
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    with pytest.raises(InputError) as err:
        generate_city(afile, scale=0.25)
    assert str(afile) in str(err.value) and "\n" not in str(err.value)
