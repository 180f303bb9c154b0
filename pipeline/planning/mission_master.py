"""Column generation over UAV missions: the restricted master and its pricing DP (issue 19).

In the flight network (:mod:`pipeline.planning.network`) a recharge is one arc
(z,b) → (z,B) at a site z, so every UAV path splits uniquely at its recharge arcs into

* **missions**: from a full-battery site state (k0, r, B) by cover/travel arcs (at most
  B of them), ending with a recharge arc into a full-battery site state (k1, r', B), or
  at the horizon's layer K (the network's alive rule keeps only states that can finish);
* **waits**: the recharge arc (k, r, B) → (k+1, r, B) of a full UAV staying at its site.

The master (:class:`MissionMaster`) is the allocation LP of
:class:`~pipeline.planning.master_lp.MasterLP` (blocks ``shares_eq6_7``,
``running_sum_eq8``, ``maxmin_eq9_10``, ``capacity_eq6``: Σ_a s(a,k,z) −
Σ_m cov_m(k,z)·λ_m ≤ 0) with block ``site_flow_eq2_4``: flow conservation at every
full-battery site state (k, r, B), k < K,

    Σ_{columns leaving (k,r,B)} λ − Σ_{columns entering (k,r,B)} λ = n_r·[k = 0]

(continuity of cover/recharge/travel, eqs. 2-4, at the recharge states; the battery
window, eq. 5, holds inside every mission by construction; layer K is free).  It is an
exact reformulation of the path master's LP: any fleet flow decomposes at its recharge
arcs into missions and waits, and any non-negative combination of them conserving flow
at those states is a fleet flow of D UAVs from their sites (Dantzig-Wolfe over the
segments between recharges, as crew and vehicle scheduling price duties rather than
rosters [1]).  So its optimum is the same LP relaxation, and U(α, w)
(:func:`~pipeline.planning.dual_search.evaluate`) at its duals is a valid bound.

**Pricing** (:func:`price_missions`): with α on ``capacity_eq6`` and ρ(k, r) on
``site_flow_eq2_4`` (ρ(K, ·) = 0), a mission from (k0, r) to (k1, r') has reduced cost
Σ_{(k,z) covered} α(k,z) + ρ(k1, r') − ρ(k0, r).  One backward DP over the network's
layers, V(K) = 0 and V(s) = max over arcs of α-weight + (ρ(k+1, r') for a recharge arc
into a site state, else V(head)), gives the best mission from every (k0, r) at once:
up to K·|R| columns per round, each covering at most B cells.

Measured at full size (docs/benchmarks.md, 300 s of stage 1, interior-point master):
the master value rises faster than the path master's on the default city and on a late
wave, but the bound U(α, w) falls more slowly everywhere except that late wave, and a
round of ~1,000 missions makes the master 2-6x slower; so ``solve_relaxation``'s
default stays the path master.

References
----------
[1] Desrosiers, Lübbecke, "A primer in column generation", in Desaulniers, Desrosiers,
    Solomon (eds.), "Column Generation", Springer (2005).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import SolverError
from pipeline.planning.dual_search import evaluate
from pipeline.planning.instance import COVER, RECHARGE, Instance
from pipeline.planning.master_lp import MasterDuals, MasterLP, SharePoolArg
from pipeline.planning.network import FlightNetwork, longest_path

ROW_SITE_FLOW = "site_flow_eq2_4"

#: a mission column: (row of its start state in ``site_flow_eq2_4``, its arcs in order)
Mission = tuple[int, np.ndarray]


@dataclass
class MissionPricing:
    """One pricing round: the missions with a positive reduced cost (best per start
    state, and those of the best full paths), their reduced costs, and U(α, w)."""

    paths: list[Mission]
    reduced_cost: np.ndarray
    bound: float


def site_states(net: FlightNetwork, instance: Instance) -> np.ndarray:
    """int64 (K, |R|): the full-battery site state (k, r, B) of each layer k < K and
    recharge site r (every one is kept by the network's pruning: e(r) = 0, alive)."""
    R = instance.recharge_zones.astype(np.int64)
    s = net.state_id[: net.steps][:, R, net.battery_steps]
    if (s < 0).any():
        raise SolverError("a full-battery site state is missing from the flight network", field="network")
    return s


class MissionMaster(MasterLP):
    """The restricted master over missions and waits (module docstring)."""

    kind = "mission"

    def __init__(self, instance: Instance, net: FlightNetwork, *, verbose: bool = False,
                 continuations: bool = False, max_new: int | None = None,
                 share_pool: SharePoolArg = None) -> None:
        K, B = net.steps, net.battery_steps
        states = site_states(net, instance)  # (K, |R|)
        self.row_of_state = np.full(net.n_states, -1, dtype=np.int64)
        self.row_of_state[states.ravel()] = np.arange(states.size)
        supply = np.zeros(states.size)
        np.add.at(supply, self.row_of_state[net.start_state], 1.0)
        super().__init__(instance, net, (ROW_SITE_FLOW, supply, supply), verbose=verbose, share_pool=share_pool)
        self.site_state = states
        # waits: the recharge arc (k, r, B) -> (k+1, r, B)
        wait = (net.arc_kind == RECHARGE) & (net.state_b[net.arc_from] == B) & (self.row_of_state[net.arc_from] >= 0)
        self.wait_arcs = np.flatnonzero(wait)
        r0, _ = self.rows[ROW_SITE_FLOW]
        index, values = [], []
        for a in self.wait_arcs:
            i, v = [r0 + int(self.row_of_state[net.arc_from[a]])], [1.0]
            if net.state_k[net.arc_to[a]] < K:
                i.append(r0 + int(self.row_of_state[net.arc_to[a]]))
                v.append(-1.0)
            index.append(i)
            values.append(v)
        self.wait_cols = self._add_cols(index, values) + np.arange(len(self.wait_arcs))
        self.continuations = continuations  # also price :func:`extra_missions`
        self.max_new = max_new  # at most this many DP missions per round (best reduced costs)
        self.mission_arcs: list[np.ndarray] = []
        self.mission_cols: list[int] = []
        self._seen: set[bytes] = set()

    # columns ------------------------------------------------------------------------
    def add_missions(self, missions: list[Mission]) -> int:
        """Add mission columns (start row, arcs); duplicates are skipped.  Returns the
        number added."""
        net, K = self.net, self.net.steps
        r0, _ = self.rows[ROW_SITE_FLOW]
        index: list[list[int]] = []
        values: list[list[float]] = []
        new = []
        for _, arcs in missions:
            key = arcs.tobytes()
            if key in self._seen:
                continue
            self._seen.add(key)
            start = int(self.row_of_state[net.arc_from[arcs[0]]])
            ids = self.cover_rows(arcs).tolist()
            i, v = ids + [r0 + start], [-1.0] * len(ids) + [1.0]
            end = int(net.arc_to[arcs[-1]])
            if net.state_k[end] < K:
                i.append(r0 + int(self.row_of_state[end]))
                v.append(-1.0)
            index.append(i)
            values.append(v)
            new.append(arcs)
        first = self._add_cols(index, values)
        self.mission_arcs.extend(new)
        self.mission_cols.extend(range(first, first + len(new)))
        return len(new)

    add_columns = add_missions

    def has_column(self, column: Mission) -> bool:
        return column[1].tobytes() in self._seen

    @property
    def n_columns(self) -> int:
        return len(self.mission_arcs)

    def split(self, arcs: np.ndarray) -> list[Mission]:
        """A full-horizon path (K arcs) cut at its recharge arcs into its missions (its
        waits are columns already)."""
        net = self.net
        out: list[Mission] = []
        seg: list[int] = []
        for a in arcs.tolist():
            if net.arc_kind[a] == RECHARGE and not seg:
                continue  # a wait
            seg.append(a)
            if net.arc_kind[a] == RECHARGE:
                out.append((int(self.row_of_state[net.arc_from[seg[0]]]), np.asarray(seg, dtype=np.int64)))
                seg = []
        if seg:
            out.append((int(self.row_of_state[net.arc_from[seg[0]]]), np.asarray(seg, dtype=np.int64)))
        return out

    # solutions ----------------------------------------------------------------------
    def duals(self, row_dual: np.ndarray) -> MasterDuals:
        """α, ρ (per full-battery site state, in ``pi``), w from HiGHS' row duals."""
        return self.block_duals(row_dual, ROW_SITE_FLOW)

    def column_values(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(λ per mission, λ per wait) of a master solution ``x`` (columns added after x
        was found carry nothing)."""
        def take(cols: np.ndarray) -> np.ndarray:
            v = np.zeros(len(cols))
            ok = cols < len(x)
            v[ok] = np.clip(x[cols[ok]], 0.0, None)
            return v

        return take(np.asarray(self.mission_cols, dtype=np.int64)), take(np.asarray(self.wait_cols, dtype=np.int64))

    def arc_flow(self, x: np.ndarray) -> np.ndarray:
        """x*: the fleet flow on every arc, missions plus waits, of a master solution."""
        lam, wait = self.column_values(x)
        flow = np.zeros(self.net.n_arcs)
        on = np.flatnonzero(lam > 0)
        if len(on):
            arcs = np.concatenate([self.mission_arcs[j] for j in on])
            np.add.at(flow, arcs, np.repeat(lam[on], [len(self.mission_arcs[j]) for j in on]))
        np.add.at(flow, self.wait_arcs, wait)
        return flow

    # pricing ------------------------------------------------------------------------
    def price(self, d: MasterDuals, extra_paths: list[np.ndarray] | None = None) -> MissionPricing:
        """:func:`price_missions` at the duals (``extra_paths``: more full paths to split)."""
        return price_missions(self, d, extra_paths)

    def start_rho(self, rho: np.ndarray) -> np.ndarray:
        """ρ of the layer-0 state of every start site (in :attr:`sites` order): a full
        path's reduced cost is its α-value minus this (ρ telescopes along its missions)."""
        return rho[self.row_of_state[self.net.state_id[0, self.sites, self.net.battery_steps]]]


def mission_values(master: MissionMaster, alpha: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The backward DP of the module docstring.  Returns (gain per arc: α-weight + the
    head's value, −inf on recharge arcs out of full-battery site states (waits are no
    missions); the best mission value M per site-flow row)."""
    net = master.net
    rho_state = np.zeros(net.n_states)
    rows = master.row_of_state >= 0
    rho_state[rows] = rho[master.row_of_state[rows]]
    rho_state[master.site_state[0]] = 0.0  # never a mission's end (layer 0 has no inflow)
    weight = np.where(net.arc_kind == COVER, alpha[net.arc_k, net.arc_z], 0.0)
    recharge = net.arc_kind == RECHARGE
    V = np.full(net.n_states, -np.inf)
    V[net.state_k == net.steps] = 0.0
    bounds = np.searchsorted(net.arc_k, np.arange(net.steps + 1))
    for k in range(net.steps - 1, -1, -1):
        lo, hi = bounds[k], bounds[k + 1]
        to = net.arc_to[lo:hi]
        val = weight[lo:hi] + np.where(recharge[lo:hi], rho_state[to], V[to])
        np.maximum.at(V, net.arc_from[lo:hi], val)
    gain = weight + np.where(recharge, rho_state[net.arc_to], V[net.arc_to])
    gain[recharge & rows[net.arc_from]] = -np.inf
    M = np.full(master.site_state.size, -np.inf)
    starts = rows[net.arc_from]
    np.maximum.at(M, master.row_of_state[net.arc_from[starts]], gain[starts])
    return gain, M


def best_arcs(net: FlightNetwork, gain: np.ndarray) -> np.ndarray:
    """int64 (n_states,): the first arc of the largest gain leaving each state (−1 if none)."""
    first, stop = net.out_arcs
    has = stop > first
    best = np.full(net.n_states, -np.inf)
    np.maximum.at(best, net.arc_from, gain)
    hit = np.flatnonzero((gain == best[net.arc_from]) & np.isfinite(gain))
    out = np.full(net.n_states, -1, dtype=np.int64)
    # arcs are sorted by their tail state: the first hit per state is the lowest arc index
    s, i = np.unique(net.arc_from[hit], return_index=True)
    out[s] = hit[i]
    out[~has] = -1
    return out


def trace_mission(net: FlightNetwork, arc_of: np.ndarray, state: int) -> np.ndarray:
    """The arcs of the mission from ``state`` following ``arc_of`` until a recharge arc
    or layer K."""
    arcs = []
    s = state
    while net.state_k[s] < net.steps:
        a = int(arc_of[s])
        arcs.append(a)
        if net.arc_kind[a] == RECHARGE:
            break
        s = int(net.arc_to[a])
    return np.asarray(arcs, dtype=np.int64)


def mission_reduced_cost(master: MissionMaster, arcs: np.ndarray, alpha: np.ndarray, rho: np.ndarray) -> float:
    """Σ_{(k,z) covered} α(k,z) + ρ(end) − ρ(start) of one mission (ρ(K, ·) = 0)."""
    net = master.net
    cov = arcs[net.arc_kind[arcs] == COVER]
    end = int(net.arc_to[arcs[-1]])
    r_end = master.row_of_state[end] if net.state_k[end] < net.steps else -1
    start = master.row_of_state[net.arc_from[arcs[0]]]
    return float(alpha[net.arc_k[cov], net.arc_z[cov]].sum() + (rho[r_end] if r_end >= 0 else 0.0) - rho[start])


def price_missions(master: MissionMaster, d: MasterDuals, extra_paths: list[np.ndarray] | None = None
                   ) -> MissionPricing:
    """The best mission from every full-battery site state with a positive reduced
    cost, plus the missions of the best full path of every start site (priced for the
    bound) and of ``extra_paths`` that have one, and U(α, w) at the duals
    (:func:`~pipeline.planning.dual_search.evaluate`)."""
    ev = evaluate(master, d.alpha, d.w)
    rho = d.pi
    if not (np.isfinite(d.alpha).all() and np.isfinite(rho).all()):
        return MissionPricing(paths=[], reduced_cost=np.zeros(0), bound=ev.bound)
    alpha = np.maximum(d.alpha, 0.0)
    gain, M = mission_values(master, alpha, rho)
    rc = M - rho
    rc[: master.site_state.shape[1]][~np.isin(master.site_state[0], master.net.start_state)] = -np.inf
    arc_of = best_arcs(master.net, gain)
    cols: list[Mission] = []
    costs: list[float] = []
    for row in np.flatnonzero(rc > 1e-12):
        arcs = trace_mission(master.net, arc_of, int(master.site_state.ravel()[row]))
        cols.append((int(row), arcs))
        costs.append(float(rc[row]))
    extra = [a for _, a in ev.paths] + list(extra_paths or [])
    more = extra_missions(master, alpha) if master.continuations else []
    if master.max_new is not None and len(cols) > master.max_new:
        keep = np.argsort(-np.asarray(costs), kind="stable")[: master.max_new]
        cols, costs = [cols[i] for i in keep], [costs[i] for i in keep]
    for m in [m for path in extra for m in master.split(path)] + more:
        c = mission_reduced_cost(master, m[1], alpha, rho)
        if c > 1e-12:
            cols.append(m)
            costs.append(c)
    return MissionPricing(paths=cols, reduced_cost=np.asarray(costs), bound=ev.bound)


def extra_missions(master: MissionMaster, alpha: np.ndarray) -> list[Mission]:
    """The first mission of the best full continuation (α-value to the horizon,
    :func:`~pipeline.planning.network.longest_path`) from every full-battery site state
    whose best continuation is not a wait: the missions the potentials V(k, r, B) of
    the full-path DP would price at 0, independent of the master's ρ."""
    net = master.net
    weight = np.where(net.arc_kind == COVER, alpha[net.arc_k, net.arc_z], 0.0)
    _, V = longest_path(net, weight)
    gain = weight + V[net.arc_to]
    arc_of = best_arcs(net, gain)
    starts = master.site_state.ravel()
    first = arc_of[starts]
    ok = (first >= 0) & (net.arc_kind[np.maximum(first, 0)] != RECHARGE)
    ok[: master.site_state.shape[1]] &= np.isin(starts[: master.site_state.shape[1]], net.start_state)
    return [(int(row), trace_mission(net, arc_of, int(starts[row]))) for row in np.flatnonzero(ok)]


__all__ = ["ROW_SITE_FLOW", "MissionMaster", "MissionPricing", "mission_values", "price_missions", "site_states"]
