"""The embedded synthetic coastal city, written as real-format input files.

The project's default scenario must run on a fresh machine with no download, so it
generates its own city, deterministically from a seed, and writes it in the SAME
formats as the real San Francisco inputs (see ``../shared/data/README.md``); the
pipeline then ingests it through its ordinary loaders:

==================  =====================================================================
``dem.tif``         GeoTIFF float32, EPSG:32610 (UTM 10N, metres), 30 m cells, nodata
                    -9999 (a few small voids on land, as SRTM has), sea = 0 m (as SRTM)
``tracts.gpkg``     layer ``tracts``: census-tract-like polygons tiling the land, column
                    ``GEOID`` (11-digit text), stored in EPSG:4326 like TIGER
``population.csv``  ``GEOID`` (text), ``P001001`` (int): one row per tract (every row
                    joins: the project's own data raises no join warning)
``roads.osm``       OSM XML 0.6 (lon/lat): drivable arterials and local streets, plus a few
                    non-drivable ways (footway, cycleway, railway) the loader must drop
``city.json``       metadata: seed, scale, CRS, bbox, counts (sorted keys, no timestamps)
==================  =====================================================================

The city is shaped like the paper's San Francisco case (Malandrino et al., "Planning
UAV Activities for Efficient User Coverage in Disaster Areas", section "Reference
scenario"): a bay along the east and north sides, a low band (0-4 m) along the shore
with a low creek valley reaching inland, hills up to ~230 m inland, and one inland
hollow below the flood elevation that is NOT connected to the sea (a FIT level-1 flood
analysis must not flood it). With a 3 m flood elevation about 20 % of the land floods,
and the population is calibrated so that about 170,000 people (area-weighted) live in
the flooded part at ``scale=1`` (the paper's 172,000); people scale with area.

All shapes are defined in "scale-1 metres" ``(X, Y)`` measured from the city's
south-west corner, so a smaller ``scale`` gives the same city shrunk (a linear factor on
the extent: the land area, the number of road links and the population all scale with
``scale**2``). Cell size (30 m) and street spacing stay in real metres.

Same ``seed`` and ``scale`` give byte-identical files: only ``numpy.random.default_rng``
is used, coordinates are written with a fixed number of decimals, GDAL writes no
timestamps (GeoTIFF: no ``TIFFTAG_DATETIME``; GeoPackage: ``OGR_CURRENT_DATE`` fixed).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import geopandas as gpd
import numpy as np
import pyogrio
import rasterio
import rasterio.features
import shapely
from pyproj import Transformer
from rasterio.crs import CRS
from rasterio.transform import Affine
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pipeline.errors import ConfigError, InputError

# --------------------------------------------------------------------------------------
# Fixed layout constants
# --------------------------------------------------------------------------------------

#: Projected CRS of the DEM and of every metric computation (UTM zone 10N, metres).
CRS_EPSG = 32610
#: CRS the tracts are stored in (lon/lat, like TIGER / GeoJSON).
TRACTS_EPSG = 4326
#: South-west corner of the city in EPSG:32610 metres (lon/lat ~ -122.54, 37.68).
ORIGIN_X_M = 540_500.0
ORIGIN_Y_M = 4_170_500.0
#: Extent at ``scale=1`` (incl. the bay), metres.
EXTENT_X_M = 8_000.0
EXTENT_Y_M = 7_000.0
#: DEM cell size, metres (SRTM 1 arc-second is ~30 m).
CELL_M = 30.0
#: DEM nodata value.
NODATA = -9999.0
#: Flood elevation the population is calibrated for, metres.
FLOOD_ELEVATION_M = 3.0
#: Area-weighted population of the flooded part at ``scale=1`` (paper: 172,000).
TARGET_FLOODED_POPULATION = 170_000.0
#: Fake state + county FIPS prefix of the tract GEOIDs (06 = California, 999 unused).
GEOID_PREFIX = "06999"
#: Version of the files' layout, in city.json: a city of another version is regenerated
#: (2: no population row without a tract).
CITY_VERSION = 2
#: Street spacing (real metres): between parallel "streets" (rows) and "avenues" (cols).
ROW_SPACING_M = 80.0
COL_SPACING_M = 110.0
#: Rotation of the street grid, degrees counter-clockwise from east.
GRID_ANGLE_DEG = 8.0
#: Date GDAL writes into the GeoPackage ``gpkg_contents.last_change`` (fixed: no clock).
GPKG_FIXED_DATE = "2000-01-01T00:00:00Z"
#: Decimals of the lon/lat written (1e-7 deg ~ 1 cm), fixed so bytes are stable.
LONLAT_DECIMALS = 7

#: Inland hollow (scale-1 metres): centre, radius and floor elevation.
HOLLOW_XY = (3_600.0, 4_300.0)
HOLLOW_RADIUS = 450.0
HOLLOW_FLOOR_M = 1.5

FILE_NAMES = {
    "dem": "dem.tif",
    "tracts": "tracts.gpkg",
    "population": "population.csv",
    "roads": "roads.osm",
    "metadata": "city.json",
}

#: ``highway`` values written for drivable ways (the rest are not drivable).
DRIVABLE_HIGHWAYS = ("primary", "secondary", "tertiary", "residential")


@dataclass(frozen=True)
class CityFiles:
    """The files :func:`generate_city` wrote and a few summary numbers.

    Attributes
    ----------
    out_dir, dem, tracts, population, roads, metadata:
        The directory and the five files in it.
    seed, scale:
        What the city was generated from.
    n_tracts:
        Tracts (one population row each).
    population_total:
        Sum of ``P001001``.
    flooded_population:
        Area-weighted population of the land flooded at 3 m: Σ_t P_t · (flooded land
        cells of t / land cells of t).
    flooded_land_fraction:
        Share of land cells (elevation > 0 or nodata) flooded at 3 m.
    land_area_km2:
        Land area (cells that are not sea), km².
    n_nodes, n_ways:
        OSM nodes and ways written (all, incl. the non-drivable ones).
    n_directed_links:
        Directed drivable links (a two-way node-to-node segment counts 2, a one-way 1).
    """

    out_dir: Path
    dem: Path
    tracts: Path
    population: Path
    roads: Path
    metadata: Path
    seed: int
    scale: float
    n_tracts: int
    population_total: int
    flooded_population: float
    flooded_land_fraction: float
    land_area_km2: float
    n_nodes: int
    n_ways: int
    n_directed_links: int

    def summary(self) -> dict[str, Any]:
        """A JSON-serialisable dict of what was written (paths as strings)."""
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(self).items()}


# --------------------------------------------------------------------------------------
# Terrain (pure functions of scale-1 coordinates X, Y in metres)
# --------------------------------------------------------------------------------------


def shoreline_east_x(Y: np.ndarray) -> np.ndarray:
    """X (scale-1 m) of the east bay shore at height Y: land lies west of it."""
    return 5_900.0 + 250.0 * np.sin(2 * np.pi * Y / 3_100.0) + 120.0 * np.sin(2 * np.pi * Y / 1_300.0 + 1.0)


def shoreline_north_y(X: np.ndarray) -> np.ndarray:
    """Y (scale-1 m) of the north bay shore at abscissa X: land lies south of it."""
    return 5_800.0 + 200.0 * np.sin(2 * np.pi * X / 2_700.0 + 0.5) + 100.0 * np.sin(2 * np.pi * X / 1_100.0)


def inland_distance(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Approximate distance inland from the bay shore d(X, Y), scale-1 m (< 0 in the bay)."""
    return np.minimum(shoreline_east_x(Y) - X, shoreline_north_y(X) - Y)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def base_elevation_m(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Noise-free land elevation (m) before the creek and hollow, NaN in the bay.

    Low band: 0.8 m at the shore rising to 3 m at d = 600 m; inland the ground rises
    faster to a ~45 m plateau, and three hills (up to ~230 m, like Twin Peaks' 251 m)
    stand on it.
    """
    d = inland_distance(X, Y)
    low = 0.8 + 2.2 * np.clip(d, 0.0, None) / 600.0
    rise = 45.0 * (1.0 - np.exp(-np.clip(d - 600.0, 0.0, None) / 1_500.0))
    hills = (
        215.0 * np.exp(-((X - 2_200.0) ** 2 + (Y - 2_600.0) ** 2) / (2 * 900.0**2))
        + 140.0 * np.exp(-((X - 1_100.0) ** 2 + (Y - 4_900.0) ** 2) / (2 * 700.0**2))
        + 120.0 * np.exp(-((X - 3_900.0) ** 2 + (Y - 1_000.0) ** 2) / (2 * 800.0**2))
    )
    elev = low + rise + hills * _smoothstep((d - 600.0) / 900.0)
    return np.where(d > 0.0, elev, np.nan)


def creek_floor_m(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Elevation (m) of the low creek valley running west from the east shore.

    Centre line Y_c(X) = 2000 + 200 sin(X / 700); the floor rises from 0.8 m at the
    shore to 3 m about 2.2 km inland; the banks rise with the square of the distance
    from the centre line (half-width ~150 m at 3 m of rise). Large where far away.
    """
    yc = 2_000.0 + 200.0 * np.sin(X / 700.0)
    along = np.clip(shoreline_east_x(Y) - X, 0.0, None)
    floor = 0.8 + 2.2 * along / 2_200.0
    return floor + 3.0 * ((Y - yc) / 150.0) ** 2


def hollow_mask_scale1(X: np.ndarray, Y: np.ndarray, radius: float = HOLLOW_RADIUS) -> np.ndarray:
    """True within ``radius`` (scale-1 m) of the inland hollow's centre."""
    return np.hypot(X - HOLLOW_XY[0], Y - HOLLOW_XY[1]) < radius


def fit_level1_flood(elev_m: np.ndarray, flood_elevation_m: float, nodata: float = NODATA) -> np.ndarray:
    """FIT level-1 flooded land cells: ground below the flood elevation, connected to the sea.

    Open water = cells with elevation <= 0 m (SRTM sea) connected (4-neighbour) to the
    raster edge; flooded land = cells with 0 < elevation < ``flood_elevation_m`` in a
    4-connected component of ``elevation < flood_elevation_m`` that contains open water.
    Nodata cells are never flooded. Returns a bool array of land cells only.
    """
    valid = elev_m != nodata
    water_or_low = valid & (elev_m < flood_elevation_m)
    labels, _ = ndimage.label(water_or_low)
    sea = valid & (elev_m <= 0.0)
    sea_labels, _ = ndimage.label(sea)
    edge = np.zeros_like(sea)
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
    open_sea = np.isin(sea_labels, np.unique(sea_labels[edge & sea]))
    wet = np.isin(labels, np.unique(labels[open_sea & (labels > 0)]))
    return wet & valid & (elev_m > 0.0)


@dataclass(frozen=True)
class Dem:
    """The generated DEM: elevation (float32, nodata -9999, sea 0) and its grid."""

    elevation_m: np.ndarray
    transform: Affine
    X: np.ndarray  # scale-1 metres of each cell centre (same shape)
    Y: np.ndarray
    hollow: np.ndarray  # bool: cells of the inland hollow below the flood elevation


def synthetic_dem(seed: int, scale: float) -> Dem:
    """Generate the DEM (float32, 30 m cells, EPSG:32610) of the city.

    Terrain = :func:`base_elevation_m`, carved by the creek (:func:`creek_floor_m`),
    plus smooth noise (±0.15 m in the low band, more on the hills); isolated pockets
    below 3 m that noise may create are raised to 3.2 m so that the ONLY low area not
    connected to the sea is the inland hollow (a bowl, floor 1.5 m, rim > 10 m).
    Sea = 0 m exactly; land >= 0.3 m; three small nodata voids on high ground.
    """
    rng = np.random.default_rng((seed, 1))
    ncols = int(np.ceil(EXTENT_X_M * scale / CELL_M))
    nrows = int(np.ceil(EXTENT_Y_M * scale / CELL_M))
    top = ORIGIN_Y_M + nrows * CELL_M
    transform = Affine(CELL_M, 0.0, ORIGIN_X_M, 0.0, -CELL_M, top)
    cols, rows = np.meshgrid(np.arange(ncols), np.arange(nrows))
    x_m = ORIGIN_X_M + (cols + 0.5) * CELL_M
    y_m = top - (rows + 0.5) * CELL_M
    X = (x_m - ORIGIN_X_M) / scale
    Y = (y_m - ORIGIN_Y_M) / scale

    base = base_elevation_m(X, Y)
    land = np.isfinite(base)
    elev = np.where(land, np.minimum(base, creek_floor_m(X, Y)), 0.0)
    noise = ndimage.gaussian_filter(rng.standard_normal(elev.shape), sigma=3.0, mode="reflect")
    noise /= max(float(noise.std()), 1e-12)
    elev = np.where(land, elev + noise * (0.15 + 0.04 * np.nan_to_num(base)), 0.0)
    elev = np.where(land, np.maximum(elev, 0.3), 0.0)

    # raise low pockets not connected to the sea (only the hollow may be one); the 5 cm
    # margin keeps this true whether a flood stage tests "< 3 m" or "<= 3 m"
    low = elev <= FLOOD_ELEVATION_M + 0.05
    labels, _ = ndimage.label(low)
    sea_ids = np.unique(labels[~land])
    pocket = low & land & ~np.isin(labels, sea_ids)
    elev = np.where(pocket, FLOOD_ELEVATION_M + 0.2, elev)

    # carve the inland hollow: a flat-floored bowl blending into the ground at its rim
    r = np.hypot(X - HOLLOW_XY[0], Y - HOLLOW_XY[1]) / HOLLOW_RADIUS
    bowl = HOLLOW_FLOOR_M + (elev - HOLLOW_FLOOR_M) * np.clip(r, 0.0, 1.0) ** 4
    elev = np.where(land & (r < 1.0), np.minimum(elev, bowl), elev)
    hollow = land & (r < 1.0) & (elev < FLOOD_ELEVATION_M)

    # a few small nodata voids on high ground (SRTM voids are on steep slopes)
    interior = (rows >= 3) & (rows < nrows - 3) & (cols >= 3) & (cols < ncols - 3)
    candidates = np.flatnonzero((elev > 60.0) & interior & ~hollow_mask_scale1(X, Y, 2 * HOLLOW_RADIUS))
    if candidates.size:
        centres = rng.choice(candidates, size=min(3, candidates.size), replace=False)
        for c in np.sort(centres):
            rr, cc = np.unravel_index(c, elev.shape)
            void = (rows - rr) ** 2 + (cols - cc) ** 2 <= 2
            elev = np.where(void, NODATA, elev)

    elev = np.round(elev, 2).astype(np.float32)
    return Dem(elevation_m=elev, transform=transform, X=X, Y=Y, hollow=hollow & (elev != NODATA))


# --------------------------------------------------------------------------------------
# Tracts and population
# --------------------------------------------------------------------------------------


def population_density(X: np.ndarray, Y: np.ndarray, elev_m: np.ndarray) -> np.ndarray:
    """Relative residential density (unitless): higher near the shore and downtown (NE).

    rho = (1 + 2.5 exp(-d/900) + 3 exp(-r_dt² / 2·900²)) / (1 + (elev/120)²),
    d = inland distance, r_dt = distance to downtown at (5200, 4800) scale-1 m.
    """
    d = np.clip(inland_distance(X, Y), 0.0, None)
    downtown = np.exp(-((X - 5_200.0) ** 2 + (Y - 4_800.0) ** 2) / (2 * 900.0**2))
    return (1.0 + 2.5 * np.exp(-d / 900.0) + 3.0 * downtown) / (1.0 + (np.clip(elev_m, 0, None) / 120.0) ** 2)


def land_polygon(land: np.ndarray, transform: Affine) -> shapely.Geometry:
    """The land (cells that are not sea) as one polygon, EPSG:32610, smoothed.

    Buffered by 20 m so tracts overlap the shore slightly, as real tracts clipped to the
    shoreline do; simplified to 10 m; clipped to the raster's extent.
    """
    shapes = rasterio.features.shapes(land.astype(np.uint8), mask=land, transform=transform)
    geom = shapely.union_all([shapely.geometry.shape(g) for g, _ in shapes])
    h, w = land.shape
    left, top = transform.c, transform.f
    extent = shapely.box(left, top - h * CELL_M, left + w * CELL_M, top)
    geom = geom.buffer(20.0, quad_segs=4).simplify(10.0).intersection(extent)
    if geom.geom_type == "MultiPolygon":  # keep the mainland only
        geom = max(geom.geoms, key=lambda g: g.area)
    return geom


def tract_seeds(scale: float, rng: np.random.Generator) -> np.ndarray:
    """Tract generator points, EPSG:32610 metres: a jittered 1650 m grid (scale-1 m) on
    land, densified downtown; sorted south to north, then west to east."""
    g = np.arange(800.0, 8_000.0, 1_650.0)
    gx, gy = np.meshgrid(g, g)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    extra = np.array([[5_000.0, 4_900.0], [5_100.0, 3_300.0]])
    pts = np.vstack([pts, extra])
    pts = pts + rng.uniform(-200.0, 200.0, size=pts.shape)
    d = inland_distance(pts[:, 0], pts[:, 1])
    pts = pts[d > 350.0]
    pts = pts[np.lexsort((pts[:, 0], pts[:, 1]))]
    return np.column_stack([ORIGIN_X_M + pts[:, 0] * scale, ORIGIN_Y_M + pts[:, 1] * scale])


def synthetic_tracts(dem: Dem, scale: float, seed: int) -> gpd.GeoDataFrame:
    """Census-tract-like polygons tiling the land (Voronoi cells clipped to the shore).

    Returns a GeoDataFrame in EPSG:32610 with ``GEOID`` (``06999`` + 6-digit tract
    code ``0101xx``-style, 11 characters) and ``geometry``, sorted by GEOID.
    """
    rng = np.random.default_rng((seed, 2))
    land = dem.elevation_m != 0.0
    coast = land_polygon(land, dem.transform)
    seeds = tract_seeds(scale, rng)
    cells = shapely.voronoi_polygons(
        shapely.multipoints(seeds), extend_to=shapely.box(*coast.bounds).buffer(1_000.0), ordered=True
    )
    polys = shapely.intersection(np.asarray(cells.geoms), coast)
    keep = ~shapely.is_empty(polys) & (shapely.area(polys) > 1e-3 * coast.area)
    polys = shapely.make_valid(polys[keep])
    polys = np.array([_largest_polygonal(g) for g in polys], dtype=object)
    codes = [f"{GEOID_PREFIX}{10_100 + 100 * i:06d}" for i in range(len(polys))]
    return gpd.GeoDataFrame({"GEOID": codes}, geometry=list(polys), crs=CRS_EPSG)


def _largest_polygonal(g: shapely.Geometry) -> shapely.Geometry:
    """The polygonal part of ``g`` (drop stray lines/points make_valid may leave)."""
    parts = [p for p in shapely.get_parts(g) if p.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts) if len(parts) > 1 else parts[0]


def tract_cell_index(tracts_utm: gpd.GeoDataFrame, dem: Dem) -> np.ndarray:
    """Index (0..n-1) of the tract each DEM cell centre falls in, -1 outside every tract."""
    shapes = ((g, i) for i, g in enumerate(tracts_utm.geometry))
    return rasterio.features.rasterize(
        shapes, out_shape=dem.elevation_m.shape, transform=dem.transform, fill=-1, dtype="int32"
    )


def synthetic_population(
    tracts_utm: gpd.GeoDataFrame, dem: Dem, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Population per tract (int64) and flooded share of each tract's land (float64).

    P_t = round(c · Σ_{cells of t} rho), with c such that the area-weighted flooded
    population Σ_t P_t · f_t = 170,000 · scale² at a 3 m flood elevation, where f_t is
    the share of t's land cells that :func:`fit_level1_flood` floods.
    """
    elev = dem.elevation_m
    land = elev != 0.0
    flooded = fit_level1_flood(elev, FLOOD_ELEVATION_M)
    idx = tract_cell_index(tracts_utm, dem)
    n = len(tracts_utm)
    inside = land & (idx >= 0)
    rho = population_density(dem.X, dem.Y, np.where(elev == NODATA, 50.0, elev))
    w = np.bincount(idx[inside], weights=rho[inside], minlength=n)
    land_cells = np.bincount(idx[inside], minlength=n).astype(float)
    wet_cells = np.bincount(idx[inside & flooded], minlength=n).astype(float)
    share = np.divide(wet_cells, land_cells, out=np.zeros(n), where=land_cells > 0)
    c = TARGET_FLOODED_POPULATION * scale**2 / float(np.sum(w * share))
    return np.round(c * w).astype(np.int64), share


# --------------------------------------------------------------------------------------
# Roads
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticRoads:
    """OSM-like road data in EPSG:32610: node ids and xy, ways as (id, node ids, tags).

    (Not :class:`pipeline.ingest.roads.RoadNetwork`, the directed links the loader builds
    from files like the one this is written to.)"""

    node_id: np.ndarray  # int64, sorted
    x_m: np.ndarray
    y_m: np.ndarray
    ways: list[tuple[int, list[int], dict[str, str]]]
    n_directed_links: int


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def _arterial_tags(kind: str, index: int) -> dict[str, str]:
    """Tags of an arterial line: class cycles primary/secondary/tertiary by index."""
    cls = ("primary", "secondary", "tertiary")[(index // 6) % 3] if kind == "row" else (
        ("primary", "secondary", "tertiary")[(index // 5) % 3]
    )
    lanes = {"primary": "3", "secondary": "2", "tertiary": "2"}[cls]
    # mix US "mph" and bare (km/h) maxspeed forms, as OSM does
    maxspeed = {"primary": "35 mph", "secondary": "30 mph", "tertiary": "50"}[cls]
    return {"highway": cls, "lanes": lanes, "maxspeed": maxspeed}


def _line_runs(mask: np.ndarray, max_segments: int = 6) -> list[tuple[int, int]]:
    """Runs of consecutive True segments along a line, cut into ways of <= max_segments.

    Returns (first node, last node) index pairs along the line.
    """
    padded = np.concatenate([[False], mask, [False]])
    starts = np.flatnonzero(~padded[:-1] & padded[1:])
    ends = np.flatnonzero(padded[:-1] & ~padded[1:])  # exclusive segment end
    out = []
    for s, e in zip(starts.tolist(), ends.tolist()):
        for a in range(s, e, max_segments):
            out.append((a, min(a + max_segments, e)))
    return out


def _sea_distance_lookup(dem: Dem) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A function (x, y) -> distance to the sea (m) of the DEM cell holding each point; -1
    within two cells of the DEM's edge or outside it."""
    land = dem.elevation_m != 0.0
    sea_dist_m = ndimage.distance_transform_edt(land) * CELL_M
    nrows, ncols = dem.elevation_m.shape
    left, top = dem.transform.c, dem.transform.f

    def sea_distance_at(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        c = np.floor((x - left) / CELL_M).astype(int)
        r = np.floor((top - y) / CELL_M).astype(int)
        ok = (c >= 2) & (c < ncols - 2) & (r >= 2) & (r < nrows - 2)
        return np.where(ok, sea_dist_m[np.clip(r, 0, nrows - 1), np.clip(c, 0, ncols - 1)], -1.0)

    return sea_distance_at


@dataclass(frozen=True)
class _Grid:
    """The jittered street grid: node coordinates (rows ``ii`` x columns ``jj``) and which
    horizontal (``h_ok``, along streets) and vertical (``v_ok``, along avenues) segments exist."""

    gx: np.ndarray
    gy: np.ndarray
    ii: np.ndarray
    jj: np.ndarray
    h_ok: np.ndarray
    v_ok: np.ndarray


#: one-way couplets: avenues 2 (north-bound) and 3 (south-bound); streets 3 (east) and 4 (west)
_COL_ONEWAY = {2: +1, 3: -1}
_ROW_ONEWAY = {3: +1, 4: -1}


def _street_grid(scale: float, rng: np.random.Generator, sea_distance_at: Callable) -> _Grid:
    """Rule 1: the rotated grid, nodes jittered ±18 m, a node >= 45 m from the sea and a
    segment >= 20 m from it at its quarter points; 7 % of local segments removed."""
    cx = ORIGIN_X_M + EXTENT_X_M * scale / 2
    cy = ORIGIN_Y_M + EXTENT_Y_M * scale / 2
    half = np.hypot(EXTENT_X_M, EXTENT_Y_M) * scale / 2
    ii = np.arange(-int(np.ceil(half / ROW_SPACING_M)), int(np.ceil(half / ROW_SPACING_M)) + 1)
    jj = np.arange(-int(np.ceil(half / COL_SPACING_M)), int(np.ceil(half / COL_SPACING_M)) + 1)
    J, I = np.meshgrid(jj, ii)
    th = np.deg2rad(GRID_ANGLE_DEG)
    a, b = J * COL_SPACING_M, I * ROW_SPACING_M
    gx = cx + a * np.cos(th) - b * np.sin(th) + rng.uniform(-18.0, 18.0, I.shape)
    gy = cy + a * np.sin(th) + b * np.cos(th) + rng.uniform(-18.0, 18.0, I.shape)
    node_ok = sea_distance_at(gx, gy) >= 45.0

    def seg_ok(x0, y0, x1, y1):
        ok = np.ones(x0.shape, bool)
        for t in (0.25, 0.5, 0.75):
            ok &= sea_distance_at(x0 + t * (x1 - x0), y0 + t * (y1 - y0)) >= 20.0
        return ok

    h_ok = node_ok[:, :-1] & node_ok[:, 1:] & seg_ok(gx[:, :-1], gy[:, :-1], gx[:, 1:], gy[:, 1:])
    v_ok = node_ok[:-1, :] & node_ok[1:, :] & seg_ok(gx[:-1, :], gy[:-1, :], gx[1:, :], gy[1:, :])
    row_art = (ii % 6 == 0)[:, None]
    col_art = (jj % 5 == 0)[None, :]
    h_local = ~np.broadcast_to(row_art, h_ok.shape) & ~np.isin(ii, list(_ROW_ONEWAY))[:, None]
    v_local = ~np.broadcast_to(col_art, v_ok.shape) & ~np.isin(jj, list(_COL_ONEWAY))[None, :]
    h_ok &= ~(h_local & (rng.random(h_ok.shape) < 0.07))
    v_ok &= ~(v_local & (rng.random(v_ok.shape) < 0.07))
    return _Grid(gx=gx, gy=gy, ii=ii, jj=jj, h_ok=h_ok, v_ok=v_ok)


def _keep_strong_component(g: _Grid) -> tuple[np.ndarray, np.ndarray]:
    """Rule 2: only the segments of the largest strongly connected component of the
    directed drivable graph (one-way couplets one way), so every origin reaches high ground."""
    shape = g.gx.shape
    h_ok, v_ok = g.h_ok.copy(), g.v_ok.copy()
    flat = np.arange(g.gx.size).reshape(shape)
    hu, hv = flat[:, :-1][h_ok], flat[:, 1:][h_ok]
    vu, vv = flat[:-1, :][v_ok], flat[1:, :][v_ok]
    h_dir = np.broadcast_to(np.array([_ROW_ONEWAY.get(int(i), 0) for i in g.ii])[:, None], h_ok.shape)[h_ok]
    v_dir = np.broadcast_to(np.array([_COL_ONEWAY.get(int(j), 0) for j in g.jj])[None, :], v_ok.shape)[v_ok]
    su = np.concatenate([hu, vu])
    sv = np.concatenate([hv, vv])
    sd = np.concatenate([h_dir, v_dir])
    src = np.concatenate([su[sd >= 0], sv[sd <= 0]])
    dst = np.concatenate([sv[sd >= 0], su[sd <= 0]])
    graph = coo_matrix((np.ones(src.size), (src, dst)), shape=(g.gx.size, g.gx.size)).tocsr()
    _, comp = connected_components(graph, directed=True, connection="strong")
    used = np.zeros(g.gx.size, bool)
    used[src] = True
    main = np.bincount(comp[used]).argmax()
    in_main = (comp == main).reshape(shape)
    h_ok &= in_main[:, :-1] & in_main[:, 1:]
    v_ok &= in_main[:-1, :] & in_main[1:, :]
    return h_ok, v_ok


def _local_tags(draw: np.ndarray) -> dict[str, str]:
    """A local street's tags from its two random draws: maxspeed on half, lanes on 40 %."""
    p, q = draw
    tags = {"highway": "residential"}
    if p < 0.5:
        tags["maxspeed"] = "25 mph"
    if q < 0.3:
        tags["lanes"] = "2"
    elif q < 0.4:
        tags["lanes"] = "1"
    return tags


def _line_tags(kind: str, index: int, draw: np.ndarray) -> dict[str, str]:
    """Rule 3: the tags of a street (``kind="row"``) or avenue (``"col"``) by its index: a
    one-way couplet, an arterial (every 6th street, 5th avenue) or a local street."""
    oneway, every = (_ROW_ONEWAY, 6) if kind == "row" else (_COL_ONEWAY, 5)
    if index in oneway:
        cls, lanes, speed = ("secondary", "3", "30 mph") if kind == "row" else ("primary", "3", "35 mph")
        return {"highway": cls, "lanes": lanes, "maxspeed": speed, "oneway": "yes"}
    if index % every == 0:
        return _arterial_tags(kind, index)
    return _local_tags(draw)


def _grid_ways(
    g: _Grid, h_ok: np.ndarray, v_ok: np.ndarray, ids: np.ndarray, tag_draw: np.ndarray
) -> tuple[list[tuple[int, list[int], dict[str, str]]], int]:
    """The ways of the grid (streets west -> east, avenues south -> north, a one-way couplet's
    southbound / westbound line reversed), cut into runs of <= 6 segments; and the number of
    directed links they make."""
    ways: list[tuple[int, list[int], dict[str, str]]] = []
    n_directed = 0
    lines = [("row", r, int(i), h_ok[r], ids[r, :]) for r, i in enumerate(g.ii)]
    lines += [("col", c, int(j), v_ok[:, c], ids[:, c]) for c, j in enumerate(g.jj)]
    for kind, pos, index, ok, line_ids in lines:
        oneway = _ROW_ONEWAY if kind == "row" else _COL_ONEWAY
        name = f"{_ordinal(abs(index) + 1)} {'Street' if kind == 'row' else 'Avenue'}"
        for s, e in _line_runs(ok):
            nodes = [int(n) for n in line_ids[s : e + 1]]
            tags = _line_tags(kind, index, tag_draw[0 if kind == "row" else 1, pos, s])
            if oneway.get(index, 0) < 0:
                nodes = nodes[::-1]
            n_directed += (e - s) * (1 if tags.get("oneway") == "yes" else 2)
            ways.append((0, nodes, {**tags, "name": name}))
    return ways, n_directed


#: non-drivable ways (scale-1 metres): start, end, tags, whether its ends join the streets
_NON_DRIVABLE = (
    ((1_500.0, 1_900.0), (2_900.0, 3_300.0), {"highway": "footway", "name": "Summit Trail"}, True),
    ((300.0, 5_350.0), (5_200.0, 5_350.0), {"highway": "cycleway", "name": "Bay Trail"}, False),
    ((4_700.0, 0.0), (5_000.0, 5_200.0), {"railway": "rail", "name": "Peninsula Line", "usage": "main"}, False),
)


def _non_drivable_ways(
    scale: float, sea_distance_at: Callable, node_id: np.ndarray, node_x: np.ndarray, node_y: np.ndarray,
    next_id: int,
) -> tuple[list[tuple[int, list[int], dict[str, str]]], list[np.ndarray], list[np.ndarray], int]:
    """Rule 4: a hill footway (its ends joined to the nearest street nodes), a shore cycleway
    and a railway, on new nodes every ~60 m >= 30 m from the sea; returns the ways, the new
    nodes' x and y, and the next free node id."""
    ways: list[tuple[int, list[int], dict[str, str]]] = []
    extra_x: list[np.ndarray] = []
    extra_y: list[np.ndarray] = []
    for (x0, y0), (x1, y1), tags, join in _NON_DRIVABLE:
        length = np.hypot(x1 - x0, y1 - y0) * scale
        t = np.linspace(0.0, 1.0, max(int(length / 60.0), 2) + 1)
        px = ORIGIN_X_M + (x0 + t * (x1 - x0)) * scale
        py = ORIGIN_Y_M + (y0 + t * (y1 - y0)) * scale
        ok = sea_distance_at(px, py) >= 30.0
        runs = _line_runs(ok[:-1] & ok[1:], max_segments=10**9)
        if not runs:
            continue
        s, e = max(runs, key=lambda se: se[1] - se[0])
        px, py = px[s : e + 1], py[s : e + 1]
        if len(px) < 2:
            continue
        new_ids = list(range(next_id, next_id + len(px)))
        next_id += len(px)
        extra_x.append(px)
        extra_y.append(py)
        nodes = new_ids
        if join and node_id.size:
            first = int(node_id[np.argmin(np.hypot(node_x - px[0], node_y - py[0]))])
            last = int(node_id[np.argmin(np.hypot(node_x - px[-1], node_y - py[-1]))])
            nodes = [first, *new_ids, last]
        ways.append((0, nodes, tags))
    return ways, extra_x, extra_y, next_id


def synthetic_roads(dem: Dem, scale: float, seed: int) -> SyntheticRoads:
    """A perturbed street grid on the land, plus a few non-drivable ways.

    Grid rotated by 8°, 110 m between avenues (columns) and 80 m between streets (rows),
    nodes jittered ±18 m; a node needs >= 45 m of land to the sea, a segment land under
    its quarter points. Every 5th avenue / 6th street is an arterial (primary /
    secondary / tertiary with ``lanes`` and ``maxspeed`` like "35 mph" or "50"); two
    couplets of one-way arterials (``oneway=yes`` in opposite directions); 7 % of local
    segments removed at random (irregular blocks); local streets ``residential``, some
    without ``maxspeed`` / ``lanes``. Only the largest strongly connected component of
    the drivable graph is kept, so every origin can reach the high ground. Non-drivable:
    a hill footway, a shore cycleway, a railway (``railway=rail``, no ``highway``).
    One named step per rule: :func:`_street_grid`, :func:`_keep_strong_component`,
    :func:`_grid_ways` (with :func:`_line_tags`), :func:`_non_drivable_ways`.
    """
    rng = np.random.default_rng((seed, 3))
    sea_distance_at = _sea_distance_lookup(dem)
    grid = _street_grid(scale, rng, sea_distance_at)
    h_ok, v_ok = _keep_strong_component(grid)
    shape = grid.gx.shape
    node_used = np.zeros(shape, bool)
    node_used[:, :-1] |= h_ok
    node_used[:, 1:] |= h_ok
    node_used[:-1, :] |= v_ok
    node_used[1:, :] |= v_ok
    ids = np.zeros(shape, np.int64)
    ids[node_used] = np.arange(1, int(node_used.sum()) + 1)
    tag_draw = rng.random((2, max(shape), max(shape), 2))
    ways, n_directed = _grid_ways(grid, h_ok, v_ok, ids, tag_draw)

    node_x, node_y, node_id = grid.gx[node_used], grid.gy[node_used], ids[node_used]
    next_id = int(node_id.max()) + 1 if node_id.size else 1
    extra_ways, extra_x, extra_y, next_id = _non_drivable_ways(scale, sea_distance_at, node_id, node_x, node_y,
                                                               next_id)
    ways = [(k + 1, nodes, tags) for k, (_, nodes, tags) in enumerate(ways + extra_ways)]
    all_x = np.concatenate([node_x, *extra_x])
    all_y = np.concatenate([node_y, *extra_y])
    all_id = np.concatenate([node_id, np.arange(int(node_id.max()) + 1 if node_id.size else 1, next_id)])
    order = np.argsort(all_id, kind="stable")
    return SyntheticRoads(
        node_id=all_id[order], x_m=all_x[order], y_m=all_y[order], ways=ways, n_directed_links=n_directed
    )


# --------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------


def write_dem(path: Path, dem: Dem) -> None:
    """Write the DEM as a deflate GeoTIFF, EPSG:32610, nodata -9999, no timestamp tag."""
    profile = {
        "driver": "GTiff",
        "width": dem.elevation_m.shape[1],
        "height": dem.elevation_m.shape[0],
        "count": 1,
        "dtype": "float32",
        "crs": CRS.from_epsg(CRS_EPSG),
        "transform": dem.transform,
        "nodata": NODATA,
        "compress": "deflate",
        "predictor": 3,
    }
    with rasterio.Env(GDAL_PAM_ENABLED="NO"):
        with rasterio.open(path, "w", **profile) as dst:
            dst.write(dem.elevation_m, 1)


def _round_coords(geoms: np.ndarray, decimals: int) -> np.ndarray:
    return shapely.transform(geoms, lambda xy: np.round(xy, decimals))


def write_tracts(path: Path, tracts_utm: gpd.GeoDataFrame) -> None:
    """Write the tracts as GeoPackage layer ``tracts`` in EPSG:4326 (7 decimals).

    GDAL stores a ``last_change`` timestamp: ``OGR_CURRENT_DATE`` fixes it so the bytes
    are deterministic (the option is restored afterwards).
    """
    geo = tracts_utm.to_crs(TRACTS_EPSG)
    geoms = shapely.force_2d(_round_coords(np.asarray(geo.geometry.values), LONLAT_DECIMALS))
    geoms = np.array([g if g.geom_type == "MultiPolygon" else shapely.MultiPolygon([g]) for g in geoms])
    out = gpd.GeoDataFrame({"GEOID": geo["GEOID"].astype(str).to_numpy()}, geometry=list(geoms), crs=TRACTS_EPSG)
    if path.exists():
        path.unlink()
    old = pyogrio.get_gdal_config_option("OGR_CURRENT_DATE")
    pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": GPKG_FIXED_DATE})
    try:
        pyogrio.write_dataframe(out, path, layer="tracts", driver="GPKG", geometry_type="MultiPolygon")
    finally:
        pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": old})


def write_population(path: Path, geoid: list[str], population: np.ndarray) -> None:
    """Write ``GEOID,P001001`` rows sorted by GEOID, one per tract."""
    rows = sorted(zip(geoid, (int(p) for p in population)))
    text = "GEOID,P001001\n" + "".join(f"{g},{p}\n" for g, p in rows)
    path.write_text(text, encoding="utf-8", newline="\n")


def write_osm(path: Path, roads: SyntheticRoads) -> tuple[float, float, float, float]:
    """Write OSM XML 0.6 (lon/lat, 7 decimals); returns the (minlon, minlat, maxlon, maxlat)."""
    to_ll = Transformer.from_crs(CRS_EPSG, TRACTS_EPSG, always_xy=True)
    lon, lat = to_ll.transform(roads.x_m, roads.y_m)
    lon = np.round(lon, LONLAT_DECIMALS)
    lat = np.round(lat, LONLAT_DECIMALS)
    fmt = f"{{:.{LONLAT_DECIMALS}f}}"
    bounds = (float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max()))
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<osm version="0.6" generator="uavcover-synthetic">',
        '  <bounds minlat="{1}" minlon="{0}" maxlat="{3}" maxlon="{2}"/>'.format(*(fmt.format(b) for b in bounds)),
    ]
    lines += [
        f'  <node id="{int(i)}" lat="{fmt.format(la)}" lon="{fmt.format(lo)}"/>'
        for i, la, lo in zip(roads.node_id, lat, lon)
    ]
    for wid, nodes, tags in roads.ways:
        lines.append(f'  <way id="{wid}">')
        lines += [f'    <nd ref="{n}"/>' for n in nodes]
        lines += [f"    <tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in sorted(tags.items())]
        lines.append("  </way>")
    lines.append("</osm>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8", newline="\n")
    return bounds


# --------------------------------------------------------------------------------------
# The stage function
# --------------------------------------------------------------------------------------


def generate_city(out_dir: Path, *, seed: int = 0, scale: float = 1.0) -> CityFiles:
    """Generate the synthetic coastal city into ``out_dir`` (created if missing).

    Parameters
    ----------
    out_dir:
        Directory the five files (:data:`FILE_NAMES`) are written to; existing files of
        those names are overwritten.
    seed:
        Non-negative integer seed of every random choice (``numpy.random.default_rng``).
    scale:
        Linear factor on the city's extent, in [0.1, 2]: ``scale=1`` is ~8 km x 7 km incl.
        the bay (~34 km² of land, ~15,000 directed road links, ~170,000 people flooded at
        3 m); ``scale=0.25`` gives ~1/16 of that (a few hundred to ~1500 links).

    Returns
    -------
    CityFiles
        The paths written and summary numbers (``.summary()`` gives a dict).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"expected a non-negative integer, got {seed!r}", field="seed")
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating)) or not (0.1 <= scale <= 2.0):
        raise ConfigError(f"expected a number in [0.1, 2.0], got {scale!r}", field="scale")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("expected a directory to write the synthetic city into, found a file", path=out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output directory ({exc.strerror})", path=out_dir) from None
    if not os.access(out_dir, os.W_OK):
        raise InputError("output directory is not writable", path=out_dir)
    seed = int(seed)
    scale = float(scale)
    paths = {k: out_dir / v for k, v in FILE_NAMES.items()}

    dem = synthetic_dem(seed, scale)
    tracts = synthetic_tracts(dem, scale, seed)
    population, share = synthetic_population(tracts, dem, scale)
    roads = synthetic_roads(dem, scale, seed)

    write_dem(paths["dem"], dem)
    write_tracts(paths["tracts"], tracts)
    write_population(paths["population"], list(tracts["GEOID"]), population)
    lonlat_bounds = write_osm(paths["roads"], roads)

    elev = dem.elevation_m
    land = elev != 0.0
    flooded = fit_level1_flood(elev, FLOOD_ELEVATION_M)
    h, w = elev.shape
    bbox = [ORIGIN_X_M, ORIGIN_Y_M, ORIGIN_X_M + w * CELL_M, ORIGIN_Y_M + h * CELL_M]
    numbers: dict[str, Any] = {
        "n_tracts": int(len(tracts)),
        "population_total": int(population.sum()),
        "flooded_population": round(float(np.sum(population * share)), 1),
        "flooded_land_fraction": round(float(flooded.sum() / land.sum()), 4),
        "land_area_km2": round(float(land.sum()) * CELL_M**2 / 1e6, 3),
        "n_nodes": int(roads.node_id.size),
        "n_ways": len(roads.ways),
        "n_directed_links": int(roads.n_directed_links),
    }
    meta = {
        "generator": "uavcover pipeline.ingest.synthetic",
        "seed": seed,
        "scale": scale,
        "crs": f"EPSG:{CRS_EPSG}",
        "tracts_crs": f"EPSG:{TRACTS_EPSG}",
        "bbox_m": bbox,
        "bbox_lonlat_roads": list(lonlat_bounds),
        "cell_m": CELL_M,
        "nodata": NODATA,
        "dem_shape": [h, w],
        "flood_elevation_m": FLOOD_ELEVATION_M,
        "city_version": CITY_VERSION,
        "files": dict(sorted(FILE_NAMES.items())),
        "counts": numbers,
    }
    paths["metadata"].write_text(json.dumps(meta, sort_keys=True, indent=2) + "\n", encoding="utf-8", newline="\n")
    return CityFiles(
        out_dir=out_dir, dem=paths["dem"], tracts=paths["tracts"], population=paths["population"],
        roads=paths["roads"], metadata=paths["metadata"], seed=seed, scale=scale,
        n_tracts=numbers["n_tracts"], population_total=numbers["population_total"],
        flooded_population=numbers["flooded_population"], flooded_land_fraction=numbers["flooded_land_fraction"],
        land_area_km2=numbers["land_area_km2"], n_nodes=numbers["n_nodes"], n_ways=numbers["n_ways"],
        n_directed_links=numbers["n_directed_links"],
    )
