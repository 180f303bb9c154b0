"""Any city, any data vintage (issue 15): real-format files made here, never the shared data.

A tiny city at Baltimore's longitude (UTM 18N) built without ``crs`` publishes in its own
zone, with areas that agree with the ellipsoid; its roads come as an OSM PBF without
``layer``; a 2020-keyed tracts layer with a 2010-keyed table stops at the people stage in
one line; an SRTM tile under another name reads by content.
"""

from __future__ import annotations

import json
import logging
import shutil
import sys
from pathlib import Path

import geopandas as gpd
import numpy as np
import pytest
from pyproj import Geod

from flows.cli import main
from pipeline.config import load_scenario
from pipeline.errors import ConfigError, InputError
from pipeline.ingest import hazard
from pipeline.ingest.roads import load_roads

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bad_inputs import to_toml  # noqa: E402
from osm_pbf import write_pbf  # noqa: E402
from tiny_city import TRACTS_2010, write_tiny_city  # noqa: E402


@pytest.fixture(autouse=True)
def _fresh_logging():
    log = logging.getLogger("uavcover")
    for h in list(log.handlers):
        log.removeHandler(h)
    yield
    for h in list(log.handlers):
        log.removeHandler(h)


def _scenario(tmp: Path, scn: dict) -> Path:
    scn = {**scn, "data_dir": str(tmp / "data"), "output_root": str(tmp / "out")}
    path = tmp / "scenario.toml"
    path.write_text(to_toml(scn))
    return path


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("uavcover:")]


# --------------------------------------------------------------------------- CRS from the region
def test_build_without_crs_publishes_in_the_regions_utm_zone(tmp_path: Path, capsys) -> None:
    scn = write_tiny_city(tmp_path / "data", roads="pbf")  # roads: a PBF, no layer key
    path = _scenario(tmp_path, scn)
    assert main(["build", str(path), "--no-prefect"]) == 0, capsys.readouterr().err
    out = tmp_path / "out" / "tiny"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["crs"] == "EPSG:32618"  # Baltimore: UTM zone 18N, not San Francisco's 10N
    assert "UTM zone of region.bbox" in manifest["crs_source"]
    assert manifest["settings"]["crs"] == "EPSG:32618"
    flood = gpd.read_parquet(out / "flood.parquet")
    tracts = gpd.read_parquet(out / "tracts.parquet")
    assert flood.crs.to_epsg() == 32618 and tracts.crs.to_epsg() == 32618
    # the flood polygon's area in the derived zone matches the ellipsoid (in EPSG:32610, six
    # zones away, it would be ~1.4x too large)
    w, s, e, n = scn["region"]["bbox"]
    north = s + 0.4 * (n - s)
    geodesic = abs(Geod(ellps="WGS84").polygon_area_perimeter([w, e, e, w], [s, s, north, north])[0])
    assert float(flood.area.sum()) == pytest.approx(geodesic, rel=2e-3)
    # the ways of the PBF, not its points: 9 streets + 9 avenues of 8 segments, both directions
    roads = gpd.read_parquet(out / "roads.parquet")
    assert len(roads) == 2 * 18 * 8
    assert manifest["figures"]["people"]["population"] == 4000


def test_unplaced_evacuees_are_one_warning_line_with_count_and_share(tmp_path: Path, capsys) -> None:
    scn = write_tiny_city(tmp_path / "data", roadless_strip=True)
    path = _scenario(tmp_path, scn)
    assert main(["build", str(path), "--no-prefect"]) == 0
    err_lines = capsys.readouterr().err.splitlines()  # the build's log goes to the current stderr
    warnings = [ln for ln in err_lines if "cannot be placed" in ln]
    assert len(warnings) == 1, err_lines
    assert "WARNING" in warnings[0] or "warning" in warnings[0].lower(), warnings
    assert not [ln for ln in err_lines if "warning" in ln.lower() and ln not in warnings]  # no other warning
    figs = json.loads((tmp_path / "out" / "tiny" / "manifest.json").read_text())["figures"]["traffic"]
    unplaced, placed = figs["persons_unplaced"], figs["persons_placed"]
    assert unplaced == pytest.approx(300.0)  # the strip's 300 people, all in the flood, no road
    share = 100 * unplaced / (unplaced + placed)
    assert f"300 of {unplaced + placed:,.0f} evacuees ({share:.1f} %) cannot be placed on a road" in warnings[0]


def test_derived_crs_north_and_south_and_recorded(tmp_path: Path) -> None:
    toml = ('name = "x"\n[region]\nbbox = [{}]\n[hazard]\ndem = "d.tif"\n[people]\ntracts = "t.gpkg"\n'
            '[roads]\npath = "r.osm"\n')
    p = tmp_path / "s.toml"
    for bbox, epsg in (("-76.7, 39.2, -76.5, 39.4", "EPSG:32618"), ("151.1, -33.95, 151.3, -33.8", "EPSG:32756"),
                       ("-122.45, 37.76, -122.38, 37.80", "EPSG:32610")):
        p.write_text(toml.format(bbox))
        sf = load_scenario(p)
        assert sf.crs == epsg and epsg in sf.crs_source
    p.write_text(toml.format("-76.7, 39.2, -76.5, 39.4").replace('name = "x"', 'name = "x"\ncrs = "EPSG:32633"'))
    assert load_scenario(p).crs == "EPSG:32633" and load_scenario(p).crs_source == "scenario"


@pytest.mark.parametrize(("crs", "words"), [
    ("EPSG:2227", "US survey foot"),  # California zone 3, feet: every _m column would be feet
    ("EPSG:4326", "geographic"),
    ("EPSG:99999999", "not a coordinate reference system"),
])
def test_a_crs_not_in_metres_is_refused_in_one_line(tmp_path: Path, crs: str, words: str) -> None:
    p = tmp_path / "s.toml"
    p.write_text(f'name = "x"\ncrs = "{crs}"\n[hazard]\ndem = "d.tif"\n[people]\ntracts = "t.gpkg"\n'
                 '[roads]\npath = "r.osm"\n[region]\nbbox = [-122.45, 37.76, -122.38, 37.80]\n')
    with pytest.raises(ConfigError) as err:
        load_scenario(p)
    line = str(err.value)
    assert words in line and "s.toml" in line and err.value.field == "crs" and "\n" not in line


# --------------------------------------------------------------------------- vintage mismatch
def test_vintage_mismatch_stops_at_the_people_stage_in_one_line(tmp_path: Path, capsys) -> None:
    # 2020 tracts split the 2010 ones: 000101, 000102, ... against a table keyed 000100, ...
    tracts_2020 = ("000101", "000102", "000300", "000401")
    scn = write_tiny_city(tmp_path / "data", tract_codes=tracts_2020, population_codes=TRACTS_2010)
    path = _scenario(tmp_path, scn)
    assert main(["build", str(path), "--no-prefect"]) == 2
    err = capsys.readouterr().err
    lines = _error_lines(err)
    assert len(lines) == 1 and "Traceback" not in err, err
    line = lines[0]
    assert line.startswith("uavcover: input error: ") and "population.csv" in line
    assert "3 of 4 tracts (75.0 %) without population" in line
    assert "'24510000101', '24510000102'" in line  # two tract ids ...
    assert "3 population rows without a tract, e.g. ['24510000100', '24510000200']" in line  # ... and two rows
    assert "holding 3,300 of its 4,000 people, 82.5 %" in line  # 000100, 000200, 000400: 900 + 1100 + 1300
    assert "people.max_unjoined_share" in line
    assert "stage people" not in err and "stage roads" not in err  # stopped there, roads never ran
    assert not (tmp_path / "out" / "tiny").exists()


def test_a_state_table_for_one_county_is_not_a_mismatch(tmp_path: Path) -> None:
    from pipeline.ingest.population import load_tracts

    scn = write_tiny_city(tmp_path / "data")
    csv = tmp_path / "data" / "population.csv"
    # other counties' rows (24005: Baltimore County) hold far more people than ours
    csv.write_text(csv.read_text() + "".join(f"24005{400100 + i},{5000 + i}\n" for i in range(30)))
    res = load_tracts(tmp_path / "data" / scn["people"]["tracts"], crs="EPSG:32618", population_path=csv,
                      max_unjoined_share=0.05)
    assert res.joined == 4 and len(res.population_without_tract) == 30


# --------------------------------------------------------------------------- OSM PBF without layer
def test_osm_pbf_without_layer_reads_its_ways(tmp_path: Path) -> None:
    # a 3 x 3 grid (about 100 m cells): 3 streets + 3 avenues, the middle avenue one-way north;
    # a tagged point (a school) that GDAL puts in the 'points' layer, a footway the loader drops
    ids = {(i, j): 1 + 3 * i + j for i in range(3) for j in range(3)}
    nodes = [(ids[i, j], -76.62 + 0.0012 * j, 39.28 + 0.0009 * i, {}) for i in range(3) for j in range(3)]
    nodes.append((50, -76.619, 39.2805, {"amenity": "school", "name": "P.S. 1"}))
    ways = [(100 + i, [ids[i, j] for j in range(3)], {"highway": "residential"}) for i in range(3)]
    avenue = {"highway": "residential"}
    ways += [(200 + j, [ids[i, j] for i in range(3)], {**avenue, "oneway": "yes"} if j == 1 else avenue)
             for j in range(3)]
    ways.append((300, [ids[0, 0], ids[2, 2]], {"highway": "footway"}))
    pbf = write_pbf(tmp_path / "grid.osm.pbf", nodes, ways)
    net = load_roads(pbf, crs="EPSG:32618")
    # 6 ways of 2 segments each: 12 segments, 2 directions except the one-way avenue's 2
    assert len(net.links) == 12 * 2 - 2
    assert net.report["layer"] == "lines" and net.report["ways_read"] == 7
    assert net.report["non_drivable_by_class"] == {"footway": 1}
    assert len(net.nodes) == 9
    lengths = np.sort(net.links["length_m"].to_numpy())
    # 0.0009 deg of latitude ~ 99.9 m; 0.0012 deg of longitude at 39.28 N ~ 103.4 m
    assert lengths[0] == pytest.approx(99.9, abs=0.3) and lengths[-1] == pytest.approx(103.4, abs=0.3)


# --------------------------------------------------------------------------- SRTM .hgt by content
def _hgt(path: Path, side: int = 1201) -> np.ndarray:
    """A tile whose height is row + column (m, big-endian int16), with one void."""
    rows, cols = np.mgrid[0:side, 0:side]
    z = (rows + cols).astype(">i2")
    z[600, 600] = hazard.SRTM_NODATA
    path.write_bytes(z.tobytes())
    return z


def test_hgt_under_another_name_reads_by_content(tmp_path: Path) -> None:
    z = _hgt(tmp_path / "N39W077.hgt")
    named = hazard._open_raster(tmp_path / "N39W077.hgt", "DEM")  # GDAL's SRTMHGT driver, by name
    shutil.copy(tmp_path / "N39W077.hgt", tmp_path / "baltimore_dem.hgt")
    shutil.copy(tmp_path / "N39W077.hgt", tmp_path / "srtm_N39W077_v3.hgt")
    for other, tile in (("baltimore_dem.hgt", "N39W077"), ("srtm_N39W077_v3.hgt", None)):
        with hazard._open_raster(tmp_path / other, "DEM", tile) as src:
            assert src.transform == named.transform and src.bounds == named.bounds
            assert src.crs.to_epsg() == 4326 and src.nodata == hazard.SRTM_NODATA
            assert np.array_equal(src.read(1), named.read(1))
            assert np.array_equal(src.read(1), z.astype(np.int16))
    named.close()
    # a point: 39.25 N, 76.75 W = row (40 - 39.25) * 1200 = 900, column (77 - 76.75) * 1200 = 300
    x, y = 330_000.0, 4_346_000.0  # near Baltimore in UTM 18N
    from pyproj import Transformer

    lon, lat = Transformer.from_crs("EPSG:32618", "EPSG:4326", always_xy=True).transform(x, y)
    row, col = round((40 - lat) * 1200), round((lon + 77) * 1200)
    got = hazard.sample_elevation_m(tmp_path / "baltimore_dem.hgt", np.array([x]), np.array([y]), "EPSG:32618",
                                    dem_tile="N39W077")
    assert got[0] == row + col


def test_hgt_without_tile_in_name_or_setting_names_the_rule(tmp_path: Path) -> None:
    _hgt(tmp_path / "dem.hgt")
    with pytest.raises(InputError) as err:
        hazard._open_raster(tmp_path / "dem.hgt", "DEM")
    line = str(err.value)
    assert "dem.hgt" in line and "N37W123.hgt" in line and 'hazard.dem_tile = "N37W123"' in line
    assert err.value.field == "hazard.dem_tile"
    (tmp_path / "other.hgt").write_bytes(b"\0" * 1000)  # not SRTM-sized: GDAL's own message
    with pytest.raises(InputError, match="cannot read DEM as a raster"):
        hazard._open_raster(tmp_path / "other.hgt", "DEM")
