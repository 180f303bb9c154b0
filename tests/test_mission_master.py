"""Column generation over missions (pipeline/planning/mission_master.py): the same LP as
the direct flow LP and the path master, a bound never below the exact optimum, mission
columns that are arc sequences of the network, integral mission flows that are D
feasible UAV paths (independent checker)."""

from __future__ import annotations

import numpy as np
import pytest
from instances import RADIOS, checker_problems, contract_violations, flow_lp_value, late, small

from pipeline.planning import highs
from pipeline.planning.exact import final_allocation, plan_exact
from pipeline.planning.instance import COVER, RECHARGE, Instance
from pipeline.planning.mission_master import MissionMaster, mission_values
from pipeline.planning.network import build_network, decompose_flow
from pipeline.planning.random_instance import evacuation_waves
from pipeline.planning.relaxation import _column_generation, build_master, cut_horizon, solve_relaxation
from pipeline.planning.relaxed import plan_relaxed
from pipeline.planning.rounding import tail_plan
from pipeline.planning.start import start_sites


def waves(seed: int) -> Instance:
    return evacuation_waves(n_areas=6, n_zones=5, n_sites=2, steps=12, drones=2, battery_steps=4, window_steps=3,
                            seed=seed, n_waves=2, first_step=3, spacing_m=700, cutoff_m=1500)


CASES = {
    **{f"small{s}-{r}": (lambda s=s, r=r: small(s, radio=RADIOS[r])) for s in range(4) for r in RADIOS},
    "late4-s0": lambda: late(small(0, steps=12), 4),
    "late6-s1": lambda: late(small(1, steps=12, drones=3), 6),
    "waves1": lambda: waves(1),
    "waves2": lambda: waves(2),
}


def converged_master(inst: Instance) -> tuple[Instance, MissionMaster]:
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    master, _ = build_master(cut, net, "mission")
    assert isinstance(master, MissionMaster)
    r, bound, conv = _column_generation(master, stage=1, deadline=float("inf"), gap_tol=1e-9, rc_tol=1e-9,
                                        history=[], best_bound=float("inf"))
    assert conv and r is not None
    return cut, master


@pytest.mark.parametrize("case", sorted(CASES))
def test_mission_lp_is_the_flow_lp_and_the_path_lp_and_its_bound_is_certified(case):
    inst = CASES[case]()
    mis = solve_relaxation(inst, tie_break="none", master="mission")
    path = solve_relaxation(inst, tie_break="none", master="path")
    lp = flow_lp_value(inst)
    assert mis.converged
    assert mis.lp_value == pytest.approx(lp, rel=1e-6, abs=1e-9)
    assert mis.lp_value == pytest.approx(path.lp_value, rel=1e-6, abs=1e-9)
    # U(α, w) at the master's duals: ≥ the LP optimum, equal to it at convergence
    assert mis.bound >= lp * (1 - 1e-9) - 1e-12
    assert mis.bound == pytest.approx(lp, rel=1e-6, abs=1e-9)
    # x* is a D-unit fleet flow from the start sites: the decomposed paths' weights per site
    start = np.zeros(inst.n_zones)
    for w, arcs in mis.paths:
        start[mis.network.arc_z[arcs[0]]] += w
    np.testing.assert_allclose(start, np.bincount(mis.network.start_zone, minlength=inst.n_zones), atol=1e-7)


@pytest.mark.parametrize("case", ["small0-decay", "small1-paper-literal", "late4-s0", "waves1"])
def test_mission_bound_never_below_the_exact_optimum(case):
    inst = CASES[case]()
    exact = plan_exact(inst, time_limit_s=60)
    mis = solve_relaxation(inst, tie_break="none", master="mission")
    assert mis.bound >= exact.objective * (1 - 1e-6) - 1e-9
    assert mis.lp_value >= exact.objective * (1 - 1e-6) - 1e-9


@pytest.mark.parametrize("case", ["small0-decay", "small2-paper-literal", "late6-s1", "waves2"])
def test_every_mission_column_is_a_feasible_arc_sequence(case):
    cut, master = converged_master(CASES[case]())
    net, B, K = master.net, cut.battery_steps, master.net.steps
    assert master.n_columns > 0
    for arcs in master.mission_arcs:
        s0 = net.arc_from[arcs[0]]
        # starts at a full-battery site state
        assert net.state_b[s0] == B and cut.is_recharge[net.state_z[s0]] and master.row_of_state[s0] >= 0
        # consecutive arcs: one per step, each starting where the last ended
        np.testing.assert_array_equal(net.arc_from[arcs[1:]], net.arc_to[arcs[:-1]])
        np.testing.assert_array_equal(net.arc_k[arcs], net.arc_k[arcs[0]] + np.arange(len(arcs)))
        kinds = net.arc_kind[arcs]
        # only the last arc may recharge; at most B flying steps; ends recharged or at layer K
        assert (kinds[:-1] != RECHARGE).all() and kinds[0] != RECHARGE
        assert (kinds != RECHARGE).sum() <= B
        end = net.arc_to[arcs[-1]]
        assert kinds[-1] == RECHARGE or net.state_k[end] == K
        if kinds[-1] == RECHARGE:
            assert net.state_b[end] == B


def test_the_pricing_dp_values_a_mission_as_its_reduced_cost():
    """The DP's best mission from each start equals the brute-force best over all missions
    enumerated from that state (small0: B = 4), for random duals."""
    cut, master = converged_master(CASES["small0-decay"]())
    net, K = master.net, master.net.steps
    rng = np.random.default_rng(0)
    alpha = rng.uniform(0, 1, (cut.steps, cut.n_zones))
    rho = rng.uniform(-1, 1, master.site_state.size)
    _, M = mission_values(master, alpha, rho)
    out: dict[int, list[int]] = {}
    for a in range(net.n_arcs):
        out.setdefault(int(net.arc_from[a]), []).append(a)

    def best(s: int, first: bool) -> float:  # brute force over all continuations
        if net.state_k[s] == K:
            return 0.0
        vals = []
        for a in out.get(s, []):
            w = alpha[net.arc_k[a], net.arc_z[a]] if net.arc_kind[a] == COVER else 0.0
            t = int(net.arc_to[a])
            if net.arc_kind[a] == RECHARGE:
                if first:
                    continue  # a wait is no mission
                vals.append(w + (rho[master.row_of_state[t]] if net.state_k[t] < K else 0.0))
            else:
                vals.append(w + best(t, False))
        return max(vals) if vals else -np.inf

    for row, s in enumerate(master.site_state.ravel()[: 3 * master.site_state.shape[1]]):
        assert M[row] == pytest.approx(best(int(s), True), abs=1e-12)


@pytest.mark.parametrize("case", ["small0-decay", "small3-paper-literal", "late4-s0", "waves1"])
def test_an_integral_mission_flow_is_d_feasible_uav_paths(case):
    """The converged master with its mission and wait columns integral (a MILP): its
    fleet flow decomposes into D paths, and the plan passes the independent checker."""
    inst = CASES[case]()
    cut, master = converged_master(inst)
    lp = master.h.getLp()
    n = master.h.getNumCol()
    integer = np.zeros(n, dtype=bool)
    integer[np.r_[np.asarray(master.mission_cols, dtype=np.int64), master.wait_cols]] = True
    lp.integrality_ = [highs.highspy.HighsVarType.kInteger if v else highs.highspy.HighsVarType.kContinuous
                       for v in integer]
    h = highs.new_highs(False)
    h.passModel(lp)
    r = highs.run(h, is_mip=True)
    assert r.x is not None
    flow = master.arc_flow(np.asarray(r.x))
    plan = tail_plan(inst, decompose_flow(master.net, flow, inst.drones))
    alloc = final_allocation(inst, plan).allocation
    assert contract_violations(inst, plan, alloc) == []
    assert checker_problems(inst, plan, alloc, "relaxed") == []


@pytest.mark.parametrize("case", ["small1-decay", "waves2"])
def test_relaxed_strategy_over_missions_plans_feasibly_with_the_same_lp(case):
    inst = CASES[case]()
    res = plan_relaxed(inst, model="missions", time_limit_s=60)
    ref = plan_relaxed(inst, model="paths", time_limit_s=60)
    assert res.report["lp_value"] == pytest.approx(ref.report["lp_value"], rel=1e-6, abs=1e-9)
    assert res.upper_bound >= res.objective - 1e-9
    assert checker_problems(inst, res.plan, res.allocation, "relaxed") == []


@pytest.mark.parametrize(("case", "master", "stabilization"), [
    ("small2-decay", "mission", "auto"), ("late6-s1", "mission", "auto"),
    ("small1-paper-literal", "mission-cont", "none"), ("waves2", "mission-cont", "none"),
])
def test_stabilised_mission_column_generation_ends_at_the_same_lp(case, master, stabilization):
    """Wentges smoothing and dual steps price full paths, whose missions become columns;
    ``mission-cont`` adds the missions of the best continuations: the same LP optimum
    and a bound at it."""
    inst = CASES[case]()
    mis = solve_relaxation(inst, tie_break="none", master=master, stabilization=stabilization)
    lp = flow_lp_value(inst)
    assert mis.converged
    assert mis.lp_value == pytest.approx(lp, rel=1e-6, abs=1e-9)
    assert mis.bound >= lp * (1 - 1e-9) - 1e-12 and mis.bound == pytest.approx(lp, rel=1e-6, abs=1e-9)
