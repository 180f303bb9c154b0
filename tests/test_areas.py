"""Areas: k-means of link midpoints, Voronoi polygons partitioning the region, N(a,k)."""

from __future__ import annotations

import geopandas as gpd
import numpy as np
import pytest
import shapely

from pipeline.coverage import areas
from pipeline.errors import ConfigError, InputError

# An L-shaped (non-convex) study region, metres.
REGION = shapely.Polygon([(0, 0), (4000, 0), (4000, 1500), (1500, 1500), (1500, 3000), (0, 3000)])


def _links(n_roads: int = 1500, seed: int = 0):
    """Generated directed links: each road appears twice (u→v, v→u) with one midpoint."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform([0, 0], [4000, 3000], (4 * n_roads, 2))
    pts = pts[shapely.contains_xy(REGION, pts[:, 0], pts[:, 1])][:n_roads]
    length = rng.uniform(20, 300, len(pts))
    return np.r_[pts, pts], np.r_[length, length]


def _assert_partition(gdf: gpd.GeoDataFrame, region) -> None:
    geoms = np.asarray(gdf.geometry.values)
    union = shapely.union_all(geoms)
    assert union.area == pytest.approx(region.area, rel=1e-6)
    assert shapely.symmetric_difference(union, region).area < 1e-6 * region.area
    assert shapely.area(geoms).sum() == pytest.approx(region.area, rel=1e-6)  # no overlaps
    tree = shapely.STRtree(geoms)
    i, j = tree.query(geoms, predicate="intersects")
    keep = i < j
    overlap = shapely.area(shapely.intersection(geoms[i[keep]], geoms[j[keep]]))
    assert overlap.max(initial=0.0) < 1e-6


def test_kmeans_areas_deterministic_and_complete():
    xy, length = _links()
    a1 = areas.kmeans_areas(xy, length, 40, seed=0)
    a2 = areas.kmeans_areas(xy, length, 40, seed=0)
    assert a1.dtype == np.int32 and len(a1) == len(xy)
    np.testing.assert_array_equal(a1, a2)
    assert np.bincount(a1, minlength=40).min() > 0 and a1.max() == 39
    half = len(xy) // 2
    np.testing.assert_array_equal(a1[:half], a1[half:])  # both directions share an area
    # ids follow the clusters' weighted centroid, by y then x
    cy = np.bincount(a1, weights=length * xy[:, 1]) / np.bincount(a1, weights=length)
    assert np.all(np.diff(cy) >= 0)


def test_kmeans_areas_too_many_areas():
    xy, length = _links(30)
    with pytest.raises(ConfigError, match="n_areas"):
        areas.kmeans_areas(xy, length, 31)  # 60 links but only 30 distinct midpoints
    with pytest.raises(InputError, match="link_length_m"):
        areas.kmeans_areas(xy, length[:-1], 5)


def test_area_polygons_partition_the_region():
    xy, length = _links()
    labels = areas.kmeans_areas(xy, length, 40)
    gdf = areas.area_polygons(xy, labels, REGION, link_length_m=length, crs="EPSG:32610")
    assert list(gdf.columns) == ["area_id", "geometry", "x_m", "y_m", "road_length_m"]
    assert gdf["area_id"].tolist() == list(range(40)) and gdf["area_id"].dtype == np.int32
    assert (gdf.geom_type == "Polygon").all()
    _assert_partition(gdf, REGION)
    np.testing.assert_allclose(gdf["x_m"], gdf.geometry.centroid.x)
    assert gdf["road_length_m"].sum() == pytest.approx(length.sum())
    # each link's midpoint lies in its final area
    final = areas.link_area_ids(xy, labels, gdf)
    geoms = np.asarray(gdf.geometry.values)
    assert shapely.covers(geoms[final], shapely.points(xy)).all()
    np.testing.assert_allclose(gdf["road_length_m"], np.bincount(final, weights=length))


def test_split_area_keeps_largest_part_and_gives_the_sliver_away():
    # three sites on a strip 3 × 1: Voronoi strips [0,1], [1,2.15], [2.15,3];
    # area 0 holds the first and last strip: it keeps [0,1] (the larger) and the
    # sliver [2.15,3] goes to its only neighbour, area 1; the link there follows it.
    region = shapely.box(0, 0, 3, 1)
    xy = np.array([[0.5, 0.5], [1.5, 0.5], [2.8, 0.5]])
    gdf = areas.area_polygons(xy, np.array([0, 1, 0]), region, link_length_m=[1.0, 2.0, 4.0])
    assert (gdf.geom_type == "Polygon").all()
    assert gdf.geometry.iloc[0].equals(shapely.box(0, 0, 1, 1))
    assert gdf.geometry.iloc[1].equals(shapely.box(1, 0, 3, 1))
    assert areas.link_area_ids(xy, [0, 1, 0], gdf).tolist() == [0, 1, 1]
    assert gdf["road_length_m"].tolist() == [1.0, 6.0]
    _assert_partition(gdf, region)


def test_island_without_neighbour_stays_multipolygon():
    # a disconnected region: the island's only site belongs to area 0, whose main part
    # is on the mainland; the island touches no other area, so area 0 is a MultiPolygon
    region = shapely.MultiPolygon([shapely.box(0, 0, 2, 1), shapely.box(10, 0, 10.5, 1)])
    xy = np.array([[0.5, 0.5], [1.5, 0.5], [10.2, 0.5]])
    gdf = areas.area_polygons(xy, np.array([0, 1, 0]), region)
    assert gdf.geom_type.tolist() == ["MultiPolygon", "Polygon"]
    _assert_partition(gdf, region)


def test_area_polygons_bad_input():
    xy = np.array([[0.5, 0.5], [1.5, 0.5]])
    with pytest.raises(InputError, match="area_id"):
        areas.area_polygons(xy, np.array([0, 2]), shapely.box(0, 0, 2, 1))
    with pytest.raises(InputError, match="region"):
        areas.area_polygons(xy + 100, np.array([0, 1]), shapely.box(0, 0, 2, 1))


def test_areas_on_real_san_francisco_roads(shared_data):
    roads = gpd.read_file(
        f"zip://{shared_data / 'sf/roads/sf_lines.zip'}", encoding="latin1",
        bbox=(-122.42, 37.77, -122.39, 37.79),
    )
    roads = roads[roads["highway"].notna() & (roads.geom_type == "LineString")].to_crs(32610)
    mid = shapely.line_interpolate_point(roads.geometry.values, 0.5, normalized=True)
    xy = np.c_[shapely.get_x(mid), shapely.get_y(mid)]
    length = roads.geometry.length.to_numpy()
    assert len(xy) > 1000
    labels = areas.kmeans_areas(xy, length, 60, seed=0)
    region = shapely.MultiPoint(xy).convex_hull
    gdf = areas.area_polygons(xy, labels, region, link_length_m=length)
    assert (gdf.geom_type == "Polygon").all()
    _assert_partition(gdf, region)
    assert gdf["road_length_m"].sum() == pytest.approx(length.sum())
    assert (gdf["road_length_m"] > 0).all()


def test_vehicles_per_area_sums_and_layout():
    rng = np.random.default_rng(5)
    link_veh = rng.exponential(2.0, (300, 12)) * (rng.random((300, 12)) < 0.5)
    labels = rng.integers(0, 9, 300).astype(np.int32)  # area 9 has no links
    df = areas.vehicles_per_area(link_veh, labels, 10)
    assert len(df) == 10 * 12
    assert df.dtypes.astype(str).tolist() == ["int32", "int32", "float64"]
    assert df[["area_id", "step"]].to_numpy().tolist() == [[a, k] for a in range(10)
                                                          for k in range(12)]
    n = df["vehicles"].to_numpy().reshape(10, 12)
    np.testing.assert_allclose(n.sum(axis=0), link_veh.sum(axis=0))  # per step
    np.testing.assert_allclose(n[3], link_veh[labels == 3].sum(axis=0))
    assert (n[9] == 0).all()
    with pytest.raises(InputError, match="area_id"):
        areas.vehicles_per_area(link_veh, labels + 2, 10)
    with pytest.raises(InputError, match="link_vehicles"):
        areas.vehicles_per_area(-link_veh - 1, labels, 10)


# ---------------------------------------------------------------------------- clipped to land (16.4)
def test_area_polygons_partition_the_land_not_the_water():
    # a bay over the east arm of the L and a pond with a dry islet in its middle
    bay = shapely.box(2800, -100, 4100, 1600)
    pond = shapely.box(300, 2000, 1200, 2800).difference(shapely.box(700, 2350, 800, 2450))
    water = shapely.union_all([bay, pond])
    land = REGION.difference(water)
    islet = shapely.box(700, 2350, 800, 2450)
    xy, length = _links()
    dry = ~shapely.intersects_xy(water.buffer(1.0), xy[:, 0], xy[:, 1])
    dry &= ~shapely.intersects_xy(islet.buffer(1.0), xy[:, 0], xy[:, 1])  # no road on the islet
    xy, length = xy[dry], length[dry]
    labels = areas.kmeans_areas(xy, length, 30)
    gdf = areas.area_polygons(xy, labels, REGION, link_length_m=length, water=water)
    assert (gdf.geom_type == "Polygon").all() and len(gdf) == 30
    geoms = np.asarray(gdf.geometry.values)
    # nothing over the water; the areas partition the land less the islet the pond cuts off
    assert shapely.area(shapely.intersection(geoms, water)).max() < 1e-6
    _assert_partition(gdf, land.difference(islet))
    assert gdf["road_length_m"].sum() == pytest.approx(length.sum())
    # without the water the same links' areas reach over the bay
    wet = areas.area_polygons(xy, labels, REGION, link_length_m=length)
    assert shapely.area(shapely.intersection(np.asarray(wet.geometry.values), water)).sum() == pytest.approx(
        REGION.intersection(water).area, rel=1e-6)


def test_an_area_over_the_water_only_keeps_its_cells_there():
    # a strip 3 × 1 with water over its east third; sites at x = 0.5, 1.5 (land) and 2.6 (a
    # bridge): Voronoi cuts at x = 1 and 2.05; area 1 ends at the shore, area 2 keeps its
    # cell over the water, so no area is empty and none overlaps another
    region = shapely.box(0, 0, 3, 1)
    water = shapely.box(2, 0, 3, 1)
    xy = np.array([[0.5, 0.5], [1.5, 0.5], [2.6, 0.5]])
    gdf = areas.area_polygons(xy, np.array([0, 1, 2]), region, water=water)
    assert gdf.geometry.iloc[0].equals(shapely.box(0, 0, 1, 1))
    assert gdf.geometry.iloc[1].equals(shapely.box(1, 0, 2, 1))
    assert gdf.geometry.iloc[2].normalize().equals(shapely.box(2.05, 0, 3, 1).normalize())
    with pytest.raises(InputError, match="all open water"):
        areas.area_polygons(xy, np.array([0, 1, 2]), region, water=region.buffer(1))
    # no water (None or empty): the region, as before
    same = areas.area_polygons(xy, np.array([0, 1, 2]), region, water=shapely.Polygon())
    _assert_partition(same, region)
