"""The objectives a plan is judged by, and THE allocation stage every strategy ends with.

Three objectives over the servable (a,k) pairs (:meth:`Instance.servable`), all of μ̄
(eq. 9), the contract's ``parameters.objective``:

* ``paper``: eq. (10) alone, max min μ̄; ties broken as before
  (:func:`~pipeline.planning.allocation.allocate_spectrum`: the smallest area total,
  then the total throughput);
* ``leximin`` (default): the sorted vector of μ̄ maximised lexicographically: first
  eq. (10), then the second smallest value, ... (progressive filling,
  :mod:`pipeline.planning.leximin`), then the total throughput;
* ``alpha-fair``: max Σ μ̄^(1−α)/(1−α) (Σ log μ̄ at α = 1: proportional fairness;
  α → ∞ tends to max-min) [1], a conic program for Clarabel
  (:mod:`pipeline.planning.alpha_fair`), then the total throughput.

:func:`allocate` shares the spectrum of fixed flights for the chosen objective; every
strategy (``exact``, ``relaxed``, ``baseline``, ``optimized``, ``stay``) calls it last,
so that strategies differ only by their flights.  Whatever the objective, the result's
``objective`` is eq. (10)'s value (the contract's ``min_avg_per_vehicle_mbps``).

References
----------
[1] J. Mo, J. Walrand, "Fair end-to-end window-based congestion control", IEEE/ACM
    Trans. Networking 8(5), 2000 (α-fairness).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from pipeline.errors import ConfigError, SolverError
from pipeline.planning.allocation import AllocationResult, allocate_spectrum, min_avg_per_vehicle_mbps
from pipeline.planning.allocation_lp import AllocationLp, LpStart, build_allocation_lp, plan_capacity
from pipeline.planning.alpha_fair import allocate_alpha_fair, alpha_utility
from pipeline.planning.instance import Allocation, Instance, Plan
from pipeline.planning.leximin import LeximinRun, leximin_shares, leximin_shares_warm

#: the objective names (contract 2: ``parameters.objective``), the default first
OBJECTIVES = ("leximin", "paper", "alpha-fair")


@dataclass(frozen=True)
class Objective:
    """An objective: ``name`` in :data:`OBJECTIVES`, ``alpha`` (α ≥ 0, used by
    ``alpha-fair`` only; α = 1 is Σ log μ̄).  Raises :class:`ConfigError` otherwise."""

    name: str = "leximin"
    alpha: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in OBJECTIVES:
            raise ConfigError(f"unknown objective {self.name!r}; expected one of {list(OBJECTIVES)}",
                              field="objective")
        if not (isinstance(self.alpha, int | float) and math.isfinite(self.alpha) and self.alpha >= 0):
            raise ConfigError(f"alpha = {self.alpha!r}: expected a finite number >= 0", field="alpha")

    def utility(self, mubar: np.ndarray) -> float:
        """Σ μ̄^(1−α)/(1−α) (Σ log μ̄ at α = 1) over the values given: the ``alpha-fair``
        objective's scalar (−inf when a value is 0 and α ≥ 1)."""
        return alpha_utility(mubar, self.alpha)

    def manifest(self) -> dict[str, object]:
        """``parameters.objective`` and ``parameters.alpha`` (contract 2)."""
        return {"objective": self.name, "alpha": float(self.alpha)}


def allocate(
    instance: Instance,
    plan: Plan,
    objective: Objective | None = None,
    *,
    time_limit_s: float | None = None,
    leximin_method: str = "auto",
    start: LpStart | None = None,
) -> AllocationResult:
    """Share the spectrum of ``plan``'s flights for ``objective`` (default leximin).

    Returns an :class:`~pipeline.planning.allocation.AllocationResult` whose
    ``objective`` is eq. (10)'s value, ``objective_value`` the chosen objective's own
    scalar, ``levels`` the leximin levels reached (as many as ``time_limit_s`` allows;
    ``paper``: its one level; ``leximin_method``: ``"warm"``, ``"interior"`` or
    ``"auto"``, see :func:`_allocate_leximin`; ``start``: an optimum of these flights'
    eq. (10) LP, for the leximin levels to start from).  Never raises for lack of time: when not even the first
    LP finishes, the capacity is split equally (``status`` says so)."""
    objective = Objective() if objective is None else objective
    if objective.name == "paper":
        res = _allocate_paper(instance, plan, time_limit_s)
    elif objective.name == "leximin":
        res = _allocate_leximin(instance, plan, time_limit_s, leximin_method, start)
    else:
        res = allocate_alpha_fair(instance, plan, objective.alpha, time_limit_s=time_limit_s)
    res.allocation.info = {
        **objective.manifest(), "levels": res.levels, "objective_value": res.objective_value,
        "status": res.status, "seconds": res.solve_seconds,
    }
    return res


def _allocate_paper(instance: Instance, plan: Plan, time_limit_s: float | None) -> AllocationResult:
    """Eq. (10), then the smallest area total, then the total (today's allocation)."""
    t0 = time.perf_counter()
    try:
        res = allocate_spectrum(instance, plan, time_limit_s=time_limit_s)
    except SolverError:
        model = build_allocation_lp(instance, plan_capacity(instance, plan))
        return _result(instance, model.equal_split(), model, "paper", t0, "time limit: equal split")
    if res.info.get("stage1_status") != "Optimal":  # a truncated eq. (10) LP certifies nothing
        model = build_allocation_lp(instance, plan_capacity(instance, plan))
        split = _result(instance, model.equal_split(), model, "paper", t0, "time limit: equal split")
        if split.objective >= res.objective:
            return split
        res.objective_name, res.objective_value = "paper", res.objective
        res.status = f"eq. (10) LP: {res.info.get('stage1_status')} (its shares beat the equal split)"
        return res
    res.objective_name = "paper"
    res.objective_value = res.objective
    res.levels = [{"level": 1, "value": float(res.stage1_objective), "bound": float(res.stage1_objective),
                   "pairs": None}]
    return res


#: ``leximin_method="auto"`` runs one interior-point LP per level from this many pairs in
#: the allocation LP, the warm dual simplex below it.  Measured (HiGHS one thread, load
#: 2): on a repaired plan of ``evacuation_waves(seed=0)`` (19,871 servable pairs) the
#: interior point reached 6 levels in 300 s (first level 32 s), the warm dual simplex 2
#: (its first, cold, LP took most of it; in a 600 s ``optimized`` run the allocation took
#: 213 s for 1 level); on ``late-decay:0`` (43,144) the warm first level did not finish in
#: 295 s; on the default city (4,673) the warm first level took 21 s and each next one
#: 0.4 s (interior point with crossover 24 s), so the warm levels stay below
LEXIMIN_INTERIOR_MIN_PAIRS = 10_000


def _allocate_leximin(instance: Instance, plan: Plan, time_limit_s: float | None,
                      method: str = "auto", start: LpStart | None = None) -> AllocationResult:
    """Progressive filling: ``method`` ``"warm"`` the warm-started dual simplex
    (:func:`~pipeline.planning.leximin.leximin_shares_warm`), ``"interior"`` one
    interior-point LP per level (:func:`~pipeline.planning.leximin.leximin_shares`),
    ``"auto"`` (default) the interior point from :data:`LEXIMIN_INTERIOR_MIN_PAIRS`
    pairs, else warm.  ``start`` (an optimum of this LP, e.g. the planner's scorer's):
    warm, the first LP starts from its crossover basis; interior, the first level's LP is
    not solved (its pairs are read off the start and verified).  Measured on ``late-decay:0``'s
    stay flights (43k pairs): the crossover 5 s where the cold LP took 22 s (IPM) to
    over 295 s (dual simplex), but the next warm LP ran over 4 minutes, hence the interior
    levels there."""
    t0 = time.perf_counter()
    model = build_allocation_lp(instance, plan_capacity(instance, plan))
    if method == "auto":
        method = "interior" if model.n_pairs >= LEXIMIN_INTERIOR_MIN_PAIRS else "warm"
    levels = leximin_shares_warm if method == "warm" else leximin_shares
    run = levels(model, time_limit_s=_left(time_limit_s, t0), start=start)
    if run.x is None and run.start is not None and run.start.get("used") and start is not None:
        return _start_level(instance, model, start, run, t0)
    if run.x is None:
        return _leximin_fallback(instance, plan, model, run, time_limit_s, t0)
    status = "Optimal" if run.complete else f"levels: {run.status}"
    res = _result(instance, model.shares(run.x), model, "leximin", t0, status)
    w = np.zeros((instance.n_areas, instance.steps))
    if run.level1_duals is not None:
        w[model.pair_a, model.pair_k] = run.level1_duals
    res.levels = run.levels
    res.stage1_objective = float(run.levels[0]["value"]) if run.levels else res.objective
    res.info.update({"algorithm": f"{method}-levels", "lps": run.lps, "complete": run.complete,
                     "floor": run.floor, "window_duals": w,
                     "start": run.start, "repins": run.repins,
                     # each level's LP duals and who was fixed when: pipeline.planning.level_bounds
                     "level_duals": run.level_duals, "fixed_level": run.fixed_level,
                     "fixed_value": run.fixed_value, "pair_a": model.pair_a, "pair_k": model.pair_k})
    return res


def _start_level(instance: Instance, model: AllocationLp, start: LpStart, run: LeximinRun,
                 t0: float) -> AllocationResult:
    """No level LP finished, but ``start`` is an optimum of this LP: its shares, leximin's
    first level certified (eq. 10 is that LP's value), no later level claimed."""
    res = _result(instance, model.shares(start.x), model, "leximin", t0,
                  f"levels: {run.status}; the first level is the start's optimum ({start.source})")
    res.levels = [{"level": 1, "value": float(res.objective), "bound": float(res.objective), "pairs": None,
                   "rule": "the start's optimum"}]
    res.info.update({"algorithm": "start", "start": run.start})
    return res


def _left(time_limit_s: float | None, t0: float) -> float | None:
    """Seconds left of ``time_limit_s`` since ``t0`` (None: no limit; at least 0.01)."""
    return None if time_limit_s is None else max(time_limit_s - (time.perf_counter() - t0), 0.01)


#: the paper's allocation is tried after a failed first leximin level only with this much time left
FALLBACK_MIN_S = 1.0


def _leximin_fallback(instance: Instance, plan: Plan, model: AllocationLp, run: LeximinRun,
                      time_limit_s: float | None, t0: float) -> AllocationResult:
    """No leximin level finished (time limit, or numerical trouble): the paper's eq. (10)
    allocation alone (one LP, with the time left, when at least :data:`FALLBACK_MIN_S`
    is), else the equal split of each covered (k,z)'s capacity.  Both are eqs. (6)-(7)
    feasible; ``levels`` holds what is certified (the zero level of structural zeros,
    eq. (10)'s value when the paper's LP finished)."""
    left = _left(time_limit_s, t0)
    if left is None or left >= FALLBACK_MIN_S:
        try:
            paper = allocate_spectrum(instance, plan, lexicographic=False, time_limit_s=left)
        except SolverError:
            paper = None
        if paper is not None and paper.status == "Optimal":
            res = _result(instance, paper.allocation, model, "leximin", t0,
                          f"first leximin level not solved ({run.status}): the paper's eq. (10) allocation")
            res.levels = [{"level": 1, "value": float(paper.stage1_objective),
                           "bound": float(paper.stage1_objective), "pairs": None, "rule": "paper fallback"}]
            res.info["algorithm"] = "paper-fallback"
            return res
    res = _result(instance, model.equal_split(), model, "leximin", t0,
                  f"first leximin level not solved ({run.status}): time limit: equal split")
    res.levels = [lv for lv in run.levels if lv.get("rule") == "no share in the window"]
    return res


def _result(instance: Instance, alloc: Allocation, model: AllocationLp, name: str, t0: float,
            status: str) -> AllocationResult:
    """An :class:`AllocationResult` of shares chosen for objective ``name``."""
    obj = min_avg_per_vehicle_mbps(instance, alloc)
    return AllocationResult(
        allocation=alloc, objective=obj,
        total_throughput_mbps=float(np.sum(instance.T_mbps[alloc.area, alloc.zone] * alloc.share)),
        solve_seconds=time.perf_counter() - t0, size=model.size, status=status,
        stage1_objective=obj, info={"algorithm": "equal-split" if status.endswith("equal split") else ""},
        objective_value=obj, objective_name=name,
    )
