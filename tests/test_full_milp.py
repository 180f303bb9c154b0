"""The whole problem's flow MILP from the integer phase's plan (issue 19,
:mod:`pipeline.planning.full_milp`): its size known before it is built, never below its
start, its bound never below the optimum; ``optimized`` certifies small instances whose
LP is far above the integer optimum, and leaves instances above the size alone."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import eq10, flow_lp_value, grounded, scorer_setup

from pipeline.planning import full_milp, optimized
from pipeline.planning.exact import plan_exact
from pipeline.planning.flow_model import build_model
from pipeline.planning.local_search import repair_cover
from pipeline.planning.random_instance import evacuation_waves


def _waves(seed: int, n_areas: int = 12, n_zones: int = 6, steps: int = 10, drones: int = 2, battery_steps: int = 4,
           window_steps: int = 4):
    return evacuation_waves(seed=seed, n_areas=n_areas, n_zones=n_zones, n_sites=2, steps=steps, drones=drones,
                            battery_steps=battery_steps, window_steps=window_steps, n_waves=3, spacing_m=800.0)


#: 12 areas, 6 zones, 10 steps, 2 UAVs: the LP 1.0949, the integer optimum 1.01365 (7.4 % below)
GAP_SEED = 2


@pytest.mark.parametrize("window_steps", [4, 6])  # the direct window (H ≤ 4) and the running sums
def test_the_column_count_is_the_built_models(window_steps):
    inst = _waves(0, n_areas=20, n_zones=9, steps=16, drones=3, window_steps=window_steps)
    cut, net, _ = scorer_setup(inst)
    model = build_model(cut, network=net, integral=True)
    assert full_milp.model_columns(cut, net) == model.A.shape[1]
    assert full_milp.fits(cut, net, max_columns=model.A.shape[1])
    assert not full_milp.fits(cut, net, max_columns=model.A.shape[1] - 1)


def test_the_milp_reaches_the_exact_optimum_and_bounds_it():
    inst = _waves(GAP_SEED)
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    lp = flow_lp_value(inst)
    assert lp > 1.05 * exact.objective  # an instance no LP bound certifies within 5 %
    cut, net, _ = scorer_setup(inst)
    start = grounded(net, cut)
    fm = full_milp.solve_full_milp(cut, net, start, time_limit_s=60, threads=1)
    assert fm.status == "Optimal" and fm.started
    assert fm.objective == pytest.approx(exact.objective, rel=1e-6)
    assert eq10(inst, net, fm.arcs) == pytest.approx(exact.objective, rel=1e-6)
    assert exact.objective * (1 - 1e-9) <= fm.dual_bound <= exact.objective * (1 + 1e-5)
    # the incumbent is a feasible plan: every UAV's arcs chain from its start
    assert np.array_equal(net.arc_from[fm.arcs[:, 1:]], net.arc_to[fm.arcs[:, :-1]])
    assert np.array_equal(net.arc_from[fm.arcs[:, 0]], net.start_state)


def test_a_cut_milp_keeps_its_start_and_a_valid_bound():
    # 40 areas, 12 zones, 24 steps: no proof in a second; the incumbent is at least the start
    inst = _waves(0, n_areas=40, n_zones=12, steps=24, drones=4, battery_steps=6, window_steps=6)
    cut, net, first = scorer_setup(inst)
    start, _ = repair_cover(cut, net, first, deadline=time.perf_counter() + 30)  # every pair served
    start_t = eq10(inst, net, start)
    assert start_t > 0
    fm = full_milp.solve_full_milp(cut, net, start, time_limit_s=1.0, threads=1)
    assert fm.started and fm.arcs is not None and fm.status != "Optimal"
    assert eq10(inst, net, fm.arcs) >= start_t * (1 - 1e-6)
    assert fm.dual_bound >= fm.objective * (1 - 1e-9)
    assert fm.dual_bound >= flow_lp_value(inst) * (1 - 1e-6) or fm.dual_bound > fm.objective


def test_optimized_certifies_a_small_instance_below_its_lp():
    inst = _waves(GAP_SEED)
    exact = plan_exact(inst, time_limit_s=60)
    res = optimized.plan_optimized(inst, time_limit_s=20, workers=1)
    rows = [h for h in res.report["history"] if h.get("stage") == "full-milp"]
    assert rows and rows[0]["status"] == "Optimal"
    assert res.objective == pytest.approx(exact.objective, rel=1e-6)
    assert res.upper_bound >= exact.objective * (1 - 1e-9)
    assert res.gap <= 1e-5  # the column generation's bound alone: the LP, 7.4 % above
    assert res.report["lp_bound"] == pytest.approx(res.upper_bound)


def test_optimized_skips_the_milp_above_its_size(monkeypatch):
    inst = _waves(GAP_SEED)
    monkeypatch.setattr(full_milp, "MAX_COLUMNS", 10)
    res = optimized.plan_optimized(inst, time_limit_s=20, workers=1)
    assert not [h for h in res.report["history"] if h.get("stage") == "full-milp"]
    assert res.upper_bound >= flow_lp_value(inst) * (1 - 1e-6)  # no bound below the LP without it


def test_the_milps_bound_stands_in_for_a_missing_column_generation_bound(monkeypatch):
    # the column generation ends without master duals (as at a deadline): the bound is the MILP's
    monkeypatch.setattr(optimized, "_lp_bound", lambda master, st, **kw: (None, float("inf"), False))
    inst = _waves(GAP_SEED)
    exact = plan_exact(inst, time_limit_s=60)
    res = optimized.plan_optimized(inst, time_limit_s=20, workers=1)
    assert np.isfinite(res.upper_bound) and res.bound_reason == ""
    assert exact.objective * (1 - 1e-9) <= res.upper_bound <= flow_lp_value(inst)
    assert res.objective == pytest.approx(exact.objective, rel=1e-6)
