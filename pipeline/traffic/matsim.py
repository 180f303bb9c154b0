"""MATSim network and events readers: traffic simulated elsewhere, brought in as link counts.

MATSim (Horni, Nagel & Axhausen, *The Multi-Agent Transport Simulation MATSim*, 2016)
writes a road network (``network_v1``/``network_v2`` XML) and a stream of events
(``events_v1`` XML, often gzipped). This module reads both without trusting them:

- parsing is secure (no external entities, no DTD loading, no network access: MATSim
  files carry a ``DOCTYPE`` with a URL, which is never fetched);
- the events file is streamed with :func:`lxml.etree.iterparse`, clearing each element
  as soon as it has been read, so a multi-gigabyte file never sits in memory;
- the occupancy integrals are vectorised with numpy (interval splitting at step
  boundaries, ``bincount``), the Python loop only touches each event once.

The occupancy of a link follows MATSim's QSim semantics: a vehicle is on link ``l`` from
its ``entered link`` (or ``vehicle enters traffic``) event on ``l`` until its
``left link`` (or ``vehicle leaves traffic``, ``vehicle aborts``, or its driver's
``stuckAndAbort``) event on
``l``: a half-open interval ``[t_enter, t_exit)`` in seconds.
"""

from __future__ import annotations

import gzip
import math
import os
import re
import tempfile
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, NamedTuple

import numpy as np
import pandas as pd
from lxml import etree

from pipeline.errors import InputError

if TYPE_CHECKING:
    from pipeline.traffic.demand import Demand
    from pipeline.traffic.engine import Network

__all__ = [
    "MatsimNetwork",
    "Event",
    "VehicleTrip",
    "LinkIntervals",
    "read_network",
    "stream_events",
    "link_intervals_from_events",
    "occupancy_from_intervals",
    "occupancy_frame",
    "link_occupancy_from_events",
    "vehicle_trips_from_events",
    "matsim_counts",
    "parse_matsim_time_s",
    "to_traffic_network",
    "demand_from_trips",
    "is_network_file",
    "roads_from_network",
    "MatsimRoads",
]

#: Event types that move a vehicle onto or off a link.
LINK_EVENT_TYPES: frozenset[str] = frozenset(
    {"entered link", "left link", "vehicle enters traffic", "vehicle leaves traffic", "vehicle aborts", "stuckAndAbort"}
)

_GZIP_MAGIC = b"\x1f\x8b"
_SECURE_PARSER_OPTIONS: dict[str, Any] = {
    "resolve_entities": False,
    "no_network": True,
    "load_dtd": False,
    "dtd_validation": False,
    "huge_tree": False,
}


# --------------------------------------------------------------------------- helpers


def _secure_parser() -> etree.XMLParser:
    """An lxml parser that never expands external entities, loads a DTD or goes online."""
    return etree.XMLParser(remove_comments=True, **_SECURE_PARSER_OPTIONS)


def _open_maybe_gzip(path: Path) -> IO[bytes]:
    """Open ``path`` for binary reading, transparently gunzipping by magic bytes."""
    if not path.is_file():
        raise InputError("file not found (expected a MATSim XML or XML.GZ file)", path=path)
    try:
        with open(path, "rb") as probe:
            head = probe.read(2)
        if head == _GZIP_MAGIC:
            return gzip.open(path, "rb")  # type: ignore[return-value]  # closes its own file
        return open(path, "rb")  # noqa: SIM115 - returned to the caller, closed there
    except OSError as exc:
        raise InputError(f"cannot open file: {exc.strerror}", path=path) from exc


def parse_matsim_time_s(text: str, *, path: str | os.PathLike[str] | None = None, field: str | None = None) -> float:
    """A MATSim time value in seconds: ``"21510.0"``, ``"01:00:00"`` or ``"01:00"``.

    Raises :class:`InputError` naming ``path`` and ``field`` if it is neither.
    """
    value = text.strip()
    try:
        if ":" in value:
            parts = [float(p) for p in value.split(":")]
            if len(parts) == 2:
                parts.append(0.0)
            if len(parts) != 3:
                raise ValueError(value)
            hours, minutes, seconds = parts
            return hours * 3600.0 + minutes * 60.0 + seconds
        return float(value)
    except ValueError:
        raise InputError(
            f"time {text!r} is not seconds or HH:MM:SS", path=path, field=field
        ) from None


# --------------------------------------------------------------------------- network


@dataclass(frozen=True)
class MatsimNetwork:
    """A MATSim road network.

    Attributes
    ----------
    nodes:
        One row per node, file order: ``node_id`` (string), ``x_m``, ``y_m`` (float64, the
        file's coordinates, metres in a projected CRS for MATSim).
    links:
        One row per directed link, file order: ``link_id``, ``from_node``, ``to_node``
        (string), ``length_m``, ``freespeed_mps``, ``capacity_veh_per_h`` (float64: the
        file's capacity per ``capperiod`` converted to vehicles per hour), ``permlanes``
        (float64, lanes), ``modes`` (string, comma-separated; MATSim's default ``car``
        where the attribute is absent).
    name:
        The network's ``name`` attribute, if any.
    capperiod_s:
        The period the file's capacities refer to, seconds (MATSim default 3600).
    attributes:
        Network-level ``<attributes>`` (name → text, never entity-expanded).
    path:
        The file read.
    """

    nodes: pd.DataFrame
    links: pd.DataFrame
    name: str | None = None
    capperiod_s: float = 3600.0
    attributes: dict[str, str] = field(default_factory=dict)
    path: str | None = None

    @property
    def link_ids(self) -> np.ndarray:
        """Link ids (strings) in file order: the row order of every per-link array here."""
        return self.links["link_id"].to_numpy(dtype=object)

    def link_index(self) -> dict[str, int]:
        """Link id → row position in :attr:`links`."""
        return {lid: i for i, lid in enumerate(self.links["link_id"].tolist())}


def _required(elem: etree._Element, attr: str, path: Path, what: str) -> str:
    value = elem.get(attr)
    if value is None:
        ident = elem.get("id")
        where = f"{what}[id={ident}]" if ident is not None else what
        raise InputError(
            f"attribute {attr!r} missing (line {elem.sourceline}); attributes present: {sorted(elem.attrib)}",
            path=path,
            field=f"{where}.{attr}",
        )
    return value


def _float_attr(elem: etree._Element, attr: str, path: Path, what: str, default: str | None = None) -> float:
    text = elem.get(attr, default) if default is not None else _required(elem, attr, path, what)
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise InputError(
            f"value {text!r} is not a number (line {elem.sourceline})",
            path=path,
            field=f"{what}[id={elem.get('id')}].{attr}",
        ) from None
    if not math.isfinite(value):
        raise InputError(
            f"value {text!r} is not finite (line {elem.sourceline})",
            path=path,
            field=f"{what}[id={elem.get('id')}].{attr}",
        )
    return value


def _parse_network_root(p: Path) -> etree._Element:
    """The ``<network>`` root element of a (possibly gzipped) MATSim network file."""
    with _open_maybe_gzip(p) as fh:
        try:
            root = etree.parse(fh, _secure_parser()).getroot()
        except etree.XMLSyntaxError as exc:
            raise InputError(f"not well-formed XML: {exc}", path=p) from None
        except (EOFError, OSError, zlib.error) as exc:
            raise InputError(f"truncated or corrupt compressed file: {exc}", path=p) from None
    if root.tag != "network":
        raise InputError(f"root element is <{root.tag}>, expected <network>", path=p, field="network")
    return root


def _read_nodes(root: etree._Element, p: Path) -> pd.DataFrame:
    """``<nodes><node id x y/>``: one row per node, file order; ids unique."""
    node_ids: list[str] = []
    xs: list[float] = []
    ys: list[float] = []
    for node in root.iterfind("nodes/node"):
        node_ids.append(_required(node, "id", p, "node"))
        xs.append(_float_attr(node, "x", p, "node"))
        ys.append(_float_attr(node, "y", p, "node"))
    if not node_ids:
        raise InputError("no <node> under <network><nodes>", path=p, field="nodes")
    _check_unique(node_ids, p, "node.id")
    return pd.DataFrame(
        {
            "node_id": pd.array(node_ids, dtype="string"),
            "x_m": np.asarray(xs, dtype=np.float64),
            "y_m": np.asarray(ys, dtype=np.float64),
        }
    )


_LINK_FIELDS: tuple[str, ...] = (
    "link_id", "from_node", "to_node", "length_m", "freespeed_mps", "capacity", "permlanes", "modes"
)


def _read_link_rows(links_elem: etree._Element, p: Path) -> dict[str, list[Any]]:
    """``<link id from to length freespeed capacity permlanes modes/>`` as columns of text /
    numbers (``permlanes`` defaults to 1, ``modes`` to MATSim's ``car``); ids unique."""
    rows: dict[str, list[Any]] = {k: [] for k in _LINK_FIELDS}
    for link in links_elem.iterfind("link"):
        rows["link_id"].append(_required(link, "id", p, "link"))
        rows["from_node"].append(_required(link, "from", p, "link"))
        rows["to_node"].append(_required(link, "to", p, "link"))
        rows["length_m"].append(_float_attr(link, "length", p, "link"))
        rows["freespeed_mps"].append(_float_attr(link, "freespeed", p, "link"))
        rows["capacity"].append(_float_attr(link, "capacity", p, "link"))
        rows["permlanes"].append(_float_attr(link, "permlanes", p, "link", default="1"))
        rows["modes"].append(link.get("modes", "car"))
    if not rows["link_id"]:
        raise InputError("no <link> under <network><links>", path=p, field="links")
    _check_unique(rows["link_id"], p, "link.id")
    return rows


def _check_link_ends(rows: dict[str, list[Any]], node_ids: set[str], p: Path) -> None:
    """Every link's ``from`` and ``to`` is a node of ``<nodes>``."""
    for end in ("from_node", "to_node"):
        bad = [(lid, n) for lid, n in zip(rows["link_id"], rows[end]) if n not in node_ids]
        if bad:
            shown = ", ".join(f"link {lid} → node {n}" for lid, n in bad[:5])
            raise InputError(
                f"{len(bad)} link(s) refer to nodes not in <nodes>: {shown}",
                path=p,
                field=f"link.{end.split('_')[0]}",
            )


def _check_link_values(link_ids: list[str], length_m: np.ndarray, freespeed: np.ndarray,
                       capacity: np.ndarray, p: Path) -> None:
    """Lengths and capacities >= 0, free speeds > 0 (a few offending ids named)."""
    for name, bad_mask, expected in (
        ("length", length_m < 0, ">= 0 m"),
        ("freespeed", freespeed <= 0, "> 0 m/s"),
        ("capacity", capacity < 0, ">= 0 veh per capperiod"),
    ):
        if bad_mask.any():
            ids = [link_ids[i] for i in np.flatnonzero(bad_mask)[:5]]
            raise InputError(
                f"{int(bad_mask.sum())} link(s) with {name} not {expected}, e.g. ids {ids}",
                path=p,
                field=f"link.{name}",
            )


def _read_links(root: etree._Element, nodes: pd.DataFrame, p: Path) -> tuple[pd.DataFrame, float]:
    """``<links capperiod>``: one row per link, file order, capacity per hour; and capperiod (s)."""
    links_elem = root.find("links")
    if links_elem is None:
        raise InputError("no <links> element", path=p, field="links")
    capperiod_s = parse_matsim_time_s(links_elem.get("capperiod", "01:00:00"), path=p, field="links.capperiod")
    if capperiod_s <= 0:
        raise InputError(f"capperiod must be > 0 s, got {capperiod_s}", path=p, field="links.capperiod")
    rows = _read_link_rows(links_elem, p)
    _check_link_ends(rows, set(nodes["node_id"].tolist()), p)
    length_m = np.asarray(rows["length_m"], dtype=np.float64)
    freespeed = np.asarray(rows["freespeed_mps"], dtype=np.float64)
    capacity = np.asarray(rows["capacity"], dtype=np.float64)
    _check_link_values(rows["link_id"], length_m, freespeed, capacity, p)
    links = pd.DataFrame(
        {
            "link_id": pd.array(rows["link_id"], dtype="string"),
            "from_node": pd.array(rows["from_node"], dtype="string"),
            "to_node": pd.array(rows["to_node"], dtype="string"),
            "length_m": length_m,
            "freespeed_mps": freespeed,
            "capacity_veh_per_h": capacity * 3600.0 / capperiod_s,
            "permlanes": np.asarray(rows["permlanes"], dtype=np.float64),
            "modes": pd.array(rows["modes"], dtype="string"),
        }
    )
    return links, capperiod_s


def read_network(path: str | os.PathLike[str]) -> MatsimNetwork:
    """Read a MATSim ``network_v1``/``network_v2`` file (``.xml`` or ``.xml.gz``).

    Capacities are converted from vehicles per ``capperiod`` to vehicles per hour:
    ``capacity_veh_per_h = capacity · 3600 / capperiod_s``. Parsing is secure (no
    external entity expansion, no DTD loading, no network access).

    Raises
    ------
    InputError
        File missing or not XML; a node/link attribute missing or not a number; a
        duplicate id; a link whose ``from``/``to`` node is not in ``<nodes>``; a
        non-positive freespeed, a negative length or capacity.
    """
    p = Path(path)
    root = _parse_network_root(p)
    attributes: dict[str, str] = {}
    for attr in root.findall("attributes/attribute"):
        attributes[attr.get("name", "")] = "".join(attr.itertext())
    nodes = _read_nodes(root, p)
    links, capperiod_s = _read_links(root, nodes, p)
    return MatsimNetwork(
        nodes=nodes,
        links=links,
        name=root.get("name"),
        capperiod_s=capperiod_s,
        attributes=attributes,
        path=str(p),
    )


def _check_unique(ids: list[str], path: Path, what: str) -> None:
    seen: set[str] = set()
    dups: list[str] = []
    for i in ids:
        if i in seen:
            dups.append(i)
        seen.add(i)
    if dups:
        raise InputError(f"{len(dups)} duplicate id(s), e.g. {sorted(set(dups))[:5]}", path=path, field=what)


# --------------------------------------------------------------------------- events


class Event(NamedTuple):
    """One MATSim event: ``time_s`` (seconds), ``type`` and its other attributes."""

    time_s: float
    type: str
    attrs: dict[str, str]


def stream_events(path: str | os.PathLike[str], *, types: Iterable[str] | None = None) -> Iterator[Event]:
    """Yield the events of a MATSim events file (``.xml`` or ``.xml.gz``) in file order.

    The file is streamed with :func:`lxml.etree.iterparse` and each ``<event>`` is cleared
    (with the siblings before it) once read: memory stays bounded whatever the file size.

    Parameters
    ----------
    path:
        The events file.
    types:
        If given, only events whose ``type`` is in it are yielded (all are still parsed).

    Raises
    ------
    InputError
        File missing; a truncated gzip or broken XML (the message gives the number of
        events read, the last event time and the line reached); an event without a
        ``time`` or ``type``, or with a time that is not a number.
    """
    p = Path(path)
    wanted = None if types is None else frozenset(types)
    count = 0
    last_time = float("nan")
    fh = _open_maybe_gzip(p)
    try:
        parser = etree.iterparse(fh, events=("end",), tag="event", **_SECURE_PARSER_OPTIONS)
        try:
            for _, elem in parser:
                attrib = elem.attrib
                etype = attrib.get("type")
                ttext = attrib.get("time")
                if etype is None or ttext is None:
                    raise InputError(
                        f"event #{count + 1} (line {elem.sourceline}) lacks 'time' or 'type'; "
                        f"attributes present: {sorted(attrib)}",
                        path=p,
                        field="event",
                    )
                try:
                    time_s = float(ttext)
                except ValueError:
                    time_s = parse_matsim_time_s(ttext, path=p, field=f"event #{count + 1}.time")
                count += 1
                last_time = time_s
                if wanted is None or etype in wanted:
                    attrs = {k: v for k, v in attrib.items() if k != "time" and k != "type"}
                    event = Event(time_s, etype, attrs)
                else:
                    event = None
                # free memory: this element and every already-processed sibling
                elem.clear(keep_tail=False)
                parent = elem.getparent()
                if parent is not None:
                    while elem.getprevious() is not None:
                        del parent[0]
                if event is not None:
                    yield event
        except etree.XMLSyntaxError as exc:
            raise InputError(
                f"broken XML after {count} events (last time {last_time} s), near line {exc.lineno}: {exc.msg}",
                path=p,
                field="events",
            ) from None
        except (EOFError, OSError, zlib.error) as exc:
            raise InputError(
                f"truncated or corrupt compressed file after {count} events (last time {last_time} s): {exc}",
                path=p,
                field="events",
            ) from None
    finally:
        fh.close()


# --------------------------------------------------------------------------- occupancy


@dataclass(frozen=True)
class LinkIntervals:
    """Every stay of a vehicle on a link, as parallel arrays (one entry per stay).

    ``link`` indexes the network's links (file order); ``enter_s``/``exit_s`` bound the
    half-open stay ``[enter_s, exit_s)``; ``open`` marks a stay with no exit event before
    the end of the file (its ``exit_s`` is ``+inf``: counted until the horizon).
    ``last_event_s`` is the time of the last event in the file; ``events`` their count.
    """

    link: np.ndarray  # int64
    vehicle: np.ndarray  # object (str)
    enter_s: np.ndarray  # float64
    exit_s: np.ndarray  # float64
    open: np.ndarray  # bool
    last_event_s: float
    events: int


def _missing_links_error(missing: dict[str, int], path: Path) -> InputError:
    shown = sorted(missing, key=lambda s: (len(s), s))[:5]
    return InputError(
        f"{len(missing)} link id(s) in the events are not in the network "
        f"({sum(missing.values())} events), e.g. {shown}: events file for another network?",
        path=path,
        field="event.link",
    )


def link_intervals_from_events(network: MatsimNetwork, events_path: str | os.PathLike[str]) -> LinkIntervals:
    """Stream an events file and collect each vehicle's stays on links.

    ``entered link`` and ``vehicle enters traffic`` open a stay; ``left link``,
    ``vehicle leaves traffic``, ``vehicle aborts`` and a driver's ``stuckAndAbort`` close it. The Python loop
    does O(1) work per event; all stays go into flat arrays.

    Raises
    ------
    InputError
        Link ids not in ``network`` (a few listed: events file for another network?); a
        vehicle leaving a link it is not on; the errors of :func:`stream_events`.
    """
    p = Path(events_path)
    index = network.link_index()
    missing: dict[str, int] = {}
    on_link: dict[str, tuple[int, float, int]] = {}  # vehicle -> (link index, enter time, slot)
    driver_vehicle: dict[str, str] = {}  # person -> vehicle, for stuckAndAbort
    links: list[int] = []
    vehicles: list[str] = []
    enters: list[float] = []
    exits: list[float] = []
    count = 0
    last_time = float("nan")
    for time_s, etype, attrs in stream_events(p):
        count += 1
        last_time = time_s
        if etype not in LINK_EVENT_TYPES:
            continue
        if etype == "stuckAndAbort":
            vehicle = driver_vehicle.pop(attrs.get("person", ""), None)
            if vehicle is not None and vehicle in on_link:
                _, _, slot = on_link.pop(vehicle)
                exits[slot] = time_s
            continue
        vehicle = attrs.get("vehicle")
        link_id = attrs.get("link")
        if vehicle is None or link_id is None:
            raise InputError(
                f"event #{count} {etype!r} at {time_s} s lacks 'vehicle' or 'link'; "
                f"attributes present: {sorted(attrs)}",
                path=p,
                field="event",
            )
        li = index.get(link_id, -1)
        if li < 0:
            missing[link_id] = missing.get(link_id, 0) + 1
            continue
        if etype == "entered link" or etype == "vehicle enters traffic":
            if etype == "vehicle enters traffic" and "person" in attrs:
                driver_vehicle[attrs["person"]] = vehicle
            if vehicle in on_link:
                prev_li, _, _ = on_link[vehicle]
                raise InputError(
                    f"event #{count} at {time_s} s: vehicle {vehicle}: '{etype}' event for link {link_id} "
                    "while still on link "
                    f"{network.links['link_id'].iat[prev_li]} (no 'left link' in between)",
                    path=p,
                    field="event",
                )
            on_link[vehicle] = (li, time_s, len(links))
            links.append(li)
            vehicles.append(vehicle)
            enters.append(time_s)
            exits.append(math.inf)
        else:  # left link, vehicle leaves traffic, vehicle aborts
            state = on_link.pop(vehicle, None)
            if state is None or state[0] != li:
                where = "no link" if state is None else f"link {network.links['link_id'].iat[state[0]]}"
                raise InputError(
                    f"event #{count} at {time_s} s: vehicle {vehicle}: '{etype}' event for link {link_id}, "
                    f"but the vehicle is on {where}",
                    path=p,
                    field="event",
                )
            exits[state[2]] = time_s
            if etype == "vehicle leaves traffic" and "person" in attrs:
                driver_vehicle.pop(attrs["person"], None)
    if missing:
        raise _missing_links_error(missing, p)
    exit_arr = np.asarray(exits, dtype=np.float64)
    return LinkIntervals(
        link=np.asarray(links, dtype=np.int64),
        vehicle=np.asarray(vehicles, dtype=object),
        enter_s=np.asarray(enters, dtype=np.float64),
        exit_s=exit_arr,
        open=np.isinf(exit_arr),
        last_event_s=last_time,
        events=count,
    )


def occupancy_from_intervals(
    link: np.ndarray,
    enter_s: np.ndarray,
    exit_s: np.ndarray,
    *,
    n_links: int,
    step_s: float,
    start_s: float,
    horizon_s: float,
) -> np.ndarray:
    """Time-average vehicles per link and step, ``n[l, k]``, from stays ``[enter_s, exit_s)``.

    ``n[l, k] = (1 / |S_k|) ∫_{S_k} occupancy_l(t) dt`` with step ``S_k = [start_s + k·step_s,
    min(start_s + (k+1)·step_s, horizon_s))`` for ``k = 0..K-1``, ``K = ceil((horizon_s -
    start_s) / step_s)``. Stays are clipped to ``[start_s, horizon_s]`` (an open stay,
    ``exit_s = inf``, counts until the horizon). Vectorised: a stay inside one step adds its
    length to that step; a stay spanning boundaries adds its partial first and last steps
    and ``step_s`` to each full step between them through a difference array.

    Returns
    -------
    float64 array of shape ``(n_links, K)``, vehicles.
    """
    if not step_s > 0:
        raise InputError(f"step_s must be > 0, got {step_s}", field="step_s")
    if not horizon_s > start_s:
        raise InputError(f"horizon_s ({horizon_s}) must be after start_s ({start_s})", field="horizon_s")
    n_steps = int(math.ceil((horizon_s - start_s) / step_s - 1e-12))
    s = np.clip(np.asarray(enter_s, dtype=np.float64), start_s, horizon_s) - start_s
    e = np.clip(np.asarray(exit_s, dtype=np.float64), start_s, horizon_s) - start_s
    li = np.asarray(link, dtype=np.int64)
    keep = e > s
    s, e, li = s[keep], e[keep], li[keep]
    width = n_steps + 1  # one spare column for stays ending exactly at the horizon
    ks = np.minimum(np.floor(s / step_s).astype(np.int64), n_steps - 1)
    ke = np.minimum(np.floor(e / step_s).astype(np.int64), n_steps)
    same = ks == ke
    size = n_links * width
    base = li * width
    seconds = np.bincount(base[same] + ks[same], weights=e[same] - s[same], minlength=size)
    span = ~same
    if span.any():
        ks2, ke2, s2, e2, b2 = ks[span], ke[span], s[span], e[span], base[span]
        seconds += np.bincount(b2 + ks2, weights=(ks2 + 1) * step_s - s2, minlength=size)
        seconds += np.bincount(b2 + ke2, weights=e2 - ke2 * step_s, minlength=size)
        full = ke2 - ks2 > 1
        diff = np.bincount(b2[full] + ks2[full] + 1, weights=np.full(int(full.sum()), step_s), minlength=size)
        diff -= np.bincount(b2[full] + ke2[full], weights=np.full(int(full.sum()), step_s), minlength=size)
        seconds += np.cumsum(diff.reshape(n_links, width), axis=1).ravel()
    seconds = seconds.reshape(n_links, width)[:, :n_steps]
    step_start = np.arange(n_steps, dtype=np.float64) * step_s
    step_len = np.minimum(step_start + step_s, horizon_s - start_s) - step_start
    return seconds / step_len


def _default_horizon_s(last_event_s: float, *, start_s: float, step_s: float) -> float:
    """The end of the step holding the last event (a whole number of steps from ``start_s``)."""
    k = max(1, int(math.floor((last_event_s - start_s) / step_s)) + 1)
    return start_s + k * step_s


def link_occupancy_from_events(
    network: MatsimNetwork,
    events_path: str | os.PathLike[str],
    *,
    step_s: float = 600.0,
    horizon_s: float | None = None,
    start_s: float = 0.0,
) -> pd.DataFrame:
    """Time-average number of vehicles on each link during each step, from MATSim events.

    Step ``k`` covers ``[start_s + k·step_s, start_s + (k+1)·step_s)`` (MATSim time: seconds
    after midnight, so the default ``start_s = 0`` makes step ``k`` the ``k``-th
    ``step_s`` of the day). A vehicle is on a link from its ``entered link`` / ``vehicle
    enters traffic`` event until its ``left link`` / ``vehicle leaves traffic`` /
    ``stuckAndAbort`` event; a vehicle still on a link when the file ends is counted until
    ``horizon_s``. ``horizon_s`` defaults to the end of the step holding the last event; a
    last step cut short by an explicit horizon is averaged over its part before the horizon.

    Returns
    -------
    DataFrame with one row per (link, step), every link of ``network`` (file order) and
    every step: ``link_id`` (string), ``step`` (int32), ``vehicles`` (float64).

    Raises
    ------
    InputError
        See :func:`link_intervals_from_events`; a non-positive ``step_s``; a horizon not
        after ``start_s``.
    """
    if not step_s > 0:
        raise InputError(f"step_s must be > 0, got {step_s}", field="step_s")
    stays = link_intervals_from_events(network, events_path)
    if horizon_s is None:
        if stays.events == 0:
            raise InputError("events file holds no event: give horizon_s", path=events_path, field="events")
        horizon_s = _default_horizon_s(stays.last_event_s, start_s=start_s, step_s=step_s)
    n = occupancy_from_intervals(
        stays.link,
        stays.enter_s,
        stays.exit_s,
        n_links=len(network.links),
        step_s=step_s,
        start_s=start_s,
        horizon_s=horizon_s,
    )
    return occupancy_frame(network, n)


def occupancy_frame(network: MatsimNetwork, vehicles: np.ndarray) -> pd.DataFrame:
    """Long table ``(link_id, step, vehicles)`` from an array ``vehicles[l, k]``."""
    n_links, n_steps = vehicles.shape
    return pd.DataFrame(
        {
            "link_id": pd.array(np.repeat(network.links["link_id"].to_numpy(dtype=object), n_steps), dtype="string"),
            "step": np.tile(np.arange(n_steps, dtype=np.int32), n_links),
            "vehicles": vehicles.ravel().astype(np.float64),
        }
    )


# --------------------------------------------------------------------------- trips


@dataclass(frozen=True)
class VehicleTrip:
    """One network leg of a vehicle, as MATSim simulated it.

    ``depart_s`` is the driver's ``departure`` event (when the leg was wanted to start;
    ``nan`` if absent), ``enters_traffic_s`` when the vehicle was put on its first link,
    ``route`` the link ids in order (the departure link first), ``entry_times_s`` the time
    it entered each (``enters_traffic_s`` for the first), ``arrival_s`` its ``vehicle
    leaves traffic`` time (``nan`` if the file ends, or the driver aborts, first).
    """

    vehicle: str
    person: str | None
    depart_s: float
    enters_traffic_s: float
    route: tuple[str, ...]
    entry_times_s: tuple[float, ...]
    arrival_s: float


class _LegCollector:
    """Builds vehicle legs from a stream of events, one handler per event type."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.depart_time: dict[str, float] = {}  # person -> last departure time
        self.open_legs: dict[str, dict[str, Any]] = {}  # vehicle -> leg under construction
        self.person_vehicle: dict[str, str] = {}
        self.done: list[VehicleTrip] = []
        self.handlers = {
            "departure": self.departure,
            "vehicle enters traffic": self.enters_traffic,
            "entered link": self.entered_link,
            "vehicle leaves traffic": self.leaves_traffic,
            "vehicle aborts": self.aborts,
            "stuckAndAbort": self.stuck,
        }

    def close(self, vehicle: str, arrival_s: float) -> None:
        leg = self.open_legs.pop(vehicle)
        self.done.append(
            VehicleTrip(
                vehicle=vehicle,
                person=leg["person"],
                depart_s=leg["depart_s"],
                enters_traffic_s=leg["entry"][0],
                route=tuple(leg["route"]),
                entry_times_s=tuple(leg["entry"]),
                arrival_s=arrival_s,
            )
        )

    def close_if_open(self, vehicle: str, arrival_s: float) -> None:
        if vehicle in self.open_legs:
            self.close(vehicle, arrival_s)

    def departure(self, n: int, time_s: float, attrs: dict[str, str]) -> None:
        self.depart_time[attrs.get("person", "")] = time_s

    def enters_traffic(self, n: int, time_s: float, attrs: dict[str, str]) -> None:
        """A leg starts on its departure link (a vehicle still on a leg ends that one)."""
        vehicle, person = attrs.get("vehicle", ""), attrs.get("person")
        self.close_if_open(vehicle, math.nan)
        self.open_legs[vehicle] = {
            "person": person,
            "depart_s": self.depart_time.pop(person, math.nan) if person is not None else math.nan,
            "route": [attrs.get("link", "")],
            "entry": [time_s],
        }
        if person is not None:
            self.person_vehicle[person] = vehicle

    def entered_link(self, n: int, time_s: float, attrs: dict[str, str]) -> None:
        vehicle = attrs.get("vehicle", "")
        leg = self.open_legs.get(vehicle)
        if leg is None:
            raise InputError(
                f"event {n} ({time_s} s): vehicle {vehicle} entered link {attrs.get('link')} "
                "without having entered traffic",
                path=self.path,
                field="event",
            )
        leg["route"].append(attrs.get("link", ""))
        leg["entry"].append(time_s)

    def leaves_traffic(self, n: int, time_s: float, attrs: dict[str, str]) -> None:
        self.close_if_open(attrs.get("vehicle", ""), time_s)

    def aborts(self, n: int, time_s: float, attrs: dict[str, str]) -> None:
        self.close_if_open(attrs.get("vehicle", ""), math.nan)

    def stuck(self, n: int, time_s: float, attrs: dict[str, str]) -> None:
        self.close_if_open(self.person_vehicle.get(attrs.get("person", ""), ""), math.nan)


def vehicle_trips_from_events(events_path: str | os.PathLike[str]) -> list[VehicleTrip]:
    """Recover every vehicle leg (departure, route, per-link entry times) from an events file.

    Returns the legs sorted by ``(enters_traffic_s, vehicle)``; a vehicle with two legs
    (home → work → home) gives two entries.  A leg without a ``vehicle leaves traffic``
    (the vehicle aborts, its driver is stuck, or the file ends) has ``arrival_s = nan``.

    Raises
    ------
    InputError
        An ``entered link`` for a vehicle not in traffic; the errors of :func:`stream_events`.
    """
    p = Path(events_path)
    legs = _LegCollector(p)
    for n, (time_s, etype, attrs) in enumerate(stream_events(p, types=legs.handlers), start=1):
        legs.handlers[etype](n, time_s, attrs)
    for vehicle in list(legs.open_legs):
        legs.close(vehicle, math.nan)
    legs.done.sort(key=lambda t: (t.enters_traffic_s, t.vehicle, t.entry_times_s))
    return legs.done


# --------------------------------------------------------------------------- to our engines


def to_traffic_network(network: MatsimNetwork) -> Network:
    """The MATSim network as the engine-neutral :class:`pipeline.traffic.engine.Network`.

    Link ``l`` of the result is row ``l`` of ``network.links`` (file order); node indices
    are the row positions in ``network.nodes``. ``lanes`` is MATSim's ``permlanes``.

    Raises
    ------
    InputError
        A link our engines cannot carry (zero length, capacity or lanes), via
        :class:`~pipeline.traffic.engine.Network`'s own checks.
    """
    from pipeline.traffic.engine import Network  # local: the readers need no engine

    node_row = pd.Index(network.nodes["node_id"])
    links = network.links
    return Network(
        u=node_row.get_indexer(links["from_node"]).astype(np.int32),
        v=node_row.get_indexer(links["to_node"]).astype(np.int32),
        length_m=links["length_m"].to_numpy(dtype=np.float64),
        freespeed_mps=links["freespeed_mps"].to_numpy(dtype=np.float64),
        lanes=links["permlanes"].to_numpy(dtype=np.float64),
        capacity_veh_per_h=links["capacity_veh_per_h"].to_numpy(dtype=np.float64),
        n_nodes=len(network.nodes),
    )


def demand_from_trips(
    trips: Sequence[VehicleTrip], network: MatsimNetwork, *, use: str = "depart_s"
) -> Demand:
    """MATSim vehicle legs as a :class:`pipeline.traffic.demand.Demand` on :func:`to_traffic_network`.

    Vehicle ``i`` of the demand is ``trips[i]``; its route is the leg's link ids mapped to
    link rows; its departure time is the leg's ``use`` attribute (``depart_s``, the
    driver's wish, or ``enters_traffic_s``, when MATSim let the vehicle onto its link).

    Raises
    ------
    InputError
        A route link id not in ``network``; ``use`` not one of the two attributes.
    """
    from pipeline.traffic.demand import Demand

    if use not in ("depart_s", "enters_traffic_s"):
        raise InputError(f"use must be 'depart_s' or 'enters_traffic_s', got {use!r}", field="use")
    index = network.link_index()
    unknown = sorted({lid for t in trips for lid in t.route if lid not in index})
    if unknown:
        raise _missing_links_error({lid: 1 for lid in unknown}, Path(network.path or ""))
    routes = [np.fromiter((index[lid] for lid in t.route), dtype=np.int64, count=len(t.route)) for t in trips]
    depart = np.array([getattr(t, use) for t in trips], dtype=np.float64)
    return Demand.from_routes(routes, depart, to_traffic_network(network))


# --------------------------------------------------------------------------- as the roads table

_FIRST_ELEMENT = re.compile(rb"<(?![?!])([A-Za-z_][\w.-]*)")


def is_network_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a MATSim network (its XML root element is ``<network>``, plain or
    gzipped), read from its first 64 KiB only."""
    p = Path(path)
    if not p.is_file():
        return False
    try:
        with _open_maybe_gzip(p) as fh:
            head = fh.read(65536)
    except (InputError, OSError, EOFError, zlib.error):
        return False
    m = _FIRST_ELEMENT.search(head)
    return m is not None and m.group(1) == b"network"


@dataclass(frozen=True)
class MatsimRoads:
    """A MATSim network in the shape of the roads stage's output (``links``, ``nodes``,
    ``report``), like :class:`pipeline.ingest.roads.RoadNetwork`."""

    links: Any  # GeoDataFrame
    nodes: Any  # GeoDataFrame
    report: dict[str, Any]


def roads_from_network(network: MatsimNetwork, *, crs: Any, mode: str = "car") -> MatsimRoads:
    """The links of a MATSim network that allow ``mode``, as the roads table.

    One road link per MATSim link, in file order: ``link_id`` 0..L-1, ``u``/``v`` the row
    of its nodes in ``<nodes>``, a straight ``geometry`` between them, MATSim's
    ``length`` (not the geometry's), ``freespeed``, ``permlanes`` as ``lanes``, the
    capacity per hour, ``highway`` = ``"matsim"`` and ``source_id`` = the MATSim link id
    (what link counts and events are matched by).  Nothing is clipped, merged or dropped
    but links without ``mode``: the ids must stay those of the file.  Coordinates are
    taken to be in ``crs`` unless the network's ``coordinateReferenceSystem`` attribute
    names another CRS, which is then transformed to ``crs``.

    Raises
    ------
    InputError
        No link allows ``mode``; a CRS attribute that pyproj cannot read.
    """
    import geopandas as gpd
    import pyproj
    import shapely

    target = pyproj.CRS.from_user_input(crs)
    path = Path(network.path) if network.path else None
    nodes = network.nodes
    xy = nodes[["x_m", "y_m"]].to_numpy(dtype=np.float64)
    given = network.attributes.get("coordinateReferenceSystem")
    if given:
        try:
            source_crs = pyproj.CRS.from_user_input(given.strip())
        except pyproj.exceptions.CRSError:
            raise InputError(f"coordinateReferenceSystem {given!r} is not a CRS pyproj knows",
                             path=path, field="network.attributes") from None
        if source_crs != target:
            tr = pyproj.Transformer.from_crs(source_crs, target, always_xy=True)
            xy = np.column_stack(tr.transform(xy[:, 0], xy[:, 1]))
    links = network.links
    allowed = links["modes"].astype("string").str.split(",").map(lambda ms: mode in [m.strip() for m in ms])
    keep = allowed.to_numpy(dtype=bool)
    if not keep.any():
        raise InputError(f"no link allows mode {mode!r}", path=path, field="link.modes")
    kept = links[keep].reset_index(drop=True)
    row = pd.Index(nodes["node_id"])
    u = row.get_indexer(kept["from_node"]).astype(np.int64)
    v = row.get_indexer(kept["to_node"]).astype(np.int64)
    geometry = shapely.linestrings(np.stack([xy[u], xy[v]], axis=1))
    out = gpd.GeoDataFrame(
        {
            "link_id": np.arange(len(kept), dtype=np.int64),
            "u": u,
            "v": v,
            "geometry": geometry,
            "length_m": kept["length_m"].to_numpy(dtype=np.float64),
            "freespeed_mps": kept["freespeed_mps"].to_numpy(dtype=np.float64),
            "lanes": kept["permlanes"].to_numpy(dtype=np.float64),
            "capacity_veh_per_h": kept["capacity_veh_per_h"].to_numpy(dtype=np.float64),
            "highway": pd.array(["matsim"] * len(kept), dtype="string"),
            "source_id": pd.array(kept["link_id"].to_numpy(dtype=object), dtype="string"),
        },
        geometry="geometry",
        crs=target,
    )
    used = np.unique(np.r_[u, v])
    node_table = gpd.GeoDataFrame(
        {"node_id": used.astype(np.int64), "x_m": xy[used, 0], "y_m": xy[used, 1]},
        geometry=gpd.points_from_xy(xy[used, 0], xy[used, 1]),
        crs=target,
    )
    report = {
        "source": network.path,
        "source_format": "matsim_network",
        "crs": target.to_string(),
        "matsim_links": int(len(links)),
        "links_built": int(len(kept)),
        "links_without_mode_dropped": int((~keep).sum()),
        "nodes": int(len(used)),
        "total_length_km": float(out["length_m"].sum() / 1000.0),
    }
    return MatsimRoads(links=out, nodes=node_table, report=report)


# --------------------------------------------------------------------------- CLI backend


def matsim_counts(
    network_path: str | os.PathLike[str],
    events_path: str | os.PathLike[str],
    *,
    step_minutes: float,
    out_path: str | os.PathLike[str],
    start_s: float = 0.0,
    horizon_s: float | None = None,
) -> dict[str, Any]:
    """Behind ``uavcover matsim-counts NETWORK EVENTS --step-minutes M --out FILE.parquet``.

    Reads the network and events, computes :func:`link_occupancy_from_events` with
    ``step_s = 60·step_minutes`` and writes a Parquet table ``link_id`` (string, MATSim's
    ids), ``step`` (int32), ``vehicles`` (float64: time-average vehicles on the link during
    the step), one row per (link, step). The file is written beside ``out_path`` and renamed
    into place, so a failure never leaves a partial table.

    Returns
    -------
    dict with ``out_path``, ``links``, ``steps``, ``step_minutes``, ``start_s``,
    ``horizon_s``, ``events``, ``stays`` (vehicle stays on links), ``open_stays`` (still on
    a link at the end of the file), ``vehicle_hours`` (Σ vehicles·step length / 3600) and
    ``max_vehicles``.
    """
    if not step_minutes > 0:
        raise InputError(f"step_minutes must be > 0, got {step_minutes}", field="step_minutes")
    step_s = 60.0 * float(step_minutes)
    network = read_network(network_path)
    stays = link_intervals_from_events(network, events_path)
    if horizon_s is None:
        if stays.events == 0:
            raise InputError("events file holds no event: give horizon_s", path=events_path, field="events")
        horizon_s = _default_horizon_s(stays.last_event_s, start_s=start_s, step_s=step_s)
    n = occupancy_from_intervals(
        stays.link, stays.enter_s, stays.exit_s,
        n_links=len(network.links), step_s=step_s, start_s=start_s, horizon_s=horizon_s,
    )
    table = occupancy_frame(network, n)
    out = Path(out_path)
    if not out.parent.is_dir():
        raise InputError("output folder does not exist", path=out.parent, field="out")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        table.to_parquet(tmp, index=False)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    n_steps = n.shape[1]
    step_len = np.minimum((np.arange(n_steps) + 1) * step_s, horizon_s - start_s) - np.arange(n_steps) * step_s
    return {
        "out_path": str(out),
        "links": int(n.shape[0]),
        "steps": int(n_steps),
        "step_minutes": float(step_minutes),
        "start_s": float(start_s),
        "horizon_s": float(horizon_s),
        "events": int(stays.events),
        "stays": int(stays.link.size),
        "open_stays": int(stays.open.sum()),
        "vehicle_hours": float((n * step_len).sum() / 3600.0),
        "max_vehicles": float(n.max()) if n.size else 0.0,
    }
