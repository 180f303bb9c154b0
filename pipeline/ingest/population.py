"""Stage 2, people: census tracts, their population, the flooded share and the evacuees.

The paper (section "Reference scenario") takes how many people live in each census
tract from the US Census (TIGER/Line tracts, 2010 table P1 total population) and
assumes everyone living in the flooded area evacuates. This module builds the
contract's ``tracts`` table: ``geoid`` (string), ``geometry`` (in the scenario's
projected CRS), ``population`` (int64), ``flooded_fraction`` (float64, 0..1) and
``evacuees`` (float64).

- :func:`load_tracts` reads the tract polygons and joins the population (a CSV, or a
  column already on the layer), and clips the tracts to the study region.
- :func:`evacuees` adds the flooded land share of each tract and the evacuees.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import shapely
from pyproj import CRS
from shapely.geometry.base import BaseGeometry

from pipeline.errors import InputError
from pipeline.ingest._vector import polygons_only, projected_crs, read_vector, require_columns, to_projected

#: a file path, or None where no file is concerned
FilePath = str | PathLike[str] | None

__all__ = ["TractsResult", "load_tracts", "evacuees", "JoinWarning"]

_SHOW = 5  # how many offending ids a message names


class JoinWarning(UserWarning):
    """Tracts without population, or population rows without a tract."""


@dataclass(frozen=True)
class TractsResult:
    """The outcome of :func:`load_tracts`.

    Attributes
    ----------
    tracts:
        ``geoid`` (string), ``geometry`` (Polygon/MultiPolygon in ``crs``), ``population``
        (int64; scaled by the kept area share when clipped to a region), sorted by geoid.
    tracts_without_population:
        GEOIDs of tracts with no population row (their population is set to 0).
    population_without_tract:
        GEOIDs of population rows with no tract polygon (their people are left out).
    joined:
        Number of tracts that found their population row.
    population_total:
        Population of all tracts read, before clipping to the region.
    population_in_region:
        Sum of ``tracts.population`` (after clipping and scaling).
    """

    tracts: gpd.GeoDataFrame
    tracts_without_population: list[str] = field(default_factory=list)
    population_without_tract: list[str] = field(default_factory=list)
    joined: int = 0
    population_total: int = 0
    population_in_region: int = 0

    @property
    def report(self) -> dict[str, object]:
        """The join report as a plain dict (lists and counts, both directions)."""
        return {
            "joined": self.joined,
            "tracts_without_population": list(self.tracts_without_population),
            "tracts_without_population_count": len(self.tracts_without_population),
            "population_without_tract": list(self.population_without_tract),
            "population_without_tract_count": len(self.population_without_tract),
            "population_total": self.population_total,
            "population_in_region": self.population_in_region,
        }


def _ids_as_text(values: pd.Series, *, path: FilePath, column: str, width: int | None) -> pd.Series:
    """Ids as strings, leading zeros kept, zero-padded on the left to ``width``.

    A numeric column (a GEOID read as a number loses its leading zero) is converted
    through int64 so ``6075010100.0`` becomes ``"6075010100"``, then padded.
    """
    if values.isna().any():
        bad = int(values.isna().sum())
        raise InputError(f"{bad} row(s) have no id", path=path, field=column)
    if pd.api.types.is_numeric_dtype(values):
        num = values.to_numpy(dtype="float64")
        if not np.all(num == np.round(num)):
            raise InputError("ids must be whole numbers or text", path=path, field=column)
        text = pd.Series(num.astype("int64").astype(str), index=values.index)
    else:
        text = values.astype(str).str.strip()
    if width is not None and width > 0:
        text = text.str.zfill(width)
    return text.astype("string")


#: largest population accepted for one census unit (China's most populous province: 1.3e8)
MAX_UNIT_POPULATION = 1e9


def _population_values(values: pd.Series, *, path: FilePath, column: str) -> np.ndarray:
    """Population counts as int64; InputError if missing, non-integer or negative."""
    raw = values.astype("string").str.strip() if not pd.api.types.is_numeric_dtype(values) else values
    num = pd.to_numeric(raw, errors="coerce").astype("float64")
    bad = num.isna() | ~np.isfinite(num) | (num != np.round(num))
    if bad.any():
        examples = values[bad.to_numpy()].astype(str).head(_SHOW).tolist()
        raise InputError(
            f"population must be a whole number; {int(bad.sum())} non-integer value(s), e.g. {examples}",
            path=path,
            field=column,
        )
    if (num < 0).any():
        examples = values[(num < 0).to_numpy()].astype(str).head(_SHOW).tolist()
        raise InputError(
            f"population must be >= 0; {int((num < 0).sum())} negative value(s), e.g. {examples}",
            path=path,
            field=column,
        )
    huge = num > MAX_UNIT_POPULATION
    if huge.any():  # would overflow int64 or is a unit slip: no census unit holds 1e9 people
        examples = values[huge.to_numpy()].astype(str).head(_SHOW).tolist()
        raise InputError(
            f"population must be <= {MAX_UNIT_POPULATION:.0e} per unit; {int(huge.sum())} implausibly "
            f"large value(s), e.g. {examples}",
            path=path,
            field=column,
        )
    return num.to_numpy().astype("int64")


def _no_duplicates(ids: pd.Series, *, path: FilePath, column: str, what: str) -> None:
    dup = ids[ids.duplicated(keep=False)]
    if len(dup):
        names = sorted(dup.unique().tolist())
        raise InputError(
            f"duplicate GEOIDs in {what}: {len(names)} id(s) appear more than once, e.g. {names[:_SHOW]}",
            path=path,
            field=column,
        )


def load_tracts(
    path: str | PathLike[str],
    *,
    crs: str | CRS,
    geoid_column: str = "GEOID",
    population_path: str | PathLike[str] | None = None,
    population_column: str = "P001001",
    population_geoid_column: str = "GEOID",
    geoid_prefix: str = "",
    geoid_width: int | None = None,
    layer: str | int | None = None,
    region: BaseGeometry | None = None,
    encoding: str | None = None,
    max_unjoined_share: float | None = None,
    max_overlap_share: float | None = None,
) -> TractsResult:
    """Census tracts with their population, in the projected CRS ``crs``.

    GEOIDs: the layer's ``geoid_column`` is read as text; with ``geoid_width`` it is
    first zero-padded to ``geoid_width - len(geoid_prefix)`` characters, then
    ``geoid_prefix`` is put in front (SF 2010: ``tractce10`` = ``"010100"``, prefix
    ``"06075"`` (state 06, county 075) gives GEOID ``"06075010100"``). The CSV's
    ``population_geoid_column`` is read as text (leading zeros kept) and zero-padded
    to ``geoid_width``.

    Population: from ``population_path`` (CSV, column ``population_column``) joined on
    GEOID, or, when ``population_path`` is None, from ``population_column`` on the layer.
    A tract with no population row keeps population 0; a population row with no tract is
    left out; both are reported (:class:`TractsResult`) and warned (:class:`JoinWarning`).

    Join check (``max_unjoined_share``, the scenario's ``people.max_unjoined_share``,
    default 5 %): the join is refused when more than that share of the tracts has no
    population row, or when the population table's rows that share the tracts' common
    id prefix (the state and county of US GEOIDs; every row when there is none) hold
    more than that share of the population without a tract: a census vintage mismatch
    (2020 tracts, 2010 table) or GEOIDs that lost their leading zero.  Below it the
    unjoined ids are warned (:class:`JoinWarning`).

    Overlap check (``max_overlap_share``): tracts that overlap count their people twice;
    the layer is refused when the area counted more than once exceeds that share of the
    tracts' total area (real tracts tile the land: slivers from digitising only).

    Region: tracts that intersect ``region`` (area > 0) are kept whole in number but
    their geometry is clipped to the region, and their population scaled by the kept
    share of the tract's area, ``round(population * area(tract ∩ region) / area(tract))``
    (people assumed spread evenly over the tract).

    Raises
    ------
    InputError
        Missing GEOID or population column (the columns present are listed), duplicate
        GEOIDs (some are named), negative or non-integer population, a layer without
        polygons, no tract in the region.
    """
    target = projected_crs(crs)
    gdf = read_vector(path, layer=layer, encoding=encoding, what="tracts")
    require_columns(gdf, [geoid_column], path, "tracts")
    gdf = polygons_only(gdf, path, "tracts")
    # repair again after reprojection: it can make a valid ring self-touch (11 of the
    # 195 SF tracts become invalid in EPSG:32610)
    gdf = polygons_only(to_projected(gdf, target, path, "tracts"), path, "tracts")

    layer_width = None if geoid_width is None else max(geoid_width - len(geoid_prefix), 0)
    code = _ids_as_text(gdf[geoid_column], path=path, column=geoid_column, width=layer_width)
    geoid = (geoid_prefix + code).astype("string")
    _no_duplicates(geoid, path=path, column=geoid_column, what="tracts")

    without_pop: list[str] = []
    without_tract: list[str] = []
    if population_path is None:
        require_columns(gdf, [population_column], path, "tracts")
        population = _population_values(gdf[population_column], path=path, column=population_column)
        joined = len(gdf)
    else:
        pop = _read_population_csv(population_path, population_geoid_column, population_column)
        pop_ids = _ids_as_text(
            pop[population_geoid_column], path=population_path, column=population_geoid_column,
            width=geoid_width,
        )
        _no_duplicates(pop_ids, path=population_path, column=population_geoid_column, what="population table")
        pop_values = _population_values(pop[population_column], path=population_path, column=population_column)
        lookup = pd.Series(pop_values, index=pd.Index(pop_ids.to_numpy(), dtype="string"))
        matched = geoid.isin(lookup.index).to_numpy()
        population = np.zeros(len(gdf), dtype="int64")
        population[matched] = lookup.reindex(geoid[matched].to_numpy()).to_numpy(dtype="int64")
        joined = int(matched.sum())
        without_pop = sorted(geoid[~matched].tolist())
        orphan = ~pop_ids.isin(geoid).to_numpy()
        without_tract = sorted(pop_ids[orphan].tolist())
        if max_unjoined_share is not None:
            _check_join(
                geoid.to_numpy(), without_pop, pop_ids.to_numpy(), orphan, pop_values,
                max_share=max_unjoined_share, path=path, population_path=population_path,
            )
        if without_pop:
            warnings.warn(
                f"{path}: {len(without_pop)} tract(s) have no population row in {population_path} "
                f"(population set to 0), e.g. {without_pop[:_SHOW]}",
                JoinWarning,
                stacklevel=2,
            )
        if without_tract:
            warnings.warn(
                f"{population_path}: {len(without_tract)} population row(s) have no tract in {path} "
                f"(left out), e.g. {without_tract[:_SHOW]}",
                JoinWarning,
                stacklevel=2,
            )

    if max_overlap_share is not None:
        _check_overlap(gdf.geometry.to_numpy(), geoid.to_numpy(), max_share=max_overlap_share, path=path)
    tracts = gpd.GeoDataFrame(
        {"geoid": geoid.to_numpy(), "population": population},
        geometry=gdf.geometry.to_numpy(),
        crs=target,
    )
    tracts["geoid"] = tracts["geoid"].astype("string")
    population_total = int(tracts["population"].sum())

    if region is not None:
        tracts = _clip_to_region(tracts, region, path)

    tracts = tracts.sort_values("geoid", kind="mergesort").reset_index(drop=True)
    tracts["population"] = tracts["population"].astype("int64")
    return TractsResult(
        tracts=tracts[["geoid", "geometry", "population"]],
        tracts_without_population=without_pop,
        population_without_tract=without_tract,
        joined=joined,
        population_total=population_total,
        population_in_region=int(tracts["population"].sum()),
    )


def _common_prefix(ids: np.ndarray) -> str:
    """The longest prefix every id shares (US GEOIDs of one county: state + county)."""
    if len(ids) == 0:
        return ""
    lo, hi = str(min(ids)), str(max(ids))
    n = 0
    while n < min(len(lo), len(hi)) and lo[n] == hi[n]:
        n += 1
    return lo[:n]


def _check_join(
    tract_ids: np.ndarray, without_pop: list[str], pop_ids: np.ndarray, orphan: np.ndarray,
    pop_values: np.ndarray, *, max_share: float, path: FilePath, population_path: FilePath,
) -> None:
    """Refuse a join that leaves more than ``max_share`` of the tracts or of the people unjoined.

    Tracts side: tracts without a population row / tracts.  Table side: people in rows
    without a tract / people in the rows that share the tracts' common id prefix (a
    state-wide table for one county's tracts is not a mismatch).
    """
    n_tracts = len(tract_ids)
    tract_share = len(without_pop) / n_tracts if n_tracts else 0.0
    prefix = _common_prefix(tract_ids)
    in_scope = np.char.startswith(pop_ids.astype(str), prefix) if prefix else np.ones(len(pop_ids), bool)
    scope_people = float(pop_values[in_scope].sum())
    lost_people = float(pop_values[orphan & in_scope].sum())
    n_orphan = int((orphan & in_scope).sum())
    people_share = lost_people / scope_people if scope_people > 0 else float(n_orphan > 0)
    if tract_share <= max_share and people_share <= max_share:
        return
    orphan_ids = sorted(pop_ids[orphan & in_scope].tolist()) or sorted(pop_ids[orphan].tolist())
    scope = f" with the tracts' id prefix {prefix!r}" if prefix else ""
    share_text = (f" ({n_orphan} of them{scope}, holding {lost_people:,.0f} of its {scope_people:,.0f} people, "
                  f"{100 * people_share:.1f} %)" if scope_people > 0 else f" (none{scope})")
    raise InputError(
        f"the join of tracts ({Path(str(path)).name}) and population table on GEOID left "
        f"{len(without_pop)} of {n_tracts} tracts ({100 * tract_share:.1f} %) without population, "
        f"e.g. {without_pop[:2]}, and {int(orphan.sum())} population rows without a tract, e.g. {orphan_ids[:2]}"
        f"{share_text}; more than the "
        f"{100 * max_share:g} % accepted (people.max_unjoined_share): a census vintage mismatch "
        "(2020 tracts, 2010 table) or ids that lost their leading zero (people.geoid_width)?",
        path=population_path,
        field="people.max_unjoined_share",
    )


def _check_overlap(geoms: np.ndarray, ids: np.ndarray, *, max_share: float, path: FilePath) -> None:
    """Refuse tracts that overlap by more than ``max_share`` of their total area (people counted twice)."""
    geoms = _valid(geoms)
    total = float(shapely.area(geoms).sum())
    if total <= 0:
        return
    tree = shapely.STRtree(geoms)
    a, b = tree.query(geoms, predicate="intersects")
    pair = a < b
    a, b = a[pair], b[pair]
    if len(a) == 0:
        return
    overlap = shapely.area(shapely.intersection(geoms[a], geoms[b]))
    share = float(overlap.sum()) / total
    if share <= max_share:
        return
    worst = int(np.argmax(overlap))
    raise InputError(
        f"tracts overlap: {100 * share:.1f} % of their area is covered more than once (above the "
        f"{100 * max_share:g} % accepted), so their people would be counted twice; e.g. {ids[a[worst]]!r} and "
        f"{ids[b[worst]]!r} share {overlap[worst] / 1e6:.3f} km²",
        path=path,
        field="geometry",
    )


def _read_population_csv(path: str | PathLike[str], geoid_column: str, population_column: str) -> pd.DataFrame:
    if not Path(path).exists():
        raise InputError("population file not found", path=path)
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False, na_values=[""])
    except Exception as exc:  # pandas.errors.ParserError, UnicodeDecodeError, EmptyDataError
        raise InputError(f"cannot read population CSV: {exc}", path=path) from None
    if geoid_column not in df.columns and population_column not in df.columns:
        # not the table expected (any text file parses as a CSV): name no column, echo nothing of it
        raise InputError(
            f"not a population table: its first line names neither {geoid_column!r} nor {population_column!r} "
            f"({len(df.columns)} column(s)); expected a CSV with a header such as GEOID,P001001 "
            "(people.population_geoid_column, people.population_column)",
            path=path,
            field=population_column,
        )
    require_columns(df, [geoid_column, population_column], path, "population table")
    return df


def _clip_to_region(tracts: gpd.GeoDataFrame, region: BaseGeometry, path: FilePath) -> gpd.GeoDataFrame:
    """Clip tract geometry to the region; population scaled by the kept area share."""
    geoms = _valid(tracts.geometry.to_numpy())
    if not region.is_valid:
        region = shapely.make_valid(region)
    shapely.prepare(region)
    hit = shapely.intersects(region, geoms)
    clipped = np.array(geoms, dtype=object)
    clipped[hit] = shapely.intersection(geoms[hit], region)
    area_full = shapely.area(geoms)
    area_kept = np.where(hit, shapely.area(clipped), 0.0)
    keep = area_kept > 0
    if not keep.any():
        raise InputError(
            f"no tract intersects the study region (tract bounds {tuple(round(v) for v in tracts.total_bounds)}, "
            f"region bounds {tuple(round(v) for v in region.bounds)})",
            path=path,
            field="geometry",
        )
    share = np.divide(area_kept, area_full, out=np.zeros_like(area_kept), where=area_full > 0)
    out = tracts.loc[keep].copy()
    # polygonal part only: an intersection along a shared edge can add lines
    out = out.set_geometry(
        gpd.GeoSeries([_polygonal(g) for g in clipped[keep]], index=out.index, crs=tracts.crs)
    )
    out["population"] = np.rint(tracts["population"].to_numpy()[keep] * share[keep]).astype("int64")
    return out


def _polygonal(geom: BaseGeometry) -> BaseGeometry:
    if geom.geom_type in ("Polygon", "MultiPolygon"):
        return geom
    parts = [p for p in shapely.get_parts(geom) if p.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts)


def evacuees(
    tracts: gpd.GeoDataFrame,
    flood: gpd.GeoDataFrame,
    water: gpd.GeoDataFrame | None = None,
) -> gpd.GeoDataFrame:
    """Add ``flooded_fraction`` and ``evacuees`` to the tracts.

    flooded_fraction(t) = area(land(t) ∩ flood) / area(land(t)),  clipped to 0..1,
    land(t) = t minus ``water`` (the open water of :func:`pipeline.ingest.hazard.flood_from_dem`;
    None: the whole tract is land), and

    evacuees(t) = population(t) x flooded_fraction(t)

    (the paper: everyone living in the flooded area evacuates; people spread evenly over
    the tract's land). A tract that is all water has flooded_fraction 0. Vectorised: the
    flood is dissolved into disjoint polygons and paired with the tracts by an STRtree.

    Raises
    ------
    InputError
        Missing columns (``geoid``, ``population``), or CRSs that differ.
    """
    require_columns(tracts, ["geoid", "population", "geometry"], None, "tracts")
    require_columns(flood, ["geometry"], None, "flood")
    for name, other in (("flood", flood), ("water", water)):
        if other is not None and len(other) and other.crs != tracts.crs:
            raise InputError(
                f"{name} CRS {other.crs} differs from the tracts CRS {tracts.crs}; reproject first",
                field=f"{name}.crs",
            )
    geoms = _valid(tracts.geometry.to_numpy())
    land = np.array(geoms, dtype=object)
    if water is not None and len(water):
        water_union = shapely.union_all(_valid(water.geometry.to_numpy()))
        shapely.prepare(water_union)
        wet = shapely.intersects(water_union, geoms)
        land[wet] = shapely.difference(geoms[wet], water_union)
    land_area = shapely.area(land)

    flooded_area: np.ndarray = np.zeros(len(tracts))
    if len(flood):
        parts = shapely.get_parts(shapely.union_all(_valid(flood.geometry.to_numpy())))  # disjoint
        parts = parts[shapely.area(parts) > 0]
        if len(parts):
            tree = shapely.STRtree(parts)
            t_idx, f_idx = tree.query(land, predicate="intersects")
            if len(t_idx):
                pair_area = shapely.area(shapely.intersection(land[t_idx], parts[f_idx]))
                flooded_area = np.bincount(t_idx, weights=pair_area, minlength=len(tracts))
    fraction = np.divide(flooded_area, land_area, out=np.zeros(len(tracts)), where=land_area > 0)
    fraction = np.clip(fraction, 0.0, 1.0)
    out = tracts.copy()
    out["flooded_fraction"] = fraction.astype("float64")
    out["evacuees"] = (out["population"].to_numpy(dtype="float64") * fraction).astype("float64")
    return out


def _valid(geoms: np.ndarray) -> np.ndarray:
    """``geoms`` with invalid geometries repaired (:func:`shapely.make_valid`)."""
    geoms = np.asarray(geoms, dtype=object)
    bad = ~shapely.is_valid(geoms) & ~shapely.is_missing(geoms)
    if bad.any():
        geoms = geoms.copy()
        geoms[bad] = shapely.make_valid(geoms[bad])
    return geoms
