"""Areas (the paper's set A) and the vehicles in them, N(a,k).

The paper ("Reference scenario"): "Using k-means clustering, we divide the topology
into 500 areas".  Here the topology is the road network: the directed links' midpoints
are clustered by k-means weighted by link length (:func:`kmeans_areas`); an area's
polygon is the union of the Voronoi cells of its links' midpoints, clipped to the land of
the study region (the region less its open water), so the areas partition the land
(:func:`area_polygons`); N(a,k) sums the
time-average vehicles on an area's links (:func:`vehicles_per_area`).
"""

from __future__ import annotations

import geopandas as gpd
import numpy as np
import pandas as pd
import shapely
from scipy import sparse
from shapely.geometry.base import BaseGeometry
from sklearn.cluster import KMeans

from pipeline.errors import ConfigError, InputError

#: Midpoints are rounded to this many decimals (1 mm) before duplicates are merged:
#: the two directions of a road share one midpoint, and GEOS' Voronoi needs distinct sites.
_ROUND_DECIMALS = 3

#: Floor on a link's k-means weight, metres (a zero-length link still counts a little).
MIN_LINK_WEIGHT_M = 1e-3


def _as_xy(xy, field: str) -> np.ndarray:
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"expected an (L, 2) array of x, y metres; got shape {arr.shape}",
                         field=field)
    if not np.all(np.isfinite(arr)):
        raise InputError("coordinates must be finite", field=field)
    return arr


def _unique_sites(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct (mm-rounded) points: (unique_xy, index of first occurrence, inverse)."""
    rounded = np.round(xy, _ROUND_DECIMALS)
    uniq, first, inverse = np.unique(rounded, axis=0, return_index=True, return_inverse=True)
    return uniq, first, inverse.reshape(-1)


def kmeans_areas(
    link_midpoints_xy_m,
    link_length_m,
    n_areas: int,
    *,
    seed: int = 0,
    n_init: int = 3,
) -> np.ndarray:
    """Area id (int32[L], 0..A-1) of each link: k-means of the link midpoints.

    scikit-learn ``KMeans`` (k-means++, ``n_init`` restarts, ``random_state=seed``) with
    ``sample_weight`` = link length (floored at :data:`MIN_LINK_WEIGHT_M`), run on the
    distinct midpoints (both directions of a road share one; their weights add up), so
    duplicate points never make a cluster empty.  A cluster left empty anyway takes the
    point farthest from its centre in the largest cluster.  Ids are relabelled by the
    clusters' weighted centroid, sorted by y then x, so they are stable.

    Paper: A = 500.  Raises :class:`~pipeline.errors.ConfigError` when A exceeds the
    number of distinct midpoints.
    """
    xy = _as_xy(link_midpoints_xy_m, "link_midpoints_xy_m")
    length = np.asarray(link_length_m, dtype=np.float64)
    if length.shape != (len(xy),) or not np.all(np.isfinite(length)) or np.any(length < 0):
        raise InputError(
            f"expected {len(xy)} finite non-negative link lengths; got shape {length.shape}",
            field="link_length_m",
        )
    uniq, _, inverse = _unique_sites(xy)
    if not 1 <= n_areas <= len(uniq):
        raise ConfigError(
            f"n_areas must be between 1 and the number of distinct link midpoints "
            f"({len(uniq)} from {len(xy)} links); got {n_areas}",
            field="n_areas",
        )
    weight = np.bincount(inverse, weights=np.maximum(length, MIN_LINK_WEIGHT_M),
                         minlength=len(uniq))
    km = KMeans(n_clusters=n_areas, n_init=n_init, random_state=seed)
    labels = km.fit_predict(uniq, sample_weight=weight).astype(np.int64)
    labels = _fill_empty_clusters(uniq, labels, km.cluster_centers_, n_areas)
    # deterministic relabelling: weighted centroid, by y then x
    wsum = np.bincount(labels, weights=weight, minlength=n_areas)
    cx = np.bincount(labels, weights=weight * uniq[:, 0], minlength=n_areas) / wsum
    cy = np.bincount(labels, weights=weight * uniq[:, 1], minlength=n_areas) / wsum
    order = np.lexsort((cx, cy))  # old label of new id i
    new_of_old = np.empty(n_areas, dtype=np.int64)
    new_of_old[order] = np.arange(n_areas)
    return new_of_old[labels][inverse].astype(np.int32)


def _fill_empty_clusters(xy, labels, centers, n):
    """Give each empty cluster the point farthest from its centre in the largest cluster."""
    labels = labels.copy()
    counts = np.bincount(labels, minlength=n)
    for empty in np.flatnonzero(counts == 0):
        big = int(np.argmax(counts))
        members = np.flatnonzero(labels == big)
        dist = np.hypot(*(xy[members] - centers[big]).T)
        moved = members[int(np.argmax(dist))]
        labels[moved] = empty
        counts[big] -= 1
        counts[empty] += 1
    return labels


def _voronoi_cells(sites: np.ndarray, envelope: BaseGeometry) -> np.ndarray:
    """Voronoi cell (shapely Polygon) of each distinct site, in the sites' order."""
    cells = shapely.get_parts(
        shapely.voronoi_polygons(shapely.multipoints(sites), extend_to=envelope, ordered=True)
    )
    if len(cells) != len(sites):  # GEOS dropped none so far; check rather than trust
        raise InputError(
            f"Voronoi diagram has {len(cells)} cells for {len(sites)} sites",
            field="link_midpoints_xy_m",
        )
    # ordered=True follows the input order; verify each site lies in its cell
    points = shapely.points(sites)
    inside = shapely.covers(cells, points)
    if not np.all(inside):
        tree = shapely.STRtree(cells)
        idx_pt, idx_cell = tree.query(points, predicate="within")
        reorder = np.empty(len(sites), dtype=np.int64)
        reorder[idx_pt] = idx_cell
        cells = cells[reorder]
    return cells


def area_polygons(
    link_midpoints_xy_m,
    area_id,
    region: BaseGeometry,
    *,
    link_length_m=None,
    crs=None,
    water: BaseGeometry | None = None,
) -> gpd.GeoDataFrame:
    """The contract's ``areas`` table: one Polygon per area, partitioning the land of ``region``.

    The land is ``region`` less ``water`` (the open water the hazard stage finds: a bay
    is no area, so a map of the areas never paints the bay with the brightest cell).
    With ``water`` given, three rules keep the contract's one Polygon per area: an area
    whose links all lie over the water (a bridge) keeps its cells over the water, inside
    ``region``; a piece of land cut off by the water from every other area (an islet, a
    pier end, a cell of the water raster left dry) is left out of its area when that area
    has a larger piece (the partition then covers the land less those islets); everything
    else as without water, below.

    Each distinct link midpoint gets its Voronoi cell (GEOS, extended past the region's
    envelope); cells are dissolved by area and clipped to ``region``, so the areas
    cover the region with no gaps and no overlaps.  Where a dissolved area falls
    apart (MultiPolygon), its largest part stays and each smaller part goes to the
    neighbouring area with which it shares the longest boundary (repeated until
    nothing changes), so every area is a single Polygon.  The only exception: a part
    that touches no other area along a line (an island of a disconnected region) stays
    with its own area, which is then a MultiPolygon.  Links whose midpoint ends in
    another area's polygon change area: :func:`link_area_ids` returns the final labels.
    Two links with the same midpoint take the first one's area.

    Columns: ``area_id`` (int32 0..A-1), ``geometry``, ``x_m``, ``y_m`` (polygon
    centroid, float64), ``road_length_m`` (sum of ``link_length_m`` of the links whose
    final area it is; 0 when lengths are not given).  Sorted by ``area_id``.
    """
    xy = _as_xy(link_midpoints_xy_m, "link_midpoints_xy_m")
    labels = np.asarray(area_id)
    if labels.shape != (len(xy),):
        raise InputError(f"expected {len(xy)} area ids; got shape {labels.shape}", field="area_id")
    if not isinstance(region, BaseGeometry) or region.is_empty or region.area <= 0:
        raise InputError("expected a non-empty (Multi)Polygon study region", field="region")
    n_areas = int(labels.max()) + 1 if len(labels) else 0
    if len(labels) == 0 or labels.min() < 0 or len(np.unique(labels)) != n_areas:
        raise InputError("area ids must be 0..A-1, each used by at least one link",
                         field="area_id")
    region = shapely.make_valid(region)
    land = _land(region, water)
    uniq, first, _ = _unique_sites(xy)
    site_label = labels[first].astype(np.int64)
    minx, miny, maxx, maxy = region.bounds
    span = max(maxx - minx, maxy - miny)
    bx = np.r_[minx, uniq[:, 0].min()].min(), np.r_[maxx, uniq[:, 0].max()].max()
    by = np.r_[miny, uniq[:, 1].min()].min(), np.r_[maxy, uniq[:, 1].max()].max()
    envelope = shapely.box(bx[0], by[0], bx[1], by[1]).buffer(span, join_style="mitre")
    if len(uniq) == 1:
        cells = np.array([envelope])
    else:
        cells = _voronoi_cells(uniq, envelope)
    cell_gdf = gpd.GeoDataFrame({"area_id": site_label}, geometry=cells)
    dissolved = cell_gdf.dissolve(by="area_id", sort=True).geometry
    clipped = np.asarray(shapely.intersection(dissolved.values, land))
    if land is not region:  # an area over the water only (a bridge) keeps its cells over the water
        dry_less = shapely.is_empty(clipped) | (shapely.area(clipped) <= 0)
        clipped[dry_less] = shapely.intersection(np.asarray(dissolved.values)[dry_less], region)
    parts = _single_polygon_parts(clipped, n_areas)
    geoms = [shapely.union_all(parts[a]) if parts[a] else shapely.Polygon() for a in range(n_areas)]
    if land is not region:  # islets cut off by the water from every other area: left out
        geoms = [_largest_part(g) for g in geoms]
    empty = [a for a in range(n_areas) if shapely.is_empty(geoms[a])]
    if empty:
        raise InputError(
            f"areas {empty[:10]} have no part inside the study region (their links lie "
            "outside it)",
            field="region",
        )
    geom_arr = np.array(geoms, dtype=object)
    centroid = shapely.centroid(geom_arr)
    out = gpd.GeoDataFrame(
        {
            "area_id": np.arange(n_areas, dtype=np.int32),
            "x_m": shapely.get_x(centroid).astype(np.float64),
            "y_m": shapely.get_y(centroid).astype(np.float64),
        },
        geometry=list(geom_arr),
        crs=crs,
    )
    if link_length_m is None:
        out["road_length_m"] = np.zeros(n_areas)
    else:
        length = np.asarray(link_length_m, dtype=np.float64)
        if length.shape != (len(xy),):
            raise InputError(f"expected {len(xy)} link lengths; got {length.shape}",
                             field="link_length_m")
        final = link_area_ids(xy, labels, out)
        out["road_length_m"] = np.bincount(final, weights=length, minlength=n_areas)
    return out[["area_id", "geometry", "x_m", "y_m", "road_length_m"]]


def _land(region: BaseGeometry, water: BaseGeometry | None) -> BaseGeometry:
    """The region less the open water (``region`` itself, the same object, when there is no water)."""
    if water is None or shapely.is_empty(water):
        return region
    land = shapely.difference(region, shapely.make_valid(water))
    if land.is_empty or land.area <= 0:
        raise InputError("the study region is all open water: no land for the areas", field="water")
    return land


def _largest_part(geom: BaseGeometry) -> BaseGeometry:
    """The largest Polygon of a MultiPolygon (the geometry itself otherwise)."""
    pieces = [p for p in shapely.get_parts(geom) if isinstance(p, shapely.Polygon)]
    return max(pieces, key=lambda g: g.area) if len(pieces) > 1 else geom


def _single_polygon_parts(clipped: np.ndarray, n_areas: int) -> list[list]:
    """Split each area into polygon parts; hand the non-largest parts to neighbours."""
    owner_list: list[int] = []
    poly_list: list[shapely.Polygon] = []
    for a, geom in enumerate(clipped):
        pieces = [p for p in shapely.get_parts(geom) if isinstance(p, shapely.Polygon)
                  and p.area > 0]
        owner_list.extend([a] * len(pieces))
        poly_list.extend(pieces)
    owner = np.asarray(owner_list, dtype=np.int64)
    polys = np.asarray(poly_list, dtype=object)
    area = shapely.area(polys)
    # the main part of each area: its largest piece (ties: the first)
    is_main = np.zeros(len(polys), dtype=bool)
    order = np.lexsort((-area, owner))
    firsts = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
    is_main[firsts] = True
    tree = shapely.STRtree(polys)
    orphans = list(np.flatnonzero(~is_main))
    changed = True
    while orphans and changed:
        changed = False
        remaining = []
        for i in orphans:
            cand = tree.query(polys[i], predicate="touches")
            cand = cand[(cand != i) & (owner[cand] != owner[i])]
            best: int = -1
            best_len = 0.0
            for j in cand:
                shared = shapely.length(shapely.intersection(polys[i].boundary, polys[j].boundary))
                if shared > best_len + 1e-9 or (abs(shared - best_len) <= 1e-9 and best >= 0
                                                and owner[j] < best):
                    best, best_len = int(owner[j]), float(shared)
            if best >= 0 and best_len > 0:
                owner[i] = best
                changed = True
            else:
                remaining.append(i)
        orphans = remaining
    out: list[list] = [[] for _ in range(n_areas)]
    for piece, a in enumerate(owner):
        out[a].append(polys[piece])
    return out


def link_area_ids(link_midpoints_xy_m, area_id, areas: gpd.GeoDataFrame) -> np.ndarray:
    """Final area (int32[L]) of each link: the area whose polygon holds its midpoint.

    A link keeps its k-means ``area_id`` when its midpoint lies in (or on the boundary
    of) that area's polygon, or in no area at all (outside the region); otherwise it
    takes the area that holds the midpoint (the lowest id on a shared boundary).  This
    is what ``roads.area_id`` holds after :func:`area_polygons` moved slivers.
    """
    xy = _as_xy(link_midpoints_xy_m, "link_midpoints_xy_m")
    labels = np.asarray(area_id).astype(np.int64)
    geoms = np.asarray(areas.geometry.values, dtype=object)
    ids = areas["area_id"].to_numpy(dtype=np.int64)
    points = shapely.points(xy)
    own = np.zeros(len(xy), dtype=bool)
    pos = np.searchsorted(ids, labels)
    valid = (pos < len(ids)) & (ids[np.clip(pos, 0, len(ids) - 1)] == labels)
    own[valid] = shapely.covers(geoms[pos[valid]], points[valid])
    final = labels.copy()
    todo = np.flatnonzero(~own)
    if len(todo):
        tree = shapely.STRtree(geoms)
        idx_pt, idx_geom = tree.query(points[todo], predicate="covered_by")
        if len(idx_pt):
            best = pd.Series(ids[idx_geom]).groupby(idx_pt).min()
            final[todo[best.index.to_numpy()]] = best.to_numpy()
    return final.astype(np.int32)


def vehicles_per_area(link_vehicles, area_id, n_areas: int) -> pd.DataFrame:
    """The contract's ``vehicles`` table: N(a,k) for every (area, step).

    N(a,k) = Σ over the links l of area a of the time-average number of vehicles on l
    during step k (``link_vehicles`` float64[L, K]).  One row per (area, step), zeros
    included, sorted by (area_id, step); columns ``area_id``, ``step`` (int32),
    ``vehicles`` (float64).
    """
    veh = np.asarray(link_vehicles, dtype=np.float64)
    labels = np.asarray(area_id)
    if veh.ndim != 2:
        raise InputError(f"expected an (L, K) array; got shape {veh.shape}", field="link_vehicles")
    if labels.shape != (veh.shape[0],):
        raise InputError(f"expected {veh.shape[0]} area ids (one per link); got {labels.shape}",
                         field="area_id")
    if len(labels) and (labels.min() < 0 or labels.max() >= n_areas):
        raise InputError(f"area ids must be in 0..{n_areas - 1}", field="area_id")
    if not np.all(np.isfinite(veh)) or np.any(veh < 0):
        raise InputError("vehicle counts must be finite and >= 0", field="link_vehicles")
    n_steps = veh.shape[1]
    membership = sparse.csr_matrix(
        (np.ones(len(labels)), (labels.astype(np.intp), np.arange(len(labels)))),
        shape=(n_areas, len(labels)),
    )
    n = np.asarray(membership @ veh, dtype=np.float64).reshape(n_areas, n_steps)
    return pd.DataFrame(
        {
            "area_id": np.repeat(np.arange(n_areas, dtype=np.int32), n_steps),
            "step": np.tile(np.arange(n_steps, dtype=np.int32), n_areas),
            "vehicles": n.reshape(-1),
        }
    )


def clearance_steps(vehicles: pd.DataFrame, *, window_steps: int, max_steps: int) -> tuple[int, int]:
    """The clearance horizon K = min(max_steps, k_last + 1 + H), and k_last.

    k_last is the last step k with Σ_a N(a,k) > 0 in the ``vehicles`` table (-1 when no
    area ever holds a vehicle): the horizon ends H = ``window_steps`` steps after the last
    vehicle has left the areas, and never later than ``max_steps``.
    """
    if window_steps < 1 or max_steps < 1:
        raise InputError(f"expected window_steps, max_steps >= 1; got {window_steps}, {max_steps}",
                         field="window_steps")
    per_step = vehicles.groupby("step")["vehicles"].sum()
    busy = per_step.index[per_step.to_numpy() > 0]
    k_last = int(busy.max()) if len(busy) else -1
    return min(int(max_steps), k_last + 1 + int(window_steps)), k_last
