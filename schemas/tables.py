"""The contract's tables, one :class:`TableSchema` each (see ``../shared/CONTRACT.md``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

#: Bumped whenever a named column is renamed, retyped or dropped.
CONTRACT_VERSION = "1.0.0"

Dtype = Literal["int8", "int32", "int64", "float64", "string", "bool", "geometry"]

STRATEGIES = ("exact", "relaxed", "baseline")
ACTIONS = ("cover", "travel", "recharge")


@dataclass(frozen=True)
class ColumnSpec:
    """One column: dtype, nullability, inclusive value range, allowed values."""

    name: str
    dtype: Dtype
    nullable: bool = False
    min: float | None = None
    max: float | None = None
    values: tuple[str, ...] | None = None
    geometry_types: tuple[str, ...] = ()
    description: str = ""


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


def _c(name: str, dtype: Dtype, **kw: object) -> ColumnSpec:
    return ColumnSpec(name, dtype, **kw)  # type: ignore[arg-type]


POLY = ("Polygon", "MultiPolygon")

TABLES: dict[str, TableSchema] = {
    t.name: t
    for t in (
        TableSchema(
            "flood",
            (
                _c("geometry", "geometry", geometry_types=POLY),
                _c("depth_m_max", "float64", nullable=True, min=0.0),
            ),
            geometric=True,
            description="flood polygon with its maximum depth (null where unknown)",
        ),
        TableSchema(
            "tracts",
            (
                _c("geoid", "string"),
                _c("geometry", "geometry", geometry_types=POLY),
                _c("population", "int64", min=0),
                _c("flooded_fraction", "float64", min=0.0, max=1.0),
                _c("evacuees", "float64", min=0.0),
            ),
            key=("geoid",),
            geometric=True,
            description="census tract",
        ),
        TableSchema(
            "roads",
            (
                _c("link_id", "int64", min=0),
                _c("u", "int64"),
                _c("v", "int64"),
                _c("geometry", "geometry", geometry_types=("LineString",)),
                _c("length_m", "float64", min=0.0),
                _c("freespeed_mps", "float64", min=0.0),
                _c("lanes", "float64", min=0.0),
                _c("capacity_veh_per_h", "float64", min=0.0),
                _c("area_id", "int32", min=0),
            ),
            key=("link_id",),
            geometric=True,
            description="directed road link",
        ),
        TableSchema(
            "areas",
            (
                _c("area_id", "int32", min=0),
                _c("geometry", "geometry", geometry_types=("Polygon",)),
                _c("x_m", "float64"),
                _c("y_m", "float64"),
                _c("road_length_m", "float64", min=0.0),
            ),
            key=("area_id",),
            geometric=True,
            dense_ids=("area_id",),
            description="area (k-means cluster of road links)",
        ),
        TableSchema(
            "zones",
            (
                _c("zone_id", "int32", min=0),
                _c("geometry", "geometry", geometry_types=("Point",)),
                _c("x_m", "float64"),
                _c("y_m", "float64"),
                _c("altitude_m", "float64", min=0.0),
                _c("is_recharge", "bool"),
            ),
            key=("zone_id",),
            geometric=True,
            dense_ids=("zone_id",),
            description="zone where a UAV can hover",
        ),
        TableSchema(
            "zone_links",
            (
                _c("from_zone", "int32", min=0),
                _c("to_zone", "int32", min=0),
                _c("distance_m", "float64", min=0.0),
            ),
            key=("from_zone", "to_zone"),
            description="directed zone pair in L (both directions listed)",
        ),
        TableSchema(
            "throughput",
            (
                _c("area_id", "int32", min=0),
                _c("zone_id", "int32", min=0),
                _c("distance_m", "float64", min=0.0),
                _c("path_loss_db", "float64"),
                _c("snr_db", "float64"),
                _c("cqi", "int8", min=1, max=15),
                _c("throughput_mbps", "float64", min=0.0),
            ),
            key=("area_id", "zone_id"),
            description="(area, zone) pair with T(a,z) > 0",
        ),
        TableSchema(
            "vehicles",
            (
                _c("area_id", "int32", min=0),
                _c("step", "int32", min=0),
                _c("vehicles", "float64", min=0.0),
            ),
            key=("area_id", "step"),
            description="N(a,k): time-average vehicles in the area during the step",
        ),
        TableSchema(
            "plans",
            (
                _c("strategy", "string"),
                _c("drone", "int32", min=0),
                _c("step", "int32", min=0),
                _c("action", "string", values=ACTIONS),
                _c("zone_id", "int32", min=0),
                _c("to_zone", "int32", min=0),
                _c("battery_after", "int32", min=0),
            ),
            key=("strategy", "drone", "step"),
            description="a UAV's action at a step",
        ),
        TableSchema(
            "allocation",
            (
                _c("strategy", "string"),
                _c("step", "int32", min=0),
                _c("zone_id", "int32", min=0),
                _c("area_id", "int32", min=0),
                _c("share", "float64", min=0.0, max=1.0 + 1e-9),
            ),
            key=("strategy", "step", "zone_id", "area_id"),
            description="spectrum share Σ_d φ(a,d,k,z) > 0",
        ),
        TableSchema(
            "service",
            (
                _c("strategy", "string"),
                _c("area_id", "int32", min=0),
                _c("step", "int32", min=0),
                _c("vehicles", "float64", min=0.0),
                _c("throughput_mbps", "float64", min=0.0),
                _c("per_vehicle_mbps", "float64", nullable=True, min=0.0),
                _c("per_vehicle_avg_mbps", "float64", nullable=True, min=0.0),
            ),
            key=("strategy", "area_id", "step"),
            description="per (strategy, area, step): μ(a,k) and μ̄(a,k)",
        ),
        TableSchema(
            "metrics",
            (
                _c("strategy", "string"),
                _c("metric", "string"),
                _c("value", "float64", nullable=True),
            ),
            key=("strategy", "metric"),
            description="per (strategy, metric)",
        ),
    )
}
