"""allocate_spectrum: the max-min spectrum LP on fixed flights, then the lexicographic total."""

from __future__ import annotations

import numpy as np
import pytest
from instances import reference_objective

from pipeline.errors import InstanceError
from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Instance, Plan
from pipeline.planning.random_instance import random_instance


def two_zone_instance(N=None, H=1) -> Instance:
    """Zone 0 is a site, zone 1 one link away; area 0 hears only zone 0, area 1 both."""
    T = np.array([[10.0, 0.0], [10.0, 10.0]])
    return Instance(
        T_mbps=T,
        N=np.ones((2, 2)) if N is None else N,
        is_recharge=np.array([True, False]),
        links=np.array([[0, 1], [1, 0]], dtype=np.int32),
        drones=2,
        battery_steps=2,
        window_steps=H,
    )


def plan_of(rows) -> Plan:
    """rows: per UAV a list of (action, zone, to_zone, battery_after)."""
    arr = np.array(rows)  # (D, K, 4)
    return Plan(action=arr[..., 0].astype(np.int8), zone=arr[..., 1], to_zone=arr[..., 2], battery_after=arr[..., 3])


def test_hand_made_max_min_and_lexicographic_total():
    inst = two_zone_instance()
    plan = plan_of(
        [
            [(COVER, 0, 0, 1), (COVER, 0, 0, 0)],  # UAV 0 covers its site twice
            [(TRAVEL, 0, 1, 1), (COVER, 1, 1, 0)],  # UAV 1 flies out, covers zone 1 at step 1
        ]
    )
    res = allocate_spectrum(inst, plan)
    # step 0: one zone shared by two areas with T = 10, N = 1 -> 5 each; step 1: 10 each
    assert res.objective == pytest.approx(5.0, rel=1e-6)
    # lexicographic stage uses all capacity: 10 at step 0 + 20 at step 1
    assert res.total_throughput_mbps == pytest.approx(30.0, rel=1e-6)
    a = res.allocation
    # per (k, z): sum of shares <= min(1, covering UAVs); zone 1 not covered at step 0
    cov = plan.coverage_count(2)
    tot = np.zeros((2, 2))
    np.add.at(tot, (a.step, a.zone), a.share)
    assert (tot <= np.minimum(1, cov) + 1e-9).all()
    assert (inst.T_mbps[a.area, a.zone] > 0).all()
    assert reference_objective(inst, a) == pytest.approx(5.0, rel=1e-6)
    flat = allocate_spectrum(inst, plan, lexicographic=False)
    assert flat.objective == pytest.approx(res.objective, rel=1e-6)
    assert flat.total_throughput_mbps <= res.total_throughput_mbps + 1e-6


def test_window_mean_skips_steps_without_vehicles():
    """H = 2, K = 3: the window mean runs over the steps with vehicles only (contract μ̄).

    UAV 0 covers the site (zone 0) at steps 0 and 2 and recharges at 1; UAV 1 stays
    idle.  N = [[0, 0, 1], [1, 1, 1]].  Step 0: area 1 alone gets the zone, μ(1,0) = 10;
    step 1: nothing covered, μ(1,1) = 0; step 2: shares s and 1 − s of zone 0 (T = 10).
    μ̄(0,2) = μ(0,2) = 10 s (its window's step 1 has no vehicles of area 0), μ̄(1,1) = (10
    + 0) / 2 = 5, μ̄(1,2) = (0 + 10 (1 − s)) / 2.  Max-min: 10 s = 5 (1 − s), s = 1/3,
    objective 10/3.  (Counting area 0's empty step as μ = 0 would give 2.5; H = 1 would
    give μ̄(1,1) = 0.)"""
    inst = two_zone_instance(N=np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]]), H=2)
    plan = plan_of(
        [
            [(COVER, 0, 0, 1), (RECHARGE, 0, 0, 2), (COVER, 0, 0, 1)],
            [(RECHARGE, 0, 0, 2)] * 3,
        ]
    )
    res = allocate_spectrum(inst, plan)
    assert res.objective == pytest.approx(10.0 / 3.0, rel=1e-6)
    assert reference_objective(inst, res.allocation) == pytest.approx(10.0 / 3.0, rel=1e-6)
    a = res.allocation
    share = {(int(k), int(z), int(ar)): float(v) for k, z, ar, v in zip(a.step, a.zone, a.area, a.share)}
    assert share[(0, 0, 1)] == pytest.approx(1.0, rel=1e-6)
    assert share[(2, 0, 0)] == pytest.approx(1.0 / 3.0, rel=1e-6)
    assert share[(2, 0, 1)] == pytest.approx(2.0 / 3.0, rel=1e-6)
    assert res.total_throughput_mbps == pytest.approx(20.0, rel=1e-6)  # both covered steps used


def test_nothing_served_objective_zero_total_still_maximised():
    inst = two_zone_instance()
    plan = plan_of(
        [
            [(RECHARGE, 0, 0, 2), (COVER, 0, 0, 1)],
            [(RECHARGE, 0, 0, 2), (RECHARGE, 0, 0, 2)],
        ]
    )
    res = allocate_spectrum(inst, plan)
    assert res.objective == 0.0
    assert res.total_throughput_mbps == pytest.approx(10.0, rel=1e-6)  # step 1 capacity used


def test_idle_fleet_gives_empty_allocation():
    inst = two_zone_instance()
    plan = plan_of([[(RECHARGE, 0, 0, 2)] * 2] * 2)
    res = allocate_spectrum(inst, plan)
    assert res.objective == 0.0 and len(res.allocation.share) == 0


def test_lexicographic_never_lowers_max_min_on_random_plans():
    inst = random_instance(n_areas=12, n_zones=9, n_sites=2, steps=12, drones=3, battery_steps=5,
                           window_steps=3, seed=3, spacing_m=700)
    rng = np.random.default_rng(0)
    D, K, Z = inst.drones, inst.steps, inst.n_zones
    # random "cover somewhere" plan: allocation does not need a flyable plan
    plan = Plan(action=np.where(rng.random((D, K)) < 0.8, COVER, RECHARGE).astype(np.int8),
                zone=rng.integers(0, Z, (D, K)), to_zone=np.zeros((D, K), int), battery_after=np.zeros((D, K), int))
    plan.to_zone[:] = plan.zone
    lex = allocate_spectrum(inst, plan)
    one = allocate_spectrum(inst, plan, lexicographic=False)
    assert lex.objective >= one.objective - 1e-6 * max(1, one.objective)
    assert lex.total_throughput_mbps >= one.total_throughput_mbps - 1e-6
    assert lex.size["share_vars"] > 0 and lex.solve_seconds > 0


def test_plan_shape_mismatch_is_an_instance_error():
    inst = two_zone_instance()
    plan = plan_of([[(COVER, 0, 0, 1)] * 3])
    with pytest.raises(InstanceError, match="steps"):
        allocate_spectrum(inst, plan)


def test_known_max_min_skips_stage_one_with_the_same_result():
    inst = random_instance(n_areas=12, n_zones=9, n_sites=2, steps=12, drones=3, battery_steps=5,
                           window_steps=3, seed=4, spacing_m=700)
    from pipeline.planning.baseline import baseline_flights

    plan = baseline_flights(inst).plan
    one = allocate_spectrum(inst, plan, lexicographic=False)
    both = allocate_spectrum(inst, plan)
    lex = allocate_spectrum(inst, plan, known_max_min=one.stage1_objective)
    assert lex.objective == pytest.approx(both.objective, rel=1e-6, abs=1e-9)
    assert reference_objective(inst, both.allocation) == pytest.approx(both.objective, rel=1e-6, abs=1e-9)
    assert lex.total_throughput_mbps == pytest.approx(both.total_throughput_mbps, rel=1e-6)
    assert lex.total_throughput_mbps >= one.total_throughput_mbps - 1e-6
    assert lex.info["algorithm"] in ("simplex", "ipm", "ipm+crossover")
