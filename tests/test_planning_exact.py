"""The exact planner: flow MILP vs the paper-literal per-UAV MILP, plans obey the contract."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.planning.allocation import min_avg_per_vehicle_mbps
from pipeline.planning.exact import paper_literal_model, plan_exact
from pipeline.planning.flow_model import build_model, build_network, decompose_flow, lagrangian_bound, plan_to_flow
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Allocation, Instance, Plan
from pipeline.planning.random_instance import random_instance


def small(seed: int, **kw) -> Instance:
    args = dict(n_areas=6, n_zones=5, n_sites=2, steps=10, drones=2, battery_steps=4, window_steps=3,
                seed=seed, spacing_m=700)
    args.update(kw)
    return random_instance(**args)


def contract_violations(inst: Instance, plan: Plan, alloc: Allocation) -> list[str]:
    """The contract's plan and allocation rules, checked independently of the planner."""
    bad = []
    D, K = plan.action.shape
    B = inst.battery_steps
    if (D, K) != (inst.drones, inst.steps):
        return [f"plan shape {(D, K)}"]
    links = {tuple(x) for x in inst.links.tolist()}
    for d in range(D):
        if not inst.is_recharge[plan.zone[d, 0]]:
            bad.append(f"UAV {d} does not start at a site")
        b = B
        for k in range(K):
            a, z, z2 = plan.action[d, k], plan.zone[d, k], plan.to_zone[d, k]
            if k and z != plan.to_zone[d, k - 1]:
                bad.append(f"UAV {d} teleports at step {k}")
            if a == TRAVEL:
                if (z, z2) not in links:
                    bad.append(f"UAV {d} travels off-link at {k}")
            elif z != z2:
                bad.append(f"UAV {d} moves without travelling at {k}")
            if a == RECHARGE:
                if not inst.is_recharge[z]:
                    bad.append(f"UAV {d} recharges off-site at {k}")
                b = B
            else:
                b -= 1
            if b < 0 or plan.battery_after[d, k] != b:
                bad.append(f"UAV {d} battery {plan.battery_after[d, k]} (expected {b}) at {k}")
    cov = plan.coverage_count(inst.n_zones)
    tot = np.zeros((K, inst.n_zones))
    np.add.at(tot, (alloc.step, alloc.zone), alloc.share)
    if (tot > np.minimum(1, cov) + 1e-9).any():
        bad.append("allocation exceeds min(1, covering UAVs)")
    if len(alloc.share) and ((inst.T_mbps[alloc.area, alloc.zone] <= 0).any() or (alloc.share <= 0).any()):
        bad.append("share on a pair with T = 0 or share <= 0")
    return bad


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_exact_proves_optimality_and_obeys_contract(seed):
    inst = small(seed)
    res = plan_exact(inst, time_limit_s=30)
    assert res.status == "Optimal" and res.proven_optimal
    assert res.gap <= 1e-5
    assert res.objective > 0
    assert res.objective <= res.upper_bound * (1 + 1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert res.objective == pytest.approx(min_avg_per_vehicle_mbps(inst, res.allocation))
    assert {"size", "method"} <= set(res.report)


@pytest.mark.parametrize("seed", [0, 5])
def test_paper_literal_milp_has_the_same_optimum(seed):
    inst = small(seed, steps=8)
    flow = plan_exact(inst, time_limit_s=30)
    paper = plan_exact(inst, time_limit_s=60, formulation="paper")
    assert paper.status == "Optimal"
    assert paper.objective == pytest.approx(flow.objective, rel=1e-5, abs=1e-7)
    assert contract_violations(inst, paper.plan, paper.allocation) == []


def test_paper_literal_model_shape():
    inst = small(0, steps=6)
    prob, v = paper_literal_model(inst)
    assert len(v["gamma"]) == inst.drones and v["gamma"][0].shape == (6, inst.n_zones)
    assert prob.is_mixed_integer()


def test_flow_decomposition_round_trip_is_deterministic():
    inst = small(1)
    net = build_network(inst)
    res = plan_exact(inst, time_limit_s=30)
    flow = plan_to_flow(net, res.plan)
    again = decompose_flow(net, flow, inst.drones)
    assert np.array_equal(plan_to_flow(net, again), flow)
    again2 = decompose_flow(net, flow, inst.drones)
    for f in ("action", "zone", "to_zone", "battery_after"):
        assert np.array_equal(getattr(again, f), getattr(again2, f))


def test_pruned_network_keeps_only_live_states():
    inst = small(2)
    net = build_network(inst)
    B, K = inst.battery_steps, inst.steps
    # every layer-0 state is a site with a full battery
    first = net.state_k == 0
    assert inst.is_recharge[net.state_z[first]].all() and (net.state_b[first] == B).all()
    # every non-final state has an out-arc, every non-initial state an in-arc
    has_out = np.zeros(net.n_states, bool)
    has_out[net.arc_from] = True
    has_in = np.zeros(net.n_states, bool)
    has_in[net.arc_to] = True
    assert has_out[net.state_k < K].all() and has_in[net.state_k > 0].all()


@pytest.mark.parametrize("seed", [0, 4])
def test_lagrangian_bound_holds_for_any_multipliers(seed):
    inst = small(seed)
    opt = plan_exact(inst, time_limit_s=30).objective
    net = build_network(inst)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        alpha = rng.exponential(rng.uniform(0.01, 5), size=(inst.steps, inst.n_zones))
        w = rng.exponential(1.0, size=inst.N.shape)
        assert lagrangian_bound(inst, net, alpha, w)["bound"] >= opt - 1e-7


def test_window_formulations_agree():
    inst = small(3, window_steps=5)
    from pipeline.planning import highs

    vals = []
    for window in ("direct", "cumsum"):
        m = build_model(inst, window=window)
        r = highs.solve(m.c, m.A, m.row_lo, m.row_hi, m.col_lo, m.col_hi, solver="simplex")
        vals.append(r.objective)
    assert vals[0] == pytest.approx(vals[1], rel=1e-7)
