"""The catalogue of malformed and hostile inputs (used by tests/test_bad_inputs.py).

Each case is a function ``case(tmp, city) -> BadInput``: it copies the small synthetic
city (``city``, a folder of real-format input files) into ``tmp/data``, writes the
scenario ``tmp/scenario.toml`` (output root ``tmp/out``), spoils one input, and returns
the ``uavcover`` arguments plus the fragment(s) the one-line error must contain.
``CASES`` lists them in order; ``python tests/bad_inputs.py`` prints the Markdown table
of docs/reliability.md (input -> message) by running each case.
"""

from __future__ import annotations

import bz2
import gzip
import io
import json
import math
import shutil
import struct
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

NAME = "small"

#: the small scenario (as /tmp/small.toml): synthetic city at scale 0.25, 24 steps
BASE: dict[str, Any] = {
    "name": NAME,
    "synthetic": {"enabled": True, "scale": 0.25},
    "hazard": {"dem": "dem.tif", "flood_elevation_m": 3.0},
    "people": {"tracts": "tracts.gpkg", "population": "population.csv"},
    "roads": {"path": "roads.osm"},
    "time": {"steps": 24},
    "areas": {"n_areas": 40},
    "zones": {"n_zones": 12, "n_recharge": 2, "zone_link_max_m": 700.0},
    "fleet": {"drones": 3, "battery_steps": 6, "window_steps": 4},
    "planning": {"strategies": ["relaxed", "baseline"], "time_limit_s": 60},
}


@dataclass
class BadInput:
    """What to run and what the single error line must say."""

    args: list[str]
    expect: list[str]  # fragments, all required (case-insensitive)
    kind: str = "input error"  # the error kind printed after "uavcover: "
    out: Path | None = None  # output root that must hold no new build
    names_file: str | None = None  # a file name the line must name
    exit_code: int = 2
    absent: list[str] = field(default_factory=list)  # text the line must NOT hold (a file's content)


@dataclass
class Case:
    id: str
    input: str  # what is wrong, for the docs table
    make: Callable[[Path, Path], BadInput]
    tags: set[str] = field(default_factory=set)


# ----------------------------------------------------------------------------- helpers
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def to_toml(d: dict[str, Any]) -> str:
    """A tiny TOML writer for the flat two-level scenario dicts used here."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def setup(tmp: Path, city: Path, **sections: dict[str, Any]) -> Path:
    """Copy the city to ``tmp/data`` and write ``tmp/scenario.toml``; return its path.

    ``sections`` update BASE section by section (``hazard={"dem": "x.tif"}``); a value
    ``None`` removes the key.
    """
    data = tmp / "data"
    if not data.exists():
        shutil.copytree(city, data)
    d: dict[str, Any] = {"name": NAME, "data_dir": str(data), "output_root": str(tmp / "out")}
    for k, v in BASE.items():
        d[k] = dict(v) if isinstance(v, dict) else v
    for sec, upd in sections.items():
        if not isinstance(upd, dict):
            d[sec] = upd
            continue
        d.setdefault(sec, {})
        for k, v in upd.items():
            if v is None:
                d[sec].pop(k, None)
            else:
                d[sec][k] = v
    path = tmp / "scenario.toml"
    path.write_text(to_toml(d))
    return path


def build(scn: Path, expect: list[str] | str, **kw: Any) -> BadInput:
    expect = [expect] if isinstance(expect, str) else expect
    if kw.get("kind", "input error") == "config error":
        kw.setdefault("names_file", scn.name)  # a settings mistake names the scenario file
    return BadInput(["build", str(scn), "--no-prefect"], expect, out=scn.parent / "out", **kw)


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: max(1, int(len(data) * keep))])


def _rewrite_dem(path: Path, fn: Callable[[Any, dict], tuple[Any, dict]]) -> None:
    import rasterio

    with rasterio.open(path) as src:
        arr = src.read(1)
        prof = src.profile.copy()
    arr, prof = fn(arr, prof)
    with rasterio.open(path, "w", **prof) as dst:
        dst.write(arr, 1)


def _rewrite_tracts(data: Path, fn: Callable[[Any], Any], name: str = "tracts.gpkg", **write: Any) -> Path:
    import geopandas as gpd

    g = gpd.read_file(data / "tracts.gpkg")
    g = fn(g)
    out = data / name
    if out.exists() and out.is_file():
        out.unlink()
    g.to_file(out, **write)
    return out


def _population(data: Path, rows: list[tuple[str, str]], header: str = "GEOID,P001001") -> None:
    import pandas as pd

    pop = pd.read_csv(data / "population.csv", dtype=str)
    lines = [header]
    lines += [f"{g},{p}" for g, p in zip(pop["GEOID"], pop["P001001"], strict=True)]
    for idx, val in rows:  # replace the population of row idx
        i = int(idx) + 1
        g = lines[i].split(",")[0]
        lines[i] = f"{g},{val}"
    (data / "population.csv").write_text("\n".join(lines) + "\n")


# ----------------------------------------------------------------------------- scenario file
def scenario_toml_syntax(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    scn.write_text(scn.read_text().replace("[fleet]", "[fleet", 1))
    return build(scn, ["scenario.toml", "not valid TOML"], kind="config error")


def scenario_unknown_key(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, fleet={"dronez": 3}), ["fleet.dronez"], kind="config error")


def scenario_wrong_type(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, fleet={"drones": "three"}), ["fleet.drones"], kind="config error")


def scenario_nan(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, hazard={"flood_elevation_m": float("nan")}), ["hazard.flood_elevation_m"],
                 kind="config error")


def scenario_inf(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, radio={"tx_power_dbm": float("inf")}), ["radio.tx_power_dbm"], kind="config error")


def scenario_huge_tx_power(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, radio={"tx_power_dbm": 1e300}), ["radio.tx_power_dbm", "less than or equal to 60"],
                 kind="config error")


def scenario_huge_steps(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, time={"steps": 10**12}), ["time.steps"], kind="config error")


def scenario_flood_elevation_3000(tmp: Path, city: Path) -> BadInput:
    # 3000 m: a value in the wrong unit (mm, or feet x 1000) floods everything
    return build(setup(tmp, city, hazard={"flood_elevation_m": 3000.0}), ["flood_elevation_m", "3000"],
                 names_file="dem.tif")


def scenario_path_escapes(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, hazard={"dem": "../../../etc/passwd"}), ["leaves the data folder", "hazard.dem"],
                 kind="config error")


def scenario_missing_input(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, people={"tracts": "no-such-tracts.gpkg"}), ["not found", "people.tracts"],
                 names_file="no-such-tracts.gpkg")


def scenario_not_found(tmp: Path, city: Path) -> BadInput:
    setup(tmp, city)
    return build(tmp / "missing.toml", ["missing.toml", "not found"], kind="config error")


def scenario_bad_name(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, name="../escape"), ["name"], kind="config error")


def scenario_window_gt_steps(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, fleet={"window_steps": 50}), ["window_steps", "time.steps"], kind="config error")


# ----------------------------------------------------------------------------- DEM
def dem_truncated(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _truncate(tmp / "data" / "dem.tif", 0.4)
    return build(scn, ["truncated or corrupt"], names_file="dem.tif")


def dem_not_a_raster(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    (tmp / "data" / "dem.tif").write_text("this is not a GeoTIFF\n")
    return build(scn, ["cannot read DEM as a raster"], names_file="dem.tif")


def dem_all_nodata(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)

    def spoil(arr, prof):
        arr[:] = prof["nodata"]
        return arr, prof

    _rewrite_dem(tmp / "data" / "dem.tif", spoil)
    return build(scn, ["dem.tif", "nodata"], names_file="dem.tif")


def dem_all_nan(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)

    def spoil(arr, prof):
        arr[:] = float("nan")
        prof = {**prof, "nodata": None}
        return arr, prof

    _rewrite_dem(tmp / "data" / "dem.tif", spoil)
    return build(scn, ["no valid elevation"], names_file="dem.tif")


def dem_far_from_region(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    from affine import Affine

    def spoil(arr, prof):
        t = prof["transform"]
        return arr, {**prof, "transform": Affine(t.a, t.b, t.c + 500_000.0, t.d, t.e, t.f + 2_000_000.0)}

    _rewrite_dem(tmp / "data" / "dem.tif", spoil)
    return build(scn, ["does not cover the study region"], names_file="dem.tif")


def dem_no_crs(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)

    def spoil(arr, prof):
        return arr, {**prof, "crs": None}

    _rewrite_dem(tmp / "data" / "dem.tif", spoil)
    return build(scn, ["no coordinate reference system"], names_file="dem.tif")


def dem_absolute_system_file(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, hazard={"dem": "/etc/passwd"}), ["cannot read DEM as a raster"], names_file="passwd")


# ----------------------------------------------------------------------------- tracts
def tracts_truncated_gpkg(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _truncate(tmp / "data" / "tracts.gpkg", 0.3)
    return build(scn, ["cannot open as a vector file"], names_file="tracts.gpkg")


def tracts_empty_layer(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _rewrite_tracts(tmp / "data", lambda g: g.iloc[:0], driver="GPKG", layer="tracts")
    return build(scn, ["empty (0 features)"], names_file="tracts.gpkg")


def tracts_duplicate_geoid(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)

    def spoil(g):
        g = g.copy()
        g.loc[g.index[1], "GEOID"] = g.loc[g.index[0], "GEOID"]
        return g

    _rewrite_tracts(tmp / "data", spoil, driver="GPKG", layer="tracts")
    return build(scn, ["duplicate GEOIDs"], names_file="tracts.gpkg")


def tracts_missing_geoid_column(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _rewrite_tracts(tmp / "data", lambda g: g.rename(columns={"GEOID": "TRACT"}), driver="GPKG", layer="tracts")
    return build(scn, ["GEOID", "missing", "TRACT"], names_file="tracts.gpkg")


def tracts_points_not_polygons(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _rewrite_tracts(tmp / "data", lambda g: g.set_geometry(g.geometry.representative_point()), driver="GPKG",
                    layer="tracts")
    return build(scn, ["no polygons", "Point"], names_file="tracts.gpkg")


def tracts_geojson_truncated(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, people={"tracts": "tracts.geojson"})
    out = _rewrite_tracts(tmp / "data", lambda g: g, name="tracts.geojson", driver="GeoJSON")
    _truncate(out, 0.5)
    return build(scn, ["cannot open as a vector file"], names_file="tracts.geojson")


def tracts_zip_no_crs(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, people={"tracts": "tracts.zip"})
    shp = tmp / "shp"
    shp.mkdir()
    _rewrite_tracts(tmp / "data", lambda g: g, name="../shp/tracts.shp", driver="ESRI Shapefile")
    with zipfile.ZipFile(tmp / "data" / "tracts.zip", "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(shp.iterdir()):
            if f.suffix != ".prj":  # no .prj: no CRS
                zf.write(f, f.name)
    return build(scn, ["no coordinate reference system"], names_file="tracts.zip")


def tracts_zip_truncated(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, people={"tracts": "tracts.zip"})
    shp = tmp / "shp"
    shp.mkdir()
    _rewrite_tracts(tmp / "data", lambda g: g, name="../shp/tracts.shp", driver="ESRI Shapefile")
    with zipfile.ZipFile(tmp / "data" / "tracts.zip", "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(shp.iterdir()):
            zf.write(f, f.name)
    _truncate(tmp / "data" / "tracts.zip", 0.6)
    return build(scn, ["not a readable zip archive"], names_file="tracts.zip")


def _zip_bomb(path: Path, members: int = 2, claimed: int = 0xFFFFFFF0) -> None:
    """A small zip whose central directory claims ``claimed`` bytes per member."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for i in range(members):
            zf.writestr(f"tracts{i}.dbf", b"\0" * 1000)
    data = bytearray(buf.getvalue())
    pos = 0
    while (pos := data.find(b"PK\x01\x02", pos)) >= 0:  # central directory headers
        struct.pack_into("<I", data, pos + 24, claimed)  # uncompressed size
        pos += 4
    path.write_bytes(bytes(data))


def tracts_zip_bomb_claimed(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, people={"tracts": "tracts.zip"})
    _zip_bomb(tmp / "data" / "tracts.zip")
    return build(scn, ["zip bomb", "refused before extracting"], names_file="tracts.zip")


def tracts_zip_bomb_ratio(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, people={"tracts": "tracts.zip"})
    with zipfile.ZipFile(tmp / "data" / "tracts.zip", "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("tracts.dbf", b"\0" * (40 << 20))  # 40 MiB of zeros: ~1000:1
    return build(scn, ["zip bomb", "above the 200:1"], names_file="tracts.zip")


def tracts_zip_slip(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, people={"tracts": "tracts.zip"})
    with zipfile.ZipFile(tmp / "data" / "tracts.zip", "w") as zf:
        zf.writestr("../../evil.shp", b"x")
    return build(scn, ["leaves the archive"], names_file="tracts.zip")


# ----------------------------------------------------------------------------- population CSV
def population_nan(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _population(tmp / "data", [("2", "nan")])
    return build(scn, ["P001001", "whole number", "nan"], names_file="population.csv")


def population_inf(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _population(tmp / "data", [("1", "inf")])
    return build(scn, ["P001001", "whole number", "inf"], names_file="population.csv")


def population_negative(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _population(tmp / "data", [("0", "-50")])
    return build(scn, ["P001001", ">= 0", "-50"], names_file="population.csv")


def population_text(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _population(tmp / "data", [("3", "many")])
    return build(scn, ["P001001", "whole number", "many"], names_file="population.csv")


def population_huge(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _population(tmp / "data", [("3", "1e30")])
    return build(scn, ["P001001", "implausibly large", "1e30"], names_file="population.csv")


def population_missing_column(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _population(tmp / "data", [], header="GEOID,POP")
    return build(scn, ["P001001", "missing", "POP"], names_file="population.csv")


def population_binary(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    (tmp / "data" / "population.csv").write_bytes(bytes(range(256)) * 8)
    return build(scn, ["cannot read population CSV"], names_file="population.csv")


def population_empty(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    (tmp / "data" / "population.csv").write_bytes(b"")
    return build(scn, ["cannot read population CSV"], names_file="population.csv")


def population_duplicate_geoid(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    p = tmp / "data" / "population.csv"
    lines = p.read_text().splitlines()
    lines.append(lines[1])
    p.write_text("\n".join(lines) + "\n")
    return build(scn, ["duplicate GEOIDs"], names_file="population.csv")


# ----------------------------------------------------------------------------- roads OSM XML
def osm_truncated(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _truncate(tmp / "data" / "roads.osm", 0.5)
    return build(scn, ["cannot read", "road network"], names_file="roads.osm")


def osm_external_entity(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    p = tmp / "data" / "roads.osm"
    text = p.read_text()
    head, rest = text.split("\n", 1)
    xxe = '<!DOCTYPE osm [ <!ENTITY xxe SYSTEM "file:///etc/passwd"> ]>'
    p.write_text(head + "\n" + xxe + "\n" + rest.replace('generator="uavcover-synthetic"', 'generator="&xxe;"', 1))
    return build(scn, ["DOCTYPE", "refused before parsing"], names_file="roads.osm")


def osm_billion_laughs_bz2(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, roads={"path": "roads.osm.bz2"})
    text = (tmp / "data" / "roads.osm").read_text()
    head, rest = text.split("\n", 1)
    ents = ['<!ENTITY lol "lol">'] + [
        f'<!ENTITY lol{i} "{("&lol" + str(i - 1) + ";") * 10 if i > 1 else "&lol;" * 10}">' for i in range(1, 10)]
    dtd = "<!DOCTYPE osm [\n" + "\n".join(ents) + "\n]>"
    rest = rest.replace('generator="uavcover-synthetic"', 'generator="&lol9;"', 1)
    (tmp / "data" / "roads.osm.bz2").write_bytes(bz2.compress((head + "\n" + dtd + "\n" + rest).encode()))
    return build(scn, ["DOCTYPE", "billion-laughs"], names_file="roads.osm.bz2")


def osm_corrupt_bz2(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, roads={"path": "roads.osm.bz2"})
    data = bz2.compress((tmp / "data" / "roads.osm").read_bytes())
    (tmp / "data" / "roads.osm.bz2").write_bytes(data[:20] + b"\x00" * 64 + data[84:])
    return build(scn, ["cannot be decompressed"], names_file="roads.osm.bz2")


def osm_no_drivable_roads(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    p = tmp / "data" / "roads.osm"
    import re

    p.write_text(re.sub(r'k="highway" v="[^"]*"', 'k="highway" v="footway"', p.read_text()))
    return build(scn, ["no drivable ways", "footway"], names_file="roads.osm")


# ----------------------------------------------------------------------------- traffic counts
def counts_corrupt(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, traffic={"engine": "counts", "counts": "counts.csv"})
    (tmp / "data" / "counts.csv").write_text("link_id,step,vehicles\n1,0,abc\n2,x,1\n")
    return build(scn, ["not a number"], names_file="counts.csv")


# ----------------------------------------------------------------------------- MATSim
_NETWORK = """<?xml version="1.0" encoding="utf-8"?>
{dtd}
<network name="{name}">
  <nodes>
    <node id="1" x="0" y="0"/>
    <node id="2" x="1000" y="0"/>
  </nodes>
  <links capperiod="01:00:00">
    <link id="a" from="1" to="2" length="1000" freespeed="10" capacity="1800" permlanes="1"/>
    <link id="b" from="2" to="1" length="1000" freespeed="10" capacity="1800" permlanes="1"/>
  </links>
</network>
"""
_EVENTS = """<?xml version="1.0" encoding="utf-8"?>
<events version="1.0">
""" + "".join(
    f'  <event time="{60 * i}.0" type="entered link" vehicle="v{i}" link="a"/>\n'
    f'  <event time="{60 * i + 100}.0" type="left link" vehicle="v{i}" link="a"/>\n'
    for i in range(40)
) + "</events>\n"


def _matsim_args(tmp: Path, network: str, events: bytes) -> list[str]:
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "network.xml").write_text(network)
    (tmp / "events.xml.gz").write_bytes(events)
    return ["matsim-counts", str(tmp / "network.xml"), str(tmp / "events.xml.gz"), "--out", str(tmp / "counts.csv")]


def matsim_network_entity(tmp: Path, city: Path) -> BadInput:
    dtd = '<!DOCTYPE network [ <!ENTITY xxe SYSTEM "file:///etc/passwd"> ]>'
    args = _matsim_args(tmp, _NETWORK.format(dtd=dtd, name="&xxe;"), gzip.compress(_EVENTS.encode(), mtime=0))
    return BadInput(args, ["network.xml", "entit"], names_file="network.xml")


def matsim_network_billion_laughs(tmp: Path, city: Path) -> BadInput:
    ents = '<!ENTITY lol "lol">' + "".join(
        f'<!ENTITY lol{i} "{("&lol" + str(i - 1) + ";") * 10 if i > 1 else "&lol;" * 10}">' for i in range(1, 10))
    args = _matsim_args(tmp, _NETWORK.format(dtd=f"<!DOCTYPE network [{ents}]>", name="&lol9;"),
                        gzip.compress(_EVENTS.encode(), mtime=0))
    return BadInput(args, ["network.xml", "entit"], names_file="network.xml")


def matsim_events_truncated_gz(tmp: Path, city: Path) -> BadInput:
    ev = gzip.compress(_EVENTS.encode(), mtime=0)
    args = _matsim_args(tmp, _NETWORK.format(dtd="", name="n"), ev[: len(ev) // 2])
    return BadInput(args, ["truncated or corrupt"], names_file="events.xml.gz")


def matsim_events_not_gzip(tmp: Path, city: Path) -> BadInput:
    args = _matsim_args(tmp, _NETWORK.format(dtd="", name="n"), b"\x1f\x8b" + b"garbage" * 50)
    return BadInput(args, ["truncated or corrupt"], names_file="events.xml.gz")


# ----------------------------------------------------------------------------- units, CRS, meaningless builds
def crs_in_feet(tmp: Path, city: Path) -> BadInput:
    # California zone 3 in US survey feet: every _m column would be in feet
    return build(setup(tmp, city, crs="EPSG:2227"), ["crs", "US survey foot", "not metres"], kind="config error")


def crs_geographic(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, crs="EPSG:4326"), ["crs", "geographic"], kind="config error")


def population_geoid_lost_leading_zero(tmp: Path, city: Path) -> BadInput:
    # a spreadsheet turned "06999010100" into the number 6999010100: no row joins
    scn = setup(tmp, city)
    p = tmp / "data" / "population.csv"
    p.write_text(p.read_text().replace("\n0", "\n"))
    return build(scn, ["13 of 13 tracts (100.0 %) without population", "people.max_unjoined_share",
                       "'6999010100'"], names_file="population.csv")


def tracts_overlapping(tmp: Path, city: Path) -> BadInput:
    # every tract twice (a second copy under new GEOIDs, with its own population row)
    scn = setup(tmp, city)
    import pandas as pd

    def spoil(g):
        twin = g.assign(GEOID=g["GEOID"].str.replace("06999", "06998", regex=False))
        return pd.concat([g, twin], ignore_index=True)

    _rewrite_tracts(tmp / "data", spoil, driver="GPKG", layer="tracts")
    p = tmp / "data" / "population.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines + [ln.replace("06999", "06998", 1) for ln in lines[1:]]) + "\n")
    return build(scn, ["tracts overlap", "counted twice"], names_file="tracts.gpkg")


def dem_in_feet(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)

    def spoil(arr, prof):
        return arr * (arr != prof["nodata"]) * 3.28084 + prof["nodata"] * (arr == prof["nodata"]), prof

    _rewrite_dem(tmp / "data" / "dem.tif", spoil)
    return build(scn, ["traffic.max_unplaced_share", "evacuees cannot be placed on a road (100.0 %)", "wrong unit"])


def sea_level_100(tmp: Path, city: Path) -> BadInput:
    # all ground below 100 m is "sea": no land is left to flood
    return build(setup(tmp, city, hazard={"sea_level_m": 100.0}), ["nothing to evacuate", "hazard.sea_level_m"])


def zone_links_too_short(tmp: Path, city: Path) -> BadInput:
    return build(setup(tmp, city, zones={"zone_link_max_m": 0.001}),
                 ["only 2 of 12 zones are usable", "zones.min_usable_share", "zone_link_max_m = 0.001"])


def flood_reaches_few_people(tmp: Path, city: Path) -> BadInput:
    # a flood polygon of 30 m x 30 m on the shore: a handful of people
    scn = setup(tmp, city, hazard={"method": "layer", "flood_layer": "flood.geojson"})
    import geopandas as gpd
    from shapely.geometry import box

    meta = json.loads((tmp / "data" / "city.json").read_text())
    x0, y0 = meta["bbox_m"][0] + 1100.0, meta["bbox_m"][1] + 300.0
    gpd.GeoDataFrame(geometry=[box(x0, y0, x0 + 30, y0 + 30)], crs=meta["crs"]).to_file(
        tmp / "data" / "flood.geojson", driver="GeoJSON")
    return build(scn, ["evacuees", "below the floor of 100", "people.min_evacuees"])


def population_1e9_per_tract(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    import pandas as pd

    pop = pd.read_csv(tmp / "data" / "population.csv", dtype=str)
    _population(tmp / "data", [(str(i), "1000000000") for i in range(len(pop))])
    return build(scn, ["MAX_VEHICLES", "refused before allocating"])


def dem_huge_sparse_geotiff(tmp: Path, city: Path) -> BadInput:
    # 40,000 x 35,000 pixels of 0.2 m (1.4e9), tiled and sparse: a few KB on disk
    scn = setup(tmp, city)
    import numpy as np
    import rasterio
    from affine import Affine

    meta = json.loads((tmp / "data" / "city.json").read_text())
    x0, y1 = meta["bbox_m"][0], meta["bbox_m"][1] + 7000.0
    prof = {"driver": "GTiff", "width": 40_000, "height": 35_000, "count": 1, "dtype": "float32",
            "crs": meta["crs"], "transform": Affine(0.2, 0, x0, 0, -0.2, y1), "tiled": True,
            "sparse_ok": True, "compress": "deflate", "nodata": -9999.0}
    with rasterio.open(tmp / "data" / "dem.tif", "w", **prof) as dst:
        dst.write(np.full((256, 256), 5.0, "float32"), 1, window=rasterio.windows.Window(0, 0, 256, 256))
    return build(scn, ["MAX_RASTER_CELLS", "hazard.resolution_m"], names_file="dem.tif")


def dem_hgt_without_tile_name(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, hazard={"dem": "elevation.hgt"})
    (tmp / "data" / "elevation.hgt").write_bytes(b"\0\0" * 1201 * 1201)
    return build(scn, ["SRTM", "N37W123.hgt", "hazard.dem_tile"], names_file="elevation.hgt")


# ----------------------------------------------------------------------------- one line, never a traceback
def _shapefile_tracts(tmp: Path, prj: str | None = None, to_crs: Any = None, set_crs: Any = None) -> None:
    shp = tmp / "shp"
    shp.mkdir()

    def change(g):
        g = g.to_crs(to_crs) if to_crs is not None else g
        return g.set_crs(set_crs, allow_override=True) if set_crs is not None else g

    _rewrite_tracts(tmp / "data", change, name="../shp/tracts.shp", driver="ESRI Shapefile")
    if prj is not None:
        (shp / "tracts.prj").write_text(prj)
    with zipfile.ZipFile(tmp / "data" / "tracts.zip", "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(shp.iterdir()):
            zf.write(f, f.name)


def tracts_prj_local_cs(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, people={"tracts": "tracts.zip"})
    _shapefile_tracts(tmp, prj='LOCAL_CS["arbitrary",UNIT["metre",1],AXIS["X",EAST],AXIS["Y",NORTH]]')
    return build(scn, ["LOCAL_CS", "local (engineering) CRS"], names_file="tracts.zip")


def tracts_metres_declared_degrees(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city, people={"tracts": "tracts.zip"})
    _shapefile_tracts(tmp, to_crs="EPSG:32610", set_crs="EPSG:4326")
    return build(scn, ["metres declared as degrees", "crs"], names_file="tracts.zip")


def _osm_node_attr(tmp: Path, attr: str, value: str) -> None:
    import re

    p = tmp / "data" / "roads.osm"
    p.write_text(re.sub(f'(<node [^>]*?\\b{attr}=)"[^"]+"', f'\\1"{value}"', p.read_text(), count=1))


def osm_lat_95(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _osm_node_attr(tmp, "lat", "95.0000000")
    return build(scn, ["lat = 95", "-90..90"], names_file="roads.osm")


def osm_lat_nan(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    _osm_node_attr(tmp, "lat", "NaN")
    return build(scn, ["lat = 'NaN'", "-90..90"], names_file="roads.osm")


def graphml_node_without_x(tmp: Path, city: Path) -> BadInput:
    import re

    import osmnx as ox

    scn = setup(tmp, city, roads={"path": "roads.graphml"})
    g = ox.graph_from_xml(tmp / "data" / "roads.osm", simplify=False, retain_all=True)
    ox.save_graphml(g, tmp / "data" / "roads.graphml")
    p = tmp / "data" / "roads.graphml"
    text = p.read_text()
    x_key = re.search(r'<key id="(d\d+)" for="node" attr.name="x"', text).group(1)
    p.write_text(re.sub(f'<data key="{x_key}">[^<]*</data>', "", text, count=1))
    return build(scn, ["has no 'x' coordinate"], names_file="roads.graphml")


def osm_utf16_doctype_without_bom(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    p = tmp / "data" / "roads.osm"
    body = p.read_text().split("\n", 1)[1]  # no XML declaration: the file starts with <!DOCTYPE
    xxe = '<!DOCTYPE osm [ <!ENTITY xxe SYSTEM "file:///etc/passwd"> ]>\n'
    p.write_bytes((xxe + body).encode("utf-16-le"))
    return build(scn, ["DOCTYPE", "refused before parsing"], names_file="roads.osm")


def population_is_a_system_file(tmp: Path, city: Path) -> BadInput:
    bad = build(setup(tmp, city, people={"population": "/etc/os-release"}), ["not a population table"],
                names_file="os-release")
    first = Path("/etc/os-release").read_text().splitlines()[0]
    bad.absent = [first, first.split("=", 1)[0]]  # neither the line nor its key
    return bad


# ----------------------------------------------------------------------------- output
def output_root_under_file(tmp: Path, city: Path) -> BadInput:
    scn = setup(tmp, city)
    blocker = tmp / "a-file"
    blocker.write_text("not a folder\n")
    scn.write_text(scn.read_text().replace(json.dumps(str(tmp / "out")), json.dumps(str(blocker / "out"))))
    return BadInput(["build", str(scn), "--no-prefect"], ["output root cannot be created"], kind="publish error",
                    names_file="a-file",
                    out=blocker / "out")


CASES: list[Case] = [
    Case("scenario_toml_syntax", "scenario file: TOML syntax error (`[fleet` unclosed)", scenario_toml_syntax),
    Case("scenario_unknown_key", "scenario file: unknown key `fleet.dronez`", scenario_unknown_key),
    Case("scenario_wrong_type", "scenario file: `fleet.drones = \"three\"`", scenario_wrong_type),
    Case("scenario_nan", "scenario file: `hazard.flood_elevation_m = nan`", scenario_nan),
    Case("scenario_inf", "scenario file: `radio.tx_power_dbm = inf`", scenario_inf),
    Case("scenario_huge_tx_power", "scenario file: `radio.tx_power_dbm = 1e300`", scenario_huge_tx_power),
    Case("scenario_huge_steps", "scenario file: `time.steps = 10**12`", scenario_huge_steps),
    Case("scenario_flood_elevation_3000", "scenario file: `flood_elevation_m = 3000` (wrong unit)",
         scenario_flood_elevation_3000),
    Case("scenario_path_escapes", "scenario file: `hazard.dem = \"../../../etc/passwd\"`", scenario_path_escapes),
    Case("scenario_missing_input", "scenario file: tracts file does not exist", scenario_missing_input),
    Case("scenario_not_found", "scenario file does not exist", scenario_not_found),
    Case("scenario_bad_name", "scenario file: `name = \"../escape\"`", scenario_bad_name),
    Case("scenario_window_gt_steps", "scenario file: window H = 50 > K = 24 steps", scenario_window_gt_steps),
    Case("dem_truncated", "DEM GeoTIFF truncated to 40 %", dem_truncated),
    Case("dem_not_a_raster", "DEM is a text file", dem_not_a_raster),
    Case("dem_all_nodata", "DEM: every cell nodata", dem_all_nodata),
    Case("dem_all_nan", "DEM: every cell NaN, no nodata value", dem_all_nan),
    Case("dem_far_from_region", "DEM 2000 km away from the region", dem_far_from_region),
    Case("dem_no_crs", "DEM without CRS", dem_no_crs),
    Case("dem_absolute_system_file", "DEM given as absolute `/etc/passwd`", dem_absolute_system_file),
    Case("tracts_truncated_gpkg", "tracts GeoPackage truncated to 30 %", tracts_truncated_gpkg),
    Case("tracts_empty_layer", "tracts layer with 0 features", tracts_empty_layer),
    Case("tracts_duplicate_geoid", "tracts: two tracts with the same GEOID", tracts_duplicate_geoid),
    Case("tracts_missing_geoid_column", "tracts: GEOID column renamed", tracts_missing_geoid_column),
    Case("tracts_points_not_polygons", "tracts: points instead of polygons", tracts_points_not_polygons),
    Case("tracts_geojson_truncated", "tracts GeoJSON cut in the middle", tracts_geojson_truncated),
    Case("tracts_zip_no_crs", "tracts zipped shapefile without .prj (no CRS)", tracts_zip_no_crs),
    Case("tracts_zip_truncated", "tracts zipped shapefile truncated", tracts_zip_truncated),
    Case("tracts_zip_bomb_claimed", "zip whose members claim 4 GB each", tracts_zip_bomb_claimed),
    Case("tracts_zip_bomb_ratio", "zip member 40 MiB of zeros (~1000:1)", tracts_zip_bomb_ratio),
    Case("tracts_zip_slip", "zip member named `../../evil.shp`", tracts_zip_slip),
    Case("population_nan", "population CSV: `nan` population", population_nan),
    Case("population_inf", "population CSV: `inf` population", population_inf),
    Case("population_negative", "population CSV: population -50", population_negative),
    Case("population_text", "population CSV: population `many`", population_text),
    Case("population_huge", "population CSV: population 1e30", population_huge),
    Case("population_missing_column", "population CSV: P001001 column missing", population_missing_column),
    Case("population_binary", "population CSV: binary garbage", population_binary),
    Case("population_empty", "population CSV: empty file", population_empty),
    Case("population_duplicate_geoid", "population CSV: a GEOID listed twice", population_duplicate_geoid),
    Case("osm_truncated", "OSM XML truncated mid-element", osm_truncated),
    Case("osm_external_entity", "OSM XML with an external entity (XXE, `file:///etc/passwd`)", osm_external_entity),
    Case("osm_billion_laughs_bz2", "OSM XML .bz2 with a billion-laughs entity", osm_billion_laughs_bz2),
    Case("osm_corrupt_bz2", "OSM .bz2 with corrupted bytes", osm_corrupt_bz2),
    Case("osm_no_drivable_roads", "OSM XML with only footways", osm_no_drivable_roads),
    Case("counts_corrupt", "link-count CSV with text in numeric columns", counts_corrupt),
    Case("matsim_network_entity", "MATSim network with an external entity", matsim_network_entity),
    Case("matsim_network_billion_laughs", "MATSim network with a billion-laughs entity",
         matsim_network_billion_laughs),
    Case("matsim_events_truncated_gz", "MATSim events .gz truncated", matsim_events_truncated_gz),
    Case("matsim_events_not_gzip", "MATSim events: gzip magic, garbage body", matsim_events_not_gzip),
    Case("output_root_under_file", "output root below a regular file (unwritable)", output_root_under_file),
    Case("crs_in_feet", "scenario file: `crs = \"EPSG:2227\"` (US survey feet)", crs_in_feet),
    Case("crs_geographic", "scenario file: `crs = \"EPSG:4326\"` (degrees)", crs_geographic),
    Case("population_geoid_lost_leading_zero", "population CSV: GEOIDs lost their leading zero (0 of 13 join)",
         population_geoid_lost_leading_zero),
    Case("tracts_overlapping", "tracts: every tract twice under new GEOIDs (people counted twice)",
         tracts_overlapping),
    Case("dem_in_feet", "DEM heights in feet (x 3.28)", dem_in_feet),
    Case("sea_level_100", "scenario file: `hazard.sea_level_m = 100`", sea_level_100),
    Case("zone_links_too_short", "scenario file: `zones.zone_link_max_m = 0.001` (10 of 12 zones unusable)",
         zone_links_too_short),
    Case("flood_reaches_few_people", "flood layer of 30 m x 30 m (a handful of evacuees)", flood_reaches_few_people),
    Case("population_1e9_per_tract", "population CSV: 1e9 people in every tract (inside the per-unit bound)",
         population_1e9_per_tract),
    Case("dem_huge_sparse_geotiff", "DEM: sparse GeoTIFF of 40,000 x 35,000 pixels of 0.2 m (a few KB)",
         dem_huge_sparse_geotiff),
    Case("dem_hgt_without_tile_name", "DEM: an SRTM-sized `.hgt` not named after its tile", dem_hgt_without_tile_name),
    Case("tracts_prj_local_cs", "tracts zipped shapefile whose `.prj` is a LOCAL_CS", tracts_prj_local_cs),
    Case("tracts_metres_declared_degrees", "tracts in UTM metres with a `.prj` saying EPSG:4326",
         tracts_metres_declared_degrees),
    Case("osm_lat_95", "OSM XML: a node at lat = 95", osm_lat_95),
    Case("osm_lat_nan", "OSM XML: a node at lat = NaN", osm_lat_nan),
    Case("graphml_node_without_x", "GraphML roads: a node without `x`", graphml_node_without_x),
    Case("osm_utf16_doctype_without_bom", "OSM XML in UTF-16LE without BOM, starting with an XXE `<!DOCTYPE`",
         osm_utf16_doctype_without_bom),
    Case("population_is_a_system_file", "`people.population = \"/etc/os-release\"` (not a table: nothing echoed)",
         population_is_a_system_file),
]


def main() -> None:  # pragma: no cover - prints the docs table
    """Run every case and print the Markdown table (input | exit | message)."""
    import contextlib
    import sys
    import tempfile

    from flows.cli import main as cli
    from pipeline.ingest.synthetic import generate_city

    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        city = root / "city"
        generate_city(city, seed=0, scale=0.25)
        print("| # | input | exit | message (the one line printed) |")
        print("| --- | --- | --- | --- |")
        for i, case in enumerate(CASES, 1):
            tmp = root / case.id
            tmp.mkdir()
            bad = case.make(tmp, city)
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                rc = cli(bad.args)
            line = [ln for ln in err.getvalue().splitlines() if ln.startswith("uavcover:")]
            msg = (line[-1] if line else "(none)").replace(str(tmp), "$TMP").replace("|", "\\|")
            print(f"| {i} | {case.input} | {rc} | `{msg}` |")
            sys.stdout.flush()


if __name__ == "__main__":  # pragma: no cover
    main()
