"""``optimized`` (issue 19): its bound is never below the exact optimum, its plans pass
the independent checker, late traffic and unknown bounds never crash, the gap is
1 − objective/bound; the evacuation-wave generator keeps its promises."""

from __future__ import annotations

import numpy as np
import pytest
from instances import RADIOS, checker_problems, contract_violations, late, reference_objective, small

from pipeline.planning import full_milp, optimized
from pipeline.planning.exact import plan_exact
from pipeline.planning.instance import Instance
from pipeline.planning.metrics import strategy_metrics
from pipeline.planning.optimized import plan_optimized
from pipeline.planning.random_instance import evacuation_waves
from pipeline.planning.run import run_strategy

MID = dict(n_areas=20, n_zones=12, n_sites=3, steps=20, drones=4, battery_steps=6, window_steps=4)


def with_N(inst: Instance, N: np.ndarray) -> Instance:
    return Instance(T_mbps=inst.T_mbps, N=N, is_recharge=inst.is_recharge, links=inst.links,
                    drones=inst.drones, battery_steps=inst.battery_steps, window_steps=inst.window_steps)


def holes(inst: Instance) -> Instance:
    """``inst`` with steps 3-5 empty (N = 0 inside windows)."""
    N = inst.N.copy()
    N[:, 3:6] = 0.0
    return with_N(inst, N)


CASES = {
    "seed0": lambda: small(0),
    "seed1": lambda: small(1),
    "seed2": lambda: small(2),
    "seed3-holes": lambda: holes(small(3)),
    "seed2-paper-literal": lambda: small(2, radio=RADIOS["paper-literal"]),
    "seed1-late4": lambda: late(small(1, steps=10), 4),
    "seed1-waves": lambda: evacuation_waves(n_areas=6, n_zones=5, n_sites=2, steps=12, drones=2, battery_steps=4,
                                            window_steps=3, seed=1, n_waves=2, first_step=3, spacing_m=700,
                                            cutoff_m=1500),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bound_never_below_the_exact_optimum_and_the_plan_is_feasible(case):
    inst = CASES[case]()
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    res = plan_optimized(inst, time_limit_s=10)
    tol = 1e-6 * max(1.0, exact.objective)
    assert res.upper_bound >= exact.objective - tol
    assert res.objective <= exact.objective + tol
    assert reference_objective(inst, res.allocation) == pytest.approx(res.objective, rel=1e-6, abs=1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert res.gap == pytest.approx(1 - res.objective / res.upper_bound if res.upper_bound > 1e-12 else 0.0,
                                    abs=1e-9)
    first = res.levels[0]
    assert {k: first[k] for k in ("level", "value", "bound")} == {"level": 1, "value": res.objective,
                                                                  "bound": res.upper_bound}
    assert first["gap"] == pytest.approx(res.gap, abs=1e-12)
    assert res.bound_reason == ""


@pytest.mark.parametrize("case", ["seed0", "seed1", "seed2"])
def test_on_small_instances_the_restricted_milp_finds_the_optimum(case):
    """On these the generated columns hold an optimal plan: the gap to exact is closed."""
    inst = CASES[case]()
    exact = plan_exact(inst, time_limit_s=60)
    res = plan_optimized(inst, time_limit_s=10)
    assert res.objective == pytest.approx(exact.objective, rel=1e-6, abs=1e-9)
    assert "restricted MILP" in res.report["integer_plan"]


@pytest.mark.parametrize("seed", [0, 4])
def test_plans_pass_the_independent_checker(seed):
    inst = small(seed, **MID)
    res = plan_optimized(inst, time_limit_s=15)
    extra = {"upper_bound": res.upper_bound, "gap": res.gap}
    problems = checker_problems(inst, res.plan, res.allocation, "optimized", extra)
    assert problems == []
    assert 0.0 <= res.gap <= 1.0 and res.upper_bound >= res.objective


def test_traffic_from_step_60_plans_and_serves_every_servable_pair():
    inst = late(small(1, steps=66), 60)
    assert not inst.N[:, :60].any() and inst.servable().any()
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal and exact.objective > 0  # a plan can serve every servable pair ...
    # 20 s: at 10 s the MILP's start condition (> 5 s left past the search's share) failed at
    # load 5 once the stay floor's LP (0.1-0.3 s here) came first: the rounding's 3.664 was kept
    res = plan_optimized(inst, time_limit_s=20)
    assert res.objective == pytest.approx(exact.objective, rel=1e-6)  # ... and this one does
    assert reference_objective(inst, res.allocation) == pytest.approx(res.objective, rel=1e-6)
    assert res.plan.steps == 66 and contract_violations(inst, res.plan, res.allocation) == []
    assert np.isfinite(res.upper_bound) and res.upper_bound >= exact.objective * (1 - 1e-6)


def test_nothing_servable_gives_objective_and_bound_zero():
    inst = small(0)
    inst = with_N(inst, np.zeros_like(inst.N))
    res = plan_optimized(inst, time_limit_s=10)
    assert (res.objective, res.upper_bound, res.gap) == (0.0, 0.0, 0.0)
    assert contract_violations(inst, res.plan, res.allocation) == []


def test_an_unknown_bound_is_nan_with_a_reason_and_no_metric_row(monkeypatch):
    """If column generation ends without master duals (deadline), the plan still comes
    (the greedy first columns), the bound is nan with a reason, and the metrics table
    has no upper_bound / gap rows (no non-finite value reaches publish)."""
    # (the stay floor's U(α, w), a bound candidate since session 8, is computed inside
    # _lp_bound since session 18: none here either)
    monkeypatch.setattr(optimized, "_lp_bound", lambda master, st, **kw: (None, float("inf"), False))
    monkeypatch.setattr(full_milp, "MAX_COLUMNS", 0)  # nor the whole MILP's (tests/test_full_milp.py)
    inst = small(2)
    res = plan_optimized(inst, time_limit_s=10)
    assert np.isnan(res.upper_bound) and np.isnan(res.gap) and "no certified bound" in res.bound_reason
    assert res.levels[0]["bound"] is None
    assert contract_violations(inst, res.plan, res.allocation) == []
    out = run_strategy(inst, "optimized", time_limit_s=10)
    m = strategy_metrics(inst, out.plan, out.allocation, strategy="optimized", extra=out.extra)
    assert not {"upper_bound", "gap"} & set(m["metric"])
    assert np.isfinite(m["value"].to_numpy(dtype=float)).all()


def test_evacuation_waves_arrive_at_different_times_from_first_step():
    kw = dict(n_areas=60, n_zones=16, n_sites=3, steps=40, drones=3, battery_steps=6, window_steps=5, seed=7,
              n_waves=3, first_step=10)
    a, b = evacuation_waves(**kw), evacuation_waves(**kw)
    np.testing.assert_array_equal(a.N, b.N)
    np.testing.assert_array_equal(a.T_mbps, b.T_mbps)
    assert not a.N[:, :10].any() and a.N.any()
    first = np.array([np.flatnonzero(row)[0] for row in a.N if row.any()])
    assert len(np.unique(first)) >= 2  # parts of the area fill at different steps
    assert (a.T_mbps > 0).mean() < 0.5  # a sparse radio
    assert evacuation_waves(**{**kw, "seed": 8}).N.tolist() != a.N.tolist()


def test_a_milp_plan_that_leaves_a_pair_at_zero_loses_to_the_papers_rounding(monkeypatch):
    """Seen at full size on late-wave instances: the restricted MILP's best plan left a
    servable pair at 0 while the LP served every pair.  Forced here: the MILP 'returns'
    a fleet that only recharges at its sites (eq. 10 = 0 on pairs away from the sites);
    the paper's rounding of the LP is then kept, and the plan serves every pair."""
    from pipeline.planning.instance import RECHARGE, Plan
    from pipeline.planning.network import plan_arcs

    inst = small(1, **MID)

    def grounded(master, st, first, **kw):
        net, cut = master.net, master.instance
        site = np.asarray(net.start_zone)[:, None].repeat(cut.steps, axis=1)
        plan = Plan(action=np.full(site.shape, RECHARGE, dtype=np.int8), zone=site, to_zone=site,
                    battery_after=np.full(site.shape, cut.battery_steps))
        return plan_arcs(net, plan), 0.0, "forced: grounded"

    monkeypatch.setattr(optimized, "_integer_plan", grounded)
    res = plan_optimized(inst, time_limit_s=60)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert res.objective > 0 and res.objective == pytest.approx(reference_objective(inst, res.allocation), rel=1e-6)
    assert "paper rounding" in res.report["method"] or "paper rounding" in str(res.report)
    assert any(h.get("stage") == "candidates" for h in res.report["history"])


@pytest.mark.parametrize("case", ["seed0", "seed2"])
def test_a_share_pool_keeps_the_bound_valid_and_the_integer_phase_over_every_share(case):
    """With a pool of one zone per (a,k) the column generation prices the other shares
    (share_pool.py); the bound stays ≥ the exact optimum, and since the integer phase opens
    every share again, the restricted MILP still finds the optimum on these instances."""
    inst = CASES[case]()
    exact = plan_exact(inst, time_limit_s=60)
    res = plan_optimized(inst, time_limit_s=10, share_pool=1)
    tol = 1e-6 * max(1.0, exact.objective)
    assert res.upper_bound >= exact.objective - tol
    assert res.objective == pytest.approx(exact.objective, rel=1e-6, abs=1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []
