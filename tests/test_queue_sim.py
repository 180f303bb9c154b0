"""The MATSim-style queue model: free-flow time, flow and storage capacity, spill-back,
FIFO, conservation, waiting off-network, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.traffic.demand import Demand, build_demand, routing_tree
from pipeline.traffic.engine import Network
from pipeline.traffic.queue_model import (
    DepartureBuffer,
    FlowAccumulator,
    LinkQueues,
    capacity_weighted_order,
    flow_capacity_per_step,
    freeflow_steps,
    simulate_queue,
    split_flow_capacity,
    storage_capacity_veh,
)


def chain(lengths, caps, speeds=None, lanes=None) -> Network:
    """Links 0->1->2->... in a row."""
    n = len(lengths)
    return Network(
        u=np.arange(n), v=np.arange(1, n + 1), length_m=lengths,
        freespeed_mps=speeds if speeds is not None else [10.0] * n,
        lanes=lanes if lanes is not None else [1.0] * n,
        capacity_veh_per_h=caps, n_nodes=n + 1,
    )


def grid(side: int, seed: int = 0) -> Network:
    """A side x side two-way grid with varied lengths and capacities."""
    rng = np.random.default_rng(seed)
    a, b = [], []
    for i in range(side):
        for j in range(side):
            k = i * side + j
            if j + 1 < side:
                a.append(k), b.append(k + 1)
            if i + 1 < side:
                a.append(k), b.append(k + side)
    u = np.r_[a, b]
    v = np.r_[b, a]
    L = len(u)
    return Network(u=u, v=v, length_m=rng.uniform(40, 200, L), freespeed_mps=rng.uniform(8, 14, L),
                   lanes=np.ones(L), capacity_veh_per_h=rng.choice([600.0, 900.0, 1800.0], L),
                   n_nodes=side * side)


def grid_demand(net: Network, n_vehicles: int, dest=(0,), departure="alarm") -> Demand:
    tree = routing_tree(net, np.array(dest))
    links = np.arange(net.n_links)
    return build_demand(links, net.length_m.copy(), net, tree, vehicles_total=n_vehicles,
                        departure=departure, response_mean_s=300.0)


def test_single_link_freeflow_time_and_capacity():
    net = chain([1000.0], [1800.0])  # 100 s free flow, 0.5 veh/s
    d = Demand.from_routes([[0]] * 100, np.zeros(100), net)
    r = simulate_queue(net, d, horizon_s=3600, record_step_s=60, record_enter_times=True)
    arr = np.sort(r.arrive_time_s)
    assert arr[0] >= 100.0  # no earlier than L / v
    assert np.all(arr - r.enter_time_s[np.argsort(r.arrive_time_s)] >= 100.0)
    # outflow 0.5 veh/s: at most 1 + 0.5 * elapsed vehicles in any window
    gaps = np.diff(arr)
    assert np.all(gaps >= 2.0 - 1e-9)
    assert arr[-1] == pytest.approx(100.0 + 2.0 * 99)
    assert r.max_outflow_ratio[0] <= 1.0
    assert r.arrived[-1] == 100


def test_outflow_above_one_vehicle_per_step():
    # 7200 veh/h = 2 veh/s: two leave per step, never three
    net = chain([100.0, 1000.0], [7200.0, 7200.0], lanes=[4.0, 4.0])
    d = Demand.from_routes([[0, 1]] * 40, np.zeros(40), net)
    r = simulate_queue(net, d, horizon_s=600, record_step_s=60, record_enter_times=True)
    enter1 = r.enter_time_s[1::2]
    _, counts = np.unique(enter1, return_counts=True)
    assert counts.max() == 2
    assert r.max_outflow_ratio.max() <= 1.0 + 1e-12


def test_fifo_order():
    net = chain([500.0, 500.0], [900.0, 1800.0])
    d = Demand.from_routes([[0, 1]] * 30, np.arange(30) * 0.5, net)
    r = simulate_queue(net, d, horizon_s=3600, record_step_s=60, record_enter_times=True)
    e0, e1 = r.enter_time_s[0::2], r.enter_time_s[1::2]
    order0 = np.lexsort((np.arange(30), e0))
    assert np.all(np.diff(e1[order0]) >= 0)  # leave in the order they entered
    assert np.all(np.diff(r.arrive_time_s[order0]) >= 0)


def test_storage_never_exceeded_and_spillback():
    # a fast upstream link feeds a short bottleneck that discharges at 0.1 veh/s
    net = chain([2000.0, 75.0], [3600.0, 360.0], lanes=[2.0, 1.0])
    storage = storage_capacity_veh(net.length_m, net.lanes)
    assert storage.tolist() == [533, 10]
    d = Demand.from_routes([[0, 1]] * 200, np.zeros(200), net)
    r = simulate_queue(net, d, horizon_s=4 * 3600, record_step_s=60)
    assert r.max_occupancy_ratio.max() <= 1.0
    assert r.max_occupancy_ratio[1] == 1.0  # the bottleneck fills
    # spill-back: vehicles queue on the upstream link long after its free-flow time
    # (200 s); the downstream link holds at most its storage
    assert r.link_vehicles[1].max() <= 10.0 + 1e-9
    assert r.link_vehicles[0, 10] > 50  # minute 10, far beyond 200 s of free flow
    assert r.arrived[-1] == 200


def test_spillback_blocks_upstream_flow():
    # downstream capacity binds: upstream outflow is limited by it, not by its own capacity
    net = chain([300.0, 30.0, 300.0], [3600.0, 360.0, 3600.0])
    d = Demand.from_routes([[0, 1, 2]] * 50, np.zeros(50), net)
    r = simulate_queue(net, d, horizon_s=3600, record_step_s=60, record_enter_times=True)
    into1 = np.sort(r.enter_time_s[1::3])
    # 0.1 veh/s out of link 1 with storage 4 -> after the first 4, entries 10 s apart
    assert np.all(np.diff(into1[5:]) >= 10.0 - 1e-9)
    assert r.max_occupancy_ratio[1] == 1.0


def test_grid_conservation_and_vehicle_seconds():
    net = grid(6)
    d = grid_demand(net, 800, dest=(0, 35))
    r = simulate_queue(net, d, horizon_s=3 * 3600, record_step_s=300, record_enter_times=True)
    total = r.on_network + r.waiting + r.arrived
    assert np.array_equal(total, r.departed)
    assert r.arrived[-1] == 800
    # time-average occupancy integral == vehicle-seconds from entry/arrival times
    vs = np.nansum(r.arrive_time_s - r.enter_time_s[d.route_ptr[:-1]])
    assert r.link_vehicles.sum() * 300 == pytest.approx(vs, rel=1e-9)
    # per-link vehicle-seconds too
    enter = r.enter_time_s
    leave = np.empty_like(enter)
    leave[:-1] = enter[1:]
    leave[d.route_ptr[1:] - 1] = r.arrive_time_s
    per_link = np.bincount(d.route_links, weights=leave - enter, minlength=net.n_links)
    assert np.allclose(r.link_vehicles.sum(1) * 300, per_link)
    assert r.max_occupancy_ratio.max() <= 1.0 and r.max_outflow_ratio.max() <= 1.0


def test_waiting_off_network_when_origin_full():
    # 100 vehicles start on a 75 m link (storage 10): 90 wait off-network, none lost
    net = chain([75.0, 500.0], [720.0, 1800.0])
    d = Demand.from_routes([[0, 1]] * 100, np.zeros(100), net)
    r = simulate_queue(net, d, horizon_s=1800, record_step_s=1)
    assert r.waiting[0] == 90 and r.on_network[0] == 10 and r.departed[0] == 100
    assert r.waiting.max() == 90
    assert np.array_equal(r.on_network + r.waiting + r.arrived, r.departed)
    assert r.arrived[-1] == 100
    assert r.waiting_mean[5] > 0


def test_response_curve_departures_and_early_stop():
    net = grid(5)
    d = grid_demand(net, 300, dest=(12,), departure="rayleigh")
    assert d.depart_s.min() > 0 and d.depart_s.max() > 600
    r = simulate_queue(net, d, horizon_s=6 * 3600, record_step_s=600)
    assert np.all(np.diff(r.departed) >= 0) and r.departed[0] < 300
    assert r.arrived[-1] == 300
    assert r.report["simulated_until_s"] < 6 * 3600
    assert np.all(r.link_vehicles[:, -3:] == 0)


def test_unfinished_at_horizon_is_counted():
    net = chain([5000.0], [360.0])  # 500 s free flow, 0.1 veh/s
    d = Demand.from_routes([[0]] * 50, np.zeros(50), net)
    r = simulate_queue(net, d, horizon_s=600, record_step_s=300)
    assert r.arrived[-1] == 10  # t = 500, 510, ..., 590 (the horizon ends at 600)
    assert r.on_network[-1] == 40
    assert r.report["on_network_at_end"] == 40


def test_deterministic():
    net = grid(6, seed=3)
    d = grid_demand(net, 1500, dest=(0, 5, 30, 35))
    a = simulate_queue(net, d, horizon_s=2 * 3600, seed=7, record_enter_times=True)
    b = simulate_queue(net, d, horizon_s=2 * 3600, seed=7, record_enter_times=True)
    assert np.array_equal(a.link_vehicles, b.link_vehicles)
    assert np.array_equal(a.enter_time_s, b.enter_time_s, equal_nan=True)


def test_capacity_factors_slow_the_evacuation():
    net = grid(5)
    d = grid_demand(net, 600, dest=(0,))
    base = simulate_queue(net, d, horizon_s=4 * 3600, record_step_s=300)
    slow = simulate_queue(net, d, horizon_s=4 * 3600, record_step_s=300,
                          flow_capacity_factor=0.5, storage_capacity_factor=0.5)
    assert slow.vehicle_hours() > base.vehicle_hours()


def test_bad_record_step():
    net = chain([100.0], [1800.0])
    d = Demand.from_routes([[0]], [0.0], net)
    with pytest.raises(InputError, match="record_step_s"):
        simulate_queue(net, d, horizon_s=100, record_step_s=2.5, dt_s=1.0)


# --------------------------------------------------------------------------------------
# Hand-derived runs: each rule of the model changes an arrival time we can work out.
# dt = 1 s throughout, so "step s" and "s seconds" are the same number.
# --------------------------------------------------------------------------------------
def _feeder_and_short_link(cap_veh_per_h: float) -> Network:
    """Link 0: 1500 m at 15 m/s, 4 lanes (T0 = 100 steps, storage 800 veh: never binds);
    link 1: 15 m at 15 m/s, 1 lane (T1 = 1 step, floor(15 / 7.5) = 2 cells)."""
    return chain([1500.0, 15.0], [cap_veh_per_h, cap_veh_per_h], speeds=[15.0, 15.0], lanes=[4.0, 1.0])


def test_storage_holds_what_a_short_link_passes_at_capacity():
    """Storage = max(floor(length x lanes / 7.5 m), ceil(c x (T + 1))), MATSim's rule.

    Link 1 passes c = 2 veh/s with T = 1: storage max(2, ceil(2 x 2)) = 4 (not
    ceil(c x T) = 2).  200 vehicles leave link 0 two per step from step 100 (their
    free-flow time).  With 4 places, the 2 vehicles on link 1 (arriving, 2 per step)
    leave room for 2 more each step: entries 100..199, arrivals 101..200.  With 2 places
    the room freed by an arrival is usable one step later only, so pairs go every
    other step: arrivals 101, 103, ..., 299."""
    assert storage_capacity_veh([15.0], [1.0], flow_capacity_per_step=np.array([2.0]),
                                freeflow_steps=np.array([1.0])).tolist() == [4]
    assert storage_capacity_veh([15.0], [1.0]).tolist() == [2]  # without the flow term
    net = _feeder_and_short_link(7200.0)
    d = Demand.from_routes([[0, 1]] * 200, np.zeros(200), net)
    r = simulate_queue(net, d, horizon_s=1000, record_step_s=10, record_enter_times=True)
    arrive = np.sort(r.arrive_time_s)
    assert arrive[0] == 101.0 and arrive[-1] == 200.0
    np.testing.assert_array_equal(arrive, 101.0 + np.repeat(np.arange(100), 2))
    assert np.sort(r.enter_time_s[1::2]).tolist() == (100.0 + np.repeat(np.arange(100), 2)).tolist()
    assert r.report["storage_total_veh"] == 800 + 4


def test_flow_capacity_factor_scales_the_outflow():
    """flowCapacityFactor 0.5 halves c: 2 -> 1 veh/s on both links (storage of link 1
    max(2, ceil(1 x 2)) = 2).  One vehicle per step leaves link 0 from step 100 and one
    arrives per step from 101: the 200th arrives at 300 s (at 200 s with the factor
    ignored)."""
    net = _feeder_and_short_link(7200.0)
    d = Demand.from_routes([[0, 1]] * 200, np.zeros(200), net)
    r = simulate_queue(net, d, horizon_s=1000, record_step_s=10, flow_capacity_factor=0.5)
    arrive = np.sort(r.arrive_time_s)
    np.testing.assert_array_equal(arrive, 101.0 + np.arange(200))
    assert r.report["storage_total_veh"] == 800 + 2
    # storageCapacityFactor 0.5 alone halves the cells (800 -> 400 on link 0, 2 -> 1 on
    # link 1, raised to ceil(2 x 2) = 4 by the flow term): arrivals unchanged
    half = simulate_queue(net, d, horizon_s=1000, record_step_s=10, storage_capacity_factor=0.5)
    np.testing.assert_array_equal(np.sort(half.arrive_time_s), 101.0 + np.repeat(np.arange(100), 2))
    assert half.report["storage_total_veh"] == 400 + 4


def test_fractional_flow_accumulator_starts_full():
    """c = 360 veh/h = 0.1 veh/s: floor(c) = 0 whole vehicles per step, and the
    fractional accumulator F (refilled by 0.1 per step while below 1) starts at 1, as in
    MATSim's QueueWithBuffer.  Three vehicles on a 30 m link at 10 m/s (T = 3 steps):
    the first leaves as soon as it may, at 3 s; F is then 0 and takes 10 refills (ends of
    steps 3..12) to reach 1 again: 13 s, then 23 s.  (An accumulator starting at 0 would
    hold the first one until 10 s.)"""
    net = chain([30.0], [360.0])
    d = Demand.from_routes([[0]] * 3, np.zeros(3), net)
    r = simulate_queue(net, d, horizon_s=100, record_step_s=10)
    assert np.sort(r.arrive_time_s).tolist() == [3.0, 13.0, 23.0]
    # the time average on the link: 3 vehicles in [0, 3), 2 in [3, 10) -> step 0 = 2.3
    assert r.link_vehicles[0, :3].tolist() == pytest.approx([2.3, 1.3, 0.3])


def test_arrivals_not_flow_limited_leave_at_once():
    """MATSim's immediate arrival (arrival_flow_limited=False): the last link's flow
    capacity (0.1 veh/s here) does not hold arrivals back, so the three vehicles all
    arrive after the 3 s of free flow; only moves onto a next link use flow capacity."""
    net = chain([30.0], [360.0])
    d = Demand.from_routes([[0]] * 3, np.zeros(3), net)
    r = simulate_queue(net, d, horizon_s=100, record_step_s=10, arrival_flow_limited=False)
    assert r.arrive_time_s.tolist() == [3.0, 3.0, 3.0]
    assert r.max_outflow_ratio.tolist() == [0.0]
    # two links: the first (0.1 veh/s) meters them onto the second (10 m, 1 s), 10 s apart
    net2 = chain([30.0, 10.0], [360.0, 360.0])
    d2 = Demand.from_routes([[0, 1]] * 3, np.zeros(3), net2)
    r2 = simulate_queue(net2, d2, horizon_s=100, record_step_s=10, arrival_flow_limited=False)
    assert np.sort(r2.arrive_time_s).tolist() == [4.0, 14.0, 24.0]


# --------------------------------------------------------------------------------------
# The named steps of the model, one rule each
# --------------------------------------------------------------------------------------
def test_freeflow_steps_rule_i():
    t = np.array([10.0, 10.1, 0.5, 3.0000000001, 30.0 / 10.0])
    assert freeflow_steps(t, 1.0).tolist() == [10, 11, 1, 3, 3]  # ceil, at least one step
    assert freeflow_steps(np.array([10.0, 11.0]), 2.0).tolist() == [5, 6]


def test_flow_capacity_split_rule_iii():
    c = flow_capacity_per_step(np.array([1000.0, 7200.0, 5400.0, 7200.0]), 1.0, 1.0)
    assert c.tolist() == pytest.approx([1000 / 3600, 2.0, 1.5, 2.0])
    whole, frac = split_flow_capacity(c)
    assert whole.tolist() == [0.0, 2.0, 1.0, 2.0]
    assert frac.tolist() == pytest.approx([1000 / 3600, 0.0, 0.5, 0.0])
    assert flow_capacity_per_step(np.array([7200.0]), 2.0, 0.5).tolist() == [2.0]  # 2 s steps, half


def _saturated_passes(acc: FlowAccumulator, steps: int) -> list[int]:
    """Vehicles passed per step when a vehicle is always waiting."""
    out = []
    for _ in range(steps):
        n = 0
        while acc.may_pass(np.array([0]))[0]:
            acc.take(np.array([0]))
            n += 1
        out.append(n)
        acc.refill(1)
    return out


def test_flow_accumulator_never_loses_the_fraction():
    """c = 1000 veh/h = 0.2777 veh/s: F starts at 1 and gains c per step, so after n steps
    1 + floor((n - 1) c) vehicles have passed: exactly 1000 in an hour."""
    c = 1000 / 3600
    acc = FlowAccumulator(*split_flow_capacity(np.array([c])))
    passes = np.cumsum(_saturated_passes(acc, 3600))
    n = np.arange(1, 3601)
    np.testing.assert_array_equal(passes, 1 + np.floor((n - 1) * c + 1e-9))
    assert passes[-1] == 1000
    # c = 1.5: one whole vehicle per step plus one every other step
    acc15 = FlowAccumulator(*split_flow_capacity(np.array([1.5])))
    assert _saturated_passes(acc15, 6) == [2, 1, 2, 1, 2, 1]
    assert acc15.max_per_step.tolist() == [2.0]


def test_flow_accumulator_idle_link_saves_at_most_one_vehicle():
    """An idle link's F stops at 1 (the whole part is never saved): after 10 idle steps a
    1.5 veh/s link passes 2 in a step, not 1.5 x 10."""
    acc = FlowAccumulator(*split_flow_capacity(np.array([1.5])))
    acc.refill(10)
    assert _saturated_passes(acc, 3) == [2, 1, 2]


def test_link_queue_fifo_and_room_from_step_start_rule_ii_iv():
    """Storage 2: vehicles 1 then 0 fill the link at step 0; the place freed by the head
    leaving counts only from the next step (the hole moves back one link per step)."""
    q = LinkQueues(np.array([2]), np.array([3]), n_vehicles=3)
    q.start_step()
    q.push(np.array([0, 0]), np.array([1, 0]), np.array([0, 1]), s=0)
    assert q.room(np.array([0])).tolist() == [0]
    assert q.ready(2).size == 0 and q.ready(3).tolist() == [0]  # free flow: 3 steps (rule i)
    assert q.heads(np.array([0])).tolist() == [1]  # the first in is the head (FIFO)
    q.start_step()
    assert q.pop(np.array([0])).tolist() == [0]  # still holds one vehicle
    assert q.heads(np.array([0])).tolist() == [0]
    assert q.room(np.array([0])).tolist() == [0]  # not usable in this step
    q.start_step()
    assert q.room(np.array([0])).tolist() == [1]
    q.push(np.array([0]), np.array([2]), np.array([0]), s=4)
    assert q.heads(np.array([0])).tolist() == [0] and q.head_ready.tolist() == [3]
    assert q.pop(np.array([0])).tolist() == [0] and q.heads(np.array([0])).tolist() == [2]
    assert q.head_ready.tolist() == [7]  # entered at 4, three steps of free flow
    assert q.pop(np.array([0])).size == 0 and q.occ.tolist() == [0]


def test_departure_buffer_waits_fifo_by_departure():
    """Vehicles 0 and 2 start on link 0, vehicle 1 on link 1; departures at 5, 0, 0 s."""
    buf = DepartureBuffer(np.array([0, 1, 0]), np.array([5.0, 0.0, 0.2]), 1.0, n_links=2)
    assert buf.next_departure() == 0
    assert buf.depart(0) == 1  # vehicle 1 (vehicle 2 departs at 0.2 s -> step 1)
    assert buf.depart(1) == 1 and buf.next_departure() == 5
    links, vehs, rank = buf.admit(lambda links: np.zeros(len(links), np.int64))
    assert links.size == 0  # no room anywhere: all wait
    links, vehs, rank = buf.admit(lambda links: np.ones(len(links), np.int64))
    assert sorted(zip(links.tolist(), vehs.tolist())) == [(0, 2), (1, 1)]
    assert buf.depart(5) == 1
    links, vehs, rank = buf.admit(lambda links: np.full(len(links), 5, np.int64))
    assert links.tolist() == [0] and vehs.tolist() == [0] and rank.tolist() == [0]


def test_capacity_weighted_order_groups_by_next_link_and_favours_capacity():
    """Four vehicles want links 5, 3, 5, 3: they are grouped by next link; two in-links
    of weights 3 and 1 competing for one place: the first wins with probability 3/4."""
    rng = np.random.default_rng(0)
    order = capacity_weighted_order(np.array([5, 3, 5, 3]), np.ones(4), rng)
    assert np.array([5, 3, 5, 3])[order].tolist() == [3, 3, 5, 5]
    assert capacity_weighted_order(np.array([9]), np.ones(1), rng).tolist() == [0]
    n = 20000
    first = sum(int(capacity_weighted_order(np.array([1, 1]), np.array([3.0, 1.0]), rng)[0] == 0)
                for _ in range(n))
    assert abs(first / n - 0.75) < 5 * np.sqrt(0.75 * 0.25 / n)  # five standard errors
