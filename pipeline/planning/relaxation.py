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

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from pipeline.errors import InstanceError
from pipeline.planning import highs
from pipeline.planning.dual_search import STABILIZATIONS, Stabilizer, evaluate
from pipeline.planning.flow_model import ROW_MAXMIN, ROW_SHARES, FlowModel, build_model
from pipeline.planning.instance import COVER, Instance
from pipeline.planning.lagrangian import capacity_value, greedy_fleet, normalise_weights, prefix_instance
from pipeline.planning.network import FlightNetwork, build_network, plan_arcs
from pipeline.planning.start import start_sites

ROW_PATH_CAPACITY = "capacity_eq6"
ROW_CONVEXITY = "convexity_eq1_5"
TIE_BREAKS = ("none", "throughput", "worst-share")

#: relative tolerance kept on stage 1's value t* in stage 2
STAGE2_T_TOL = 1e-6

#: master LP algorithms (``master_solver``); "auto": interior point above this many shares
MASTER_SOLVERS = ("auto", "simplex", "ipm")
MASTER_IPM_MIN_SHARES = 60_000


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


def useful_capacity(instance: Instance, net: FlightNetwork) -> np.ndarray:
    """bool (K, Z): coverable (k,z) where some servable-area pair with T > 0 has N > 0
    (elsewhere a covering UAV hands out nothing: no capacity row is needed)."""
    served: np.ndarray = np.asarray(instance.servable().any(axis=1))
    need = ((instance.N > 0) & served[:, None]).T.astype(float) @ (instance.T_mbps > 0).astype(float)
    return net.coverable() & (need > 0)


@dataclass
class MasterDuals:
    """The master's duals read by block: α(k,z) ≥ 0, π per start site, w(a,k) ≥ 0."""

    alpha: np.ndarray  # (K, Z)
    pi: np.ndarray  # (n_sites,)
    w: np.ndarray  # (A, K)


class PathMaster:
    """The restricted master LP over flight paths (module docstring), kept in one
    ``highspy.Highs`` object so that every simplex re-solve starts from the last basis
    (:meth:`use_solver`: simplex or interior point)."""

    def __init__(self, instance: Instance, net: FlightNetwork, *, verbose: bool = False) -> None:
        self.instance, self.net = instance, net
        self.useful = useful_capacity(instance, net)
        model = build_model(instance, fixed_capacity=self.useful.astype(float))
        self.model: FlowModel = model
        K, Z = instance.steps, instance.n_zones
        self.kz_id = np.full((K, Z), -1, dtype=np.int64)
        self.kz_id[model.kz_k, model.kz_z] = np.arange(len(model.kz_k))
        self.sites, self.site_uavs = np.unique(net.start_zone, return_counts=True)
        n_kz, n_sites = len(model.kz_k), len(self.sites)
        m0, n0 = model.A.shape
        s_lo, _ = model.cols["s"]
        # capacity_eq6: Σ_a s(a,k,z) − Σ_p cov_p(k,z) λ_p ≤ 0 (path terms added with the paths)
        cap = sp.csr_matrix(
            (np.ones(len(model.s_a)), (self.kz_id[model.s_k, model.s_z], s_lo + np.arange(len(model.s_a)))),
            shape=(n_kz, n0),
        )
        A = sp.vstack([model.A, cap, sp.csr_matrix((n_sites, n0))], format="csc")
        self.rows = dict(model.rows)
        self.rows[ROW_PATH_CAPACITY] = (m0, m0 + n_kz)
        self.rows[ROW_CONVEXITY] = (m0 + n_kz, m0 + n_kz + n_sites)
        row_lo = np.r_[model.row_lo, np.full(n_kz, -np.inf), self.site_uavs.astype(float)]
        row_hi = np.r_[model.row_hi, np.zeros(n_kz), self.site_uavs.astype(float)]
        self.n_base_cols = n0
        self.h = highs.new_highs(verbose)
        highs._set_options(self.h, verbose=verbose, presolve=True, solver="simplex")
        self.h.passModel(highs.highs_lp(model.c, A, row_lo, row_hi, model.col_lo, model.col_hi))
        self.solver = "simplex"
        self.worst: dict[str, int] = {}
        self.path_arcs: list[np.ndarray] = []
        self.path_site: list[int] = []
        self.path_cols: list[int] = []
        self._seen: set[bytes] = set()

    # columns ------------------------------------------------------------------------
    def add_paths(self, paths: list[tuple[int, np.ndarray]]) -> int:
        """Add path columns (site index, arcs (K,)); duplicates are skipped.  Returns the
        number added."""
        net = self.net
        starts, index, values = [0], [], []
        r_cap, _ = self.rows[ROW_PATH_CAPACITY]
        r_conv, _ = self.rows[ROW_CONVEXITY]
        added, first_col = 0, self.h.getNumCol()
        for site, arcs in paths:
            key = arcs.tobytes()
            if key in self._seen:
                continue
            self._seen.add(key)
            cov = arcs[net.arc_kind[arcs] == COVER]
            ids = self.kz_id[net.arc_k[cov], net.arc_z[cov]]
            ids = np.unique(ids[ids >= 0])
            index.extend((r_cap + ids).tolist() + [r_conv + site])
            values.extend([-1.0] * len(ids) + [1.0])
            starts.append(len(index))
            self.path_arcs.append(arcs)
            self.path_site.append(int(site))
            self.path_cols.append(first_col + added)
            added += 1
        if added:
            self.h.addCols(
                added, np.zeros(added), np.zeros(added), np.full(added, highs._INF), len(index),
                np.asarray(starts[:-1], dtype=np.int32), np.asarray(index, dtype=np.int32),
                np.asarray(values, dtype=np.float64),
            )
        return added

    def has_path(self, arcs: np.ndarray) -> bool:
        """Whether the path ``arcs`` is a column already."""
        return arcs.tobytes() in self._seen

    # solving ------------------------------------------------------------------------
    def use_solver(self, name: str) -> None:
        """``"simplex"`` (vertex solutions, warm re-solves from the last basis) or
        ``"ipm"`` (HiGHS' interior point without crossover, every solve from scratch:
        duals near the centre of the optimal dual face, the interior-point stabilisation
        of Rousseau, Gendreau & Feillet, "Interior point stabilization for column
        generation", Oper. Res. Lett. 35 (2007)).  ``"auto"``: ipm above
        ``MASTER_IPM_MIN_SHARES`` share variables.  Measured on the default city (one
        thread, machine load 3-5): the first master 117 s by simplex, 24 s by ipm; the
        next two ipm masters 12 s and 23 s, where warm simplex re-solves took > 100 s."""
        if name not in MASTER_SOLVERS:
            raise InstanceError(f"master_solver={name!r}; expected one of {MASTER_SOLVERS}", field="master_solver")
        if name == "auto":
            name = "ipm" if len(self.model.s_a) > MASTER_IPM_MIN_SHARES else "simplex"
        self.solver = name
        self.h.setOptionValue("solver", name)
        self.h.setOptionValue("run_crossover", "off" if name == "ipm" else "on")

    def solve(self, time_limit_s: float | None = None, *, cold: bool = False) -> highs.HighsResult:
        """Re-solve from the last basis (``cold``: from scratch, with presolve: measured
        faster right after a master whose t was 0, where the new paths change the whole
        optimal face: 24 s cold against 151 s warm on a 150-area random instance)."""
        highs.set_time_limit(self.h, None if time_limit_s is None else max(time_limit_s, 1.0))
        if cold:
            self.h.clearSolver()
        n = self.h.getNumCol()
        return highs.run(self.h, is_mip=False, size=(self.h.getNumRow(), n, 0))

    def duals(self, row_dual: np.ndarray) -> MasterDuals:
        """α, π, w from HiGHS' row duals (maximisation: a binding ≤ row has a dual ≥ 0)."""
        K, Z = self.instance.steps, self.instance.n_zones
        lo, hi = self.rows[ROW_PATH_CAPACITY]
        alpha = np.zeros((K, Z))
        alpha[self.model.kz_k, self.model.kz_z] = np.maximum(row_dual[lo:hi], 0.0)
        lo, hi = self.rows[ROW_CONVEXITY]
        pi = row_dual[lo:hi].copy()
        w = np.zeros((self.instance.n_areas, K))
        srv_a, srv_k = np.nonzero(self.instance.servable())
        lo, hi = self.rows[ROW_MAXMIN]
        w[srv_a, srv_k] = np.abs(row_dual[lo:hi])
        return MasterDuals(alpha=alpha, pi=pi, w=w)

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


def _initial_paths(inst: Instance, net: FlightNetwork, master: PathMaster) -> list[tuple[int, np.ndarray]]:
    """Greedy spread paths (each UAV from its site on the longest path over uncovered
    (k,z), priced by the capacity values of uniform weights) as first columns."""
    m, _ = capacity_value(inst, normalise_weights(inst, np.ones_like(inst.N)), net.coverable())
    plan = greedy_fleet(inst, net, m)
    site_index = {int(z): i for i, z in enumerate(master.sites)}
    arcs = plan_arcs(net, plan)
    return [(site_index[int(net.start_zone[d])], arcs[d]) for d in range(inst.drones)]


def _solve_master(master: PathMaster, deadline: float, cold_s: float | None) -> highs.HighsResult:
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


#: extra columns per round, from the master and its duals (``optimized``: whole greedy fleets)
ExtraColumns = Callable[[PathMaster, MasterDuals], list[tuple[int, np.ndarray]]]


def _price_round(
    master: PathMaster, r: highs.HighsResult, stage: int, stabilizer: Stabilizer | None, deadline: float,
) -> tuple[MasterDuals, list[tuple[int, np.ndarray]], np.ndarray, float, dict[str, Any]]:
    """Pricing after one master solve: stage 1 by the ``stabilizer``
    (:meth:`~pipeline.planning.dual_search.Stabilizer.price_round`), stage 2 at the
    master's duals only.  Returns (duals, paths priced, reduced costs at the master's
    duals, the round's bound, history fields)."""
    assert r.row_dual is not None
    d = master.duals(r.row_dual)
    if stage == 1 and stabilizer is not None:
        rr = stabilizer.price_round(master, d.alpha, d.pi, d.w, master_value=float(r.objective),
                                    master_seconds=r.solve_seconds, deadline=deadline)
        info = {"dual_evaluations": rr.evaluations, "dual_seconds": rr.seconds, "beta": rr.beta}
        return d, rr.paths, rr.reduced_cost, rr.bound, info
    pr = price(master, d)
    return d, pr.paths, pr.reduced_cost, pr.bound, {}


def _column_generation(
    master: PathMaster, *, stage: int, deadline: float, gap_tol: float, rc_tol: float,
    history: list[dict[str, Any]], best_bound: float, stabilizer: Stabilizer | None = None,
    extra_columns: ExtraColumns | None = None,
) -> tuple[highs.HighsResult | None, float, bool]:
    """Re-solve and price until no path improves at the master's duals (stage 2: reduced
    costs ≤ rc_tol·|obj|), the certified gap ≤ gap_tol (stage 1), or the deadline.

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
                            "columns": len(master.path_arcs), "seconds": time.perf_counter() - t0})
            return last_ok, best_bound, False
        last_ok = r
        if r.iterations.get("cold"):
            cold_s = r.solve_seconds
        d, paths, rc, bound, info = _price_round(master, r, stage, stabilizer, deadline)
        if stage == 1:
            best_bound = min(best_bound, bound)
        obj = float(r.objective)
        improving = [p for p, c in zip(paths, rc, strict=False) if c > rc_tol * max(abs(obj), 1e-12)]
        gap = 1.0 - obj / best_bound if stage == 1 and np.isfinite(best_bound) and best_bound > 1e-15 else float("nan")
        history.append({
            "stage": stage, "objective": obj, "bound": best_bound if stage == 1 else float("nan"),
            "columns": len(master.path_arcs), "max_reduced_cost": float(rc.max(initial=0.0)),
            "master_seconds": r.solve_seconds, "master_status": r.status,
            "master_iterations": r.iterations["simplex"], "seconds": time.perf_counter() - t0, **info,
        })
        if not improving or (stage == 1 and gap <= gap_tol):
            return r, best_bound, True
        if not any(not master.has_path(a) for _, a in improving):
            return r, best_bound, True  # only paths already in the master price out:
            # optimal within the master's dual tolerance
        if time.perf_counter() >= deadline:
            return r, best_bound, False
        master.add_paths(paths + (extra_columns(master, d) if extra_columns is not None else []))


def _add_worst_share_rows(master: PathMaster, worst_share: float) -> np.ndarray:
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


def _stage2_objective(master: PathMaster, t_star: float, tie_break: str, worst_share: float) -> None:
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
    verbose: bool = False,
) -> Relaxation:
    """The LP relaxation by column generation (module docstring).

    ``stabilization`` (stage 1): ``"none"`` prices at the master's duals only,
    ``"wentges"`` also at the smoothed duals, ``"steps"`` also along dual steps between
    master solves, ``"auto"`` both (:mod:`pipeline.planning.dual_search`); the default
    "none" because neither lowered the bound at full size in 300 s (docs/benchmarks.md).
    ``master_solver`` (stage 1; stage 2 runs simplex): :meth:`PathMaster.use_solver`.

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
    master = PathMaster(cut, net, verbose=verbose)
    master.use_solver(master_solver)
    initial = _initial_paths(cut, net, master)
    master.add_paths(initial)
    build_s = time.perf_counter() - t0
    history: list[dict[str, Any]] = []
    r, bound, converged = _column_generation(
        master, stage=1, deadline=t0 + stage1_share * budget, gap_tol=gap_tol, rc_tol=1e-9,
        history=history, best_bound=float("inf"), stabilizer=Stabilizer(stabilization),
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
        master.use_solver("simplex")  # a vertex of the optimal face for the rounding
        _stage2_objective(master, t_star, tie_break, worst_share)
        r2, _, stage2_conv = _column_generation(
            master, stage=2, deadline=t0 + budget, gap_tol=gap_tol, rc_tol=1e-7, history=history, best_bound=bound,
        )
        if r2 is not None and r2.x is not None:
            x, stage2_value = r2.x, float(r2.objective)
    lam = master.path_flows(x)
    keep = lam > 1e-9
    paths = [(float(w), a) for w, a, k in zip(lam, master.path_arcs, keep, strict=True) if k]
    gap = 1.0 - t_star / bound if np.isfinite(bound) and bound > 1e-15 else (0.0 if bound <= 1e-15 else float("nan"))
    return Relaxation(
        instance=cut, network=net, steps_full=instance.steps, paths=paths, x_star=master.arc_flow(lam),
        lp_value=t_star, bound=bound, gap=float(max(gap, 0.0)) if np.isfinite(gap) else gap,
        converged=converged, tie_break=tie_break, stage2_value=stage2_value, stage2_converged=stage2_conv,
        seconds={"build": build_s, "stage1": stage1_s, "stage2": time.perf_counter() - t0 - build_s - stage1_s},
        size={"steps_cut": K_cut, "arcs": net.n_arcs, "states": net.n_states, "share_vars": int(len(master.model.s_a)),
              "capacity_rows": int(len(master.model.kz_k)), "servable_pairs": int(master.model.servable_pairs),
              "path_columns": len(master.path_arcs), "rounds": len(history)},
        history=history,
    )


__all__ = ["ROW_SHARES", "PathMaster", "Relaxation", "cut_horizon", "solve_relaxation", "useful_capacity"]
