"""Reading vector layers with clear, one-line errors.

Small shared helpers for every stage that reads a user's vector file (flood polygons,
census tracts, road lines). Supported: ESRI shapefile (``.shp``), zipped shapefile
(``.zip``, read through GDAL's ``/vsizip/``), GeoPackage (``.gpkg``, any layer) and
GeoJSON. Every failure is a :class:`pipeline.errors.InputError` naming the file
(``path``) and the layer or column (``field``).

Public API
----------
- :func:`read_vector` -- read one layer into a GeoDataFrame (CRS required, not empty).
- :func:`to_projected` -- reproject to the scenario's projected CRS (metres).
- :func:`require_columns` -- fail with the missing and the present columns.
- :func:`polygons_only` -- keep (Multi)Polygons, repair invalid ones.
"""

from __future__ import annotations

from collections.abc import Iterable
from os import PathLike
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pyogrio
import shapely
from pyproj import CRS
from pyproj.exceptions import CRSError, ProjError

from pipeline.errors import InputError
from pipeline.ingest._archive import check_archive

#: a file path, or None where no file is concerned
FilePath = str | PathLike[str] | None

__all__ = ["read_vector", "to_projected", "require_columns", "polygons_only", "gdal_path"]

_POLYGONAL = ("Polygon", "MultiPolygon")


def gdal_path(path: str | PathLike[str]) -> str:
    """The path GDAL should open: ``/vsizip/<path>`` for a ``.zip`` archive, else the path.

    A zipped shapefile is read in place (never extracted); ``zip://`` URLs are accepted
    as given.
    """
    text = str(path)
    if text.startswith(("zip://", "/vsizip/")):
        return text
    if text.lower().endswith(".zip"):
        return "/vsizip/" + str(Path(text).resolve())
    return text


def _local_file(path: str | PathLike[str]) -> Path | None:
    text = str(path)
    if text.startswith("zip://"):
        text = text[len("zip://"):].split("!", 1)[0]
    elif text.startswith("/vsizip/"):
        text = text[len("/vsizip/"):]
        lower = text.lower()
        cut = lower.find(".zip")
        text = text[: cut + 4] if cut >= 0 else text
    return Path(text)


def list_layers(path: str | PathLike[str]) -> list[str]:
    """Names of the layers in a vector file (InputError if it cannot be opened).

    A local ``.zip`` is first checked by :func:`pipeline.ingest._archive.check_archive` (declared
    sizes and ratios: a zip bomb is refused before GDAL inflates anything).
    """
    local = _local_file(path)
    if local is not None and local.suffix.lower() == ".zip" and local.is_file():
        check_archive(local)
    try:
        return [str(name) for name in pyogrio.list_layers(gdal_path(path))[:, 0]]
    except Exception as exc:  # pyogrio.errors.DataSourceError and GDAL's own errors
        raise InputError(
            f"cannot open as a vector file (shapefile, zipped shapefile, GeoPackage, GeoJSON): "
            f"{exc}",
            path=path,
        ) from None


def read_vector(
    path: str | PathLike[str],
    *,
    layer: str | int | None = None,
    encoding: str | None = None,
    what: str = "layer",
) -> gpd.GeoDataFrame:
    """Read one layer of a vector file into a GeoDataFrame.

    Parameters
    ----------
    path:
        Shapefile, zipped shapefile (``.zip``), GeoPackage or GeoJSON.
    layer:
        Layer name or index; ``None`` reads the only (or first) layer.
    encoding:
        Text encoding of the attribute table, in GDAL's spelling (``"latin1"``).
    what:
        What the layer holds, for messages (``"flood layer"``, ``"tracts"``).

    Returns
    -------
    GeoDataFrame in the file's CRS.

    Raises
    ------
    InputError
        Missing file, unreadable or corrupt file, layer not found (the layers present are
        listed), a layer with no CRS, an empty layer.
    """
    local = _local_file(path)
    if local is not None and not local.exists():
        raise InputError(f"{what} file not found", path=path)
    layers = list_layers(path)
    if not layers:
        raise InputError(f"{what} file holds no layer", path=path)
    if layer is not None:
        if isinstance(layer, int):
            if not 0 <= layer < len(layers):
                raise InputError(
                    f"{what} layer index {layer} out of range; layers present: {layers}",
                    path=path,
                    field="layer",
                )
        elif layer not in layers:
            raise InputError(
                f"{what} layer {layer!r} not found; layers present: {layers}",
                path=path,
                field="layer",
            )
    kwargs = {} if encoding is None else {"encoding": encoding}
    try:
        gdf = gpd.read_file(gdal_path(path), layer=layer, engine="pyogrio", **kwargs)
    except Exception as exc:
        raise InputError(f"cannot read {what}: {exc}", path=path, field=_field(layer)) from None
    if not isinstance(gdf, gpd.GeoDataFrame) or "geometry" not in gdf:
        raise InputError(f"{what} has no geometry column", path=path, field=_field(layer))
    if gdf.crs is None:
        raise InputError(
            f"{what} has no coordinate reference system (a shapefile needs its .prj); "
            f"expected a CRS such as EPSG:4326",
            path=path,
            field=_field(layer),
        )
    if len(gdf) == 0:
        raise InputError(f"{what} is empty (0 features)", path=path, field=_field(layer))
    return gdf


def _field(layer: str | int | None) -> str | None:
    return None if layer is None else f"layer={layer}"


def metric_crs_problem(crs: CRS) -> str | None:
    """Why ``crs`` cannot be the scenario's CRS (None when it can): it must be projected
    and every horizontal axis in metres (every ``_m`` column and area is in its units)."""
    if not crs.is_projected:
        return "is not projected (degrees)"
    units = sorted({a.unit_name for a in crs.axis_info if abs(a.unit_conversion_factor - 1.0) > 1e-12})
    if units:
        return f"is in {', '.join(units)}, not metres"
    return None


def projected_crs(crs: str | CRS, *, field: str = "crs") -> CRS:
    """The scenario CRS as a pyproj CRS; InputError unless it is projected, in metres."""
    try:
        out = CRS.from_user_input(crs)
    except CRSError as exc:
        raise InputError(f"invalid CRS {crs!r}: {exc}", field=field) from None
    problem = metric_crs_problem(out)
    if problem is not None:
        raise InputError(
            f"scenario CRS {crs!r} {problem}; expected a projected CRS in metres such as "
            "EPSG:32610 (UTM), or leave crs out to use the region's UTM zone",
            field=field,
        )
    return out


def to_projected(
    gdf: gpd.GeoDataFrame, crs: str | CRS, path: str | PathLike[str] | None = None, what: str = "layer"
) -> gpd.GeoDataFrame:
    """Reproject ``gdf`` to the projected scenario CRS ``crs`` (metres).

    A layer in a geographic CRS (EPSG:4326, CRS84) is simply reprojected.  Refused in one
    line naming ``path`` and ``crs``: a layer without CRS, a local (engineering) CRS such
    as a ``.prj`` holding ``LOCAL_CS`` (not tied to the Earth: no transformation exists),
    coordinates outside -180..180 / -90..90 in a CRS that says degrees (metres declared as
    degrees), and a reprojection that yields non-finite coordinates.
    """
    target = projected_crs(crs)
    if gdf.crs is None:
        raise InputError(f"{what} has no coordinate reference system", path=path, field="crs")
    source = CRS.from_user_input(gdf.crs)
    if source == target:
        return gdf.set_crs(target, allow_override=True)
    if source.is_engineering:
        raise InputError(
            f"{what} is in a local (engineering) CRS {source.name!r} (a .prj with LOCAL_CS), not tied to the "
            "Earth, so it cannot be placed in the scenario's CRS; expected a geographic or projected CRS "
            "such as EPSG:4326",
            path=path,
            field="crs",
        )
    if source.is_geographic:
        _check_degrees(gdf, source, path, what)
    try:
        out = gdf.to_crs(target)
    except (ProjError, CRSError) as exc:
        raise InputError(
            f"{what}: CRS {source.name!r} cannot be transformed to {target.to_string()} ({exc})",
            path=path,
            field="crs",
        ) from None
    xy = shapely.get_coordinates(out.geometry.to_numpy())
    if not np.isfinite(xy).all():
        raise InputError(
            f"{what}: {int((~np.isfinite(xy).all(axis=1)).sum())} coordinate(s) cannot be projected to "
            f"{target.to_string()} (outside its valid area?)",
            path=path,
            field="crs",
        )
    return out


def _check_degrees(gdf: gpd.GeoDataFrame, source: CRS, path: FilePath, what: str) -> None:
    """Coordinates of a layer whose CRS is in degrees must be longitudes and latitudes."""
    minx, miny, maxx, maxy = gdf.total_bounds
    if np.isfinite([minx, miny, maxx, maxy]).all() and minx >= -180 and maxx <= 180 and miny >= -90 and maxy <= 90:
        return
    raise InputError(
        f"{what}: coordinates reach ({minx:.6g}, {miny:.6g}) .. ({maxx:.6g}, {maxy:.6g}), outside longitude "
        f"-180..180 / latitude -90..90, yet its CRS {source.name!r} is in degrees: coordinates in metres "
        "declared as degrees? Give the layer its true CRS (its .prj or GeoJSON crs)",
        path=path,
        field="crs",
    )


def require_columns(
    df: pd.DataFrame, cols: Iterable[str], path: str | PathLike[str] | None, what: str
) -> None:
    """Raise InputError if any of ``cols`` is missing from ``df``, listing those present."""
    cols = list(cols)
    missing = [c for c in cols if c not in df.columns]
    if missing:
        present = [str(c) for c in df.columns if c != "geometry"]
        raise InputError(
            f"{what}: column(s) {missing} missing; columns present: {present}",
            path=path,
            field=",".join(missing),
        )


def polygons_only(
    gdf: gpd.GeoDataFrame, path: str | PathLike[str] | None, what: str = "layer"
) -> gpd.GeoDataFrame:
    """Keep the Polygon/MultiPolygon rows of ``gdf``, repairing invalid geometries.

    Invalid polygons (self-intersections, bow-ties) are repaired with
    :func:`shapely.make_valid` and only their polygonal part is kept (a repair can yield
    a GeometryCollection with stray lines). Null, empty and non-polygonal rows are dropped.

    Raises
    ------
    InputError
        If no polygon remains (the geometry types present are named).
    """
    geoms = np.asarray(gdf.geometry.to_numpy(), dtype=object)
    present = sorted({str(t) for t in gdf.geom_type.dropna().unique()})
    valid = shapely.is_valid(geoms)
    repaired = geoms.copy()
    bad = ~valid & ~shapely.is_missing(geoms)
    if bad.any():
        fixed = shapely.make_valid(geoms[bad])
        repaired[bad] = np.array([_polygonal_part(g) for g in fixed], dtype=object)
    out = gdf.set_geometry(gpd.GeoSeries(repaired, index=gdf.index, crs=gdf.crs))
    keep = out.geom_type.isin(_POLYGONAL) & ~out.geometry.is_empty
    out = out.loc[keep.to_numpy()]
    if len(out) == 0:
        raise InputError(
            f"{what} holds no polygons; geometry types present: {present}",
            path=path,
            field="geometry",
        )
    return out


def _polygonal_part(geom: shapely.Geometry) -> shapely.Geometry | None:
    """The (Multi)Polygon part of a repaired geometry (None if it has none)."""
    if geom is None or geom.geom_type in _POLYGONAL:
        return geom
    if geom.geom_type == "GeometryCollection":
        polys = [g for g in shapely.get_parts(geom) if g.geom_type in _POLYGONAL]
        if polys:
            return shapely.union_all(polys)
    return None
