"""Leximin spectrum allocation on fixed flights: progressive filling, a whole level per LP.

With the flights fixed (c(k,z) UAVs cover zone z at step k), the shares s(a,k,z) of the
allocation LP (:mod:`pipeline.planning.allocation_lp`: eqs. 6-9) span a polytope and
μ̄(a,k) (eq. 9) is linear in them.  The leximin allocation maximises the smallest μ̄
over the servable pairs (eq. 10), then the second smallest, and so on.  Over a convex
set it is computed by *progressive filling* [1, 2, 3]:

1. **level LP**: max t s.t. μ̄(p) ≥ t for every free pair p and μ̄(p) ≥ v(p) for every
   fixed pair (block ``maxmin_eq9_10``; t leaves a row once its pair is fixed);
2. **saturation**: a free pair is *blocked* at the level value t* when no allocation
   with every free pair ≥ t* (the fixed ones at their values) gives it more than t*.
   The blocked pairs are fixed at v(p) = t*; the others, by convexity, can all exceed
   t* at once, so the next level's value is strictly higher;
3. repeat until every pair is fixed or the time is up; the pairs still free keep the
   last level as a floor; last, the total throughput Σ T·s is maximised (tie-break).

**Which pairs are blocked, all at once.**  The blocked pairs are exactly the max-min
rows that are tight in *every* optimum of the level LP.  By the Goldman–Tucker theorem
a strictly complementary primal-dual pair of optima exists, in which exactly those rows
have a positive dual and every other row a positive slack; interior-point methods
converge to one (the analytic centre of the optimal face) [4].  So each level is one
interior-point solve (HiGHS IPX, no crossover) whose rows split cleanly (measured on
the default city: slack/t* ≤ 7e-6 with duals ≥ 8e-7 against slack/t* ≥ 4e-2 with
duals ≤ 2e-8):

* blocked: slack(p) ≤ :data:`TIGHT_RTOL`·t* **and** slack(p)/t* < dual(p)·n_free
  (the ratio separates the two classes by orders of magnitude);
* certified free: slack(p) > :data:`TIGHT_RTOL`·t* (the solution itself is a witness);
* anything else stays free (safe: a blocked pair left free is fixed at the next level,
  whose value is then the same).

If no pair is classified blocked (numerical trouble), the level is re-solved by the
dual simplex and the pairs with a positive dual are fixed: complementary slackness
holds between any primal and dual optima, so those rows are tight in every optimum
(the rule of [3]; the duals sum to 1, so some pair always qualifies).  A vertex
solution alone finds few of the blocked pairs of a degenerate level (measured: ten
simplex re-solves at one level value), hence the interior point.

Tolerances: a pair fixed at v keeps μ̄ ≥ v·(1 − :data:`FIX_RTOL`) − :data:`FIX_ATOL`.

**Warm-started levels** (:func:`leximin_shares_warm`, the allocation stage's default):
the LP is loaded into HiGHS once and changed in place; every solve is the dual simplex
from the last basis, and the pairs it fixes are those with a positive dual on a tight row
(the rule of [3], exact by complementary slackness); LPs at the same value make one
level.  No saturation test is needed, so a level is never left with its pairs unknown.

**What a level's value bounds.**  On the flights given, each level LP is solved to
optimality, so its value *is* the leximin level of these flights (``bound`` = ``value``):
no allocation of these flights has its (M+1)-th smallest μ̄ above it, M the pairs fixed
before.  Over *all* plans (flights not fixed) the values are achieved, not bounds: level
1 is a lower bound on eq. (10)'s optimum (a planner's ``upper_bound`` bounds it from
above), and the later levels bound nothing over plans, as the leximin order compares
plans entry by entry (another plan with a lower first level may have higher later ones).
The exact levels over plans are :mod:`pipeline.planning.leximin_milp`'s, with MILP dual
bounds.

References
----------
[1] D. Bertsekas, R. Gallager, *Data Networks*, 2nd ed., Prentice Hall 1992, §6.5.2
    (max-min fairness, progressive filling).
[2] B. Radunović, J.-Y. Le Boudec, "A unified framework for max-min and min-max
    fairness with applications", IEEE/ACM Trans. Networking 15(5), 2007.
[3] D. Nace, M. Pióro, "Max-min fairness and its applications to routing and
    load-balancing in communication networks: a tutorial", IEEE Communications
    Surveys & Tutorials 10(4), 2008.
[4] O. Güler, Y. Ye, "Convergence behavior of interior-point algorithms", Math.
    Programming 60, 1993 (limit points are strictly complementary).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import highspy
import numpy as np
import scipy.sparse as sp

from pipeline.planning import highs
from pipeline.planning.allocation_lp import AllocationLp, LpStart
from pipeline.planning.flow_model import ROW_MAXMIN

#: a row with slack ≤ TIGHT_RTOL·t* is tight; above it the pair is certified free
TIGHT_RTOL = 1e-4
#: a pair fixed at v keeps μ̄ ≥ v·(1 − FIX_RTOL) − FIX_ATOL (interior-point tolerance room)
FIX_RTOL = 1e-6
FIX_ATOL = 1e-12
#: the batch saturation test: a candidate whose μ̄ exceeds t* by more than this (relative)
#: in the test LP's optimum is not blocked
WITNESS_RTOL = 1e-6
#: the test LP holds the free pairs at t*·(1 − TEST_RTOL) (feasible within the level LP's
#: tolerance; far below WITNESS_RTOL, so a blocked pair cannot rise to a false witness)
TEST_RTOL = 1e-9
#: a positive dual above this marks a blocked pair in the simplex fallback (Σ duals = 1)
DUAL_TOL = 1e-9
#: warm levels: a vertex meets its tight rows to ~1e-12, so a row is tight below this
WARM_TIGHT_RTOL = 1e-7
#: warm levels: an LP whose t* is below the last level's value by at most this much
#: (relative) found that level again, not a lower one (after re-pins the LPs' t* fell by
#: up to 2.5e-9 on the waves instances of tests/test_leximin_repin.py)
WARM_SAME_BELOW_RTOL = 1e-7
#: the tie-break keeps the free pairs ≥ the last level·(1 − WARM_FIX_RTOL)
WARM_FIX_RTOL = 1e-9
#: HiGHS tolerances of the warm levels: at the defaults (1e-7) the dual simplex stopped
#: 1.7e-5 (relative) below level 1 on the default city's stay flights
WARM_TOLERANCES = {"dual_feasibility_tolerance": 1e-10, "primal_feasibility_tolerance": 1e-9}


@dataclass
class LeximinRun:
    """What :func:`leximin_shares` computed.

    ``x``: the final column values of the allocation LP (None only when not even the
    first level finished); ``levels``: one dict per level (``level``, ``value`` t*,
    ``bound`` (= value: each level LP is solved to optimality), ``pairs`` fixed at it,
    ``rule`` ``"interior"``/``"dual"``/``"no share in the window"``, ``seconds``);
    ``complete``: every servable pair fixed; ``floor``: the last level value (the pairs
    still free are kept at least there); ``fixed_value``: each pair's level value (NaN:
    still free); ``level1_duals``: the first level LP's duals of the max-min rows
    (eq. 10's, one per servable pair, Σ = 1); ``first_lp_seconds``: the first level LP's
    solve time (warm levels; what an allocation of these flights needs at least);
    ``level_duals``: per level, the row duals of the max-min rows (one per servable pair,
    HiGHS' sign, the LP's scaling) of the LP that found its value, the multipliers of
    :mod:`pipeline.planning.level_bounds`; ``fixed_level``: the level each pair was
    fixed at (0: still free); ``start``: the crossover from a known optimum (``source``,
    ``basis`` found, ``seconds``; warm levels given a ``start``), else None;
    ``repins``: how often the warm levels re-pinned every fixed pair at one point after
    an infeasible level LP (:meth:`_WarmModel.repin`)."""

    x: np.ndarray | None
    levels: list[dict] = field(default_factory=list)
    complete: bool = False
    lps: int = 0
    status: str = "not run"
    seconds: float = 0.0
    floor: float = 0.0
    fixed_value: np.ndarray | None = None
    level1_duals: np.ndarray | None = None
    first_lp_seconds: float = float("nan")
    level_duals: list[np.ndarray | None] = field(default_factory=list)
    fixed_level: np.ndarray | None = None
    start: dict | None = None
    repins: int = 0


class _Levels:
    """The allocation LP with the max-min rows of the fixed pairs released from t.

    Each solve is scaled to the current level: t in units of ``unit`` Mbit/s per
    vehicle (t = unit·t', the max-min rows divided by ``unit``), so that HiGHS'
    absolute tolerances (1e-7) are relative to the level (μ̄ is often ~1e-3 Mbit/s per
    vehicle)."""

    def __init__(self, model: AllocationLp) -> None:
        self.model = model
        r0, r1 = model.rows[ROW_MAXMIN]
        self.rows = np.arange(r0, r1, dtype=np.int64)
        A = sp.csc_matrix(model.A)
        self.A0 = A[:, : model.t_col]  # every column but t (t is the last one)
        self.row_lo = model.row_lo.copy()
        self.row_hi = model.row_hi.copy()
        self.fixed = np.zeros(model.n_pairs, dtype=bool)
        self.value = np.full(model.n_pairs, np.nan)
        self.lps = 0
        self.lp_seconds: list[float] = []
        self.expected_s = 0.0  # one LP's seconds before any is solved here (a start's LP: its solve time)
        n_rows, n_cols = A.shape
        self.scaled_rows = np.zeros(n_rows, dtype=bool)  # the max-min rows
        self.scaled_rows[r0:r1] = True
        self.scaled_cols = np.zeros(n_cols, dtype=bool)  # t
        self.scaled_cols[model.t_col] = True

    def lp_estimate(self) -> float:
        """What the next LP is taken to cost: the last one solved here, else ``expected_s``."""
        return self.lp_seconds[-1] if self.lp_seconds else self.expected_s

    def fix(self, pairs: np.ndarray, value: float) -> None:
        """Pair p is fixed at the level value (its row is pinned by :meth:`pin`)."""
        self.fixed[pairs] = True
        self.value[pairs] = value

    def pin(self, x: np.ndarray) -> np.ndarray:
        """Pin every fixed pair's μ̄ at its value in the exact point of ``x``; return it.

        A blocked pair's μ̄ is the same in every optimum of every later level, so its
        row becomes an equality (an inequality that can never be strict leaves the
        interior-point method no interior: measured, IPX stalled after ~1,400 fixed
        pairs).  ``x`` meets the rows only within the solver's tolerance; the exact
        point (shares clipped to their capacity, throughputs recomputed from them,
        eq. 8) meets every row exactly but the free max-min rows, which t can always
        meet, so each level stays feasible.  The pinned values differ from the level
        values by the solver's tolerance (~1e-8 relative)."""
        m = self.model
        xs = m.exact_point(m.feasible_shares(x))
        mub = m.pair_mubar(xs)
        rows = self.rows[self.fixed]
        self.row_lo[rows] = self.row_hi[rows] = np.maximum(mub[self.fixed], 0.0)
        free = ~self.fixed
        xs[m.t_col] = float(mub[free].min()) if free.any() else 0.0
        return xs

    def matrix(self) -> sp.csc_matrix:
        """A (unscaled) with t (coefficient −1) in the rows of the free pairs only."""
        free = self.rows[~self.fixed]
        tcol = sp.csc_matrix((-np.ones(len(free)), (free, np.zeros(len(free), np.int64))),
                             shape=(self.A0.shape[0], 1))
        return sp.hstack([self.A0, tcol], format="csc")

    def solve(self, cost: np.ndarray, col_lo: np.ndarray, col_hi: np.ndarray, *, solver: str,
              time_limit_s: float | None, unit: float) -> tuple[highs.HighsResult, np.ndarray | None]:
        """Solve in units of ``unit``; (result in scaled units, x and slack of the
        max-min rows in Mbit/s per vehicle, or None)."""
        self.lps += 1
        t0 = time.perf_counter()
        try:
            return self._solve(cost, col_lo, col_hi, solver=solver, time_limit_s=time_limit_s, unit=unit)
        finally:
            self.lp_seconds.append(time.perf_counter() - t0)

    def _solve(self, cost: np.ndarray, col_lo: np.ndarray, col_hi: np.ndarray, *, solver: str,
               time_limit_s: float | None, unit: float) -> tuple[highs.HighsResult, np.ndarray | None]:
        u = max(float(unit), 1e-300)
        dr = np.where(self.scaled_rows, 1.0 / u, 1.0)
        dc = np.where(self.scaled_cols, u, 1.0)
        A = self.matrix()
        As = sp.diags(dr) @ A @ sp.diags(dc)
        r = highs.solve(cost * dc, As.tocsc(), self.row_lo * dr, self.row_hi * dr, col_lo / dc, col_hi / dc,
                        solver=solver, run_crossover=False if solver == "ipm" else None,
                        time_limit_s=None if time_limit_s is None else max(time_limit_s, 0.01))
        if r.x is None:
            return r, None
        x = r.x * dc
        slack = (A @ x)[self.rows] - self.row_lo[self.rows]
        r.x = x
        return r, slack


def _blocked_interior(r: highs.HighsResult, slack: np.ndarray, lv: _Levels, free: np.ndarray,
                      t_star: float) -> np.ndarray:
    """The free pairs an interior (strictly complementary) optimum shows blocked."""
    dual = np.abs(r.row_dual[lv.rows[free]]) if r.row_dual is not None else np.zeros(len(free))
    sl = slack[free] / max(t_star, 1e-300)
    return free[(sl <= TIGHT_RTOL) & (sl < dual * len(free))]


def _blocked_dual(r: highs.HighsResult, lv: _Levels, free: np.ndarray) -> np.ndarray:
    """The free pairs with a positive dual (complementary slackness: tight in every optimum)."""
    if r.row_dual is None:
        return np.zeros(0, np.int64)
    return free[np.abs(r.row_dual[lv.rows[free]]) > DUAL_TOL]


def _verify_blocked(lv: _Levels, cand: np.ndarray, t_star: float, budget: Callable[[], float | None],
                    unit: float) -> tuple[np.ndarray, int]:
    """The candidates that are blocked at ``t_star``, exactly (a batch saturation test).

    One LP: max Σ_{p ∈ C} μ̄_p with every free pair ≥ t* and the fixed ones pinned.  A
    candidate whose μ̄ exceeds t* by more than :data:`WITNESS_RTOL`·t* in its optimum is
    not blocked (the solution is its witness) and leaves C; repeat until no candidate
    exceeds t*: then no allocation lifts any of them (the sum's optimum is |C|·t*), so
    they are all blocked [3].  Returns (blocked pairs, LPs solved); when the time is up
    before the test ends, no pair (fixing an unverified pair could be wrong; the level's
    value stays valid as a floor for every free pair)."""
    m = lv.model
    col_lo, col_hi = m.col_lo.copy(), m.col_hi.copy()
    t_test = t_star * (1.0 - TEST_RTOL)
    col_lo[m.t_col] = col_hi[m.t_col] = t_test
    lps = 0
    while len(cand):
        cost = np.zeros(m.A.shape[1])
        cost[: m.t_col] = np.asarray(lv.A0[lv.rows[cand]].sum(axis=0)).ravel()
        left = budget()
        if left is not None and lv.lp_estimate() > 0 and left < lv.lp_estimate():
            return np.zeros(0, np.int64), lps  # no time to finish the test: block nothing (safe)
        r, slack = lv.solve(cost, col_lo, col_hi, solver="ipm", time_limit_s=left, unit=unit)
        lps += 1
        if slack is None or r.status != "Optimal":
            return np.zeros(0, np.int64), lps  # test not finished: block nothing (safe)
        excess = slack[cand] - (t_star - t_test)  # slack is μ̄_p − t at t = t_test
        witnessed = excess > WITNESS_RTOL * max(t_star, 1e-300)
        if not witnessed.any():
            break
        cand = cand[~witnessed]
    return cand, lps


def _start_result(lv: _Levels, start: LpStart, unit: float) -> tuple[highs.HighsResult, np.ndarray]:
    """The first level LP's result read off ``start`` (an optimum of the same LP, no pair
    fixed), as :meth:`_Levels.solve` returns it: x in Mbit/s units, the row duals of the
    LP scaled by ``unit`` (a max-min row divided by ``unit`` has its dual multiplied by it),
    the slack of the max-min rows."""
    m = lv.model
    dual = np.array(start.row_dual, dtype=float)
    dual[lv.rows] *= max(float(unit), 1e-300)
    A = lv.matrix()
    slack = (A @ start.x)[lv.rows] - lv.row_lo[lv.rows]
    r = highs.HighsResult(status="Optimal", x=np.array(start.x, dtype=float), row_dual=dual,
                          col_dual=np.array(start.col_dual, dtype=float), objective=float(start.x[m.t_col]),
                          dual_bound=float(start.x[m.t_col]), gap=0.0, algorithm="start", solve_seconds=0.0,
                          n_rows=A.shape[0], n_cols=A.shape[1], nnz=int(A.nnz))
    return r, slack


def _level(lv: _Levels, budget: Callable[[], float | None], unit: float, start: LpStart | None = None
           ) -> tuple[highs.HighsResult | None, np.ndarray, str]:
    """Solve one level; (result, newly blocked pairs, rule).  ``start``: the level's LP is
    not solved, its optimum is ``start`` (the first level only); its interior (or dual)
    candidates go through the same saturation test."""
    m = lv.model
    free = np.flatnonzero(~lv.fixed)
    if start is not None:
        r0, slack0 = _start_result(lv, start, unit)
        t0_star = max(float(start.x[m.t_col]), 0.0)
        cand = _blocked_interior(r0, slack0, lv, free, t0_star)
        if len(cand):
            cand, _ = _verify_blocked(lv, cand, t0_star, budget, unit)
            return r0, cand, ("start+verified" if len(cand) else "value only: the saturation test did not finish")
    for solver in ("ipm", "simplex"):
        r, slack = lv.solve(m.c, m.col_lo, m.col_hi, solver=solver, time_limit_s=budget(), unit=unit)
        if slack is None or r.x is None or r.status != "Optimal":
            continue
        t_star = max(float(r.x[m.t_col]), 0.0)
        if solver == "ipm":
            cand = _blocked_interior(r, slack, lv, free, t_star)
        else:  # a positive dual on a row the solution meets (noise-level duals on slack rows are not)
            cand = _blocked_dual(r, lv, free)
            cand = cand[slack[cand] <= TIGHT_RTOL * max(t_star, 1e-300)]
        if len(cand):
            cand, _ = _verify_blocked(lv, cand, t_star, budget, unit)
            if not len(cand):
                return r, cand, "value only: the saturation test did not finish"
            return r, cand, ("interior" if solver == "ipm" else "dual") + "+verified"
    return None, np.zeros(0, np.int64), "none"


def _tie_break(lv: _Levels, floor: float, budget: Callable[[], float | None], unit: float
               ) -> highs.HighsResult | None:
    """Max Σ T·s with the fixed pairs kept and the free ones at least the last level."""
    m = lv.model
    cost = np.zeros(m.A.shape[1])
    lo, hi = m.cols["s"]
    cost[lo:hi] = m.s_T
    col_lo = m.col_lo.copy()
    col_hi = m.col_hi.copy()
    col_lo[m.t_col] = max(floor * (1.0 - FIX_RTOL) - FIX_ATOL, 0.0)
    if lv.fixed.all():
        col_hi[m.t_col] = col_lo[m.t_col]
    r, slack = lv.solve(cost, col_lo, col_hi, solver="ipm", time_limit_s=budget(), unit=unit)
    return r if slack is not None and r.status == "Optimal" else None


def first_unit(model: AllocationLp) -> float:
    """A scale for level 1: the smallest positive μ̄ of the equal split (a feasible
    allocation, so at most the level-1 value); 1 when there is none."""
    mub = model.pair_mubar(model.exact_point(model.equal_split_shares()))
    pos = mub[mub > 0]
    return float(pos.min()) if len(pos) else 1.0


def leximin_shares(
    model: AllocationLp,
    *,
    time_limit_s: float | None = None,
    max_levels: int | None = None,
    start: LpStart | None = None,
) -> LeximinRun:
    """Progressive filling on the fixed-flight allocation LP ``model`` (module docstring).

    Levels run while the next one is predicted to fit in ``time_limit_s`` (the last
    level's time, twice: the level and the tie-break).  ``start``: an optimum of
    ``model``'s eq. (10) LP (:class:`~pipeline.planning.allocation_lp.LpStart`, checked by
    ``fits``; an interior one is best, e.g. the scorer's IPM): the first level's LP is not
    solved, its pairs are read off the start and verified as every level's are.  Returns a
    :class:`LeximinRun`."""
    t0 = time.perf_counter()

    def total_left() -> float | None:
        return None if time_limit_s is None else time_limit_s - (time.perf_counter() - t0)

    def budget() -> float | None:  # the levels' budget: the tie-break's time kept back
        left = total_left()
        reserve = 1.5 * (lv.lp_seconds[0] if lv.lp_seconds else lv.expected_s)
        return None if left is None else left - reserve

    run = LeximinRun(x=None)
    lv = _Levels(model)
    zero = model.structural_zeros()
    if zero.any():  # μ̄ = 0 on these flights whatever the shares: a level of value 0
        lv.fix(np.flatnonzero(zero), 0.0)
        lv.pin(np.zeros(model.A.shape[1]))
        run.levels.append({"level": 1, "value": 0.0, "bound": 0.0, "pairs": int(zero.sum()),
                           "rule": "no share in the window", "seconds": 0.0})
        run.level_duals.append(None)
    fixed_level = np.where(zero, 1, 0)
    x_last, status, floor, last_s = None, "not run", 0.0, 0.0
    unit = first_unit(model)
    first: LpStart | None = None
    if start is not None:
        usable = start.fits(model) and not zero.any()  # with zeros level 1 is 0: nothing to read
        run.start = {"source": start.source, "basis": False, "seconds": 0.0, "used": usable}
        first = start if usable else None
        lv.expected_s = float(start.seconds) if usable else 0.0
    while not lv.fixed.all() and (max_levels is None or len(run.levels) < max_levels):
        left = budget()
        if left is not None and x_last is not None and left < 2.0 * last_s:
            status = "time limit: levels left"
            break
        t_level = time.perf_counter()
        r, newly, rule = _level(lv, budget, unit, first)
        first = None
        if r is None or r.x is None:
            status = "level LP not solved in time" if x_last is not None else "first level not solved"
            break
        x_last, status = r.x, r.status
        t_star = floor = max(float(r.x[model.t_col]), 0.0)
        if not len(newly):  # the level's value is exact, its pairs unknown: a floor, then stop
            x_last = lv.pin(r.x)
            run.levels.append({"level": len(run.levels) + 1, "value": t_star, "bound": t_star, "pairs": 0,
                               "rule": rule, "seconds": time.perf_counter() - t_level})
            run.level_duals.append(None if r.row_dual is None else r.row_dual[lv.rows].copy())
            status = "time limit in the saturation test"
            break
        if run.level1_duals is None and r.row_dual is not None:
            run.level1_duals = np.abs(r.row_dual[lv.rows])
        lv.fix(newly, t_star)
        x_last = lv.pin(r.x)
        unit = max(t_star, unit)
        last_s = time.perf_counter() - t_level
        run.levels.append({"level": len(run.levels) + 1, "value": t_star, "bound": t_star,
                           "pairs": int(len(newly)), "rule": rule, "seconds": last_s})
        run.level_duals.append(None if r.row_dual is None else r.row_dual[lv.rows].copy())
        fixed_level[newly] = len(run.levels)
    run.complete = bool(lv.fixed.all())
    left = total_left()
    if x_last is not None and left is not None and not lv.lp_seconds and left < lv.expected_s:
        # no LP solved here, and the start's took longer than the time left: not started
        status = f"{status}; no time for the tie-break (the start's LP took {lv.expected_s:.0f} s)"
    elif x_last is not None or run.complete:
        tb = _tie_break(lv, floor, total_left, unit)
        if tb is not None:
            x_last = tb.x
        elif x_last is not None:
            status = "tie-break not solved; last level's shares kept"
    run.x = x_last
    run.status, run.lps, run.floor = status, lv.lps, floor
    run.fixed_value = lv.value.copy()
    run.fixed_level = fixed_level
    run.seconds = time.perf_counter() - t0
    return run


# ---------------------------------------------------------------------------------------
# warm-started levels: one HiGHS model kept, the dual simplex from the last basis
# ---------------------------------------------------------------------------------------
class _WarmModel:
    """The allocation LP loaded once into HiGHS (max-min rows scaled by ``unit``), changed
    in place as pairs are fixed: a fixed pair's row loses its t coefficient and keeps
    μ̄_p ≥ v_p·(1 − :data:`FIX_RTOL`).  Every solve is the dual simplex from the last
    basis (the previous optimum stays dual feasible: only bounds and t's column change)."""

    def __init__(self, model: AllocationLp, unit: float) -> None:
        self.model, self.unit = model, unit
        r0, r1 = model.rows[ROW_MAXMIN]
        self.rows = np.arange(r0, r1, dtype=np.int64)
        n_rows, n_cols = model.A.shape
        dr = np.ones(n_rows)
        dr[r0:r1] = 1.0 / unit
        dc = np.ones(n_cols)
        dc[model.t_col] = unit
        self.dc = dc
        As = (sp.diags(dr) @ sp.csc_matrix(model.A) @ sp.diags(dc)).tocsc()
        self.row_lo, self.row_hi = model.row_lo * dr, model.row_hi * dr
        lp = highs.highs_lp(model.c * dc, As, self.row_lo, self.row_hi, model.col_lo / dc, model.col_hi / dc)
        self.h = highs.new_highs()
        self.h.setOptionValue("output_flag", False)
        self.h.setOptionValue("solver", "simplex")
        self.h.setOptionValue("simplex_strategy", 1)  # dual simplex
        for name, value in WARM_TOLERANCES.items():
            self.h.setOptionValue(name, value)
        self.h.passModel(lp)
        self.dr, self.As = dr, As
        self.fixed = np.zeros(model.n_pairs, dtype=bool)
        self.value = np.full(model.n_pairs, np.nan)
        self.lps = 0
        self.loosened = False

    def start(self, point: LpStart, time_limit_s: float | None) -> tuple[bool, float]:
        """A basis from ``point`` (an optimum of this LP, unscaled) by HiGHS' crossover, for
        the first solve to start from; (whether a basis was found, seconds).  The point is
        scaled as the loaded LP is (x/dc; row duals y/dr; reduced costs z·dc).  On failure
        the solver is cleared and the first solve is cold, as without a point."""
        t0 = time.perf_counter()
        sol = highspy.HighsSolution()
        xs = point.x / self.dc
        sol.col_value = list(xs)
        sol.row_value = list(self.As @ xs)
        sol.value_valid = True
        sol.row_dual = list(point.row_dual / self.dr)
        sol.col_dual = list(point.col_dual * self.dc)
        sol.dual_valid = True
        if time_limit_s is not None:
            self.h.setOptionValue("time_limit", float(self.h.getRunTime() + max(time_limit_s, 0.01)))
        status = self.h.crossover(sol)
        ok = status != highspy.HighsStatus.kError and bool(self.h.getBasis().valid)
        if not ok:
            self.h.clearSolver()
        return ok, time.perf_counter() - t0

    def fix(self, pairs: np.ndarray, value: float) -> None:
        """Pair p is fixed at ``value``: t leaves its row (its bounds are set by :meth:`pin`)."""
        for p in pairs.tolist():
            self.h.changeCoeff(int(self.rows[p]), self.model.t_col, 0.0)
        self.fixed[pairs] = True
        self.value[pairs] = value

    def pin(self, x: np.ndarray, pairs: np.ndarray) -> float:
        """The rows of ``pairs`` (just fixed) become μ̄_p = its value at the exact point of
        ``x`` (equalities leave the fixed pairs no room to give way together and lift a
        free one; the older pins are met by ``x`` to the solver's tolerance, and are left
        alone so that the basis stays nearly primal feasible); returns the smallest free
        μ̄ at the exact point (a feasible t)."""
        m = self.model
        mub = m.pair_mubar(m.exact_point(m.feasible_shares(x)))
        b = np.maximum(mub[pairs], 0.0) / self.unit
        if len(pairs):
            self.h.changeRowsBounds(len(pairs), self.rows[pairs].astype(np.int32), b, b)  # type: ignore[attr-defined]
        free = ~self.fixed
        return float(mub[free].min()) if free.any() else 0.0

    def repin(self, x: np.ndarray) -> None:
        """Every fixed pair's row becomes μ̄_p = its value at the exact point of ``x`` (the
        last level's optimum; :meth:`pin` on all of them): pins taken from different
        levels' points are met by each level's point to the solver's tolerance but, after
        some levels, not by any one point together (San Francisco's flights: "Infeasible"
        after ~640 of 1,497 pairs); one point's values are met together, by that point.
        Each pin moves by what ``x`` missed it by (the primal feasibility tolerance), not
        more: equalities still leave the fixed pairs no room to lift a free one."""
        self.pin(x, np.flatnonzero(self.fixed))

    def solve(self, time_limit_s: float | None) -> highs.HighsResult:
        """Run from the current basis; x in Mbit/s units (t unscaled)."""
        self.lps += 1
        # HiGHS' time limit counts the object's run time over every solve so far
        limit = highs._INF if time_limit_s is None else self.h.getRunTime() + max(time_limit_s, 0.01)
        self.h.setOptionValue("time_limit", float(limit))
        r = highs.run(self.h, is_mip=False)
        if r.status not in ("Optimal", "Time limit reached") and not self.loosened:
            # numerical trouble at WARM_TOLERANCES (measured: "Unknown" after a few levels):
            # HiGHS' defaults from here on, from the same basis
            self.loosened = True
            for name in WARM_TOLERANCES:
                self.h.setOptionValue(name, 1e-7)
            r = highs.run(self.h, is_mip=False)
        self.h.setOptionValue("presolve", "off")  # later solves start from this basis
        if r.x is not None:
            r.x = r.x * self.dc
        return r

    def slack(self, r: highs.HighsResult) -> np.ndarray:
        """μ̄_p − t* of every pair at the result (Mbit/s per vehicle)."""
        assert r.x is not None
        return self.model.pair_mubar(r.x) - float(r.x[self.model.t_col])


def _warm_blocked(wm: _WarmModel, r: highs.HighsResult, t_star: float) -> np.ndarray:
    """The free pairs a dual-simplex optimum proves blocked: a positive dual on a tight
    row (complementary slackness: the row is tight in every optimum [3]); when noise hides
    them all, the pair of the largest dual (Σ duals = 1 over the free rows)."""
    free = np.flatnonzero(~wm.fixed)
    assert r.row_dual is not None
    dual = np.abs(r.row_dual[wm.rows[free]])
    tight = wm.slack(r)[free] <= WARM_TIGHT_RTOL * max(t_star, 1e-300)
    blocked = free[(dual > DUAL_TOL) & tight]
    if not len(blocked):
        blocked = free[[int(np.argmax(np.where(tight, dual, -1.0)))]]
    return blocked


def _warm_tie_break(wm: _WarmModel, floor: float, time_limit_s: float | None) -> highs.HighsResult | None:
    """Max Σ T·s with the fixed pairs pinned and every free one ≥ ``floor`` (t fixed
    there; ``floor`` is met by the last exact point), warm."""
    m = wm.model
    lo, hi = m.cols["s"]
    h = wm.h
    h.changeColCost(m.t_col, 0.0)
    for j in range(lo, hi):
        h.changeColCost(j, float(m.s_T[j - lo]))
    t_lo = max(floor * (1.0 - WARM_FIX_RTOL), 0.0) / wm.unit if not wm.fixed.all() else 0.0
    h.changeColBounds(m.t_col, t_lo, t_lo)
    r = wm.solve(time_limit_s)
    return r if r.x is not None and r.status == "Optimal" else None


def _same_level(levels: list[dict], t_star: float) -> float | None:
    """The last warm level's value when an LP's ``t_star`` is that level again (equal to
    1e-9, or below it by at most :data:`WARM_SAME_BELOW_RTOL`: t* never falls in exact
    arithmetic), else None (a new level)."""
    if not levels or levels[-1]["rule"] != "dual-warm":
        return None
    v = float(levels[-1]["value"])
    return v if -WARM_SAME_BELOW_RTOL * v <= t_star - v <= 1e-9 * max(t_star, 1e-300) else None


#: the level LP statuses after which the warm levels re-pin (then solve cold) and go on
_REPIN_STATUSES = ("Infeasible", "Unknown")


def _solve_level(wm: _WarmModel, x_last: np.ndarray | None, run: LeximinRun,
                 limit: Callable[[], float | None]) -> highs.HighsResult:
    """One level LP from the last basis.  When it fails as drifted pins make it fail
    (:data:`_REPIN_STATUSES`; measured: "Infeasible" or "Unknown" after some levels on
    San Francisco's and the waves instances' flights), every fixed pair is re-pinned at
    the last level's point (:meth:`_WarmModel.repin`) and the LP solved again, and, when
    that fails too, solved cold (the basis itself may be the trouble)."""
    r = wm.solve(limit())
    if r.status not in _REPIN_STATUSES or x_last is None:
        return r
    wm.repin(x_last)
    run.repins += 1
    r = wm.solve(limit())
    if r.status in _REPIN_STATUSES:
        wm.h.clearSolver()
        r = wm.solve(limit())
    return r


def _warm_tie_break_or_cold(wm: _WarmModel, x_last: np.ndarray, floor: float, left: Callable[[], float | None],
                            reserve: float) -> highs.HighsResult | None:
    """The warm tie-break; when it fails and more than ``reserve`` (the longest level
    LP's seconds, at least 1 s) is left, a cold interior-point one from ``x_last``'s pins."""
    tb = _warm_tie_break(wm, floor, left())
    lt = left()
    if tb is None and (lt is None or lt > max(1.0, reserve)):
        cold = _Levels(wm.model)
        cold.fix(np.flatnonzero(wm.fixed), 0.0)
        cold.value[:] = wm.value
        cold.pin(x_last)
        tb = _tie_break(cold, floor, left, max(floor, first_unit(wm.model)))
    return tb


def _stop_status(lp_status: str, *, first: bool) -> str:
    """Why the warm levels stopped at an LP HiGHS did not solve: the first level's, or a
    later one cut by the time limit, or failing even after its re-pin and cold solve
    (:func:`_solve_level`; before the re-pin, San Francisco's flights stopped at
    "Infeasible" after ~640 of 1,497 pairs pinned)."""
    if first:
        return f"first level LP: {lp_status}"
    return "time limit: levels left" if lp_status == "Time limit reached" else f"level LP: {lp_status}"


def leximin_shares_warm(
    model: AllocationLp, *, time_limit_s: float | None = None, max_levels: int | None = None,
    tie_break: bool = True, start: LpStart | None = None,
) -> LeximinRun:
    """Progressive filling by warm-started dual simplex: each LP fixes the pairs its duals
    prove blocked (:func:`_warm_blocked`), the next LP starts from its basis; LPs at the
    same value make one level.  Same result as :func:`leximin_shares` (to the tolerances);
    the level values are exact on these flights (each LP is solved to optimality: value =
    bound).  ``tie_break=False``: no total-throughput LP at the end (the levels alone, e.g.
    to compare flights).  ``start``: an optimum of ``model``'s eq. (10) LP
    (:class:`~pipeline.planning.allocation_lp.LpStart`, checked by ``fits``): the first
    LP starts from its crossover basis instead of cold (``run.start`` says how it went).
    Returns a :class:`LeximinRun` (``rule`` ``"dual-warm"``)."""
    t0 = time.perf_counter()

    def left() -> float | None:
        return None if time_limit_s is None else time_limit_s - (time.perf_counter() - t0)

    def level_limit() -> float | None:
        # the first (cold) LP gets all the time there is (a truncated one returns no
        # shares: the caller falls back); later ones keep the tie-break's time back
        budget = left()
        return budget if budget is None or x_last is None else budget - reserve

    run = LeximinRun(x=None)
    wm = _WarmModel(model, first_unit(model))
    usable = False
    if start is not None:
        usable = start.fits(model)
        ok, secs = wm.start(start, left()) if usable else (False, 0.0)
        run.start = {"source": start.source, "basis": ok, "seconds": secs, "used": usable}
    zero = model.structural_zeros()
    if zero.any():
        wm.fix(np.flatnonzero(zero), 0.0)
        run.levels.append({"level": 1, "value": 0.0, "bound": 0.0, "pairs": int(zero.sum()),
                           "rule": "no share in the window", "seconds": 0.0})
        run.level_duals.append(None)
    fixed_level = np.where(zero, 1, 0)
    x_last, floor, status = None, 0.0, "not run"
    # the tie-break's time, kept back: the longest level LP so far, and at least the
    # start's own LP (from a start the first LP is the crossover's, ~0 s: the levels ran
    # to the limit and the default city's tie-break was never solved)
    reserve = float(start.seconds) if start is not None and usable else 0.0
    t_level = time.perf_counter()
    while not wm.fixed.all():
        budget = left()
        if budget is not None and x_last is not None and budget - reserve < 0.05 * reserve:
            status = "time limit: levels left"
            break
        r = _solve_level(wm, x_last, run, level_limit)
        if r.x is None or r.status != "Optimal" or r.row_dual is None:
            status = _stop_status(r.status, first=x_last is None)
            break
        if x_last is None:
            run.first_lp_seconds = r.solve_seconds
        reserve = max(reserve, r.solve_seconds)
        x_last, status = r.x, r.status
        t_star = max(float(r.x[model.t_col]), 0.0)
        if run.level1_duals is None:
            run.level1_duals = np.abs(r.row_dual[wm.rows]) * np.where(wm.fixed, 0.0, 1.0)
        blocked = _warm_blocked(wm, r, t_star)
        same = _same_level(run.levels, t_star)
        if same is None and max_levels is not None and len(run.levels) >= max_levels:
            status = "max levels"
            break
        t_star = t_star if same is None else same
        wm.fix(blocked, t_star)
        free_min = wm.pin(r.x, blocked)
        if same is not None:
            lv = run.levels[-1]
            lv["pairs"] += int(len(blocked))
            lv["lps"] += 1
            lv["seconds"] = time.perf_counter() - t_level
        else:
            t_level = time.perf_counter()
            run.levels.append({"level": len(run.levels) + 1, "value": t_star, "bound": t_star,
                               "pairs": int(len(blocked)), "rule": "dual-warm", "lps": 1, "seconds": 0.0})
            run.level_duals.append(r.row_dual[wm.rows].copy())
        fixed_level[blocked] = len(run.levels)
        floor = min(t_star, free_min)
    run.complete = bool(wm.fixed.all())
    if x_last is not None and tie_break:
        tb = _warm_tie_break_or_cold(wm, x_last, floor, left, reserve)
        if tb is not None and tb.x is not None:
            x_last = tb.x
        else:
            status = f"{status}; tie-break not solved, last level's shares kept"
    run.x = x_last
    run.status, run.lps, run.floor = status, wm.lps, floor
    run.fixed_value = wm.value.copy()
    run.fixed_level = fixed_level
    run.seconds = time.perf_counter() - t0
    return run
