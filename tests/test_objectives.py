"""The allocation stage of every strategy (objectives.allocate) and the ``stay`` strategy.

Expected values are derived by hand on two-area instances, and on random small instances
checked against the independent formulations of tests/leximin_check.py (Ogryczak's S_m
LPs) and tests/reference.py (μ̄, servable, leximin order), never against the planner's
own helpers.
"""

from __future__ import annotations

import math

import leximin_check as lc
import numpy as np
import pytest
import reference as ref
from instances import RADIOS, contract_violations, reference_objective, small

from pipeline.errors import ConfigError, InstanceError
from pipeline.planning.instance import COVER, RECHARGE, Instance, Plan
from pipeline.planning.objectives import Objective, allocate
from pipeline.planning.start import start_sites
from pipeline.planning.stay import plan_stay, stay_plan


def two_zone_instance(T: list[list[float]], N: list[list[float]] | None = None, H: int = 1) -> Instance:
    """Two recharge zones (both usable from step 0), one UAV per zone."""
    T_ = np.array(T, dtype=float)
    N_ = np.ones((T_.shape[0], 1)) if N is None else np.array(N, dtype=float)
    return Instance(T_mbps=T_, N=N_, is_recharge=np.array([True, True]), links=np.array([[0, 1], [1, 0]]),
                    drones=2, battery_steps=4, window_steps=H)


def cover_all(inst: Instance) -> Plan:
    """UAV d covers zone d at every step (battery B ≥ K here)."""
    D, K = inst.drones, inst.steps
    zone = np.repeat(np.arange(D, dtype=np.int32)[:, None], K, axis=1)
    batt = np.repeat((inst.battery_steps - 1 - np.arange(K))[None, :], D, axis=0).astype(np.int32)
    return Plan(action=np.full((D, K), COVER, dtype=np.int8), zone=zone, to_zone=zone.copy(), battery_after=batt)


def sorted_mubar(inst: Instance, alloc) -> list[float]:
    """The leximin vector of an allocation, by tests/reference.py."""
    thr = ref.area_throughput(inst.T_mbps, zip(alloc.step, alloc.zone, alloc.area, alloc.share),
                              inst.n_areas, inst.steps)
    mb = ref.mubar(thr, inst.N, inst.window_steps)
    srv = ref.servable(inst.T_mbps, inst.N, [tuple(x) for x in inst.links.tolist()], list(inst.is_recharge),
                       inst.battery_steps, inst.window_steps)
    return ref.leximin_vector(mb, srv)


# --------------------------------------------------------------------------- hand-derived
def test_leximin_two_levels_by_hand() -> None:
    # zone 0 reaches area 0 only (T = 3); zone 1 reaches both (T = 1).  Level 1: area 1 gets
    # all of zone 1 (μ̄ = 1) and is blocked there; level 2: area 0 gets zone 0 (μ̄ = 3).
    inst = two_zone_instance([[3.0, 1.0], [0.0, 1.0]])
    res = allocate(inst, cover_all(inst), Objective("leximin"))
    assert sorted_mubar(inst, res.allocation) == pytest.approx([1.0, 3.0], rel=1e-6)
    assert [round(lv["value"], 6) for lv in res.levels] == [1.0, 3.0]
    assert [lv["pairs"] for lv in res.levels] == [1, 1]
    assert res.objective == pytest.approx(1.0, rel=1e-6)  # eq. (10) whatever the objective
    assert res.allocation.info["objective"] == "leximin" and len(res.allocation.info["levels"]) == 2


def test_leximin_equalises_one_shared_zone_by_hand() -> None:
    # one zone serves both areas, T = 1 and 2: s0 = 2·s1, s0 + s1 = 1 -> μ̄ = (2/3, 2/3)
    inst = two_zone_instance([[1.0, 0.0], [2.0, 0.0]])
    res = allocate(inst, cover_all(inst), Objective("leximin"))
    assert sorted_mubar(inst, res.allocation) == pytest.approx([2 / 3, 2 / 3], rel=1e-6)
    assert len(res.levels) == 1 and res.levels[0]["pairs"] == 2


@pytest.mark.parametrize(
    ("alpha", "expected"),
    [
        (0.0, [0.0, 2.0]),  # max s0 + 2·s1: everything to the better area
        (1.0, [0.5, 1.0]),  # max log s0 + log 2·s1: s0 = s1 = 1/2
        (2.0, [math.sqrt(2) / (1 + math.sqrt(2)), 2 / (1 + math.sqrt(2))]),  # 1/s0² = 1/(2·s1²)
    ],
)
def test_alpha_fair_one_shared_zone_by_hand(alpha: float, expected: list[float]) -> None:
    inst = two_zone_instance([[1.0, 0.0], [2.0, 0.0]])
    res = allocate(inst, cover_all(inst), Objective("alpha-fair", alpha))
    assert sorted_mubar(inst, res.allocation) == pytest.approx(expected, abs=2e-6)
    assert res.allocation.info == {**res.allocation.info, "objective": "alpha-fair", "alpha": alpha}
    if alpha == 1.0:
        assert res.objective_value == pytest.approx(math.log(0.5) + math.log(1.0), abs=1e-5)


def test_objective_names_and_alpha_are_checked() -> None:
    with pytest.raises(ConfigError, match="unknown objective 'maxmin'"):
        Objective("maxmin")
    with pytest.raises(ConfigError, match=">= 0"):
        Objective("alpha-fair", -1.0)
    assert Objective().manifest() == {"objective": "leximin", "alpha": 1.0}


# --------------------------------------------------------------------------- small instances
@pytest.mark.parametrize("seed", [0, 2])
def test_leximin_equals_the_ordered_sums_lp(seed: int) -> None:
    """Progressive filling = Ogryczak's S_m LPs (an independent formulation) on stay flights."""
    inst = small(seed, steps=7)
    plan = stay_plan(inst)
    res = allocate(inst, plan, Objective("leximin"))
    got = sorted_mubar(inst, res.allocation)
    srv = ref.servable(inst.T_mbps, inst.N, [tuple(x) for x in inst.links.tolist()], list(inst.is_recharge),
                       inst.battery_steps, inst.window_steps)
    cover = np.minimum(1, plan.coverage_count(inst.n_zones)).astype(float)
    want = lc.leximin_vector_lp(inst.T_mbps, inst.N, inst.window_steps, cover, srv)
    assert len(got) == len(want) > 0
    # the S_m chain keeps each earlier S_j only to 1e-7·S_j (tighter made HiGHS report
    # infeasible), which lets later θ_m = S_m − S_{m−1} drift up (measured: up to 1.3e-4
    # relative on seed 2 where 10 pairs tie within 1e-4); the planner's pairs keep
    # μ̄ ≥ level·(1 − 1e-6)
    assert np.allclose(got, want, rtol=2e-4, atol=1e-7)
    # every level value is an entry of the independent vector, to the LPs' tolerance
    for lv in res.levels:
        assert np.min(np.abs(np.array(want) - lv["value"])) <= 2e-4 * max(1.0, lv["value"])
    assert contract_violations(inst, plan, res.allocation) == []
    # leximin dominates the paper's allocation and alpha-fair on the same flights
    for other in (Objective("paper"), Objective("alpha-fair", 1.0)):
        vec = sorted_mubar(inst, allocate(inst, plan, other).allocation)
        assert ref.leximin_compare(got, vec, rel_tol=1e-5) >= 0
        assert ref.smallest_sum(got, 1) >= ref.smallest_sum(vec, 1) - 1e-6


@pytest.mark.parametrize("seed", [3, 4])
def test_paper_allocation_keeps_eq10_and_alpha_fair_beats_it_on_its_own_objective(seed: int) -> None:
    inst = small(seed)
    plan = stay_plan(inst)
    paper = allocate(inst, plan, Objective("paper"))
    lex = allocate(inst, plan, Objective("leximin"))
    assert paper.objective == pytest.approx(lex.objective, rel=1e-5, abs=1e-9)  # same first level
    af = allocate(inst, plan, Objective("alpha-fair", 0.5))
    util = Objective("alpha-fair", 0.5).utility
    live = [v for v in sorted_mubar(inst, af.allocation) if v > 0]
    live_lex = [v for v in sorted_mubar(inst, lex.allocation) if v > 0]
    assert len(live) == len(live_lex)
    assert util(np.array(live)) >= util(np.array(live_lex)) - 1e-6
    assert contract_violations(inst, plan, af.allocation) == []


# --------------------------------------------------------------------------- stay
def test_stay_relays_at_shared_sites_and_recharges_a_lone_uav() -> None:
    inst = small(0, drones=3, battery_steps=3, steps=9)
    plan = stay_plan(inst)
    sites = start_sites(inst)
    assert (plan.zone == sites[:, None]).all() and (plan.to_zone == plan.zone).all()
    shared = [s for s in np.unique(sites) if (sites == s).sum() == 2][0]
    lone = [s for s in np.unique(sites) if (sites == s).sum() == 1][0]
    a, b = np.flatnonzero(sites == shared)
    # B = 3: the first covers steps 0-2 and 6-8, the second 3-5; exactly one covers at each step
    assert "".join("C" if x == COVER else "R" for x in plan.action[a]) == "CCCRRRCCC"
    assert "".join("C" if x == COVER else "R" for x in plan.action[b]) == "RRRCCCRRR"
    (d,) = np.flatnonzero(sites == lone)
    assert "".join("C" if x == COVER else "R" for x in plan.action[d]) == "CCCRCCCRC"
    assert plan.battery_after[d].tolist() == [2, 1, 0, 3, 2, 1, 0, 3, 2]
    assert (plan.battery_after >= 0).all() and (plan.action[plan.battery_after == 3] == RECHARGE).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_plan_stay_is_feasible_and_has_no_bound(seed: int) -> None:
    inst = small(seed)
    res = plan_stay(inst, objective=Objective("leximin"))
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert res.upper_bound is None and "reference" in res.bound_reason
    assert res.levels and res.objective == pytest.approx(res.levels[0]["value"], rel=1e-5, abs=1e-9)


def test_allocate_refuses_a_plan_of_another_horizon() -> None:
    inst = small(0)
    plan = stay_plan(small(0, steps=5))
    with pytest.raises(InstanceError, match="plan has 5 steps"):
        allocate(inst, plan, Objective("leximin"))


# --------------------------------------------------------------------------- run.py
def test_run_strategies_every_strategy_through_the_objective_and_checked() -> None:
    """stay and baseline for alpha-fair: contract tables the independent checker accepts,
    contract 2's metrics present and finite, no bound rows for strategies without a bound."""
    from plan_checker import check_dataset_plans, tables_from_arrays

    from pipeline.planning.run import DEFAULT_STRATEGIES, STRATEGIES, run_strategies

    assert set(DEFAULT_STRATEGIES) <= set(STRATEGIES) == {"exact", "relaxed", "baseline", "optimized", "stay"}
    inst = small(1)
    res = run_strategies(inst, ["stay", "baseline"], objective=Objective("alpha-fair", 1.0), time_limit_s=60)
    tables = tables_from_arrays(inst.T_mbps, inst.N, inst.is_recharge, inst.links)
    assert check_dataset_plans(**tables, plans=res.plans, allocation=res.allocation, service=res.service,
                               metrics=res.metrics, battery_steps=inst.battery_steps,
                               window_steps=inst.window_steps) == []
    m = res.metrics
    assert np.isfinite(m["value"].dropna()).all()
    for s in ("stay", "baseline"):
        names = set(m.loc[m["strategy"] == s, "metric"])
        assert {"mubar_p10_mbps", "jain_index_per_vehicle", "leximin_levels"} <= names
        assert not names & {"upper_bound", "gap"}
        assert res.figures[s]["bound_reason"] and res.figures[s]["allocation"]["objective"] == "alpha-fair"


def test_an_unknown_strategy_is_one_line_naming_the_new_ones() -> None:
    from pipeline.planning.run import run_strategies

    with pytest.raises(InstanceError) as err:
        run_strategies(small(0), ["dual"])
    assert "'dual'" in str(err.value) and "'stay'" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("seed", [0, 2, 3])
@pytest.mark.parametrize("radio", ["decay", "paper-literal"])
def test_warm_started_levels_equal_the_interior_levels_and_the_filling(seed: int, radio: str) -> None:
    """The warm-started dual-simplex levels (the default) give the leximin vector of
    tests/leximin_check.py's textbook filling, and where the interior-point levels finish
    (they stop when a saturation test fails), the same level values to 1e-6."""
    from pipeline.planning.allocation_lp import build_allocation_lp, plan_capacity
    from pipeline.planning.leximin import leximin_shares, leximin_shares_warm

    inst = small(seed, radio=RADIOS[radio])
    plan = stay_plan(inst)
    model = build_allocation_lp(inst, plan_capacity(inst, plan))
    warm = leximin_shares_warm(model)
    assert warm.complete and warm.status == "Optimal"
    srv = ref.servable(inst.T_mbps, inst.N, [tuple(x) for x in inst.links.tolist()], list(inst.is_recharge),
                       inst.battery_steps, inst.window_steps)
    cover = np.minimum(1, plan.coverage_count(inst.n_zones)).astype(float)
    want = lc.leximin_vector_filling(inst.T_mbps, inst.N, inst.window_steps, cover, srv)
    res = allocate(inst, plan, Objective("leximin"))
    assert res.info["algorithm"] == "warm-levels"
    # measured: at most 3.4e-6 relative (seed 2 decay, a near-tie), 2e-7 elsewhere
    assert np.allclose(sorted_mubar(inst, res.allocation), want, rtol=1e-5, atol=1e-9)
    assert np.allclose(np.sort(warm.fixed_value), want, rtol=1e-5, atol=1e-9)
    cold = leximin_shares(model)
    if cold.complete:
        assert np.allclose(np.sort(cold.fixed_value), np.sort(warm.fixed_value), rtol=1e-6, atol=1e-9)
        # the level values, merged where they agree to 1e-6 (the interior levels repeat a
        # value when a saturation test fixed only part of its pairs)
        assert np.allclose(distinct([lv["value"] for lv in cold.levels]),
                           distinct([lv["value"] for lv in warm.levels]), rtol=1e-6)


def distinct(values: list[float], rtol: float = 1e-6) -> list[float]:
    """The sorted values with those within ``rtol`` of the previous kept one dropped."""
    out: list[float] = []
    for v in sorted(values):
        if not out or v > out[-1] * (1 + rtol) + 1e-12:
            out.append(v)
    return out


def test_final_allocation_without_objective_splits_equally_when_the_lp_runs_out_of_time(monkeypatch) -> None:
    """A benchmark or planner calling the allocation stage with no objective and a time
    limit gets a feasible allocation, never a SolverError after minutes of planning
    (seen: ``allocation LP: Time limit reached`` at the end of a 60-step city run)."""
    from pipeline.errors import SolverError
    from pipeline.planning import objectives
    from pipeline.planning.exact import final_allocation

    inst = small(3)
    plan = stay_plan(inst)

    def out_of_time(*args, **kwargs):
        raise SolverError("allocation LP: Time limit reached", field="allocation")

    monkeypatch.setattr(objectives, "allocate_spectrum", out_of_time)
    res = final_allocation(inst, plan, None, time_limit_s=5.0)
    assert res.status.endswith("equal split")
    assert contract_violations(inst, plan, res.allocation) == []
    # every covered (k,z) hands out its whole capacity, equally, to the areas it can serve
    assert res.objective == pytest.approx(reference_objective(inst, res.allocation), rel=1e-9)
    assert res.objective > 0


@pytest.mark.parametrize("seed", [0, 3])
def test_auto_leximin_method_is_interior_from_the_pair_threshold_with_the_same_vector(monkeypatch, seed: int) -> None:
    """``allocate``'s default method picks one interior-point LP per level from
    LEXIMIN_INTERIOR_MIN_PAIRS pairs (the warm dual simplex's first cold LP did not finish
    in minutes on 19k-43k pairs) and the warm levels below; on the same flights both give
    tests/leximin_check.py's leximin vector."""
    from pipeline.planning import objectives

    inst = small(seed, radio=RADIOS["decay"])
    plan = stay_plan(inst)
    srv = ref.servable(inst.T_mbps, inst.N, [tuple(x) for x in inst.links.tolist()], list(inst.is_recharge),
                       inst.battery_steps, inst.window_steps)
    cover = np.minimum(1, plan.coverage_count(inst.n_zones)).astype(float)
    want = lc.leximin_vector_filling(inst.T_mbps, inst.N, inst.window_steps, cover, srv)
    below = allocate(inst, plan, Objective("leximin"))
    monkeypatch.setattr(objectives, "LEXIMIN_INTERIOR_MIN_PAIRS", 1)  # every allocation LP is "large"
    above = allocate(inst, plan, Objective("leximin"))
    assert below.info["algorithm"] == "warm-levels" and above.info["algorithm"] == "interior-levels"
    assert np.allclose(sorted_mubar(inst, below.allocation), want, rtol=1e-5, atol=1e-9)
    if above.status == "Optimal":  # the interior levels stop where a saturation test fails
        assert np.allclose(sorted_mubar(inst, above.allocation), want, rtol=1e-5, atol=1e-9)
    assert above.objective == pytest.approx(want[0], rel=1e-5, abs=1e-9)
