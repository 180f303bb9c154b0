"""Plain link-count tables brought in from outside (loop detectors, another simulator).

A link-count table has one row per (link, step): ``link_id`` (text: an id *you* control,
see below), either ``step`` (integer, 0-based) or ``time_s`` (seconds from the start of
step 0, a multiple of the step length), and ``vehicles`` (the time-average number of
vehicles on the link during the step, >= 0; the same quantity as
:func:`pipeline.traffic.matsim.link_occupancy_from_events`). CSV or Parquet.

Which road a ``link_id`` means (:func:`counts_on_roads`): it is matched to the roads
table's ``source_id``, never to ``roads.link_id`` (our own 0..L-1 numbering, which
changes with the region or the OSM extract):

* roads from OSM: ``"<way id>:forward"`` / ``"<way id>:backward"`` (travel along /
  against the way's digitised node order), or the bare ``"<way id>"`` for both
  directions; a way the build cut into several links shares its count over them in
  proportion to their length (vehicles spread evenly along the way);
* roads from a MATSim network: the MATSim link id, one link each.

An id that matches no road is an error naming a few of them, never a silent join.
:func:`read_link_counts` validates a table; :func:`align_counts` places counts on links
given one id per link (exact match).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import InputError

__all__ = ["read_link_counts", "align_counts", "counts_on_roads", "road_keys", "COUNT_COLUMNS"]

#: Columns of a validated link-count table, in order.
COUNT_COLUMNS: tuple[str, ...] = ("link_id", "step", "vehicles")

_MAX_SHOWN = 5


def _rows(mask: np.ndarray) -> str:
    """The first few data rows (1-based, header excluded) where ``mask`` holds, and how many."""
    idx = np.flatnonzero(mask)
    shown = ", ".join(str(i + 1) for i in idx[:_MAX_SHOWN])
    more = f" (and {idx.size - _MAX_SHOWN} more)" if idx.size > _MAX_SHOWN else ""
    return f"{idx.size} row(s): data rows {shown}{more}"


def _read_table(p: Path) -> pd.DataFrame:
    if not p.is_file():
        raise InputError("file not found (expected a link-count CSV or Parquet)", path=p)
    suffix = "".join(p.suffixes[-2:]).lower()
    try:
        if p.suffix.lower() in {".parquet", ".pq"}:
            return pd.read_parquet(p)
        if p.suffix.lower() == ".csv" or suffix in {".csv.gz"}:
            return pd.read_csv(p, dtype={"link_id": "string"}, keep_default_na=True)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise InputError(f"cannot read table: {' '.join(str(exc).split())}", path=p) from None
    raise InputError(f"unknown table format {p.suffix!r}; expected .csv, .csv.gz or .parquet", path=p)


def read_link_counts(path: str | os.PathLike[str], *, step_s: float | None = None) -> pd.DataFrame:
    """Read and validate a link-count table (CSV or Parquet).

    Parameters
    ----------
    path:
        The table: columns ``link_id``, ``vehicles`` and one of ``step`` / ``time_s``.
    step_s:
        Step length, seconds: required when the table gives ``time_s`` rather than
        ``step`` (``step = time_s / step_s``, which must be a whole number).

    Returns
    -------
    DataFrame ``link_id`` (string), ``step`` (int32), ``vehicles`` (float64), sorted by
    ``(link_id, step)``, other columns dropped.

    Raises
    ------
    InputError
        Missing columns (those present are listed); empty link ids; a step that is
        negative or not a whole number; ``time_s`` without ``step_s`` or not on a step
        boundary; vehicles not numbers, NaN/inf or negative (rows named); duplicate
        (link, step) pairs (a few listed).
    """
    p = Path(path)
    raw = _read_table(p)
    present = [str(c) for c in raw.columns]
    time_col = "step" if "step" in raw.columns else ("time_s" if "time_s" in raw.columns else None)
    missing = [c for c in ("link_id", "vehicles") if c not in raw.columns]
    if time_col is None:
        missing.append("step (or time_s)")
    if missing:
        raise InputError(f"column(s) {missing} missing; columns present: {present}", path=p, field=", ".join(missing))

    link = raw["link_id"].astype("string")
    bad_link = (link.isna() | (link.str.strip() == "")).to_numpy(dtype=bool)
    if bad_link.any():
        raise InputError(f"empty link id in {_rows(bad_link)}", path=p, field="link_id")

    vehicles = pd.to_numeric(raw["vehicles"], errors="coerce").astype("float64").to_numpy()
    not_number = np.isnan(vehicles) & raw["vehicles"].notna().to_numpy(dtype=bool)
    if not_number.any():
        raise InputError(f"vehicles is not a number in {_rows(not_number)}", path=p, field="vehicles")
    not_finite = ~np.isfinite(vehicles)
    if not_finite.any():
        raise InputError(f"vehicles is NaN or infinite in {_rows(not_finite)}", path=p, field="vehicles")
    negative = vehicles < 0
    if negative.any():
        raise InputError(f"vehicles is negative in {_rows(negative)}; expected >= 0", path=p, field="vehicles")

    t = pd.to_numeric(raw[time_col], errors="coerce").astype("float64").to_numpy()
    if time_col == "time_s":
        if step_s is None or not step_s > 0:
            raise InputError(
                f"table gives time_s, not step: pass step_s > 0 (got {step_s})", path=p, field="time_s"
            )
        t = t / float(step_s)
    bad_t = ~np.isfinite(t)
    if bad_t.any():
        raise InputError(f"{time_col} is missing or not a number in {_rows(bad_t)}", path=p, field=time_col)
    whole = np.abs(t - np.round(t)) <= 1e-9 * np.maximum(1.0, np.abs(t))
    if not whole.all():
        what = f"not a multiple of step_s={step_s}" if time_col == "time_s" else "not a whole number"
        raise InputError(f"{time_col} {what} in {_rows(~whole)}", path=p, field=time_col)
    step = np.round(t).astype(np.int64)
    if (step < 0).any():
        raise InputError(f"{time_col} is negative in {_rows(step < 0)}", path=p, field=time_col)
    if (step > np.iinfo(np.int32).max).any():
        raise InputError(f"step exceeds int32 in {_rows(step > np.iinfo(np.int32).max)}", path=p, field=time_col)

    out = pd.DataFrame({"link_id": link.str.strip(), "step": step.astype(np.int32), "vehicles": vehicles})
    dup = out.duplicated(["link_id", "step"], keep=False).to_numpy(dtype=bool)
    if dup.any():
        pairs = out.loc[dup, ["link_id", "step"]].drop_duplicates().head(_MAX_SHOWN)
        shown = ", ".join(f"({lid}, {k})" for lid, k in pairs.itertuples(index=False))
        raise InputError(
            f"duplicate (link_id, step) in {_rows(dup)}, e.g. {shown}", path=p, field="link_id, step"
        )
    return out.sort_values(["link_id", "step"], kind="stable").reset_index(drop=True)


def align_counts(
    counts: pd.DataFrame,
    link_ids_in_network: Sequence[str] | np.ndarray | pd.Series,
    *,
    steps: int | None = None,
    source: str | os.PathLike[str] | None = None,
) -> np.ndarray:
    """Dense ``float64[L, K]`` of vehicles, row ``l`` = ``link_ids_in_network[l]``.

    A (link, step) absent from ``counts`` is 0. ``K`` is ``steps`` if given, else the
    largest step + 1. ``source`` only labels errors (the file the counts came from).

    Raises
    ------
    InputError
        Link ids in ``counts`` that are not in the network (how many, and a few of them);
        a step ``>= steps``; ``counts`` lacking a column; duplicate network link ids.
    """
    missing = [c for c in COUNT_COLUMNS if c not in counts.columns]
    if missing:
        raise InputError(
            f"counts lack column(s) {missing}; columns present: {[str(c) for c in counts.columns]}",
            path=source,
            field=", ".join(missing),
        )
    network_ids = pd.Index(pd.array(np.asarray(link_ids_in_network, dtype=object).astype(str), dtype="string"))
    if network_ids.has_duplicates:
        dups = network_ids[network_ids.duplicated()].unique()[:_MAX_SHOWN].tolist()
        raise InputError(f"network link ids are not unique, e.g. {dups}", path=source, field="link_ids_in_network")
    ids = counts["link_id"].astype("string")
    row = network_ids.get_indexer(ids)
    unknown = row < 0
    if unknown.any():
        names = pd.unique(ids[unknown].to_numpy(dtype=object))
        shown = sorted(names.tolist(), key=lambda s: (len(s), s))[:_MAX_SHOWN]
        raise InputError(
            f"{names.size} link id(s) not in the network ({int(unknown.sum())} rows), e.g. {shown}: "
            f"counts for another network?",
            path=source,
            field="link_id",
        )
    step = counts["step"].to_numpy(dtype=np.int64)
    if step.size and step.min() < 0:
        raise InputError("negative step in counts", path=source, field="step")
    n_steps = int(step.max()) + 1 if steps is None and step.size else int(steps or 0)
    if step.size and step.max() >= n_steps:
        raise InputError(
            f"{int((step >= n_steps).sum())} row(s) with step >= steps={n_steps}", path=source, field="step"
        )
    out = np.zeros((len(network_ids), n_steps), dtype=np.float64)
    np.add.at(out, (row, step), counts["vehicles"].to_numpy(dtype=np.float64))
    return out


_DIRECTIONS = (":forward", ":backward")


def road_keys(source_id: Sequence[str] | np.ndarray | pd.Series) -> pd.DataFrame:
    """Every id a count may use for each road link: ``(link, key)`` rows.

    A link's ``source_id`` is one id or a ``;``-list; each id is a key, and an OSM id
    ``"<way>:forward|backward"`` is also reachable by its bare ``"<way>"`` (both
    directions).  ``link`` is the row position of the link.
    """
    ids = pd.Series(np.asarray(source_id, dtype=object)).astype("string")
    if ids.isna().any():
        raise InputError(f"{int(ids.isna().sum())} road link(s) without a source_id", field="roads.source_id")
    parts = ids.str.split(";").explode()
    link = parts.index.to_numpy(dtype=np.int64)
    key = parts.str.strip().to_numpy(dtype=object)
    directed = np.array([k.endswith(_DIRECTIONS) for k in key], dtype=bool)
    bare = np.array([k.rsplit(":", 1)[0] for k in key[directed]], dtype=object)
    out = pd.DataFrame({"link": np.r_[link, link[directed]], "key": np.r_[key, bare]})
    return out.drop_duplicates(ignore_index=True)


def _unknown_ids_error(
    unknown: np.ndarray, n_rows: int, examples: pd.Series, source: str | os.PathLike[str] | None
) -> InputError:
    shown = sorted(unknown.tolist(), key=lambda s: (len(s), s))[:_MAX_SHOWN]
    like = ", ".join(repr(x) for x in examples.head(3).tolist())
    return InputError(
        f"{unknown.size} link id(s) match no road ({n_rows} rows), e.g. {shown}; link_id must be a "
        f"roads.source_id (here like {like}), an OSM way id alone, or a MATSim link id when the "
        "roads are that MATSim network: counts for another network, or links the build dropped "
        "(outside the region, not drivable, not in the largest strongly connected component)?",
        path=source,
        field="link_id",
    )


def counts_on_roads(
    counts: pd.DataFrame,
    source_id: Sequence[str] | np.ndarray | pd.Series,
    length_m: Sequence[float] | np.ndarray | pd.Series,
    *,
    steps: int,
    source: str | os.PathLike[str] | None = None,
) -> tuple[np.ndarray, dict[str, int]]:
    """Dense ``float64[L, K]`` of vehicles on the road links from a link-count table.

    Parameters
    ----------
    counts:
        A validated table (:func:`read_link_counts`): ``link_id``, ``step``, ``vehicles``.
    source_id, length_m:
        Per road link (the roads table's rows, in order): its ``source_id`` and length.
    steps:
        K; a count at a step ``>= steps`` is an error.
    source:
        The file the counts came from (labels errors).

    Each count id ``c`` is matched to the links ``L_c`` whose keys (:func:`road_keys`)
    include it, and its vehicles are spread over them in proportion to length (one link:
    all of it), so Σ_l n[l, k] = Σ_c vehicles(c, k) for every step k.

    Returns
    -------
    (n, report)
        ``report``: ``ids`` (count ids), ``links_counted`` (links that got a count),
        ``ids_on_several_links`` (ids spread over more than one link).

    Raises
    ------
    InputError
        Ids that match no road (how many, a few of them, what roads' ids look like); an
        id given both bare and with a direction (its vehicles would count twice); a step
        ``>= steps``; a road link without ``source_id``.
    """
    missing = [c for c in COUNT_COLUMNS if c not in counts.columns]
    if missing:
        raise InputError(f"counts lack column(s) {missing}", path=source, field=", ".join(missing))
    keys = road_keys(source_id)
    length = np.asarray(length_m, dtype=np.float64)
    ids = counts["link_id"].astype("string").str.strip()
    uniq = pd.Index(pd.unique(ids.to_numpy(dtype=object)))
    known = uniq.isin(keys["key"])
    if not known.all():
        unknown = uniq[~known].to_numpy(dtype=object)
        n_rows = int(ids.isin(unknown).sum())
        raise _unknown_ids_error(unknown, n_rows, pd.Series(source_id).astype("string"), source)
    directed_ways = {i.rsplit(":", 1)[0] for i in uniq if i.endswith(_DIRECTIONS)}
    both = sorted(i for i in uniq if i in directed_ways)
    if both:
        raise InputError(
            f"{len(both)} way id(s) given both alone and with a direction, e.g. {both[:_MAX_SHOWN]}: "
            "their vehicles would count twice",
            path=source,
            field="link_id",
        )
    step = counts["step"].to_numpy(dtype=np.int64)
    if step.size and (step.min() < 0 or step.max() >= steps):
        raise InputError(
            f"{int(((step < 0) | (step >= steps)).sum())} row(s) with step outside 0..{steps - 1}",
            path=source,
            field="step",
        )
    pairs = keys[keys["key"].isin(uniq)].copy()
    pairs["length"] = length[pairs["link"].to_numpy()]
    total = pairs.groupby("key")["length"].transform("sum")
    n_links = pairs.groupby("key")["length"].transform("size")
    pairs["share"] = np.where(total > 0, pairs["length"] / total.where(total > 0, 1.0), 1.0 / n_links)
    rows = pd.DataFrame({"key": ids.to_numpy(dtype=object), "step": step,
                         "vehicles": counts["vehicles"].to_numpy(dtype=np.float64)})
    spread = rows.merge(pairs[["key", "link", "share"]], on="key", how="inner", validate="many_to_many")
    out = np.zeros((len(length), steps), dtype=np.float64)
    np.add.at(out, (spread["link"].to_numpy(), spread["step"].to_numpy()),
              spread["vehicles"].to_numpy() * spread["share"].to_numpy())
    per_key = pairs.groupby("key").size()
    report = {
        "ids": int(len(uniq)),
        "links_counted": int(pairs["link"].nunique()),
        "ids_on_several_links": int((per_key > 1).sum()),
    }
    return out, report
