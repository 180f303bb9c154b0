"""The LP relaxation of the whole problem (eqs. 1-10) at full size, with a certified bound.

The paper relaxes γ, τ, ρ ∈ {0,1} to [0, 1].  Its exact equivalent is the LP of the
fleet-flow model (:mod:`pipeline.planning.flow_model`: the flow polytope of the
(step, zone, battery) network is integral, so the relaxed per-UAV polytope summed over
the UAVs is the relaxed flow polytope).  At the paper's size that LP has ~2M flight arcs
(city: 1.92M arcs, 250k states, 198k shares) and HiGHS' interior point needs 10-15 s
per iteration on this machine (docs/benchmarks.md).  So the same LP is solved here by
column generation over flight paths (Dantzig-Wolfe: the flow polytope is the convex
hull of its paths, so the master LP over all paths *is* the LP relaxation):

* **Master** (:class:`PathMaster`): the allocation part of the LP as it is (shares s,
  running sums S, t; blocks ``shares_eq6_7`` with Σ_a s ≤ 1, ``running_sum_eq8``,
  ``maxmin_eq9_10``), plus block ``capacity_eq6``: Σ_a s(a,k,z) − Σ_p cov_p(k,z)·λ_p ≤ 0
  (a zone hands out spectrum only as far as UAVs cover it; u = Σ_a s eliminated), and
  block ``convexity_eq1_5``: Σ_{p from site r} λ_p = n_r, the UAVs starting at r.
  λ_p ≥ 0 is the (fractional) number of UAVs flying path p.
* **Pricing**: a path's reduced cost is Σ_{(k,z) it covers} α(k,z) − π_r (α, π the
  duals of the two blocks), so the best path of every site is one longest-path pass
  over the flight network with weight α on cover arcs
  (:func:`~pipeline.planning.network.longest_path`).
* **Bound** at every round: U(α, w) of :func:`~pipeline.planning.lagrangian.lagrangian_bound`
  at the master's duals (α, w = the ``maxmin_eq9_10`` duals), which is ≥ the optimum of
  the whole problem for *any* α ≥ 0, w ≥ 0: solver tolerances cannot make it invalid.
  It equals the LP value once no path has a positive reduced cost.  The reported
  bound is the smallest U seen.
* **Stabilisation** (stage 1, :mod:`pipeline.planning.dual_search`, optional): besides
  the master's duals, each round prices at Wentges' smoothed duals and along a few dual
  (subgradient) steps from the best U so far; every U is a bound.
* **Master algorithm**: at full size HiGHS' interior point without crossover
  (:meth:`PathMaster.use_solver`): a master in 12-98 s where warm simplex re-solves of
  the degenerate max-min LP took minutes, and central duals (a stabilisation too).

Exact pruning before the LP: pairs with T = 0, areas and steps without vehicles and
(k,z) no share can use get no columns or rows; the horizon is cut after the last step
with a servable pair (:func:`cut_horizon`: later steps enter no μ̄) with the flight
network's *alive* rule kept for the full horizon, so every path continues feasibly;
identical UAVs are pooled per start site.

Which LP: the paper's objective is eq. (10), max min μ̄.  Its LP optimum is degenerate
after the bottleneck pair: the optimal face leaves every other pair's service free, and
the paper's rounding would then follow whatever values the solver's vertex happens to
have.  So the relaxation is solved in two stages, both over the same master and paths:
stage 1 is eq. (10) (its value is the bound); stage 2 (``tie_break``) keeps t within a
relative 1e-6 of stage 1's value and maximises, among those LP optima,

* ``"throughput"``: Σ T(a,z)·s(a,k,z), the total throughput (the paper's Fig. "total
  throughput"; the same last tie-break as the allocation stage), or
* ``"worst-share"``: the mean μ̄ of the worst ``worst_share`` of the servable pairs
  (Ogryczak's LP for the sum of the m smallest values: max m·r − Σ d, d ≥ r − μ̄,
  d ≥ 0), the leximin objective's next levels in one LP,

so the rounding follows an LP optimum chosen for a reason.  Still the paper's method:
the relaxed variables of an optimal solution of eq. (10)'s LP, rounded by its rule.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from pipeline.errors import InstanceError
from pipeline.planning import highs
from pipeline.planning.dual_search import STABILIZATIONS, Stabilizer, evaluate, trace_paths
from pipeline.planning.flow_model import ROW_MAXMIN, ROW_SHARES
from pipeline.planning.instance import COVER, Instance
from pipeline.planning.lagrangian import capacity_value, greedy_fleet, normalise_weights, prefix_instance
from pipeline.planning.master_lp import MasterDuals, MasterLP, SharePoolArg, useful_capacity
from pipeline.planning.mission_master import MissionMaster
from pipeline.planning.network import FlightNetwork, build_network, longest_path, plan_arcs
from pipeline.planning.phase1 import covering_paths
from pipeline.planning.rounding import fractional_paths
from pipeline.planning.start import start_sites

ROW_CONVEXITY = "convexity_eq1_5"
TIE_BREAKS = ("none", "throughput", "worst-share")

#: relative tolerance kept on stage 1's value t* in stage 2
STAGE2_T_TOL = 1e-6
#: a closed share column joins the pool when its reduced cost exceeds max(this, the
#: path tolerance): below HiGHS' dual feasibility tolerance (1e-7), above its noise
SHARE_RC_FLOOR = 1e-9

def cut_horizon(instance: Instance) -> tuple[Instance, int]:
    """The instance cut after its last step with a servable pair, and that step count.

    μ̄(a,k) and the servable rule for k < K' depend on steps < K' only, so the cut has
    the same objective over the same pairs; with the flight network's alive rule kept
    for the full horizon (``build_network(..., horizon_steps=K)``) every plan of the
    cut continues feasibly to step K, so both problems have the same optimum."""
    ks = np.flatnonzero(instance.servable().any(axis=0))
    K_cut = int(ks.max()) + 1 if len(ks) else 1
    if K_cut >= instance.steps:
        return instance, instance.steps
    return prefix_instance(instance, K_cut), K_cut


class PathMaster(MasterLP):
    """The restricted master LP over flight paths (module docstring), kept in one
    ``highspy.Highs`` object so that every simplex re-solve starts from the last basis
    (:meth:`~pipeline.planning.master_lp.MasterLP.use_solver`: simplex or interior
    point).  Flight rows: ``convexity_eq1_5``, Σ_{p from site r} λ_p = n_r."""

    kind = "path"

    def __init__(self, instance: Instance, net: FlightNetwork, *, verbose: bool = False,
                 share_pool: SharePoolArg = None) -> None:
        _, uavs = np.unique(net.start_zone, return_counts=True)
        super().__init__(instance, net, (ROW_CONVEXITY, uavs.astype(float), uavs.astype(float)), verbose=verbose,
                         share_pool=share_pool)
        self.path_arcs: list[np.ndarray] = []
        self.path_site: list[int] = []
        self.path_cols: list[int] = []
        self._seen: set[bytes] = set()

    # columns ------------------------------------------------------------------------
    def add_paths(self, paths: list[tuple[int, np.ndarray]]) -> int:
        """Add path columns (site index, arcs (K,)); duplicates are skipped.  Returns the
        number added."""
        r_conv, _ = self.rows[ROW_CONVEXITY]
        index: list[list[int]] = []
        values: list[list[float]] = []
        new: list[tuple[int, np.ndarray]] = []
        for site, arcs in paths:
            key = arcs.tobytes()
            if key in self._seen:
                continue
            self._seen.add(key)
            ids = self.cover_rows(arcs)
            index.append(ids.tolist() + [r_conv + int(site)])
            values.append([-1.0] * len(ids) + [1.0])
            new.append((int(site), arcs))
        first = self._add_cols(index, values)
        for j, (site, arcs) in enumerate(new):
            self.path_arcs.append(arcs)
            self.path_site.append(site)
            self.path_cols.append(first + j)
        return len(new)

    def has_path(self, arcs: np.ndarray) -> bool:
        """Whether the path ``arcs`` is a column already."""
        return arcs.tobytes() in self._seen

    # the generic column-generation interface (shared with MissionMaster)
    add_columns = add_paths

    def has_column(self, column: tuple[int, np.ndarray]) -> bool:
        return self.has_path(column[1])

    @property
    def n_columns(self) -> int:
        return len(self.path_arcs)

    def duals(self, row_dual: np.ndarray) -> MasterDuals:
        """α, π (per start site), w from HiGHS' row duals."""
        return self.block_duals(row_dual, ROW_CONVEXITY)

    def price(self, d: MasterDuals) -> Pricing:
        """Best path per start site at the duals (:func:`price`)."""
        return price(self, d)

    def path_flows(self, x: np.ndarray) -> np.ndarray:
        """λ: the (fractional) number of UAVs on each path column."""
        cols = np.asarray(self.path_cols, dtype=np.int64)
        lam = np.zeros(len(cols))
        ok = cols < len(x)  # paths added after the solution x was found carry no flow in it
        lam[ok] = np.clip(x[cols[ok]], 0.0, None)
        return lam

    def arc_flow(self, lam: np.ndarray) -> np.ndarray:
        """x*: the fleet flow on every arc, Σ_p λ_p·[arc on p]."""
        flow = np.zeros(self.net.n_arcs)
        for w, arcs in zip(lam, self.path_arcs, strict=True):
            if w > 0:
                flow[arcs] += w
        return flow


# ---------------------------------------------------------------------------------------
# pricing and the bound
# ---------------------------------------------------------------------------------------
@dataclass
class Pricing:
    """One pricing round: per site its best path and reduced cost; the bound U(α, w)."""

    paths: list[tuple[int, np.ndarray]]
    reduced_cost: np.ndarray  # (n_sites,)
    bound: float


def price(master: PathMaster, d: MasterDuals) -> Pricing:
    """Best path of every start site for the duals, and U(α, w) at them (valid for any
    α ≥ 0, w ≥ 0: :func:`~pipeline.planning.lagrangian.lagrangian_bound`'s formula;
    :func:`~pipeline.planning.dual_search.evaluate`)."""
    ev = evaluate(master, d.alpha, d.w)
    return Pricing(paths=ev.paths, reduced_cost=ev.path_value - d.pi, bound=ev.bound)


def complementary_paths(master: PathMaster, d: MasterDuals, n_extra: int) -> list[tuple[int, np.ndarray]]:
    """Up to ``n_extra`` more paths per start site at the master's duals: the j-th is the
    best path once α is zeroed on every (k,z) the paths found before cover (the greedy
    fleet's rule, :func:`~pipeline.planning.lagrangian.greedy_fleet`), kept when its
    reduced cost at the true α, Σ_{(k,z) covered} α(k,z) − π_r, is > 0."""
    net = master.net
    cover = net.arc_kind == COVER
    alpha = np.maximum(d.alpha, 0.0)
    left = alpha.copy()
    out: list[tuple[int, np.ndarray]] = []
    for j in range(n_extra + 1):
        weight = np.where(cover, left[net.arc_k, net.arc_z], 0.0)
        _, V = longest_path(net, weight)
        for i, arcs in trace_paths(master, weight, V):
            ca = arcs[cover[arcs]]
            kz = np.unique(net.arc_k[ca] * net.n_zones + net.arc_z[ca])
            if j > 0 and alpha.ravel()[kz].sum() - d.pi[i] > 0:
                out.append((i, arcs))
            left.ravel()[kz] = 0.0
        if left.max(initial=0.0) <= 0:
            break
    return out


def _extra_paths(master: Any, d: MasterDuals, *, n_extra: int) -> list[tuple[int, np.ndarray]]:
    return complementary_paths(master, d, n_extra)


# ---------------------------------------------------------------------------------------
# the two stages
# ---------------------------------------------------------------------------------------
@dataclass
class Relaxation:
    """The solved LP relaxation.

    ``instance`` / ``network``: the (cut) instance and its flight network the LP ran on;
    ``paths`` [(λ, arcs)] its optimal path flows (the per-UAV relaxed values are dealt
    from them), ``x_star`` the arc flows; ``lp_value`` stage 1's value t* (eq. 10);
    ``bound`` the smallest certified U(α, w) (valid for the whole problem; inf if none);
    ``gap`` 1 − lp_value/bound at the end of stage 1; ``history`` one row per round."""

    instance: Instance
    network: FlightNetwork
    steps_full: int
    paths: list[tuple[float, np.ndarray]]
    x_star: np.ndarray
    lp_value: float
    bound: float
    gap: float
    converged: bool
    tie_break: str
    stage2_value: float
    stage2_converged: bool
    seconds: dict[str, float]
    size: dict[str, Any]
    history: list[dict[str, Any]] = field(default_factory=list)


def _initial_paths(inst: Instance, net: FlightNetwork, master: MasterLP) -> list[tuple[int, np.ndarray]]:
    """Greedy spread paths (each UAV from its site on the longest path over uncovered
    (k,z), priced by the capacity values of uniform weights) as first columns."""
    m, _ = capacity_value(inst, normalise_weights(inst, np.ones_like(inst.N)), net.coverable())
    plan = greedy_fleet(inst, net, m)
    site_index = {int(z): i for i, z in enumerate(master.sites)}
    arcs = plan_arcs(net, plan)
    return [(site_index[int(net.start_zone[d])], arcs[d]) for d in range(inst.drones)]


def _solve_master(master: AnyMaster, deadline: float, cold_s: float | None) -> highs.HighsResult:
    """Re-solve the master from its last basis within twice the last solve from scratch
    (at least 10 s); if that does not finish, solve from scratch with presolve.

    Measured on a 150-area random instance (masters of 100k+ share columns): a warm
    re-solve after new paths took 1-3 s in most rounds but 112-151 s in some, where a
    solve from scratch took 10-36 s."""
    left = deadline - time.perf_counter()
    if master.solver == "ipm":  # no warm start for the interior point
        return master.solve(left)
    if cold_s is not None:
        r = master.solve(min(left, max(10.0, 2.0 * cold_s)))
        if r.optimal or time.perf_counter() >= deadline:
            return r
        left = deadline - time.perf_counter()
    r = master.solve(left, cold=True)
    r.iterations["cold"] = 1
    return r


#: the restricted masters the column generation runs on
AnyMaster = PathMaster | MissionMaster
#: ``master="mission-top"``: at most this many DP missions per recharge site and round
MISSION_TOP_PER_SITE = 10
MASTERS = ("path", "mission", "mission-cont", "mission-top")

#: extra columns per round, from the master and its duals (``optimized``: whole greedy fleets)
ExtraColumns = Callable[[Any, MasterDuals], list[tuple[int, np.ndarray]]]


def _price_round(
    master: AnyMaster, r: highs.HighsResult, stage: int, stabilizer: Stabilizer | None, deadline: float,
) -> tuple[MasterDuals, list[tuple[int, np.ndarray]], np.ndarray, float, dict[str, Any]]:
    """Pricing after one master solve: stage 1 of the path master by the ``stabilizer``
    (:meth:`~pipeline.planning.dual_search.Stabilizer.price_round`), otherwise at the
    master's duals only (``master.price``).  Returns (duals, columns priced, reduced
    costs at the master's duals, the round's bound, history fields)."""
    assert r.row_dual is not None
    d = master.duals(r.row_dual)
    if stage == 1 and stabilizer is not None and isinstance(master, PathMaster):
        rr = stabilizer.price_round(master, d.alpha, d.pi, d.w, master_value=float(r.objective),
                                    master_seconds=r.solve_seconds, deadline=deadline)
        info = {"dual_evaluations": rr.evaluations, "dual_seconds": rr.seconds, "beta": rr.beta}
        return d, rr.paths, rr.reduced_cost, rr.bound, info
    if stage == 1 and stabilizer is not None and stabilizer.method != "none":
        # a full path's reduced cost in the mission master telescopes to Σ α − ρ(0, r):
        # the stabiliser prices full paths at π = ρ of the layer-0 site states; their
        # missions with a positive reduced cost join the best mission of every state
        assert isinstance(master, MissionMaster)
        rr = stabilizer.price_round(master, d.alpha, master.start_rho(d.pi), d.w, master_value=float(r.objective),
                                    master_seconds=r.solve_seconds, deadline=deadline)
        mp = master.price(d, extra_paths=[a for _, a in rr.paths])
        info = {"dual_evaluations": rr.evaluations + 1, "dual_seconds": rr.seconds, "beta": rr.beta}
        return d, mp.paths, mp.reduced_cost, min(rr.bound, mp.bound), info
    pr = master.price(d)
    return d, pr.paths, pr.reduced_cost, pr.bound, {}


def _column_generation(
    master: AnyMaster, *, stage: int, deadline: float, gap_tol: float, rc_tol: float,
    history: list[dict[str, Any]], best_bound: float, stabilizer: Stabilizer | None = None,
    extra_columns: ExtraColumns | None = None, stop: Callable[[list[dict[str, Any]]], bool] | None = None,
) -> tuple[highs.HighsResult | None, float, bool]:
    """Re-solve and price until no path improves at the master's duals (stage 2: reduced
    costs ≤ rc_tol·|obj|), the certified gap ≤ gap_tol (stage 1), the deadline, or
    ``stop(history)`` is true after a round's row (e.g. the values stall: not converged).

    Stage 1 prices with ``stabilizer`` (:mod:`pipeline.planning.dual_search`: Wentges
    smoothing and dual steps; every path it priced becomes a column);
    ``extra_columns`` adds more per round.  Returns (the last master solved to
    optimality, or None if none was; best bound; converged).  Shared by ``relaxed``
    and ``optimized``."""
    t0 = time.perf_counter()
    cold_s = None  # seconds of the last solve from scratch
    last_ok: highs.HighsResult | None = None
    while True:
        r = _solve_master(master, deadline, cold_s)
        if not r.optimal or r.x is None or r.row_dual is None:
            # the master hit the deadline: neither its primal nor its duals can be used
            history.append({"stage": stage, "master_status": r.status, "master_seconds": r.solve_seconds,
                            "columns": master.n_columns, "seconds": time.perf_counter() - t0})
            return last_ok, best_bound, False
        last_ok = r
        if r.iterations.get("cold"):
            cold_s = r.solve_seconds
        d, paths, rc, bound, info = _price_round(master, r, stage, stabilizer, deadline)
        if stage == 1:
            best_bound = min(best_bound, bound)
        obj = float(r.objective)
        tol = rc_tol * max(abs(obj), 1e-12)
        improving = [p for p, c in zip(paths, rc, strict=False) if c > tol]
        shares = master.price_shares(r.row_dual, max(tol, SHARE_RC_FLOOR))  # (pool only) shares pricing out
        gap = 1.0 - obj / best_bound if stage == 1 and np.isfinite(best_bound) and best_bound > 1e-15 else float("nan")
        history.append({
            "stage": stage, "objective": obj, "bound": best_bound if stage == 1 else float("nan"),
            "columns": master.n_columns, "max_reduced_cost": float(rc.max(initial=0.0)),
            "master_seconds": r.solve_seconds, "master_status": r.status,
            "master_iterations": r.iterations["simplex"], "seconds": time.perf_counter() - t0,
            **_pool_fields(master, shares), **info,
        })
        if stage == 1 and gap <= gap_tol:
            return r, best_bound, True
        if not len(shares) and not any(not master.has_column(p) for p in improving):
            return r, best_bound, True  # no path (or only paths already in the master: optimal
            # within the master's dual tolerance) and no share prices out
        if time.perf_counter() >= deadline or (stop is not None and stop(history)):
            return r, best_bound, False
        master.add_columns(paths + (extra_columns(master, d) if extra_columns is not None else []))
        master.add_shares(shares)


def _pool_fields(master: AnyMaster, shares: np.ndarray) -> dict[str, Any]:
    """History fields of the share pool: shares open before this round, shares priced out."""
    if master.pool is None:
        return {}
    return {"shares_open": master.pool.n_open, "shares_priced": int(len(shares))}


def _add_worst_share_rows(master: AnyMaster, worst_share: float) -> np.ndarray:
    """Ogryczak's LP for the sum of the m smallest μ̄ over the servable pairs
    (m = ⌈worst_share · pairs⌉): columns r (free) and d_i ≥ 0, rows μ̄_i + d_i − r ≥ 0
    (the ``maxmin_eq9_10`` rows with d_i − r in place of −t).  Returns the stage-2 costs
    of the new columns (m on r, −1 on every d_i), in the order they were added."""
    model, h = master.model, master.h
    lo, hi = model.rows[ROW_MAXMIN]
    M = sp.csr_matrix(model.A)[lo:hi].tolil()
    M[:, model.t_col] = 0.0
    M = sp.csr_matrix(M)
    n_pairs = hi - lo
    n_cols = h.getNumCol()
    m = max(1, int(np.ceil(worst_share * n_pairs)))
    h.addCols(1 + n_pairs, np.zeros(1 + n_pairs), np.r_[-highs._INF, np.zeros(n_pairs)],
              np.full(1 + n_pairs, highs._INF), 0, np.zeros(1 + n_pairs, np.int32), np.zeros(0, np.int32),
              np.zeros(0))
    r_col, d0 = n_cols, n_cols + 1
    extra = sp.csr_matrix(
        (np.r_[np.ones(n_pairs), -np.ones(n_pairs)],
         (np.r_[np.arange(n_pairs), np.arange(n_pairs)], np.r_[np.arange(n_pairs), np.full(n_pairs, n_pairs)])),
        shape=(n_pairs, n_pairs + 1),
    )  # columns: d_0..d_{n-1}, then r
    rows = sp.hstack([M, sp.csr_matrix((n_pairs, n_cols - M.shape[1]))], format="csr")
    # reorder the extra block to the added columns (r first, then the d's)
    full = sp.hstack([rows, extra[:, n_pairs:], extra[:, :n_pairs]], format="csr")
    h.addRows(n_pairs, np.zeros(n_pairs), np.full(n_pairs, highs._INF), full.nnz,
              full.indptr[:-1].astype(np.int32), full.indices.astype(np.int32), full.data.astype(np.float64))
    cost = np.r_[float(m), -np.ones(n_pairs)]
    master.worst = {"r_col": r_col, "d0": d0, "m": m, "pairs": n_pairs}
    return cost


def _stage2_objective(master: AnyMaster, t_star: float, tie_break: str, worst_share: float) -> None:
    """Keep t ≥ t*(1 − 1e-6) and set stage 2's objective (module docstring)."""
    model, h = master.model, master.h
    t_col = model.t_col
    h.changeColBounds(t_col, max(0.0, t_star * (1 - STAGE2_T_TOL)), highs._INF)
    if tie_break == "throughput":
        n = h.getNumCol()
        cost = np.zeros(n)
        lo, hi = model.cols["s"]
        cost[lo:hi] = model.s_T
    elif tie_break == "worst-share":
        n0 = h.getNumCol()
        extra = _add_worst_share_rows(master, worst_share)
        n = h.getNumCol()
        cost = np.r_[np.zeros(n0), extra]
    else:
        raise InstanceError(f"tie_break={tie_break!r}; expected one of {TIE_BREAKS}", field="tie_break")
    h.changeColsCost(n, np.arange(n, dtype=np.int32), cost)


def _unsolved(
    cut: Instance, net: FlightNetwork, steps_full: int, initial: list[tuple[int, np.ndarray]], K_cut: int,
    history: list[dict[str, Any]], seconds: float, tie_break: str,
) -> Relaxation:
    """The relaxation when no master LP was solved in time: x* = the initial paths (an
    integral flow, so the rounding keeps it), no LP value, no bound (``bound = inf``)."""
    paths = [(1.0, arcs) for _, arcs in initial]
    flow = np.zeros(net.n_arcs)
    for _, arcs in paths:
        flow[arcs] += 1.0
    return Relaxation(
        instance=cut, network=net, steps_full=steps_full, paths=paths, x_star=flow,
        lp_value=float("nan"), bound=float("inf"), gap=float("nan"), converged=False, tie_break=tie_break,
        stage2_value=float("nan"), stage2_converged=False,
        seconds={"build": seconds, "stage1": 0.0, "stage2": 0.0},
        size={"steps_cut": K_cut, "arcs": net.n_arcs, "states": net.n_states, "path_columns": len(paths),
              "rounds": len(history), "master_solved": 0},
        history=history,
    )


def build_master(
    cut: Instance, net: FlightNetwork, master: str, *, verbose: bool = False,
    share_pool: SharePoolArg = None,
) -> tuple[AnyMaster, list[tuple[int, np.ndarray]]]:
    """The restricted master ``master`` ("path" | "mission") with its first columns: the
    greedy paths of :func:`_initial_paths`, then phase 1
    (:func:`~pipeline.planning.phase1.covering_paths`: paths until every coverable
    servable pair is covered by a column, so the first LP is > 0 wherever the LP
    relaxation is; the greedy alone left 14,627 of late-decay:0's 43,144 pairs uncovered
    and its master at LP 0 for a whole stage 1), the mission master's cut at their
    recharges, and, with a ``share_pool`` (:class:`~pipeline.planning.master_lp.MasterLP`),
    every share on a (k,z) they cover (a column on a (k,z) whose shares are closed serves
    no pair: on main the CG's columns covered every pair after one round, the LP stayed
    0).  Returns (master, the greedy paths: one per UAV)."""
    if master not in MASTERS:
        raise InstanceError(f"master={master!r}; expected one of {MASTERS}", field="master")
    mst: AnyMaster = (PathMaster(cut, net, verbose=verbose, share_pool=share_pool) if master == "path"
                      else MissionMaster(cut, net, verbose=verbose, continuations=master == "mission-cont",
                                         share_pool=share_pool,
                                         max_new=MISSION_TOP_PER_SITE * len(cut.recharge_zones)
                                         if master == "mission-top" else None))
    initial = _initial_paths(cut, net, mst)
    first = initial + covering_paths(mst, [arcs for _, arcs in initial])  # phase 1: every coverable pair
    if isinstance(mst, PathMaster):
        mst.add_paths(first)
    else:
        mst.add_missions([m for _, arcs in first for m in mst.split(arcs)])
    mst.open_covered_shares([arcs for _, arcs in first])
    return mst, initial


def relaxed_flow(master: AnyMaster, x: np.ndarray) -> tuple[list[tuple[float, np.ndarray]], np.ndarray]:
    """(weighted full-horizon paths, x* the arc flow) of a master solution ``x``: the
    path master's path columns; the mission master's fleet flow (missions + waits)
    decomposed into paths (:func:`~pipeline.planning.rounding.fractional_paths`)."""
    if isinstance(master, PathMaster):
        lam = master.path_flows(x)
        paths = [(float(w), a) for w, a in zip(lam, master.path_arcs, strict=True) if w > 1e-9]
        return paths, master.arc_flow(lam)
    flow = master.arc_flow(x)
    return fractional_paths(master.net, flow, max_paths=50 * master.instance.drones), flow


def solve_relaxation(
    instance: Instance,
    *,
    time_limit_s: float | None = 600.0,
    tie_break: str = "throughput",
    worst_share: float = 0.1,
    gap_tol: float = 1e-6,
    stage1_share: float = 0.7,
    stabilization: str = "none",
    master_solver: str = "auto",
    master: str = "path",
    share_pool: SharePoolArg = None,
    extra_paths: int = 0,
    verbose: bool = False,
) -> Relaxation:
    """The LP relaxation by column generation (module docstring).

    ``stabilization`` (stage 1): ``"none"`` prices at the master's duals only,
    ``"wentges"`` also at the smoothed duals, ``"steps"`` also along dual steps between
    master solves, ``"auto"`` both (:mod:`pipeline.planning.dual_search`); the default
    "none" because neither lowered the bound at full size in 300 s (docs/benchmarks.md).
    ``master_solver`` (stage 1; stage 2 runs simplex): :meth:`PathMaster.use_solver`.
    ``master``: ``"path"`` (:class:`PathMaster`, columns: full-horizon flight paths) or
    ``"mission"`` (:class:`~pipeline.planning.mission_master.MissionMaster`, columns:
    missions between recharges and waits; the same LP; ``stabilization`` prices full
    paths, whose missions become columns) or ``"mission-cont"`` (the mission master also
    pricing the first mission of the best continuation from every site state,
    :func:`~pipeline.planning.mission_master.extra_missions`) or ``"mission-top"`` (only
    the ``MISSION_TOP_PER_SITE``·|R| best missions of the DP per round).
    ``share_pool``: the masters' share columns (:class:`~pipeline.planning.master_lp.MasterLP`:
    None (default) all, q a pool of the q best zones per (a,k) grown by pricing, "auto" a
    pool of 1 above 60k shares: :data:`~pipeline.planning.master_lp.POOL_MIN_SHARES`).
    ``extra_paths`` (path master, stage 1): that many more paths per site and round
    (:func:`complementary_paths`).

    Stage 1 (eq. 10) may use ``stage1_share`` of the time limit; stage 2 (``tie_break``)
    the rest.  If no master is solved within the time, the result holds the initial
    paths, no LP value and no bound (``bound = inf``, ``converged`` False)."""
    if tie_break not in TIE_BREAKS:
        raise InstanceError(f"tie_break={tie_break!r}; expected one of {TIE_BREAKS}", field="tie_break")
    if stabilization not in STABILIZATIONS:
        raise InstanceError(f"stabilization={stabilization!r}; expected one of {STABILIZATIONS}",
                            field="stabilization")
    t0 = time.perf_counter()
    budget = float("inf") if time_limit_s is None else float(time_limit_s)
    cut, K_cut = cut_horizon(instance)
    net = build_network(cut, start_zone=start_sites(instance), horizon_steps=instance.steps)
    mst, initial = build_master(cut, net, master, verbose=verbose, share_pool=share_pool)
    mst.use_solver(master_solver)
    build_s = time.perf_counter() - t0
    history: list[dict[str, Any]] = []
    extra: ExtraColumns | None = None
    if extra_paths > 0 and isinstance(mst, PathMaster):
        extra = functools.partial(_extra_paths, n_extra=extra_paths)
    r, bound, converged = _column_generation(
        mst, stage=1, deadline=t0 + stage1_share * budget, gap_tol=gap_tol, rc_tol=1e-9,
        history=history, best_bound=float("inf"), stabilizer=Stabilizer(stabilization), extra_columns=extra,
    )
    if r is None or r.x is None:
        # not one master solved within the time: no LP value and no bound, but a plan is
        # still owed: the initial paths (one integral flight per UAV from its site)
        return _unsolved(cut, net, instance.steps, initial, K_cut, history, time.perf_counter() - t0, tie_break)
    t_star = float(r.objective)
    stage1_s = time.perf_counter() - t0 - build_s
    stage2_value, stage2_conv = float("nan"), False
    x = r.x
    if tie_break != "none" and cut.servable().any():
        mst.use_solver("simplex")  # a vertex of the optimal face for the rounding
        _stage2_objective(mst, t_star, tie_break, worst_share)
        r2, _, stage2_conv = _column_generation(
            mst, stage=2, deadline=t0 + budget, gap_tol=gap_tol, rc_tol=1e-7, history=history, best_bound=bound,
        )
        if r2 is not None and r2.x is not None:
            x, stage2_value = r2.x, float(r2.objective)
    paths, x_star = relaxed_flow(mst, x)
    gap = 1.0 - t_star / bound if np.isfinite(bound) and bound > 1e-15 else (0.0 if bound <= 1e-15 else float("nan"))
    return Relaxation(
        instance=cut, network=net, steps_full=instance.steps, paths=paths, x_star=x_star,
        lp_value=t_star, bound=bound, gap=float(max(gap, 0.0)) if np.isfinite(gap) else gap,
        converged=converged, tie_break=tie_break, stage2_value=stage2_value, stage2_converged=stage2_conv,
        seconds={"build": build_s, "stage1": stage1_s, "stage2": time.perf_counter() - t0 - build_s - stage1_s},
        size={"steps_cut": K_cut, "arcs": net.n_arcs, "states": net.n_states, "share_vars": int(len(mst.model.s_a)),
              "capacity_rows": int(len(mst.model.kz_k)), "servable_pairs": int(mst.model.servable_pairs),
              "path_columns": mst.n_columns, "master": master, "rounds": len(history),
              "shares_open": int(mst.pool.n_open) if mst.pool is not None else int(len(mst.model.s_a))},
        history=history,
    )


__all__ = ["MASTERS", "ROW_SHARES", "MasterDuals", "PathMaster", "Relaxation", "build_master", "cut_horizon",
           "relaxed_flow", "solve_relaxation", "useful_capacity"]
