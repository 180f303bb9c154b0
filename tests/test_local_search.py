"""The integer phase of ``optimized`` (issue 19): structural zeros by hand, the score's
order, the covering repair on a wave instance, and the local search (never lower, every
kept move feasible, within the exact optimum)."""

from __future__ import annotations

import itertools
import time

import leximin_check as lc
import numpy as np
import pytest
from instances import (
    WAVES_SMALL,
    checker_problems,
    contract_violations,
    eq10,
    grounded,
    reference_objective,
    scorer_setup,
    small,
)

from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.exact import plan_exact
from pipeline.planning.instance import Instance
from pipeline.planning.local_search import (
    PlanScorer,
    Score,
    better,
    cover_of,
    lex_better,
    lex_prefix,
    local_search,
    repair_cover,
    reroute,
    structural_zeros,
    thin_pairs,
    window_cover_steps,
)
from pipeline.planning.network import build_network
from pipeline.planning.optimized import plan_optimized
from pipeline.planning.random_instance import evacuation_waves
from pipeline.planning.relaxation import PathMaster, _initial_paths, cut_horizon
from pipeline.planning.rounding import plan_from_arcs, tail_plan
from pipeline.planning.start import start_sites

setup = scorer_setup


def test_structural_zeros_by_hand():
    """Zones 0 (site) - 1 - 2 in a line, B = 4, H = 1, K = 4.  e = (0, 1, 2); zone 2 is
    not usable (2·2 + 1 > 4), so area 1 (T > 0 at zone 2 only) is not servable; area 0
    (T > 0 at zone 1) is servable from step e(1) = 1: pairs (0,1), (0,2), (0,3).
    Covering zone 1 at step 1 only serves (0,1): (0,2) and (0,3) are structural zeros."""
    T = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    links = np.array([[0, 1], [1, 0], [1, 2], [2, 1]], dtype=np.int32)
    inst = Instance(T_mbps=T, N=np.ones((2, 4)), is_recharge=np.array([True, False, False]), links=links,
                    drones=1, battery_steps=4, window_steps=1)
    np.testing.assert_array_equal(inst.servable(), [[False, True, True, True], [False] * 4])
    covered = np.zeros((4, 3), dtype=int)
    covered[1, 1] = 1
    np.testing.assert_array_equal(structural_zeros(inst, covered), [[False, False, True, True], [False] * 4])
    covered[2, 0] = 1  # zone 0 has T(0,0) = 0: no help
    assert structural_zeros(inst, covered).sum() == 2
    covered[3, 1] = 1
    assert structural_zeros(inst, covered).sum() == 1  # (0,2) left
    # with H = 2, (0,2)'s window {1,2} holds the covered step 1: no zero left
    inst2 = Instance(T_mbps=T, N=np.ones((2, 4)), is_recharge=inst.is_recharge, links=links, drones=1,
                     battery_steps=4, window_steps=2)
    assert structural_zeros(inst2, covered).sum() == 0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_no_structural_zero_exactly_when_eq10_is_positive(seed):
    """eq. (10) > 0 on fixed flights iff no servable pair is a structural zero."""
    inst = small(seed)
    cut, net, first = setup(inst)
    for arcs in (first, grounded(net, cut)):
        zeros = int(structural_zeros(cut, cover_of(net, arcs)).sum())
        assert (zeros == 0) == (eq10(inst, net, arcs) > 1e-12)


def test_better_orders_by_zeros_then_eq10_then_the_secondary():
    assert better(Score(zeros=0, t=0.0), Score(zeros=1, t=0.0))
    assert not better(Score(zeros=1, t=5.0), Score(zeros=0, t=0.1))
    assert better(Score(zeros=0, t=0.2), Score(zeros=0, t=0.1, second=9.0))
    assert not better(Score(zeros=0, t=0.1 * (1 + 1e-8), second=0.0), Score(zeros=0, t=0.1, second=1.0))
    assert better(Score(zeros=0, t=0.1, second=2.0), Score(zeros=0, t=0.1 * (1 + 1e-8), second=1.0))
    assert not better(Score(zeros=0, t=0.1), Score(zeros=0, t=0.1))  # unknown secondary: a tie is no gain


class RecordingScorer(PlanScorer):
    """Keeps every scored plan, in order."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.scored: list[np.ndarray] = []

    def score(self, arcs, **kw):
        self.scored.append(arcs.copy())
        return super().score(arcs, **kw)

    def screen(self, arcs, beat):  # a move judged without its LP is in the history too
        sc = super().screen(arcs, beat)
        if sc is not None:
            self.scored.append(arcs.copy())
        return sc


@pytest.mark.parametrize(("seed", "ranked"), [(0, False), (1, False), (2, True), (4, False), (4, True)])
def test_local_search_never_lowers_eq10_and_every_kept_move_is_a_feasible_plan(seed, ranked):
    inst = small(seed, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5)
    cut, net, _ = setup(inst)
    start = grounded(net, cut)
    scorer = RecordingScorer(cut, net, secondary="worst-share")
    arcs, rep = local_search(scorer, start, deadline=time.perf_counter() + 20, ranked=ranked)
    assert rep.ranked == ranked and rep.accepted > 0  # the grounded fleet leaves room to improve
    assert eq10(inst, net, arcs) >= eq10(inst, net, start) - 1e-9
    assert not better(rep.start, rep.best)
    trials = scorer.scored[1:]  # the first is the start
    kept = [a for a, h in zip(trials, rep.history, strict=True) if h["accepted"]]
    assert len(kept) == rep.accepted
    for a in kept:
        plan = tail_plan(inst, plan_from_arcs(net, a))
        alloc = allocate_spectrum(inst, plan)
        assert checker_problems(inst, plan, alloc.allocation, "optimized") == []
    values = [eq10(inst, net, a) for a in kept]
    assert all(b >= a * (1 - 1e-6) - 1e-9 for a, b in zip(values, values[1:], strict=False))  # never lower


#: seed -> the share of the exact optimum the local search alone reaches from a grounded
#: fleet (measured: seed 1 reaches it; seeds 0 and 2 stop at a local optimum of one-UAV
#: moves, 95.6 % and 96.2 % of it; ``optimized`` as a whole reaches the optimum on all
#: three, test_optimized.py).  (Seed 2 with the opt-in warm scorer LP, scorer_lp, same
#: eq. (10) values but another optimal vertex, so other duals steer the moves: 93.2 %.)
LOCAL_SEARCH_REACHES_EXACT = {0: 0.95, 1: 1.0, 2: 0.95}


@pytest.mark.parametrize("seed", sorted(LOCAL_SEARCH_REACHES_EXACT))
def test_local_search_from_a_grounded_fleet_stays_within_the_exact_optimum(seed):
    inst = small(seed)
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    cut, net, _ = setup(inst)
    arcs, rep = local_search(PlanScorer(cut, net), grounded(net, cut), deadline=time.perf_counter() + 20)
    got = eq10(inst, net, arcs)
    assert got <= exact.objective * (1 + 1e-6) + 1e-9
    if LOCAL_SEARCH_REACHES_EXACT[seed] == 1.0:
        assert got == pytest.approx(exact.objective, rel=1e-6)
    else:
        assert got >= LOCAL_SEARCH_REACHES_EXACT[seed] * exact.objective


def test_cover_repair_gives_a_small_wave_instance_a_positive_plan():
    """The greedy first flights leave 2 servable pairs with no covered zone in their
    window (eq. 10 = 0); one re-routed UAV serves them, and ``optimized`` ends positive."""
    inst = evacuation_waves(**WAVES_SMALL)
    cut, net, first = setup(inst)
    assert structural_zeros(cut, cover_of(net, first)).sum() == 2 and eq10(inst, net, first) == 0.0
    fixed, rep = repair_cover(cut, net, first, deadline=time.perf_counter() + 10)
    assert rep == {"zeros_before": 2, "zeros_after": 0, "moves": 1}
    assert eq10(inst, net, fixed) > 0
    res = plan_optimized(inst, time_limit_s=20)
    assert res.objective > 0
    assert reference_objective(inst, res.allocation) == pytest.approx(res.objective, rel=1e-6)
    assert checker_problems(inst, res.plan, res.allocation, "optimized",
                            {"upper_bound": res.upper_bound, "gap": res.gap}) == []


@pytest.mark.parametrize("seed", [0, 2])
def test_optimized_is_never_below_its_candidates(seed):
    """The plan kept is at least as good on eq. (10) as the restricted MILP's and the
    paper's rounding of the LP (``relaxed``'s rule on the same master)."""
    inst = small(seed, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5)
    res = plan_optimized(inst, time_limit_s=15)
    row = next(h for h in res.report["history"] if h.get("stage") == "candidates")
    values = [v for k, v in row.items() if isinstance(v, float)]  # skipped candidates: a string
    assert any(k.startswith("paper rounding") for k in row)
    assert res.objective >= max(values) * (1 - 1e-6) - 1e-9


def test_flights_with_more_unserved_pairs_than_the_best_are_not_solved():
    """The greedy first flights of the small wave instance leave 2 servable pairs
    unserved, the repaired ones none: against the repaired score the greedy costs no LP
    (eq. 10 = 0 there whatever the shares) and still loses; against a score with as many
    zeros it is solved."""
    from pipeline.planning.optimized import _best_candidate, _State

    inst = evacuation_waves(**WAVES_SMALL)
    cut, net, first = setup(inst)
    fixed, _ = repair_cover(cut, net, first, deadline=time.perf_counter() + 10)
    scorer = PlanScorer(cut, net)
    best = scorer.score(fixed)
    assert best.zeros == 0 and best.t > 0 and scorer.evaluations == 1
    sc = scorer.score(first, beat=best)
    assert (sc.zeros, sc.t, sc.lp, scorer.evaluations, scorer.skipped) == (2, 0.0, None, 1, 1)
    assert better(best, sc) and not better(sc, best)
    assert scorer.score(first, beat=Score(zeros=2, t=0.0)).lp is not None and scorer.evaluations == 2
    # the candidates: the greedy is listed first but not solved, the repaired one wins
    scorer = PlanScorer(cut, net)
    st = _State(t0=time.perf_counter(), budget=30.0, reserve=0.0)
    arcs, how, got = _best_candidate(scorer, [(first, "greedy"), (fixed, "repaired")], st)
    assert how == "repaired" and np.array_equal(arcs, fixed) and got.t == pytest.approx(best.t)
    assert scorer.evaluations == 1
    row = next(h for h in st.history if h.get("stage") == "candidates")
    assert row["greedy"] == "skipped: 2 unserved pairs" and row["chosen"] == "repaired"


def test_a_full_tie_goes_to_the_lp_dive_whose_support_the_swaps_use():
    """The same flights as the paper rounding and as the LP dive (a full tie: eq. (10) and
    the next criterion equal): the dive's is kept, since only the dive's plan gets the
    support swaps (5 UAVs on the default city: the tie went to the rounding, no swaps);
    between two other candidates the earlier one stays."""
    from pipeline.planning.optimized import _best_candidate, _State

    inst = evacuation_waves(**WAVES_SMALL)
    cut, net, first = setup(inst)
    fixed, _ = repair_cover(cut, net, first, deadline=time.perf_counter() + 10)
    same = fixed.copy()
    for names, chosen in ((("paper rounding of the LP", "LP dive (2 LPs)"), "LP dive (2 LPs)"),
                          (("paper rounding of the LP", "greedy first columns"), "paper rounding of the LP")):
        st = _State(t0=time.perf_counter(), budget=30.0, reserve=0.0)
        _, how, _ = _best_candidate(PlanScorer(cut, net), [(fixed, names[0]), (same, names[1])], st)
        assert how == chosen


def test_lex_prefix_and_lex_better_by_hand():
    levels = [{"value": 0.0, "pairs": 1}, {"value": 2.0, "pairs": 2}, {"value": 3.0, "pairs": 1}]
    np.testing.assert_array_equal(lex_prefix(levels), [0.0, 2.0, 2.0, 3.0])
    assert lex_better(np.array([1.0, 2.0, 5.0]), np.array([1.0, 2.0, 4.0]))
    assert not lex_better(np.array([1.0, 2.0, 4.0]), np.array([1.0, 2.0, 5.0]))
    assert lex_better(np.array([1.0, 3.0]), np.array([1.0, 2.0, 9.0]))  # rank 1 decides
    assert not lex_better(np.array([1.0, 2.0]), np.array([1.0, 2.0, 9.0]))  # equal where both certify
    # a tie on eq. (10) is broken by the leximin prefixes, whatever the scalar secondary says
    a = Score(zeros=0, t=1.0, second=0.0, lex=np.array([1.0, 3.0]))
    b = Score(zeros=0, t=1.0, second=9.0, lex=np.array([1.0, 2.0]))
    assert better(a, b) and not better(b, a)


@pytest.mark.slow  # 113 s on 2 cores (session 6's suite at 21 min under load): leximin_check over ~40 plans
def test_leximin_secondary_breaks_a_tie_only_where_the_leximin_vector_is_higher():
    """Among flights tied on eq. (10), ``better`` under the ``leximin`` secondary prefers
    one only when its leximin-optimal μ̄ vector on those flights (tests/leximin_check.py's
    progressive filling, independent of the planner) is higher in the leximin order."""
    inst = small(0, n_areas=8, n_zones=6, steps=10, drones=3, battery_steps=5)
    cut, net, first = setup(inst)
    rng = np.random.default_rng(0)
    plans = [first, grounded(net, cut)]
    for base in (first, plans[1]):
        for d in range(cut.drones):
            for _ in range(3):
                trial = base.copy()
                trial[d] = reroute(net, trial, d, rng.random((cut.steps, cut.n_zones)))
                plans.append(trial)
    scorer = PlanScorer(cut, net, secondary="leximin")
    scores = [scorer.score(p) for p in plans]
    srv = cut.servable()
    exact: dict[int, np.ndarray] = {}

    def vector(i: int) -> np.ndarray:
        if i not in exact:
            exact[i] = np.asarray(lc.leximin_vector_filling(cut.T_mbps, cut.N, cut.window_steps,
                                                       cover_of(net, plans[i]), srv, rtol=1e-7))
        return exact[i]

    decided = 0
    for i, j in itertools.combinations(range(len(plans)), 2):
        if not (scores[i].ties(scores[j]) and scores[i].t > 0):
            continue
        scorer.second(scores[i])
        scorer.second(scores[j])
        for x, y in ((i, j), (j, i)):
            if better(scores[x], scores[y]):
                decided += 1
                vx, vy = vector(x), vector(y)
                diff = np.abs(vx - vy) > 1e-6 * np.maximum(np.maximum(np.abs(vx), np.abs(vy)), 1e-12)
                assert diff.any() and vx[int(np.argmax(diff))] > vy[int(np.argmax(diff))]
    assert decided > 0  # the instance has ties the leximin levels tell apart


def test_the_scorer_solves_eq10_by_the_interior_point_from_many_servable_pairs(monkeypatch):
    # the same flights scored by dual simplex (few pairs) and, with the threshold at one
    # pair, by the interior point: the same eq. (10) (measured 3x-16x faster at 4.7k-20k pairs)
    import pipeline.planning.local_search as ls

    inst = small(3)
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    arcs = np.asarray([a for _, a in _initial_paths(cut, net, PathMaster(cut, net))])
    simplex = PlanScorer(cut, net, secondary="none")
    lp = ls.build_allocation_lp(cut, np.minimum(1.0, cover_of(net, arcs).astype(float)))
    assert simplex._solver(lp)[0] == "simplex"
    t_simplex = simplex.score(arcs).t
    monkeypatch.setattr(ls, "SCORER_IPM_MIN_PAIRS", 1)
    ipm = PlanScorer(cut, net, secondary="none")
    assert ipm._solver(lp)[0] == "ipm"
    assert t_simplex > 0
    assert ipm.score(arcs).t == pytest.approx(t_simplex, rel=1e-6)


def test_window_cover_steps_counts_the_served_steps_of_each_window_in_plain_loops():
    inst = evacuation_waves(**dict(WAVES_SMALL, seed=6))
    cut, net, first = setup(inst)
    got = window_cover_steps(cut, cover_of(net, first))
    cov = cover_of(net, first) > 0
    H = cut.window_steps
    for a in range(cut.n_areas):
        for k in range(cut.steps):
            want = sum(1 for h in range(max(0, k - H + 1), k + 1)
                       if cut.N[a, h] > 0 and any(cov[h, z] and cut.T_mbps[a, z] > 0 for z in range(cut.n_zones)))
            assert got[a, k] == want
    assert np.array_equal(thin_pairs(cut, cover_of(net, first), 1), structural_zeros(cut, cover_of(net, first)))


# (seed, window H): eq. (10) after the covering repair, then with the thin levels m ≤ 3
# (measured; the exact optimum bounds both)
THIN_CASES = {(6, 3): (0.1294, 0.3857), (6, 4): (0.5567, 0.6784), (4, 3): (0.2198, 0.1903)}


@pytest.mark.parametrize("case", list(THIN_CASES))
def test_the_thin_cover_repair_and_optimized_keeping_the_better(case):
    from pipeline.planning.optimized import THIN_STEPS, _State, _thin_repair

    seed, H = case
    plain_t, thin_t = THIN_CASES[case]
    inst = evacuation_waves(**dict(WAVES_SMALL, seed=seed, window_steps=H))
    cut, net, first = setup(inst)
    plain, rep1 = repair_cover(cut, net, first, deadline=time.perf_counter() + 10)
    thin, rep3 = repair_cover(cut, net, first, deadline=time.perf_counter() + 10, thin_steps=THIN_STEPS)
    assert rep1["zeros_after"] == rep3["zeros_after"] == 0
    # level by level: a move is kept only when the thin counts fall lexicographically
    steps = window_cover_steps(cut, cover_of(net, plain))[cut.servable()]
    assert rep3["thin_after"] <= [int((steps < j).sum()) for j in (1, 2, 3)]
    assert eq10(inst, net, plain) == pytest.approx(plain_t, abs=1e-4)
    assert eq10(inst, net, thin) == pytest.approx(thin_t, abs=1e-4)
    # optimized scores the thin repair and keeps it only when better (seed 4: not)
    scorer = PlanScorer(cut, net, secondary="none")
    start = scorer.score(plain)
    arcs, best, how = _thin_repair(scorer, plain, start, "x", _State(t0=time.perf_counter(), budget=60.0))
    assert best.t == pytest.approx(max(plain_t, thin_t), abs=1e-4)
    assert ("thin-cover repair" in how) == (thin_t > plain_t)
    plan = tail_plan(inst, plan_from_arcs(net, arcs))
    alloc = allocate_spectrum(inst, plan, lexicographic=False)
    assert contract_violations(inst, plan, alloc.allocation) == []


@pytest.mark.slow
@pytest.mark.parametrize("case", list(THIN_CASES))
def test_the_thin_cover_repairs_values_are_within_the_exact_optimum(case):
    seed, H = case
    inst = evacuation_waves(**dict(WAVES_SMALL, seed=seed, window_steps=H))
    exact = plan_exact(inst, time_limit_s=120)
    assert max(THIN_CASES[case]) <= exact.objective + 1e-6


def test_a_rounding_with_unserved_pairs_is_compared_repaired_and_thin_repair_runs_without_zeros():
    """``optimized._repaired``: a candidate with structural zeros is replaced by its cover
    repair (here the greedy first flights of the small wave instance: 2 pairs unserved,
    one move), so the candidates compare it repaired, and a zero-free candidate still gets
    the thin-cover repair in ``_improve`` (seed 6, H 3: the thin repair raises eq. (10)
    from 0.1294 to 0.3857, :data:`THIN_CASES`)."""
    from pipeline.planning.optimized import _improve, _repaired, _State

    inst = evacuation_waves(**WAVES_SMALL)
    cut, net, first = setup(inst)
    scorer = PlanScorer(cut, net, secondary="none")
    st = _State(t0=time.perf_counter(), budget=60.0)
    arcs, how = _repaired(scorer, (first, "paper rounding of the LP"), st)
    assert how == "paper rounding of the LP + cover repair (2 -> 0 unserved pairs)"
    assert structural_zeros(cut, cover_of(net, arcs)).sum() == 0 and eq10(inst, net, arcs) > 0
    same = _repaired(scorer, (arcs, how), st)  # nothing to repair: the candidate as it was
    assert same[0] is arcs and same[1] == how
    inst6 = evacuation_waves(**dict(WAVES_SMALL, seed=6, window_steps=3))
    cut6, net6, first6 = setup(inst6)
    scorer6 = PlanScorer(cut6, net6, secondary="none")
    plain, _ = repair_cover(cut6, net6, first6, deadline=time.perf_counter() + 10)
    start = scorer6.score(plain)
    assert start.zeros == 0
    st6 = _State(t0=time.perf_counter(), budget=4.0)  # the local search may follow: it never lowers eq. (10)
    out, how6, _ = _improve(scorer6, plain, "x", start, st6)
    assert how6.startswith("x + thin-cover repair") and eq10(inst6, net6, out) >= 0.3857 - 1e-4


def _waves_mid(seed: int):
    return evacuation_waves(seed=seed, n_areas=40, n_zones=12, n_sites=2, steps=24, drones=4, battery_steps=6,
                            window_steps=6, n_waves=3, spacing_m=800.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_critical_cells_are_those_whose_share_alone_pushes_a_pair_below_eq10(seed):
    """critical_cells by brute force: zero one share of the scorer's LP solution (the
    others fixed) and recompute every servable pair's window mean (eqs. 8-9)."""
    from pipeline.planning.instance import window_counts
    from pipeline.planning.local_search import critical_cells

    inst = _waves_mid(seed)
    cut, net, first = scorer_setup(inst)
    start, _ = repair_cover(cut, net, first, deadline=time.perf_counter() + 30)
    sc = PlanScorer(cut, net, secondary="none").score(start)
    crit = critical_cells(cut, sc)
    assert crit is not None and crit.any() and (crit <= (cover_of(net, start) > 0)).all()
    lp, x = sc.lp, sc.x
    lo, hi = lp.cols["s"]
    mu = np.zeros(cut.N.shape)  # μ(a,k) at the LP's shares (eq. 8)
    contrib = lp.s_T * x[lo:hi] / cut.N[lp.s_a, lp.s_k]
    np.add.at(mu, (lp.s_a, lp.s_k), contrib)
    H = cut.window_steps
    n = window_counts(cut.N, H)
    srv = cut.servable()
    expect = np.zeros_like(crit)
    for j in np.flatnonzero(contrib > 0):
        a, k = lp.s_a[j], lp.s_k[j]
        row = mu[a].copy()
        row[k] -= contrib[j]
        ks = [kk for kk in range(k, min(k + H, cut.steps)) if srv[a, kk]]
        if any(row[max(0, kk - H + 1): kk + 1].sum() / n[a, kk] < sc.t * (1 - 1e-7) - 1e-12 for kk in ks):
            expect[k, lp.s_z[j]] = True
    # cells at the threshold within tolerances may go either way; none far from it
    assert (crit == expect).mean() > 0.99 and (crit & ~expect).sum() + (expect & ~crit).sum() <= 2


def test_a_guarded_reroute_keeps_every_critical_cell_the_uav_alone_covers():
    from pipeline.planning.local_search import critical_cells

    inst = _waves_mid(0)
    cut, net, first = scorer_setup(inst)
    start, _ = repair_cover(cut, net, first, deadline=time.perf_counter() + 30)
    sc = PlanScorer(cut, net, secondary="none").score(start)
    crit = critical_cells(cut, sc)
    value = np.random.default_rng(0).random((cut.steps, cut.n_zones))
    kept_any = False
    for d in range(cut.drones):
        others = cover_of(net, np.delete(start, d, axis=0)) > 0
        mine = crit & ~others & (cover_of(net, start[d]) > 0)
        guarded = cover_of(net, reroute(net, start, d, value, keep=crit)) > 0
        free = cover_of(net, reroute(net, start, d, value)) > 0
        assert (guarded >= mine).all()  # all of them: the old path itself keeps them all
        kept_any |= bool((mine & ~free).any())
    assert kept_any  # without the guard some re-route gives one up


def test_the_guarded_pass_comes_after_the_plain_local_optimum_and_climbs_out_of_it():
    """The guarded weighting is the schedule's last: the search with it makes exactly the
    plain search's moves until that one is stale (deterministic, both far from their
    deadline), then guarded passes add moves.  On this 120-area instance the plain search
    keeps none of its 18 moves (each starves some pair the duals do not see); the guarded
    re-route keeps the cells an area needs and lifts eq. (10) by ~49 % (0.0373 -> 0.0555,
    session 21).  guard=False leaves those passes out."""
    inst = evacuation_waves(seed=0, n_areas=120, n_zones=25, n_sites=3, steps=48, drones=6, battery_steps=10,
                            window_steps=10, n_waves=3, spacing_m=800.0)
    cut, net, first = scorer_setup(inst)
    start, _ = repair_cover(cut, net, first, deadline=time.perf_counter() + 30)
    runs = {}
    for guard in (False, True):
        scorer = PlanScorer(cut, net, secondary="none", workers=1)
        _, rep = local_search(scorer, start, deadline=time.perf_counter() + 300, ranked=True, guard=guard)
        assert rep.stale  # a local optimum, not the deadline
        runs[guard] = rep
    plain, guarded = runs[False], runs[True]
    assert {h["weights"] for h in plain.history} == {"duals", "worst10", "worst30"}
    key = [(h["weights"], h["uav"], h["accepted"]) for h in plain.history]
    first_guarded = next(i for i, h in enumerate(guarded.history) if h["weights"] == "guarded")
    assert [(h["weights"], h["uav"], h["accepted"]) for h in guarded.history[:first_guarded]] == key
    assert any(h["accepted"] for h in guarded.history[first_guarded:] if h["weights"] == "guarded")
    assert guarded.best.zeros == plain.best.zeros == 0
    assert guarded.best.t > 1.2 * plain.best.t
