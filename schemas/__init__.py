"""The dataset contract (``../shared/CONTRACT.md``) as code.

One :class:`TableSchema` per published table: column names, dtypes, nullability, value
ranges, key uniqueness, and for geometric tables the geometry types and a projected CRS.
:func:`validate` is called on every table before it is written, and by
``uavcover validate`` and by readers::

    from schemas import validate
    validate("zones", zones_gdf)          # raises SchemaError("zones.zone_id: ...")

Columns may be added to a table; none named here may be renamed, retyped or dropped
without a new :data:`CONTRACT_VERSION`.
"""

from __future__ import annotations

from schemas.tables import CONTRACT_VERSION, TABLES, ColumnSpec, TableSchema
from schemas.validate import validate, validate_all

__all__ = ["CONTRACT_VERSION", "TABLES", "ColumnSpec", "TableSchema", "validate", "validate_all"]
