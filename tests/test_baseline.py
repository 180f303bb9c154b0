"""The paper's baseline (least-recently-visited waypoints) on small hand-made instances."""

from __future__ import annotations

import numpy as np
import pytest
from plan_checker import check_dataset_plans, tables_from_arrays

from pipeline.errors import InstanceError
from pipeline.planning.baseline import plan_baseline, zone_hops
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Allocation, Instance, Plan
from pipeline.planning.metrics import service_table, strategy_metrics


def both_ways(pairs) -> np.ndarray:
    pairs = np.asarray(pairs, dtype=np.int32).reshape(-1, 2)
    return np.vstack([pairs, pairs[:, ::-1]])


def line_instance(n_zones=4, *, battery=6, steps=12, drones=1) -> Instance:
    is_r = np.zeros(n_zones, bool)
    is_r[0] = True
    return Instance(
        T_mbps=np.ones((1, n_zones)),
        N=np.ones((1, steps)),
        is_recharge=is_r,
        links=both_ways([(i, i + 1) for i in range(n_zones - 1)]),
        drones=drones,
        battery_steps=battery,
        window_steps=min(3, steps),
    )


def grid_instance(*, side=5, sites=(12, 0), drones=4, battery=8, steps=80, tail=4) -> Instance:
    """side×side grid (4-neighbour), plus a tail path hanging off the last corner (its far
    end unusable for B = 8) and one isolated zone."""
    n_grid = side * side
    pairs = []
    for r in range(side):
        for c in range(side):
            z = r * side + c
            if c + 1 < side:
                pairs.append((z, z + 1))
            if r + 1 < side:
                pairs.append((z, z + side))
    prev = n_grid - 1
    for i in range(tail):
        pairs.append((prev, n_grid + i))
        prev = n_grid + i
    Z = n_grid + tail + 1  # the last zone is isolated
    is_r = np.zeros(Z, bool)
    is_r[list(sites)] = True
    rng = np.random.default_rng(7)
    T = np.where(rng.random((6, Z)) < 0.3, rng.uniform(1, 20, (6, Z)), 0.0)
    N = rng.integers(0, 5, (6, steps)).astype(float)
    return Instance(
        T_mbps=T, N=N, is_recharge=is_r, links=both_ways(pairs),
        drones=drones, battery_steps=battery, window_steps=10,
    )


def greedy_allocation(inst: Instance, plan: Plan) -> Allocation:
    """Each covered (step, zone) gives all its spectrum to its best area (T > 0)."""
    cov = plan.coverage_count(inst.n_zones)
    k, z = np.nonzero(cov)
    best = inst.T_mbps[:, z].argmax(axis=0)
    keep = inst.T_mbps[best, z] > 0
    return Allocation(step=k[keep], zone=z[keep], area=best[keep], share=np.ones(keep.sum()))


def check(inst: Instance, plan: Plan) -> list[str]:
    tables = tables_from_arrays(inst.T_mbps, inst.N, inst.is_recharge, inst.links)
    alloc = greedy_allocation(inst, plan)
    return check_dataset_plans(
        **tables,
        plans=plan.to_frame("base"),
        allocation=alloc.to_frame("base"),
        service=service_table(inst, alloc, "base"),
        metrics=strategy_metrics(inst, plan, alloc, strategy="base"),
        battery_steps=inst.battery_steps,
        window_steps=inst.window_steps,
    )


def test_line_sequence_follows_the_rules():
    """Hand-traced on the line 0-1-2-3 (site 0, B = 6; zone 3 unusable: 2·3+1 > 6)."""
    plan = plan_baseline(line_instance())
    C, T, R = COVER, TRAVEL, RECHARGE
    # cover the start site, to 1 (nearest never-visited), cover; back to 0 (the least
    # recently visited it can still leave), cover; no waypoint reachable with 1 step left:
    # recharge; to 2 covering 1 on the way; cover 2; home without covering
    assert plan.action[0].tolist() == [C, T, C, T, C, R, T, C, T, C, T, T]
    assert plan.zone[0].tolist() == [0, 0, 1, 1, 0, 0, 0, 1, 1, 2, 2, 1]
    assert plan.battery_after[0].tolist() == [5, 4, 3, 2, 1, 6, 5, 4, 3, 2, 1, 0]
    assert check(line_instance(), plan) == []


def test_grid_plan_is_feasible_and_deterministic():
    inst = grid_instance()
    plan = plan_baseline(inst)
    assert check(inst, plan) == []
    again = plan_baseline(inst)
    for name in ("action", "zone", "to_zone", "battery_after"):
        np.testing.assert_array_equal(getattr(plan, name), getattr(again, name))


def test_visits_every_usable_zone_and_never_an_unusable_one():
    inst = grid_instance(steps=150)
    plan = plan_baseline(inst)
    covered = np.unique(plan.zone[plan.action == COVER])
    usable = np.flatnonzero(inst.usable_zones())
    np.testing.assert_array_equal(covered, usable)
    # the tail's far end and the isolated zone are not usable, and never flown to
    assert not np.isin(np.flatnonzero(~inst.usable_zones()), plan.to_zone).any()


def test_recharges_before_running_out():
    inst = grid_instance(steps=120)
    plan = plan_baseline(inst)
    assert plan.battery_after.min() >= 0
    assert (plan.action == RECHARGE).any(axis=1).all()  # every UAV recharged
    _, home = zone_hops(inst)
    # the nearest site stays within reach at every step ...
    assert (home[plan.to_zone] <= plan.battery_after).all()
    # ... so a UAV with an empty battery is at a site, and recharges next
    d, k = np.nonzero(plan.battery_after[:, :-1] == 0)
    assert inst.is_recharge[plan.to_zone[d, k]].all()
    assert (plan.action[d, k + 1] == RECHARGE).all()


def test_uavs_choosing_together_spread_out():
    # all four start at interior site 12 (four neighbours), cover it at step 0, then fly
    # to four different waypoints (a chosen waypoint counts as visited)
    inst = grid_instance(sites=(12, 0), drones=4, steps=10)
    assert (plan_baseline(inst, start_sites="first").zone[:, 0] == 0).all()  # lowest-id site
    inst = grid_instance(sites=(12,), drones=4, steps=10)
    plan = plan_baseline(inst, start_sites="first")
    assert (plan.zone[:, 0] == 12).all() and (plan.action[:, 0] == COVER).all()
    assert plan.to_zone[:, 1].tolist() == [7, 11, 13, 17]


def test_start_sites_spread_round_robin():
    inst = grid_instance(sites=(0, 12), drones=5, steps=10)
    plan = plan_baseline(inst)
    assert plan.zone[:, 0].tolist() == [0, 12, 0, 12, 0]
    with pytest.raises(InstanceError, match="start_sites"):
        plan_baseline(inst, start_sites="random")


def test_cover_and_travel_alternate_like_the_paper():
    """Battery never binding: every UAV strictly alternates travel, cover (each zone it
    passes, waypoints included, is covered for one step), as the paper's baseline does."""
    inst = grid_instance(battery=60, steps=40, drones=3)
    plan = plan_baseline(inst)
    assert (plan.action == np.tile([COVER, TRAVEL], 20)).all()
    assert check(inst, plan) == []
    # with the paper's B = 20 returns are travel-only, so travel outweighs cover a little
    plan = plan_baseline(grid_instance(battery=20, steps=150, drones=3))
    assert 0.3 < (plan.action == COVER).mean() < (plan.action == TRAVEL).mean()
