"""The flight network: one UAV's time-expanded (step, zone, battery) graph (eqs. 1-5).

Identical UAVs aggregate exactly: instead of per-UAV binaries γ(d,k,z), τ(d,k,z1,z2),
ρ(d,k,z) (paper eqs. 1-5) we route an integral flow of D units over the time-expanded
graph of (zone, battery level) states.  x[k,z,b] is the number of UAVs at z with b steps
of flight left at the start of step k; the arcs leaving it are

* cover     (z,b) → (z,b−1),   b ≥ 1             (γ),
* travel    (z1,b) → (z2,b−1), b ≥ 1, (z1,z2) ∈ L (τ),
* recharge  (z,b) → (z,B),     z ∈ R, b ≥ 0      (ρ).

One arc per UAV per step is eq. (1); flow conservation replaces the continuity
inequalities (2)-(4); carrying b in the state is the battery window (5) with the
contract's convention that a UAV starts step 0 at a recharge site with b = B.  Any
integral flow decomposes into D flight paths (:func:`decompose_flow`), and every set of
D paths is such a flow (:func:`plan_to_flow`), so the aggregation is exact.

States are pruned exactly: (k,z,b) is kept only when reachable from a site
(e(z) ≤ B − b and k ≥ B − b) and alive (some recharge site is within b links, or the
horizon ends within b steps).  Every flight path of a feasible plan only visits such
states.  :func:`longest_path` is the DP over this DAG that prices one UAV's flight.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from pipeline.errors import SolverError
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, UNREACHABLE, Instance, Plan
from pipeline.planning.start import start_sites


@dataclass
class FlightNetwork:
    """The pruned time-expanded (step, zone, battery) graph of one UAV.

    ``state_id[k, z, b]`` is the state's index (−1 where pruned), for layers
    k = 0..K (layer K is the end of the horizon).  Arcs are sorted by
    (step, from-state, kind, to-zone); ``arc_kind`` holds the action codes of
    :mod:`pipeline.planning.instance`.
    """

    steps: int
    n_zones: int
    battery_steps: int
    state_id: np.ndarray  # (K+1, Z, B+1) int64
    state_k: np.ndarray
    state_z: np.ndarray
    state_b: np.ndarray
    arc_k: np.ndarray
    arc_from: np.ndarray
    arc_to: np.ndarray
    arc_kind: np.ndarray
    arc_z: np.ndarray  # zone where the action starts
    arc_z2: np.ndarray  # zone where the UAV is when the step ends
    start_zone: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (D,) each UAV's site
    free_start: bool = False  # relaxations only: the fleet may leave from any sites

    @property
    def start_state(self) -> np.ndarray:
        """int64 (D,): the layer-0 state (its site, battery B) each UAV starts in."""
        return self.state_id[0, self.start_zone, self.battery_steps]

    def start_supply(self) -> np.ndarray:
        """int64 (n_states,): UAVs starting in each state (non-zero only at layer 0)."""
        return np.bincount(self.start_state, minlength=self.n_states).astype(np.int64)

    @cached_property
    def out_arcs(self) -> tuple[np.ndarray, np.ndarray]:
        """(first, stop): the arcs leaving state s are ``first[s]:stop[s]`` (arcs are
        sorted by from-state); computed once per network (two binary searches over all
        arcs: 23 ms per call at the paper's size, called once per UAV by the greedy fleet)."""
        states = np.arange(self.n_states)
        return (np.searchsorted(self.arc_from, states, side="left"),
                np.searchsorted(self.arc_from, states, side="right"))

    @property
    def n_states(self) -> int:
        return int(len(self.state_k))

    @property
    def n_arcs(self) -> int:
        return int(len(self.arc_k))

    def cover_count(self, flow: np.ndarray) -> np.ndarray:
        """c(k,z) = Σ_b cover flow, float (K, Z)."""
        out = np.zeros((self.steps, self.n_zones))
        m = self.arc_kind == COVER
        np.add.at(out, (self.arc_k[m], self.arc_z[m]), flow[m])
        return out

    def coverable(self) -> np.ndarray:
        """bool (K, Z): some kept cover arc exists at (k, z)."""
        out = np.zeros((self.steps, self.n_zones), dtype=bool)
        m = self.arc_kind == COVER
        out[self.arc_k[m], self.arc_z[m]] = True
        return out


def hops_to_recharge(instance: Instance) -> np.ndarray:
    """Fewest zone links from z to any recharge site (0 at a site; UNREACHABLE if none)."""
    Z = instance.n_zones
    L = instance.links
    # reverse graph: distance from every site in the reversed graph = distance to a site
    adj = csr_matrix((np.ones(len(L)), (L[:, 1], L[:, 0])), shape=(Z, Z))
    hops = shortest_path(adj, unweighted=True, directed=True, indices=instance.recharge_zones)
    h = np.min(np.atleast_2d(hops), axis=0)
    out = np.full(Z, UNREACHABLE, dtype=np.int64)
    ok = np.isfinite(h)
    out[ok] = h[ok].astype(np.int64)
    return out


def build_network(
    instance: Instance,
    start_zone: np.ndarray | None = None,
    *,
    free_start: bool = False,
    horizon_steps: int | None = None,
) -> FlightNetwork:
    """The pruned (step, zone, battery) graph (see the module docstring).

    ``start_zone`` (D,): the recharge site each UAV starts at (default: the one rule of
    :func:`pipeline.planning.start.start_sites`, the same for every strategy).
    ``free_start=True`` lets the fleet leave from any sites (one row Σ = D): only for
    relaxations (a window of the horizon whose fleet may be anywhere at its start).
    ``horizon_steps`` (≥ the instance's K): the horizon the *alive* rule looks at, for a
    network over the first K steps of a longer horizon (a cut instance, see
    :func:`pipeline.planning.relaxation.cut_horizon`): every path of it then continues feasibly to that
    horizon.  Default: the instance's own K."""
    start = start_sites(instance) if start_zone is None else np.asarray(start_zone, dtype=np.int64)
    if start.shape != (instance.drones,) or not instance.is_recharge[start].all():
        raise SolverError(f"start zones {start.tolist()} must be {instance.drones} recharge sites", field="start_sites")
    K, Z, B = instance.steps, instance.n_zones, instance.battery_steps
    K_alive = K if horizon_steps is None else int(horizon_steps)
    if K_alive < K:
        raise SolverError(f"horizon_steps = {K_alive} is shorter than the instance's {K} steps", field="horizon_steps")
    e_from = instance.earliest_reach()  # links from a site to z
    e_to = hops_to_recharge(instance)  # links from z to a site
    k = np.arange(K + 1)[:, None, None]
    b = np.arange(B + 1)[None, None, :]
    ef = np.where(e_from == UNREACHABLE, B + 1, e_from)[None, :, None]
    et = np.where(e_to == UNREACHABLE, B + 1, e_to)[None, :, None]
    reachable = (ef <= B - b) & (k >= B - b)
    alive = (K_alive - k <= b) | (et <= b)
    keep = reachable & alive
    state_id = np.full(keep.shape, -1, dtype=np.int64)
    n = int(keep.sum())
    state_id[keep] = np.arange(n)
    sk, sz, sb = np.nonzero(keep)

    parts = []
    # cover: (k,z,b) -> (k+1,z,b-1), b >= 1
    f = state_id[:-1, :, 1:]
    t = state_id[1:, :, :-1]
    ok = (f >= 0) & (t >= 0)
    ki, zi, _ = np.nonzero(ok)
    parts.append((ki, f[ok], t[ok], np.full(len(ki), COVER), zi, zi))
    # travel over each link (z1, z2): (k,z1,b) -> (k+1,z2,b-1), b >= 1
    if len(instance.links):
        z1, z2 = instance.links[:, 0].astype(np.int64), instance.links[:, 1].astype(np.int64)
        f = state_id[:-1][:, z1, 1:]  # (K, L, B)
        t = state_id[1:][:, z2, :-1]
        ok = (f >= 0) & (t >= 0)
        ki, li, _ = np.nonzero(ok)
        parts.append((ki, f[ok], t[ok], np.full(len(ki), TRAVEL), z1[li], z2[li]))
    # recharge at a site: (k,z,b) -> (k+1,z,B), b >= 0
    R = instance.recharge_zones.astype(np.int64)
    f = state_id[:-1][:, R, :]  # (K, |R|, B+1)
    t = np.broadcast_to(state_id[1:][:, R, B][:, :, None], f.shape)
    ok = (f >= 0) & (t >= 0)
    ki, ri, _ = np.nonzero(ok)
    parts.append((ki, f[ok], t[ok], np.full(len(ki), RECHARGE), R[ri], R[ri]))

    arc_k, arc_from, arc_to, arc_kind, arc_z, arc_z2 = (
        np.concatenate([p[i] for p in parts]).astype(np.int64) for i in range(6)
    )
    order = np.lexsort((arc_z2, arc_kind, arc_from, arc_k))
    return FlightNetwork(
        steps=K,
        n_zones=Z,
        battery_steps=B,
        state_id=state_id,
        state_k=sk.astype(np.int64),
        state_z=sz.astype(np.int64),
        state_b=sb.astype(np.int64),
        arc_k=arc_k[order],
        arc_from=arc_from[order],
        arc_to=arc_to[order],
        arc_kind=arc_kind[order].astype(np.int8),
        arc_z=arc_z[order],
        arc_z2=arc_z2[order],
        start_zone=start.astype(np.int64),
        free_start=bool(free_start),
    )


def network_rows(net: FlightNetwork, drones: int) -> tuple[sp.coo_matrix, np.ndarray, np.ndarray]:
    """Flow conservation over the arcs (columns 0..n_arcs−1).

    First one row per layer-0 state (a recharge site, battery B): Σ arcs leaving it = the
    number of UAVs starting there (:attr:`FlightNetwork.start_zone`; 0 at a site nobody
    starts from).  Then one row per state of layers 1..K−1: inflow − outflow = 0.
    Layer K absorbs.  Returns (matrix, row_lo, row_hi).
    """
    K = net.steps
    supply = net.start_supply()
    if int(supply.sum()) != drones:
        raise SolverError(f"{int(supply.sum())} start positions for D = {drones} UAVs", field="start_sites")
    if net.free_start:
        return _network_rows_free_start(net, drones)
    layer0 = np.flatnonzero(net.state_k == 0)
    inner = (net.state_k >= 1) & (net.state_k <= K - 1)
    row_of_state = np.full(net.n_states, -1, dtype=np.int64)
    row_of_state[layer0] = np.arange(len(layer0))
    row_of_state[inner] = len(layer0) + np.arange(int(inner.sum()))
    m = len(layer0) + int(inner.sum())
    cols = np.arange(net.n_arcs)
    r_in = np.where(net.state_k[net.arc_to] >= 1, row_of_state[net.arc_to], -1)
    r_out = row_of_state[net.arc_from]
    first = net.arc_k == 0
    out_inner = (r_out >= 0) & ~first
    rows = np.concatenate([r_in[r_in >= 0], r_out[out_inner], r_out[first]])
    cc = np.concatenate([cols[r_in >= 0], cols[out_inner], cols[first]])
    vals = np.concatenate(
        [np.ones(int((r_in >= 0).sum())), -np.ones(int(out_inner.sum())), np.ones(int(first.sum()))]
    )
    M = sp.coo_matrix((vals, (rows, cc)), shape=(m, net.n_arcs))
    lo = np.zeros(m)
    hi = np.zeros(m)
    lo[: len(layer0)] = hi[: len(layer0)] = supply[layer0].astype(float)
    return M, lo, hi


def _network_rows_free_start(net: FlightNetwork, drones: int) -> tuple[sp.coo_matrix, np.ndarray, np.ndarray]:
    """:func:`network_rows` with one row Σ arcs leaving layer 0 = D (any sites)."""
    K = net.steps
    inner = (net.state_k >= 1) & (net.state_k <= K - 1)
    row_of_state = np.full(net.n_states, -1, dtype=np.int64)
    row_of_state[inner] = 1 + np.arange(int(inner.sum()))
    m = 1 + int(inner.sum())
    cols = np.arange(net.n_arcs)
    r_in = row_of_state[net.arc_to]
    r_out = row_of_state[net.arc_from]
    first = net.arc_k == 0
    rows = np.concatenate([r_in[r_in >= 0], r_out[r_out >= 0], np.zeros(int(first.sum()), np.int64)])
    cc = np.concatenate([cols[r_in >= 0], cols[r_out >= 0], cols[first]])
    vals = np.concatenate(
        [np.ones(int((r_in >= 0).sum())), -np.ones(int((r_out >= 0).sum())), np.ones(int(first.sum()))]
    )
    M = sp.coo_matrix((vals, (rows, cc)), shape=(m, net.n_arcs))
    lo = np.zeros(m)
    hi = np.zeros(m)
    lo[0] = hi[0] = float(drones)
    return M, lo, hi


# ---------------------------------------------------------------------------------------
# integral flow -> per-UAV flight paths
# ---------------------------------------------------------------------------------------
def decompose_flow(net: FlightNetwork, flow: np.ndarray, drones: int):
    """Split an integral fleet flow into ``drones`` flight paths, deterministically.

    UAV d starts in its own start state (:attr:`FlightNetwork.start_state`); at every
    step each UAV (in id order) takes the first arc (in the network's arc order) leaving
    its state that still has flow.  Returns a :class:`~pipeline.planning.instance.Plan`; raises
    :class:`~pipeline.errors.SolverError` when the flow is not a D-unit integral flow.
    """
    K = net.steps
    rem = np.rint(np.asarray(flow, dtype=float)).astype(np.int64)
    if np.abs(rem - flow).max(initial=0.0) > 1e-4:
        raise SolverError("flight flow is not integral", field="flow")
    start, stop = net.out_arcs
    first = np.flatnonzero(net.arc_k == 0)
    out0 = np.zeros(net.n_states, dtype=np.int64)
    np.add.at(out0, net.arc_from[first], rem[first])
    if net.free_start:
        pos = np.repeat(np.arange(net.n_states), out0)
        if len(pos) != drones:
            raise SolverError(f"flow sends {len(pos)} UAVs out of the sites, expected D = {drones}", field="flow")
    elif len(net.start_zone) != drones or not np.array_equal(out0, net.start_supply()):
        raise SolverError(
            f"flow sends {int(out0.sum())} UAVs out of the sites ({out0[out0 > 0].tolist()}), expected the "
            f"{drones} UAVs at their start sites", field="flow",
        )
    else:
        pos = net.start_state.copy()
    action = np.zeros((drones, K), dtype=np.int8)
    zone = np.zeros((drones, K), dtype=np.int64)
    to_zone = np.zeros((drones, K), dtype=np.int64)
    battery = np.zeros((drones, K), dtype=np.int64)
    for k in range(K):
        for d in range(drones):
            s = pos[d]
            lo, hi = start[s], stop[s]
            nz = np.flatnonzero(rem[lo:hi] > 0)
            if len(nz) == 0:
                raise SolverError(f"flow breaks at step {k}: no arc left for UAV {d}", field="flow")
            a = lo + nz[0]
            rem[a] -= 1
            action[d, k] = net.arc_kind[a]
            zone[d, k] = net.arc_z[a]
            to_zone[d, k] = net.arc_z2[a]
            battery[d, k] = net.state_b[net.arc_to[a]]
            pos[d] = net.arc_to[a]
    return Plan(action=action, zone=zone, to_zone=to_zone, battery_after=battery)


def plan_arcs(net: FlightNetwork, plan: Plan) -> np.ndarray:
    """int64 (D, K): the arc each UAV of ``plan`` takes at each step; raises
    :class:`~pipeline.errors.SolverError` if a step leaves the pruned network."""
    D, K = plan.action.shape
    B = net.battery_steps
    b_before = np.concatenate([np.full((D, 1), B), plan.battery_after[:, :-1]], axis=1)
    k = np.broadcast_to(np.arange(K), (D, K))
    s = net.state_id[k, plan.zone, b_before]
    if (s < 0).any():
        raise SolverError("plan visits a state outside the flight network", field="plan")
    key_arc = (net.arc_from * 3 + net.arc_kind) * net.n_zones + net.arc_z2
    key = (s * 3 + plan.action) * net.n_zones + plan.to_zone
    order = np.argsort(key_arc, kind="stable")
    idx = np.searchsorted(key_arc[order], key.ravel())
    idx = np.minimum(idx, len(order) - 1)
    arc = order[idx]
    if not np.array_equal(key_arc[arc], key.ravel()):
        raise SolverError("plan uses an action that is not an arc of the network", field="plan")
    return arc.reshape(D, K).astype(np.int64)


def plan_to_flow(net: FlightNetwork, plan: Plan) -> np.ndarray:
    """The arc flow of a plan (inverse of :func:`decompose_flow`); raises
    :class:`~pipeline.errors.SolverError` if a step leaves the pruned network."""
    flow = np.zeros(net.n_arcs)
    np.add.at(flow, plan_arcs(net, plan).ravel(), 1.0)
    return flow


# ---------------------------------------------------------------------------------------
# longest paths over the DAG (one UAV's best flight for given arc weights)
# ---------------------------------------------------------------------------------------
def longest_path(net: FlightNetwork, arc_weight: np.ndarray) -> tuple[float, np.ndarray]:
    """Best single-UAV path value over the DAG (max Σ arc weights from a start state of
    the fleet to layer K), and ``value_to_go`` V per state (float, −inf where no path).
    ``V[net.start_state].sum()`` is the best the fleet can do alone (:func:`fleet_value`).
    O(arcs)."""
    V = np.full(net.n_states, -np.inf)
    V[net.state_k == net.steps] = 0.0
    bounds = np.searchsorted(net.arc_k, np.arange(net.steps + 1))
    for k in range(net.steps - 1, -1, -1):
        lo, hi = bounds[k], bounds[k + 1]
        val = arc_weight[lo:hi] + V[net.arc_to[lo:hi]]
        np.maximum.at(V, net.arc_from[lo:hi], val)
    return float(V[_start_states(net)].max()), V


def _start_states(net: FlightNetwork) -> np.ndarray:
    """The layer-0 states a UAV may start in: its own (all sites with ``free_start``)."""
    return np.flatnonzero(net.state_k == 0) if net.free_start else np.unique(net.start_state)


def fleet_value(net: FlightNetwork, V: np.ndarray) -> float:
    """Σ_d V(start state of UAV d): every UAV on its own best path from its site (with
    ``free_start``: D times the best start)."""
    if net.free_start:
        return float(len(net.start_zone) * V[_start_states(net)].max())
    return float(V[net.start_state].sum())


def best_path(net: FlightNetwork, arc_weight: np.ndarray, start_zone: int | None = None) -> np.ndarray:
    """Arc indices (one per step) of a max-weight single-UAV path from the site
    ``start_zone`` (default: the best of the fleet's start sites); ties → lowest arc index."""
    _, V = longest_path(net, arc_weight)
    start, stop = net.out_arcs
    if start_zone is None or net.free_start:
        first = _start_states(net)
        s = int(first[np.argmax(V[first])])
    else:
        s = int(net.state_id[0, int(start_zone), net.battery_steps])
    arcs = []
    for _ in range(net.steps):
        lo, hi = start[s], stop[s]
        val = arc_weight[lo:hi] + V[net.arc_to[lo:hi]]
        a = lo + int(np.argmax(val))
        arcs.append(a)
        s = int(net.arc_to[a])
    return np.array(arcs, dtype=np.int64)
