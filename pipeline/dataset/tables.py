"""The contract's tables on disk: hashing, writing self-describing (Geo)Parquet, reading.

Every file written here carries, besides its data, what the contract says about it:

* each field's metadata holds the column's ``description`` and ``unit``
  (:class:`schemas.ColumnSpec`), readable without this package
  (``pyarrow.parquet.read_schema(path).field("snr_db").metadata``);
* the file's metadata key ``uavcover`` holds the table's name, description and the
  contract version (beside GeoParquet's ``geo`` and pandas' own keys).

Content hashes (:func:`table_content_sha256`) ignore all metadata, so they stay those of
the data alone.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq
import shapely
from geopandas.io.arrow import _geopandas_to_arrow  # what GeoDataFrame.to_parquet itself calls

from pipeline.errors import SchemaError
from schemas import CONTRACT_VERSION, TABLES, validate

MANIFEST = "manifest.json"
#: the contract's text, copied into every published build
CONTRACT_NAME = "CONTRACT.md"


# ---------------------------------------------------------------------------- hashing
def file_sha256(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def table_content_sha256(df: pd.DataFrame) -> str:
    """sha256 of a table's content: column names, types and values, in row order.

    Geometries enter as WKB; the CRS of a GeoDataFrame as its authority string.
    Independent of Parquet's file-level and field metadata, so equal content gives equal
    hashes.
    """
    plain = pd.DataFrame(index=range(len(df)))
    for col in df.columns:
        s = df[col]
        if str(s.dtype) == "geometry":
            plain[col] = pd.Series(list(shapely.to_wkb(s.values, hex=False)), dtype=object)
        elif pd.api.types.is_string_dtype(s.dtype):
            plain[col] = s.astype(object).reset_index(drop=True)
        else:
            plain[col] = s.reset_index(drop=True)
    table = pa.Table.from_pandas(plain, preserve_index=False).replace_schema_metadata(None)
    buf = io.BytesIO()
    with ipc.new_stream(buf, table.schema) as writer:
        writer.write_table(table)
    h = hashlib.sha256(buf.getvalue())
    crs = getattr(df, "crs", None)
    if crs is not None:
        h.update(str(crs.to_string()).encode())
    return h.hexdigest()


# ---------------------------------------------------------------------------- writing
def described_arrow_table(name: str, df: pd.DataFrame) -> pa.Table:
    """``df`` as an Arrow table whose fields carry the contract's description and unit.

    Columns the contract does not name (a table may have more) get no field metadata.
    """
    schema = TABLES[name]
    if schema.geometric:
        table = _geopandas_to_arrow(gpd.GeoDataFrame(df), index=False, geometry_encoding="WKB")
    else:
        table = pa.Table.from_pandas(pd.DataFrame(df), preserve_index=False)
    specs = {c.name: c for c in schema.columns}
    fields = []
    for f in table.schema:
        spec = specs.get(f.name)
        if spec is not None:
            meta = dict(f.metadata or {})
            meta[b"description"] = spec.description.encode()
            meta[b"unit"] = spec.unit.encode()
            f = f.with_metadata(meta)
        fields.append(f)
    file_meta = dict(table.schema.metadata or {})
    file_meta[b"uavcover"] = json.dumps(
        {"table": name, "description": schema.description, "contract_version": CONTRACT_VERSION},
        ensure_ascii=False,
    ).encode()
    return table.cast(pa.schema(fields, metadata=file_meta))


def write_table(name: str, df: pd.DataFrame, folder: Path) -> Path:
    """Validate ``df`` as contract table ``name`` and write it as self-describing (Geo)Parquet."""
    validate(name, df)
    path = folder / TABLES[name].filename
    pq.write_table(described_arrow_table(name, df), path, compression="zstd")
    return path


def zone_link_lines(zones: pd.DataFrame, links: pd.DataFrame) -> gpd.GeoDataFrame:
    """``zone_links`` with its geometry: the straight line from ``from_zone`` to ``to_zone``.

    ``zones`` holds ``zone_id``, ``x_m``, ``y_m`` (and the CRS, as a GeoDataFrame); ``links``
    holds ``from_zone``, ``to_zone``, ``distance_m``.  An existing geometry is replaced.
    """
    pos = zones.set_index("zone_id")[["x_m", "y_m"]]
    a = pos.loc[links["from_zone"].to_numpy()].to_numpy(dtype=float).reshape(-1, 2)
    b = pos.loc[links["to_zone"].to_numpy()].to_numpy(dtype=float).reshape(-1, 2)
    coords = np.stack([a, b], axis=1)  # [L, 2 points, 2 coordinates]
    lines = shapely.linestrings(coords) if len(coords) else np.array([], dtype=object)
    plain = pd.DataFrame(links).drop(columns=["geometry"], errors="ignore").reset_index(drop=True)
    return gpd.GeoDataFrame(plain, geometry=gpd.GeoSeries(lines, crs=getattr(zones, "crs", None)))


# ---------------------------------------------------------------------------- reading
def read_table(folder: str | Path, name: str) -> pd.DataFrame:
    """Read one published table (GeoDataFrame for the geometric ones); no checks."""
    path = Path(folder) / TABLES[name].filename
    if not path.is_file():
        raise SchemaError("table file missing", path=path, field=name)
    try:
        if TABLES[name].geometric:
            return gpd.read_parquet(path)
        return pd.read_parquet(path)
    except Exception as exc:  # corrupt file: report which
        raise SchemaError(f"unreadable Parquet ({exc.__class__.__name__}: {exc})", path=path, field=name) from None


def field_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """``{column: {"description": ..., "unit": ...}}`` read from a Parquet file's schema."""
    out = {}
    for f in pq.read_schema(path):
        meta = f.metadata or {}
        if b"description" in meta or b"unit" in meta:
            out[f.name] = {k.decode(): v.decode() for k, v in meta.items() if k in (b"description", b"unit")}
    return out
