"""The paper's baseline strategy: least-recently-visited waypoints over shortest paths.

Reference: Malandrino et al., "Planning UAV Activities for Efficient User Coverage in
Disaster Areas", Section "UAVs strategies": *"UAVs choose as their waypoint the
least-recently visited zone of the topology and travel there through the shortest path,
covering each zone they traverse for one time step before proceeding. When the waypoint
is reached, a new one is selected. If a UAV's course would bring it so far from the
closest charging site that its battery level would be insufficient to reach it, the UAV
changes its course and heads to the charging site."*

The baseline decides flights only (a :class:`~pipeline.planning.instance.Plan`); the
spectrum of the covering UAVs is shared afterwards by the allocation LP, so that the
comparison with the optimiser is about flights only.

Rules, made precise (every choice is deterministic):

* **Start.** UAV ``d`` starts step 0 at recharge site ``R[d mod |R|]`` (sites sorted by
  zone id; ``start_sites="spread"``) or at the lowest-id site (``"first"``), with a full
  battery ``B``.  Its site is the first zone of its course: at step 0 it picks a
  waypoint and covers the site for one step before taking off (so that the areas a site
  can serve are served at step 0, as the contract's servable rule allows).  A UAV that
  has just recharged takes off at once (it has already stayed a step there).
* **Hops.** Distances are zone-link hops: ``hops[z1, z2]`` (all pairs, BFS through
  :func:`scipy.sparse.csgraph.shortest_path`) and ``home[z]``, the fewest hops from z to
  the nearest recharge site.
* **Waypoint choice.** A UAV at zone ``p`` with battery ``b`` (steps left before the
  step) may choose a zone ``w != p`` only if it can fly there, cover it one step and fly
  home: ``hops[p, w] + 1 + home[w] <= b``.  Zones that are not usable in the contract's
  sense (``2·e(z) + 1 > B``, or no path from any site) are never chosen.  Among the
  candidates it takes the least-recently visited one; ties go to the fewest hops from
  ``p``, then to the lowest zone id.  A zone counts as *visited* at step k when a UAV
  covers it at k **and when a UAV chooses it as a waypoint at k**, so UAVs choosing at
  the same step (processed in drone order) spread over different zones.  Zones never
  visited have last-visit step -1.
* **Flight.** The UAV travels one link per step along a shortest path (next hop: the
  lowest-id neighbour one hop closer to the waypoint) and covers each zone it reaches for
  one step before proceeding (travel, cover, travel, cover, ...), the waypoint included.
  An intermediate zone is covered only if the UAV can still afterwards reach, cover and
  leave the waypoint for home (``1 + hops[q, w] + 1 + home[w] <= b``); otherwise it flies
  on without covering it, so that every usable zone can be reached from its nearest site.
* **Return.** When no waypoint is possible from where the UAV is (its battery would not
  get it to a waypoint and back to the nearest site), it heads to the nearest recharge
  site by a shortest path (travel only, ties to the lowest-id neighbour) and recharges
  there for one step (battery back to ``B``).  The guard of the paper's rule, "hops to
  the nearest site from where it would be next <= battery left after the next action",
  holds at every step and is asserted.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from pipeline.errors import InstanceError
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Instance, Plan

#: hop count used for "no path"
_FAR = np.iinfo(np.int64).max // 4

START_SITES = ("spread", "first")


def zone_hops(instance: Instance) -> tuple[np.ndarray, np.ndarray]:
    """All-pairs zone-link hops and hops to the nearest recharge site.

    Returns
    -------
    hops:
        int64 (Z, Z): fewest links flown from z1 to z2 (``_FAR`` where no path).
    home:
        int64 (Z,): fewest links from z to the nearest recharge site (0 at a site).
    """
    Z = instance.n_zones
    links = instance.links
    adj = csr_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(Z, Z))
    d = shortest_path(adj, unweighted=True, directed=True)
    hops = np.where(np.isfinite(d), d, _FAR).astype(np.int64)
    home = hops[:, instance.recharge_zones].min(axis=1)
    return hops, home


def start_zones(instance: Instance, start_sites: str = "spread") -> np.ndarray:
    """int32 (D,): the recharge site each UAV starts step 0 at.

    ``"spread"``: UAV d at ``R[d mod |R|]`` (sites by zone id, round-robin);
    ``"first"``: every UAV at the lowest-id site.
    """
    sites = instance.recharge_zones
    if start_sites == "spread":
        return sites[np.arange(instance.drones) % len(sites)].astype(np.int32)
    if start_sites == "first":
        return np.full(instance.drones, sites[0], dtype=np.int32)
    raise InstanceError(
        f"unknown start_sites {start_sites!r}; expected one of {list(START_SITES)}",
        field="start_sites",
    )


def _next_hop(neighbours: list[np.ndarray], dist_to_target: np.ndarray, p: int) -> int:
    """Lowest-id neighbour of p one hop closer to the target (dist_to_target[p] >= 1)."""
    nb = neighbours[p]
    closer = nb[dist_to_target[nb] == dist_to_target[p] - 1]
    return int(closer.min())


def plan_baseline(instance: Instance, *, start_sites: str = "spread") -> Plan:
    """The paper's baseline flights (least-recently-visited waypoints); see module doc.

    Parameters
    ----------
    instance:
        The planning instance (D UAVs, K steps, battery B).
    start_sites:
        ``"spread"`` (round-robin over the recharge sites) or ``"first"``.

    Returns
    -------
    Plan
        Actions, zones and battery of every UAV at every step; it never flies over a
        pair outside L, recharges off a site, or lets the battery go below 0.
    """
    D, K, Z, B = instance.drones, instance.steps, instance.n_zones, instance.battery_steps
    hops, home = zone_hops(instance)
    usable = instance.usable_zones()
    zone_ids = np.arange(Z)
    neighbours = [np.zeros(0, dtype=np.int64) for _ in range(Z)]
    if len(instance.links):
        order = np.lexsort((instance.links[:, 1], instance.links[:, 0]))
        lk = instance.links[order].astype(np.int64)
        cuts = np.searchsorted(lk[:, 0], zone_ids, side="left")
        ends = np.searchsorted(lk[:, 0], zone_ids, side="right")
        neighbours = [lk[s:e, 1] for s, e in zip(cuts, ends)]

    action = np.zeros((D, K), dtype=np.int8)
    zone = np.zeros((D, K), dtype=np.int32)
    to_zone = np.zeros((D, K), dtype=np.int32)
    battery_after = np.zeros((D, K), dtype=np.int32)

    last_visit = np.full(Z, -1, dtype=np.int64)
    pos = start_zones(instance, start_sites).astype(np.int64)
    battery = np.full(D, B, dtype=np.int64)  # steps of flight left before the step
    waypoint = np.full(D, -1, dtype=np.int64)  # -1: none (choose one)
    returning = np.zeros(D, dtype=bool)
    arrived = np.ones(D, dtype=bool)  # zone not yet covered on this course (step 0: site)

    for k in range(K):
        for d in range(D):
            p, b = int(pos[d]), int(battery[d])
            act, nxt = COVER, p
            if not returning[d] and waypoint[d] < 0:
                # choose the least-recently visited zone it can reach, cover and leave
                ok = usable & (hops[p] + 1 + home <= b) & (zone_ids != p)
                cand = np.flatnonzero(ok)
                if cand.size:
                    best = cand[np.lexsort((cand, hops[p, cand], last_visit[cand]))[0]]
                    waypoint[d] = best
                    last_visit[best] = k
                else:
                    returning[d] = True
            if returning[d]:
                if home[p] == 0:
                    act, nxt = RECHARGE, p
                    returning[d] = False
                else:
                    act, nxt = TRAVEL, _next_hop(neighbours, home, p)
            else:
                w = int(waypoint[d])
                if p == w:
                    act, nxt = COVER, p  # cover the waypoint, then choose the next one
                    waypoint[d] = -1
                elif arrived[d] and 1 + hops[p, w] + 1 + home[w] <= b:
                    act, nxt = COVER, p  # cover a zone on the way for one step
                else:
                    act, nxt = TRAVEL, _next_hop(neighbours, hops[:, w], p)
            if act == RECHARGE:
                b_after = B
            else:
                b_after = b - 1
                # the paper's guard: the nearest site stays within the battery left
                assert home[nxt] <= b_after, (d, k, p, nxt, b)
            if act == COVER:
                last_visit[p] = k
            arrived[d] = act == TRAVEL
            action[d, k], zone[d, k], to_zone[d, k] = act, p, nxt
            battery_after[d, k] = b_after
            pos[d], battery[d] = nxt, b_after
    return Plan(action=action, zone=zone, to_zone=to_zone, battery_after=battery_after)
