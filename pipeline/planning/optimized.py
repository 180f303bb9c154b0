"""``optimized``: our planner (issue 19): column generation for a certified bound, an
integer restricted master for the flights, the allocation stage of the build's objective.

The problem (eqs. 1-10) is, by Dantzig-Wolfe over flight paths, the master of
:mod:`pipeline.planning.relaxation` (:class:`~pipeline.planning.relaxation.PathMaster`)
with λ_p ∈ ℕ the number of UAVs flying path p (block ``convexity_eq1_5``: Σ_{p from r}
λ_p = n_r).  Steps:

1. **Bound** (:func:`_lp_bound`): the LP relaxation by column generation, stage 1
   eq. (10).  Every pricing round gives U(α, w) (the Lagrangian bound of
   :func:`~pipeline.planning.lagrangian.lagrangian_bound` at the master's duals), valid
   for the whole integer problem whatever the solver tolerances; the smallest is the
   strategy's ``upper_bound``.  Stage 1 runs the interior point at full size
   (``PathMaster.use_solver("auto")``; :mod:`pipeline.planning.dual_search` optional).
   With a share pool, the cheap pooled rounds come first, then the best covered zones
   of every pair are opened for the last masters (:class:`_Stage1Stop`, :func:`_open_zones`),
   whose spread duals are the α bound's first w.  Where stage 1 leaves its restricted
   LP more than :data:`POLISH_MIN_GAP` below its bound, the bound is polished
   (:func:`_polish_bound`, :mod:`pipeline.planning.bound_polish`: deflected subgradient
   steps on U(α, w) from the best (α, w) so far, ``polish_share`` of the budget less
   the final allocation's reserve when a thread polishes during the allocation).
   Then stage 2 (the tie-break among the LP's optima: ``"throughput"`` for every
   objective, so that a leximin run has the paper run's candidates, issue 18) keeps
   generating columns that look past the bottleneck (step 0 or wherever it is).
2. **Integer plan**: first the LP dive from the LP's λ (:func:`_lp_dive`,
   :mod:`pipeline.planning.primal`: fix paths by their λ, re-solve, until every UAV is
   placed), the incumbent; then (:class:`RestrictedMILP`, when four times its root LP's
   estimate fits: :func:`_milp_root_fits`) the same master with λ integer over the
   generated columns (HiGHS branch-and-cut, time-limited): max t (eq. 10); then, with t
   kept within 1e-6 of that value, the tie-break objective from that incumbent.  Any
   integer solution is a plan: λ_p UAVs of site r fly path p.
3. **Price around the incumbent** (:func:`_dive`): with every UAV but one per site fixed
   to the incumbent's paths, the LP's duals price new paths for the free UAV (the
   longest path over (zone, battery, step) with weight α on cover arcs); they enter the
   master and the MILP is re-solved from the incumbent, while time remains.
4. Candidates (:func:`_best_candidate`): the MILP's plan, the paper's rounding of the
   LP's path flows (:func:`~pipeline.planning.rounding.round_paper`, computed whenever an
   LP was solved: ``relaxed``'s rule on this master) and, without a MILP plan, the greedy
   first columns (each a feasible flight), scored by
   :class:`~pipeline.planning.local_search.PlanScorer`: fewest servable pairs left
   without any covered zone in their window, then eq. (10), then the build's next
   criterion (leximin: the first leximin levels, a tie kept only where the leximin
   vector is higher; paper: the total throughput).  With two workers (``workers``, the
   default on 2 cores) one more: the best plan of the background search
   (:mod:`pipeline.planning.background_search`), which during stage 1 rounds each
   master's λ on the second core and, where the rounding leaves pairs unserved (the
   sparse instances), repairs it and re-plans one UAV at a time; the candidates' LPs are
   solved side by side.
5. Improvement (:func:`_improve`): a covering repair while a servable pair is
   unserved; on the LP dive's plan the support swaps (:mod:`pipeline.planning.support_swaps`:
   one UAV moved onto a path the dive's last LP wants more of) for :data:`SWAP_SHARE` of
   the time left, less :data:`LS_KEEP_MOVES` scorer LPs (:func:`swap_deadline`); then the
   local search that re-plans one UAV against the others
   (:mod:`pipeline.planning.local_search`) for the rest of the planning time
   (``search_share`` of the budget is kept for steps 4-5); the swaps and the moves are
   scored ``workers`` at a time, the best improving one of a batch kept.  Where the local
   search stops at a local optimum with time left and the plan more than
   :data:`RESTART_MIN_GAP` below the bound, it restarts from kicked plans
   (:func:`~pipeline.planning.local_search.restart_search`); then, where the whole
   problem's flow MILP is small (:func:`_full_milp`, :mod:`pipeline.planning.full_milp`:
   small instances, whose LP can lie 12-30 % above the integer optimum), that MILP from
   the plan with the time left (its dual bound is valid for every plan and replaces a
   higher bound).
6. After the last step with a servable pair, the tail hovers and goes home
   (:func:`~pipeline.planning.rounding.tail_plan`); the allocation is
   :func:`~pipeline.planning.exact.final_allocation` for the build's objective, started
   (leximin) from the scorer's optimum of the same LP
   (:class:`~pipeline.planning.allocation_lp.LpStart`: the warm levels from its crossover
   basis, the interior levels read the first level off it; :meth:`_State.start_allocation`
   says how much time is held back for it).  With two workers the bound's polish goes on
   in a thread meanwhile (:func:`_start_polish`: the allocation's HiGHS solves leave the
   second core idle).

``gap`` = 1 − objective/bound.  An unknown bound (no duals within the time limit) gives
``upper_bound`` = nan, ``gap`` = nan and a ``bound_reason``; never a crash.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.planning import full_milp, highs, primal
from pipeline.planning.background_search import BackgroundSearch
from pipeline.planning.bound_polish import BoundPolish, DualPoint, better_point, polish_steps, polish_trace
from pipeline.planning.coverage_dual import CoverageMaster, alpha_for_weights, candidate_weights
from pipeline.planning.dual_search import Stabilizer, evaluate
from pipeline.planning.exact import PlanResult, final_allocation, relative_gap
from pipeline.planning.instance import Instance, Plan
from pipeline.planning.lagrangian import capacity_value, greedy_fleet, normalise_weights
from pipeline.planning.level_bounds import certify_levels
from pipeline.planning.local_search import (
    PlanScorer,
    Score,
    better,
    cover_of,
    local_search,
    repair_cover,
    restart_search,
)
from pipeline.planning.master_lp import MASTER_IPM_MIN_SHARES, SharePoolArg
from pipeline.planning.network import build_network, plan_arcs
from pipeline.planning.objectives import LEXIMIN_INTERIOR_MIN_PAIRS
from pipeline.planning.relaxation import (
    MasterDuals,
    PathMaster,
    _stage2_objective,
    build_master,
    cut_horizon,
    price,
)
from pipeline.planning.relaxation import _column_generation as relaxation_cg
from pipeline.planning.rounding import plan_from_arcs, round_paper, tail_plan
from pipeline.planning.spread_duals import SPREAD_ZONES, spread_weights
from pipeline.planning.start import start_sites
from pipeline.planning.stay_floor import (
    FLOOR_ALPHA_SHARE,
    SAME,
    StayFloor,
    eq10_result,
    fell_back,
    floor_alpha_dual,
    floor_alpha_info,
    floor_bound,
    floor_is_better,
    stay_arcs,
    stay_floor,
)
from pipeline.planning.support_swaps import column_of_uavs, support_swap_search

#: t kept within this relative tolerance of the integer eq. (10) value in the tie-break MILP
T_KEEP = 1e-6
#: the allocation stage's need in allocation LPs of the final flights (measured on the
#: default city at load 4-5: 52 s for two leximin levels against 47 s per scorer LP; at 4
#: the reserve took the candidates' time and the paper rounding's LP was cut), its fixed overhead
#: (seconds) and the most of the budget ever held back for it (:meth:`_State.need_allocation`)
ALLOC_LPS = 2.0
ALLOC_OVERHEAD_S = 0.5
ALLOC_OVERHEAD_SHARE = 0.01  # building the LPs and the tables: ~5 s at full size
ALLOC_MAX_SHARE = 0.5
#: the column generation, the rounding and the MILP (steps 1-3) run only when the planning
#: time left after the stay floor's LP, the allocation's reserve excluded, holds this many
#: LPs of the stay plan's size (a master solve, the greedy and the rounded flights' LPs)
SEARCH_MIN_LPS = 4.0
#: the stay floor's LP is given at least this many seconds, even past the limit: below a
#: limit it cannot hold, a result is better late than below the trivial plan (a 30-area
#: instance: 0.6 s; the default city: 13-46 s at loads 4.5-6.6)
FLOOR_MIN_S = 10.0
#: the stay floor's eq. (10) LP gets this share of the budget (at least FLOOR_MIN_S); past
#: it the floor is the per-step max-min shares (:func:`~pipeline.planning.stay_floor.step_allocation`).
#: Measured on late-decay:0 (session 8, load 1-4): the LP 75 s without crossover (106-170 s
#: with it in 600 s runs, so that :func:`_short_limit` skipped the master), the per-step
#: shares ~1 s for the same 0.0415; the default city's LP 10-13 s fits
FLOOR_LP_SHARE = 0.05
#: two LPs' eq. (10) values this close (relative) are equal: the master and the allocation
#: LP differ by solver tolerances (measured on the default city: 1.8e-6 for the same plan)
LP_SAME = 1e-5
#: the LP dive (:func:`~pipeline.planning.primal.dive`) on a master below / above
#: MASTER_IPM_MIN_SHARES shares (measured: docs/benchmarks.md "Integer plans near the LP";
#: above, at most 2 LPs, session 7 on the saved city master at load 4.4-5: 2 LPs 42 s for
#: 0.2910, 1 LP 18 s for 0.2510, session 6's 3 LPs 129 s for 0.2876; paper rounding 0.2509)
DIVE_SMALL = {"probe": 3, "price_rounds": 2, "solver": "simplex"}
DIVE_LARGE = {"per_site": True, "solver": "auto", "max_lps": 2}
#: the share of ``keep_s`` (the local search's time) the LP dive leaves untouched: on the
#: default city the dive's plan scored 0.2876 where the paper rounding's 0.2509 (same
#: LP), and the local search tries one or two moves of 10-50 s
DIVE_KEEP = 0.5
#: :func:`_milp_root_fits`: the restricted MILP runs when this many times its root LP's
#: estimated seconds fit in its time.  The estimate is an interior-point master's time; the
#: MILP's root is a dual simplex, slower: measured (session 14, 600 s, load 2) on the default
#: city cut to 60 steps, estimate 61.6 s, and with 5 UAVs, 56.9 s, the MILP given 140 s and
#: 157 s (2.3x and 2.8x) did not finish its root (dual bound the trivial 3.68) and returned
#: its start; San Francisco's (no share pool, root ~1 s) improves on the dive
MILP_ROOT_MARGIN = 4.0
#: :func:`_improve`: the share of the improvement time (after the repairs) the support
#: swaps may take before the local search gets the rest.  Measured (session 13, 600 s,
#: load 2): on the default city the swaps kept 1 of 3 moves in 42 s and 2 of 9 in 71 s
#: (0.3211 -> 0.3267), the local search's re-routes 0 of 17 in 135 s and 0 of 12 in 72 s
#: (sessions 11-12: 3 of 14, 1 of 3); on San Francisco the swaps alone took 160 s for 1
#: of 127, half of it 0 of 63 (the local search: 0 of 58 beside them, 4-5 of ~100 alone).
#: Session 14, once a tie no longer costs two leximin prefixes (same stage 1, same dive
#: plan 0.31833, load 2): 0.7 gave 4 of 27 swaps kept in 127 s (0.32862, gap 3.4 %) and the
#: local search 0 of 9 in 53 s; 0.9 gave 5 of 33 in 159 s (0.33146, gap 2.6 %), then 0 of 3
SWAP_SHARE = 0.9
#: :func:`swap_deadline`: the local search keeps at least this many scorer LPs of time.
#: Measured with 50 UAVs (the default city, session 14): a scorer LP ~20 s, the local
#: search kept 2 of 2 moves (0.6241 -> 0.6421) after 68 s of swaps; with 90 % to the swaps
#: (79 s, 1 of 4) it had no time left (0.6241, gap 17.9 % against 15.4 %)
LS_KEEP_MOVES = 2.5
#: :func:`_dive_lps`: a dive LP is taken to cost this many times stage 1's last master LP
#: (the dive's LPs have bounds on λ and more open shares; measured on the default city:
#: 57 and 61 s against stage 1's 40-45 s)
DIVE_LP_MARGIN = 1.3


@dataclass
class _State:
    """What the method has so far (report ``history`` rows, timings, the best flights)."""

    t0: float
    budget: float
    reserve: float = 0.0  # seconds held back for the allocation stage
    start_only: bool = False  # the allocation gets only its overhead: its first level is the scorer's
    history: list[dict[str, Any]] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    w_rounds: list[np.ndarray] = field(default_factory=list)  # stage 1's pair duals w_M, per round
    known: dict[int, Score] = field(default_factory=dict)  # candidates' scores by id of their arcs
    support: np.ndarray | None = None  # the LP dive's last λ per master column (its plan's support swaps)
    milp_root_s: float = float("nan")  # _milp_root_fits' estimate of the restricted MILP's root LP (seconds)
    background: BackgroundSearch | None = None  # the local search on the second core during stage 1
    dual: DualPoint | None = None  # the (α, w) with the smallest U(α, w) so far (the bound's polish starts there)
    floor: StayFloor | None = None  # the stay plan's LP (its pair duals w are a bound candidate: _floor_bounds)
    polish_thread: bool = False  # the polish goes on in a thread during the final allocation (two workers, a share)
    polish_rest: bool = False  # the time the planning leaves goes to the polish (a polish share)

    def polish_seconds(self, share: float) -> float:
        """The polish's time after stage 1: ``share`` of the budget, less the allocation's
        reserve when the thread will polish during the allocation (D = 50 on the default
        city: 60 s of polish after stage 1 took 0.776 → 0.709, then the thread's 92 s for
        free → 0.705, while the local search had 60 s less)."""
        return share * self.budget - (self.reserve if self.polish_thread else 0.0)

    def keep_dual(self, bound: float, alpha: np.ndarray, w: np.ndarray) -> None:
        self.dual = better_point(self.dual, DualPoint(float(bound), alpha, w))

    def left(self) -> float:
        """Seconds left for planning (the allocation's reserve excluded)."""
        return self.t0 + self.budget - self.reserve - time.perf_counter()

    def total_left(self) -> float:
        return self.t0 + self.budget - time.perf_counter()

    def need_allocation(self, lp_seconds: float) -> None:
        """Hold back at least what the allocation stage is measured to need: one
        allocation LP of these flights takes ``lp_seconds`` (the scorer's longest eq. (10)
        LP, measured in this run), the allocation solves :data:`ALLOC_LPS` of them (its
        first level cold, the tie-break, the build) plus :data:`ALLOC_OVERHEAD_S` and
        :data:`ALLOC_OVERHEAD_SHARE` of the budget; never
        more than :data:`ALLOC_MAX_SHARE` of the budget (beyond that the allocation's own
        fallbacks keep the limit: the levels so far, the paper's LP, the equal split).
        With :attr:`start_only` (:meth:`start_allocation`) only the overhead is held back."""
        overhead = ALLOC_OVERHEAD_S + ALLOC_OVERHEAD_SHARE * self.budget
        if self.start_only:
            self.reserve = overhead
            return
        need = ALLOC_LPS * max(float(lp_seconds), 0.0) + overhead
        self.reserve = max(self.reserve, min(need, ALLOC_MAX_SHARE * self.budget))

    def start_allocation(self, objective: Any, K_cut: int, instance: Instance) -> None:
        """Whether the final allocation will start from the scorer's optimum of the final
        flights (:class:`~pipeline.planning.allocation_lp.LpStart`: leximin, and the
        scorer's LP on the cut instance is the allocation's, no horizon cut), and whether
        the allocation then needs only its overhead (:attr:`start_only`): with the interior
        levels (from :data:`~pipeline.planning.objectives.LEXIMIN_INTERIOR_MIN_PAIRS`
        pairs) the first level is read off the start, and the saturation test that would
        certify its pairs never finished in the reserve (session 11, 600 s, load 1-2:
        ``waves:0`` 92 s, ``waves60:1`` 66 s, ``late-decay:1`` 198 s of allocation for the
        first level alone, the local search 0 s on ``late-decay:1``); the warm levels below
        it keep their reserve (the default city: 5 levels in 126 s from the start)."""
        start_ok = getattr(objective, "name", None) == "leximin" and K_cut == instance.steps
        self.start_only = start_ok and int(instance.servable().sum()) >= LEXIMIN_INTERIOR_MIN_PAIRS
        if self.start_only:
            self.need_allocation(0.0)

    def mark(self, name: str, since: float) -> float:
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - since
        return now


def _set_threads(h: Any, threads: int | None) -> None:
    if threads is not None:
        h.setOptionValue("threads", int(threads))


# ---------------------------------------------------------------------------------------
# 1. the bound
# ---------------------------------------------------------------------------------------
def _fleet_columns(master: PathMaster, d: MasterDuals) -> list[tuple[int, np.ndarray]]:
    """D more columns per round: the greedy fleet (each UAV in turn on the longest path
    over the (k,z) no earlier UAV covers) for the capacity duals α and for the capacity
    values m(w) of the pair duals w.  The pricing alone adds one path per site per round
    (7 at the paper's size) and converges slowly where the LP's value is 0; these are
    whole integer plans, useful to the restricted MILP too."""
    inst, net = master.instance, master.net
    site_index = {int(z): i for i, z in enumerate(master.sites)}
    out: list[tuple[int, np.ndarray]] = []
    srv = inst.servable()
    values = [d.alpha]
    if d.w[srv].sum() > 0:
        m, _ = capacity_value(inst, normalise_weights(inst, d.w, srv), net.coverable())
        values.append(m)
    for v in values:
        if v.max(initial=0.0) <= 0:
            continue
        arcs = plan_arcs(net, greedy_fleet(inst, net, v))
        out += [(site_index[int(net.start_zone[u])], arcs[u]) for u in range(len(net.start_zone))]
    return out


def _column_generation(
    master: PathMaster, st: _State, *, stage: int, deadline: float, rc_tol: float, best_bound: float,
    gap_tol: float = 1e-7, stabilization: str = "none", stop: Any = None,
) -> tuple[highs.HighsResult | None, float, bool]:
    """Relaxation's column generation (:func:`~pipeline.planning.relaxation._column_generation`:
    stage 1 stabilised by :mod:`pipeline.planning.dual_search`), plus
    :func:`_fleet_columns` each round, until no path has a positive reduced cost, the
    certified gap ≤ ``gap_tol`` (stage 1) or the deadline.  Returns (the last master
    solved to optimality or None, best bound, converged)."""
    def fleet_columns(m: PathMaster, d: MasterDuals) -> list[tuple[int, np.ndarray]]:
        if stage == 1:  # stage 1's w_M per round, for the bound at their average (_alpha_bound)
            st.w_rounds.append(d.w.copy())
            if st.background is not None:  # the master's λ, solved just now, to round on the second core
                lam = m.path_flows(np.asarray(m.h.getSolution().col_value))
                st.background.offer((lam, list(m.path_arcs)), f"paper rounding of stage 1's LP {len(st.w_rounds)}")
        return _fleet_columns(m, d)

    return relaxation_cg(
        master, stage=stage, deadline=deadline, gap_tol=gap_tol, rc_tol=rc_tol, history=st.history,
        best_bound=best_bound, stabilizer=Stabilizer(stabilization) if stage == 1 else None,
        extra_columns=fleet_columns, stop=stop,
    )


#: :func:`_alpha_bound` seeds the coverage master with the path master's last this many
#: columns: measured on a 600 s default-city run (300 columns), the first coverage master
#: took 15.7 s seeded with all of them, 0.27 s with none, 0.41 s with the last 20
ALPHA_SEED_PATHS = 60
#: :func:`_alpha_bound` with several candidate w: each is first run for this share of the
#: time, then the one with the smallest bound gets the rest
ALPHA_SCREEN_SHARE = 0.2


def _alpha_bound(master: PathMaster, r: Any, st: _State, seconds: float,
                 first: list[tuple[str, np.ndarray]] | None = None) -> float:
    """The best α for stage 1's pair duals (:func:`~pipeline.planning.coverage_dual.alpha_for_weights`:
    column generation on the small coverage LP) within ``seconds``: a certified U(α, w)
    (inf without master duals).  w: ``first`` (named w tried before the others, e.g.
    :func:`_spread_bound`'s), then :func:`~pipeline.planning.coverage_dual.candidate_weights`
    of the rounds' w_M (the average of the last two, then that of the spread ones), all on
    one coverage master (only its costs change with w: columns and basis carry over)
    seeded with the path master's last :data:`ALPHA_SEED_PATHS` columns.  Each candidate
    runs for :data:`ALPHA_SCREEN_SHARE` of ``seconds``, then the one with the smallest
    bound continues for the rest; the smallest bound of all is kept."""
    if r is None or r.row_dual is None or seconds <= 0:
        return float("inf")
    t = time.perf_counter()
    w_last = master.duals(r.row_dual).w
    ws = list(st.w_rounds)  # the rounds that priced columns; the last master's w may be one of them
    if not ws or not np.array_equal(ws[-1], w_last):
        ws.append(w_last)
    cands = list(first or []) + candidate_weights(master.instance, ws)
    cm = CoverageMaster(master.instance, master.net)
    seed: list[tuple[int, np.ndarray]] | None = list(zip(master.path_site, master.path_arcs))[-ALPHA_SEED_PATHS:]
    bounds: list[float] = []

    def run(name: str, w: np.ndarray, limit: float) -> None:
        nonlocal seed
        res = alpha_for_weights(master.instance, master.net, w, paths=seed, master=cm, time_limit_s=limit)
        seed = None
        bounds.append(res.bound)
        st.keep_dual(res.bound, res.alpha, res.w)
        st.history.append({"stage": "alpha", "w": name, "bound": res.bound, "coverage_lp": res.lp_value,
                           "rounds": res.rounds, "converged": res.converged, "columns": res.columns,
                           "seconds": res.seconds})

    def left() -> float:
        return seconds - (time.perf_counter() - t)

    screen = ALPHA_SCREEN_SHARE * seconds if len(cands) > 1 else seconds
    converged = []
    for name, w in cands:
        if left() > 0:
            run(name, w, min(screen, left()))
            converged.append(bool(st.history[-1]["converged"]))
    if len(bounds) > 1 and left() > 0:
        i = int(np.argmin(bounds))
        if not converged[i]:
            run(*cands[i], left())
    st.mark("alpha_bound", t)
    return min(bounds, default=float("inf"))


def _spread_bound(master: PathMaster, st: _State, seconds: float) -> list[tuple[str, np.ndarray]]:
    """Spread pair duals for :func:`_alpha_bound` (:func:`~pipeline.planning.spread_duals.spread_weights`:
    stage 1's paths with more shares open, interior point without crossover) within
    ``seconds``: [("spread-lp", w)], or [] when that LP does not solve in time."""
    if seconds <= 0:
        return []
    t = time.perf_counter()
    sd = spread_weights(master, seconds)
    st.history.append({"stage": "spread-lp", "status": sd.status, "lp_value": sd.lp_value, "support": sd.support,
                       "open_shares": sd.open_shares, "seconds": sd.seconds})
    st.mark("spread_lp", t)
    return [] if sd.w is None else [("spread-lp", sd.w)]


def _open_zones(master: PathMaster, st: _State, zones: int) -> None:
    """Stage 1 on a share-pooled master goes on with, per pair (a,k), the shares of the ``zones``
    best zones its columns cover open, now and as columns are added
    (:meth:`~pipeline.planning.master_lp.MasterLP.open_zones_on_add`): the pool's
    pricing (3,000 shares a round) had held the restricted LP down, not its paths.
    Measured on the default city (240 s of stage 1, HiGHS 1 thread, interior point; docs/benchmarks.md
    "The default city to 5 %"): LP 0.2723 / 0.3154 / 0.3227 after 68 / 145 / 223 s (4 rounds, 63k
    shares open) where the pool alone (3,000 shares priced a round) reached 0.2895 / 0.3138
    after 153 / 236 s (9 rounds, 30k shares open); its interior-point duals are spread like
    the separate spread LP's, which is then not run.  (By dual simplex instead: the
    first master 37 s, not 17 s, the second not solved in 200 s.)"""
    t = time.perf_counter()
    opened = master.open_zones_on_add(zones)
    st.history.append({"stage": "open-zones", "zones": zones, "opened": opened,
                       "open": master.pool.n_open if master.pool is not None else 0,
                       "seconds": time.perf_counter() - t})


def _opened_weights(master: PathMaster, st: _State, r: Any, hook: _Stage1Stop) -> list[tuple[str, np.ndarray]]:
    """The α bound's first w when stage 1 opened the zones (:class:`_Stage1Stop`): the
    last master's w, then the average of the opened rounds' (normalised) when there are
    several.  The rounds' averages of :func:`~pipeline.planning.coverage_dual.candidate_weights`
    mix in the pooled rounds' w, which sit on 1-3 pairs: measured on the default city (600 s,
    one opened master), U* 0.844 (last2) and 0.587 (spread) there, where the separate spread
    LP's own w gave 0.374."""
    if not hook.opened or r is None or r.row_dual is None:
        return []
    w_last = master.duals(r.row_dual).w
    ws = list(st.w_rounds[hook.opened_from:])
    if not ws or not np.array_equal(ws[-1], w_last):
        ws.append(w_last)
    out = [("opened-last", w_last)]
    if len(ws) > 1:
        srv = master.instance.servable()
        out.append(("opened-mean", normalise_weights(master.instance, np.sum(
            [normalise_weights(master.instance, w, srv) for w in ws], axis=0), srv)))
    return out


#: :func:`_stage2_fits`: stage 2's first master is a simplex solve without a basis (stage 1's
#: interior point runs without crossover), taken to cost this many stage-1 masters (measured
#: on the default city, the first master: dual simplex 37 s, interior point 17 s; in a 600 s
#: run stage 2's 34 s ended in the time limit, nothing priced)
STAGE2_MASTERS = 2.0


def _stage1_masters(st: _State, *, solved: bool = False) -> list[dict[str, Any]]:
    """Stage 1's history rows that timed a master solve, in order (``solved``: only those
    that ended with an LP value): the measure the later steps size themselves by (stage 2,
    the spread LP, the dive, the MILP's root)."""
    return [h for h in st.history if h.get("stage") == 1 and "master_seconds" in h
            and (not solved or "objective" in h)]


def _stage2_fits(st: _State, seconds: float) -> bool:
    """Whether stage 2 (the tie-break) can solve a master in ``seconds``
    (:data:`STAGE2_MASTERS` x stage 1's last master); if not it is skipped (recorded) and
    its time goes to the integer phase."""
    secs = [float(h["master_seconds"]) for h in _stage1_masters(st, solved=True)]
    if not secs or seconds >= STAGE2_MASTERS * secs[-1]:
        return True
    st.history.append({"stage": 2, "skipped": "no master fits", "limit_s": seconds,
                       "last_master_s": secs[-1]})
    return False


#: :func:`stage1_stalled`: stage 1 stops when over the last :data:`STALL_ROUNDS` rounds its
#: LP value rose and its bound fell each by less than :data:`STALL_REL` (relative)
STALL_REL = 0.01
STALL_ROUNDS = 2


def stage1_stalled(history: list[dict[str, Any]], rel: float = STALL_REL, rounds: int = STALL_ROUNDS) -> bool:
    """Whether stage 1's column generation has stalled (the stop rule of
    :func:`_lp_bound`): its last ``rounds`` + 1 solved rounds (history rows of stage 1
    with an ``objective``) raised the restricted LP's value by ≤ ``rel``·|value| and
    lowered the certified bound by ≤ ``rel``·bound.  An infinite bound never stalls."""
    rows = [h for h in history if h.get("stage") == 1 and "objective" in h]
    if len(rows) <= rounds:
        return False
    old, new = rows[-1 - rounds], rows[-1]
    lp_old, lp_new = float(old["objective"]), float(new["objective"])
    b_old, b_new = float(old["bound"]), float(new["bound"])
    if not (np.isfinite(b_old) and np.isfinite(b_new)):
        return False
    return lp_new - lp_old <= rel * abs(lp_new) and b_old - b_new <= rel * abs(b_new)


#: :func:`_spread_fits`: the spread LP (stage 1's paths with up to 8 zones per pair open)
#: is taken to cost this many times stage 1's last master solve.  Measured (session 7-8):
#: default city 43 s against 40-45 s masters (solved); waves:0 > 90 s (its limit, no
#: duals) against a last master of 75 s
SPREAD_MASTER_RATIO = 1.5


def _last_master_s(st: _State) -> float:
    """Seconds of stage 1's longest master solve so far (0 before the first): the masters
    grow with the columns (waves:0: 36, 58, 92 s), and the last row may be a solve cut
    by the deadline (a 600 s run: 46 s, below the 92 s before it)."""
    return max((float(h["master_seconds"]) for h in _stage1_masters(st)), default=0.0)


def _spread_fits(st: _State, seconds: float, *, record: bool = True) -> bool:
    """Whether the spread LP (:func:`_spread_bound`) can solve in ``seconds``:
    :data:`SPREAD_MASTER_RATIO` x stage 1's last master solve.  Past that its interior
    point ends without duals and its time is lost (waves:0, 600 s: 90 s).  ``record``: a
    history row when it does not fit."""
    fits = SPREAD_MASTER_RATIO * _last_master_s(st) <= seconds
    if record and not fits:
        st.history.append({"stage": "spread-lp", "skipped": "cannot fit", "last_master_s": _last_master_s(st),
                           "limit_s": seconds})
    return fits


#: :class:`_Stage1Stop` opens the zones (:func:`_open_zones`) once stage 1's time left holds
#: at most this many masters with them open (each taken to cost the last pooled master
#: times the shares open after over before: measured on the default city, 35k shares 17 s
#: against 7k 4.5 s, 59k 69 s against 30k 45 s), or when the pooled master stalls
OPEN_ZONES_MASTERS = 2.0


class _Stage1Stop:
    """Stage 1's stop hook (after each round's history row).  Stops on
    :func:`stage1_stalled`, or when the next master cannot end by ``deadline`` (taken to
    last as long as the last one, the masters grow each round): a master cut by the time
    limit gives neither primal nor duals (measured on the default city: 9-18 s of a 240 s
    stage 1, in a 600 s run a whole 44 s master), so those seconds go to the α bound, stage
    2 and the dive.  With ``zones`` (a share-pooled master), first the cheap pooled rounds
    (many columns: 9 rounds in 236 s on the default city, where the zones open from round 1
    gave 4), then, once the time left holds :data:`OPEN_ZONES_MASTERS` masters with the zones
    open, or at a stall, :func:`_open_zones` and stage 1 goes on (no stop that round) —
    provided one opened master fits in the time left; else the pooled rounds go on."""

    def __init__(self, master: PathMaster, st: _State, deadline: float, zones: int | None) -> None:
        self.master, self.st, self.deadline = master, st, deadline
        self.zones = zones if master.pool is not None else None
        self.opened = False
        self.opened_from = 0  # index in st.w_rounds of the first round solved with the zones open

    def __call__(self, history: list[dict[str, Any]]) -> bool:
        last = history[-1] if history else {}
        if last.get("stage") != 1 or "objective" not in last:
            return False
        next_s = float(last.get("master_seconds", 0.0))
        left = self.deadline - time.perf_counter()
        if self.zones is not None and not self.opened and self.master.pool is not None:
            opened_s = next_s * self.master.open_after(self.zones) / max(self.master.pool.n_open, 1)
            # only when an opened master fits: opening the zones and then stopping would
            # leave stage 1's time unused (waves:0, 600 s: stopped after 3 rounds at 99 s
            # of its 240 s, bound 2.95; the pooled rounds go on instead)
            if opened_s <= left and (stage1_stalled(history) or left <= OPEN_ZONES_MASTERS * opened_s):
                _open_zones(self.master, self.st, self.zones)
                self.opened = True
                self.opened_from = len(self.st.w_rounds) + 1  # this round's w joins next, then the opened ones
                return False
        if stage1_stalled(history):
            return True
        return self._late(next_s, left)

    def _late(self, next_s: float, left: float) -> bool:
        if next_s <= left:
            return False
        self.st.history.append({"stage": "stage1-stop", "reason": "the next master would not end by the deadline",
                                "next_master_s": next_s, "left_s": left})
        return True


#: :func:`_polish_bound` runs only where stage 1 leaves more than this gap between its
#: restricted LP and its bound (below it the bound's side is not what the plan lacks)
POLISH_MIN_GAP = 0.05


def _keep_master_duals(master: PathMaster, r: Any, st: _State) -> None:
    """Stage 1's last master's duals and their U(α, w) as a start for the polish (0.09 s on
    ``waves:1``: one longest path)."""
    if r is None or r.row_dual is None:
        return
    d = master.duals(r.row_dual)
    ev = evaluate(master, d.alpha, d.w)
    st.keep_dual(ev.bound, ev.alpha, ev.w)


def _polish_bound(master: PathMaster, r: Any, st: _State, seconds: float, bound: float) -> float:
    """The bound polished (:func:`~pipeline.planning.bound_polish.polish_steps`: deflected
    subgradient steps on U(α, w) from the best (α, w) so far, Polyak's target the restricted
    LP's value) for at most ``seconds``, where stage 1 left a gap above
    :data:`POLISH_MIN_GAP`; inf when not run."""
    lp = float(r.objective) if r is not None and r.x is not None else 0.0
    start = st.dual
    if start is None or seconds <= 0 or not np.isfinite(bound) or bound <= 0 or 1.0 - lp / bound <= POLISH_MIN_GAP:
        return float("inf")
    return _run_polish(master.instance, master.net, st, start, target=lp, seconds=min(seconds, st.left()),
                       when="after stage 1")


def _run_polish(cut: Instance, net: Any, st: _State, start: DualPoint, *, target: float, seconds: float,
                when: str) -> float:
    """:func:`~pipeline.planning.bound_polish.polish_steps` from ``start`` in this thread
    for ``seconds``; its point kept (``st.keep_dual``), its history row (``when``); its bound."""
    t = time.perf_counter()
    res = polish_steps(cut, net, start, target=target, time_limit_s=seconds)
    st.keep_dual(res.bound, res.alpha, res.w)
    st.history.append({"stage": "bound-polish", "when": when, "start": start.bound, "bound": res.bound,
                       "evaluations": res.evaluations, "seconds": res.seconds, "trace": polish_trace(res)})
    st.mark("bound_polish", t)
    return float(res.bound)


def _start_polish(cut: Instance, net: Any, st: _State, bound: float, t_plan: float) -> BoundPolish | None:
    """The polish in a thread during the final allocation (:class:`~pipeline.planning.bound_polish.BoundPolish`:
    the second core is idle there), where ``st.polish_thread`` (two workers, a polish
    share), from the best (α, w), while the bound is above the plan's ``t_plan``."""
    start = st.dual
    if not st.polish_thread or start is None or not np.isfinite(bound) or bound <= t_plan * (1 + 1e-6):
        return None
    return BoundPolish(cut, net, start, target=max(t_plan, 0.0), deadline=st.t0 + st.budget)


def _finish_polish(polish: BoundPolish | None, st: _State, bound: float) -> float:
    """Stop the thread of :func:`_start_polish`; the smaller bound."""
    if polish is None:
        return bound
    res = polish.finish()
    if res is None:
        return bound
    st.keep_dual(res.bound, res.alpha, res.w)
    st.history.append({"stage": "bound-polish", "when": "during the final allocation", "start": polish.start_bound,
                       "bound": res.bound, "evaluations": res.evaluations, "seconds": res.seconds,
                       "trace": polish_trace(res)})
    return min(bound, float(res.bound))


#: the time left after the allocation below which no polish is started (one U evaluation
#: at the paper's size takes 0.03-0.1 s, the polish's stall test wants tens of them)
POLISH_REST_MIN_S = 5.0


def _polish_rest(cut: Instance, net: Any, st: _State, bound: float, t_plan: float) -> float:
    """The bound polished with the time the planning did not use (in this thread, to the
    deadline less a second), where ``st.polish_rest`` (a polish share), the allocation
    reported one leximin level (no level bound wants the time), at least
    :data:`POLISH_REST_MIN_S` are left and the plan is more than :data:`POLISH_MIN_GAP`
    below the bound: ``late-decay:1`` (session 21) ended at 551 s of 600 with a gap of
    76 %, its next move's LP (~130 s) not fitting.  The smaller bound."""
    start = st.dual
    left = st.total_left() - 1.0
    if (not st.polish_rest or start is None or left < POLISH_REST_MIN_S or not np.isfinite(bound) or bound <= 0
            or not np.isfinite(t_plan) or 1.0 - max(t_plan, 0.0) / bound <= POLISH_MIN_GAP):
        return bound
    return min(bound, _run_polish(cut, net, st, start, target=max(t_plan, 0.0), seconds=left,
                                  when="after the allocation"))


def _floor_bounds(master: PathMaster, st: _State) -> float:
    """The bound at the stay LP's pair duals (``st.floor``): U at α = m(w) (one longest
    path per site; on late-decay:0 0.841 where stage 1's after one round was 1.48), and
    the best α for that w (a coverage LP; on late-decay:0 0.6220 in 0.8 s), seeded with the
    stay flights and the master's last columns; its (α, w) is a start for the polish
    (late-decay:1: the smallest bound of the run).  The smaller; inf without a floor."""
    floor = st.floor
    if floor is None:
        return float("inf")
    cut, net = master.instance, master.net
    t = time.perf_counter()
    b_floor = floor_bound(cut, net, floor.w)
    seed = [] if floor.arcs is None else _stay_columns(master, net, floor.arcs)
    seed += list(zip(master.path_site, master.path_arcs))[-ALPHA_SEED_PATHS:]
    res = floor_alpha_dual(cut, net, floor.w, paths=seed,
                           time_limit_s=max(0.5, min(FLOOR_ALPHA_SHARE * st.budget, 0.5 * st.left())))
    b_alpha, info = floor_alpha_info(res)
    if res is not None:
        st.keep_dual(res.bound, res.alpha, res.w)
    st.history.append({"stage": "floor-bound", "bound": b_floor, "alpha_bound": b_alpha, **info,
                       "seconds": time.perf_counter() - t})
    st.mark("floor_bound", t)
    return min(b_floor, b_alpha)


def _lp_bound(master: PathMaster, st: _State, *, lp_share: float, tie_break: str,
              alpha_share: float = 0.0, spread_share: float = 0.0, polish_share: float = 0.0,
              open_zones: int | None = None) -> tuple[Any, float, bool]:
    """Stage 1 (eq. 10) by column generation within ``lp_share`` of the budget (stopped
    early when it stalls: :func:`stage1_stalled`), then (``alpha_share`` > 0, unless
    stage 1 converged) spread pair duals in ``spread_share`` of the budget
    (:func:`_spread_bound`) and the best α for them and for stage 1's w in
    ``alpha_share`` (:func:`_alpha_bound`; the bound is the smaller), the stay floor's
    bounds (:func:`_floor_bounds`), then (``polish_share``
    > 0, where stage 1 has not converged) the bound polished by subgradient steps in at
    most ``polish_share`` of the budget less the time of the polish's thread during the
    final allocation (:func:`_polish_bound`, :meth:`_State.polish_seconds`), then stage 2
    (``tie_break``) for half the time stage 1 left.  Returns (stage 1's last optimal
    master result or None, the best certified bound, stage 1 converged)."""
    t = time.perf_counter()
    extra = spread_share if alpha_share > 0 and master.pool is not None else 0.0
    deadline = st.t0 + (lp_share - alpha_share - extra) * st.budget  # the bound's time comes out of stage 1's
    if master.pool is not None and open_zones is not None:
        extra = 0.0  # no spread LP: stage 1's last masters are spread (_open_zones), its time is stage 1's
        deadline = st.t0 + (lp_share - alpha_share) * st.budget
    master.use_solver("auto")  # interior point at full size (PathMaster.use_solver)
    hook = _Stage1Stop(master, st, deadline, open_zones)
    r, bound, converged = _column_generation(master, st, stage=1, deadline=deadline, rc_tol=1e-9,
                                             best_bound=float("inf"), stop=hook)
    t = st.mark("lp_stage1", t)
    _keep_master_duals(master, r, st)
    if alpha_share > 0 and not converged:
        # the time stage 1 did not use (it stalled) goes to the spread LP
        spread_s = min(max(extra * st.budget, deadline - t), st.left())
        first = _spread_bound(master, st, spread_s) if extra > 0 and _spread_fits(st, spread_s) else []  # sparse8
        first += _opened_weights(master, st, r, hook)
        master.use_solver("simplex")
        bound = min(bound, _alpha_bound(master, r, st, min(alpha_share * st.budget, st.left()), first))
    bound = min(bound, _floor_bounds(master, st))
    if polish_share > 0 and not converged:
        bound = min(bound, _polish_bound(master, r, st, st.polish_seconds(polish_share), bound))
    t = time.perf_counter()
    master.use_solver("simplex")  # stage 2 and the integer phase: vertices, warm re-solves
    # (the spread LP's share counted as stage 1's: stage 2 keeps the time it had without it)
    stage2_end = t + max(1.0, 0.5 * (deadline + extra * st.budget - t) + 0.05 * st.budget)
    if r is not None and r.x is not None and tie_break != "none" and master.instance.servable().any() \
            and _stage2_fits(st, stage2_end - t):
        _stage2_objective(master, float(r.objective), tie_break, 0.1)
        _column_generation(master, st, stage=2, deadline=min(stage2_end, st.t0 + st.budget), rc_tol=1e-7,
                           best_bound=bound)
        st.mark("lp_stage2", t)
    return r, bound, converged


# ---------------------------------------------------------------------------------------
# 2. the integer restricted master
# ---------------------------------------------------------------------------------------
class RestrictedMILP:
    """The master's rows and columns as a MILP with λ integer (one ``Highs`` object,
    rebuilt when the master gains columns)."""

    def __init__(self, master: PathMaster, *, threads: int | None, verbose: bool) -> None:
        self.master = master
        self.threads, self.verbose = threads, verbose
        self.h: Any = None
        self.n_cols = 0

    def _load(self, tie_break_cost: np.ndarray | None, t_min: float) -> None:
        lp = self.master.h.getLp()
        n = int(lp.num_col_)
        model = self.master.model
        cost = np.zeros(n)
        if tie_break_cost is None:
            cost[model.t_col] = 1.0
        else:
            cost[: len(tie_break_cost)] = tie_break_cost
        lo = np.asarray(lp.col_lower_, dtype=float).copy()
        lo[model.t_col] = t_min
        lp.col_cost_ = cost
        lp.col_lower_ = lo
        lp.sense_ = highs.highspy.ObjSense.kMaximize
        integer = np.zeros(n, dtype=bool)
        integer[np.asarray(self.master.path_cols, dtype=np.int64)] = True
        lp.integrality_ = [highs.highspy.HighsVarType.kInteger if v else highs.highspy.HighsVarType.kContinuous
                           for v in integer]
        h = highs.new_highs(self.verbose)
        highs._set_options(h, verbose=self.verbose, presolve=True, mip_gap=1e-5)
        _set_threads(h, self.threads)
        h.passModel(lp)
        self.h, self.n_cols = h, n

    def solve(self, time_limit_s: float, *, start: np.ndarray | None = None,
              tie_break_cost: np.ndarray | None = None, t_min: float = 0.0) -> highs.HighsResult:
        """Max t (``tie_break_cost`` None) or the tie-break with t ≥ ``t_min``, from the
        integer ``start`` (λ per path column) when given."""
        self._load(tie_break_cost, t_min)
        highs.set_time_limit(self.h, max(time_limit_s, 1.0))  # the object may have run before
        if start is not None:  # only λ is given: HiGHS completes the continuous part by an LP
            idx = np.asarray(self.master.path_cols, dtype=np.int32)[: len(start)]
            self.h.setSolution(len(idx), idx, np.asarray(start, dtype=np.float64))
        return highs.run(self.h, is_mip=True, size=(self.h.getNumRow(), self.n_cols, 0))

    def counts(self, x: np.ndarray) -> np.ndarray:
        """λ (integers) per path column of a MILP solution."""
        return np.rint(x[np.asarray(self.master.path_cols, dtype=np.int64)]).astype(np.int64)


def _counts_from_arcs(master: PathMaster, arcs: np.ndarray) -> np.ndarray:
    """λ per path column of a plan whose every UAV flies a column of the master."""
    column = column_of_uavs(master.path_arcs, arcs)
    if (column < 0).any():
        raise KeyError(f"UAVs {np.flatnonzero(column < 0).tolist()} fly no column of the master")
    return np.bincount(column, minlength=len(master.path_arcs)).astype(np.int64)


def _same_counts(lam: np.ndarray, start: np.ndarray) -> bool:
    """Whether λ per path column equals ``start`` (columns added since: at 0)."""
    n = min(len(lam), len(start))
    return bool(np.all(lam[:n] == start[:n]) and not lam[n:].any() and not start[n:].any())


def _tie_break_cost(master: PathMaster, tie_break: str) -> np.ndarray | None:
    """Stage 2's costs of the master's columns (set by relaxation._stage2_objective)."""
    if tie_break == "none":
        return None
    n = master.h.getNumCol()
    return np.asarray(master.h.getLp().col_cost_, dtype=float)[:n]


# ---------------------------------------------------------------------------------------
# 3. pricing around the incumbent
# ---------------------------------------------------------------------------------------
def _dive_round(master: PathMaster, lam: np.ndarray, time_limit_s: float) -> int:
    """Fix every UAV but one per site to the incumbent's paths (λ_p ≥ its count, less
    one on one path of each site), solve the master LP (eq. 10) and add the paths
    priced for the free UAVs.  Returns the number of columns added."""
    h = master.h
    cols = np.asarray(master.path_cols, dtype=np.int64)
    model = master.model
    n = h.getNumCol()
    lo_saved = np.asarray(h.getLp().col_lower_, dtype=float)[:n].copy()
    cost_saved = np.asarray(h.getLp().col_cost_, dtype=float)[:n].copy()
    lower = np.asarray(lam, dtype=float).copy()
    for i in range(len(master.sites)):
        mine = np.flatnonzero((np.asarray(master.path_site) == i) & (lam > 0))
        if len(mine):
            lower[mine[0]] -= 1.0
    c1 = np.zeros(n)
    c1[model.t_col] = 1.0
    try:
        h.changeColsBounds(len(cols), cols.astype(np.int32), lower, np.full(len(cols), highs._INF))
        h.changeColBounds(model.t_col, 0.0, highs._INF)
        h.changeColsCost(n, np.arange(n, dtype=np.int32), c1)
        highs.set_time_limit(h, max(time_limit_s, 1.0))  # the master's object has run for minutes
        r = highs.run(h, is_mip=False)
        if not r.optimal or r.row_dual is None:
            return 0
        pr = price(master, master.duals(r.row_dual))
        good = [p for p, rc in zip(pr.paths, pr.reduced_cost, strict=True) if rc > 1e-9 * max(abs(r.objective), 1e-12)]
        return master.add_paths(good)
    finally:
        n_now = len(master.path_cols)
        h.changeColsBounds(n_now, np.asarray(master.path_cols, dtype=np.int32), np.zeros(n_now),
                           np.full(n_now, highs._INF))
        h.changeColBounds(model.t_col, float(lo_saved[model.t_col]), highs._INF)
        h.changeColsCost(n, np.arange(n, dtype=np.int32), cost_saved)


# ---------------------------------------------------------------------------------------
# the strategy
# ---------------------------------------------------------------------------------------
def _dive_lps(st: _State, limit_s: float) -> int:
    """How many interior-point master LPs fit in ``limit_s``: each is taken to cost
    :data:`DIVE_LP_MARGIN` x stage 1's last master solve (measured this run)."""
    secs = [float(h["master_seconds"]) for h in _stage1_masters(st)]
    return int(limit_s // (DIVE_LP_MARGIN * secs[-1])) if secs and secs[-1] > 0 else 1


def _lp_dive(master: PathMaster, st: _State, lam: np.ndarray, limit_s: float) -> primal.DiveResult | None:
    """The LP dive of :func:`~pipeline.planning.primal.dive` from the LP's λ within
    ``limit_s``: below :data:`~pipeline.planning.master_lp.MASTER_IPM_MIN_SHARES` shares
    by simplex with probing and pricing (:data:`DIVE_SMALL`), above by the interior point
    one path per site a dive (:data:`DIVE_LARGE`), at most the LPs that fit
    (:func:`_dive_lps`; the dive ends by the largest remainder of its last λ), none (None)
    when not one fits: a dive cut in its first LP gives no plan (waves:0, 600 s: 145 s
    spent that way, the local search's time)."""
    t = time.perf_counter()
    large = len(master.model.s_a) > MASTER_IPM_MIN_SHARES
    kw: dict[str, Any] = dict(DIVE_LARGE if large else DIVE_SMALL)
    if large:
        kw["max_lps"] = min(int(kw["max_lps"]), _dive_lps(st, limit_s))
        if kw["max_lps"] < 1:
            st.history.append({"stage": "lp-dive", "skipped": "no master LP fits", "limit_s": limit_s})
            return None
    dv = primal.dive(master, lam, time_limit_s=limit_s, **kw)
    st.mark("lp_dive", t)
    st.history.append({"stage": "lp-dive", "t": dv.lp_value, "complete": dv.complete, "lps": dv.info["dives"],
                       "paths_added": dv.info["paths_added"], "seconds": dv.info["dive_seconds"]})
    return dv


def _milp_root_fits(master: PathMaster, st: _State, limit_s: float) -> bool:
    """Whether the restricted MILP's root LP (every share open: :func:`_open_every_share`)
    can be solved in ``limit_s``: its seconds are taken to be stage 1's last master
    solve times the shares of the full master over those that master had open (the
    LP's size; measured on the default city's columns: every share 165 s, 8 zones
    (54k shares) 33 s, ratio 5.0 for 4.8x the shares).  A MILP whose root LP is cut
    returns its start: on the default city 63 s for the dive's plan unchanged.  The
    MILP runs only when :data:`MILP_ROOT_MARGIN` x that estimate fits: a root LP just
    solved leaves the branch-and-cut no time to improve on its start (session 13, the
    default city at load 2: estimates 110-129 s, the MILP given 107 s returned the
    dive's plan, its start, as in every city run since session 11).  False is recorded
    in the history."""
    rows = _stage1_masters(st, solved=True)
    if not rows:
        return True
    last = rows[-1]
    n_all = len(master.model.s_a)
    n_open = int(last.get("shares_open", n_all)) or n_all
    need = float(last["master_seconds"]) * n_all / n_open
    st.milp_root_s = need
    if MILP_ROOT_MARGIN * need <= limit_s:
        return True
    st.history.append({"stage": "milp", "skipped": "its root LP does not fit", "need_s": need, "limit_s": limit_s})
    return False


def _open_every_share(master: PathMaster) -> None:
    """Open every share column of the master's pool (none: nothing to do)."""
    if master.pool is not None:
        master.add_shares(np.arange(master.pool.n_shares))


def _integer_plan(
    master: PathMaster, st: _State, first: np.ndarray, *, lp_value: float, tie_break: str, milp_share: float,
    keep_s: float, first_t: float, threads: int | None, verbose: bool, lam: np.ndarray | None = None,
) -> tuple[np.ndarray | None, float, str]:
    """Steps 2-3: (arcs (D, K_cut) or None, the MILP's eq. (10) value, how it ended);
    ``keep_s`` seconds of the planning time are left for the candidates and the local
    search (steps 4-5).  With the LP's path flows ``lam``, first the LP dive
    (:func:`_lp_dive`, :func:`~pipeline.planning.primal.dive`) within ``milp_share`` of
    the budget (less :data:`DIVE_KEEP` of ``keep_s``), over the master's share pool if it
    has one (measured on the default city: an interior-point LP of the pooled master
    57-61 s at load 5, of the master with every share open > 150 s); its plan is the
    incumbent and the MILP's start.  Then every share is opened and the MILP gets what
    the dive left of ``milp_share``.  ``first_t``:
    eq. (10) of the greedy first columns; when it already equals the restricted LP's
    value, no max-t MILP can beat it (MILP ≤ LP) and only the tie-break MILP runs
    (measured on the default city: 215 s of MILP for the greedy's own 0.0790)."""
    milp = RestrictedMILP(master, threads=threads, verbose=verbose)
    tb_cost = _tie_break_cost(master, tie_break)
    best: np.ndarray | None = None
    best_t, how = -1.0, "no integer solution"
    start = _counts_from_arcs(master, first)
    rounds = 0
    if lp_value <= 1e-12:  # the restricted MILP is <= its LP = 0: only the tie-break tells plans apart
        best, best_t, how = first, 0.0, "greedy first columns (LP value 0)"
    elif first_t >= lp_value * (1 - LP_SAME):
        best, best_t, how = first, first_t, "greedy first columns (= the restricted LP's value)"
    run_milp = best is None
    tie_ok = True
    milp_s = milp_share * st.budget  # the dive's and the first MILP's time
    dive_s = min(st.left() - DIVE_KEEP * keep_s - 2.0, milp_s)  # the dive may take from the local search's time
    if run_milp and lam is not None and dive_s > 5.0:
        dv = _lp_dive(master, st, lam, dive_s)
        milp_s -= 0.0 if dv is None else dv.info["dive_seconds"]
        # no LP solved: no better than the rounding
        if dv is not None and dv.arcs is not None and np.isfinite(dv.lp_value):
            best, how = dv.arcs, f"LP dive ({dv.info['dives']} LPs{'' if dv.complete else ', cut: largest remainder'})"
            best_t = dv.lp_value if dv.complete else 0.0  # cut: its eq. (10) is the scorer's to tell
            st.support = dv.lam  # the support swaps follow the LP the plan was rounded from
            start = dv.counts
            tie_ok = dv.complete  # the tie-break MILP keeps t ≥ best_t: only with the plan's own t
    _open_every_share(master)  # the MILP over every share, as without a pool (the dive ran over the pool)
    # the MILP only when the dive left it time (on the default city the dive takes it all)
    run_milp = run_milp and milp_s > 0.05 * milp_share * st.budget
    root_fits = _milp_root_fits(master, st, milp_s if run_milp else st.left() - keep_s)
    run_milp = run_milp and root_fits
    while run_milp and st.left() - keep_s > 5.0:
        t = time.perf_counter()
        limit = min(st.left() - keep_s - 2.0, milp_s if rounds == 0 else 0.1 * st.budget)
        r = milp.solve(limit, start=start)
        t = st.mark("milp", t)
        lam = None if r.x is None else milp.counts(r.x)
        st.history.append({"stage": "milp", "round": rounds, "status": r.status, "objective": r.objective,
                           "dual_bound": r.dual_bound, "columns": len(master.path_cols),
                           "seconds": r.solve_seconds, "root_estimate_s": st.milp_root_s,
                           "start_returned": lam is not None and best is not None and _same_counts(lam, start)})
        if lam is None:
            break
        best, best_t, how = _milp_incumbent(master, r, lam, start, best, best_t, how)
        start = _counts_from_arcs(master, best) if best is not None else lam
        rounds += 1
        if st.left() - keep_s < 0.15 * st.budget or r.status != "Optimal" and rounds > 1:
            break
        added = _dive_round(master, start, min(st.left() - keep_s - 2.0, 0.1 * st.budget))
        st.mark("dive", t)
        st.history.append({"stage": "dive", "round": rounds, "columns_added": added})
        if added == 0:
            break
    if best is not None and tb_cost is not None and tie_ok and root_fits and st.left() - keep_s > 10.0:
        t = time.perf_counter()
        r = milp.solve(min(st.left() - keep_s - 5.0, 0.1 * st.budget), start=_counts_from_arcs(master, best),
                       tie_break_cost=tb_cost, t_min=max(0.0, best_t * (1 - T_KEEP)))
        st.mark("milp_tie_break", t)
        st.history.append({"stage": "milp-tie-break", "status": r.status, "objective": r.objective,
                           "columns": len(master.path_cols), "seconds": r.solve_seconds})
        if r.x is not None:
            arcs = primal.arcs_from_counts(master, milp.counts(r.x))
            if arcs is not None:
                best, how = arcs, how + f" + tie-break {tie_break} ({r.status})"
    return best, best_t, how


def _milp_incumbent(master: PathMaster, r: Any, lam: np.ndarray, start: np.ndarray, best: np.ndarray | None,
                    best_t: float, how: str) -> tuple[np.ndarray | None, float, str]:
    """The incumbent after a restricted MILP solve with integer λ ``lam`` from ``start``:
    its plan when its eq. (10) is higher; the incumbent itself returned (a MILP cut in its
    root returns its start: the default city, 110 s, session 12) keeps its label, with
    the MILP's word on it, and the MILP's value for it."""
    value = float(r.objective)
    if best is not None and _same_counts(lam, start):
        if best_t < value - 1e-9 * max(1.0, abs(best_t)) or r.status == "Optimal":
            how = f"{how}, kept by the restricted MILP ({r.status})"
        return best, max(best_t, value), how
    if value > best_t + 1e-9 * max(1.0, abs(best_t)):
        arcs = primal.arcs_from_counts(master, lam)
        if arcs is not None:
            return arcs, value, f"restricted MILP ({r.status})"
    return best, best_t, how


def paper_rounding_of(instance: Instance, net: Any, payload: tuple[np.ndarray, list[np.ndarray]]
                      ) -> np.ndarray | None:
    """The paper's rounding (:func:`~pipeline.planning.rounding.round_paper`) of path flows
    λ over their paths (``payload``: λ, the paths' arcs), as flights; None if it fails.
    Runs in the background search's thread too: it reads nothing but its arguments."""
    lam, path_arcs = payload
    flow = np.zeros(net.n_arcs)  # x* = Σ_p λ_p·[arc on p] (PathMaster.arc_flow)
    for w, arcs in zip(lam, path_arcs, strict=False):
        if w > 0:
            flow[arcs] += w
    paths = [(float(w), a) for w, a in zip(lam, path_arcs, strict=False) if w > 1e-9]
    try:
        plan, _ = round_paper(instance, net, flow, paths=paths)
    except Exception:  # noqa: BLE001 - any failure of the rounding falls back further
        return None
    return plan_arcs(net, plan)


def _fallback_plan(master: PathMaster, r: Any, first: np.ndarray) -> tuple[np.ndarray, str]:
    """The paper's rounding of the LP's path flows, else the greedy first columns."""
    if r is not None and r.x is not None:
        arcs = paper_rounding_of(master.instance, master.net, (master.path_flows(r.x), master.path_arcs))
        if arcs is not None:
            return arcs, "paper rounding of the LP"
    return first, "greedy first columns"


def _start_background(cut: Instance, net: Any, st: _State, scorer: PlanScorer, lp_share: float) -> None:
    """With two workers or more, the local search of :mod:`pipeline.planning.background_search`
    on the second core until stage 1's share of the budget has passed."""
    if scorer.workers < 2:
        return
    own = PlanScorer(cut, net, secondary=scorer.secondary, threads=scorer.threads, workers=1)
    st.background = BackgroundSearch(own, deadline=st.t0 + lp_share * st.budget,
                                     rounding=lambda payload: paper_rounding_of(cut, net, payload))


def _background_candidate(scorer: PlanScorer, st: _State) -> list[tuple[np.ndarray, str]]:
    """Stop the background search; its best plan as a candidate (its score known, and in
    the scorer's cache: the final allocation starts from its LP), with its report."""
    if st.background is None:
        return []
    t = time.perf_counter()
    got = st.background.finish()
    rep = st.background.report
    st.history.extend(rep.history)
    st.history.append({"stage": "background", **rep.as_dict(), "t": None if got is None else got[1].t,
                       "join_seconds": time.perf_counter() - t})
    st.mark("background_join", t)
    if got is None:
        return []
    arcs, sc, how = got
    st.known[id(arcs)] = sc
    scorer.adopt(arcs, sc)
    return [(arcs, how)]


def _candidates(rounded: tuple[np.ndarray, str] | None, arcs: np.ndarray | None, how: str,
                first: np.ndarray) -> list[tuple[np.ndarray, str]]:
    """The flights the integer phase compares, in scoring order: the paper's rounding of
    the LP's path flows (``rounded``: always, when an LP was solved: the ``relaxed``
    strategy's rule on the same master; :func:`_rounding_first`), the restricted MILP's (if
    any), and the greedy first columns when there is no MILP plan."""
    out: list[tuple[np.ndarray, str]] = []
    if rounded is not None and rounded[0] is not first:
        out.append(rounded)
    if arcs is not None:
        out.append((arcs, how))
    if arcs is None:
        out.append((first, "greedy first columns"))
    return out


def _rounding_first(scorer: PlanScorer, master: PathMaster, r: Any, first: np.ndarray, st: _State
                    ) -> tuple[tuple[np.ndarray, str], dict[int, Score]]:
    """The paper's rounding of the LP's path flows (:func:`_fallback_plan`) and its score,
    computed before the restricted MILP: it depends on the LP only, and scored after the
    MILP its allocation LP was the one cut by the time left under load (default city,
    leximin, 600 s: the rounding's 0.2574 when scored in time, the MILP's 0.0790 kept when
    not; sessions 4-5, loads 3-5).  Returns ((arcs, how), {id(arcs): score})."""
    t = time.perf_counter()
    rounded = _fallback_plan(master, r, first)
    known: dict[int, Score] = {}
    if rounded[0] is not first:
        known[id(rounded[0])] = scorer.score(rounded[0], time_limit_s=max(1.0, st.left()))
        st.history.append({"stage": "rounding-first", "t": known[id(rounded[0])].t,
                           "seconds": time.perf_counter() - t})
    st.mark("candidates", t)
    return rounded, known


def _best_candidate(scorer: PlanScorer, cands: list[tuple[np.ndarray, str]], st: _State,
                    known: dict[int, Score] | None = None) -> tuple[np.ndarray, str, Score]:
    """The candidate with the best score (:func:`~pipeline.planning.local_search.better`:
    fewer structural zeros, then eq. (10), then the build's next criterion); a full tie:
    the MILP's or the LP dive's plan, else the earlier one.  Each candidate costs one allocation LP (the
    city: 16-50 s; late-decay:0 40-60 s) unless ``known`` has its score (by ``id`` of its
    arcs) or it leaves more servable pairs unserved than another candidate (it cannot win:
    no LP, its eq. (10) is 0; the row says ``"skipped: n unserved pairs"``)."""
    t = time.perf_counter()
    known = known or {}
    zeros = [known[id(a)].zeros if id(a) in known else scorer.zeros(a) for a, _ in cands]

    def score(arcs: np.ndarray) -> Score:
        return known[id(arcs)] if id(arcs) in known else scorer.score(arcs, time_limit_s=max(1.0, st.left()))

    order = [i for i in range(len(cands)) if zeros[i] == min(zeros)]  # the first of them leads
    # their LPs side by side (scorer.workers at once); the loop below reads them off the cache
    scorer.score_batch([cands[i][0] for i in order if id(cands[i][0]) not in known], time_limit_s=max(1.0, st.left()))
    row: dict[str, Any] = {"stage": "candidates"}
    row.update({cands[i][1]: f"skipped: {zeros[i]} unserved pairs" for i in range(len(cands)) if i not in order})
    best_i, best = order[0], score(cands[order[0]][0])
    row[cands[best_i][1]] = best.t
    for i in order[1:]:
        sc = score(cands[i][0])
        if sc.ties(best):
            scorer.second(best, time_limit_s=max(1.0, st.left()))
            scorer.second(sc, time_limit_s=max(1.0, st.left()))
        row[cands[i][1]] = sc.t
        # a full tie goes to the MILP's plan or the LP dive's: the dive's λ gives the support
        # swaps their paths (5 UAVs on the default city: the dive's plan tied the paper
        # rounding's, 0.06988, which was kept and got no swaps)
        lp_tie = cands[i][1].startswith(("restricted MILP", "LP dive")) and sc.ties(best) and not better(best, sc)
        if better(sc, best) or lp_tie:
            best_i, best = i, sc
    row["chosen"] = cands[best_i][1]
    st.history.append(row)
    st.mark("candidates", t)
    arcs, how = cands[best_i]
    if not how.startswith("restricted MILP") and any(c[1].startswith("restricted MILP") for c in cands):
        how += " (beat the MILP's plan)"
    return arcs, how, best


def _improve(scorer: PlanScorer, arcs: np.ndarray, how: str, start: Score, st: _State,
             master: PathMaster | None = None, bound: float = float("inf")) -> tuple[np.ndarray, str, dict[str, Any]]:
    """Covering repair while some servable pair is a structural zero, the support swaps
    (:func:`_support_swaps`: onto paths the LP wants more of), then the local search
    (re-plan one UAV against the others) until the planning time is used up; when it ends
    at a local optimum with time left and more than :data:`RESTART_MIN_GAP` below
    ``bound``, restarts from kicked plans (:func:`~pipeline.planning.local_search.restart_search`)."""
    info: dict[str, Any] = {}
    best = start
    if best.zeros > 0:
        t = time.perf_counter()
        fixed, rep = repair_cover(scorer.inst, scorer.net, arcs, deadline=t + max(5.0, 0.5 * st.left()))
        st.mark("repair", t)
        info["repair"] = rep
        st.history.append({"stage": "repair", **rep})
        if rep["moves"]:  # fewer structural zeros wins even if this LP is cut (better(): zeros first)
            sc = scorer.score(fixed, time_limit_s=max(1.0, st.left()))
            if better(sc, best):
                arcs, best, how = fixed, sc, how + f" + cover repair ({rep['zeros_before']} -> {rep['zeros_after']} "\
                    "unserved pairs)"
    arcs, best, how = _thin_repair(scorer, arcs, best, how, st)  # also when the candidate came repaired (_repaired)
    arcs, best, how = _support_swaps(scorer, arcs, best, how, st, master, info)
    t = time.perf_counter()
    deadline = st.t0 + st.budget - st.reserve
    # a move costs about one LP of these flights; two are asked for when the allocation
    # could use what is left (its levels), one when it reads its first level off the start
    # (late-decay:1, session 11: 233 s left, a 119 s LP, no move tried, the allocation's
    # saturation test then cut after 161 s)
    if deadline - t > (1.0 if st.start_only else 2.0) * max(best.seconds, 0.5):
        arcs, srep = local_search(scorer, arcs, deadline=deadline, start=best)
        st.history.extend(srep.history)
        info["local_search"] = srep.as_dict()
        if srep.accepted:
            how += f" + local search ({srep.accepted} of {srep.tried} moves kept)"
        best = srep.best
        if srep.stale and np.isfinite(bound) and bound > 0 and 1.0 - best.t / bound > RESTART_MIN_GAP:
            arcs, best, rinfo = restart_search(scorer, arcs, best, deadline=deadline)
            info["restarts"] = rinfo
            st.history.append({"stage": "restarts", **rinfo, "t": best.t})
            if rinfo["kept"]:
                how += f" + restarts ({rinfo['kept']} of {rinfo['restarts']} kept)"
        if srep.stale:  # the restarts end after RESTARTS_FRUITLESS in a row: the rest to the MILP
            arcs, best, how, bound = _full_milp(scorer, arcs, best, how, st, info, bound=bound, deadline=deadline)
    st.mark("local_search", t)
    return arcs, how, info


def _full_milp(scorer: PlanScorer, arcs: np.ndarray, best: Score, how: str, st: _State, info: dict[str, Any], *,
               bound: float, deadline: float) -> tuple[np.ndarray, Score, str, float]:
    """Where the whole problem's flow MILP is small (:func:`~pipeline.planning.full_milp.fits`)
    and the plan is more than :data:`RESTART_MIN_GAP` below ``bound``: the MILP from the
    plan until ``deadline``; its plan is kept when it scores better, its dual bound (valid
    for every plan) replaces a higher ``bound``.  It runs after the restarts, with the
    time they leave: measured on three 40-area instances (K = 24, D = 4; 60 s budgets,
    docs/benchmarks.md "The integrality gap, measured"), the MILP first with all the time
    or half of it never scored higher than after the restarts, and lower on two."""
    left = deadline - time.perf_counter()
    far = not np.isfinite(bound) or (bound > 0 and 1.0 - best.t / bound > RESTART_MIN_GAP)
    if not far or left < FULL_MILP_MIN_S or not full_milp.fits(scorer.inst, scorer.net):
        return arcs, best, how, bound
    t = time.perf_counter()
    fm = full_milp.solve_full_milp(scorer.inst, scorer.net, arcs, time_limit_s=left,
                                   threads=scorer.threads)
    st.mark("full_milp", t)
    row: dict[str, Any] = {"stage": "full-milp", **fm.as_dict(), "kept": False}
    if fm.arcs is not None:
        sc = scorer.score(fm.arcs, time_limit_s=max(1.0, deadline - time.perf_counter()))
        if better(sc, best):
            arcs, best, row["kept"] = fm.arcs, sc, True
            how += f" + the flow MILP ({fm.status})"
    if np.isfinite(fm.dual_bound):  # never below a feasible plan's value
        milp_bound = max(fm.dual_bound, best.t)
        bound = milp_bound if not np.isfinite(bound) else min(bound, milp_bound)
    row["bound"] = bound
    info["full_milp"] = row
    st.history.append(row)
    return arcs, best, how, bound


#: :func:`_full_milp` runs with at least this many seconds left to the search's deadline
FULL_MILP_MIN_S = 2.0

#: the local search restarts from kicked plans (:func:`_improve`) only while its plan is more
#: than this far below the bound (San Francisco's 0.26 % keeps its time for the leximin levels)
RESTART_MIN_GAP = 0.05


def swap_deadline(now: float, end: float, move_s: float) -> float:
    """When the support swaps stop: after :data:`SWAP_SHARE` of the time to ``end``, and
    :data:`LS_KEEP_MOVES` moves of ``move_s`` seconds (one scorer LP) before ``end``, so that
    the local search can still run (it needs two: :func:`_improve`)."""
    return min(now + SWAP_SHARE * (end - now), end - LS_KEEP_MOVES * max(move_s, 0.5))


def _support_swaps(scorer: PlanScorer, arcs: np.ndarray, best: Score, how: str, st: _State,
                   master: PathMaster | None, info: dict[str, Any]) -> tuple[np.ndarray, Score, str]:
    """The support swaps of :mod:`pipeline.planning.support_swaps` by the LP the plan was
    rounded from (:attr:`_State.support`) for :data:`SWAP_SHARE` of the time left (when
    two of its LPs fit in it); only for the LP dive's plan, the largest remainder of that
    λ (the restricted MILP's plan and the repaired roundings are no rounding of it:
    measured, San Francisco's MILP plan 1 of 127 and 0 of 63 swaps kept; ``waves:0``'s
    repaired paper rounding 0 of 2 in 186 s, the local search's time)."""
    if master is None or st.support is None or not how.startswith("LP dive"):
        return arcs, best, how
    t = time.perf_counter()
    deadline = swap_deadline(t, st.t0 + st.budget - st.reserve, best.seconds)
    if deadline - t <= 2.0 * max(best.seconds, 0.5):
        return arcs, best, how
    n = len(master.path_arcs)
    lam = np.r_[st.support, np.zeros(max(0, n - len(st.support)))][:n]
    arcs, best, rep = support_swap_search(scorer, arcs, lam=lam, path_arcs=master.path_arcs,
                                          path_site=np.asarray(master.path_site, dtype=np.int64),
                                          deadline=deadline, start=best)
    st.history.extend(rep.history)
    info["support_swaps"] = rep.as_dict()
    if rep.accepted:
        how += f" + support swaps ({rep.accepted} of {rep.tried} kept)"
    st.mark("support_swaps", t)
    return arcs, best, how


#: :func:`_thin_repair`: the covering repair's levels (pairs served on < m steps of their
#: window, m ≤ THIN_STEPS).  Measured on waves:0's saved master (one thread, load 3): the
#: paper rounding, repaired to no unserved pair, 0.0530; with 3 levels 0.2902 (11.6 s of
#: repair), 6 levels 0.2787, 10 levels 0.2583
THIN_STEPS = 3


def _thin_repair(scorer: PlanScorer, arcs: np.ndarray, best: Score, how: str, st: _State
                 ) -> tuple[np.ndarray, Score, str]:
    """The covering repair's thin levels (:data:`THIN_STEPS`) after the zeros are gone:
    a candidate scored by one LP, kept only when better (:func:`~pipeline.planning.local_search.better`)."""
    if best.zeros > 0 or st.left() < 2.0 * max(best.seconds, 0.5):
        return arcs, best, how
    t = time.perf_counter()
    fixed, rep = repair_cover(scorer.inst, scorer.net, arcs, deadline=t + max(5.0, 0.2 * st.left()),
                              thin_steps=THIN_STEPS)
    st.history.append({"stage": "thin-repair", **rep})
    if rep["moves"]:
        sc = scorer.score(fixed, time_limit_s=max(1.0, st.left()))
        st.history[-1].update({"t": sc.t, "before_t": best.t})
        if better(sc, best):
            arcs, best, how = fixed, sc, how + f" + thin-cover repair ({rep['moves']} moves)"
    st.mark("repair", t)
    return arcs, best, how


def _floor_candidate(scorer: PlanScorer, floor: StayFloor, st: _State) -> tuple[np.ndarray, str] | None:
    """The stay flights as a candidate (:mod:`pipeline.planning.stay_floor`), their score
    known from the floor's shares (no second LP; the eq. (10) LP's value when it solved,
    else the per-step shares' value, at most the LP's: a feasible value of these flights),
    or None if they leave the cut network."""
    if floor.arcs is None:
        return None
    zeros = scorer.zeros(floor.arcs)
    has_shares = floor.optimal or "equal split" not in str(floor.result.status)
    t = (floor.objective if zeros == 0 else 0.0) if has_shares else -np.inf
    st.known[id(floor.arcs)] = Score(zeros=zeros, t=t, seconds=floor.seconds,
                                     cap=np.minimum(1.0, cover_of(scorer.net, floor.arcs).astype(float)))
    return floor.arcs, "stay plan"


def _stay_columns(master: PathMaster, net: Any, arcs: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """The stay flights as (site index, arcs) columns: UAV d's from its start site."""
    site = {int(z): i for i, z in enumerate(master.sites)}
    return [(site[int(net.start_zone[d])], arcs[d]) for d in range(len(arcs))]


def _add_stay_columns(master: PathMaster, net: Any, arcs: np.ndarray | None) -> int:
    """The stay flights (one path per UAV, every UAV hovering at its start site) as path
    columns of the master, their (k,z)'s shares open: the restricted LP is then at least
    the stay plan's eq. (10) LP from the first solve (the master holds its flights at
    λ = 1), and the duals w price the pairs the stay plan leaves worst served.  Measured
    on four 30-area instances (``tests/test_optimized_floor.py``'s MID, seeds 0-3): the
    first LP over the greedy and phase-1 columns was 0.211, 0.319, 0.179, 0.138 against
    the floor's 0.313, 0.469, 0.221, 0.336; on ``late-decay:0`` at 600 s the master after
    2 rounds was 0.031 against the floor's 0.0415.  Returns the columns added."""
    if arcs is None:
        return 0
    n = master.add_paths(_stay_columns(master, net, arcs))
    master.open_covered_shares(list(arcs))
    return n


def _short_limit(st: _State, floor: StayFloor) -> bool:
    """True when the planning time left (the allocation's reserve excluded) cannot hold
    :data:`SEARCH_MIN_LPS` allocation LPs of the stay plan's size (its floor LP, measured
    in this run): no room for a master solve, the candidates' LPs and the allocation."""
    return st.left() < SEARCH_MIN_LPS * max(floor.seconds, 0.01)


def _search(master: PathMaster, scorer: PlanScorer, st: _State, first: np.ndarray, *, lp_share: float,
            milp_share: float, search_share: float, alpha_share: float, tie_break: str, threads: int | None,
            verbose: bool, spread_share: float = 0.0, polish_share: float = 0.0, open_zones: int | None = None
            ) -> tuple[Any, float, bool, np.ndarray | None, float, str, tuple[np.ndarray, str] | None]:
    """Steps 1-3 (module docstring): the bound, the rounding of the LP, the restricted
    MILP.  Returns (stage 1's master result, bound, converged, the MILP's arcs, its value,
    how, the rounding)."""
    r, bound, converged = _lp_bound(master, st, lp_share=lp_share, tie_break=tie_break, alpha_share=alpha_share,
                                    spread_share=spread_share, polish_share=polish_share, open_zones=open_zones)
    lp_value = float(r.objective) if r is not None and r.x is not None else float("inf")
    first_t = -np.inf  # unscored: the MILP is not skipped on the greedy's account
    if master.pool is None:  # a master small enough for all its shares: one scoring LP is cheap
        t = time.perf_counter()
        first_t = scorer.score(first, time_limit_s=max(1.0, st.left())).t
        st.need_allocation(scorer.max_lp_seconds)
        st.mark("candidates", t)
    # with a share pool (above 60k shares) the greedy first columns are not scored here:
    # on the default city their LP took 75 s of the 600 s for 0.079 (the LP's 0.33), the
    # time the LP dive needed (docs/benchmarks.md "Integer plans near the LP"); they stay
    # a candidate when there is no dive or MILP plan, and the stay floor's LP has sized
    # the allocation's reserve already
    rounded, known = _rounding_first(scorer, master, r, first, st)
    st.known.update(known)
    lr_zeros = _remainder_zeros(master, scorer, r, st) if _sparse_cover(master, known) else None
    if _sparse_cover(master, known, lr_zeros):  # the repairs and the local search get the integer phase's time
        st.history.append({"stage": "integer-phase", "skipped": "the rounding leaves servable pairs unserved"})
        return r, bound, converged, None, -1.0, "integer phase skipped (sparse cover)", _repaired(scorer, rounded, st)
    arcs, milp_t, how = _integer_plan(master, st, first, lp_value=lp_value, first_t=first_t,
                                      tie_break=tie_break if r is not None else "none",
                                      milp_share=milp_share, keep_s=search_share * st.budget, threads=threads,
                                      verbose=verbose,
                                      lam=master.path_flows(r.x) if r is not None and r.x is not None else None)
    return r, bound, converged, arcs, milp_t, how, rounded


def _repaired(scorer: PlanScorer, rounded: tuple[np.ndarray, str], st: _State) -> tuple[np.ndarray, str]:
    """The rounding with its unserved pairs covered (:func:`~pipeline.planning.local_search.repair_cover`,
    no LP) as the candidate in its place, so that the candidates compare it, not the
    unrepaired rounding, against the greedy first columns (which serve every pair and
    so always beat a rounding with a structural zero).  Measured on the default city
    (600 s, main c064b71, load 2.4-3.3): the rounding left a pair unserved, the greedy
    columns (0.0790) were chosen over it and 11 local-search moves took them to 0.2649,
    where the LP dive's plans had scored 0.29-0.31."""
    arcs, how = rounded
    t = time.perf_counter()
    fixed, rep = repair_cover(scorer.inst, scorer.net, arcs, deadline=t + max(5.0, 0.1 * st.left()))
    st.history.append({"stage": "repair", "of": how, **rep})
    st.mark("repair", t)
    if not rep["moves"]:
        return rounded
    return fixed, f"{how} + cover repair ({rep['zeros_before']} -> {rep['zeros_after']} unserved pairs)"


def _remainder_zeros(master: PathMaster, scorer: PlanScorer, r: Any, st: _State) -> int | None:
    """The servable pairs the largest remainder of the LP's λ leaves unserved (what the
    LP dive ends by; no LP: :meth:`~pipeline.planning.local_search.PlanScorer.zeros`), or
    None without an LP solution; recorded in the history."""
    if r is None or r.x is None:
        return None
    arcs = primal.arcs_from_counts(master, primal.largest_remainder(master, master.path_flows(r.x)))
    if arcs is None:
        return None
    zeros = scorer.zeros(arcs)
    st.history.append({"stage": "largest-remainder", "zeros": zeros})
    return zeros


def _sparse_cover(master: PathMaster, known: dict[int, Score], remainder_zeros: int | None = None) -> bool:
    """True on a master above :data:`~pipeline.planning.master_lp.MASTER_IPM_MIN_SHARES`
    shares whose LP's paper rounding leaves servable pairs without any covered zone in
    their window (``known``: its score): there the LP dive and the restricted MILP are
    skipped for the covering repairs and the local search.  Measured on waves:0 (600 s,
    session 7): the dive's 139 s (2 LPs, cut) gave a plan with 21 unserved pairs, repaired
    to 0.2288 with no time left for the local search; on the saved waves:0 master the
    repaired paper rounding, largest remainder and 1-LP dive all scored 0.0530 (one pair at
    the minimum, served on 1 step of its window), the thin repair took the paper rounding
    to 0.2902 and 88 s of local search to 0.3421.  On the default city the rounding
    serves every pair and the dive is kept (0.2910 vs 0.2509).  Not when the largest
    remainder of the same λ serves every pair (``remainder_zeros`` 0): the dive ends by it.
    Measured on the default city (session 13, 600 s, load 2): once the paper rounding left
    6 of 3,930 pairs unserved, the integer phase was skipped, and the repaired rounding with
    216 s of local search (9 of 40 moves) ended at 0.3055 (gap 10.2 %), where the dive's
    plans had been 0.3157-0.3256 before any move."""
    if len(master.model.s_a) <= MASTER_IPM_MIN_SHARES or remainder_zeros == 0:
        return False
    return any(sc.zeros > 0 for sc in known.values())


def _keep_scored(instance: Instance, scorer: PlanScorer, arcs: np.ndarray | None, alloc: Any, how: str,
                 objective: Any) -> tuple[Any, str]:
    """The final allocation's result, or, when it fell back (its first LP cut by the time
    limit: :func:`~pipeline.planning.stay_floor.fell_back`), the scorer's eq. (10) shares
    of the same flights if they score higher (the candidates and the local search solved
    that LP already).  Measured on ``late-decay:0`` at 600 s (main dea853a, load 2): the
    paper rounding scored 0.1690, the final allocation's first leximin level did not
    finish in its 123 s (equal split: 0.0153), and the stay plan's 0.0415 was returned.
    ``alpha-fair`` keeps its own result (the scorer's shares are not chosen for it)."""
    if arcs is None or getattr(objective, "name", "paper") == "alpha-fair" or not fell_back(alloc):
        return alloc, how
    sc = scorer.known(arcs)
    if sc is None or sc.x is None or sc.lp is None or sc.zeros:
        return alloc, how
    lp: Any = sc.lp
    res = eq10_result(instance, lp.shares(sc.x), objective, status="the scorer's eq. (10) LP of the flights",
                      optimal=True, seconds=sc.seconds, size=lp.size, rule="the scorer's eq. (10) LP")
    if res.objective <= float(alloc.objective) + SAME * max(abs(res.objective), 1e-12):
        return alloc, how
    return res, (f"{how}; the final allocation fell back ({alloc.status}: {float(alloc.objective):.6g}), "
                 f"the scorer's eq. (10) shares kept ({res.objective:.6g})")


def _keep_floor(instance: Instance, plan: Plan, alloc: Any, floor: StayFloor, how: str, objective: Any
                ) -> tuple[Plan, Any, str]:
    """The final allocation's result, or the stay floor's when that is strictly better
    (:func:`~pipeline.planning.stay_floor.floor_is_better`: eq. (10), then the build's
    next criterion), e.g. when the time limit cut the final allocation's first LP."""
    if not floor_is_better(instance, floor, alloc, getattr(objective, "name", "paper")):
        return plan, alloc, how
    how = (f"stay plan (the floor): the final allocation of {how} gave {float(alloc.objective):.6g} "
           f"({alloc.status}), below the stay plan's {floor.objective:.6g} (eq. (10) LP)")
    return floor.plan, floor.result, how


def plan_optimized(
    instance: Instance,
    *,
    objective: Any = None,
    time_limit_s: float | None = 600.0,
    lp_share: float = 0.45,
    milp_share: float = 0.25,
    alloc_share: float = 0.2,
    search_share: float = 0.15,
    alpha_share: float = 0.05,
    spread_share: float = 0.15,
    polish_share: float = 0.1,
    open_zones: int | None = SPREAD_ZONES,
    share_pool: SharePoolArg = "auto",
    threads: int | None = None,
    workers: int | str | None = "auto",
    verbose: bool = False,
) -> PlanResult:
    """Our planner (module docstring) for the build's ``objective`` (default: the
    paper's lexicographic allocation); ``time_limit_s`` covers everything, the
    allocation included (``alloc_share`` of it is held back for the allocation: 134 s
    measured at full size on a loaded machine).  ``alpha_share``: that share of the
    budget, taken from stage 1's, for the best α at stage 1's w when stage 1 has not
    converged (:func:`_alpha_bound`; 0: none).  ``spread_share``: with a share pool, that
    share of the budget, also taken from stage 1's, for one solve of stage 1's paths with
    more shares open (:data:`~pipeline.planning.spread_duals.SPREAD_ZONES`), whose spread
    pair duals are the α bound's first w (:func:`_spread_bound`; measured on the default
    city's columns: U* 0.36-0.39 where stage 1's own w gave 0.74); only with ``open_zones``
    None.  ``polish_share``: at most that share of the budget for the bound's polish, after
    stage 1 (:func:`_polish_bound`) and, with two workers, in a thread during the final
    allocation (whose reserve is then taken off the first part); 0: no polish.
    Measured on ``waves:1``, ``late-decay:1``, the city and D = 50: docs/benchmarks.md
    "The bound polished".  ``open_zones`` (default :data:`~pipeline.planning.spread_duals.SPREAD_ZONES`):
    with a pool, stage 1 runs with that many best covered zones of every pair open
    (:func:`_open_zones`) and its time includes ``spread_share``.  ``share_pool`` (default ``"auto"``: a pool
    above 60k share columns; None: every share open): the column generation's master
    passes HiGHS only a pool of share columns and prices the rest
    (:class:`~pipeline.planning.master_lp.MasterLP`); the integer phase opens every share
    again, so its MILP and candidates are scored over the same LP as without a pool.
    Measured at 600 s, leximin (docs/benchmarks.md, session 5): San Francisco with the
    pool converged stage 1 (bound 19.2293, plan 19.1769, gap 0.27 %, was 1.2 %); the
    default city 0.2843 (was 0.2574; LP value 0.314).
    The floor (issue 19, :mod:`pipeline.planning.stay_floor`): the stay plan's eq. (10)
    LP is solved first; its flights are always a candidate, its LP's seconds size the
    allocation's reserve, a limit that cannot hold :data:`SEARCH_MIN_LPS` such LPs skips
    steps 1-3 (the bound is then :func:`~pipeline.planning.stay_floor.floor_bound`), and
    the result is never below the stay plan's (``report["integer_plan"]`` says when the
    stay plan was returned).
    ``threads``: HiGHS threads (benchmarks: 1).  ``workers`` (default ``"auto"``: 2 on a
    machine with 2 cores or more, :func:`~pipeline.planning.workers.resolve_workers`):
    how many flights the integer phase scores at once (the candidates, the support swaps,
    the local search: one allocation LP each, in threads)."""
    t0 = time.perf_counter()
    budget = 600.0 if time_limit_s is None else float(time_limit_s)
    st = _State(t0=t0, budget=budget, reserve=alloc_share * budget)
    # the flights are searched alike for every objective (eq. 10, then the throughput
    # tie-break of the column generation's stage 2 and of the MILP), so that a leximin run
    # has the paper run's candidates; only the scorer's next criterion differs: leximin
    # breaks ties by the leximin vector itself (issue 18: the leximin plan must dominate
    # the paper-objective plan; measured on SF, a worst-share search lost at rank 0)
    tie_break = "throughput"
    secondary = "leximin" if getattr(objective, "name", None) == "leximin" else "throughput"
    # the floor first (before the network and the master: at a short limit no master is built)
    floor = stay_floor(instance, objective=objective, threads=threads,
                       time_limit_s=max(FLOOR_MIN_S, st.total_left() - ALLOC_OVERHEAD_S),
                       lp_limit_s=max(FLOOR_MIN_S, FLOOR_LP_SHARE * budget))
    st.history.append({"stage": "floor", "t": floor.objective, "status": floor.result.status, "seconds": floor.seconds,
                       "shares": int(floor.result.size.get("share_vars", 0))})
    t = st.mark("stay_floor", t0)
    cut, K_cut = cut_horizon(instance)
    st.start_allocation(objective, K_cut, instance)
    net = build_network(cut, start_zone=start_sites(instance), horizon_steps=instance.steps)
    floor.arcs = stay_arcs(floor.plan, net)
    st.floor = floor
    st.mark("network", t)
    st.need_allocation(floor.seconds)
    scorer = PlanScorer(cut, net, secondary=secondary, threads=threads, workers=workers)
    st.polish_thread = scorer.workers >= 2 and polish_share > 0
    st.polish_rest = polish_share > 0
    stay_cand = _floor_candidate(scorer, floor, st)
    short = bool(cut.servable().any()) and stay_cand is not None and _short_limit(st, floor)
    master: PathMaster | None = None
    first: np.ndarray | None = None
    if not short:
        t = time.perf_counter()
        built, first_paths = build_master(cut, net, "path", verbose=verbose, share_pool=share_pool)
        assert isinstance(built, PathMaster)
        master = built
        _set_threads(master.h, threads)
        first = np.asarray([a for _, a in first_paths])  # (D, K_cut): UAV d's greedy flight
        st.history.append({"stage": "stay-columns", "paths": _add_stay_columns(master, net, floor.arcs)})
        st.mark("build", t)
        if cut.servable().any():
            _start_background(cut, net, st, scorer, lp_share)
    r: Any = None
    rounded: tuple[np.ndarray, str] | None = None
    arcs: np.ndarray | None = None
    if short:
        bound, converged, milp_t = floor_bound(cut, net, floor.w), False, -1.0
        how = (f"short limit: the master is not built, steps 1-3 skipped ({st.left():.1f} s left < "
               f"{SEARCH_MIN_LPS:g} x the stay plan's {floor.seconds:.1f} s LP)")
        st.history.append({"stage": "short-limit", "bound": bound, "left_s": st.left()})
    elif cut.servable().any():
        assert master is not None and first is not None
        try:
            r, bound, converged, arcs, milp_t, how, rounded = _search(
                master, scorer, st, first, lp_share=lp_share, milp_share=milp_share, search_share=search_share,
                alpha_share=alpha_share, tie_break=tie_break, threads=threads, verbose=verbose,
                spread_share=spread_share, polish_share=polish_share, open_zones=open_zones)
        except BaseException:
            if st.background is not None:  # no thread outlives a failed run
                st.background.cancel()
            raise
    else:  # eq. (10) over no pair is 0 by convention: any plan is optimal
        bound, converged, milp_t, how = 0.0, True, 0.0, "nothing servable"
    search: dict[str, Any] = {}
    if cut.servable().any():
        # the paper's rounding of the LP is always a candidate (measured on the default
        # city: the restricted MILP's plan scored 0.079 where relaxed's rounding scored 0.127;
        # on late-wave instances the MILP's plan left a servable pair at 0), and so are the
        # stay flights (the floor); then the covering repair and the local search improve the best
        cands = [] if first is None else _candidates(rounded, arcs, how, first)
        cands += [stay_cand] if stay_cand is not None else []
        cands += _background_candidate(scorer, st)
        arcs, how_best, start = _best_candidate(scorer, cands, st, st.known)
        how = f"{how_best} ({how})" if short else how_best
        st.need_allocation(scorer.max_lp_seconds)
        arcs, how, search = _improve(scorer, arcs, how, start, st, master, bound=bound)
        if "full_milp" in search:  # the whole problem's MILP bound (never above the one given)
            bound = float(search["full_milp"]["bound"])
        search["scorer"] = {"workers": scorer.workers, "batches": scorer.batches, "evaluations": scorer.evaluations,
                            "lp_seconds": scorer.lp_seconds, "max_lp_seconds": scorer.max_lp_seconds,
                            "skipped_zeros": scorer.skipped, "skipped_ceiling": scorer.bounded}
    if arcs is None:
        assert master is not None and first is not None  # not short: nothing servable
        arcs, how = _fallback_plan(master, r, first)
    is_stay = stay_cand is not None and arcs is stay_cand[0]
    plan = floor.plan if is_stay else tail_plan(instance, plan_from_arcs(net, arcs))
    t = time.perf_counter()
    known = None if is_stay else scorer.known(arcs)
    t_plan = -np.inf if known is None else float(known.t)
    polish = None if master is None else _start_polish(cut, net, st, bound, t_plan)
    try:
        alloc = final_allocation(instance, plan, objective, time_limit_s=max(1.0, st.total_left()),
                                 start=None if known is None else known.start())
    finally:
        bound = _finish_polish(polish, st, bound)
    st.mark("allocation", t)
    if not is_stay:
        alloc, how = _keep_scored(instance, scorer, arcs, alloc, how, objective)
    plan, alloc, how = _keep_floor(instance, plan, alloc, floor, how, objective)
    if master is not None and len(getattr(alloc, "levels", None) or []) <= 1:  # no level bound wants the rest
        bound = _polish_rest(cut, net, st, bound, float(alloc.objective))
    t = time.perf_counter()  # a certified bound for every leximin level, with the time left
    levels = certify_levels(cut, net, alloc, level1_bound=bound, time_limit_s=st.total_left(), master=master, plan=plan)
    st.mark("level_bounds", t)
    size: dict[str, Any] = {"steps_cut": K_cut, "arcs": net.n_arcs, "states": net.n_states,
                            "share_vars": int(floor.result.size.get("share_vars", 0)),
                            "servable_pairs": int(cut.servable().sum()), "path_columns": 0}  # no master built
    if master is not None:
        size.update({"share_vars": int(len(master.model.s_a)), "servable_pairs": int(master.model.servable_pairs),
                     "path_columns": len(master.path_arcs)})
    return _result(instance, plan, alloc, st, bound=bound, converged=converged, how=how, milp_t=milp_t,
                   search={**search, "workers": scorer.workers}, levels=levels,
                   lp_value=float(r.objective) if r is not None and r.x is not None else float("nan"),
                   floor={"objective": floor.objective, "optimal": floor.optimal, "seconds": floor.seconds,
                          "short_limit": short, "returned": how.startswith("stay plan (the floor)")},
                   size=size)


def _result(instance: Instance, plan: Plan, alloc: Any, st: _State, *, bound: float, converged: bool, how: str,
            milp_t: float, lp_value: float, size: dict[str, Any], search: dict[str, Any],
            floor: dict[str, Any] | None = None, levels: list[dict[str, Any]] | None = None) -> PlanResult:
    """The :class:`PlanResult`: bound, gap, levels (``levels``: with their bounds and gaps,
    :func:`~pipeline.planning.level_bounds.certify_levels`), the method's history."""
    obj = float(alloc.objective)
    if np.isfinite(bound):
        ub, reason = max(bound, obj), ""
        gap = relative_gap(obj, ub)
    else:
        ub, gap = float("nan"), float("nan")
        reason = "column generation gave no master duals within the time limit: no certified bound"
    if levels is None:
        levels = certify_levels(instance, None, alloc, level1_bound=ub, time_limit_s=0.0)
    status = "Optimal" if np.isfinite(gap) and gap <= 1e-6 else ("Gap target met" if gap <= 0.05 else "Feasible")
    return PlanResult(
        plan=plan, allocation=alloc.allocation, objective=obj, upper_bound=ub, gap=gap,
        solve_seconds=time.perf_counter() - st.t0, status=status,
        proven_optimal=bool(np.isfinite(gap) and gap <= 1e-6),
        total_throughput_mbps=float(getattr(alloc, "total_throughput_mbps", float("nan"))),
        levels=levels, bound_reason=reason,
        report={"method": "optimized-cg-milp", "integer_plan": how, "lp_value": lp_value, "lp_bound": bound,
                "lp_converged": converged, "milp_value": milp_t, "floor": floor or {},
                **search, "seconds": dict(st.seconds), "size": size,
                "history": st.history, "allocation_seconds": float(getattr(alloc, "solve_seconds", 0.0)),
                # the final allocation's start from the scorer's LP of the same flights (None: none given)
                "allocation_start": getattr(alloc, "info", {}).get("start"),
                "allocation_status": str(getattr(alloc, "status", ""))},
    )


__all__ = ["RestrictedMILP", "plan_optimized"]
