"""The exact planner: flow MILP vs the paper-literal per-UAV MILP, plans obey the contract."""

from __future__ import annotations

import numpy as np
import pytest
from instances import contract_violations, reference_objective, small

from pipeline.planning.exact import paper_literal_model, plan_exact
from pipeline.planning.flow_model import build_model
from pipeline.planning.lagrangian import lagrangian_bound
from pipeline.planning.network import build_network, decompose_flow, plan_to_flow


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_exact_proves_optimality_and_obeys_contract(seed):
    inst = small(seed)
    res = plan_exact(inst, time_limit_s=30)
    assert res.status == "Optimal" and res.proven_optimal
    assert res.gap <= 1e-5
    assert res.objective > 0
    assert res.objective <= res.upper_bound * (1 + 1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert res.objective == pytest.approx(reference_objective(inst, res.allocation), rel=1e-6)
    assert {"size", "method"} <= set(res.report)


@pytest.mark.parametrize("seed", [0, 5])
def test_paper_literal_milp_has_the_same_optimum(seed):
    inst = small(seed, steps=8)
    flow = plan_exact(inst, time_limit_s=30)
    paper = plan_exact(inst, time_limit_s=60, formulation="paper")
    assert paper.status == "Optimal"
    assert paper.objective == pytest.approx(flow.objective, rel=1e-5, abs=1e-7)
    assert paper.objective == pytest.approx(reference_objective(inst, paper.allocation), rel=1e-5, abs=1e-7)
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
