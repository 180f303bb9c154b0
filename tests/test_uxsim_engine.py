"""The UXsim engine behind the same interface: every vehicle accounted for, and its
vehicle-hours (VH) equal to the queue model's where theory says they must be.

Why they can agree, and by how much they may not (deltan = 1, so UXsim's time step ΔT =
reaction time = 1 s, the queue model's dt):

* free flow: every vehicle spends its free-flow time on each link; the queue model rounds
  each link up to whole steps (rule i), UXsim moves on its ΔT grid, so per link traversal
  the two differ from length / speed by less than ΔT;
* one bottleneck upstream of uncongested links: by Newell's (1993) simplified kinematic
  wave theory, a bottleneck of capacity c discharges at c whether its queue is vertical
  (the point queue) or horizontal (the kinematic wave), so the cumulative exit curve and
  hence the total delay are the same; only where the queue stands differs;
* a small grid with light congestion: the free-flow terms above, plus the queueing delay
  the queue model itself measures.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.traffic.demand import Demand, build_demand, routing_tree
from pipeline.traffic.engine import Network
from pipeline.traffic.queue_model import simulate_queue
from pipeline.traffic.uxsim_engine import platoons, simulate_uxsim


def grid(side: int, seed: int = 0) -> Network:
    rng = np.random.default_rng(seed)
    a, b = [], []
    for i in range(side):
        for j in range(side):
            k = i * side + j
            if j + 1 < side:
                a.append(k), b.append(k + 1)
            if i + 1 < side:
                a.append(k), b.append(k + side)
    u, v = np.r_[a, b], np.r_[b, a]
    L = len(u)
    return Network(u=u, v=v, length_m=rng.uniform(100, 300, L), freespeed_mps=rng.uniform(8, 14, L),
                   lanes=np.ones(L), capacity_veh_per_h=np.full(L, 1800.0), n_nodes=side * side)


@pytest.fixture(scope="module")
def case():
    net = grid(6)
    tree = routing_tree(net, [0, 35])
    d = build_demand(np.arange(net.n_links), net.length_m.copy(), net, tree, vehicles_total=603,
                     departure="rayleigh", response_mean_s=600.0)
    return net, d


def test_every_vehicle_accounted_for(case):
    net, d = case
    x = simulate_uxsim(net, d, horizon_s=3 * 3600, record_step_s=600, deltan=1)
    rep = x.report
    assert rep["vehicles_requested"] == 603 == rep["vehicles_simulated"]
    assert rep["rounding_difference"] == 0
    assert np.array_equal(x.on_network + x.waiting + x.arrived, x.departed)
    assert x.arrived[-1] == 603
    assert x.link_vehicles.shape == (net.n_links, 18)


def test_platoon_rounding_is_reported(case):
    net, d = case
    x = simulate_uxsim(net, d, horizon_s=3 * 3600, record_step_s=600, deltan=5)
    rep = x.report
    assert rep["platoons"] == 121  # round(603 / 5)
    assert rep["vehicles_simulated"] == 605
    assert rep["rounding_difference"] == 2
    assert rep["vehicles_added_by_rounding"] - rep["vehicles_dropped_by_rounding"] == 2
    assert x.arrived[-1] == 605 and x.departed[-1] == 605
    rep_v, req, sim = platoons(d, 5)
    assert req.sum() == 603 and sim.sum() == 605 and len(rep_v) == 121


def corridor() -> Network:
    """3000 m (3 lanes, 5400 veh/h) -> a 300 m bottleneck (1 lane, 1800 veh/h = 0.5 veh/s)
    -> 1500 m (3 lanes, 5400 veh/h), all at 15 m/s: free-flow 200 + 20 + 100 = 320 s."""
    return Network(u=[0, 1, 2], v=[1, 2, 3], length_m=[3000.0, 300.0, 1500.0], freespeed_mps=[15.0] * 3,
                   lanes=[3.0, 1.0, 3.0], capacity_veh_per_h=[5400.0, 1800.0, 5400.0], n_nodes=4)


def test_free_flow_vehicle_hours():
    """30 vehicles 10 s apart never meet the bottleneck's 2 s headway: each spends its
    320 s of free flow in the queue model exactly (every link a whole number of seconds),
    and within ΔT per link (3 s) in UXsim."""
    net = corridor()
    d = Demand.from_routes([[0, 1, 2]] * 30, np.arange(30) * 10.0, net)
    q = simulate_queue(net, d, horizon_s=3600, record_step_s=60)
    x = simulate_uxsim(net, d, horizon_s=3600, record_step_s=60, deltan=1)
    assert x.report["uxsim_time_step_s"] == 1.0
    assert q.vehicle_hours() * 3600 == pytest.approx(30 * 320.0, abs=1e-6)
    assert abs(x.vehicle_hours() * 3600 - 30 * 320.0) <= 30 * 3 * 1.0
    assert x.arrived[-1] == q.arrived[-1] == 30


def test_one_bottleneck_gives_the_same_delay_in_both_models():
    """300 vehicles depart 1 s apart (1 veh/s, above the bottleneck's 0.5 veh/s).
    Vehicle i reaches the bottleneck at 220 + i s and leaves it at 220 + 2i s (one per
    2 s from the first), so its delay is i s: total VH = (300 x 320 + Σ_i i) / 3600 =
    (96000 + 44850) / 3600 = 39.125 h.  The queue model gives it exactly; UXsim the same
    within ΔT per link traversal, 300 x 3 s = 0.25 h (0.64 %)."""
    net = corridor()
    d = Demand.from_routes([[0, 1, 2]] * 300, np.arange(300) * 1.0, net)
    q = simulate_queue(net, d, horizon_s=3600, record_step_s=60)
    x = simulate_uxsim(net, d, horizon_s=3600, record_step_s=60, deltan=1)
    assert q.vehicle_hours() == pytest.approx(39.125, abs=1e-9)
    assert abs(x.vehicle_hours() - 39.125) <= 300 * 3 * 1.0 / 3600
    assert x.arrived[-1] == 300


def test_vehicle_hours_comparable_to_queue_model(case):
    """The grid: |VH_uxsim − VH_queue| <= (Σ ceil(T_l) − Σ T_l) [the queue model's rounding
    up] + traversals x ΔT [UXsim's grid] + (VH_queue − Σ ceil(T_l)) [the queueing delay,
    the same in both at a lone bottleneck]; each term from this run (about 0.27 + 0.72 +
    0.08 h of 11.4 h; observed difference 0.38 h)."""
    net, d = case
    q = simulate_queue(net, d, horizon_s=3 * 3600, record_step_s=600)
    x = simulate_uxsim(net, d, horizon_s=3 * 3600, record_step_s=600, deltan=1)
    T = net.freeflow_time_s[d.route_links]
    free_exact_h, free_steps_h = T.sum() / 3600, np.ceil(T).sum() / 3600
    delay_h = q.vehicle_hours() - free_steps_h
    assert delay_h >= -1e-9  # no vehicle beats its free-flow time (rule i)
    bound_h = (free_steps_h - free_exact_h) + len(d.route_links) * 1.0 / 3600 + delay_h
    assert abs(x.vehicle_hours() - q.vehicle_hours()) <= bound_h
    assert bound_h / q.vehicle_hours() < 0.1  # a tenth at most, where ±35 % was allowed before
    assert x.vehicle_hours() >= free_exact_h - len(d.route_links) * 1.0 / 3600
    # and the links used are the same ones (enforced routes)
    assert np.array_equal(x.link_vehicles.sum(1) > 0, q.link_vehicles.sum(1) > 0)
