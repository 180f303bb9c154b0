"""The dataset contract (``schemas/CONTRACT.md``, shipped with the code) as code.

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

from schemas.contract import (
    CONTRACT_FILE,
    CONTRACT_SHA256,
    REQUIRED_PARAMETERS,
    contract_major,
    contract_sha256,
    contract_text,
    validate_manifest,
)
from schemas.tables import CONTRACT_VERSION, REQUIRED_TABLES, TABLES, ColumnSpec, TableSchema
from schemas.validate import empty_table, validate, validate_all

__all__ = [
    "CONTRACT_FILE", "CONTRACT_SHA256", "CONTRACT_VERSION", "REQUIRED_PARAMETERS", "REQUIRED_TABLES", "TABLES",
    "ColumnSpec", "TableSchema", "contract_major", "contract_sha256", "contract_text", "empty_table", "validate",
    "validate_all", "validate_manifest",
]
