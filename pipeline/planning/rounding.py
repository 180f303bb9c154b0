"""From the LP relaxation's fractional fleet flow to flights: the paper's rounding.

The paper (Section "UAVs strategies"): *"for every time step, we perform the action
associated with the highest relaxed variable. If, as an example, at time step k the
variables associated with UAV d are γ̃(d,k,z1) = 0.3 and τ̃(d,k,z1,z2) = 0.7, UAV d
will travel to z2, as if it were τ(d,k,z1,z2) = 1."*

Per-UAV relaxed variables.  The flow LP (:mod:`pipeline.planning.flow_model`) sums the
identical UAVs; its fractional flow x* is turned into per-UAV values γ̃, τ̃, ρ̃ that a
per-UAV LP solution could have (:func:`per_uav_paths`): x* is decomposed into weighted
flight paths (:func:`fractional_paths`, heaviest arc first), and the paths leaving each
site are dealt, heaviest first, to the UAVs starting there, one unit of path weight per
UAV (a path that does not fit is split between two UAVs).  Each UAV's values are a
convex combination of flight paths from its site, and they sum to x* over the UAVs: a
solution of the paper's per-UAV relaxation (eqs. 1-5 with γ, τ, ρ ∈ [0, 1]) with the
same value.  An integral x* gives every UAV one path of weight 1 and the rounding
reproduces it exactly.  (The symmetric split x*/n at each site is also a per-UAV
solution, but it makes the UAVs of a site identical, so they would all fly together.)
A UAV's value of an action is summed over the battery levels: the paper's variables
γ(d,k,z), τ(d,k,z1,z2), ρ(d,k,z) carry no battery index.

The rule (:func:`round_paper`), step by step for each UAV from its start site: take the
action with the highest value (several equal highest: one the UAV can take, if any).
When the UAV cannot take it, a *repair* is counted, by kind:

* ``teleports``: the action starts at another zone than the one the UAV is at (it
  deviated earlier, or its paths diverge there);
* ``battery_violations``: the action starts where the UAV is, but its battery would not
  then get it to a site in time (the arc leaves the pruned flight network);
* ``no_value``: the UAV has no relaxed value at this step (only with paths left out of
  the decomposition).

and the UAV takes instead the action it can take that keeps the most of its own relaxed
value: the highest value of the action plus the best total of its values it can still
collect afterwards (a longest path over the flight network weighted by its values,
:func:`~pipeline.planning.network.longest_path`).  Every arc of the pruned network keeps
a site in reach, so the plan is feasible by construction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import SolverError
from pipeline.planning import highs
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Instance, Plan
from pipeline.planning.network import FlightNetwork, longest_path, network_rows

#: flows below this are treated as 0 in the decomposition (LP tolerances)
FLOW_TOL = 1e-7


@dataclass
class RoundingReport:
    """The repairs the paper's rule needed (module docstring), and the decomposition."""

    teleports: int = 0
    battery_violations: int = 0
    no_value: int = 0
    fractional_paths: int = 0
    decomposed_share: float = 1.0
    steps_with_ties: int = 0
    repairs_by_uav: list[int] = field(default_factory=list)

    @property
    def repairs(self) -> int:
        """``rounding_repairs``: the steps at which a UAV could not take its highest action."""
        return self.teleports + self.battery_violations + self.no_value

    def as_dict(self) -> dict:
        return {
            "rounding_repairs": self.repairs,
            "teleports": self.teleports,
            "battery_violations": self.battery_violations,
            "no_value": self.no_value,
            "fractional_paths": self.fractional_paths,
            "decomposed_share": self.decomposed_share,
            "steps_with_ties": self.steps_with_ties,
            "repairs_by_uav": list(self.repairs_by_uav),
        }


def _out_arcs(net: FlightNetwork) -> tuple[np.ndarray, np.ndarray]:
    """(first, stop): the arcs leaving state s are first[s]:stop[s] (arcs sorted by state)."""
    return net.out_arcs


def fractional_paths(
    net: FlightNetwork, x_star: np.ndarray, *, max_paths: int
) -> list[tuple[float, np.ndarray]]:
    """Greedy path decomposition of a fractional fleet flow, deterministic.

    Repeatedly: from the layer-0 arc with the most flow left, follow the arc with the
    most flow left out of each state to the end of the horizon; the path's weight is its
    smallest arc flow, taken off every arc.  Stops at ``max_paths`` paths or when no
    flow above :data:`FLOW_TOL` leaves layer 0.  Returns [(weight, arcs (K,))]."""
    K = net.steps
    rem = np.where(x_star > FLOW_TOL, x_star, 0.0)
    first, stop = _out_arcs(net)
    start_arcs = np.flatnonzero(net.arc_k == 0)
    paths: list[tuple[float, np.ndarray]] = []
    while len(paths) < max_paths:
        a0 = int(start_arcs[np.argmax(rem[start_arcs])])
        if rem[a0] <= FLOW_TOL:
            break
        arcs = np.empty(K, dtype=np.int64)
        arcs[0] = a0
        for k in range(1, K):
            s = net.arc_to[arcs[k - 1]]
            lo, hi = first[s], stop[s]
            arcs[k] = lo + int(np.argmax(rem[lo:hi]))
        wgt = float(rem[arcs].min())
        if wgt <= FLOW_TOL:  # the flow breaks (tolerances): drop the rest of this start arc
            rem[a0] = 0.0
            continue
        rem[arcs] -= wgt
        paths.append((wgt, arcs))
    return paths


def per_uav_paths(
    net: FlightNetwork, paths: list[tuple[float, np.ndarray]]
) -> tuple[list[list[tuple[float, np.ndarray]]], float]:
    """Deal each site's paths (heaviest first) to the UAVs starting there, one unit of
    weight per UAV (module docstring).  Returns (per-UAV [(weight, arcs)], the share of
    the fleet's unit weights the decomposition covered before scaling)."""
    D = len(net.start_zone)
    per_uav: list[list[tuple[float, np.ndarray]]] = [[] for _ in range(D)]
    order = sorted(range(len(paths)), key=lambda i: (-paths[i][0], i))
    covered = 0.0
    for z0 in np.unique(net.start_zone):
        uavs = np.flatnonzero(net.start_zone == z0)
        mine = [paths[i] for i in order if net.arc_z[paths[i][1][0]] == z0]
        total = sum(w for w, _ in mine)
        covered += min(total, len(uavs))
        scale = len(uavs) / total if total > 0 else 1.0
        i, room = 0, 1.0
        for w, arcs in mine:
            left = w * scale
            while left > 1e-12 and i < len(uavs):
                take = min(left, room)
                per_uav[int(uavs[i])].append((take, arcs))
                left -= take
                room -= take
                if room <= 1e-12:
                    i, room = i + 1, 1.0
    return per_uav, covered / max(D, 1)


def action_keys(net: FlightNetwork) -> np.ndarray:
    """int64 (n_arcs,): the paper's variable an arc belongs to, (step, kind, z, z2) as
    one integer (γ(k,z), τ(k,z,z2), ρ(k,z): no battery index)."""
    Z = net.n_zones
    return ((net.arc_k * 3 + net.arc_kind.astype(np.int64)) * Z + net.arc_z) * Z + net.arc_z2


def uav_arc_values(keys: np.ndarray, uav_paths: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """float (n_arcs,): each arc's value for one UAV = Σ of the UAV's path weights on the
    arcs of the same paper variable (step, action, zones)."""
    if not uav_paths:
        return np.zeros(len(keys))
    k_all = np.concatenate([keys[arcs] for _, arcs in uav_paths])
    w_all = np.concatenate([np.full(len(arcs), w) for w, arcs in uav_paths])
    uk, inv = np.unique(k_all, return_inverse=True)
    val = np.bincount(inv, weights=w_all)
    pos = np.clip(np.searchsorted(uk, keys), 0, len(uk) - 1)
    return np.where(uk[pos] == keys, val[pos], 0.0)


def _best_key_at_step(step_keys: np.ndarray, step_vals: np.ndarray) -> tuple[np.ndarray, float]:
    """The keys with the highest value among one UAV's variables of one step, and it."""
    top = float(step_vals.max(initial=0.0))
    return step_keys[step_vals >= top - 1e-9 * max(1.0, top)], top


def _round_one_uav(
    net: FlightNetwork, keys: np.ndarray, value: np.ndarray, s0: int, rep: RoundingReport
) -> tuple[np.ndarray, int]:
    """The arcs (one per step) of one UAV under the paper's rule with counted repairs."""
    K, Z = net.steps, net.n_zones
    first, stop = _out_arcs(net)
    bounds = np.searchsorted(net.arc_k, np.arange(K + 1))
    V: np.ndarray | None = None  # value to go over the UAV's own values (for repairs)
    arcs = np.empty(K, dtype=np.int64)
    s, repairs = s0, 0
    for k in range(K):
        lo, hi = first[s], stop[s]
        blo, bhi = bounds[k], bounds[k + 1]
        has = value[blo:bhi] > 0
        step_keys, idx = np.unique(keys[blo:bhi][has], return_index=True)
        step_vals = value[blo:bhi][has][idx]
        allowed = keys[lo:hi]
        best, top = _best_key_at_step(step_keys, step_vals)
        hit = np.flatnonzero(np.isin(allowed, best)) if top > 0 else np.zeros(0, np.int64)
        rep.steps_with_ties += int(len(best) > 1)
        if len(hit):
            a = lo + int(hit[0])
        else:
            if top <= 0:
                rep.no_value += 1
            elif (int(best[0]) // Z) % Z != net.state_z[s]:
                rep.teleports += 1
            else:
                rep.battery_violations += 1
            repairs += 1
            if V is None:
                _, V = longest_path(net, value)
            gain = value[lo:hi] + V[net.arc_to[lo:hi]]
            a = lo + int(np.argmax(gain))  # ties: the first arc in network order
        arcs[k] = a
        s = int(net.arc_to[a])
    return arcs, repairs


def plan_from_arcs(net: FlightNetwork, arcs: np.ndarray) -> Plan:
    """The :class:`Plan` of per-UAV arc sequences (int (D, K))."""
    return Plan(
        action=net.arc_kind[arcs].astype(np.int8),
        zone=net.arc_z[arcs],
        to_zone=net.arc_z2[arcs],
        battery_after=net.state_b[net.arc_to[arcs]],
    )


def round_paper(
    instance: Instance,
    net: FlightNetwork,
    x_star: np.ndarray,
    *,
    paths: list[tuple[float, np.ndarray]] | None = None,
    max_paths: int | None = None,
) -> tuple[Plan, RoundingReport]:
    """The paper's "highest relaxed variable per step" rounding with counted repairs
    (module docstring).  ``paths`` [(weight, arcs)]: a path decomposition of x* when the
    LP gives one (column generation does); else x* is decomposed
    (:func:`fractional_paths`, at most ``max_paths``, default 50·D)."""
    D, K = instance.drones, instance.steps
    if net.steps != K or len(net.start_zone) != D:
        raise SolverError(f"network of {net.steps} steps and {len(net.start_zone)} UAVs for K = {K}, D = {D}",
                          field="rounding")
    if paths is None:
        paths = fractional_paths(net, x_star, max_paths=max_paths or 50 * D)
    per_uav, covered = per_uav_paths(net, paths)
    rep = RoundingReport(fractional_paths=len(paths), decomposed_share=covered)
    keys = action_keys(net)
    arcs = np.empty((D, K), dtype=np.int64)
    for d in range(D):
        value = uav_arc_values(keys, per_uav[d])
        arcs[d], n = _round_one_uav(net, keys, value, int(net.start_state[d]), rep)
        rep.repairs_by_uav.append(n)
    return plan_from_arcs(net, arcs), rep


def repair_uncovered(instance: Instance, net: FlightNetwork, plan: Plan, *, deadline: float) -> tuple[Plan, dict]:
    """Not the paper's rule: after it, the covering repair of
    :func:`~pipeline.planning.local_search.repair_cover` while the rounded flights leave
    a servable pair a *structural zero* (no covered zone with T > 0 at a step of its
    window with vehicles: μ̄ = 0 whatever the allocation, eqs. 8-9, so eq. (10) is 0).
    The LP spreads a UAV over several sectors and the highest-variable rule keeps one,
    which can leave a sector no UAV visits although the LP's value is > 0 (found by
    ``benchmarks/sweep_robustness.py``).  One UAV at a time is re-routed (a longest path
    over the pairs left at zero), kept only when fewer pairs are left at zero, until
    ``deadline``.  Returns (plan, report: zeros before/after, moves)."""
    from pipeline.planning.local_search import repair_cover
    from pipeline.planning.network import plan_arcs

    arcs, rep = repair_cover(instance, net, plan_arcs(net, plan), deadline=deadline)
    return (plan_from_arcs(net, arcs) if rep["moves"] else plan), rep


def round_flow(net: FlightNetwork, x_star: np.ndarray, drones: int) -> np.ndarray:
    """Not the paper's rule: the integral D-unit flow maximising Σ x*·x with capacity
    ⌈x*⌉ on the LP's support (a network LP: integral at a vertex), for comparison."""
    M, lo, hi = network_rows(net, drones)
    cap = np.minimum(np.where(x_star > 1e-6, np.ceil(x_star - 1e-6), 0.0), float(drones))
    r = highs.solve(x_star + 1e-9, M, lo, hi, np.zeros(net.n_arcs), cap, solver="simplex")
    if r.x is None or r.status != "Optimal":  # support broken by tolerances: allow every arc
        cap = np.full(net.n_arcs, float(drones))
        r = highs.solve(x_star + 1e-9, M, lo, hi, np.zeros(net.n_arcs), cap, solver="simplex")
    if r.x is None:
        raise SolverError(f"rounding flow LP failed: {r.status}", field="rounding")
    x = r.x
    if np.abs(x - np.rint(x)).max(initial=0.0) > 1e-6:  # not a vertex: force integrality
        r = highs.solve(x_star + 1e-9, M, lo, hi, np.zeros(net.n_arcs), cap, integrality=np.ones(net.n_arcs, bool))
        if r.x is None:
            raise SolverError(f"rounding flow MILP failed: {r.status}", field="rounding")
        x = r.x
    return np.rint(x)


def tail_plan(instance: Instance, plan: Plan) -> Plan:
    """``plan`` (the first K' steps, its end states alive for the full horizon) continued
    to the instance's K steps: after the last servable pair nothing can be served, so
    each UAV hovers (covers) where it is while the closest site stays within its battery
    after the step, else flies one link towards its closest site (lowest-id neighbour
    one hop closer), and recharges there.  Feasible: hops home ≤ battery throughout."""
    from pipeline.planning.baseline import zone_hops

    K0, K = plan.steps, instance.steps
    if K0 >= K:
        return plan
    D, B = plan.drones, instance.battery_steps
    hops, home = zone_hops(instance)
    pos = plan.to_zone[:, -1].astype(np.int64).copy()
    bat = plan.battery_after[:, -1].astype(np.int64).copy()
    ext = {name: np.zeros((D, K - K0), dtype=np.int64) for name in ("action", "zone", "to_zone", "battery_after")}
    L = instance.links
    for j in range(K - K0):
        for d in range(D):
            p, b = int(pos[d]), int(bat[d])
            if home[p] == 0 and b == 0:
                act, nxt, b2 = RECHARGE, p, B
            elif home[p] <= b - 1 or b - 1 >= K - K0 - j - 1:  # hover: a site stays in reach (or the horizon ends)
                act, nxt, b2 = COVER, p, b - 1
            elif home[p] == 0:
                act, nxt, b2 = RECHARGE, p, B
            else:
                nb = L[L[:, 0] == p, 1]
                nxt = int(nb[home[nb] == home[p] - 1].min())
                act, b2 = TRAVEL, b - 1
            if b2 < 0:
                raise SolverError(f"tail plan: UAV {d} out of battery at step {K0 + j}", field="rounding")
            ext["action"][d, j], ext["zone"][d, j], ext["to_zone"][d, j], ext["battery_after"][d, j] = act, p, nxt, b2
            pos[d], bat[d] = nxt, b2
    return Plan(
        action=np.concatenate([plan.action, ext["action"].astype(np.int8)], axis=1),
        zone=np.concatenate([plan.zone, ext["zone"]], axis=1),
        to_zone=np.concatenate([plan.to_zone, ext["to_zone"]], axis=1),
        battery_after=np.concatenate([plan.battery_after, ext["battery_after"]], axis=1),
    )
