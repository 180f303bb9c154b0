"""The study region: the polygon, in the scenario's projected CRS, that every stage clips to.

Given either a bounding box (``minx, miny, maxx, maxy`` in ``bbox_crs``, by default
longitude/latitude in EPSG:4326) or a polygon file (any vector format
:func:`pipeline.ingest._vector.read_vector` reads; all its polygons are unioned).

:func:`utm_crs` gives the CRS a scenario without ``crs`` works in: the WGS 84 UTM zone
holding the region's centre (pyproj's ``query_utm_crs_info``), so that a city anywhere
is measured in metres with the small scale error of its own zone (at most 0.04 % inside
a zone, against several percent two zones away).
"""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike

import numpy as np
import shapely
from pyproj import CRS, Transformer
from pyproj.aoi import AreaOfInterest
from pyproj.database import query_utm_crs_info
from pyproj.exceptions import CRSError
from shapely.geometry import MultiPolygon, Polygon, box

from pipeline.errors import InputError
from pipeline.ingest._vector import polygons_only, projected_crs, read_vector, to_projected

__all__ = ["study_region", "utm_crs", "bbox_centre_lonlat", "polygon_centre_lonlat"]

#: points per bbox edge when the box is reprojected (its edges curve in the target CRS)
_EDGE_POINTS = 21


def study_region(
    *,
    bbox: Sequence[float] | None = None,
    bbox_crs: str = "EPSG:4326",
    polygon_path: str | PathLike[str] | None = None,
    crs: str | CRS,
) -> Polygon | MultiPolygon:
    """The study region as a polygon in the projected CRS ``crs`` (metres).

    Parameters
    ----------
    bbox:
        ``(minx, miny, maxx, maxy)`` in ``bbox_crs``. The box edges are densified
        (21 points per edge) before reprojection so the region is the true box.
    bbox_crs:
        CRS of ``bbox`` (default EPSG:4326: longitude, latitude in degrees).
    polygon_path:
        A vector file whose polygons (unioned) are the region; used when ``bbox`` is None.
    crs:
        The scenario's projected CRS, e.g. ``"EPSG:32610"``.

    Raises
    ------
    InputError
        Neither or both of ``bbox``/``polygon_path`` given, a malformed or empty box,
        a box outside the CRS's valid range, a polygon file without polygons.
    """
    target = projected_crs(crs)
    if (bbox is None) == (polygon_path is None):
        raise InputError(
            "give exactly one of bbox=(minx, miny, maxx, maxy) or polygon_path",
            field="region",
        )
    if bbox is not None:
        return _bbox_region(bbox, bbox_crs, target)
    assert polygon_path is not None  # one of the two, checked above
    gdf = read_vector(polygon_path, what="region polygon")
    gdf = polygons_only(to_projected(gdf, target, polygon_path, "region polygon"), polygon_path, "region polygon")
    region = shapely.union_all(gdf.geometry.to_numpy())
    if region.is_empty or region.area <= 0:
        raise InputError("region polygon has zero area", path=polygon_path, field="geometry")
    return region


def _bbox_region(bbox: Sequence[float], bbox_crs: str, target: CRS) -> Polygon:
    try:
        minx, miny, maxx, maxy = (float(v) for v in bbox)
    except (TypeError, ValueError):
        raise InputError(
            f"bbox must be 4 numbers (minx, miny, maxx, maxy), got {bbox!r}", field="bbox"
        ) from None
    if not np.all(np.isfinite([minx, miny, maxx, maxy])) or minx >= maxx or miny >= maxy:
        raise InputError(
            f"bbox must satisfy minx < maxx and miny < maxy (finite), got {tuple(bbox)}",
            field="bbox",
        )
    try:
        source = CRS.from_user_input(bbox_crs)
    except CRSError as exc:
        raise InputError(f"invalid bbox CRS {bbox_crs!r}: {exc}", field="bbox_crs") from None
    if source.is_geographic and (minx < -180 or maxx > 180 or miny < -90 or maxy > 90):
        raise InputError(
            f"bbox {tuple(bbox)} is outside longitude -180..180 / latitude -90..90",
            field="bbox",
        )
    ring = shapely.segmentize(box(minx, miny, maxx, maxy), max(maxx - minx, maxy - miny) / (_EDGE_POINTS - 1))
    xy = shapely.get_coordinates(ring)
    tx = Transformer.from_crs(source, target, always_xy=True)
    x, y = tx.transform(xy[:, 0], xy[:, 1])
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise InputError(f"bbox {tuple(bbox)} cannot be projected to {target.to_string()}", field="bbox")
    region = Polygon(np.column_stack([x, y]))
    if not region.is_valid:
        region = shapely.make_valid(region)
    return region


def utm_crs(lon: float, lat: float) -> str:
    """``"EPSG:326zz"`` / ``"EPSG:327zz"``: the WGS 84 UTM zone holding (lon, lat) in degrees.

    pyproj's ``query_utm_crs_info`` over the point; on a zone edge the lower EPSG code.
    """
    if not (np.isfinite(lon) and np.isfinite(lat) and -180 <= lon <= 180 and -80 <= lat <= 84):
        raise InputError(
            f"region centre ({lon:.4f}, {lat:.4f}) has no UTM zone (longitude -180..180, latitude -80..84); "
            "give the scenario a projected CRS in metres (crs)",
            field="crs",
        )
    found = query_utm_crs_info(
        datum_name="WGS 84", area_of_interest=AreaOfInterest(float(lon), float(lat), float(lon), float(lat))
    )
    codes = sorted(int(c.code) for c in found if c.auth_name == "EPSG" and not c.deprecated)
    if not codes:
        raise InputError(f"no UTM zone found for ({lon:.4f}, {lat:.4f}); set crs", field="crs")
    return f"EPSG:{codes[0]}"


def bbox_centre_lonlat(bbox: Sequence[float], bbox_crs: str | CRS) -> tuple[float, float]:
    """Longitude and latitude (degrees) of the centre of a bbox given in ``bbox_crs``."""
    minx, miny, maxx, maxy = (float(v) for v in bbox)
    try:
        tx = Transformer.from_crs(CRS.from_user_input(bbox_crs), "EPSG:4326", always_xy=True)
    except CRSError as exc:
        raise InputError(f"invalid bbox CRS {bbox_crs!r}: {exc}", field="region.bbox_crs") from None
    lon, lat = tx.transform((minx + maxx) / 2, (miny + maxy) / 2)
    return float(lon), float(lat)


def polygon_centre_lonlat(polygon_path: str | PathLike[str]) -> tuple[float, float]:
    """Longitude and latitude (degrees) of the centre of a polygon file's bounds."""
    gdf = read_vector(polygon_path, what="region polygon")
    # the refusals every layer gets (LOCAL_CS, metres declared as degrees), then lon/lat
    gdf = to_projected(gdf, "EPSG:3857", polygon_path, "region polygon").to_crs("EPSG:4326")
    minx, miny, maxx, maxy = gdf.total_bounds
    return float((minx + maxx) / 2), float((miny + maxy) / 2)
