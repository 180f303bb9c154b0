"""A certified upper bound for every leximin level the planner reports (issue 19).

**What a level-ℓ bound bounds.**  The planner's allocation reaches leximin levels
t_1 < t_2 < ... (:mod:`pipeline.planning.leximin`, on its flights); F_ℓ is the set of
servable pairs fixed at levels j < ℓ, each at its level's value t_j(a,k).  The
conditional problem of level ℓ is

    P_ℓ:  max t  over ALL flight plans (eqs. 1-5) and shares (eqs. 6-8)
          s.t.   μ̄(a,k) ≥ t_j(a,k)   for (a,k) ∈ F_ℓ     (their values in the planner's allocation)
                 μ̄(a,k) ≥ t          for every other servable (a,k)           (eqs. 9-10)

The planner's plan and allocation are feasible for P_ℓ, so t_ℓ ≤ OPT(P_ℓ); a U_ℓ ≥
OPT(P_ℓ) certifies gap_ℓ = 1 − t_ℓ/U_ℓ (P_1 is eq. (10)'s problem: U_1 is the planner's
``upper_bound``).  U_ℓ does NOT bound the ℓ-th entry of the leximin optimum over plans
(another plan may trade an earlier level for a later one); it says how far t_ℓ is from
the best any plan can do at level ℓ once the earlier levels are kept.

**The bound.**  Dualise, as in :func:`~pipeline.planning.lagrangian.lagrangian_bound`,
u ≤ c(k,z) with α(k,z) ≥ 0, the free pairs' rows μ̄ ≥ t with w ≥ 0, Σ w = 1 (so t drops
out), and the fixed pairs' rows μ̄ ≥ t_j with w' ≥ 0 (unnormalised):

    U_ℓ(α, w, w') = Ũ(α, w + w') − Σ_{(a,k) ∈ F_ℓ} w'(a,k)·t_j(a,k),
    Ũ(α, v)       = D·P(α) + Σ_{k,z} (m_v(k,z) − α(k,z))⁺          (:func:`unnormalised_bound`)

with P(α) the best single-UAV path value (weight α on cover arcs; the fleet term of
:func:`~pipeline.network.fleet_value`) and m_v(k,z) = max_a T(a,z)·Wsum_v(a,k)/N(a,k)
(:func:`~pipeline.planning.lagrangian.capacity_value`) for the UNNORMALISED v.
Weak duality: for any feasible point of P_ℓ, t ≤ t + Σ_free w(μ̄ − t) + Σ_F w'(μ̄ − t_j)
= Σ v·μ̄ − Σ_F w'·t_j ≤ Ũ(α, v) − Σ_F w'·t_j, for ANY α, w, w' ≥ 0.  Scaling:
``lagrangian_bound`` normalises its weights; m_v and P are homogeneous of degree one,
so Ũ(α, v) = S·U(α/S, v/S) with S = Σ v (:func:`unnormalised_bound` is tested against
it); with w' = 0, U_ℓ is U(α, w).  Raising w' on a pair with t_j = 0 only raises Ũ
(m_v is non-decreasing in v), so w' is 0 there.

**Multipliers.**  Weak duality holds for any multipliers; their quality is what varies.

* The conditional master (:class:`LevelMaster`, :func:`master_level_bound`; the
  default in ``optimized``): the planner's path master after its search, objective max t
  again, every share open, the planner's flights added as columns, and for each pair of
  F_ℓ the max-min row without t and with μ̄ ≥ t_j: the LP relaxation of P_ℓ over the
  master's columns.  Its duals (α, w on the free rows, w' on the fixed) and a few
  pricing rounds (:data:`MASTER_ROUNDS`; F grows level by level in the same HiGHS
  object, so each level starts from the last basis); then the best α for that v by the
  coverage LP.  At P_ℓ's LP duals U_ℓ equals the LP optimum of P_ℓ (tested).
* The allocation LP's duals (:func:`level_multipliers`, the fallback without a
  master): the max-min rows' duals of the LP that found t_ℓ (flights fixed;
  ``LeximinRun.level_duals``), signed so that the free rows' duals are ≥ 0 and scaled
  to sum to 1, a fixed row's dual of the other sign set to 0 (its pin is an equality);
  α by :func:`~pipeline.planning.coverage_dual.alpha_for_weights` on v/S, scaled by S.
  Valid but loose: with the flights fixed these duals concentrate on the pairs that
  compete for those flights' spectrum, and over free flights Σ v·μ̄ can be made far
  larger (measured: 10-1000 × t_ℓ on San Francisco's levels 2-12).

Every U_ℓ is evaluated exactly by :func:`level_bound` (all paths, all (a,z) pairs),
never read off a restricted master.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.errors import SolverError
from pipeline.planning import highs
from pipeline.planning.coverage_dual import CoverageMaster, alpha_for_weights
from pipeline.planning.flow_model import ROW_MAXMIN
from pipeline.planning.instance import COVER, Instance, Plan
from pipeline.planning.lagrangian import capacity_value
from pipeline.planning.network import FlightNetwork, fleet_value, longest_path, plan_arcs
from pipeline.planning.relaxation import ROW_CONVEXITY, PathMaster, price

#: a level is not started with less than this many seconds left (one coverage-master
#: solve and two path pricings at the default city's size); half of it is kept back for
#: the evaluations that follow a solve's time limit
LEVEL_MIN_S = 1.0


def unnormalised_bound(instance: Instance, net: FlightNetwork, alpha_kz: np.ndarray, v_ak: np.ndarray) -> float:
    """Ũ(α, v) = D·P(α) + Σ_{k,z} (m_v(k,z) − α(k,z))⁺ for UNNORMALISED v ≥ 0 (module
    docstring): the Lagrangian dual function of max Σ v·μ̄ over all plans and shares.

    v is zeroed off the servable pairs, α and v clipped at 0; non-finite α gives inf."""
    alpha = np.maximum(np.asarray(alpha_kz, dtype=float), 0.0)
    if not np.isfinite(alpha).all():
        return float("inf")
    v = np.where(instance.servable(), np.maximum(np.asarray(v_ak, dtype=float), 0.0), 0.0)
    m, _ = capacity_value(instance, v, net.coverable())  # linear in v: no normalisation
    weight = np.where(net.arc_kind == COVER, alpha[net.arc_k, net.arc_z], 0.0)
    _, V = longest_path(net, weight)
    return float(fleet_value(net, V) + np.sum(np.maximum(m - alpha, 0.0)))


def level_bound(instance: Instance, net: FlightNetwork, alpha_kz: np.ndarray, w_ak: np.ndarray,
                w_fixed_ak: np.ndarray, fixed: np.ndarray, t_fixed_ak: np.ndarray) -> float:
    """U_ℓ(α, w, w') ≥ OPT(P_ℓ) for ANY α ≥ 0, w ≥ 0, w' ≥ 0 (module docstring).

    ``fixed`` (bool (A, K)): the pairs of F_ℓ, held at ``t_fixed_ak``; ``w_ak`` is taken
    on the other servable pairs and normalised there to Σ w = 1 (inf when it is all 0);
    ``w_fixed_ak`` (w') on F_ℓ, as given (0 where t_j = 0)."""
    srv = instance.servable()
    fixed = np.asarray(fixed, dtype=bool) & srv
    w = np.where(srv & ~fixed, np.maximum(np.asarray(w_ak, dtype=float), 0.0), 0.0)
    tot = float(w.sum())
    if not np.isfinite(tot) or tot <= 0:
        return float("inf")
    t = np.where(fixed, np.asarray(t_fixed_ak, dtype=float), 0.0)
    wf = np.where(fixed & (t > 0), np.maximum(np.asarray(w_fixed_ak, dtype=float), 0.0), 0.0)
    U = unnormalised_bound(instance, net, alpha_kz, w / tot + wf) - float(np.sum(wf * t))
    return U if np.isfinite(U) else float("inf")


@dataclass
class LevelMultipliers:
    """Level ℓ's multipliers from its allocation LP: ``fixed`` (bool (A, K)) F_ℓ,
    ``t_fixed`` their values, ``w`` (Σ = 1 on the free pairs), ``w_fixed`` (w' on F_ℓ)."""

    level: int
    fixed: np.ndarray
    t_fixed: np.ndarray
    w: np.ndarray
    w_fixed: np.ndarray


def level_conditions(instance: Instance, info: dict[str, Any], level: int) -> tuple[np.ndarray, np.ndarray]:
    """F_ℓ (bool (A, K)): the pairs fixed at levels < ``level`` in an allocation's
    ``info`` (``fixed_level``, ``fixed_value``, ``pair_a``, ``pair_k``), and their values
    t_j (float (A, K), 0 elsewhere).  ``instance`` may be the horizon cut of the
    allocation's (every servable pair is in it)."""
    flv = np.asarray(info["fixed_level"])
    val = np.asarray(info["fixed_value"], dtype=float)
    pa, pk = np.asarray(info["pair_a"]), np.asarray(info["pair_k"])
    sel = (flv >= 1) & (flv < level) & (pk < instance.steps)
    shape = (instance.n_areas, instance.steps)
    fixed = np.zeros(shape, dtype=bool)
    fixed[pa[sel], pk[sel]] = True
    t = np.zeros(shape)
    t[pa[sel], pk[sel]] = np.nan_to_num(val[sel], nan=0.0)
    return fixed, t


def level_multipliers(instance: Instance, info: dict[str, Any], level: int) -> LevelMultipliers | None:
    """Level ``level``'s (1-based) multipliers from the duals of its allocation LP
    (flights fixed) in an allocation's ``info`` (:func:`~pipeline.planning.objectives.allocate`,
    leximin: ``level_duals`` and :func:`level_conditions`' keys); None when that level has
    no LP duals (a level of structural zeros, a fallback) or no free pair with a dual."""
    duals = info.get("level_duals")
    if duals is None or level < 1 or level > len(duals) or duals[level - 1] is None:
        return None
    d = np.asarray(duals[level - 1], dtype=float)
    flv = np.asarray(info["fixed_level"])
    pa, pk = np.asarray(info["pair_a"]), np.asarray(info["pair_k"])
    was_fixed = (flv >= 1) & (flv < level)
    free = ~was_fixed
    s = 1.0 if d[free].sum() >= 0 else -1.0  # HiGHS' sign of the free rows' duals
    d = s * d
    tot = float(np.maximum(d[free], 0.0).sum())
    if not np.isfinite(tot) or tot <= 0:
        return None
    fixed, t = level_conditions(instance, info, level)
    shape = (instance.n_areas, instance.steps)
    ok = pk < instance.steps
    w, wf = np.zeros(shape), np.zeros(shape)
    w[pa[ok & free], pk[ok & free]] = np.maximum(d[ok & free], 0.0) / tot
    wf[pa[ok & was_fixed], pk[ok & was_fixed]] = np.maximum(d[ok & was_fixed], 0.0) / tot
    return LevelMultipliers(level=level, fixed=fixed, t_fixed=t, w=w, w_fixed=wf)


@dataclass
class LevelCertificate:
    """One level's certified bound: ``bound`` U_ℓ (inf: none), its α, the coverage LP's
    ``rounds`` and ``converged``, ``seconds``."""

    bound: float
    alpha: np.ndarray | None
    rounds: int
    converged: bool
    seconds: float


def certify_level(instance: Instance, net: FlightNetwork, mult: LevelMultipliers, *, master: CoverageMaster,
                  time_limit_s: float, paths: list[tuple[int, np.ndarray]] | None = None) -> LevelCertificate:
    """U_ℓ at the allocation's multipliers and the best α found for v = w + w' within
    ``time_limit_s`` (:func:`~pipeline.planning.coverage_dual.alpha_for_weights` on v/S,
    α scaled by S; the smallest U_ℓ over its rounds' α is not tracked: its best α is)."""
    t0 = time.perf_counter()
    v = mult.w + np.where(mult.t_fixed > 0, mult.w_fixed, 0.0)
    S = float(v.sum())
    cd = alpha_for_weights(instance, net, v, paths=paths, master=master, time_limit_s=max(time_limit_s, 0.01))
    alpha = S * np.asarray(cd.alpha, dtype=float)
    U = level_bound(instance, net, alpha, mult.w, mult.w_fixed, mult.fixed, mult.t_fixed)
    return LevelCertificate(bound=U, alpha=alpha, rounds=cd.rounds, converged=cd.converged,
                            seconds=time.perf_counter() - t0)


def certify_levels(instance: Instance, net: FlightNetwork | None, alloc: Any, *, level1_bound: float,
                   time_limit_s: float, paths: list[tuple[int, np.ndarray]] | None = None,
                   master: Any = None, plan: Plan | None = None) -> list[dict[str, Any]]:
    """The reported levels with ``bound`` and ``gap``: level 1 the planner's
    ``level1_bound`` (eq. (10)'s U), levels ≥ 2 :func:`certify_level` in level order while
    ``time_limit_s`` lasts (each gets the time left over the levels left; a level is not
    started with less than :data:`LEVEL_MIN_S`); a level without a finite bound gets
    ``bound`` None and a ``bound_reason``.  ``alloc``: the final
    :class:`~pipeline.planning.allocation.AllocationResult` (its ``levels`` and ``info``);
    ``paths`` seed the coverage master (e.g. the plan's own flights); ``net`` None (or
    ``time_limit_s`` 0): level 1's bound only.  With the planner's path ``master`` (and
    its ``plan``), the multipliers are the conditional master's
    (:func:`master_level_bound`; the allocation's duals when it gives none)."""
    t0 = time.perf_counter()
    levels = [dict(lv) for lv in (getattr(alloc, "levels", None) or [])]
    obj = float(alloc.objective)
    if not levels or int(levels[0].get("level", 0)) != 1:
        levels.insert(0, {"level": 1, "value": obj})
    info = getattr(alloc, "info", None) or {}
    box: list[Any] = [None, None]  # one coverage master and one conditional master for every level
    if master is not None and plan is not None and net is not None and len(levels) > 1 and time_limit_s >= LEVEL_MIN_S:
        box[1] = LevelMaster(master, plan_paths(master, net, plan))
    for i, lv in enumerate(levels):
        if i == 0:
            ub = float(level1_bound)
            lv.update(value=obj, bound=max(ub, obj) if np.isfinite(ub) else None)
            if not np.isfinite(ub):
                lv["bound_reason"] = "no certified bound on eq. (10)"
        else:
            _certify_one(instance, net, info, lv, t0, time_limit_s, len(levels) - i, paths, box)
            if box[0] is not None:
                paths = None  # the master keeps its columns
        b = lv.get("bound")
        lv["gap"] = _gap(float(lv["value"]), b)
    return levels


def _certify_one(instance: Instance, net: FlightNetwork | None, info: dict[str, Any], lv: dict[str, Any], t0: float,
                 time_limit_s: float, left_levels: int, paths: list[tuple[int, np.ndarray]] | None,
                 master_box: list[Any]) -> None:
    """Level ``lv``'s bound in place (``bound``, ``bound_reason``, ``bound_seconds``,
    ``bound_multipliers``): the conditional master's multipliers when there is one, else
    (or when it gives no finite bound) the allocation LP's duals."""
    left = time_limit_s - (time.perf_counter() - t0)
    lv["bound"] = None
    if left < LEVEL_MIN_S:
        lv["bound_reason"] = "time limit: no time left for this level's bound"
        return
    if net is None or info.get("fixed_level") is None:
        lv["bound_reason"] = "no flight network or no leximin levels to condition on"
        return
    t_start = time.perf_counter()
    cm = master_box[0] if master_box[0] is not None else CoverageMaster(instance, net)
    master_box[0] = cm
    limit = (left - LEVEL_MIN_S / 2) / max(left_levels, 1)  # room for the last evaluation past a solve's limit
    level = int(lv["level"])
    cert = None
    if master_box[1] is not None:
        fixed, t_fixed = level_conditions(instance, info, level)
        # in level order: a level gets the time of one more master solve than it has measured
        lm_limit = min(left - LEVEL_MIN_S / 2, max(limit, 1.5 * master_box[1].solve_s or left))
        cert = master_level_bound(master_box[1], instance, net, fixed, t_fixed, time_limit_s=lm_limit, coverage=cm,
                                  value=float(lv["value"]))
        lv["bound_multipliers"] = f"conditional master ({cert.rounds} rounds)"
    mult = level_multipliers(instance, info, level)
    if (cert is None or not np.isfinite(cert.bound)) and mult is not None:
        rest = max(limit - (time.perf_counter() - t_start), 0.01)
        cert = certify_level(instance, net, mult, master=cm, time_limit_s=rest, paths=paths)
        lv["bound_multipliers"] = "allocation LP duals" + (
            f" (conditional master: {master_box[1].status}, {master_box[1].plan_columns} plan columns)"
            if master_box[1] is not None else "")
    if cert is None:
        lv["bound_reason"] = "no multipliers for this level (no conditional master, no allocation LP duals)"
        return
    lv["bound_seconds"] = cert.seconds
    if np.isfinite(cert.bound):
        lv["bound"] = max(float(cert.bound), float(lv["value"]))
    else:
        lv["bound_reason"] = "the level's Lagrangian bound is not finite"


def _gap(value: float, bound: float | None) -> float | None:
    """1 − value/bound (0 when the bound is ≤ 0), None without a bound."""
    if bound is None or not np.isfinite(bound):
        return None
    return 0.0 if bound <= 1e-12 else float(max(0.0, 1.0 - value / bound))


# ---------------------------------------------------------------------------------------
# multipliers from P_ℓ's LP relaxation: the path master with the fixed pairs' rows
# ---------------------------------------------------------------------------------------
#: a fixed pair's row in the conditional master is μ̄ ≥ t_j·(1 − FIXED_RTOL): the
#: planner's own flights stay feasible whatever the allocation's tolerances (the bound
#: is evaluated at the exact t_j: the multipliers need not be optimal)
FIXED_RTOL = 1e-6
#: the conditional master's pricing rounds per level at most, and the level's gap at
#: which no more rounds are made (the time goes to the next levels)
MASTER_ROUNDS = 3
LEVEL_GAP_STOP = 0.01
#: the share of a level's time kept for the best α of the master's v (the coverage LP)
COVERAGE_SHARE = 0.2


class LevelMaster:
    """The LP relaxation of P_ℓ over path columns: the planner's
    :class:`~pipeline.planning.relaxation.PathMaster` after the search (its columns, every
    share open), objective max t again, and for each pair of F_ℓ the row ``maxmin_eq9_10``
    without t and with μ̄ ≥ t_j (:meth:`fix`).  Its duals (α, w on the free rows, w' on
    the fixed) are multipliers for :func:`level_bound`; the master's own value is never
    reported.  The planner's flights are added as columns, so the LP is feasible."""

    def __init__(self, master: PathMaster, plan_paths: list[tuple[int, np.ndarray]]) -> None:
        self.master = master
        h, model = master.h, master.model
        if master.pool is not None:  # every share open (the integer phase may have done it)
            master.add_shares(np.arange(master.pool.n_shares))
        master.add_paths(plan_paths)
        n = h.getNumCol()
        cost = np.zeros(n)
        cost[model.t_col] = 1.0
        h.changeColsCost(n, np.arange(n, dtype=np.int32), cost)
        h.changeColBounds(model.t_col, 0.0, highs._INF)
        cols = np.asarray(master.path_cols, dtype=np.int32)  # λ free again (a dive's fixings are undone)
        h.changeColsBounds(len(cols), cols, np.zeros(len(cols)), np.full(len(cols), highs._INF))
        master.use_solver("auto")
        r0, _ = master.rows[ROW_MAXMIN]
        srv_a, srv_k = np.nonzero(master.instance.servable())
        self.row = np.full(master.instance.N.shape, -1, dtype=np.int64)
        self.row[srv_a, srv_k] = r0 + np.arange(len(srv_a))
        self.fixed = np.zeros(master.instance.N.shape, dtype=bool)
        self.solve_s = 0.0  # the longest solve so far (what a next level needs at least)
        self.status = "not solved"
        self.plan_columns = len(plan_paths)

    def fix(self, fixed: np.ndarray, t_fixed: np.ndarray) -> None:
        """The pairs of ``fixed`` not fixed yet: their rows become μ̄ ≥ t_j·(1 − FIXED_RTOL)."""
        h, t_col = self.master.h, self.master.model.t_col
        new = fixed & ~self.fixed & (self.row >= 0)
        for a, k in zip(*np.nonzero(new)):
            r = int(self.row[a, k])
            h.changeCoeff(r, t_col, 0.0)
            h.changeRowBounds(r, max(float(t_fixed[a, k]) * (1 - FIXED_RTOL), 0.0), highs._INF)
        self.fixed |= new

    def round(self, time_limit_s: float) -> tuple[Any, int] | None:
        """Solve, then add the paths that price out: (duals, paths added) or None."""
        t0 = time.perf_counter()
        r = self.master.solve(time_limit_s)
        self.solve_s = max(self.solve_s, time.perf_counter() - t0)
        self.status = f"{r.status} in {time.perf_counter() - t0:.1f} s"
        if r.row_dual is None or r.x is None or not r.optimal:
            return None
        d = self.master.block_duals(r.row_dual, ROW_CONVEXITY)
        pr = price(self.master, d)
        new = [p for p, rc in zip(pr.paths, pr.reduced_cost) if rc > 1e-9 * max(abs(r.objective), 1e-12)]
        return d, self.master.add_paths(new)


def master_level_bound(lm: LevelMaster, instance: Instance, net: FlightNetwork, fixed: np.ndarray,
                       t_fixed: np.ndarray, *, time_limit_s: float, coverage: CoverageMaster | None = None,
                       value: float = 0.0) -> LevelCertificate:
    """U_ℓ at the conditional master's duals (:class:`LevelMaster`, up to
    :data:`MASTER_ROUNDS` rounds within ``time_limit_s``, fewer once 1 − ``value``/U_ℓ ≤
    :data:`LEVEL_GAP_STOP`; the smallest U_ℓ of the rounds), then at the best α for the
    best round's v = w + w' (``coverage``, the time left)."""
    t0 = time.perf_counter()
    lm.fix(fixed, t_fixed)
    best, best_alpha, best_d, rounds = float("inf"), None, None, 0
    # the coverage LP's α is kept its share of the time: the restricted master's own α
    # price columns it lacks (SF, level 2: U 67.8 at its α against t 19.2)
    master_s = time_limit_s * (1 - COVERAGE_SHARE) if coverage is not None else time_limit_s
    while rounds < MASTER_ROUNDS and time.perf_counter() - t0 < master_s:
        out = lm.round(master_s - (time.perf_counter() - t0))
        if out is None:
            break
        d, added = out
        rounds += 1
        U = level_bound(instance, net, d.alpha, np.where(fixed, 0.0, d.w), np.where(fixed, d.w, 0.0), fixed, t_fixed)
        if U < best:
            best, best_alpha, best_d = U, d.alpha, d
        if added == 0 or best * (1 - LEVEL_GAP_STOP) <= value:
            break
    left = time_limit_s - (time.perf_counter() - t0)
    if coverage is not None and best_d is not None and left > 0:
        w, wf = np.where(fixed, 0.0, best_d.w), np.where(fixed & (t_fixed > 0), best_d.w, 0.0)
        tot = float(w.sum())
        if tot > 0:
            mult = LevelMultipliers(level=0, fixed=fixed, t_fixed=t_fixed, w=w / tot, w_fixed=wf / tot)
            cert = certify_level(instance, net, mult, master=coverage, time_limit_s=left)
            if cert.bound < best:
                best, best_alpha = cert.bound, cert.alpha
    return LevelCertificate(bound=best, alpha=best_alpha, rounds=rounds, converged=False,
                            seconds=time.perf_counter() - t0)


def plan_paths(master: Any, net: FlightNetwork, plan: Plan) -> list[tuple[int, np.ndarray]]:
    """(site index, arcs) of each UAV of ``plan`` cut to the network's steps (none when a
    step leaves the network)."""
    K = net.steps
    cut = Plan(action=plan.action[:, :K], zone=plan.zone[:, :K], to_zone=plan.to_zone[:, :K],
               battery_after=plan.battery_after[:, :K])
    try:
        arcs = plan_arcs(net, cut)
    except SolverError:
        return []
    site_index = {int(z): i for i, z in enumerate(master.sites)}
    return [(site_index[int(net.start_zone[d])], arcs[d]) for d in range(len(arcs))]
