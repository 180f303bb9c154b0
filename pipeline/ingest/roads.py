"""Stage 3: the road network as directed links for the queue model, and safe destinations.

``load_roads`` reads an OSM road network from

* OSM XML (``.osm``, ``.osm.bz2``, ``.xml``) through ``osmnx.graph_from_xml`` (local, no
  network access), or a GraphML file written by ``osmnx.save_graphml``;
* a line layer (shapefile, zipped shapefile, GeoPackage, GeoJSON) of OSM lines without
  node ids, such as an ``ogr2ogr`` OSM export with an ``other_tags`` hstore column, or an
  OSM PBF extract read directly by GDAL's OSM driver (its ``lines`` layer unless ``layer``
  names another);

and returns the contract's ``roads`` table (without ``area_id``) plus a nodes table, in a
projected CRS (metres). Both paths share the same steps after reading:

1. keep drivable ways by their OSM ``highway`` class (:data:`DEFAULT_DRIVABLE`, documented
   in :mod:`pipeline.ingest.road_defaults`) and drop ``area=yes``, ``access=no|private``,
   ``motor_vehicle=no``, ``motorcar=no``, ``service=parking_aisle|driveway|...``;
2. build directed links between junctions (see *Topology* below); a two-way way gives
   one link each way, a one-way way (``oneway=yes|true|1``, ``junction=roundabout``) one
   link, ``oneway=-1|reverse`` one link against the digitised direction (osmnx's rules);
3. contract links shorter than ``min_length_m`` (their end nodes merge into the node with
   the smallest id) so that every link can hold a queue: the queue model stores about
   one vehicle per 7.5 m of lane;
4. clip to the region: keep the nodes inside the polygon and the links between them;
5. keep the largest strongly connected component (``scipy.sparse.csgraph``), so every
   origin can reach every destination;
6. attributes: ``freespeed_mps`` from ``maxspeed`` (``"25 mph"``, ``"50"`` = km/h,
   ``"50 km/h"``, ``"10 knots"``; a list ``"25;35"`` gives its mean; ``"none"``,
   ``"signals"`` and other text are unknown), else the mean tagged speed of the class in
   the same data (as osmnx's ``add_edge_speeds``), else the class default of
   :data:`pipeline.ingest.road_defaults.FREESPEED_MPS`; ``lanes`` per direction from
   ``lanes:forward`` / ``lanes:backward``, else ``lanes`` (all of it on a one-way road,
   half of it, at least 1, on a two-way road, as MATSim's OSM reader does), else the class
   default; ``capacity_veh_per_h`` = lanes x the class's capacity per lane.

Topology
--------
* OSM XML / GraphML: the unsimplified osmnx graph (each OSM segment an edge) is filtered,
  then simplified with ``osmnx.simplify_graph`` so one link runs between two junctions (or
  dead ends); nodes where the class, oneway, parsed speed or lanes change are kept.
  Node ids are OSM node ids.
* Line layers: vertices closer than ``snap_tolerance_m`` (in the projected CRS) are
  merged into one node (KD-tree pairs + connected components), a vertex shared by two
  lines or the end of a line is a junction, and each line is cut at its junctions: one
  link per chain of consecutive vertices of one line between two junctions. Node ids are
  0..N-1 in order of (x, y).

In both cases the geometry of a link runs from node ``u`` to node ``v`` (its end points are
the nodes' coordinates) and ``length_m`` is the length of that geometry in the projected
CRS.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd
import pyproj
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from pipeline.errors import ConfigError, InputError
from pipeline.ingest import road_defaults as rd
from pipeline.ingest._vector import projected_crs, read_vector, to_projected
from pipeline.ingest._xml import check_xml

DEFAULT_DRIVABLE: tuple[str, ...] = rd.DRIVABLE_HIGHWAY

OSM_XML_SUFFIXES: tuple[str, ...] = (".osm", ".osm.bz2", ".xml", ".osm.xml")
GRAPHML_SUFFIXES: tuple[str, ...] = (".graphml",)
#: OSM PBF, read by GDAL's OSM driver as line layers; without ``layer`` its ways, :data:`OSM_WAYS_LAYER`
PBF_SUFFIXES: tuple[str, ...] = (".pbf",)
OSM_WAYS_LAYER = "lines"
#: more lanes than any road has (the widest motorways carry 13-16 in both directions)
MAX_LANES = 20

#: OSM tags read for every way (beyond ``highway``).
WAY_TAGS: tuple[str, ...] = (
    "oneway",
    "junction",
    "lanes",
    "lanes:forward",
    "lanes:backward",
    "maxspeed",
    "access",
    "area",
    "service",
    "motor_vehicle",
    "motorcar",
)

#: ``oneway`` values meaning one-way, and those meaning one-way against the digitised
#: direction (osmnx ``_add_paths``; https://wiki.openstreetmap.org/wiki/Key:oneway).
ONEWAY_VALUES: frozenset[str] = frozenset({"yes", "true", "1", "-1", "reverse", "T", "F"})
REVERSED_VALUES: frozenset[str] = frozenset({"-1", "reverse", "T"})

LINK_COLUMNS: tuple[str, ...] = (
    "link_id",
    "u",
    "v",
    "geometry",
    "length_m",
    "freespeed_mps",
    "lanes",
    "capacity_veh_per_h",
    "highway",
    "source_id",
)

#: Columns of a line layer that hold the OSM way id (ogr2ogr's OSM driver, osmnx).
WAY_ID_COLUMNS: tuple[str, ...] = ("osm_id", "osmid")


@dataclass(frozen=True)
class RoadNetwork:
    """A directed road network in a projected CRS.

    Attributes
    ----------
    links:
        One row per directed link, sorted by ``link_id`` (0..L-1): ``link_id`` (int64),
        ``u``, ``v`` (int64 node ids), ``geometry`` (LineString from u to v),
        ``length_m``, ``freespeed_mps``, ``lanes`` (per direction),
        ``capacity_veh_per_h`` (float64), ``highway`` (string, the OSM class) and
        ``source_id`` (string: the OSM way and the direction of travel along its digitised
        node order, ``"<way id>:forward"`` or ``"<way id>:backward"``, several joined by
        ``";"`` when one link runs along several ways; see :func:`source_keys`).
    nodes:
        One row per node used by a link, sorted by ``node_id``: ``node_id`` (int64),
        ``x_m``, ``y_m`` (float64), ``geometry`` (Point).
    report:
        Figures of the build: ways read, kept by class, dropped, links before/after the
        strongly connected component, speeds from tags, ...
    """

    links: gpd.GeoDataFrame
    nodes: gpd.GeoDataFrame
    report: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# Tag parsing (pure, vectorised)
# ---------------------------------------------------------------------------------------

_NUMBER_UNIT = re.compile(
    r"^\s*(?P<num>\d+(?:\.\d+)?)\s*(?P<unit>mph|km/h|kmh|kph|knots|knot)?\s*$",
    flags=re.IGNORECASE,
)
_UNIT_TO_MPS = {
    "": rd.KMH_TO_MPS,
    "km/h": rd.KMH_TO_MPS,
    "kmh": rd.KMH_TO_MPS,
    "kph": rd.KMH_TO_MPS,
    "mph": rd.MPH_TO_MPS,
    "knots": rd.KNOT_TO_MPS,
    "knot": rd.KNOT_TO_MPS,
}


def _as_text(value: Any) -> Any:
    """One tag value as text: a list (osmnx merges differing values into lists, GraphML
    stores them as ``"['a', 'b']"``) becomes ``"a;b"``; missing stays ``None``."""
    if isinstance(value, str):
        s = value.strip()
        if s.startswith("[") and s.endswith("]"):
            try:
                value = ast.literal_eval(s)
            except (ValueError, SyntaxError):
                return s
        else:
            return s
    if isinstance(value, (list, tuple, set)):
        items = [str(v) for v in value if v is not None]
        return ";".join(sorted(items)) if items else None
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return None
    if value is pd.NA:
        return None
    return str(value)


def _text_series(values: Any) -> pd.Series:
    """Values as an object Series of stripped text or ``None``."""
    s = pd.Series(values, dtype=object) if not isinstance(values, pd.Series) else values
    return s.astype(object).map(_as_text)


def _first_text(values: Any) -> pd.Series:
    """The first ``;``-separated item of each value (lower case), or ``None``."""
    s = _text_series(values)
    return s.map(lambda t: t.split(";")[0].strip().lower() if isinstance(t, str) else None)


def source_keys(way_ids: Any, backward: Any) -> pd.Series:
    """The ``source_id`` of each link piece: ``"<way>:forward"`` along the way's digitised
    node order, ``"<way>:backward"`` against it (a ``;``-list of ways gives one key each)."""
    suffix = np.where(np.asarray(backward, dtype=bool), ":backward", ":forward")
    ways = _text_series(way_ids)
    return pd.Series([None if w is None else ";".join(f"{x}{sfx}" for x in w.split(";"))
                      for w, sfx in zip(ways, suffix)], dtype=object)


def _join_keys(value: Any) -> str | None:
    """One link's keys (osmnx lists those of the edges it merged): unique, sorted, ``;``-joined."""
    text = _as_text(value)
    return None if text is None else ";".join(sorted(set(text.split(";"))))


def parse_maxspeed_mps(values: Any) -> np.ndarray:
    """Parse OSM ``maxspeed`` values into m/s.

    Reference: https://wiki.openstreetmap.org/wiki/Key:maxspeed (a bare number is km/h).

    Parameters
    ----------
    values:
        Tag values: ``"25 mph"``, ``"50"`` (km/h), ``"50 km/h"``, ``"10 knots"``, a list
        ``"25;35"`` (or a Python list), or anything else.

    Returns
    -------
    numpy.ndarray
        float64 speeds in m/s; a list gives the mean of its parsable items; ``NaN`` where
        nothing parses (``"none"``, ``"signals"``, ``"US:urban"``, missing) or the speed
        is not positive.
    """
    s = _text_series(values).reset_index(drop=True)
    items = s.str.split(r"[;|]", regex=True).explode()
    items = items.dropna()
    if items.empty:
        return np.full(len(s), np.nan)
    parts = items.astype(str).str.extract(_NUMBER_UNIT)
    number = pd.to_numeric(parts["num"], errors="coerce").to_numpy(dtype=float)
    unit = parts["unit"].fillna("").astype(str).str.lower().map(_UNIT_TO_MPS)
    mps = pd.Series(number * unit.to_numpy(dtype=float), index=items.index)
    mps = mps.where(mps > 0)
    out = mps.groupby(level=0).mean()
    return out.reindex(range(len(s))).to_numpy(dtype=float)


def parse_lanes(values: Any) -> np.ndarray:
    """Parse OSM ``lanes`` values (``"2"``, ``"2;3"`` -> mean) into float64, ``NaN`` where
    missing, unparsable, below 1 or above :data:`MAX_LANES` (``inf``: the class default then
    applies, as for an untagged way). Reference: https://wiki.openstreetmap.org/wiki/Key:lanes
    """
    s = _text_series(values).reset_index(drop=True)
    items = s.str.split(r"[;|]", regex=True).explode().dropna()
    if items.empty:
        return np.full(len(s), np.nan)
    number = pd.to_numeric(items.astype(str).str.strip(), errors="coerce")
    number = number.where((number >= 1) & (number <= MAX_LANES))  # inf, 1e9: no road has them
    out = number.groupby(level=0).mean()
    return out.reindex(range(len(s))).to_numpy(dtype=float)


def lanes_per_direction(
    lanes_total: np.ndarray,
    lanes_forward: np.ndarray,
    lanes_backward: np.ndarray,
    *,
    oneway: np.ndarray,
    backward: np.ndarray,
) -> np.ndarray:
    """Lanes of one directed link from the way's lane tags.

    On a one-way way ``lanes`` counts the lanes of the one direction. On a two-way way it
    counts both directions (https://wiki.openstreetmap.org/wiki/Key:lanes): the link
    takes ``lanes:forward`` (``lanes:backward`` if it runs against the digitised
    direction) when tagged, else half of ``lanes``, at least 1 (as MATSim's
    ``OsmNetworkReader``).

    Parameters
    ----------
    lanes_total, lanes_forward, lanes_backward:
        Parsed tags (float64, NaN where missing), one per link.
    oneway:
        True where the way is one-way.
    backward:
        True where the link runs against the way's digitised direction on a two-way way.

    Returns
    -------
    numpy.ndarray
        float64 lanes, NaN where no tag says (the caller applies the class default).
    """
    lanes_total = np.asarray(lanes_total, dtype=float)
    oneway = np.asarray(oneway, dtype=bool)
    backward = np.asarray(backward, dtype=bool)
    directional = np.where(backward, lanes_backward, lanes_forward).astype(float)
    halved = np.maximum(lanes_total / 2.0, 1.0)
    two_way = np.where(np.isnan(directional), halved, directional)
    return np.where(oneway, lanes_total, two_way)


def parse_hstore(text: pd.Series, keys: Iterable[str]) -> pd.DataFrame:
    """Extract ``keys`` from hstore-like text (``"oneway"=>"yes","lanes"=>"2"``), as
    written in the ``other_tags`` column by GDAL's OSM driver.

    Returns a DataFrame (same index) with one object column per key, ``None`` where the
    key is absent.
    """
    s = text.astype(object).where(text.notna(), "").astype(str)
    out = {}
    for key in keys:
        pattern = r'(?:^|,)"' + re.escape(key) + r'"=>"((?:[^"\\]|\\.)*)"'
        out[key] = s.str.extract(pattern, expand=False).astype(object)
    df = pd.DataFrame(out, index=text.index)
    return df.where(df.notna(), None)


def oneway_flags(oneway: Any, junction: Any) -> tuple[np.ndarray, np.ndarray]:
    """Whether each way is one-way and whether it runs against its digitisation.

    osmnx's rules (``graph._is_path_one_way``): ``oneway`` in :data:`ONEWAY_VALUES`, or
    ``junction=roundabout``; reversed where ``oneway`` in :data:`REVERSED_VALUES`.

    Returns ``(is_oneway, is_reversed)`` boolean arrays.
    """
    ow = _text_series(oneway).map(lambda t: t.strip() if isinstance(t, str) else None)
    jn = _first_text(junction)
    is_rev = ow.isin(REVERSED_VALUES).to_numpy()
    is_one = (ow.isin(ONEWAY_VALUES) | (jn == "roundabout")).to_numpy()
    return is_one, is_one & is_rev


def drivable_mask(tags: pd.DataFrame, drivable: Sequence[str]) -> np.ndarray:
    """Which ways cars may use: ``highway`` in ``drivable`` and not closed by tags.

    Dropped whatever the class: ``area=yes``, ``access=no|private`` unless
    ``motor_vehicle``/``motorcar`` re-opens it, ``motor_vehicle=no``, ``motorcar=no``,
    ``service`` in :data:`pipeline.ingest.road_defaults.EXCLUDED_SERVICE`.

    Parameters
    ----------
    tags:
        DataFrame with a ``highway`` column and any of :data:`WAY_TAGS` as columns.
    drivable:
        The classes to keep.
    """
    n = len(tags)

    def col(name: str) -> pd.Series:
        if name in tags.columns:
            return _first_text(tags[name]).reset_index(drop=True)
        return pd.Series([None] * n, dtype=object)

    highway = col("highway")
    keep = highway.isin({h.lower() for h in drivable})
    motor = col("motor_vehicle").where(col("motor_vehicle").notna(), col("motorcar"))
    reopened = motor.isin(rd.ALLOWED_ACCESS)
    closed = col("access").isin(rd.CLOSED_ACCESS) & ~reopened
    closed |= col("area") == "yes"
    closed |= col("motor_vehicle") == "no"
    closed |= col("motorcar") == "no"
    closed |= col("service").isin(rd.EXCLUDED_SERVICE)
    return (keep & ~closed).to_numpy(dtype=bool)


# ---------------------------------------------------------------------------------------
# Readers
# ---------------------------------------------------------------------------------------


def _suffix_kind(path: Path) -> str:
    name = path.name.lower()
    if any(name.endswith(s) for s in OSM_XML_SUFFIXES):
        return "osm_xml"
    if any(name.endswith(s) for s in GRAPHML_SUFFIXES):
        return "graphml"
    return "line_layer"


def _highway_values_found(highway: pd.Series, limit: int = 40) -> str:
    vals = sorted({str(v) for v in _first_text(highway).dropna().unique()})
    more = f" ... ({len(vals)} in all)" if len(vals) > limit else ""
    return repr(vals[:limit]) + more


def _no_drivable(path: Path, highway: pd.Series, drivable: Sequence[str]) -> InputError:
    return InputError(
        f"no drivable ways: highway values found {_highway_values_found(highway)}; "
        f"drivable classes expected {sorted(drivable)}",
        path=path,
        field="highway",
    )


def _graph_edges_frame(graph: Any) -> pd.DataFrame:
    """The edges of a networkx MultiDiGraph as a DataFrame (u, v, key + attributes)."""
    rows = list(graph.edges(keys=True, data=True))
    frame = pd.DataFrame([d for *_, d in rows])
    frame.insert(0, "key", [r[2] for r in rows])
    frame.insert(0, "v", [r[1] for r in rows])
    frame.insert(0, "u", [r[0] for r in rows])
    return frame


def _read_osm_graph(path: Path, kind: str, drivable: Sequence[str], target: pyproj.CRS,
                    report: dict[str, Any]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """OSM XML / GraphML -> (directed links in the target CRS, nodes)."""
    import networkx as nx
    import osmnx as ox

    extra = [t for t in WAY_TAGS if t not in ox.settings.useful_tags_way]
    saved = list(ox.settings.useful_tags_way)
    # osmnx/networkx parse with Python's expat, which expands entities: refuse a DTD first
    check_xml(path, what="OSM XML" if kind == "osm_xml" else "GraphML")
    try:
        if kind == "osm_xml":
            ox.settings.useful_tags_way = saved + extra
            graph = ox.graph_from_xml(path, simplify=False, retain_all=True)
        else:
            graph = ox.load_graphml(path)
    except Exception as exc:  # noqa: BLE001 - any parser failure is an unreadable file
        bad = _bad_osm_coordinate(path) if kind == "osm_xml" else None
        if bad is not None:
            raise InputError(bad[1], path=path, field=bad[0]) from None
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"cannot read {kind} road network: {first}", path=path) from None
    finally:
        ox.settings.useful_tags_way = saved

    crs = graph.graph.get("crs")
    if not crs:
        raise InputError("graph has no CRS (graph attribute 'crs' missing)", path=path,
                         field="crs")
    _check_node_coordinates(graph, crs, path)
    edges = _graph_edges_frame(graph)
    if edges.empty or "highway" not in edges.columns:
        present = sorted(c for c in edges.columns if c not in ("u", "v", "key"))
        raise InputError(f"no edge has a 'highway' attribute; attributes present: {present}",
                         path=path, field="highway")
    way_id = edges["osmid"].map(_as_text) if "osmid" in edges.columns else edges.index
    has_highway = edges["highway"].map(_as_text).notna()
    report["ways_read"] = int(pd.Series(way_id).nunique())
    report["ways_with_highway"] = int(pd.Series(way_id[has_highway]).nunique())

    keep = drivable_mask(edges, drivable)
    klass = _first_text(edges["highway"])
    ways = pd.DataFrame({"way": way_id, "klass": klass, "keep": keep})
    ways = ways[has_highway.to_numpy()].drop_duplicates("way")
    _report_classes(report, ways["klass"], ways["keep"].to_numpy())
    if not keep.any():
        raise _no_drivable(path, edges["highway"], drivable)

    drop = edges.loc[~keep, ["u", "v", "key"]]
    graph.remove_edges_from(list(drop.itertuples(index=False, name=None)))
    graph.remove_nodes_from([n for n, d in graph.degree() if d == 0])
    edges = edges[keep].reset_index(drop=True)

    # Derived attributes on each (unsimplified) edge, so that simplification keeps the
    # nodes where they change.
    is_one = edges["oneway"].map(lambda x: str(x).lower() in ("true", "1")) \
        if "oneway" in edges.columns else pd.Series(False, index=edges.index)
    rev = edges["reversed"].map(lambda x: str(_as_text(x)).split(";")[0].lower() == "true") \
        if "reversed" in edges.columns else pd.Series(False, index=edges.index)

    def tag(name: str) -> pd.Series:
        return edges[name] if name in edges.columns else pd.Series([None] * len(edges))

    lanes_dir = lanes_per_direction(
        parse_lanes(tag("lanes")), parse_lanes(tag("lanes:forward")),
        parse_lanes(tag("lanes:backward")),
        oneway=is_one.to_numpy(bool), backward=(~is_one & rev).to_numpy(bool),
    )
    attrs = pd.DataFrame(
        {
            "hw_class": _first_text(edges["highway"]).to_numpy(object),
            "maxspeed_mps": parse_maxspeed_mps(tag("maxspeed")),
            "lanes_dir": lanes_dir,
            "oneway_flag": is_one.to_numpy(bool),
            # not in edge_attrs_differ: simplification merges it into a list, links unchanged
            "source_key": source_keys(tag("osmid"), rev.to_numpy(bool)).to_numpy(object),
        }
    )
    keys = list(zip(edges["u"], edges["v"], edges["key"]))
    for col in attrs.columns:
        nx.set_edge_attributes(graph, dict(zip(keys, attrs[col].tolist())), col)

    if not graph.graph.get("simplified"):
        graph = ox.simplify_graph(
            graph,
            edge_attrs_differ=["hw_class", "maxspeed_mps", "lanes_dir", "oneway_flag"],
            remove_rings=False,
        )
        report["simplified_with"] = "osmnx.simplify_graph"
    nodes_gdf, edges_gdf = ox.graph_to_gdfs(graph, nodes=True, edges=True,
                                            fill_edge_geometry=True)
    nodes_gdf = nodes_gdf.to_crs(target)
    edges_gdf = edges_gdf.to_crs(target).reset_index()
    nodes = pd.DataFrame(
        {
            "node_id": nodes_gdf.index.to_numpy(dtype=np.int64),
            "x_m": nodes_gdf.geometry.x.to_numpy(float),
            "y_m": nodes_gdf.geometry.y.to_numpy(float),
        }
    )
    links = pd.DataFrame(
        {
            "u": edges_gdf["u"].to_numpy(np.int64),
            "v": edges_gdf["v"].to_numpy(np.int64),
            "geometry": edges_gdf.geometry.to_numpy(),
            "highway": _first_text(edges_gdf["hw_class"]).to_numpy(object),
            "maxspeed_mps": edges_gdf["maxspeed_mps"].map(_mean_or_nan).to_numpy(float),
            "lanes_tag": edges_gdf["lanes_dir"].map(_mean_or_nan).to_numpy(float),
            "source_id": edges_gdf["source_key"].map(_join_keys).to_numpy(object),
        }
    )
    return links, nodes


def _check_node_coordinates(graph: Any, crs: Any, path: Path) -> None:
    """Every node has finite ``x``, ``y`` (in range when the graph is in degrees): one line naming the node."""
    geographic = pyproj.CRS.from_user_input(crs).is_geographic
    nodes = list(graph.nodes(data=True))
    ids = np.array([n for n, _ in nodes], dtype=object)
    for axis, limit, name in (("x", 180.0, "lon"), ("y", 90.0, "lat")):
        raw = pd.Series([d.get(axis) for _, d in nodes], dtype=object)
        value = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(value) | (geographic & (np.abs(value) > limit))
        if not bad.any():
            continue
        i = int(np.flatnonzero(bad)[0])
        shown = name if geographic else axis
        if raw.iloc[i] is None:
            raise InputError(f"node {ids[i]} has no '{axis}' coordinate ({int(bad.sum())} node(s) in all)",
                             path=path, field=axis)
        expect = f"a number in -{limit:g}..{limit:g}" if geographic else "a finite number"
        raise InputError(f"node {ids[i]}: {shown} = {raw.iloc[i]!r}; expected {expect} "
                         f"({int(bad.sum())} node(s) in all)", path=path, field=shown)


def _bad_osm_coordinate(path: Path) -> tuple[str, str] | None:
    """(field, message) of the first OSM node whose lat/lon is not a number in range, or None.

    Run only when osmnx failed, to say why ("Some edges missing nodes" for a node at lat NaN).
    """
    from lxml import etree

    from pipeline.ingest._xml import open_maybe_compressed

    try:
        with open_maybe_compressed(path) as f:
            for _, el in etree.iterparse(f, tag="node", resolve_entities=False, no_network=True):
                for name, limit in (("lat", 90.0), ("lon", 180.0)):
                    text = el.get(name)
                    try:
                        value = float(text) if text is not None else np.nan
                    except ValueError:
                        value = np.nan
                    if not (np.isfinite(value) and abs(value) <= limit):
                        return name, (f"node {el.get('id')}: {name} = {text!r}; expected a number in "
                                      f"-{limit:g}..{limit:g}")
                el.clear()
    except (OSError, etree.LxmlError, EOFError):
        return None
    return None


def _mean_or_nan(value: Any) -> float:
    if isinstance(value, (list, tuple)):
        vals = [float(v) for v in value if v is not None]
        return float(np.nanmean(vals)) if vals else np.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return np.nan


def _report_classes(report: dict[str, Any], klass: pd.Series, keep: np.ndarray) -> None:
    klass = klass.reset_index(drop=True).fillna("<none>")
    kept = klass[keep].value_counts()
    dropped = klass[~keep].value_counts()
    report["ways_kept"] = int(keep.sum())
    report["ways_kept_by_class"] = {str(k): int(v) for k, v in sorted(kept.items())}
    report["non_drivable_dropped"] = int((~keep).sum())
    report["non_drivable_by_class"] = {str(k): int(v) for k, v in sorted(dropped.items())}


def _line_layer_tags(gdf: gpd.GeoDataFrame) -> pd.DataFrame:
    """The :data:`WAY_TAGS` of each feature: a column of that name if present, else the
    key in the ``other_tags`` hstore text."""
    present = [t for t in WAY_TAGS if t in gdf.columns]
    missing = [t for t in WAY_TAGS if t not in gdf.columns]
    tags = pd.DataFrame(index=gdf.index)
    for t in present:
        tags[t] = gdf[t].astype(object)
    if missing:
        if "other_tags" in gdf.columns:
            parsed = parse_hstore(gdf["other_tags"], missing)
            for t in missing:
                tags[t] = parsed[t]
        else:
            for t in missing:
                tags[t] = None
    tags["highway"] = gdf["highway"].astype(object)
    return tags.reset_index(drop=True)


def _snap_vertices(coords: np.ndarray, tol_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol_m`` (KD-tree pairs, connected components).

    Returns ``(node_of_vertex, node_xy)``: node index of each vertex (0..N-1, in order of
    the lexicographically sorted unique coordinates) and each node's mean coordinate.
    """
    uniq, inverse = np.unique(coords, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    n = len(uniq)
    if tol_m > 0 and n > 1:
        pairs = cKDTree(uniq).query_pairs(r=tol_m, output_type="ndarray")
    else:
        pairs = np.empty((0, 2), dtype=np.int64)
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(adj, directed=False)
    counts = np.bincount(label)
    node_xy = np.column_stack(
        [np.bincount(label, weights=uniq[:, 0]) / counts,
         np.bincount(label, weights=uniq[:, 1]) / counts]
    )
    return label[inverse], node_xy


def line_topology(
    geometry: np.ndarray, *, snap_tolerance_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rebuild a road graph from lines that share vertices at junctions.

    Vertices within ``snap_tolerance_m`` become one node; a node used by two lines (or
    twice by one line), or ending a line, is a junction; each line is cut at its
    junctions into chains of consecutive vertices.

    Parameters
    ----------
    geometry:
        LineStrings in a projected CRS (metres).
    snap_tolerance_m:
        Vertices closer than this merge into one node.

    Returns
    -------
    (line_index, chain_geometry, u, v, node_xy)
        For each chain: the index of its line, its LineString (node coordinates), its
        first and last node; and the (N, 2) coordinates of the nodes.
    """
    coords, line = shapely.get_coordinates(geometry, return_index=True)
    node, node_xy = _snap_vertices(coords, snap_tolerance_m)
    # drop consecutive repeats of a node within a line (zero-length segments)
    same_line_prev = np.r_[False, line[1:] == line[:-1]]
    keep = ~(same_line_prev & np.r_[False, node[1:] == node[:-1]])
    node, line = node[keep], line[keep]
    first = np.r_[True, line[1:] != line[:-1]]
    last = np.r_[line[1:] != line[:-1], True]
    # junction: node on >= 2 lines, or used twice by one line, or a line end
    pairs = pd.DataFrame({"node": node, "line": line})
    lines_per_node = pairs.drop_duplicates().groupby("node").size()
    uses_per_node = pairs.groupby("node").size()
    junction_node = np.zeros(len(node_xy), dtype=bool)
    junction_node[lines_per_node.index[lines_per_node.to_numpy() >= 2]] = True
    junction_node[uses_per_node.index[uses_per_node.to_numpy()
                                      > lines_per_node.reindex(uses_per_node.index)
                                      .to_numpy()]] = True
    junction_node[node[first | last]] = True
    starts_segment = ~last  # vertex i starts segment (i, i+1) of the same line
    new_chain = starts_segment & (junction_node[node] | first)
    chain_of_start = np.cumsum(new_chain) - 1  # valid where starts_segment
    # vertices of each chain: its segments' start vertices, then its end vertex
    pos = np.arange(len(node))
    start_pos = pos[starts_segment]
    start_chain = chain_of_start[starts_segment]
    ends_chain = ~first & (junction_node[node] | last)
    end_pos = pos[ends_chain]
    end_chain = chain_of_start[end_pos - 1]
    all_pos = np.r_[start_pos, end_pos]
    all_chain = np.r_[start_chain, end_chain]
    order = np.lexsort((all_pos, all_chain))
    all_pos, all_chain = all_pos[order], all_chain[order]
    chain_geometry = shapely.linestrings(node_xy[node[all_pos]], indices=all_chain)
    n_chain = int(all_chain.max()) + 1 if len(all_chain) else 0
    chain_first = np.r_[True, all_chain[1:] != all_chain[:-1]]
    chain_last = np.r_[all_chain[1:] != all_chain[:-1], True]
    u = node[all_pos[chain_first]]
    v = node[all_pos[chain_last]]
    line_index = line[all_pos[chain_first]]
    assert len(u) == n_chain
    return line_index, chain_geometry, u.astype(np.int64), v.astype(np.int64), node_xy


def _line_layer_links(path: Path, target: pyproj.CRS, *, drivable: Sequence[str],
                      encoding: str | None, layer: str | int | None,
                      snap_tolerance_m: float, report: dict[str, Any]
                      ) -> tuple[pd.DataFrame, pd.DataFrame]:
    gdf = read_vector(path, layer=layer, encoding=encoding, what="road lines")
    if "highway" not in gdf.columns:
        present = [c for c in gdf.columns if c != "geometry"]
        raise InputError(f"column 'highway' missing; columns present: {present}",
                         path=path, field="highway")
    report["ways_read"] = int(len(gdf))
    report["ways_with_highway"] = int(gdf["highway"].notna().sum())
    id_col = next((c for c in WAY_ID_COLUMNS if c in gdf.columns), None)
    way_id = gdf[id_col].map(_as_text) if id_col else pd.Series([f"feature{i}" for i in range(len(gdf))])
    has_geometry = gdf.geometry.notna().to_numpy()
    gdf = gdf[has_geometry].reset_index(drop=True)
    tags = _line_layer_tags(gdf)
    tags["way_id"] = way_id[has_geometry].to_numpy(object)
    keep = drivable_mask(tags, drivable)
    has_hw = tags["highway"].notna().to_numpy()
    _report_classes(report, _first_text(tags["highway"][has_hw]), keep[has_hw])
    if not keep.any():
        raise _no_drivable(path, tags["highway"], drivable)
    gdf = gdf[keep].reset_index(drop=True)
    tags = tags[keep].reset_index(drop=True)
    geom = to_projected(gdf, target, path, "road lines").geometry
    geom_arr, part_of = shapely.get_parts(geom.to_numpy(), return_index=True)
    is_line = shapely.get_type_id(geom_arr) == 1
    geom_arr, part_of = geom_arr[is_line], part_of[is_line]
    tags = tags.iloc[part_of].reset_index(drop=True)

    line_index, chain_geom, u, v, node_xy = line_topology(
        geom_arr, snap_tolerance_m=snap_tolerance_m)
    report["chains_built"] = int(len(u))
    t = tags.iloc[line_index].reset_index(drop=True)
    is_one, is_rev = oneway_flags(t["oneway"], t["junction"])
    lanes_total = parse_lanes(t["lanes"])
    lanes_fwd = parse_lanes(t["lanes:forward"])
    lanes_bwd = parse_lanes(t["lanes:backward"])
    speed = parse_maxspeed_mps(t["maxspeed"])
    klass = _first_text(t["highway"]).to_numpy(object)

    fwd = ~is_rev  # a link along the digitised direction
    bwd = ~is_one | is_rev  # a link against it
    parts = []
    for mask, reverse in ((fwd, False), (bwd, True)):
        g = chain_geom[mask]
        parts.append(
            pd.DataFrame(
                {
                    "u": (v if reverse else u)[mask],
                    "v": (u if reverse else v)[mask],
                    "geometry": shapely.reverse(g) if reverse else g,
                    "highway": klass[mask],
                    "maxspeed_mps": speed[mask],
                    "lanes_tag": lanes_per_direction(
                        lanes_total[mask], lanes_fwd[mask], lanes_bwd[mask],
                        oneway=is_one[mask],
                        backward=np.full(int(mask.sum()), reverse) & ~is_one[mask],
                    ),
                    "source_id": source_keys(t["way_id"][mask], np.full(int(mask.sum()), reverse)).to_numpy(object),
                }
            )
        )
    links = pd.concat(parts, ignore_index=True)
    nodes = pd.DataFrame({"node_id": np.arange(len(node_xy), dtype=np.int64),
                          "x_m": node_xy[:, 0], "y_m": node_xy[:, 1]})
    return links, nodes


# ---------------------------------------------------------------------------------------
# Common steps
# ---------------------------------------------------------------------------------------


def _snap_endpoints(geometry: np.ndarray, start_xy: np.ndarray, end_xy: np.ndarray
                    ) -> np.ndarray:
    """Replace the first and last coordinate of each LineString."""
    coords, idx = shapely.get_coordinates(geometry, return_index=True)
    first = np.r_[True, idx[1:] != idx[:-1]]
    last = np.r_[idx[1:] != idx[:-1], True]
    coords[first] = start_xy
    coords[last] = end_xy
    return shapely.linestrings(coords, indices=idx)


def contract_short_links(
    u_index: np.ndarray, v_index: np.ndarray, length_m: np.ndarray, *, min_length_m: float
) -> np.ndarray:
    """Representative node of each node after merging the ends of links shorter than
    ``min_length_m`` (clusters of nodes joined by short links merge into the cluster's
    smallest index).

    Parameters are dense node indices (0..N-1, N = max + 1) and lengths; returns the
    (N,) array mapping each node index to its representative.
    """
    n = int(max(u_index.max(initial=-1), v_index.max(initial=-1))) + 1
    short = length_m < min_length_m
    adj = coo_matrix((np.ones(int(short.sum())), (u_index[short], v_index[short])),
                     shape=(n, n))
    _, label = connected_components(adj, directed=False)
    rep_of_label = np.full(label.max() + 1 if n else 0, n, dtype=np.int64)
    np.minimum.at(rep_of_label, label, np.arange(n))
    return rep_of_label[label]


def largest_strong_component(u_index: np.ndarray, v_index: np.ndarray, n_nodes: int
                             ) -> tuple[np.ndarray, int]:
    """Nodes of the largest strongly connected component (most nodes; ties -> lowest
    label) of the directed graph ``u_index -> v_index``.

    Returns ``(in_component, n_components)``: a boolean mask over the N nodes.
    """
    adj = coo_matrix((np.ones(len(u_index)), (u_index, v_index)), shape=(n_nodes, n_nodes))
    n_comp, label = connected_components(adj, directed=True, connection="strong")
    sizes = np.bincount(label, minlength=n_comp)
    return label == int(np.argmax(sizes)), int(n_comp)


def _region_polygon(region: Any, target: pyproj.CRS) -> Any:
    if region is None:
        return None
    if isinstance(region, (gpd.GeoDataFrame, gpd.GeoSeries)):
        if region.crs is None:
            raise InputError("region has no CRS", field="region")
        return shapely.union_all(region.to_crs(target).geometry.to_numpy())
    if isinstance(region, shapely.Geometry):
        return region
    raise InputError(f"region must be a GeoDataFrame, GeoSeries or shapely geometry, got "
                     f"{type(region).__name__}", field="region")


def _fill_by_class(values: np.ndarray, klass: np.ndarray, table: Mapping[str, float],
                   *, class_mean: bool) -> tuple[np.ndarray, dict[str, float]]:
    """Fill NaN values: with the class's mean known value (if ``class_mean``), else the
    class default of ``table``. Returns the filled values and the fill used per class."""
    s = pd.Series(values)
    k = pd.Series(klass, dtype=object)
    means = s.groupby(k).mean() if class_mean else pd.Series(dtype=float)
    used: dict[str, float] = {}
    for c in sorted(k[s.isna()].unique()):
        m = means.get(c, np.nan)
        used[str(c)] = float(m) if np.isfinite(m) else rd.class_default(table, c)
    fill = k.map(used).astype(float)
    return s.fillna(fill).to_numpy(float), used


def _finish(links: pd.DataFrame, nodes: pd.DataFrame, *, path: Path, target: pyproj.CRS,
            region: Any, min_length_m: float, report: dict[str, Any]) -> RoadNetwork:
    nodes = nodes.sort_values("node_id").reset_index(drop=True)
    node_ids = nodes["node_id"].to_numpy(np.int64)
    xy = nodes[["x_m", "y_m"]].to_numpy(float)
    ui = np.searchsorted(node_ids, links["u"].to_numpy(np.int64))
    vi = np.searchsorted(node_ids, links["v"].to_numpy(np.int64))
    geom = links["geometry"].to_numpy()
    report["links_built"] = int(len(links))

    loops = ui == vi
    report["self_loops_dropped"] = int(loops.sum())
    merged_nodes = 0
    for _ in range(10):
        keep = ui != vi
        links, ui, vi, geom = links[keep], ui[keep], vi[keep], geom[keep]
        geom = _snap_endpoints(geom, xy[ui], xy[vi])
        length = shapely.length(geom)
        if not (length < min_length_m).any():
            break
        rep = contract_short_links(ui, vi, length, min_length_m=min_length_m)
        merged_nodes += int((rep[np.unique(np.r_[ui, vi])] != np.unique(np.r_[ui, vi])).sum())
        ui, vi = rep[ui], rep[vi]
    report["short_links_min_length_m"] = float(min_length_m)
    report["nodes_merged_short_links"] = merged_nodes
    report["links_after_short_merge"] = int(len(ui))
    report["links_shorter_than_min_left"] = int((length < min_length_m).sum())

    if region is not None:
        poly = _region_polygon(region, target)
        inside = shapely.contains_xy(poly, xy[:, 0], xy[:, 1])
        keep = inside[ui] & inside[vi]
        report["links_outside_region_dropped"] = int((~keep).sum())
        links, ui, vi, geom, length = links[keep], ui[keep], vi[keep], geom[keep], length[keep]
        if not keep.any():
            raise InputError("no road link lies inside the region", path=path,
                             field="region")

    used_nodes = np.unique(np.r_[ui, vi])
    report["links_before_scc"] = int(len(ui))
    report["nodes_before_scc"] = int(len(used_nodes))
    in_scc, n_comp = largest_strong_component(ui, vi, len(node_ids))
    keep = in_scc[ui] & in_scc[vi]
    links, ui, vi, geom, length = links[keep], ui[keep], vi[keep], geom[keep], length[keep]
    report["strong_components"] = int(n_comp - (len(node_ids) - len(used_nodes)))
    report["links_after_scc"] = int(len(ui))
    report["nodes_after_scc"] = int(in_scc.sum())
    report["links_dropped_scc"] = report["links_before_scc"] - report["links_after_scc"]
    report["nodes_dropped_scc"] = report["nodes_before_scc"] - report["nodes_after_scc"]
    report["scc_link_share"] = report["links_after_scc"] / max(report["links_before_scc"], 1)

    klass = links["highway"].to_numpy(object)
    tagged_speed = links["maxspeed_mps"].to_numpy(float)
    tagged_lanes = links["lanes_tag"].to_numpy(float)
    freespeed, speed_fill = _fill_by_class(tagged_speed, klass, rd.FREESPEED_MPS,
                                           class_mean=True)
    lanes, lanes_fill = _fill_by_class(tagged_lanes, klass, rd.LANES_PER_DIRECTION,
                                       class_mean=False)
    per_lane = np.array([rd.class_default(rd.CAPACITY_VEH_PER_H_PER_LANE, c) for c in klass],
                        dtype=float) if len(klass) else np.empty(0)
    report["speed_from_tag_share"] = float(np.isfinite(tagged_speed).mean())
    report["speed_fill_mps_by_class"] = speed_fill
    report["lanes_from_tag_share"] = float(np.isfinite(tagged_lanes).mean())

    out = pd.DataFrame(
        {
            "u": node_ids[ui],
            "v": node_ids[vi],
            "geometry": geom,
            "length_m": length.astype(float),
            "freespeed_mps": freespeed,
            "lanes": lanes,
            "capacity_veh_per_h": lanes * per_lane,
            "highway": pd.array(klass, dtype="string"),
            "source_id": pd.array(links["source_id"].to_numpy(object), dtype="string"),
        }
    )
    out = out.iloc[np.lexsort((out["length_m"].to_numpy(), out["v"].to_numpy(),
                               out["u"].to_numpy()))].reset_index(drop=True)
    out.insert(0, "link_id", np.arange(len(out), dtype=np.int64))
    links_gdf = gpd.GeoDataFrame(out, geometry="geometry", crs=target)
    links_gdf = links_gdf[list(LINK_COLUMNS)]

    n_keep = np.flatnonzero(in_scc)
    nodes_gdf = gpd.GeoDataFrame(
        {"node_id": node_ids[n_keep], "x_m": xy[n_keep, 0], "y_m": xy[n_keep, 1]},
        geometry=gpd.points_from_xy(xy[n_keep, 0], xy[n_keep, 1]),
        crs=target,
    )
    report["links_by_class"] = {str(k): int(v) for k, v in
                                sorted(links_gdf["highway"].value_counts().items())}
    report["total_length_km"] = float(links_gdf["length_m"].sum() / 1000.0)
    return RoadNetwork(links=links_gdf, nodes=nodes_gdf, report=report)


def load_roads(
    path: str | Path,
    *,
    crs: Any,
    region: Any = None,
    drivable: Sequence[str] = DEFAULT_DRIVABLE,
    snap_tolerance_m: float = 1.0,
    encoding: str | None = None,
    layer: str | int | None = None,
    min_length_m: float = 5.0,
) -> RoadNetwork:
    """Read a road network into directed links between junctions (see the module doc).

    Parameters
    ----------
    path:
        OSM XML (``.osm``, ``.osm.bz2``, ``.xml``), GraphML (``.graphml``), or a line
        layer readable by GDAL (``.zip`` shapefile, ``.shp``, ``.gpkg``, ...).
    crs:
        The scenario's projected CRS (e.g. ``"EPSG:32610"``); outputs are in it, metres.
    region:
        Optional polygon (GeoDataFrame/GeoSeries with a CRS, or a shapely geometry in
        ``crs``): only nodes inside it, and links between them, are kept (before the
        strongly connected component).
    drivable:
        OSM ``highway`` classes to keep.
    snap_tolerance_m:
        Line layers: vertices closer than this become one node.
    encoding:
        Line layers: the attribute encoding (GDAL name, e.g. ``"latin1"``).
    layer:
        Line layers: the layer name or index in a multi-layer source.
    min_length_m:
        Links shorter than this are contracted (their end nodes merge).

    Returns
    -------
    RoadNetwork
        ``links`` and ``nodes`` in ``crs`` and the build ``report``.

    Raises
    ------
    InputError
        Missing or unreadable file, no CRS, ``crs`` not projected, no ``highway`` column,
        no drivable way, or no link inside the region.
    ConfigError
        A negative tolerance or minimum length.
    """
    path = Path(path)
    target = projected_crs(crs)
    if not path.exists():
        raise InputError("file not found", path=path)
    if not path.is_file():
        raise InputError("not a file", path=path)
    if snap_tolerance_m < 0 or min_length_m < 0:
        raise ConfigError("snap_tolerance_m and min_length_m must be >= 0",
                          field="snap_tolerance_m")
    kind = _suffix_kind(path)
    report: dict[str, Any] = {"source": str(path), "source_format": kind,
                              "crs": target.to_string()}
    if kind in ("osm_xml", "graphml"):
        links, nodes = _read_osm_graph(path, kind, drivable, target, report)
    else:
        if layer is None and path.name.lower().endswith(PBF_SUFFIXES):
            layer = OSM_WAYS_LAYER  # GDAL's OSM driver lists 'points' first; the ways are 'lines'
            report["layer"] = layer
        links, nodes = _line_layer_links(path, target, drivable=drivable,
                                         encoding=encoding, layer=layer,
                                         snap_tolerance_m=snap_tolerance_m, report=report)
    return _finish(links, nodes, path=path, target=target, region=region,
                   min_length_m=min_length_m, report=report)


# ---------------------------------------------------------------------------------------
# Safe destinations and arrays for the traffic model
# ---------------------------------------------------------------------------------------


def _node_xy(nodes: pd.DataFrame) -> np.ndarray:
    missing = [c for c in ("node_id", "x_m", "y_m") if c not in nodes.columns]
    if missing:
        raise InputError(f"nodes table lacks columns {missing}; columns present: "
                         f"{list(nodes.columns)}", field="nodes")
    return nodes[["x_m", "y_m"]].to_numpy(float)


def _as_geometry(obj: Any, crs: Any, name: str) -> Any:
    if obj is None:
        return None
    if isinstance(obj, (gpd.GeoDataFrame, gpd.GeoSeries)):
        if crs is not None and obj.crs is not None and obj.crs != crs:
            obj = obj.to_crs(crs)
        geoms = obj.geometry.to_numpy()
        return shapely.union_all(geoms[~shapely.is_missing(geoms)])
    if isinstance(obj, shapely.Geometry):
        return obj
    raise InputError(f"expected a GeoDataFrame, GeoSeries or shapely geometry, got "
                     f"{type(obj).__name__}", field=name)


def _farthest_point_sample(xy: np.ndarray, start: int, k: int) -> np.ndarray:
    """Indices of ``k`` points spread out: greedy farthest-point sampling from ``start``."""
    chosen = [start]
    dist = np.hypot(*(xy - xy[start]).T)
    for _ in range(k - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.hypot(*(xy - xy[nxt]).T))
    return np.asarray(chosen)


def safe_destinations(
    nodes: pd.DataFrame,
    *,
    flood: Any,
    node_elevation_m: np.ndarray | None = None,
    flood_elevation_m: float | None = None,
    margin_m: float = 2.0,
    min_distance_from_flood_m: float = 200.0,
    points: gpd.GeoDataFrame | None = None,
    max_destinations: int | None = None,
) -> np.ndarray:
    """Road nodes evacuees drive to: the paper's "higher ground" outside the flood.

    Default rule: a node qualifies if it lies at least ``min_distance_from_flood_m`` from
    the flood and, when elevations are given, its ground is at least ``margin_m`` above
    the flood elevation (``node_elevation_m >= flood_elevation_m + margin_m``). With
    ``points`` (e.g. shelters) the destinations are instead the nearest road node to each
    point, leaving out nodes inside the flood.

    Parameters
    ----------
    nodes:
        The road nodes (``node_id``, ``x_m``, ``y_m``), e.g. ``RoadNetwork.nodes``.
    flood:
        Flood polygons (GeoDataFrame/GeoSeries, converted to the nodes' CRS, or a shapely
        geometry in it).
    node_elevation_m:
        Ground elevation of each node (m), aligned with ``nodes``; NaN never qualifies.
    flood_elevation_m:
        The flood (water surface) elevation (m), required with ``node_elevation_m``.
    margin_m:
        Required height above the flood elevation (m).
    min_distance_from_flood_m:
        Required distance from the flood (m).
    points:
        Optional destination points.
    max_destinations:
        Keep at most this many, spread out by farthest-point sampling starting from the
        node farthest from the flood.

    Returns
    -------
    numpy.ndarray
        Sorted unique int64 node ids.

    Raises
    ------
    InputError
        Inconsistent inputs, or no node qualifies.
    """
    xy = _node_xy(nodes)
    node_ids = nodes["node_id"].to_numpy(np.int64)
    crs = getattr(nodes, "crs", None)
    flood_geom = _as_geometry(flood, crs, "flood")
    if flood_geom is None or flood_geom.is_empty:
        dist = np.full(len(xy), np.inf)
    else:
        dist = shapely.distance(flood_geom, shapely.points(xy))

    if points is not None:
        if len(points) == 0:
            raise InputError("no destination points given", field="points")
        if crs is not None and points.crs is not None and points.crs != crs:
            points = points.to_crs(crs)
        pxy = shapely.get_coordinates(points.geometry.centroid.to_numpy())
        _, nearest = cKDTree(xy).query(pxy)
        ok = np.unique(nearest)
        ok = ok[dist[ok] > 0]
        if len(ok) == 0:
            raise InputError(f"the nearest road node of each of the {len(pxy)} points lies "
                             "inside the flood", field="points")
        return np.sort(node_ids[ok])

    qualifies = dist >= min_distance_from_flood_m
    if (node_elevation_m is None) != (flood_elevation_m is None):
        raise InputError("node_elevation_m and flood_elevation_m go together: give both "
                         "or neither", field="node_elevation_m")
    if node_elevation_m is not None:
        assert flood_elevation_m is not None  # they go together, checked above
        elev = np.asarray(node_elevation_m, dtype=float)
        if elev.shape != (len(xy),):
            raise InputError(f"node_elevation_m has shape {elev.shape}, expected "
                             f"({len(xy)},) (one per node)", field="node_elevation_m")
        with np.errstate(invalid="ignore"):
            qualifies &= elev >= float(flood_elevation_m) + margin_m
    idx = np.flatnonzero(qualifies)
    if len(idx) == 0:
        highest = (f", highest node {np.nanmax(node_elevation_m):.1f} m vs required "
                   f"{float(flood_elevation_m) + margin_m:.1f} m"
                   if node_elevation_m is not None and flood_elevation_m is not None and len(xy) else "")
        raise InputError(
            f"no safe destination: of {len(xy)} road nodes none is >= "
            f"{min_distance_from_flood_m} m from the flood (farthest "
            f"{np.max(dist, initial=0):.0f} m){highest} and high enough",
            field="safe_destinations",
        )
    if max_destinations is not None and len(idx) > max_destinations:
        if max_destinations < 1:
            raise InputError("max_destinations must be >= 1", field="max_destinations")
        order = np.lexsort((node_ids[idx], -dist[idx]))
        idx = idx[order]
        idx = idx[_farthest_point_sample(xy[idx], 0, max_destinations)]
    return np.sort(node_ids[idx])


def link_arrays(links: pd.DataFrame, node_ids: np.ndarray | None = None
                ) -> dict[str, np.ndarray]:
    """The links as dense numpy arrays for the traffic model.

    Parameters
    ----------
    links:
        The ``roads`` links (``u``, ``v``, ``length_m``, ``freespeed_mps``, ``lanes``,
        ``capacity_veh_per_h``), in ``link_id`` order.
    node_ids:
        Optional node ids defining the dense index (e.g. ``RoadNetwork.nodes.node_id``);
        by default the sorted unique ids in ``u`` and ``v``.

    Returns
    -------
    dict
        ``link_id``, ``u_index``, ``v_index`` (int64, indices into ``node_id``),
        ``node_id`` (int64, index -> id), ``length_m``, ``freespeed_mps``, ``lanes``,
        ``capacity_veh_per_h`` (float64).
    """
    need = ["u", "v", "length_m", "freespeed_mps", "lanes", "capacity_veh_per_h"]
    missing = [c for c in need if c not in links.columns]
    if missing:
        raise InputError(f"links lack columns {missing}; columns present: "
                         f"{list(links.columns)}", field="links")
    u = links["u"].to_numpy(np.int64)
    v = links["v"].to_numpy(np.int64)
    if node_ids is None:
        ids = np.unique(np.r_[u, v])
    else:
        ids = np.unique(np.asarray(node_ids, dtype=np.int64))
    ui = np.searchsorted(ids, u)
    vi = np.searchsorted(ids, v)
    bad = (ui >= len(ids)) | (vi >= len(ids))
    bad |= ids[np.minimum(ui, len(ids) - 1)] != u
    bad |= ids[np.minimum(vi, len(ids) - 1)] != v
    if bad.any():
        raise InputError(f"{int(bad.sum())} links reference nodes not in node_ids",
                         field="links.u")
    link_id = (links["link_id"].to_numpy(np.int64) if "link_id" in links.columns
               else np.arange(len(links), dtype=np.int64))
    out = {"link_id": link_id, "u_index": ui.astype(np.int64),
           "v_index": vi.astype(np.int64), "node_id": ids}
    for c in need[2:]:
        out[c] = links[c].to_numpy(np.float64)
    return out
