"""The best α for a fixed w: a certified bound from a small coverage LP (issue 19).

The certified bound of the relaxation is the Lagrangian dual function of
:func:`~pipeline.planning.lagrangian.lagrangian_bound` /
:func:`~pipeline.planning.dual_search.evaluate`,

    U(α, w) = Σ_r n_r·P_r(α) + Σ_{k,z} (m_w(k,z) − α(k,z))⁺,

valid for ANY α ≥ 0, w ≥ 0 (P_r: the best single-UAV path value from start site r with
weight α on cover arcs; m_w: :func:`~pipeline.planning.lagrangian.capacity_value`).  The
path master evaluates it at its own duals (α_M, w_M), which at the paper's size are far
from the best α for w_M: the master costs 12-100 s a solve.  For a FIXED w the best α is
an LP's dual [1]:

    U*(w) = min_{α ≥ 0} U(α, w)
          = max Σ_{k,z} m_w(k,z)·u(k,z)
            s.t.  u(k,z) − Σ_{p ∋ (k,z)} λ_p ≤ 0     (dual α(k,z) ≥ 0; eq. 6 summed over d)
                  Σ_{p from site r} λ_p = n_r         (dual π_r; eqs. 1-5: p a flight path)
                  0 ≤ u ≤ 1 (eq. 7),  λ ≥ 0,

(the dual of this LP is min Σ_r n_r·π_r + Σ (m_w − α)⁺ with π_r ≥ Σ_{(k,z) ∈ p} α(k,z)
for every path p from r, i.e. π_r = P_r(α)): a max-weight coverage LP over fractional
fleets with no share block, no μ / running-sum rows and no max-min.  Its rows are the
coverable (k,z) and one per start site; it is solved by column generation over flight
paths (:class:`CoverageMaster`, simplex warm-started from the last basis), priced by the
same longest path as the path master (weight α on cover arcs).  Every round's U(α, w) is
evaluated exactly (:func:`~pipeline.planning.dual_search.evaluate`, all paths, all (a,z)
pairs): the bound reported is the smallest of those, never the restricted master's value.

Then min_w U*(w) is the LP optimum of the whole relaxation (strong duality).  U* is convex
in w (a max over the coverage polytope of Σ u·m_w with m_w convex in w and u ≥ 0); at w a
subgradient is Σ_{k,z} u*(k,z)·∂m_w(k,z)/∂w (Danskin, through the maximising area of
m_w).  :func:`improve_weights` takes projected subgradient steps in w (Polyak's step
towards a target [2], the simplex projection of
:func:`~pipeline.planning.lagrangian._project_simplex_masked`), each warm-started with the
columns and basis of the last.

References
----------
[1] Desaulniers, Desrosiers, Solomon (eds.), "Column Generation", Springer (2005), ch. 1
    (Dantzig-Wolfe and the Lagrangian bound).
[2] Polyak, "Minimization of unsmooth functionals", USSR Comput. Math. Math. Phys. 9
    (1969).
[3] Wentges, "Weighted Dantzig-Wolfe decomposition for linear mixed-integer
    programming", Int. Trans. Oper. Res. 4 (1997).
[4] Arora, Hazan, Kale, "The multiplicative weights update method: a meta-algorithm
    and applications", Theory of Computing 8 (2012).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import highspy
import numpy as np

from pipeline.errors import InstanceError
from pipeline.planning import highs
from pipeline.planning.instance import COVER, Instance, window_counts
from pipeline.planning.lagrangian import _project_simplex_masked, capacity_value, greedy_fleet, normalise_weights
from pipeline.planning.network import FlightNetwork, fleet_value, plan_arcs

ROW_COVER = "cover_eq6"
ROW_SITES = "convexity_eq1_5"


class LayeredPricer:
    """The coverage master's pricing: P_r(α), the best single-UAV path value from each
    start site r with weight α(k,z) on cover arcs, and one best path per site, by the
    backward pass of :func:`~pipeline.planning.network.longest_path` vectorised per layer
    (over the (zone, battery) states of a step at once).

    The same values and the same paths as ``longest_path`` + ``dual_search.trace_paths``
    (the same float operations; ties to the lowest arc index), without their per-arc
    scatter (``np.maximum.at``) and per-step Python trace: arcs are sorted by step and by
    from-state, so each state's max over its out-arcs is one ``np.maximum.reduceat`` and
    its best arc (the first maximiser) one ``np.minimum.reduceat``; a path is then K
    look-ups of the best arc, all sites at once.  Measured on the default city (259 k
    states, 2.77 M arcs, K = 150, load 6-7): 0.12-0.18 s a pricing against 0.29-0.39 s
    for ``evaluate`` (docs/benchmarks.md, "The in-run bound (session 6, branch
    ``bound2``)")."""

    def __init__(self, net: FlightNetwork, sites: np.ndarray) -> None:
        self.net = net
        cover = net.arc_kind == COVER
        self.cover_arcs = np.flatnonzero(cover)
        self.cover_cell = net.arc_k[cover] * net.n_zones + net.arc_z[cover]  # (k,z) flat of each cover arc
        af = net.arc_from
        seg_start = np.flatnonzero(np.r_[True, af[1:] != af[:-1]]) if len(af) else np.zeros(0, np.int64)
        seg_of_arc = np.cumsum(np.r_[False, af[1:] != af[:-1]]) if len(af) else np.zeros(0, np.int64)
        bounds = np.searchsorted(net.arc_k, np.arange(net.steps + 1))  # layer k's arcs: bounds[k]:bounds[k+1]
        layer_seg = np.searchsorted(seg_start, bounds)  # its from-states' segments
        # per layer (last first): arcs lo:hi, segment starts (relative), from-states, each arc's segment
        self.layers = []
        for k in range(net.steps - 1, -1, -1):
            lo, hi = int(bounds[k]), int(bounds[k + 1])
            if hi > lo:
                s0, s1 = int(layer_seg[k]), int(layer_seg[k + 1])
                self.layers.append((lo, hi, seg_start[s0:s1] - lo, af[seg_start[s0:s1]], seg_of_arc[lo:hi] - s0,
                                    net.arc_to[lo:hi], np.arange(lo, hi)))
        self.start = net.state_id[0, np.asarray(sites, dtype=np.int64), net.battery_steps]
        self.terminal = net.state_k == net.steps

    def arc_weight(self, alpha_kz: np.ndarray) -> np.ndarray:
        """α(k,z) on every cover arc at (k,z), 0 on the others, float (arcs,)."""
        weight = np.zeros(self.net.n_arcs)
        weight[self.cover_arcs] = np.asarray(alpha_kz, dtype=float).ravel()[self.cover_cell]
        return weight

    def solve(self, alpha_kz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(V value to go per state, −inf where no path; the arcs (sites, K) of a best
        path from every start site)."""
        net = self.net
        weight = self.arc_weight(alpha_kz)
        V = np.full(net.n_states, -np.inf)
        V[self.terminal] = 0.0
        best = np.zeros(net.n_states, dtype=np.int64)
        for lo, hi, rel, states, seg, to, idx in self.layers:
            val = weight[lo:hi] + V.take(to)
            top = np.maximum.reduceat(val, rel)
            V[states] = top
            best[states] = np.minimum.reduceat(np.where(val == top.take(seg), idx, hi), rel)
        arcs = np.empty((len(self.start), net.steps), dtype=np.int64)
        s = self.start.copy()
        for k in range(net.steps):
            arcs[:, k] = best[s]
            s = net.arc_to[arcs[:, k]]
        return V, arcs


@dataclass
class Priced:
    """U(α, w) at one α (w fixed: m_w given), P_r(α) per site and one best path per site."""

    alpha: np.ndarray
    bound: float
    paths: list[tuple[int, np.ndarray]]
    path_value: np.ndarray


class CoverageMaster:
    """The restricted coverage LP (module docstring) in one ``highspy.Highs`` object.

    Columns: u(k,z) ∈ [0, 1] for every coverable (k,z) (cost m_w(k,z), set by
    :meth:`set_weights`), then one λ_p ≥ 0 per path.  Rows: ``cover_eq6`` u − Σ cov·λ ≤ 0
    per coverable (k,z), ``convexity_eq1_5`` Σ_{p from r} λ_p = n_r per start site
    (identical UAVs pooled per site).  Changing w changes only the costs, so every
    re-solve (new paths or new w) starts from the last basis."""

    def __init__(self, instance: Instance, net: FlightNetwork, *, threads: int | None = None) -> None:
        if net.free_start:
            raise InstanceError("the coverage master needs fixed start sites (free_start=False)",
                                field="free_start")
        self.instance, self.net = instance, net
        self.sites, self.site_uavs = np.unique(net.start_zone, return_counts=True)
        cov = net.coverable()
        self.kz_k, self.kz_z = np.nonzero(cov)
        n_kz, n_r = len(self.kz_k), len(self.sites)
        self.kz_id = np.full(cov.shape, -1, dtype=np.int64)
        self.kz_id[self.kz_k, self.kz_z] = np.arange(n_kz)
        self.n_kz = n_kz
        self.h = highs.new_highs(False)
        highs._set_options(self.h, verbose=False, presolve=False, solver="simplex", threads=threads)
        self.h.setOptionValue("run_crossover", "on")
        inf = highs._INF
        n = self.site_uavs.astype(np.float64)
        self.h.addRows(n_kz + n_r, np.r_[np.full(n_kz, -inf), n], np.r_[np.zeros(n_kz), n], 0,
                       np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0))
        self.h.changeObjectiveSense(highspy.ObjSense.kMaximize)
        self.h.addCols(n_kz, np.zeros(n_kz), np.zeros(n_kz), np.ones(n_kz), n_kz,
                       np.arange(n_kz, dtype=np.int32), np.arange(n_kz, dtype=np.int32), np.ones(n_kz))
        self.path_arcs: list[np.ndarray] = []
        self.path_site: list[int] = []
        self._seen: set[bytes] = set()

    @property
    def n_columns(self) -> int:
        return len(self.path_arcs)

    def set_weights(self, m_kz: np.ndarray) -> None:
        """Costs of the u columns: m_w(k,z) (:func:`~pipeline.planning.lagrangian.capacity_value`)."""
        self.h.changeColsCost(self.n_kz, np.arange(self.n_kz, dtype=np.int32),
                              np.asarray(m_kz[self.kz_k, self.kz_z], dtype=np.float64))

    def add_paths(self, paths: list[tuple[int, np.ndarray]]) -> int:
        """Add path columns (site index, arcs (K,)); duplicates skipped; returns how many."""
        net = self.net
        cover = net.arc_kind == COVER
        starts, index, values = [], [], []
        nnz = 0
        for site, arcs in paths:
            key = arcs.tobytes()
            if key in self._seen:
                continue
            self._seen.add(key)
            ca = arcs[cover[arcs]]
            ids = np.unique(self.kz_id[net.arc_k[ca], net.arc_z[ca]])
            ids = ids[ids >= 0]
            starts.append(nnz)
            index.append(np.r_[ids, self.n_kz + int(site)].astype(np.int32))
            values.append(np.r_[-np.ones(len(ids)), 1.0])
            nnz += len(ids) + 1
            self.path_arcs.append(arcs)
            self.path_site.append(int(site))
        n = len(starts)
        if n:
            self.h.addCols(n, np.zeros(n), np.zeros(n), np.full(n, highs._INF), nnz, np.asarray(starts, np.int32),
                           np.concatenate(index), np.concatenate(values))
        return n

    def solve(self, time_limit_s: float | None) -> highs.HighsResult:
        highs.set_time_limit(self.h, time_limit_s)
        return highs.run(self.h, is_mip=False, size=(self.h.getNumRow(), self.h.getNumCol(), 0))

    def duals(self, r: highs.HighsResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(α (K, Z) ≥ 0, π per site, u (K, Z)) of a solved master."""
        assert r.row_dual is not None and r.x is not None
        shape = (self.net.steps, self.net.n_zones)
        alpha = np.zeros(shape)
        alpha[self.kz_k, self.kz_z] = np.maximum(r.row_dual[: self.n_kz], 0.0)
        u = np.zeros(shape)
        u[self.kz_k, self.kz_z] = np.clip(r.x[: self.n_kz], 0.0, 1.0)
        return alpha, r.row_dual[self.n_kz:].copy(), u

    @cached_property
    def pricer(self) -> LayeredPricer:
        return LayeredPricer(self.net, self.sites)

    def price(self, alpha_kz: np.ndarray, m_kz: np.ndarray) -> Priced:
        """U(α, w) = Σ_r n_r·P_r(α) + Σ_{k,z} (m_w(k,z) − α(k,z))⁺ exactly (any α ≥ 0; the
        fleet term summed per UAV as :func:`~pipeline.planning.network.fleet_value`), and
        one best path per site (:class:`LayeredPricer`): what
        :func:`~pipeline.planning.dual_search.evaluate` gives, without its subgradient.
        Non-finite α (a solver failure) gives inf and no paths."""
        alpha = np.maximum(np.asarray(alpha_kz, dtype=float), 0.0)
        if not np.isfinite(alpha).all():
            return Priced(alpha, float("inf"), [], np.full(len(self.sites), np.nan))
        V, arcs = self.pricer.solve(alpha)
        bound = fleet_value(self.net, V) + float(np.sum(np.maximum(m_kz - alpha, 0.0)))
        return Priced(alpha, float(bound), [(i, arcs[i]) for i in range(len(self.sites))],
                      V[self.pricer.start])

    def site_paths(self, plan_arcs_dk: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """(site index, arcs) of each UAV's row of ``plan_arcs_dk`` (D, K)."""
        site_index = {int(z): i for i, z in enumerate(self.sites)}
        return [(site_index[int(self.net.start_zone[d])], plan_arcs_dk[d]) for d in range(len(plan_arcs_dk))]


@dataclass
class CoverageDual:
    """One :func:`alpha_for_weights` run.

    ``bound``: the smallest U(α, w) evaluated exactly (valid for the whole problem);
    ``alpha`` its α; ``w`` the (normalised) weights; ``lp_value`` the last restricted
    master's value (≤ U*(w); = U*(w) when ``converged``); ``u`` its u(k,z) (the
    subgradient's weights); ``rounds`` master solves; ``history`` one row per round."""

    bound: float
    alpha: np.ndarray
    w: np.ndarray
    lp_value: float
    u: np.ndarray
    converged: bool
    rounds: int
    seconds: float
    columns: int
    history: list[dict[str, Any]] = field(default_factory=list)


def _initial_columns(cm: CoverageMaster, m: np.ndarray, w: np.ndarray, alpha0: np.ndarray | None,
                     paths: list[tuple[int, np.ndarray]] | None) -> float:
    """First columns: ``paths`` if given, the best paths at α0 (default m_w) and the greedy
    fleet priced by m_w (each UAV on uncovered (k,z): a feasible, spread-out fleet).
    Returns U at α0 (a bound)."""
    if paths:
        cm.add_paths(paths)
    a0 = m if alpha0 is None else np.maximum(alpha0, 0.0)
    ev = cm.price(a0, m)
    cm.add_paths(ev.paths)
    if not paths:
        plan = greedy_fleet(cm.instance, cm.net, m)
        cm.add_paths(cm.site_paths(plan_arcs(cm.net, plan)))
    return ev.bound


def alpha_for_weights(
    instance: Instance,
    net: FlightNetwork,
    w: np.ndarray,
    *,
    paths: list[tuple[int, np.ndarray]] | None = None,
    alpha0: np.ndarray | None = None,
    master: CoverageMaster | None = None,
    time_limit_s: float | None = 60.0,
    max_rounds: int = 10_000,
    rc_tol: float = 1e-9,
    smoothing: float = 0.0,
) -> CoverageDual:
    """U*(w) = min_α U(α, w) by column generation on the coverage LP (module docstring).

    ``paths`` [(site index, arcs)] seed the master (e.g. the path master's columns);
    ``master`` reuses an earlier :class:`CoverageMaster` (its columns and basis: only the
    costs change with w).  Stops when no path has a positive reduced cost (relative
    ``rc_tol``), after ``max_rounds`` master solves or ``time_limit_s``.  The bound is the
    smallest U(α, w) evaluated (:func:`~pipeline.planning.dual_search.evaluate`), at α0
    / m_w first and then at every round's master duals α and (``smoothing`` = β > 0) at
    Wentges' β·α_best + (1 − β)·α [3], whose paths become columns too (a stabilisation:
    the master's α jump from round to round)."""
    t0 = time.perf_counter()
    budget = float("inf") if time_limit_s is None else float(time_limit_s)
    inst = instance
    w_n = normalise_weights(inst, w)
    m, _ = capacity_value(inst, w_n, net.coverable())
    cm = master if master is not None else CoverageMaster(inst, net)
    cm.set_weights(m)
    hist: list[dict[str, Any]] = []
    best, best_alpha = float("inf"), (m if alpha0 is None else np.maximum(alpha0, 0.0))
    if cm.n_columns == 0 or paths or alpha0 is not None:
        best = _initial_columns(cm, m, w_n, alpha0, paths)
    lp_value, u, converged, rounds = float("nan"), np.zeros_like(m), False, 0
    while rounds < max_rounds:
        left = budget - (time.perf_counter() - t0)
        if left <= 0:
            break
        r = cm.solve(left)
        if not r.optimal or r.row_dual is None or r.x is None:
            hist.append({"round": rounds, "status": r.status, "seconds": time.perf_counter() - t0})
            break
        rounds += 1
        alpha, pi, u = cm.duals(r)
        lp_value = float(r.objective)
        t1 = time.perf_counter()
        ev = cm.price(alpha, m)
        rc = ev.path_value - pi
        # converged: no path prices out at the master's duals (or only paths it has already)
        converged = float(rc.max(initial=0.0)) <= rc_tol * max(abs(lp_value), 1e-12) or cm.add_paths(ev.paths) == 0
        U_sep = float("nan")
        if smoothing > 0 and np.isfinite(best) and not converged:
            # Wentges: price at β·α_best + (1 − β)·α_M too (a bound as well; its paths are columns)
            ev_s = cm.price(smoothing * best_alpha + (1 - smoothing) * alpha, m)
            U_sep = ev_s.bound
            if ev_s.bound < best:
                best, best_alpha = ev_s.bound, ev_s.alpha
            cm.add_paths(ev_s.paths)
        if ev.bound < best:
            best, best_alpha = ev.bound, alpha
        hist.append({"round": rounds, "lp_value": lp_value, "U": ev.bound, "U_smoothed": U_sep, "bound": best,
                     "max_reduced_cost": float(rc.max(initial=0.0)), "columns": cm.n_columns,
                     "master_seconds": r.solve_seconds, "pricing_seconds": time.perf_counter() - t1,
                     "seconds": time.perf_counter() - t0})
        if converged:
            break
    return CoverageDual(bound=float(best), alpha=best_alpha, w=w_n, lp_value=lp_value, u=u, converged=converged,
                        rounds=rounds, seconds=time.perf_counter() - t0, columns=cm.n_columns, history=hist)


def weighted_weight_gradient(instance: Instance, u_kz: np.ndarray, arg_kz: np.ndarray) -> np.ndarray:
    """∂/∂w(a,k) of Σ_{k,z} u(k,z)·m_w(k,z) through the maximising area a*(k,z) of m_w,
    float (A, K): the subgradient of U*(w) at w when u is the coverage LP's optimum
    (:func:`~pipeline.planning.lagrangian._weight_gradient` with weights u)."""
    A, K = instance.n_areas, instance.steps
    H = instance.window_steps
    N = instance.N
    k_i, z_i = np.nonzero(u_kz > 0)
    a_i = arg_kz[k_i, z_i]
    val = np.divide(instance.T_mbps[a_i, z_i], N[a_i, k_i], out=np.zeros(len(a_i)), where=N[a_i, k_i] > 0)
    gq = np.zeros((A, K))
    np.add.at(gq, (a_i, k_i), val * u_kz[k_i, z_i])
    # m_w(k,z) = T(a*,z)·Wsum(a*,k)/N(a*,k), Wsum(a,h) = Σ_{k ∈ [h, h+H−1]} w(a,k)/n(a,k)
    gq[N <= 0] = 0.0
    c = np.cumsum(gq, axis=1)
    sh = np.zeros_like(c)
    sh[:, H:] = c[:, :-H]
    n_win = window_counts(N, H)
    return np.divide(c - sh, n_win, out=np.zeros_like(c), where=n_win > 0)


#: ``improve_weights(method=...)``: exponentiated-gradient (mirror) steps or projected
#: subgradient steps with Polyak's length
WEIGHT_STEPS = ("mirror", "projected")


def _mirror_step(w: np.ndarray, g: np.ndarray, srv: np.ndarray, eta: float, mix: float) -> np.ndarray:
    """Exponentiated-gradient step on the simplex of the servable pairs [4]:
    w ← w·exp(−η·g/max|g|), normalised; first mixed with ``mix`` of the uniform weights
    (a pair at w = 0 would stay there).  g(a,k) is the μ̄ pair (a,k) gets when every
    covered (k,z) hands its spectrum to its maximising area (U*(w) = Σ w·g by Euler's
    rule: m_w is homogeneous in w), so weight moves to the pairs served worst."""
    x = w[srv]
    x = (1.0 - mix) * x / max(x.sum(), 1e-300) + mix / len(x)
    gz = g[srv]
    top = float(np.abs(gz).max(initial=0.0))
    if top > 0:
        x = x * np.exp(-eta * (gz - gz.min()) / top)
    out = np.zeros_like(w, dtype=float)
    out[srv] = x / x.sum()
    return out


@dataclass
class WeightSearch:
    """:func:`improve_weights`: the smallest bound over all w tried, its (α, w), the
    first w's U*(w) estimate, and one row per w step."""

    bound: float
    alpha: np.ndarray
    w: np.ndarray
    first: CoverageDual
    steps: int
    seconds: float
    history: list[dict[str, Any]] = field(default_factory=list)


def improve_weights(
    instance: Instance,
    net: FlightNetwork,
    w0: np.ndarray,
    *,
    target: float,
    paths: list[tuple[int, np.ndarray]] | None = None,
    time_limit_s: float = 120.0,
    inner_time_s: float | None = None,
    steps: int = 20,
    step_scale: float = 1.0,
    method: str = "mirror",
    mix: float = 0.01,
) -> WeightSearch:
    """min over w of U*(w) by steps in w from ``w0`` (module docstring).

    ``method="mirror"`` (default): exponentiated-gradient steps (:func:`_mirror_step`,
    η = ``step_scale``, ×1.5 after a w that lowered the bound); ``"projected"``:
    Euclidean projected subgradient steps (measured on the default city: 4 steps in
    240 s moved U*(w) by 1e-4 from 0.4502: Polyak's step is tiny per pair).

    Each w is solved by :func:`alpha_for_weights` on one shared :class:`CoverageMaster`
    (``inner_time_s`` each, default the time left); the projected step is Polyak's,
    ``step_scale``·(U − target)/‖g‖², with ``target`` a value ≤ the LP optimum (e.g. a
    plan's objective or a restricted master's value); either step halves after a w that
    did not lower the bound (the next step then starts from the best w again; stop below
    1e-4·``step_scale``).  Every U
    evaluated is a valid bound; the smallest is returned."""
    if method not in WEIGHT_STEPS:
        raise InstanceError(f"method={method!r}; expected one of {WEIGHT_STEPS}", field="method")
    t0 = time.perf_counter()
    srv = instance.servable()
    cm = CoverageMaster(instance, net)

    def left() -> float:
        return time_limit_s - (time.perf_counter() - t0)

    def inner() -> float:
        return left() if inner_time_s is None else min(inner_time_s, left())

    first = alpha_for_weights(instance, net, w0, paths=paths, master=cm, time_limit_s=inner())
    best, cur = first, first
    hist: list[dict[str, Any]] = [{"step": 0, "U_star": first.lp_value, "bound": first.bound,
                                   "rounds": first.rounds, "converged": first.converged,
                                   "seconds": time.perf_counter() - t0}]
    scale, n = step_scale, 0
    while n < steps and left() > 0 and srv.any() and scale >= 1e-4 * step_scale:
        _, arg = capacity_value(instance, cur.w, net.coverable())
        g = np.where(srv, weighted_weight_gradient(instance, cur.u, arg), 0.0)
        if method == "mirror":
            w_new = _mirror_step(cur.w, g, srv, scale, mix if n == 0 else 0.0)
        else:
            g[srv] -= g[srv].mean()  # tangent to the simplex
            norm2 = float(np.sum(g * g))
            if norm2 <= 0:
                break
            est = cur.lp_value if cur.converged else cur.bound
            step = scale * max(est - target, 1e-9 * max(abs(est), 1e-12)) / norm2
            w_new = _project_simplex_masked(cur.w - step * g, srv)
        n += 1
        # warm: U(α_cur, w_new) is evaluated first (a bound at once; its paths are columns)
        res = alpha_for_weights(instance, net, w_new, master=cm, alpha0=cur.alpha, time_limit_s=inner())
        improved = res.bound < best.bound
        hist.append({"step": n, "U_star": res.lp_value, "bound": min(best.bound, res.bound),
                     "U_round": res.bound, "rounds": res.rounds, "converged": res.converged,
                     "scale": scale, "seconds": time.perf_counter() - t0})
        if improved:
            best, cur = res, res
            scale *= 1.5 if method == "mirror" else 1.0
        else:
            scale *= 0.5
            cur = best
    return WeightSearch(bound=float(best.bound), alpha=best.alpha, w=best.w, first=first, steps=n,
                        seconds=time.perf_counter() - t0, history=hist)


def recent_weights(instance: Instance, w_rounds: list[np.ndarray], rounds: int = 2) -> np.ndarray:
    """The w at which to evaluate U*(w): the average of the last ``rounds`` master duals
    w_M (each normalised on the servable pairs first, :func:`normalise_weights`), float
    (A, K) in the simplex.

    U* is convex in w (module docstring), so U*(average) ≤ the average of their U*: never
    worse than the mean of the rounds' own bounds.  Measured on the default city
    (``benchmarks/bench_wmix.py``, 5 path-master rounds in 170 s): U*(w_M) fell from
    0.450 (round 2) to 0.394 (round 4) and ≤ 0.399 (round 5); the average of rounds 4-5
    gave 0.386, the average of all five 0.449 (early rounds' w are far off), w built
    from the pairs tight at the last x (μ̄ ≤ 1.01·t) 218.  On San Francisco (10 rounds,
    the master near its optimum) the last w_M alone was 0.05 % better (19.525 against
    19.535): every U*(w) is a valid bound, so evaluate this and the last w_M, keep the
    smaller."""
    if not w_rounds:
        raise InstanceError("recent_weights needs at least one master round's w", field="w_rounds")
    if rounds < 1:
        raise InstanceError(f"rounds={rounds}; expected ≥ 1", field="rounds")
    tail = [normalise_weights(instance, w) for w in w_rounds[-rounds:]]
    return normalise_weights(instance, np.sum(tail, axis=0))


def effective_support(w: np.ndarray) -> float:
    """exp(entropy) of w normalised to Σ w = 1 (the number of pairs it is spread over:
    1 on a vertex dual that puts all weight on one pair, n when uniform over n)."""
    x = np.maximum(np.asarray(w, dtype=float), 0.0).ravel()
    tot = x.sum()
    if tot <= 0:
        return 0.0
    p = x[x > 0] / tot
    return float(np.exp(-np.sum(p * np.log(p))))


#: :func:`candidate_weights`: a round's w_M counts as spread when its effective support
#: is at least this share of the most spread round's
SPREAD_SHARE = 0.1


def candidate_weights(instance: Instance, w_rounds: list[np.ndarray]) -> list[tuple[str, np.ndarray]]:
    """The w at which to evaluate U*(w), best guess first: ``"last2"``
    (:func:`recent_weights` of the last two rounds), then ``"spread"``: the average of
    the rounds whose w_M is spread (:func:`effective_support` ≥ :data:`SPREAD_SHARE` of
    the most spread round's), when it differs.

    Why: with the share pool the stage-1 master's w_M is often a vertex dual on 1-3 pairs
    (the bottleneck pair of the restricted LP, moving from round to round); U* there is
    far above the LP optimum.  Measured on one 600 s default-city run (load 5-6, 6
    rounds, effective supports 18, 3, 3, 3, 154, 1): U*(last2) ≥ 2.26, U* at the average
    of the two spread rounds ≤ 0.74; on the 170 s bench master (5 rounds, supports
    21-88, all spread) last2 0.386, the average of all 0.449 (docs/benchmarks.md).
    Every U*(w) is a valid bound: evaluate both, keep the smaller."""
    if not w_rounds:
        raise InstanceError("candidate_weights needs at least one master round's w", field="w_rounds")
    out = [("last2", recent_weights(instance, w_rounds, 2))]
    ws = [normalise_weights(instance, w) for w in w_rounds]
    eff = np.array([effective_support(w) for w in ws])
    spread = [w for w, e in zip(ws, eff, strict=True) if e >= SPREAD_SHARE * eff.max()]
    w_s = normalise_weights(instance, np.sum(spread, axis=0))
    if not np.allclose(w_s, out[0][1], rtol=0.0, atol=1e-12):
        out.append(("spread", w_s))
    return out


__all__ = ["WEIGHT_STEPS", "CoverageDual", "CoverageMaster", "LayeredPricer", "Priced", "WeightSearch",
           "alpha_for_weights", "candidate_weights", "effective_support", "improve_weights", "recent_weights",
           "weighted_weight_gradient"]
