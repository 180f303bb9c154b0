"""The paper's baseline strategy: least-recently-visited waypoints over shortest paths.

Reference: Malandrino et al., "Planning UAV Activities for Efficient User Coverage in
Disaster Areas", Section "UAVs strategies": *"UAVs choose as their waypoint the
least-recently visited zone of the topology and travel there through the shortest path,
covering each zone they traverse for one time step before proceeding. When the waypoint
is reached, a new one is selected. If a UAV's course would bring it so far from the
closest charging site that its battery level would be insufficient to reach it, the UAV
changes its course and heads to the charging site."*

The baseline decides flights only (:func:`baseline_flights`); the spectrum of the
covering UAVs is then shared by the same allocation stage as every other strategy
(:func:`plan_baseline`), so that comparisons are about flights.

The rules as the text gives them, and where it is silent the tie-breaks we chose (every
choice is deterministic):

* **Start.** Every UAV starts step 0 at its recharge site with a full battery B, the
  sites of :func:`pipeline.planning.start.start_sites` (the same for every strategy).
  The site is the first zone of its course, so it covers it for one step before leaving.
* **Departures (tie-break; the text fixes no departure times).** Under the rule every
  UAV strictly alternates travel and cover (each traversed zone covered for one step),
  so UAVs that all leave at step 0 stay in phase: nobody covers at step 1, 3, 5, ...,
  μ(a,1) = 0 everywhere and μ̄(a,1) = μ(a,0)/2, which alone makes any plan that keeps
  the sites covered exactly 2x the baseline on eq. (10).  That lockstep is an artefact
  of a simultaneous start, not of the rule.  With ``stagger=True`` (default) the j-th
  UAV at a site (j = 0, 1, ..., in drone order) covers the site for j + 1 steps before it
  leaves, so UAVs sharing a site leave one step apart and alternate in opposite phases;
  ``stagger=False`` is the simultaneous start.
* **Hops.** Distances are zone-link hops: ``hops[z1, z2]`` (all pairs, BFS) and
  ``home[z]``, the fewest hops from z to the closest recharge site.
* **Waypoint.** A UAV without a waypoint takes the least-recently visited zone other
  than the one it is at, among the zones a UAV can use at all (the contract's usable
  zones, 2·e(z) + 1 ≤ B: the others cannot be visited and left by any plan).  There is
  no filter by the battery left: a waypoint too far for the battery is chosen, and the
  course change below cuts the mission short, as the paper observes ("a fairly large
  number of very short missions ... cut short because of the need to recharge").
  Ties: fewest hops from the UAV, then the lowest zone id.  A zone counts as visited
  at step k when a UAV covers it at k and when a UAV chooses it as its waypoint at k
  (UAVs choosing at the same step, in drone order, spread over different zones).
  Zones never visited have last visit −1.
* **Course.** One link per step along a shortest path (next hop: the lowest-id
  neighbour one hop closer), covering each zone reached for one step before proceeding
  (travel, cover, travel, cover, ...), the waypoint included; after covering the
  waypoint the UAV chooses the next one.
* **Course change (the paper's rule).** Before every action the UAV checks where the
  action leaves it (its zone for a cover, the next hop for a travel): if the battery
  left after the action would be below the hops from there to the closest site
  (``b − 1 < home[q]``), it changes course: it heads for the recharge site closest to
  where it is (ties: lowest zone id) by a shortest path, travelling only, recharges
  there one step (battery back to B; a UAV with an empty battery at a site recharges at
  once), drops its waypoint and chooses a new one at the next step, leaving at once
  (it has already spent a step at the site).  The invariant ``home[zone] ≤ battery``
  holds at every step, so the plan never runs out of battery.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from pipeline.errors import SolverError
from pipeline.planning.exact import PlanResult, final_allocation
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Instance, Plan
from pipeline.planning.start import start_sites

#: hop count used for "no path"
_FAR = np.iinfo(np.int64).max // 4


def zone_hops(instance: Instance) -> tuple[np.ndarray, np.ndarray]:
    """All-pairs zone-link hops and hops to the closest recharge site.

    Returns
    -------
    hops:
        int64 (Z, Z): fewest links flown from z1 to z2 (``_FAR`` where no path).
    home:
        int64 (Z,): fewest links from z to the closest recharge site (0 at a site).
    """
    Z = instance.n_zones
    links = instance.links
    adj = csr_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(Z, Z))
    d = shortest_path(adj, unweighted=True, directed=True)
    hops = np.where(np.isfinite(d), d, _FAR).astype(np.int64)
    home = hops[:, instance.recharge_zones].min(axis=1)
    return hops, home


@dataclass
class BaselineFlights:
    """The baseline's flights and what happened on them.

    ``course_changes``: times a UAV turned back for a site (the paper's rule);
    ``waypoints_reached`` / ``waypoints_chosen``: courses completed / started."""

    plan: Plan
    course_changes: int
    waypoints_reached: int
    waypoints_chosen: int

    def report(self) -> dict[str, Any]:
        return {
            "course_changes": self.course_changes,
            "waypoints_reached": self.waypoints_reached,
            "waypoints_chosen": self.waypoints_chosen,
        }


@dataclass
class _Fleet:
    """The state of every UAV before a step (arrays of shape (D,))."""

    pos: np.ndarray
    battery: np.ndarray
    waypoint: np.ndarray  # −1: none
    target_site: np.ndarray  # −1: not heading to a site
    hold: np.ndarray  # extra covering steps at the start site (stagger)
    arrived: np.ndarray  # the zone it is at is not yet covered on this course
    last_visit: np.ndarray  # (Z,) the step each zone was last visited (−1: never)
    counts: dict[str, int] = field(default_factory=lambda: dict(course_changes=0, reached=0, chosen=0))


class _Topology:
    """Hops, closest sites and next hops of the zone graph (the baseline's geometry)."""

    def __init__(self, instance: Instance) -> None:
        self.hops, self.home = zone_hops(instance)
        Z = instance.n_zones
        sites = instance.recharge_zones.astype(np.int64)
        # closest site to each zone, ties to the lowest zone id (sites are sorted)
        self.closest_site = sites[np.argmin(self.hops[:, sites], axis=1)]
        self.usable = instance.usable_zones()
        self.neighbours = [np.zeros(0, dtype=np.int64) for _ in range(Z)]
        if len(instance.links):
            lk = np.unique(instance.links.astype(np.int64), axis=0)  # sorted by (from, to)
            cuts = np.searchsorted(lk[:, 0], np.arange(Z), side="left")
            ends = np.searchsorted(lk[:, 0], np.arange(Z), side="right")
            self.neighbours = [lk[s:e, 1] for s, e in zip(cuts, ends, strict=True)]

    def next_hop(self, p: int, target: int) -> int:
        """Lowest-id neighbour of p one hop closer to ``target`` (p != target, reachable)."""
        nb = self.neighbours[p]
        closer = nb[self.hops[nb, target] == self.hops[p, target] - 1]
        return int(closer.min())

    def choose_waypoint(self, p: int, last_visit: np.ndarray) -> int:
        """The least-recently visited usable zone other than p (ties: fewest hops, lowest
        id); −1 when there is none."""
        ok = self.usable & (self.hops[p] < _FAR)
        ok[p] = False
        cand = np.flatnonzero(ok)
        if not cand.size:
            return -1
        return int(cand[np.lexsort((cand, self.hops[p, cand], last_visit[cand]))[0]])


def _intended_action(topo: _Topology, fleet: _Fleet, d: int, k: int) -> tuple[int, int]:
    """The action UAV d's course asks for at step k (before the course-change check):
    (action, zone where it ends the step)."""
    p = int(fleet.pos[d])
    if fleet.waypoint[d] < 0:
        w = topo.choose_waypoint(p, fleet.last_visit)
        if w < 0:
            return COVER, p  # nowhere to go: hover (only with a single usable zone)
        fleet.waypoint[d] = w
        fleet.last_visit[w] = k
        fleet.counts["chosen"] += 1
    w = int(fleet.waypoint[d])
    if fleet.arrived[d]:
        return COVER, p  # cover the zone just reached (the waypoint included)
    return TRAVEL, topo.next_hop(p, w)


def _course_change(topo: _Topology, fleet: _Fleet, d: int) -> tuple[int, int]:
    """The paper's rule: head for the site closest to where the UAV is (travel only),
    recharge on arrival."""
    p = int(fleet.pos[d])
    if fleet.target_site[d] < 0:
        fleet.target_site[d] = topo.closest_site[p]
        fleet.waypoint[d] = -1
        fleet.hold[d] = 0
        fleet.counts["course_changes"] += 1
    s = int(fleet.target_site[d])
    if p == s:
        fleet.target_site[d] = -1
        return RECHARGE, p
    return TRAVEL, topo.next_hop(p, s)


def _step_uav(topo: _Topology, fleet: _Fleet, d: int, k: int, B: int) -> tuple[int, int, int, int]:
    """UAV d's action at step k: (action, zone, to_zone, battery after)."""
    p, b = int(fleet.pos[d]), int(fleet.battery[d])
    holding = fleet.hold[d] > 0 and fleet.target_site[d] < 0
    if fleet.target_site[d] >= 0:
        act, nxt = _course_change(topo, fleet, d)
    elif holding:  # staggered departure: cover the start site once more
        fleet.hold[d] -= 1
        act, nxt = COVER, p
        if b - 1 < topo.home[nxt]:
            act, nxt = _course_change(topo, fleet, d)
    else:
        act, nxt = _intended_action(topo, fleet, d, k)
        if b - 1 < topo.home[nxt]:  # the battery would not reach the closest site
            act, nxt = _course_change(topo, fleet, d)
    b_after = B if act == RECHARGE else b - 1
    if topo.home[nxt] > b_after:
        raise SolverError(f"baseline: UAV {d} at step {k} would strand at zone {nxt}", field="baseline")
    if act == COVER:
        fleet.last_visit[p] = k
        if p == fleet.waypoint[d]:
            fleet.waypoint[d] = -1  # waypoint reached: choose a new one at the next step
            fleet.counts["reached"] += 1
    fleet.arrived[d] = act == TRAVEL or (holding and act == COVER)  # a held site is covered once more
    fleet.pos[d], fleet.battery[d] = nxt, b_after
    return act, p, nxt, b_after


def _stagger_holds(start: np.ndarray, stagger: bool) -> np.ndarray:
    """Extra covering steps at the start site: j for the j-th UAV at a site (drone order)."""
    hold = np.zeros(len(start), dtype=np.int64)
    if stagger:
        for s in np.unique(start):
            idx = np.flatnonzero(start == s)
            hold[idx] = np.arange(len(idx))
    return hold


def baseline_flights(instance: Instance, *, stagger: bool = True) -> BaselineFlights:
    """The paper's baseline flights (least-recently-visited waypoints); see the module doc.

    Parameters
    ----------
    instance:
        The planning instance (D UAVs, K steps, battery B).
    stagger:
        UAVs sharing a start site leave it one step apart (default) or all at step 0.

    Returns
    -------
    BaselineFlights
        The plan (it never flies over a pair outside L, recharges off a site, or lets
        the battery fall below the hops to the closest site) and its counts.
    """
    D, K, Z, B = instance.drones, instance.steps, instance.n_zones, instance.battery_steps
    topo = _Topology(instance)
    start = start_sites(instance).astype(np.int64)
    fleet = _Fleet(
        pos=start.copy(), battery=np.full(D, B, dtype=np.int64), waypoint=np.full(D, -1, dtype=np.int64),
        target_site=np.full(D, -1, dtype=np.int64), hold=_stagger_holds(start, stagger),
        arrived=np.ones(D, dtype=bool), last_visit=np.full(Z, -1, dtype=np.int64),
    )
    action = np.zeros((D, K), dtype=np.int8)
    zone = np.zeros((D, K), dtype=np.int64)
    to_zone = np.zeros((D, K), dtype=np.int64)
    battery_after = np.zeros((D, K), dtype=np.int64)
    for k in range(K):
        for d in range(D):
            action[d, k], zone[d, k], to_zone[d, k], battery_after[d, k] = _step_uav(topo, fleet, d, k, B)
    plan = Plan(action=action, zone=zone, to_zone=to_zone, battery_after=battery_after)
    c = fleet.counts
    return BaselineFlights(plan, c["course_changes"], c["reached"], c["chosen"])


def plan_baseline(
    instance: Instance,
    *,
    objective: Any = None,
    time_limit_s: float | None = None,
    stagger: bool = True,
) -> PlanResult:
    """The baseline strategy: :func:`baseline_flights`, then the allocation stage every
    strategy ends with (:func:`~pipeline.planning.exact.final_allocation`).

    No bound: the baseline is a heuristic (``upper_bound`` nan, ``bound_reason`` says so)."""
    t0 = time.perf_counter()
    flights = baseline_flights(instance, stagger=stagger)
    flights_s = time.perf_counter() - t0
    left = None if time_limit_s is None else max(time_limit_s - flights_s, 0.01)  # the limit covers the flights
    alloc = final_allocation(instance, flights.plan, objective, time_limit_s=left)
    return PlanResult(
        plan=flights.plan,
        allocation=alloc.allocation,
        objective=alloc.objective,
        upper_bound=float("nan"),
        gap=float("nan"),
        solve_seconds=time.perf_counter() - t0,
        status="heuristic",
        total_throughput_mbps=alloc.total_throughput_mbps,
        bound_reason="the baseline is a heuristic: it computes no bound",
        report={
            "method": "baseline-lrv" + ("-staggered" if stagger else ""),
            "flights_seconds": flights_s,
            "allocation_seconds": alloc.solve_seconds,
            "allocation_lp": alloc.size,
            **flights.report(),
        },
    )
