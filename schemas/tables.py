"""The contract's tables, one :class:`TableSchema` each (see ``schemas/CONTRACT.md``).

Every column carries its description and its unit; both are written into each published
Parquet file as the field's metadata (``description``, ``unit``), so that a table read
without this package still says what its columns mean.  Units are written as SI symbols
(``m``, ``m/s``, ``dB``, ``Mbit/s``); ``1`` marks a dimensionless ratio, ``id`` an
identifier, ``label`` a categorical string, ``count`` a number of things named in the
description, ``step`` a time step of ``parameters.step_minutes`` minutes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

#: The version of ``schemas/CONTRACT.md`` this code implements: the major number is bumped
#: whenever a named column is renamed, retyped or dropped; the minor one when something is
#: added that readers rely on (1.1.0: ``zone_links.geometry``, every table in every build,
#: ``CONTRACT.md`` in every build, field descriptions and units; 2: "Contract 2
#: additions": five strategies, ``parameters.objective``/``alpha``/``start_sites``, the
#: fairness metrics).
CONTRACT_VERSION = "2"
#: the oldest version of this major that this code reads
OLDEST_READABLE_VERSION = "2"

Dtype = Literal["int8", "int32", "int64", "float64", "string", "bool", "geometry"]

STRATEGIES = ("exact", "relaxed", "baseline", "optimized", "stay")
ACTIONS = ("cover", "travel", "recharge")


@dataclass(frozen=True)
class ColumnSpec:
    """One column: dtype, nullability, inclusive value range, allowed values, meaning and unit."""

    name: str
    dtype: Dtype
    description: str
    unit: str
    nullable: bool = False
    min: float | None = None
    max: float | None = None
    values: tuple[str, ...] | None = None
    geometry_types: tuple[str, ...] = ()


@dataclass(frozen=True)
class TableSchema:
    """One published table: its columns, its key, whether it is GeoParquet."""

    name: str
    columns: tuple[ColumnSpec, ...]
    key: tuple[str, ...] = ()
    geometric: bool = False
    description: str = ""
    dense_ids: tuple[str, ...] = field(default=())  # ids that must be exactly 0..n-1

    @property
    def filename(self) -> str:
        return f"{self.name}.parquet"

    def column(self, name: str) -> ColumnSpec:
        return next(c for c in self.columns if c.name == name)


def _c(name: str, dtype: Dtype, description: str, unit: str, **kw: object) -> ColumnSpec:
    return ColumnSpec(name, dtype, description, unit, **kw)  # type: ignore[arg-type]


POLY = ("Polygon", "MultiPolygon")
GEOM_UNIT = "m"  # coordinates in the scenario's projected CRS (metres)


def _area_id(what: str = "the area (areas.area_id)") -> ColumnSpec:
    return _c("area_id", "int32", what, "id", min=0)


def _zone_id(what: str = "the zone (zones.zone_id)") -> ColumnSpec:
    return _c("zone_id", "int32", what, "id", min=0)


def _step() -> ColumnSpec:
    return _c("step", "int32", "time step k = 0..K-1 (parameters.steps, each parameters.step_minutes long)",
              "step", min=0)


def _strategy() -> ColumnSpec:
    return _c("strategy", "string", "planning strategy (exact, relaxed, baseline, ...)", "label")


TABLES: dict[str, TableSchema] = {
    t.name: t
    for t in (
        TableSchema(
            "flood",
            (
                _c("geometry", "geometry", "flooded land (polygon)", GEOM_UNIT, geometry_types=POLY),
                _c("depth_m_max", "float64", "maximum water depth over the polygon (null where unknown)", "m",
                   nullable=True, min=0.0),
            ),
            geometric=True,
            description="flood polygon with its maximum depth (null where unknown)",
        ),
        TableSchema(
            "tracts",
            (
                _c("geoid", "string", "census tract identifier (GEOID)", "id"),
                _c("geometry", "geometry", "tract boundary, clipped to the study region", GEOM_UNIT,
                   geometry_types=POLY),
                _c("population", "int64", "residents of the tract", "count", min=0),
                _c("flooded_fraction", "float64", "share of the tract's land that is flooded", "1",
                   min=0.0, max=1.0),
                _c("evacuees", "float64", "residents of the flooded part who evacuate by car", "count", min=0.0),
            ),
            key=("geoid",),
            geometric=True,
            description="census tract",
        ),
        TableSchema(
            "roads",
            (
                _c("link_id", "int64", "directed road link", "id", min=0),
                _c("u", "int64", "node the link leaves", "id"),
                _c("v", "int64", "node the link enters", "id"),
                _c("geometry", "geometry", "link centre line, from u to v", GEOM_UNIT,
                   geometry_types=("LineString",)),
                _c("length_m", "float64", "link length", "m", min=0.0),
                _c("freespeed_mps", "float64", "free-flow speed", "m/s", min=0.0),
                _c("lanes", "float64", "number of lanes in the link's direction", "count", min=0.0),
                _c("capacity_veh_per_h", "float64", "flow capacity", "veh/h", min=0.0),
                _area_id("the area the link belongs to (areas.area_id)"),
            ),
            key=("link_id",),
            geometric=True,
            description="directed road link",
        ),
        TableSchema(
            "areas",
            (
                _area_id("area a = 0..A-1"),
                _c("geometry", "geometry", "area boundary (Voronoi cell of its links, clipped to the region)",
                   GEOM_UNIT, geometry_types=("Polygon",)),
                _c("x_m", "float64", "centroid easting, where the users of the area are placed", "m"),
                _c("y_m", "float64", "centroid northing", "m"),
                _c("road_length_m", "float64", "total length of the area's road links", "m", min=0.0),
            ),
            key=("area_id",),
            geometric=True,
            dense_ids=("area_id",),
            description="area (k-means cluster of road links)",
        ),
        TableSchema(
            "zones",
            (
                _zone_id("zone z = 0..Z-1"),
                _c("geometry", "geometry", "zone position on the ground (point)", GEOM_UNIT,
                   geometry_types=("Point",)),
                _c("x_m", "float64", "zone easting", "m"),
                _c("y_m", "float64", "zone northing", "m"),
                _c("altitude_m", "float64", "UAV altitude above ground when hovering in the zone", "m", min=0.0),
                _c("is_recharge", "bool", "the zone is a recharge site (z in R)", "1"),
            ),
            key=("zone_id",),
            geometric=True,
            dense_ids=("zone_id",),
            description="zone where a UAV can hover",
        ),
        TableSchema(
            "zone_links",
            (
                _c("from_zone", "int32", "zone the link leaves (zones.zone_id)", "id", min=0),
                _c("to_zone", "int32", "zone the link enters (zones.zone_id)", "id", min=0),
                _c("distance_m", "float64", "horizontal distance between the two zones", "m", min=0.0),
                _c("geometry", "geometry", "straight line from from_zone to to_zone", GEOM_UNIT,
                   geometry_types=("LineString",)),
            ),
            key=("from_zone", "to_zone"),
            geometric=True,
            description="directed zone pair in L, a UAV can fly it in one step (both directions listed)",
        ),
        TableSchema(
            "throughput",
            (
                _area_id(),
                _zone_id(),
                _c("distance_m", "float64", "3-D distance from the UAV to a user at the area's centroid", "m",
                   min=0.0),
                _c("path_loss_db", "float64", "path loss (eq. 11, parameters.radio_model)", "dB"),
                _c("snr_db", "float64", "signal-to-noise ratio per resource block", "dB"),
                _c("cqi", "int8", "LTE channel quality indicator 1..15", "index", min=1, max=15),
                _c("throughput_mbps", "float64", "T(a,z): throughput of the zone's UAV to the area", "Mbit/s",
                   min=0.0),
            ),
            key=("area_id", "zone_id"),
            description="(area, zone) pair with T(a,z) > 0",
        ),
        TableSchema(
            "vehicles",
            (
                _area_id(),
                _step(),
                _c("vehicles", "float64", "N(a,k): time-average number of vehicles in the area during the step",
                   "count", min=0.0),
            ),
            key=("area_id", "step"),
            description="N(a,k): time-average vehicles in the area during the step",
        ),
        TableSchema(
            "plans",
            (
                _strategy(),
                _c("drone", "int32", "UAV d = 0..D-1", "id", min=0),
                _step(),
                _c("action", "string", "what the UAV does during the step (eq. 1: exactly one)", "label",
                   values=ACTIONS),
                _zone_id("zone where the action starts (zones.zone_id)"),
                _c("to_zone", "int32", "zone where the UAV is when the step ends", "id", min=0),
                _c("battery_after", "int32", "steps of flight left in the battery after the step (eq. 5)",
                   "step", min=0),
            ),
            key=("strategy", "drone", "step"),
            description="a UAV's action at a step",
        ),
        TableSchema(
            "allocation",
            (
                _strategy(),
                _step(),
                _zone_id(),
                _area_id(),
                _c("share", "float64", "Σ_d φ(a,d,k,z): fraction of the zone's spectrum given to the area "
                   "(eqs. 6-7)", "1", min=0.0, max=1.0 + 1e-9),
            ),
            key=("strategy", "step", "zone_id", "area_id"),
            description="spectrum share Σ_d φ(a,d,k,z) > 0",
        ),
        TableSchema(
            "service",
            (
                _strategy(),
                _area_id(),
                _step(),
                _c("vehicles", "float64", "N(a,k), as in vehicles.parquet", "count", min=0.0),
                _c("throughput_mbps", "float64", "Σ_z T(a,z)·share: throughput the area receives", "Mbit/s",
                   min=0.0),
                _c("per_vehicle_mbps", "float64", "μ(a,k) = throughput / N(a,k) (eq. 8; null where N = 0)",
                   "Mbit/s", nullable=True, min=0.0),
                _c("per_vehicle_avg_mbps", "float64",
                   "μ̄(a,k): mean of μ over the window of H steps ending at k (eq. 9; null where undefined)",
                   "Mbit/s", nullable=True, min=0.0),
            ),
            key=("strategy", "area_id", "step"),
            description="per (strategy, area, step): μ(a,k) and μ̄(a,k)",
        ),
        TableSchema(
            "metrics",
            (
                _strategy(),
                _c("metric", "string", "metric name (the contract's list)", "label"),
                _c("value", "float64", "metric value; its unit follows from its name (_mbps, _steps, ...)",
                   "mixed", nullable=True),
            ),
            key=("strategy", "metric"),
            description="per (strategy, metric)",
        ),
    )
}

#: the tables every published build holds (a build whose planning is disabled publishes the
#: four planning tables with zero rows): readers refuse a build missing any of them
REQUIRED_TABLES: tuple[str, ...] = tuple(TABLES)
