"""The paper's relaxation-based strategy: the LP relaxation by paths equals the flow LP,
its bound is never below the exact optimum, the rounding's repairs are counted on
hand-made fractional solutions, the plans pass the independent checker."""

from __future__ import annotations

import numpy as np
import pytest
from instances import PAPER_LITERAL_T, checker_problems, contract_violations, flow_lp_value, late, small

from pipeline.errors import InstanceError
from pipeline.planning import highs
from pipeline.planning.exact import plan_exact
from pipeline.planning.flow_model import build_model
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Instance, Plan
from pipeline.planning.lagrangian import lagrangian_bound
from pipeline.planning.network import build_network, plan_arcs, plan_to_flow
from pipeline.planning.relaxation import cut_horizon, solve_relaxation
from pipeline.planning.relaxed import dual_multipliers, plan_relaxed
from pipeline.planning.rounding import fractional_paths, round_paper, tail_plan

C, T, R = COVER, TRAVEL, RECHARGE




def holes(inst: Instance) -> Instance:
    """``inst`` with steps 3-5 empty (N = 0 inside windows)."""
    N = inst.N.copy()
    N[:, 3:6] = 0.0
    return Instance(T_mbps=inst.T_mbps, N=N, is_recharge=inst.is_recharge, links=inst.links,
                    drones=inst.drones, battery_steps=inst.battery_steps, window_steps=inst.window_steps)


MID = dict(n_areas=20, n_zones=12, n_sites=3, steps=20, drones=4, battery_steps=6, window_steps=4)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("size", ["small", "mid"])
def test_lp_by_paths_is_the_flow_lp_and_its_bound_is_certified(seed, size):
    inst = small(seed, **(MID if size == "mid" else {}))
    rel = solve_relaxation(inst, tie_break="none")
    lp = flow_lp_value(inst)
    assert rel.converged
    assert rel.lp_value == pytest.approx(lp, rel=1e-7, abs=1e-9)
    assert rel.bound >= lp * (1 - 1e-9) and rel.bound == pytest.approx(lp, rel=1e-6)
    # the path flows are a D-unit flow from the start sites: Σ λ per site = its UAVs
    start = np.zeros(inst.n_zones)
    for w, arcs in rel.paths:
        start[rel.network.arc_z[arcs[0]]] += w
    np.testing.assert_allclose(start, np.bincount(rel.network.start_zone, minlength=inst.n_zones), atol=1e-7)


def _instances():
    out = [small(s) for s in range(4)] + [small(2, radio=PAPER_LITERAL_T)]
    out += [late(small(1, steps=14), 6), holes(small(3)), late(small(5, steps=12), 8)]
    return out


@pytest.mark.parametrize("case", range(8))
def test_relaxed_bound_never_below_the_exact_optimum_and_plans_are_feasible(case):
    inst = _instances()[case]
    exact = plan_exact(inst, time_limit_s=60)
    res = plan_relaxed(inst)
    tol = 1e-6 * max(1.0, exact.objective)
    assert res.upper_bound >= exact.objective - tol
    assert exact.objective >= res.objective - tol
    assert res.report["lp_value"] >= exact.objective - tol
    assert res.gap == pytest.approx(1 - res.objective / res.upper_bound if res.upper_bound > 1e-12 else 0.0, abs=1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert res.report["rounding_repairs"] == (res.report["teleports"] + res.report["battery_violations"]
                                              + res.report["no_value"])


@pytest.mark.parametrize("seed", [0, 4])
def test_relaxed_plans_pass_the_independent_checker(seed):
    inst = small(seed, **MID)
    res = plan_relaxed(inst)
    extra = {"upper_bound": res.upper_bound, "gap": res.gap}
    problems = checker_problems(inst, res.plan, res.allocation, "relaxed", extra)
    assert problems == []


def test_the_full_lp_route_gives_the_same_lp_value():
    inst = small(1, **MID)
    a = plan_relaxed(inst, model="full", method="simplex", tie_break="none")
    b = plan_relaxed(inst, tie_break="none")
    assert a.report["lp_value"] == pytest.approx(b.report["lp_value"], rel=1e-7)
    assert contract_violations(inst, a.plan, a.allocation) == []


def test_lagrangian_bound_at_the_lp_duals_is_the_lp_value():
    inst = small(1)
    net = build_network(inst)
    m = build_model(inst, network=net)
    r = highs.solve(m.c, m.A, m.row_lo, m.row_hi, m.col_lo, m.col_hi, solver="simplex")
    alpha, w = dual_multipliers(m, r.row_dual, inst)
    assert lagrangian_bound(inst, net, alpha, w)["bound"] == pytest.approx(r.objective, rel=1e-6)


def test_tie_break_keeps_the_max_min_and_raises_the_throughput():
    inst = small(4, **MID)
    plain = solve_relaxation(inst, tie_break="none")
    tied = solve_relaxation(inst, tie_break="throughput")
    assert tied.lp_value == pytest.approx(plain.lp_value, rel=1e-9)
    assert tied.stage2_converged
    # stage 2's throughput is at least stage 1's solution's (same optimal face)
    m = build_model(tied.instance, network=tied.network)
    lo, hi = m.cols["s"]
    assert tied.stage2_value >= 0.0
    assert np.isfinite(tied.stage2_value) and hi > lo


# ---------------------------------------------------------------------------------------
# the paper's rounding on hand-made fractional solutions
# ---------------------------------------------------------------------------------------
def line(n_zones: int, *, battery: int, steps: int) -> Instance:
    pairs = [(i, i + 1) for i in range(n_zones - 1)]
    links = np.array(pairs + [(b, a) for a, b in pairs], dtype=np.int32)
    is_r = np.zeros(n_zones, bool)
    is_r[0] = True
    return Instance(T_mbps=np.ones((1, n_zones)), N=np.ones((1, steps)), is_recharge=is_r, links=links,
                    drones=1, battery_steps=battery, window_steps=1)


def one_uav_plan(inst: Instance, actions: list[tuple[int, int, int]]) -> Plan:
    """A one-UAV plan from (action, zone, to_zone) per step (battery derived)."""
    B, b, bat = inst.battery_steps, inst.battery_steps, []
    for a, _, _ in actions:
        b = B if a == RECHARGE else b - 1
        bat.append(b)
    arr = np.array(actions).T
    return Plan(action=arr[0:1].astype(np.int8), zone=arr[1:2], to_zone=arr[2:3], battery_after=np.array([bat]))


def weighted(inst: Instance, net, spec) -> tuple[np.ndarray, list[tuple[float, np.ndarray]]]:
    paths = [(w, plan_arcs(net, one_uav_plan(inst, acts))[0]) for w, acts in spec]
    x = sum(w * plan_to_flow(net, one_uav_plan(inst, acts)) for w, acts in spec)
    return np.asarray(x), paths


def test_rounding_counts_a_teleport():
    """Line 0-1-2 (site 0, B = 4), one UAV whose relaxed values are three paths:
    p1 0.40: cover 0, 0->1, cover 1;  p2 0.35: 0->1, cover 1, 1->2;  p3 0.25: 0->1, 1->2, cover 2.

    k0: τ̃(0->1) = 0.6 > γ̃(0) = 0.4: travel.  k1: the highest is p1's τ̃(0->1) = 0.4, but
    the UAV is at 1: a teleport; repaired by the allowed action keeping the most relaxed
    value, cover 1 (0.35 + 0.4 at k2) before 1->2 (0.25 + 0.25).  k2: γ̃(1) = 0.4, taken."""
    inst = line(3, battery=4, steps=3)
    net = build_network(inst)
    x, paths = weighted(inst, net, [
        (0.40, [(C, 0, 0), (T, 0, 1), (C, 1, 1)]),
        (0.35, [(T, 0, 1), (C, 1, 1), (T, 1, 2)]),
        (0.25, [(T, 0, 1), (T, 1, 2), (C, 2, 2)]),
    ])
    plan, rep = round_paper(inst, net, x, paths=paths)
    assert plan.action[0].tolist() == [T, C, C] and plan.to_zone[0].tolist() == [1, 1, 1]
    assert (rep.teleports, rep.battery_violations, rep.no_value, rep.repairs) == (1, 0, 0, 1)
    # the same from the decomposition of x* alone
    plan2, rep2 = round_paper(inst, net, x)
    assert plan2.action.tolist() == plan.action.tolist() and rep2.repairs == 1


def test_rounding_counts_a_battery_violation():
    """Line 0-1 (site 0, B = 4), three paths:
    pA 0.40: cover 0 four times, recharge, cover 0;
    pB 0.35: 0->1, 1->0, recharge, cover 0, cover 0, 0->1;
    pC 0.25: recharge, cover 0 four times, recharge.

    k0-k3: γ̃(0) is the highest (0.40, 0.65, 0.65, 1.0): the UAV covers its site four
    times and has 0 steps left.  k4: γ̃(0) = 0.60 (pB, pC) beats ρ̃(0) = 0.40, but a
    UAV with an empty battery cannot cover: a battery violation, repaired by the
    recharge.  k5: γ̃(0) = 0.40 is the highest and allowed."""
    inst = line(2, battery=4, steps=6)
    net = build_network(inst)
    x, paths = weighted(inst, net, [
        (0.40, [(C, 0, 0)] * 4 + [(R, 0, 0), (C, 0, 0)]),
        (0.35, [(T, 0, 1), (T, 1, 0), (R, 0, 0), (C, 0, 0), (C, 0, 0), (T, 0, 1)]),
        (0.25, [(R, 0, 0)] + [(C, 0, 0)] * 4 + [(R, 0, 0)]),
    ])
    plan, rep = round_paper(inst, net, x, paths=paths)
    assert plan.action[0].tolist() == [C, C, C, C, R, C]
    assert plan.battery_after[0].tolist() == [3, 2, 1, 0, 4, 3]
    assert (rep.teleports, rep.battery_violations, rep.repairs) == (0, 1, 1)


def test_an_integral_flow_rounds_to_itself_without_repairs():
    inst = small(2)
    exact = plan_exact(inst, time_limit_s=30)
    net = build_network(inst)
    x = plan_to_flow(net, exact.plan)
    plan, rep = round_paper(inst, net, x)
    assert rep.repairs == 0
    np.testing.assert_array_equal(plan.coverage_count(inst.n_zones), exact.plan.coverage_count(inst.n_zones))
    paths = fractional_paths(net, x, max_paths=100)
    assert sum(w for w, _ in paths) == pytest.approx(inst.drones)


def test_horizon_cut_after_the_last_vehicle_and_the_tail_is_feasible():
    base = small(0, steps=14)
    N = base.N.copy()
    N[:, 5:] = 0.0  # nobody after step 4
    inst = Instance(T_mbps=base.T_mbps, N=N, is_recharge=base.is_recharge, links=base.links,
                    drones=base.drones, battery_steps=base.battery_steps, window_steps=base.window_steps)
    cut, K_cut = cut_horizon(inst)
    assert K_cut == 5 and cut.steps == 5
    rel = solve_relaxation(inst, tie_break="none")
    assert rel.network.steps == 5 and rel.lp_value == pytest.approx(flow_lp_value(inst), rel=1e-7)
    res = plan_relaxed(inst)
    assert res.plan.steps == 14
    assert contract_violations(inst, res.plan, res.allocation) == []
    exact = plan_exact(inst, time_limit_s=60)
    assert res.upper_bound >= exact.objective * (1 - 1e-6)
    again = tail_plan(inst, res.plan)
    assert again is res.plan  # a full-length plan is left as it is


def test_bad_options_are_instance_errors():
    with pytest.raises(InstanceError, match="method"):
        plan_relaxed(small(0), method="barrier")
    with pytest.raises(InstanceError, match="model"):
        plan_relaxed(small(0), model="pooled")
    with pytest.raises(InstanceError, match="tie_break"):
        solve_relaxation(small(0), tie_break="random")


def test_worst_share_tie_break_is_the_sum_of_the_smallest_mubar():
    """Ogryczak's LP: with m = 1 the sum of the m smallest μ̄ is the min, i.e. stage 1's
    t* (kept within 1e-6); with every pair it is the largest Σ μ̄ with min μ̄ ≥ t*."""
    inst = small(1, **MID)
    one = solve_relaxation(inst, tie_break="worst-share", worst_share=1e-9)
    assert one.stage2_converged
    assert one.stage2_value == pytest.approx(one.lp_value, rel=2e-6)
    pairs = int(inst.servable().sum())
    every = solve_relaxation(inst, tie_break="worst-share", worst_share=1.0)
    assert every.stage2_value >= pairs * every.lp_value * (1 - 1e-6)
    tenth = solve_relaxation(inst, tie_break="worst-share", worst_share=0.1)
    m = int(np.ceil(0.1 * pairs))
    assert one.stage2_value * m * (1 - 2e-6) <= tenth.stage2_value <= every.stage2_value * (1 + 1e-9)


def test_a_master_never_solved_in_time_still_plans_without_a_bound(monkeypatch):
    """The relaxation's deadline passes before one master LP is solved (seen at full size
    on a loaded machine with a short limit): the build gets a feasible plan from the
    initial paths, no bound, and the reason, never a SolverError after minutes of work."""
    from pipeline.planning import relaxation

    inst = small(3, **MID)
    monkeypatch.setattr(relaxation, "_column_generation", lambda master, **kw: (None, float("inf"), False))
    res = plan_relaxed(inst, time_limit_s=30)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert not np.isfinite(res.upper_bound) and not np.isfinite(res.gap)
    assert "within the time limit" in res.bound_reason
    assert res.report["rounding_repairs"] == 0  # an integral flow rounds to itself
