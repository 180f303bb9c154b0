"""The relaxation-based planner: bound >= exact optimum >= relaxed plan, plans feasible."""

from __future__ import annotations

import numpy as np
import pytest
from instances import contract_violations, small

from pipeline.errors import InstanceError
from pipeline.planning import highs
from pipeline.planning.exact import plan_exact
from pipeline.planning.flow_model import build_model
from pipeline.planning.lagrangian import lagrangian_bound
from pipeline.planning.network import build_network
from pipeline.planning.relaxed import dual_multipliers, plan_relaxed


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_bound_exact_relaxed_order_and_feasible(seed):
    inst = small(seed)
    exact = plan_exact(inst, time_limit_s=30)
    for rounding in ("flow", "paper"):
        res = plan_relaxed(inst, rounding=rounding, method="ipm", model="full")
        assert res.upper_bound >= exact.objective - 1e-6 * max(1, exact.objective)
        assert exact.objective >= res.objective - 1e-6 * max(1, exact.objective)
        assert res.gap == pytest.approx(1 - res.objective / res.upper_bound, abs=1e-9)
        assert contract_violations(inst, res.plan, res.allocation) == []
        assert res.report["rounding"] == rounding
        assert res.report["size"]["arcs"] > 0 and res.report["size"]["nnz"] > 0
        if rounding == "paper":
            assert res.report["teleports"] >= 0 and res.report["battery_violations"] >= 0


def test_relaxation_is_tight_somewhere_and_lagrangian_matches_lp():
    inst = small(1)
    net = build_network(inst)
    m = build_model(inst, network=net)
    r = highs.solve(m.c, m.A, m.row_lo, m.row_hi, m.col_lo, m.col_hi, solver="simplex")
    alpha, w = dual_multipliers(m, r.row_dual, inst)
    assert lagrangian_bound(inst, net, alpha, w)["bound"] == pytest.approx(r.objective, rel=1e-6)


def test_larger_instance_feasible_with_gap_reported():
    inst = small(7, n_areas=20, n_zones=12, n_sites=3, steps=20, drones=4, battery_steps=6, window_steps=4)
    res = plan_relaxed(inst, model="full")
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert 0 <= res.gap <= 1 and np.isfinite(res.upper_bound)
    assert res.solve_seconds > 0 and res.status == "Optimal"


def test_bad_method_is_an_instance_error():
    with pytest.raises(InstanceError, match="method"):
        plan_relaxed(small(0), method="barrier")


@pytest.mark.parametrize("radio", ["decay", "paper"])
def test_pooled_relaxation_bounds_the_full_lp_and_plans_are_feasible(radio):
    inst = small(2, radio=radio)
    full = plan_relaxed(inst, method="simplex", model="full", improve_rounds=0)
    pooled = plan_relaxed(inst, model="pooled", method="ipm")
    exact = plan_exact(inst, time_limit_s=30)
    assert pooled.report["bounds"]["pooled_lp"] >= full.report["bounds"]["lp"] - 1e-7
    assert pooled.upper_bound >= exact.objective - 1e-7 >= pooled.objective - 2e-7
    assert contract_violations(inst, pooled.plan, pooled.allocation) == []
    assert pooled.report["method"].startswith("relaxed-pooled")


def test_local_search_never_worsens_the_rounded_plan():
    inst = small(1, radio="paper")
    base = plan_relaxed(inst, method="ipm", model="full", improve_rounds=0)
    better = plan_relaxed(inst, method="ipm", model="full", improve_rounds=2)
    assert better.objective >= base.objective - 1e-9
    assert better.report["local_search_tried"] >= 1
    assert contract_violations(inst, better.plan, better.allocation) == []
