"""Stage 1, hazard: the flood extent (the paper's Hazus / FIT level-1 step).

The paper (section "Reference scenario") runs FEMA's Hazus Flood Information Tool (FIT)
at analysis level 1: from the expected flood elevation and the ground elevation it
returns the area affected by the flood as an ESRI shapefile. This module offers both
ways to obtain that extent:

- :func:`read_flood_layer` reads a flood polygon layer (the shapefile Hazus/FIT exports,
  or a GeoPackage / GeoJSON / zipped shapefile);
- :func:`flood_from_dem` computes it as FIT level 1 does: a cell is flooded when its
  ground lies below the water surface **and** it is hydraulically connected to open
  water (the flood source), so an inland hollow below the flood elevation stays dry.

Both return the contract's ``flood`` table: one row per flood polygon, ``geometry``
(Polygon) in the scenario's projected CRS (metres) and ``depth_m_max`` (float64, metres,
NaN = unknown). :func:`flood_from_dem` also returns the open water (``water``), which
the people stage removes from the tracts to get their land area.

References
----------
FEMA, "Hazus Flood Model User Guidance" and "Flood Information Tool (FIT) User Manual",
level 1 analysis (flood depth grid = flood elevation - ground elevation, restricted to
the floodplain connected to the flooding source).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from xml.sax.saxutils import escape

import geopandas as gpd
import numpy as np
import pandas as pd
import rasterio
import rasterio.errors
import rasterio.features
import rasterio.warp
import rasterio.windows
import shapely
from affine import Affine
from pyproj import CRS, Transformer
from scipy import ndimage
from shapely.geometry.base import BaseGeometry

from pipeline import bounds
from pipeline.errors import InputError
from pipeline.ingest._vector import (
    polygons_only,
    projected_crs,
    read_vector,
    require_columns,
    to_projected,
)

#: a file path, or None where no file is concerned
FilePath = str | PathLike[str] | None

__all__ = [
    "FloodResult",
    "read_flood_layer",
    "flood_from_dem",
    "sample_elevation_m",
    "EIGHT_CONNECTIVITY",
]

#: 3x3 structuring element: cells that share an edge **or a corner** are connected
#: (8-connectivity, as water spills diagonally between two cells that touch at a corner).
EIGHT_CONNECTIVITY = np.ones((3, 3), dtype=bool)

#: default upper bound of the working resolution (metres): a 3-arcsecond SRTM tile
#: (about 93 m N-S x 73 m E-W at 37.8 N) is resampled (bilinear) to 30 m cells, which
#: gives a smoother shoreline; a finer DEM keeps its own resolution.
DEFAULT_MAX_RESOLUTION_M = 30.0

#: default margin (metres) read around the region, so water can reach the region
#: through low ground just outside it and the sea touches the grid border.
DEFAULT_MARGIN_M = 2000.0

_METRES_PER_DEGREE = 111_320.0


# --------------------------------------------------------------------------- flood layer


def _empty_flood(crs: CRS) -> gpd.GeoDataFrame:
    return gpd.GeoDataFrame(
        {"depth_m_max": pd.Series([], dtype="float64")},
        geometry=gpd.GeoSeries([], crs=crs),
        crs=crs,
    )


def _explode_polygons(geom: BaseGeometry | None) -> np.ndarray:
    """The Polygon parts of a geometry (empty array if none), as an object array."""
    if geom is None or geom.is_empty:
        return np.array([], dtype=object)
    parts = shapely.get_parts(geom)
    # a GeometryCollection from an intersection may hold lines or points: keep polygons
    nested = []
    for part in parts:
        if part.geom_type == "Polygon":
            nested.append(part)
        elif part.geom_type in ("MultiPolygon", "GeometryCollection"):
            nested.extend(p for p in _explode_polygons(part) if p.geom_type == "Polygon")
    polys = np.array(nested, dtype=object)
    return polys[shapely.area(polys) > 0] if len(polys) else polys


def read_flood_layer(
    path: str | PathLike[str],
    *,
    crs: str | CRS,
    region: BaseGeometry | None = None,
    layer: str | int | None = None,
    depth_column: str | None = None,
    depth_to_m: float = 1.0,
    encoding: str | None = None,
) -> gpd.GeoDataFrame:
    """Read a flood extent layer (a Hazus/FIT level-1 export) as the contract's ``flood``.

    Steps: read (any CRS; shapefile, zipped shapefile, GeoPackage, GeoJSON), keep the
    polygons and repair invalid ones (:func:`shapely.make_valid`), reproject to ``crs``,
    dissolve into one geometry, explode it into its polygons, clip them to ``region``.

    Parameters
    ----------
    path:
        The flood layer.
    crs:
        The scenario's projected CRS (e.g. ``"EPSG:32610"``).
    region:
        Study region in ``crs`` (:func:`pipeline.ingest.region.study_region`); None: no clip.
    layer:
        Layer name or index (GeoPackage).
    depth_column:
        Column holding the flood depth of each input polygon; ``depth_m_max`` of an
        output polygon is the maximum over the input polygons that overlap it. None
        (default): ``depth_m_max`` is null (unknown), as a level-1 extent has no depth.
    depth_to_m:
        Factor converting ``depth_column`` to metres (0.3048 for a depth in feet).

    Returns
    -------
    GeoDataFrame with ``geometry`` (Polygon, ``crs``) and ``depth_m_max`` (float64, m),
    sorted by descending area.

    Raises
    ------
    InputError
        Unreadable file, no CRS, no polygons, missing or non-numeric depth column,
        or a flood that misses the study region entirely.
    """
    target = projected_crs(crs)
    gdf = read_vector(path, layer=layer, encoding=encoding, what="flood layer")
    if depth_column is not None:
        require_columns(gdf, [depth_column], path, "flood layer")
        depth = pd.to_numeric(gdf[depth_column], errors="coerce")
        if depth.isna().all():
            raise InputError(
                "depth column holds no numbers; expected depths (metres x depth_to_m)",
                path=path,
                field=depth_column,
            )
        gdf = gdf.assign(_depth_m=depth.astype("float64") * float(depth_to_m))
    gdf = polygons_only(gdf, path, "flood layer")
    gdf = to_projected(gdf, target, path, "flood layer")
    # repair again: reprojection can make a valid ring self-touch
    gdf = polygons_only(gdf, path, "flood layer")

    dissolved = shapely.union_all(gdf.geometry.to_numpy())
    if region is not None:
        if not dissolved.intersects(region) or dissolved.intersection(region).area <= 0:
            raise InputError(
                f"flood layer misses the study region entirely (flood bounds "
                f"{tuple(round(v) for v in dissolved.bounds)}, region bounds "
                f"{tuple(round(v) for v in region.bounds)}, {target.to_string()})",
                path=path,
                field="geometry",
            )
        dissolved = dissolved.intersection(region)
    polys = _explode_polygons(dissolved)
    if len(polys) == 0:
        raise InputError("flood layer holds no polygon area", path=path, field="geometry")

    depth_m_max = np.full(len(polys), np.nan)
    if depth_column is not None:
        depth_m_max = _max_overlapping_value(
            polys, gdf.geometry.to_numpy(), gdf["_depth_m"].to_numpy(dtype="float64")
        )
    out = gpd.GeoDataFrame(
        {"depth_m_max": depth_m_max.astype("float64")}, geometry=list(polys), crs=target
    )
    return _sort_by_area(out)


def _max_overlapping_value(
    targets: np.ndarray, sources: np.ndarray, values: np.ndarray
) -> np.ndarray:
    """For each target polygon, the max value over source polygons overlapping it (area > 0)."""
    tree = shapely.STRtree(sources)
    t_idx, s_idx = tree.query(targets, predicate="intersects")
    out = np.full(len(targets), np.nan)
    if len(t_idx) == 0:
        return out
    overlap = shapely.area(shapely.intersection(targets[t_idx], sources[s_idx])) > 0
    t_idx, s_idx = t_idx[overlap], s_idx[overlap]
    vals = values[s_idx]
    ok = ~np.isnan(vals)
    series = pd.Series(vals[ok]).groupby(t_idx[ok]).max()
    out[series.index.to_numpy()] = series.to_numpy()
    return out


def _sort_by_area(gdf: gpd.GeoDataFrame) -> gpd.GeoDataFrame:
    """Deterministic order: descending area, then centroid x, y."""
    key = pd.DataFrame(
        {
            "a": -gdf.geometry.area.round(3).to_numpy(),
            "x": gdf.geometry.centroid.x.round(3).to_numpy(),
            "y": gdf.geometry.centroid.y.round(3).to_numpy(),
        }
    )
    order = key.sort_values(["a", "x", "y"], kind="mergesort").index.to_numpy()
    return gdf.iloc[order].reset_index(drop=True)


# --------------------------------------------------------------------------- DEM


@dataclass(frozen=True)
class FloodResult:
    """The outcome of :func:`flood_from_dem`.

    Attributes
    ----------
    flood:
        Contract ``flood`` table: flooded land polygons (in ``crs``, clipped to the
        region), ``depth_m_max`` = max(water surface - ground) over the polygon's cells (m).
    water:
        The open water (flood source: sea/bay cells or the given source polygon), clipped
        to the region; ``geometry`` only. Not flood: it is water already.
    flooded_area_m2:
        Area of ``flood`` (m²).
    flooded_cells:
        Flooded cells whose centre lies in the region.
    region_area_m2, water_area_m2:
        Areas of the region and of ``water`` (m²).
    region_share:
        ``flooded_area_m2 / region_area_m2``.
    land_share:
        ``flooded_area_m2 / (region_area_m2 - water_area_m2)``: the flooded share of land.
    resolution_m:
        Cell size of the working grid (m).
    void_cells:
        DEM voids (nodata) in the working grid, filled by nearest valid neighbour.
    """

    flood: gpd.GeoDataFrame
    water: gpd.GeoDataFrame
    flooded_area_m2: float
    flooded_cells: int
    region_area_m2: float
    water_area_m2: float
    region_share: float
    land_share: float
    resolution_m: float
    void_cells: int
    figures: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class _Grid:
    """A DEM window reprojected to the scenario CRS: north-up, square cells."""

    ground_m: np.ndarray  # float64, NaN = void / outside the DEM
    transform: Affine
    crs: CRS
    resolution_m: float


def _native_resolution_m(src: rasterio.io.DatasetReader, lat_deg: float) -> float:
    """Native cell size in metres (the larger side; degrees converted at ``lat_deg``)."""
    xres, yres = abs(src.transform.a), abs(src.transform.e)
    if src.crs.is_geographic:
        return max(yres * _METRES_PER_DEGREE, xres * _METRES_PER_DEGREE * math.cos(math.radians(lat_deg)))
    factor = src.crs.linear_units_factor[1] if src.crs.linear_units_factor else 1.0
    return max(xres, yres) * factor


#: SRTM ``.hgt`` tiles by file size: cells per side (3 and 1 arc-second), big-endian int16
SRTM_SIDES: dict[int, int] = {1201 * 1201 * 2: 1201, 3601 * 3601 * 2: 3601}
#: an SRTM tile name: its south-west corner, e.g. N37W123 (lat 37..38 N, lon 123..122 W)
SRTM_TILE = re.compile(r"([NS])(\d{2})([EW])(\d{3})", re.IGNORECASE)
SRTM_NODATA = -32768


def srtm_tile_corner(tile: str) -> tuple[int, int]:
    """(west longitude, south latitude) in whole degrees of an SRTM tile name like ``N37W123``."""
    m = SRTM_TILE.fullmatch(tile.strip())
    if m is None:
        raise InputError(f"not an SRTM tile name {tile!r}; expected e.g. N37W123", field="hazard.dem_tile")
    lat = int(m.group(2)) * (1 if m.group(1).upper() == "N" else -1)
    lon = int(m.group(4)) * (1 if m.group(3).upper() == "E" else -1)
    return lon, lat


def srtm_vrt(path: str | PathLike[str], tile: str, side: int) -> str:
    """A GDAL VRT reading a raw SRTM tile by content: ``side`` x ``side`` big-endian int16,
    row 0 the north edge, cell centres on whole multiples of 1/(side-1) degree (so the grid
    reaches half a cell beyond the tile, as GDAL's SRTMHGT driver reads it), EPSG:4326,
    nodata -32768."""
    west, south = srtm_tile_corner(tile)
    step = 1.0 / (side - 1)
    src = escape(str(Path(path).resolve()))
    return (
        f'<VRTDataset rasterXSize="{side}" rasterYSize="{side}"><SRS>EPSG:4326</SRS>'
        f"<GeoTransform>{west - step / 2!r}, {step!r}, 0, {south + 1 + step / 2!r}, 0, {-step!r}</GeoTransform>"
        '<VRTRasterBand dataType="Int16" band="1" subClass="VRTRawRasterBand">'
        f"<NoDataValue>{SRTM_NODATA}</NoDataValue>"
        f'<SourceFilename relativetoVRT="0">{src}</SourceFilename>'
        f"<ImageOffset>0</ImageOffset><PixelOffset>2</PixelOffset><LineOffset>{2 * side}</LineOffset>"
        "<ByteOrder>MSB</ByteOrder></VRTRasterBand></VRTDataset>"
    )


def _srtm_by_content(path: Path, what: str, dem_tile: str | None) -> str | None:
    """The VRT of an SRTM tile GDAL did not recognise by name (None: not SRTM-sized)."""
    side = SRTM_SIDES.get(path.stat().st_size) if path.is_file() else None
    if side is None:
        return None
    m = SRTM_TILE.search(path.name)
    tile = dem_tile or (m.group(0) if m else None)
    if tile is None:
        raise InputError(
            f"{what} has the size of an SRTM .hgt tile ({side} x {side} big-endian int16) but GDAL reads a tile's "
            "place from its name: name it after its south-west corner (N37W123.hgt) or set "
            'hazard.dem_tile = "N37W123"',
            path=path,
            field="hazard.dem_tile",
        )
    return srtm_vrt(path, tile, side)


def _open_raster(path: str | PathLike[str], what: str, dem_tile: str | None = None) -> rasterio.io.DatasetReader:
    """Open a raster (GeoTIFF, SRTM .hgt by name, or by content: :func:`_srtm_by_content`)."""
    if not Path(path).exists():
        raise InputError(f"{what} file not found", path=path)
    try:
        src = rasterio.open(path)
    except Exception as exc:  # rasterio.errors.RasterioIOError on a corrupt file
        vrt = _srtm_by_content(Path(path), what, dem_tile)
        if vrt is None:
            raise InputError(f"cannot read {what} as a raster (GeoTIFF, SRTM .hgt): {exc}", path=path) from None
        src = rasterio.open(vrt)
    if src.crs is None:
        src.close()
        raise InputError(f"{what} has no coordinate reference system", path=path)
    return src


def _grid_bounds(region: BaseGeometry, margin_m: float, res: float) -> tuple[float, float, float, float]:
    minx, miny, maxx, maxy = region.bounds
    return (
        math.floor((minx - margin_m) / res) * res,
        math.floor((miny - margin_m) / res) * res,
        math.ceil((maxx + margin_m) / res) * res,
        math.ceil((maxy + margin_m) / res) * res,
    )


def _check_covers(src: rasterio.io.DatasetReader, region: BaseGeometry, crs: CRS, path: FilePath, what: str) -> None:
    """The region (its bounds in the raster's CRS) must lie inside the raster, within half a cell."""
    rb = rasterio.warp.transform_bounds(crs, src.crs, *region.bounds, densify_pts=21)
    sb = src.bounds
    tol_x, tol_y = abs(src.transform.a) / 2, abs(src.transform.e) / 2
    if rb[0] < sb.left - tol_x or rb[2] > sb.right + tol_x or rb[1] < sb.bottom - tol_y or rb[3] > sb.top + tol_y:
        raise InputError(
            f"{what} does not cover the study region: raster bounds "
            f"{tuple(round(v, 5) for v in sb)}, region bounds {tuple(round(v, 5) for v in rb)} "
            f"(in the raster's CRS {src.crs.to_string()})",
            path=path,
            field="extent",
        )


def _new_grid(
    src: rasterio.io.DatasetReader, region: BaseGeometry, crs: CRS, margin_m: float, resolution_m: float | None,
    path: FilePath, what: str,
) -> tuple[float, int, int, Affine]:
    """Cell size, height, width and transform of the working grid over region + margin.

    Cell size: ``resolution_m``, else the raster's own, at most :data:`DEFAULT_MAX_RESOLUTION_M`.
    Refused above :data:`pipeline.bounds.MAX_RASTER_CELLS` cells (a DEM far finer than needed).
    """
    to_src = Transformer.from_crs(crs, src.crs, always_xy=True)
    lat = to_src.transform(*region.centroid.coords[0])[1] if src.crs.is_geographic else 0.0
    native = _native_resolution_m(src, lat)
    res = float(resolution_m) if resolution_m is not None else min(native, DEFAULT_MAX_RESOLUTION_M)
    if not res > 0:
        raise InputError(f"resolution_m must be > 0, got {resolution_m}", field="resolution_m")
    gb = _grid_bounds(region, margin_m, res)
    width = int(round((gb[2] - gb[0]) / res))
    height = int(round((gb[3] - gb[1]) / res))
    bounds.within_limit(
        float(width) * height, bounds.MAX_RASTER_CELLS,
        what=f"{what} working grid of {width:,} x {height:,} cells of {res:g} m over the region + {margin_m:g} m",
        limit_name="MAX_RASTER_CELLS", path=path, field="hazard.resolution_m",
        hint="set hazard.resolution_m coarser",
    )
    return res, height, width, Affine(res, 0.0, gb[0], 0.0, -res, gb[3])


def _source_window(
    src: rasterio.io.DatasetReader, grid_bounds: tuple[float, float, float, float], crs: CRS, path: FilePath, what: str,
) -> rasterio.windows.Window:
    """The raster window covering the grid (plus one cell for bilinear), size-checked before reading."""
    wb = rasterio.warp.transform_bounds(crs, src.crs, *grid_bounds, densify_pts=21)
    window = rasterio.windows.from_bounds(*wb, transform=src.transform)
    window = window.round_offsets(op="floor").round_lengths(op="ceil")
    window = rasterio.windows.Window(window.col_off - 1, window.row_off - 1, window.width + 2, window.height + 2)
    window = window.intersection(rasterio.windows.Window(0, 0, src.width, src.height))
    bounds.within_limit(
        float(window.width) * window.height, bounds.MAX_RASTER_CELLS,
        what=f"{what} cells to read over the region ({int(window.width):,} x {int(window.height):,} of a "
             f"{src.width:,} x {src.height:,} raster)",
        limit_name="MAX_RASTER_CELLS", path=path, field="band 1",
        hint="resample the raster coarser (e.g. gdalwarp -tr 10 10)",
    )
    return window


def _read_to_grid(
    path: str | PathLike[str],
    *,
    crs: CRS,
    region: BaseGeometry,
    margin_m: float,
    resolution_m: float | None,
    what: str,
    grid: _Grid | None = None,
    dem_tile: str | None = None,
) -> _Grid:
    """Read the window of a raster covering ``region`` + margin and warp it to ``crs``.

    Only that window is read (not the whole tile). Resampling is bilinear; nodata stays
    NaN. If ``grid`` is given the raster is warped onto that grid instead.
    """
    with _open_raster(path, what, dem_tile) as src:
        _check_covers(src, region, crs, path, what)
        if grid is None:
            res, height, width, transform = _new_grid(src, region, crs, margin_m, resolution_m, path, what)
        else:
            res, (height, width), transform = grid.resolution_m, grid.ground_m.shape, grid.transform
        gb = rasterio.transform.array_bounds(height, width, transform)
        window = _source_window(src, (gb[0], gb[1], gb[2], gb[3]), crs, path, what)
        try:
            data = src.read(1, window=window, masked=True)
        except rasterio.errors.RasterioError as exc:  # truncated or corrupt pixel data
            raise InputError(
                f"{what} pixel data unreadable (truncated or corrupt file): {exc}", path=path, field="band 1"
            ) from None
        source = np.ma.filled(data.astype("float64"), np.nan)
        dest = np.full((height, width), np.nan, dtype="float64")
        rasterio.warp.reproject(
            source,
            dest,
            src_transform=src.window_transform(window),
            src_crs=src.crs,
            src_nodata=np.nan,
            dst_transform=transform,
            dst_crs=crs,
            dst_nodata=np.nan,
            resampling=rasterio.warp.Resampling.bilinear,
        )
    return _Grid(ground_m=dest, transform=transform, crs=crs, resolution_m=res)


def fill_voids_nearest(
    ground_m: np.ndarray, *, path: str | PathLike[str] | None = None
) -> tuple[np.ndarray, int]:
    """Fill NaN cells (DEM voids) with the value of the nearest valid cell (Euclidean).

    This is how voids are treated before the connectivity test: a void takes the ground
    height of its nearest measured neighbour, so a void inside a low band is low (it
    does not cut the band's connection to the sea) and a void inside a ridge is high (it
    does not open a path through the ridge into a hollow behind it). A void that spans
    an entire barrier is split between its two sides, which is the best one can do
    without data. Returns the filled array and the number of voids.
    """
    void = np.isnan(ground_m)
    n_void = int(void.sum())
    if n_void == 0:
        return ground_m, 0
    if n_void == void.size:
        raise InputError(
            "DEM holds no valid elevation over the study region (every cell is nodata or NaN)",
            path=path,
            field="elevation",
        )
    idx = ndimage.distance_transform_edt(void, return_distances=False, return_indices=True)
    return ground_m[tuple(idx)], n_void


def sea_mask(ground_m: np.ndarray, sea_level_m: float = 0.0) -> np.ndarray:
    """Open water: cells with ground <= ``sea_level_m`` connected to the grid border.

    Connectivity is 8-connectivity (:data:`EIGHT_CONNECTIVITY`). A DEM stores the sea
    (and the bay) as its surface height, 0 m for SRTM, and the working grid extends
    ``margin_m`` beyond the region, so the sea reaches the border; a low inland basin
    (not touching the border) is not sea.
    """
    low = ground_m <= sea_level_m
    labels, _ = ndimage.label(low, structure=EIGHT_CONNECTIVITY)
    border = np.concatenate([labels[0, :], labels[-1, :], labels[:, 0], labels[:, -1]])
    border_labels = np.unique(border[border > 0])
    return np.isin(labels, border_labels)


def connected_flood_mask(
    ground_m: np.ndarray, water_surface_m: np.ndarray | float, source: np.ndarray
) -> np.ndarray:
    """FIT level 1: cells with ground < water surface that connect to the flood source.

    A cell floods when ``ground_m < water_surface_m`` and it is joined to a ``source``
    (open water) cell by a chain of such cells, 8-connectivity. The source cells
    themselves are not returned (they are water, not flood). NaN water surface: no water.
    """
    ws = np.broadcast_to(np.asarray(water_surface_m, dtype="float64"), ground_m.shape)
    with np.errstate(invalid="ignore"):
        below = ground_m < ws
    wet = below | source
    labels, _ = ndimage.label(wet, structure=EIGHT_CONNECTIVITY)
    reached = np.unique(labels[source & (labels > 0)])
    return np.isin(labels, reached) & ~source & below


def _polygons_of_mask(mask: np.ndarray, transform: Affine) -> BaseGeometry | None:
    """Union of the cells of a boolean mask, as one (Multi)Polygon (None if empty)."""
    if not mask.any():
        return None
    shapes = rasterio.features.shapes(
        mask.astype("uint8"), mask=mask, transform=transform, connectivity=8
    )
    geoms = [shapely.geometry.shape(geom) for geom, _ in shapes]
    return shapely.make_valid(shapely.union_all(geoms))


def flood_from_dem(
    dem_path: str | PathLike[str],
    *,
    crs: str | CRS,
    region: BaseGeometry,
    flood_elevation_m: float | None = None,
    water_surface_path: str | PathLike[str] | None = None,
    sea_level_m: float = 0.0,
    source_polygon: BaseGeometry | None = None,
    resolution_m: float | None = None,
    margin_m: float = DEFAULT_MARGIN_M,
    dem_tile: str | None = None,
) -> FloodResult:
    """The flood extent from a DEM, as Hazus FIT level 1 computes it.

    flooded(c) = ground(c) < W(c)  and  c is 8-connected to open water through such cells,

    with W the water surface (a constant ``flood_elevation_m`` or a raster
    ``water_surface_path``, metres, same vertical datum as the DEM) and open water the
    flood source: the sea/bay (:func:`sea_mask`: ground <= ``sea_level_m`` connected to
    the grid border) or, if given, ``source_polygon``. An inland hollow below W that no
    chain of low cells joins to open water is not flooded.

    The DEM (GeoTIFF in any CRS, or SRTM ``.hgt``, EPSG:4326) is read only on the window
    covering the region plus ``margin_m`` and warped (bilinear) to ``crs`` on square
    cells of ``resolution_m`` (default: the DEM's own resolution, at most 30 m; a
    3-arcsecond SRTM tile is resampled to 30 m). Voids (nodata) are filled by the
    nearest valid cell before the connectivity test (:func:`fill_voids_nearest`); so
    are the cells of the working grid that fall outside the DEM (the DEM must cover the
    region itself, the margin may run off it).

    Parameters
    ----------
    dem_path:
        Ground elevation raster (metres).
    crs:
        The scenario's projected CRS.
    region:
        Study region polygon in ``crs``.
    flood_elevation_m, water_surface_path:
        Exactly one: the flood (water-surface) elevation in metres, or a raster of it.
    sea_level_m:
        Ground at or below this (connected to the border) is open water.
    source_polygon:
        Open water given as a polygon in ``crs`` instead of the sea rule.
    resolution_m, margin_m:
        Working-grid cell size and margin read around the region (m).
    dem_tile:
        For an SRTM ``.hgt`` not named after its tile: the tile (``"N37W123"``, its
        south-west corner); read by content (:func:`srtm_vrt`).

    Returns
    -------
    FloodResult
        ``flood`` (contract table), ``water`` and figures.

    Raises
    ------
    InputError
        Missing/unreadable DEM, a DEM that does not cover the region, neither or both of
        ``flood_elevation_m``/``water_surface_path``.
    """
    target = projected_crs(crs)
    _check_flood_inputs(flood_elevation_m, water_surface_path, region)
    # rule 1: the ground, on a square grid in the scenario CRS, voids filled
    grid = _read_to_grid(
        dem_path, crs=target, region=region, margin_m=margin_m, resolution_m=resolution_m, what="DEM",
        dem_tile=dem_tile,
    )
    ground_m, void_cells = fill_voids_nearest(grid.ground_m, path=dem_path)
    # rule 2: the water surface W (a constant, or a raster on the same grid)
    water_surface_m = _water_surface(flood_elevation_m, water_surface_path, grid, region, margin_m)
    # rule 3: the flood source (open water)
    source = _flood_source(ground_m, grid, sea_level_m, source_polygon)
    _refuse_all_flooded(ground_m, water_surface_m, flood_elevation_m, dem_path)
    # rule 4: ground below W and connected to the source; depth W - ground
    flooded = connected_flood_mask(ground_m, water_surface_m, source)
    depth_m = np.where(flooded, np.broadcast_to(water_surface_m, ground_m.shape) - ground_m, np.nan)
    # rule 5: cells -> polygons clipped to the region (the contract's flood table), and the water
    flood = _flood_polygons(flooded, depth_m, grid.transform, region, target)
    water = _water_polygons(source, grid.transform, region, target)
    return _flood_result(flood, water, flooded, grid, region, void_cells)


def _check_flood_inputs(
    flood_elevation_m: float | None, water_surface_path: FilePath, region: BaseGeometry | None
) -> None:
    if (flood_elevation_m is None) == (water_surface_path is None):
        raise InputError(
            "give exactly one of flood_elevation_m or water_surface_path",
            field="flood_elevation_m",
        )
    if flood_elevation_m is not None and not np.isfinite(flood_elevation_m):
        raise InputError(f"flood_elevation_m must be finite, got {flood_elevation_m}", field="flood_elevation_m")
    if region is None or region.is_empty or region.area <= 0:
        raise InputError("study region is empty", field="region")


def _water_surface(
    flood_elevation_m: float | None, water_surface_path: str | PathLike[str] | None, grid: _Grid,
    region: BaseGeometry, margin_m: float,
) -> np.ndarray | float:
    """W(c): the constant flood elevation, or the water-surface raster warped onto the DEM's grid."""
    if water_surface_path is None:
        assert flood_elevation_m is not None  # one of the two, checked before
        return float(flood_elevation_m)
    ws_grid = _read_to_grid(
        water_surface_path, crs=grid.crs, region=region, margin_m=margin_m, resolution_m=None,
        what="water surface raster", grid=grid,
    )
    return ws_grid.ground_m


def _flood_source(
    ground_m: np.ndarray, grid: _Grid, sea_level_m: float, source_polygon: BaseGeometry | None
) -> np.ndarray:
    """Open water: the rasterised ``source_polygon`` (its touched cells if it is thinner than a
    cell), else the sea (:func:`sea_mask`)."""
    if source_polygon is None:
        return sea_mask(ground_m, sea_level_m)
    for all_touched in (False, True):
        source = rasterio.features.rasterize(
            [source_polygon], out_shape=ground_m.shape, transform=grid.transform, dtype="uint8",
            all_touched=all_touched,
        ).astype(bool)
        if source.any():
            return source
    raise InputError("source_polygon lies outside the DEM working grid", field="source_polygon")


def _refuse_all_flooded(
    ground_m: np.ndarray, water_surface_m: np.ndarray | float, flood_elevation_m: float | None, dem_path: FilePath
) -> None:
    """A water surface above every cell is a unit slip (mm, feet) or the wrong datum: refuse it."""
    if not np.all(ground_m < water_surface_m):
        return
    what = (f"flood_elevation_m = {flood_elevation_m:g} m" if flood_elevation_m is not None
            else "the water surface raster")
    raise InputError(
        f"{what} is above the highest ground of the DEM around the region "
        f"({float(np.max(ground_m)):.1f} m): everything would flood; check the unit "
        "(metres, same vertical datum as the DEM)",
        path=dem_path,
        field="flood_elevation_m",
    )


def _flood_polygons(
    flooded: np.ndarray, depth_m: np.ndarray, transform: Affine, region: BaseGeometry, target: CRS
) -> gpd.GeoDataFrame:
    """The flooded cells as polygons clipped to the region, each with its deepest cell (``depth_m_max``)."""
    flood_geom = _polygons_of_mask(flooded, transform)
    polys = _explode_polygons(None if flood_geom is None else flood_geom.intersection(region))
    if not len(polys):
        return _empty_flood(target)
    ids = rasterio.features.rasterize(
        [(p, i + 1) for i, p in enumerate(polys)], out_shape=flooded.shape, transform=transform, dtype="int32",
        all_touched=True,
    )
    depth_for_max = np.where(flooded, depth_m, -np.inf)
    depth_m_max = np.asarray(
        ndimage.maximum(depth_for_max, labels=ids, index=np.arange(1, len(polys) + 1)), dtype="float64"
    )
    depth_m_max[~np.isfinite(depth_m_max)] = np.nan
    return _sort_by_area(gpd.GeoDataFrame({"depth_m_max": depth_m_max}, geometry=list(polys), crs=target))


def _water_polygons(source: np.ndarray, transform: Affine, region: BaseGeometry, target: CRS) -> gpd.GeoDataFrame:
    """The open water as polygons clipped to the region (geometry only)."""
    water_geom = _polygons_of_mask(source, transform)
    water_polys = _explode_polygons(None if water_geom is None else water_geom.intersection(region))
    if not len(water_polys):
        return gpd.GeoDataFrame(geometry=gpd.GeoSeries([], crs=target), crs=target)
    return _sort_by_area(gpd.GeoDataFrame(geometry=list(water_polys), crs=target))


def _flood_result(
    flood: gpd.GeoDataFrame, water: gpd.GeoDataFrame, flooded: np.ndarray, grid: _Grid, region: BaseGeometry,
    void_cells: int,
) -> FloodResult:
    """The :class:`FloodResult` and its figures (areas, shares of region and land)."""
    in_region = rasterio.features.rasterize(
        [region], out_shape=flooded.shape, transform=grid.transform, dtype="uint8"
    ).astype(bool)
    flooded_area = float(flood.geometry.area.sum())
    water_area = float(water.geometry.area.sum())
    region_area = float(region.area)
    land_area = region_area - water_area
    flooded_cells = int((flooded & in_region).sum())
    figures = {
        "flooded_area_m2": flooded_area,
        "flooded_cells": float(flooded_cells),
        "region_area_m2": region_area,
        "water_area_m2": water_area,
        "region_share": flooded_area / region_area,
        "land_share": flooded_area / land_area if land_area > 0 else 0.0,
        "resolution_m": grid.resolution_m,
        "void_cells": float(void_cells),
        "flood_polygons": float(len(flood)),
        "depth_m_max": float(np.nanmax(flood["depth_m_max"])) if len(flood) else 0.0,
    }
    return FloodResult(
        flood=flood,
        water=water,
        flooded_area_m2=flooded_area,
        flooded_cells=flooded_cells,
        region_area_m2=region_area,
        water_area_m2=water_area,
        region_share=figures["region_share"],
        land_share=figures["land_share"],
        resolution_m=grid.resolution_m,
        void_cells=void_cells,
        figures=figures,
    )


def sample_elevation_m(
    dem_path: str | PathLike[str], x_m: np.ndarray, y_m: np.ndarray, crs: str | CRS, dem_tile: str | None = None
) -> np.ndarray:
    """Ground elevation (m) of the DEM at points ``(x_m, y_m)`` given in ``crs``.

    Nearest-cell value (no interpolation) read from the one window that covers the
    points; NaN for a point outside the DEM or on a void (nodata).
    """
    target = CRS.from_user_input(crs)
    x = np.atleast_1d(np.asarray(x_m, dtype="float64"))
    y = np.atleast_1d(np.asarray(y_m, dtype="float64"))
    if x.shape != y.shape:
        raise InputError(f"x_m and y_m differ in shape: {x.shape} vs {y.shape}", field="x_m,y_m")
    out = np.full(x.shape, np.nan)
    if x.size == 0:
        return out
    with _open_raster(dem_path, "DEM", dem_tile) as src:
        tx = Transformer.from_crs(target, src.crs, always_xy=True)
        sx, sy = tx.transform(x, y)
        inv = ~src.transform
        sx, sy = np.asarray(sx), np.asarray(sy)
        col_f = inv.a * sx + inv.b * sy + inv.c
        row_f = inv.d * sx + inv.e * sy + inv.f
        ok = np.isfinite(col_f) & np.isfinite(row_f)
        col = np.full(x.shape, -1, dtype="int64")
        row = np.full(x.shape, -1, dtype="int64")
        col[ok] = np.floor(col_f[ok]).astype("int64")
        row[ok] = np.floor(row_f[ok]).astype("int64")
        inside = ok & (col >= 0) & (col < src.width) & (row >= 0) & (row < src.height)
        if not inside.any():
            return out
        c0, c1 = int(col[inside].min()), int(col[inside].max())
        r0, r1 = int(row[inside].min()), int(row[inside].max())
        window = rasterio.windows.Window(c0, r0, c1 - c0 + 1, r1 - r0 + 1)
        data = np.ma.filled(src.read(1, window=window, masked=True).astype("float64"), np.nan)
        out[inside] = data[row[inside] - r0, col[inside] - c0]
    return out
