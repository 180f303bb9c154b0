"""``validate(table_name, df)``: check a table against its contract schema.

Raises :class:`schemas.errors.SchemaError` whose ``field`` is ``table.column`` and whose
message says what was expected, e.g. ``zones.zone_id: column missing; columns present:
[...]``.  Used on every write (nothing that fails is written) and by readers.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from schemas.errors import SchemaError
from schemas.tables import TABLES, ColumnSpec, TableSchema

_NUMPY = {"int8": np.int8, "int32": np.int32, "int64": np.int64, "float64": np.float64}


def _fail(table: str, column: str | None, message: str) -> SchemaError:
    return SchemaError(message, field=f"{table}.{column}" if column else table)


def _check_dtype(t: str, spec: ColumnSpec, s: pd.Series) -> None:
    if spec.dtype == "geometry":
        if str(s.dtype) != "geometry":
            raise _fail(t, spec.name, f"expected a geometry column, got dtype {s.dtype}")
        return
    if spec.dtype == "string":
        ok = pd.api.types.is_string_dtype(s.dtype) and (
            s.dtype != object or s.dropna().map(lambda v: isinstance(v, str)).all()
        )
        if not ok:
            raise _fail(t, spec.name, f"expected string, got dtype {s.dtype}")
        return
    if spec.dtype == "bool":
        if s.dtype != np.bool_ and str(s.dtype) != "boolean":
            raise _fail(t, spec.name, f"expected bool, got dtype {s.dtype}")
        return
    want = np.dtype(_NUMPY[spec.dtype])
    if s.dtype != want:
        raise _fail(t, spec.name, f"expected {spec.dtype}, got dtype {s.dtype}")


def _check_values(t: str, spec: ColumnSpec, s: pd.Series) -> None:
    if spec.dtype == "geometry":
        g = s
        if g.isna().any() or g.is_empty.any():
            raise _fail(t, spec.name, f"{int((g.isna() | g.is_empty).sum())} null or empty geometries")
        types = set(g.geom_type.unique())
        bad = types - set(spec.geometry_types)
        if spec.geometry_types and bad:
            raise _fail(
                t, spec.name, f"geometry types {sorted(bad)} not allowed; expected {list(spec.geometry_types)}"
            )
        if not g.is_valid.all():
            raise _fail(t, spec.name, f"{int((~g.is_valid).sum())} invalid geometries")
        return
    nulls = s.isna()
    if nulls.any() and not spec.nullable:
        raise _fail(t, spec.name, f"{int(nulls.sum())} null values in a non-nullable column")
    v = s[~nulls]
    if spec.dtype in ("float64", "int8", "int32", "int64") and len(v):
        arr = v.to_numpy(dtype=float)
        if not np.isfinite(arr).all():
            raise _fail(t, spec.name, "infinite values")
        if spec.min is not None and arr.min() < spec.min:
            raise _fail(t, spec.name, f"value {arr.min()!r} below the minimum {spec.min}")
        if spec.max is not None and arr.max() > spec.max:
            raise _fail(t, spec.name, f"value {arr.max()!r} above the maximum {spec.max}")
    if spec.values is not None and len(v):
        outside = sorted(set(v.astype(str)) - set(spec.values))
        if outside:
            raise _fail(t, spec.name, f"values {outside[:5]} not in {list(spec.values)}")


def validate(table_name: str, df: pd.DataFrame) -> None:
    """Check one table against the contract; raise :class:`SchemaError` if it fails."""
    schema: TableSchema | None = TABLES.get(table_name)
    if schema is None:
        raise SchemaError(f"no such table in the contract; tables: {sorted(TABLES)}", field=table_name)
    t = schema.name
    if not isinstance(df, pd.DataFrame):
        raise _fail(t, None, f"expected a DataFrame, got {type(df).__name__}")
    present = list(df.columns)
    for spec in schema.columns:
        if spec.name not in df.columns:
            raise _fail(t, spec.name, f"column missing; columns present: {present}")
    for spec in schema.columns:
        s = df[spec.name]
        _check_dtype(t, spec, s)
        _check_values(t, spec, s)
    if schema.geometric:
        crs = getattr(df, "crs", None)
        if crs is None:
            raise _fail(t, "geometry", "no CRS: expected the scenario's projected CRS (metres)")
        if not crs.is_projected:
            raise _fail(t, "geometry", f"CRS {crs.to_string()} is not projected: expected metres")
    if schema.key and len(df):
        dup = df.duplicated(list(schema.key))
        if dup.any():
            first = df.loc[dup, list(schema.key)].iloc[0].to_dict()
            raise _fail(t, ",".join(schema.key), f"{int(dup.sum())} duplicate keys, e.g. {first}")
    for col in schema.dense_ids:
        ids = np.sort(df[col].to_numpy())
        if not np.array_equal(ids, np.arange(len(df))):
            raise _fail(t, col, f"ids must be exactly 0..{len(df) - 1}")


def empty_table(table_name: str, crs: object = None) -> pd.DataFrame:
    """A table of the contract with no rows, every column of its dtype (``crs`` for a geometric one).

    A build whose planning is disabled publishes ``plans``, ``allocation``, ``service`` and
    ``metrics`` this way: every build holds every table (:data:`schemas.REQUIRED_TABLES`).
    """
    import geopandas as gpd

    schema = TABLES[table_name]
    cols: dict[str, pd.Series] = {}
    for spec in schema.columns:
        if spec.dtype == "geometry":
            continue
        dtype = {"string": "str", "bool": "bool"}.get(spec.dtype, spec.dtype)
        cols[spec.name] = pd.Series([], dtype=dtype)
    if not schema.geometric:
        return pd.DataFrame(cols)
    geo = gpd.GeoDataFrame(cols, geometry=gpd.GeoSeries([], crs=crs), crs=crs)
    return geo[[c.name for c in schema.columns]]


def validate_all(tables: Mapping[str, pd.DataFrame]) -> None:
    """Validate each table, then the cross-table references the contract implies."""
    for name, df in tables.items():
        validate(name, df)

    def ids(table: str, col: str) -> set[int] | None:
        return set(tables[table][col].tolist()) if table in tables else None

    refs = [
        ("roads", "area_id", "areas", "area_id"),
        ("vehicles", "area_id", "areas", "area_id"),
        ("throughput", "area_id", "areas", "area_id"),
        ("throughput", "zone_id", "zones", "zone_id"),
        ("zone_links", "from_zone", "zones", "zone_id"),
        ("zone_links", "to_zone", "zones", "zone_id"),
        ("plans", "zone_id", "zones", "zone_id"),
        ("plans", "to_zone", "zones", "zone_id"),
        ("allocation", "zone_id", "zones", "zone_id"),
        ("allocation", "area_id", "areas", "area_id"),
        ("service", "area_id", "areas", "area_id"),
    ]
    for table, col, target, tcol in refs:
        if table in tables and target in tables:
            known = ids(target, tcol)
            assert known is not None
            unknown = set(tables[table][col].tolist()) - known
            if unknown:
                raise _fail(
                    table, col, f"{len(unknown)} ids not in {target}.{tcol}, e.g. {sorted(unknown)[:5]}"
                )
    if "zone_links" in tables and len(tables["zone_links"]):
        zl = tables["zone_links"]
        if (zl["from_zone"] == zl["to_zone"]).any():
            raise _fail("zone_links", "to_zone", "a link from a zone to itself")
        pairs = set(zip(zl["from_zone"].tolist(), zl["to_zone"].tolist()))
        missing = [(a, b) for a, b in pairs if (b, a) not in pairs]
        if missing:
            raise _fail("zone_links", "from_zone,to_zone", f"reverse direction missing for {missing[:3]}")
