"""The paper's baseline (least-recently-visited waypoints, course change to the closest
site) on small hand-made instances, expected actions traced by hand."""

from __future__ import annotations

import numpy as np
from instances import checker_problems

from pipeline.planning.baseline import baseline_flights, plan_baseline, zone_hops
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Allocation, Instance, Plan
from pipeline.planning.metrics import mission_lengths
from pipeline.planning.start import start_sites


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
        drones=drones, battery_steps=battery, window_steps=min(10, steps),
    )


def greedy_allocation(inst: Instance, plan: Plan) -> Allocation:
    """Each covered (step, zone) gives all its spectrum to its best area (T > 0)."""
    cov = plan.coverage_count(inst.n_zones)
    k, z = np.nonzero(cov)
    best = inst.T_mbps[:, z].argmax(axis=0)
    keep = inst.T_mbps[best, z] > 0
    return Allocation(step=k[keep], zone=z[keep], area=best[keep], share=np.ones(keep.sum()))


def check(inst: Instance, plan: Plan) -> list[str]:
    return checker_problems(inst, plan, greedy_allocation(inst, plan), "base")


C, T, R = COVER, TRAVEL, RECHARGE


def test_line_course_change_at_the_waypoint():
    """Line 0-1-2-3 (site 0, B = 6; zone 3 unusable: 2·3+1 > 6), traced by hand.

    k0 cover the site (waypoint 1: nearest never-visited); k1 to 1; k2 cover 1; k3
    waypoint 2 (never visited), to 2 (battery 2 = hops home); k4 covering 2 would leave
    1 < 2 hops home: course change, back 2 -> 1 -> 0 without covering 2, recharge at k6;
    k7 waypoint 1 (visited at 2, zone 2 at 3); k9 waypoint 0 (visited at 0); k11 to 2
    via 1."""
    inst = line_instance()
    flights = baseline_flights(inst)
    plan = flights.plan
    assert plan.action[0].tolist() == [C, T, C, T, T, T, R, T, C, T, C, T]
    assert plan.zone[0].tolist() == [0, 0, 1, 1, 2, 1, 0, 0, 1, 1, 0, 0]
    assert plan.to_zone[0].tolist() == [0, 1, 1, 2, 1, 0, 0, 1, 1, 0, 0, 1]
    assert plan.battery_after[0].tolist() == [5, 4, 3, 2, 1, 0, 6, 5, 4, 3, 2, 1]
    assert flights.course_changes == 1
    assert flights.waypoints_reached == 3 and flights.waypoints_chosen == 5
    assert check(inst, plan) == []


def test_line_course_change_on_the_way_cuts_the_mission_short():
    """Line 0-1-2-3-4 (site 0, B = 8: zones 0-3 usable), traced by hand.

    Covering each zone on the way costs two steps per hop, so zone 3 (usable: out in 3,
    cover, back in 3) is never reached: at k5 the travel 2 -> 3 would leave 2 < 3 hops
    home, the UAV turns back (the paper's course change) and recharges at k7 after a
    7-step mission, then picks the least-recently visited zone 1 (zone 2 was visited at
    4, zone 3 chosen at 5)."""
    inst = line_instance(5, battery=8, steps=10)
    flights = baseline_flights(inst)
    plan = flights.plan
    assert plan.action[0].tolist() == [C, T, C, T, C, T, T, R, T, C]
    assert plan.zone[0].tolist() == [0, 0, 1, 1, 2, 2, 1, 0, 0, 1]
    assert plan.to_zone[0].tolist() == [0, 1, 1, 2, 2, 1, 0, 0, 1, 1]
    assert plan.battery_after[0].tolist() == [7, 6, 5, 4, 3, 2, 1, 8, 7, 6]
    assert flights.course_changes == 1
    assert mission_lengths(plan)["steps"].tolist() == [7, 2]
    assert 3 not in plan.zone[0]  # the waypoint the battery could not reach
    assert check(inst, plan) == []


def test_nowhere_to_go_hovers_and_an_empty_battery_recharges_at_once():
    """Line 0-1 (site 0, B = 2: zone 1 unusable, 2·1+1 > 2): no waypoint exists, the UAV
    covers its site until the battery is empty, then (covering would leave −1 < 0 hops
    home) the course change at a site is a recharge."""
    inst = line_instance(2, battery=2, steps=5)
    flights = baseline_flights(inst)
    assert flights.plan.action[0].tolist() == [C, C, R, C, C]
    assert flights.plan.battery_after[0].tolist() == [1, 0, 2, 1, 0]
    assert flights.course_changes == 1 and flights.waypoints_chosen == 0


def test_grid_plan_is_feasible_and_deterministic():
    inst = grid_instance()
    plan = baseline_flights(inst).plan
    assert check(inst, plan) == []
    again = baseline_flights(inst).plan
    for name in ("action", "zone", "to_zone", "battery_after"):
        np.testing.assert_array_equal(getattr(plan, name), getattr(again, name))


def test_never_an_unusable_zone_and_course_changes_happen():
    inst = grid_instance(steps=150)
    flights = baseline_flights(inst)
    plan = flights.plan
    usable = inst.usable_zones()
    assert usable[plan.zone[plan.action == COVER]].all()
    assert not np.isin(np.flatnonzero(~usable), plan.to_zone).any()
    assert flights.course_changes > 0
    # missions cut short by the need to recharge: shorter than B + 1 - 1 steps
    lengths = mission_lengths(plan)["steps"].to_numpy()
    assert (lengths < inst.battery_steps).any()


def test_nearest_site_always_within_the_battery():
    inst = grid_instance(steps=120)
    plan = baseline_flights(inst).plan
    assert plan.battery_after.min() >= 0
    assert (plan.action == RECHARGE).any(axis=1).all()  # every UAV recharged
    _, home = zone_hops(inst)
    assert (home[plan.to_zone] <= plan.battery_after).all()
    # a UAV with an empty battery is at a site, and recharges next
    d, k = np.nonzero(plan.battery_after[:, :-1] == 0)
    assert inst.is_recharge[plan.to_zone[d, k]].all()
    assert (plan.action[d, k + 1] == RECHARGE).all()


def test_start_sites_are_the_shared_rule():
    inst = grid_instance(sites=(0, 12), drones=5, steps=10)
    plan = baseline_flights(inst).plan
    np.testing.assert_array_equal(plan.zone[:, 0], start_sites(inst))


def test_staggered_departures_from_a_shared_site():
    """Three UAVs at site 12 of the 5x5 grid (neighbours 7, 11, 13, 17).

    UAV j covers the site j + 1 steps and then leaves, so the site is covered at steps
    0, 1, 2; each takes the least-recently visited zone when it chooses (7 at k0, 11 at
    k1, 13 at k2: a chosen waypoint counts as visited)."""
    inst = grid_instance(sites=(12,), drones=3, steps=6)
    plan = baseline_flights(inst).plan
    assert plan.action.tolist() == [[C, T, C, T, C, T], [C, C, T, C, T, C], [C, C, C, T, C, T]]
    assert (plan.zone[:, 0] == 12).all()
    assert [plan.to_zone[0, 1], plan.to_zone[1, 2], plan.to_zone[2, 3]] == [7, 11, 13]
    cover = plan.coverage_count(inst.n_zones)
    assert cover[:3, 12].tolist() == [3, 2, 1]
    assert check(inst, plan) == []


def test_simultaneous_start_is_the_lockstep():
    """``stagger=False``: every UAV covers at step 0 and travels at step 1 (nobody covers
    at odd steps until a recharge shifts a phase): the artefact the stagger removes."""
    inst = grid_instance(sites=(12,), drones=3, steps=6)
    plan = baseline_flights(inst, stagger=False).plan
    assert (plan.action == np.tile([C, T], 3)).all()
    assert plan.to_zone[:, 1].tolist() == [7, 11, 13]


def test_cover_and_travel_alternate_like_the_paper():
    """Battery never binding: after its departure every UAV strictly alternates travel,
    cover (each zone it passes, waypoints included, is covered for one step)."""
    inst = grid_instance(battery=60, steps=40, drones=3)
    plan = baseline_flights(inst, stagger=False).plan
    assert (plan.action == np.tile([COVER, TRAVEL], 20)).all()
    assert check(inst, plan) == []
    staggered = baseline_flights(inst).plan
    first_travel = np.argmax(staggered.action == TRAVEL, axis=1)
    for d, k0 in enumerate(first_travel):
        assert (staggered.action[d, :k0] == COVER).all()
        n = inst.steps - k0
        assert (staggered.action[d, k0:] == np.tile([TRAVEL, COVER], n)[:n]).all()


def test_plan_baseline_allocates_and_has_no_bound():
    inst = grid_instance(steps=30)
    res = plan_baseline(inst)
    assert np.isnan(res.upper_bound) and "heuristic" in res.bound_reason
    assert res.report["course_changes"] >= 0
    assert check(inst, res.plan) == []
    assert res.objective >= 0 and res.total_throughput_mbps > 0
