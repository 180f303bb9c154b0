"""A tiny city anywhere on Earth, written as the real-format files a new user brings.

Used by tests/test_any_city.py to try the pipeline on data it has never seen, away from
San Francisco's UTM zone: a square street grid (OSM XML, or OSM PBF through
tests/osm_pbf.py), a flood layer over its southern part (GeoJSON, lon/lat), 2 x 2 census
tracts (GeoJSON, lon/lat, GEOIDs of Baltimore city, state 24 county 510) and a
population CSV keyed by GEOID.  Every coordinate is lon/lat (EPSG:4326), as downloads are.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from osm_pbf import write_pbf  # noqa: E402

#: Baltimore, Maryland (UTM zone 18N, EPSG:32618)
BALTIMORE = (-76.62, 39.28)
GEOID_PREFIX = "24510"
#: 2010-style tract codes of the 2 x 2 tracts, south-west first
TRACTS_2010 = ("000100", "000200", "000300", "000400")
POPULATION = (900, 1100, 700, 1300)


def _grid(lon0: float, lat0: float, n: int, step_deg: tuple[float, float]):
    nodes, ids = [], {}
    for i in range(n):  # rows, south to north
        for j in range(n):  # columns, west to east
            ids[i, j] = len(nodes) + 1
            nodes.append((ids[i, j], round(lon0 + j * step_deg[0], 7), round(lat0 + i * step_deg[1], 7), {}))
    ways = []
    for i in range(n):
        ways.append((100 + i, [ids[i, j] for j in range(n)], {"highway": "residential", "name": f"Street {i}"}))
    for j in range(n):
        ways.append((200 + j, [ids[i, j] for i in range(n)], {"highway": "residential", "name": f"Avenue {j}"}))
    ways.append((300, [ids[0, 0], ids[n - 1, n - 1]], {"highway": "footway"}))  # dropped by the loader
    return nodes, ways


def _write_osm_xml(path: Path, nodes, ways) -> None:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="tests/tiny_city.py">']
    lines += [f'  <node id="{i}" lat="{lat:.7f}" lon="{lon:.7f}"/>' for i, lon, lat, _ in nodes]
    for wid, refs, tags in ways:
        lines.append(f'  <way id="{wid}">')
        lines += [f'    <nd ref="{r}"/>' for r in refs]
        lines += [f'    <tag k="{k}" v="{v}"/>' for k, v in sorted(tags.items())]
        lines.append("  </way>")
    lines.append("</osm>")
    path.write_text("\n".join(lines) + "\n")


def _polygon(w: float, s: float, e: float, n: float) -> dict[str, Any]:
    return {"type": "Polygon", "coordinates": [[[w, s], [e, s], [e, n], [w, n], [w, s]]]}


def _feature_collection(features: list[tuple[dict[str, Any], dict[str, Any]]]) -> str:
    return json.dumps({
        "type": "FeatureCollection",
        "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:OGC:1.3:CRS84"}},
        "features": [{"type": "Feature", "properties": p, "geometry": g} for p, g in features],
    })


def write_tiny_city(
    folder: Path,
    *,
    centre: tuple[float, float] = BALTIMORE,
    n: int = 9,
    tract_codes: tuple[str, ...] = TRACTS_2010,
    population_codes: tuple[str, ...] = TRACTS_2010,
    roads: str = "osm",
    roadless_strip: bool = False,
) -> dict[str, Any]:
    """Write the city's files into ``folder`` and return a scenario dict (no ``crs``).

    ``n`` x ``n`` street nodes about 110 m apart; the flood covers the southern 40 %;
    ``tract_codes`` name the tracts on the layer, ``population_codes`` the CSV's rows (in
    that order: a vintage mismatch is two different tuples); ``roads`` is ``"osm"``
    (OSM XML) or ``"pbf"``.  ``roadless_strip``: a fifth tract (``000500``, 300 people) along
    the flooded south edge, south of every street: its evacuees cannot be placed on a road.
    """
    folder.mkdir(parents=True, exist_ok=True)
    lon_c, lat_c = centre
    step = (0.0013, 0.001)  # ~110 m east and north at 39 N
    lon0 = lon_c - step[0] * (n - 1) / 2
    lat0 = lat_c - step[1] * (n - 1) / 2
    lon1, lat1 = lon0 + step[0] * (n - 1), lat0 + step[1] * (n - 1)
    nodes, ways = _grid(lon0, lat0, n, step)
    if roads == "pbf":
        write_pbf(folder / "roads.osm.pbf", nodes, ways)
        roads_file = "roads.osm.pbf"
    else:
        _write_osm_xml(folder / "roads.osm", nodes, ways)
        roads_file = "roads.osm"
    pad = 0.002
    west, south, east, north = lon0 - pad, lat0 - pad, lon1 + pad, lat1 + pad
    flood_north = south + 0.4 * (north - south)
    (folder / "flood.geojson").write_text(_feature_collection([({"id": 1}, _polygon(west, south, east, flood_north))]))
    mid_lon, mid_lat = (west + east) / 2, (south + north) / 2
    low = lat0 - 0.0004 if roadless_strip else south  # the strip ends 40 m short of the first street
    boxes = [(west, low, mid_lon, mid_lat), (mid_lon, low, east, mid_lat),
             (west, mid_lat, mid_lon, north), (mid_lon, mid_lat, east, north)]
    codes, pops = list(tract_codes), list(POPULATION)
    pop_codes = list(population_codes)
    if roadless_strip:
        boxes.append((west, south, east, low))
        codes.append("000500")
        pop_codes.append("000500")
        pops.append(300)
    (folder / "tracts.geojson").write_text(_feature_collection(
        [({"GEOID": GEOID_PREFIX + code}, _polygon(*b)) for code, b in zip(codes, boxes)]))
    rows = [f"{GEOID_PREFIX}{code},{pop}" for code, pop in zip(pop_codes, pops)]
    (folder / "population.csv").write_text("GEOID,P001001\n" + "\n".join(rows) + "\n")
    return {
        "name": "tiny",
        "region": {"bbox": [west, south, east, north]},
        "hazard": {"method": "layer", "flood_layer": "flood.geojson"},
        "people": {"tracts": "tracts.geojson", "population": "population.csv"},
        "roads": {"path": roads_file, "min_distance_from_flood_m": 150.0},
        "time": {"steps": 12},
        "areas": {"n_areas": 8},
        "zones": {"n_zones": 6, "n_recharge": 2, "zone_link_max_m": 700.0},
        "fleet": {"drones": 2, "battery_steps": 6, "window_steps": 3},
        "planning": {"strategies": ["baseline"], "time_limit_s": 60},
    }
