"""A MATSim-style queue-based mesoscopic traffic model (QSim semantics), vectorised numpy.

Reference: Horni, Nagel & Axhausen (eds.), "The Multi-Agent Transport Simulation MATSim"
(Ubiquity Press, 2016), ch. 1.3 and 4 (the queue model); Gawron (1998), "An iterative
algorithm to determine the dynamic user equilibrium in a traffic simulation model",
Int. J. Mod. Phys. C 9(3). The paper (Malandrino et al., Fig. "matsim-mobility") uses it
to get the vehicles on each road link per 10-minute step.

Model, per directed link l (time advances in steps of ``dt_s``):

- the link is a FIFO queue holding at most ``storage[l]`` vehicles, where
  storage = max(1, floor(length x lanes x storage_capacity_factor / effective vehicle
  length), ceil(c_l x (T_l + 1))) — the first term is MATSim's storage capacity (7.5 m
  per vehicle by default); the second is MATSim's own adjustment so that a short link can
  still carry its flow capacity (here T_l = free-flow steps, c_l = capacity per step);
- a vehicle that entered the link at step s may leave it at the first step s' with
  s' >= s + ceil(length / freespeed / dt) (at least one step): (i) free-flow time;
- only the head of the queue may leave: (ii) FIFO;
- (iii) flow capacity: each link has an accumulator A_l refilled by
  c_l = capacity_veh_per_h / 3600 x dt x flow_capacity_factor per step, split as MATSim's
  QueueWithBuffer does: floor(c_l) vehicles may leave in every step (unused, it is
  lost), and a fractional accumulator F_l, refilled by frac(c_l) in each step in which
  it is below 1 (so its remainder is never thrown away: a 1000 veh/h link passes
  1000 veh/h), lets one more vehicle leave when F_l >= 1 (then F_l -= 1); F_l starts at 1
  when frac(c_l) > 0. Hence at most floor(c_l) + 1 vehicles leave per step and at most
  c_l x n + 1 in any n steps; ``max_outflow_ratio`` reports, per link, the most exits in
  one recording step divided by capacity x step (<= 1 + 1/(c_l x steps per record));
- (iv) the next link must have storage room. Space freed by a vehicle leaving a link
  becomes usable at the next step (a "hole" travels back one link per step; MATSim's
  default frees it at once in node-processing order, its ``withHoles`` option delays it);
- a vehicle at the head of its last link leaves traffic (arrived) under the same flow
  capacity (set ``arrival_flow_limited=False`` for MATSim's immediate arrival);
- a departing vehicle queues off-network in a FIFO waiting buffer of its origin link and
  enters the link (at its upstream end, then travels its full free-flow time) as soon as
  the link has storage room; waiting vehicles never take room a vehicle already on the
  network has claimed in the same step (MATSim gives the queue priority over departures).

Node processing (deterministic): at each step, the ready head vehicles of all links are
handled simultaneously; when more want to enter a link than it has room for, the room
goes to the in-links in a capacity-weighted random order (exponential race key
E/capacity, Efraimidis & Spirakis 2006, i.e. MATSim's capacity-weighted random in-link
selection) drawn from a ``numpy`` generator seeded with ``seed``: the same inputs always
give the same result. Links that can pass several vehicles per step repeat the handling
("rounds") until nothing more moves.

Each rule is a named step below: :func:`freeflow_steps` (i), :class:`LinkQueues` (ii, the
FIFO ring buffers, and iv, the room a link has this step), :func:`flow_capacity_per_step`,
:func:`split_flow_capacity` and :class:`FlowAccumulator` (iii), :func:`storage_capacity_veh`
(iv), :class:`DepartureBuffer` (the waiting buffer), :func:`capacity_weighted_order` (node
processing), :class:`Recorder` (time averages per recording step); :func:`simulate_queue`
only sequences them.

Speed: per step only the links with a ready head vehicle are touched (plus a handful of
O(L) array operations); steps in which nothing can happen (no ready head, no waiting
vehicle, no departure) are skipped in one jump, and the run stops once every vehicle has
arrived.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.errors import InputError
from pipeline.traffic.demand import Demand
from pipeline.traffic.engine import ConservationError, Network, ProgressCallback, TrafficResult

_NEVER = np.iinfo(np.int64).max // 4
_EPS = 1e-9


# --------------------------------------------------------------------------- link parameters
def freeflow_steps(freeflow_time_s: np.ndarray, dt_s: float) -> np.ndarray:
    """Rule (i): the steps a vehicle needs on each link, ceil(length / freespeed / dt), >= 1."""
    return np.maximum(np.ceil(np.asarray(freeflow_time_s, dtype=np.float64) / dt_s - _EPS), 1).astype(np.int64)


def flow_capacity_per_step(
    capacity_veh_per_h: np.ndarray, dt_s: float, flow_capacity_factor: float = 1.0
) -> np.ndarray:
    """Rule (iii): c_l = capacity_veh_per_h / 3600 x dt x flowCapacityFactor, vehicles per step."""
    capacity_veh_per_h = np.asarray(capacity_veh_per_h, dtype=np.float64)
    return capacity_veh_per_h / 3600.0 * dt_s * flow_capacity_factor


def split_flow_capacity(cap_step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rule (iii), MATSim's QueueWithBuffer: c_l as floor(c_l) whole vehicles per step (lost
    when unused) and its fractional part frac(c_l), which feeds the accumulator F_l.

    Returns ``(flow_int, flow_frac)``; a fractional part below 1e-9 counts as 0.
    """
    flow_int = np.floor(cap_step + _EPS)  # whole vehicles per step (MATSim's integer part)
    flow_frac = np.clip(cap_step - flow_int, 0.0, None)  # its fractional part
    flow_frac[flow_frac < _EPS] = 0.0
    return flow_int, flow_frac


def storage_capacity_veh(
    length_m: np.ndarray,
    lanes: np.ndarray,
    *,
    effective_vehicle_length_m: float = 7.5,
    storage_capacity_factor: float = 1.0,
    flow_capacity_per_step: np.ndarray | None = None,
    freeflow_steps: np.ndarray | None = None,
) -> np.ndarray:
    """Rule (iv): storage capacity (vehicles) of each link, MATSim's length x lanes / cell size.

    max(1, floor(length_m x lanes x storage_capacity_factor / effective_vehicle_length_m)),
    raised to ceil(c x (T + 1)) when flow capacity per step c and free-flow steps T are
    given (so that the link can hold what it must pass at capacity).
    """
    raw = np.floor(
        np.asarray(length_m) * np.asarray(lanes) * storage_capacity_factor
        / effective_vehicle_length_m
        + _EPS
    )
    storage = np.maximum(raw, 1.0)
    if flow_capacity_per_step is not None and freeflow_steps is not None:
        storage = np.maximum(
            storage, np.ceil(flow_capacity_per_step * (freeflow_steps + 1.0) - _EPS)
        )
    return storage.astype(np.int64)


def capacity_weighted_order(next_link: np.ndarray, in_weight: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Node processing: the order in which vehicles wanting to enter links are served.

    Grouped by the link they want to enter; within a group, a capacity-weighted random
    order of their in-links: key E / w with E ~ Exp(1) (Efraimidis & Spirakis 2006), so the
    in-link of weight w_i comes first with probability w_i / Σ w, as MATSim's node picks an
    in-link.  No random number is drawn for fewer than two vehicles.
    """
    if next_link.size <= 1:
        return np.arange(next_link.size)
    key = rng.exponential(size=next_link.size) / in_weight
    return np.lexsort((key, next_link))


def _group_rank(keys_sorted: np.ndarray) -> np.ndarray:
    """Rank of each element within its run of equal keys (keys already sorted)."""
    n = len(keys_sorted)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    start = np.ones(n, dtype=bool)
    start[1:] = keys_sorted[1:] != keys_sorted[:-1]
    idx = np.arange(n)
    first = np.maximum.accumulate(np.where(start, idx, 0))
    return idx - first


# --------------------------------------------------------------------------- model state
class FlowAccumulator:
    """Rule (iii): how many vehicles each link may still pass in the current step.

    ``acc_l = floor(c_l) + F_l``; a vehicle may leave while ``acc_l >= 1`` and takes 1 from
    it.  At the end of a step F_l keeps its unused part (the whole part is lost) and, while
    below 1, is refilled by frac(c_l) per step, so the remainder is never thrown away (a
    1000 veh/h link passes 1000 veh/h).  F_l starts at 1 where frac(c_l) > 0 (MATSim's
    QueueWithBuffer), so a link's first vehicle is not held back.
    """

    def __init__(self, flow_int: np.ndarray, flow_frac: np.ndarray) -> None:
        self.flow_int = flow_int
        self.flow_frac = flow_frac
        self.frac_acc = (flow_frac > 0).astype(np.float64)  # F_l (MATSim starts it at 1)
        self.acc = flow_int + self.frac_acc  # what may leave in the current step

    @property
    def max_per_step(self) -> np.ndarray:
        """The most vehicles one step can pass: floor(c_l) + 1 where frac(c_l) > 0."""
        return self.flow_int + (self.flow_frac > 0)

    def may_pass(self, links: np.ndarray) -> np.ndarray:
        """bool per link: one more vehicle may leave it in this step."""
        return self.acc[links] >= 1.0 - _EPS

    def take(self, links: np.ndarray) -> None:
        """One vehicle left each of ``links`` (each listed at most once)."""
        self.acc[links] -= 1.0

    def refill(self, m: int) -> None:
        """End of ``m`` steps without a pass: keep F's unused part, refill it while below 1."""
        np.minimum(self.acc, self.frac_acc, out=self.frac_acc)
        np.maximum(self.frac_acc, 0.0, out=self.frac_acc)
        low = (self.frac_acc < 1.0 - _EPS) & (self.flow_frac > 0)
        if low.any():
            need = np.ceil((1.0 - _EPS - self.frac_acc[low]) / self.flow_frac[low])
            self.frac_acc[low] += self.flow_frac[low] * np.minimum(float(m), need)
        np.add(self.flow_int, self.frac_acc, out=self.acc)


class LinkQueues:
    """Rules (ii) and (iv): every link a FIFO ring buffer holding at most ``storage`` vehicles.

    Only the head of a queue may leave (ii), once its free-flow time is over (i).  The
    room of a link in a step (iv) is its storage minus the vehicles it held when the step
    began and those that entered since: the place a leaving vehicle frees is usable from
    the next step on (spill-back: the hole travels back one link per step).
    """

    def __init__(self, storage: np.ndarray, freeflow_steps: np.ndarray, n_vehicles: int) -> None:
        n_links = len(storage)
        self.storage = storage
        self.freeflow_steps = freeflow_steps
        self.off = np.zeros(n_links, dtype=np.int64)
        np.cumsum(storage[:-1], out=self.off[1:])
        self.buf = np.full(int(storage.sum()), -1, dtype=np.int64)
        self.head = np.zeros(n_links, dtype=np.int64)
        self.occ = np.zeros(n_links, dtype=np.int64)
        self.slots = np.zeros(n_links, dtype=np.int64)  # occupancy at step start + entries since
        self.head_ready = np.full(n_links, _NEVER, dtype=np.int64)  # step the head may leave
        self.veh_ready = np.full(n_vehicles, _NEVER, dtype=np.int64)
        self.peak_occ = np.zeros(n_links, dtype=np.int64)

    def start_step(self) -> None:
        """A new step: the room counted from the occupancy now (rule iv)."""
        np.copyto(self.slots, self.occ)

    def end_step(self) -> None:
        np.maximum(self.peak_occ, self.occ, out=self.peak_occ)

    def ready(self, s: int) -> np.ndarray:
        """Links whose head vehicle may leave at step ``s``."""
        return np.flatnonzero(self.head_ready <= s)

    def heads(self, links: np.ndarray) -> np.ndarray:
        """The head vehicle of each of ``links`` (non-empty links only)."""
        return self.buf[self.off[links] + self.head[links]]

    def room(self, links: np.ndarray) -> np.ndarray:
        """Places left on each link in this step (rule iv)."""
        return self.storage[links] - self.slots[links]

    def push(self, links: np.ndarray, vehs: np.ndarray, rank: np.ndarray, s: int) -> None:
        """Vehicles enter the tails of ``links`` at step ``s`` (``rank``: order among the
        entries to one link); each may leave after the link's free-flow steps (rule i)."""
        slot = self.off[links] + (self.head[links] + self.occ[links] + rank) % self.storage[links]
        self.buf[slot] = vehs
        np.add.at(self.occ, links, 1)
        np.add.at(self.slots, links, 1)
        self.veh_ready[vehs] = s + self.freeflow_steps[links]
        self.head_ready[links] = self.veh_ready[self.heads(links)]

    def pop(self, links: np.ndarray) -> np.ndarray:
        """The heads of ``links`` (each at most once) leave; returns the links not yet empty."""
        self.head[links] = (self.head[links] + 1) % self.storage[links]
        self.occ[links] -= 1
        nonempty = links[self.occ[links] > 0]
        self.head_ready[links] = _NEVER
        self.head_ready[nonempty] = self.veh_ready[self.heads(nonempty)]
        return nonempty


class DepartureBuffer:
    """Departing vehicles wait off-network in a FIFO per origin link (by departure step,
    then vehicle index) and enter the link, at its upstream end, as soon as it has room;
    they enter after the vehicles on the network have moved (MATSim gives the queue
    priority over departures)."""

    def __init__(self, origin: np.ndarray, depart_s: np.ndarray, dt_s: float, n_links: int) -> None:
        V = len(origin)
        dep_step = np.ceil(np.asarray(depart_s, dtype=np.float64) / dt_s - _EPS).astype(np.int64)
        dep_step = np.maximum(dep_step, 0)
        self.wait_order = np.lexsort((np.arange(V), dep_step, origin))  # per-link FIFO by departure
        self.wptr = np.zeros(n_links + 1, dtype=np.int64)
        np.cumsum(np.bincount(origin, minlength=n_links), out=self.wptr[1:])
        self.glob_order = np.argsort(dep_step, kind="stable")
        self.glob_dep = dep_step[self.glob_order]
        self.origin = origin
        self.next = 0  # next vehicle (in glob_order) to depart
        self.departed = np.zeros(n_links, dtype=np.int64)  # per origin link
        self.admitted = np.zeros(n_links, dtype=np.int64)

    def next_departure(self) -> int:
        """The step of the next departure (``_NEVER`` once all have departed)."""
        return int(self.glob_dep[self.next]) if self.next < len(self.glob_dep) else _NEVER

    def depart(self, s: int) -> int:
        """Vehicles departing by step ``s`` join their origin's buffer; returns how many."""
        if self.next >= len(self.glob_dep) or self.glob_dep[self.next] > s:
            return 0
        last = int(np.searchsorted(self.glob_dep, s, side="right"))
        np.add.at(self.departed, self.origin[self.glob_order[self.next : last]], 1)
        n = last - self.next
        self.next = last
        return n

    def admit(self, room: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Waiting vehicles that enter their origin link now, ``room(links)`` giving the
        places left on links: returns ``(links, vehicles, rank among the entries to one link)``."""
        wl = np.flatnonzero(self.departed > self.admitted)
        n_in = np.minimum(self.departed[wl] - self.admitted[wl], room(wl))
        sel = n_in > 0
        wl, n_in = wl[sel], n_in[sel]
        if not wl.size:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
        links_rep = np.repeat(wl, n_in)
        rank = np.arange(int(n_in.sum())) - np.repeat(np.cumsum(n_in) - n_in, n_in)
        vehs = self.wait_order[self.wptr[links_rep] + self.admitted[links_rep] + rank]
        self.admitted[wl] += n_in
        return links_rep, vehs, rank


class OutflowCounter:
    """Exits per link that used flow capacity: the most in one step (checked against rule
    iii) and the most in one recording step (``max_outflow_ratio``)."""

    def __init__(self, n_links: int) -> None:
        self.step = np.zeros(n_links, dtype=np.int64)
        self.peak_step = np.zeros(n_links, dtype=np.int64)
        self.record = np.zeros(n_links, dtype=np.int64)  # exits during the current recording step
        self.peak_record = np.zeros(n_links, dtype=np.int64)
        self._touched: list[np.ndarray] = []

    def count(self, links: np.ndarray) -> None:
        self.step[links] += 1
        self._touched.append(links)

    def end_step(self) -> None:
        if self._touched:
            t_all = np.concatenate(self._touched)
            self.peak_step[t_all] = np.maximum(self.peak_step[t_all], self.step[t_all])
            self.record[t_all] += self.step[t_all]
            self.step[t_all] = 0
            self._touched = []

    def close_record(self) -> None:
        np.maximum(self.peak_record, self.record, out=self.peak_record)
        self.record[:] = 0


@dataclass
class Counts:
    """Vehicles departed (cumulative), waiting off-network, on a link, arrived (cumulative)."""

    departed: int = 0
    waiting: int = 0
    on_network: int = 0
    arrived: int = 0


class Recorder:
    """Time averages per recording step of ``spr`` simulation steps: the occupancy of each
    link, and the waiting / on-network counts; the cumulative counts at each step's end."""

    def __init__(self, n_links: int, n_records: int, spr: int, outflow: OutflowCounter) -> None:
        K = n_records
        self.spr = spr
        self.outflow = outflow
        self.link_vehicles = np.zeros((n_links, K), dtype=np.float64)
        self.departed = np.zeros(K, dtype=np.int64)
        self.waiting = np.zeros(K, dtype=np.int64)
        self.on_network = np.zeros(K, dtype=np.int64)
        self.arrived = np.zeros(K, dtype=np.int64)
        self.waiting_mean = np.zeros(K)
        self.on_network_mean = np.zeros(K)
        self._occ_int = np.zeros(n_links, dtype=np.float64)
        self._scal_int = np.zeros(2)  # waiting, on_network integrals (in steps)
        self.k = 0  # next record to close
        self._in_rec = 0  # steps accumulated into the current record

    def advance(self, m: int, occ: np.ndarray, c: Counts) -> None:
        """The occupancy ``occ`` and the counts hold for the next ``m`` steps: integrate them,
        closing the records they complete."""
        K = len(self.departed)
        while m > 0 and self.k < K:
            take = min(m, self.spr - self._in_rec)
            np.add(self._occ_int, occ * float(take), out=self._occ_int)
            self._scal_int[0] += c.waiting * take
            self._scal_int[1] += c.on_network * take
            self._in_rec += take
            m -= take
            if self._in_rec == self.spr:
                if int(occ.sum()) != c.on_network:
                    raise ConservationError(
                        f"step {self.k}: vehicles on links {int(occ.sum())} != on_network {c.on_network}"
                    )
                self._close(self.spr, c)
                self.outflow.close_record()

    def finish(self, c: Counts) -> None:
        """A last, partial record (a horizon that is not a whole number of records)."""
        if self.k < len(self.departed):
            self._close(max(self._in_rec, 1), c)

    def _close(self, n_steps: int, c: Counts) -> None:
        k = self.k
        self.link_vehicles[:, k] = self._occ_int / n_steps
        self.waiting_mean[k] = self._scal_int[0] / n_steps
        self.on_network_mean[k] = self._scal_int[1] / n_steps
        self.departed[k], self.waiting[k] = c.departed, c.waiting
        self.on_network[k], self.arrived[k] = c.on_network, c.arrived
        self._occ_int[:] = 0.0
        self._scal_int[:] = 0.0
        self._in_rec = 0
        self.k += 1


class Routes:
    """Each vehicle's route (CSR) and where it is on it; entry and arrival times."""

    def __init__(self, route_ptr: np.ndarray, route_links: np.ndarray, record_enter_times: bool) -> None:
        V = len(route_ptr) - 1
        self.ptr = route_ptr
        self.links = route_links
        self.last_pos = np.diff(route_ptr) - 1
        self.pos = np.zeros(V, dtype=np.int64)
        self.arrive_s = np.full(V, np.nan)
        self.enter_s = np.full(len(route_links), np.nan) if record_enter_times else None

    @property
    def origin(self) -> np.ndarray:
        return self.links[self.ptr[:-1]] if len(self.pos) else np.zeros(0, np.int64)

    def on_last_link(self, vehs: np.ndarray) -> np.ndarray:
        return self.pos[vehs] == self.last_pos[vehs]

    def next_link(self, vehs: np.ndarray) -> np.ndarray:
        return self.links[self.ptr[vehs] + self.pos[vehs] + 1]

    def entered(self, vehs: np.ndarray, t_s: float) -> None:
        if self.enter_s is not None:
            self.enter_s[self.ptr[vehs] + self.pos[vehs]] = t_s


# --------------------------------------------------------------------------- the run
class _Run:
    """One simulation: the model's state, and the two things that happen within a step."""

    def __init__(self, network: Network, demand: Demand, rptr: np.ndarray, rlinks: np.ndarray, *,
                 dt_s: float, effective_vehicle_length_m: float, flow_capacity_factor: float,
                 storage_capacity_factor: float, arrival_flow_limited: bool,
                 record_enter_times: bool, seed: int) -> None:
        L = network.n_links
        fft = freeflow_steps(network.freeflow_time_s, dt_s)
        self.cap_step = flow_capacity_per_step(network.capacity_veh_per_h, dt_s, flow_capacity_factor)
        self.flow = FlowAccumulator(*split_flow_capacity(self.cap_step))
        storage = storage_capacity_veh(
            network.length_m,
            network.lanes,
            effective_vehicle_length_m=effective_vehicle_length_m,
            storage_capacity_factor=storage_capacity_factor,
            flow_capacity_per_step=self.cap_step,
            freeflow_steps=fft.astype(np.float64),
        )
        self.queues = LinkQueues(storage, fft, demand.n_vehicles)
        self.routes = Routes(rptr, rlinks, record_enter_times)
        self.buffer = DepartureBuffer(self.routes.origin, demand.depart_s, dt_s, L)
        self.outflow = OutflowCounter(L)
        self.counts = Counts()
        self.weight = network.capacity_veh_per_h  # in-link selection weight
        self.rng = np.random.default_rng(seed)
        self.dt_s = dt_s
        self.arrival_flow_limited = arrival_flow_limited

    def step(self, s: int) -> None:
        """Step ``s``: departures, node processing until nothing more moves, then waiting
        vehicles onto their origin links."""
        n = self.buffer.depart(s)
        self.counts.departed += n
        self.counts.waiting += n
        self.queues.start_step()
        cand = self.queues.ready(s)
        while cand.size:
            cand = self._node_round(cand, s)
        if self.counts.waiting:
            self._admit_waiting(s)
        self.outflow.end_step()
        self.queues.end_step()

    def _ready_heads(self, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Of the links with a ready head: those that may let it go now (rule iii: flow
        capacity, for arrivals too unless ``arrival_flow_limited`` is off); their heads and
        whether each is on its last link."""
        if self.arrival_flow_limited:
            cand = cand[self.flow.may_pass(cand)]
        heads = self.queues.heads(cand)
        last = self.routes.on_last_link(heads)
        if not self.arrival_flow_limited:
            keep = last | self.flow.may_pass(cand)
            cand, heads, last = cand[keep], heads[keep], last[keep]
        return cand, heads, last

    def _node_round(self, cand: np.ndarray, s: int) -> np.ndarray:
        """One round of node processing over the links ``cand`` whose head is ready: heads
        on their last link arrive, others enter their next link where it has room (rule
        iv), served in capacity-weighted random order.  Returns the links to try again."""
        cand, heads, last = self._ready_heads(cand)
        if cand.size == 0:
            return cand
        mv = ~last
        m_links, m_veh = cand[mv], heads[mv]
        nl = self.routes.next_link(m_veh)
        order = capacity_weighted_order(nl, self.weight[m_links], self.rng)
        nl_s = nl[order]
        rank = _group_rank(nl_s)
        ok = rank < self.queues.room(nl_s)
        moved_from, moved = m_links[order][ok], m_veh[order][ok]
        into, into_rank = nl_s[ok], rank[ok]
        arrived_from, arrived = cand[last], heads[last]
        exits = np.concatenate([arrived_from, moved_from])
        if exits.size == 0:
            return exits
        flow_limited = exits if self.arrival_flow_limited else moved_from
        self.flow.take(flow_limited)
        self.outflow.count(flow_limited)
        nonempty = self.queues.pop(exits)
        if arrived.size:
            self.routes.arrive_s[arrived] = s * self.dt_s
            self.queues.veh_ready[arrived] = _NEVER
            self.counts.arrived += arrived.size
            self.counts.on_network -= arrived.size
        if moved.size:
            self.routes.pos[moved] += 1
            self.queues.push(into, moved, into_rank, s)
            self.routes.entered(moved, s * self.dt_s)
        return nonempty[self.queues.head_ready[nonempty] <= s]

    def _admit_waiting(self, s: int) -> None:
        links, vehs, rank = self.buffer.admit(self.queues.room)
        if links.size:
            self.queues.push(links, vehs, rank, s)
            self.routes.entered(vehs, s * self.dt_s)
            self.counts.waiting -= links.size
            self.counts.on_network += links.size

    def next_event(self, s: int, n_steps: int) -> int:
        """The next step at which something can happen (``s`` if vehicles wait): a ready
        head or a departure; steps before it can be skipped in one jump."""
        if self.counts.waiting:
            return s
        nxt = int(self.queues.head_ready.min()) if self.counts.on_network else _NEVER
        return min(nxt, self.buffer.next_departure(), n_steps)


def _check_arguments(
    network: Network, demand: Demand, horizon_s: float, record_step_s: float, dt_s: float,
    effective_vehicle_length_m: float, flow_capacity_factor: float, storage_capacity_factor: float,
) -> tuple[int, np.ndarray, np.ndarray]:
    """Steps per record, and the demand's routes (CSR) after checking them."""
    if not dt_s > 0 or not horizon_s > 0 or not record_step_s > 0:
        raise InputError(
            f"dt_s={dt_s}, horizon_s={horizon_s}, record_step_s={record_step_s}: all must be > 0",
            field="simulate_queue",
        )
    spr_f = record_step_s / dt_s
    spr = int(round(spr_f))
    if abs(spr_f - spr) > 1e-9 or spr < 1:
        raise InputError(
            f"record_step_s ({record_step_s}) must be a whole multiple of dt_s ({dt_s})",
            field="record_step_s",
        )
    if not effective_vehicle_length_m > 0 or not flow_capacity_factor > 0 or not storage_capacity_factor > 0:
        raise InputError(
            "effective_vehicle_length_m, flow_capacity_factor and storage_capacity_factor must be > 0",
            field="simulate_queue",
        )
    V, L = demand.n_vehicles, network.n_links
    rptr = np.asarray(demand.route_ptr, dtype=np.int64)
    rlinks = np.asarray(demand.route_links, dtype=np.int64)
    if rptr.shape != (V + 1,) or (V and (np.any(np.diff(rptr) < 1) or rptr[-1] != len(rlinks))):
        raise InputError("route_ptr must be int64[V+1] with non-empty routes", field="demand.route_ptr")
    if rlinks.size and (rlinks.min() < 0 or rlinks.max() >= L):
        raise InputError(f"route links must lie in 0..{L - 1}", field="demand.route_links")
    return spr, rptr, rlinks


def _check_invariants(run: _Run) -> None:
    """Storage never exceeded (iv), outflow per step never above floor(c) + 1 (iii)."""
    q = run.queues
    if np.any(q.peak_occ > q.storage):
        bad = int(np.flatnonzero(q.peak_occ > q.storage)[0])
        raise ConservationError(f"link {bad}: {q.peak_occ[bad]} vehicles > storage {q.storage[bad]}")
    per_step_cap = np.maximum(run.flow.max_per_step, 1.0)
    if np.any(run.outflow.peak_step > per_step_cap):
        bad = int(np.flatnonzero(run.outflow.peak_step > per_step_cap)[0])
        raise ConservationError(f"link {bad}: outflow {run.outflow.peak_step[bad]} per step above capacity")


def simulate_queue(
    network: Network,
    demand: Demand,
    *,
    horizon_s: float,
    record_step_s: float = 600.0,
    dt_s: float = 1.0,
    effective_vehicle_length_m: float = 7.5,
    flow_capacity_factor: float = 1.0,
    storage_capacity_factor: float = 1.0,
    arrival_flow_limited: bool = True,
    record_enter_times: bool = False,
    seed: int = 0,
    progress: ProgressCallback | None = None,
) -> TrafficResult:
    """Run the queue model; return vehicles per link per recording step and the counts.

    Parameters
    ----------
    network, demand:
        The road links and the vehicles (origin link, departure, route in CSR).
    horizon_s:
        Simulated time (s); recording steps K = ceil(horizon_s / record_step_s).
    record_step_s:
        Recording step (s), a whole multiple of ``dt_s`` (paper: 600 s).
    dt_s:
        Simulation time step (s); MATSim uses 1 s.
    effective_vehicle_length_m:
        Road length one vehicle occupies in a queue (MATSim default 7.5 m).
    flow_capacity_factor, storage_capacity_factor:
        MATSim's ``flowCapacityFactor`` / ``storageCapacityFactor`` (scale capacities,
        e.g. for a sample of the population).
    arrival_flow_limited:
        Whether arriving vehicles use the last link's flow capacity (default True).
    record_enter_times:
        Also return each vehicle's entry time into each route link.
    seed:
        Seed of the node-processing order.
    progress:
        Optional callback(fraction of the horizon simulated).

    Returns
    -------
    TrafficResult
        ``link_vehicles[l, k]`` = time-average vehicles on link l during step k, and the
        departed / waiting / on_network / arrived counts per step.
    """
    t_wall = time.perf_counter()
    spr, rptr, rlinks = _check_arguments(network, demand, horizon_s, record_step_s, dt_s,
                                         effective_vehicle_length_m, flow_capacity_factor,
                                         storage_capacity_factor)
    V = demand.n_vehicles
    K = int(np.ceil(horizon_s / record_step_s - _EPS))
    n_steps = int(np.ceil(horizon_s / dt_s - _EPS))
    run = _Run(network, demand, rptr, rlinks, dt_s=dt_s, effective_vehicle_length_m=effective_vehicle_length_m,
               flow_capacity_factor=flow_capacity_factor, storage_capacity_factor=storage_capacity_factor,
               arrival_flow_limited=arrival_flow_limited, record_enter_times=record_enter_times, seed=seed)
    rec = Recorder(network.n_links, K, spr, run.outflow)
    s = 0
    next_progress = 0.0
    while s < n_steps:
        run.step(s)
        rec.advance(1, run.queues.occ, run.counts)
        run.flow.refill(1)
        s += 1
        if progress is not None and s / n_steps >= next_progress:
            progress(min(s / n_steps, 1.0))
            next_progress += 0.01
        if run.counts.arrived == V:
            break
        nxt = run.next_event(s, n_steps)  # jump over steps where nothing can happen
        if nxt > s:
            rec.advance(nxt - s, run.queues.occ, run.counts)
            run.flow.refill(nxt - s)
            s = nxt
    if s < n_steps:  # the rest of the horizon (nothing moves any more, or everything arrived)
        rec.advance(n_steps - s, run.queues.occ, run.counts)
    rec.finish(run.counts)
    if progress is not None:
        progress(1.0)
    _check_invariants(run)
    result = TrafficResult(
        link_vehicles=rec.link_vehicles,
        step_s=float(record_step_s),
        departed=rec.departed,
        waiting=rec.waiting,
        on_network=rec.on_network,
        arrived=rec.arrived,
        waiting_mean=rec.waiting_mean,
        on_network_mean=rec.on_network_mean,
        max_occupancy_ratio=run.queues.peak_occ / run.queues.storage,
        max_outflow_ratio=np.maximum(run.outflow.peak_record, run.outflow.record) / (run.cap_step * spr),
        enter_time_s=run.routes.enter_s,
        arrive_time_s=run.routes.arrive_s,
    )
    result.check_conservation()
    c = run.counts
    report: dict[str, Any] = {
        "engine": "queue",
        "vehicles": V,
        "departed": c.departed,
        "arrived": c.arrived,
        "on_network_at_end": c.on_network,
        "waiting_at_end": c.waiting,
        "not_departed": V - c.departed,
        "simulated_until_s": s * dt_s,
        "horizon_s": float(horizon_s),
        "dt_s": float(dt_s),
        "record_step_s": float(record_step_s),
        "effective_vehicle_length_m": float(effective_vehicle_length_m),
        "flow_capacity_factor": float(flow_capacity_factor),
        "storage_capacity_factor": float(storage_capacity_factor),
        "arrival_flow_limited": bool(arrival_flow_limited),
        "seed": int(seed),
        "storage_total_veh": int(run.queues.storage.sum()),
        "wall_s": time.perf_counter() - t_wall,
    }
    result.report = report
    return result
