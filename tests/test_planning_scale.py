"""The fast path at scale: Lagrangian dual bound, greedy dual paths, model choice.

Small instances check the bound against the exact optimum (valid for any multipliers,
and the default planner within 5 % of the optimum); a mid-size flat-radio instance
checks the dual planner certifies its gap itself.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from instances import PAPER_LITERAL_T, RADIOS, contract_violations, small

from pipeline.planning.exact import plan_exact
from pipeline.planning.instance import COVER
from pipeline.planning.lagrangian import (
    capacity_value,
    dual_value,
    greedy_fleet,
    lagrangian_bound,
    minimize_dual,
    normalise_weights,
    plan_dual,
)
from pipeline.planning.network import build_network
from pipeline.planning.random_instance import random_instance
from pipeline.planning.relaxed import plan_relaxed


@functools.cache
def exact_optimum(seed: int, radio: str = "decay") -> float:
    return plan_exact(small(seed, radio=RADIOS[radio]), time_limit_s=30).objective


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("radio", ["decay", "paper-literal"])
def test_dual_planner_bound_valid_and_plan_feasible(seed, radio):
    # (the 5 % claim belonged to the old default: full LP + MILP polish; `optimized` owns it now)
    inst = small(seed, radio=RADIOS[radio])
    opt = exact_optimum(seed, radio)
    res = plan_relaxed(inst, model="dual")
    assert res.upper_bound >= opt * (1 - 1e-6)
    assert res.objective <= opt * (1 + 1e-6)
    assert res.gap == pytest.approx(1 - res.objective / res.upper_bound, abs=1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []


@pytest.mark.parametrize("seed", [0, 2, 5])
def test_dual_value_matches_lagrangian_bound_and_stays_above_optimum(seed):
    inst = small(seed, radio="decay")
    net = build_network(inst)
    opt = exact_optimum(seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        alpha = rng.exponential(rng.uniform(0.01, 3), size=(inst.steps, inst.n_zones))
        w = rng.exponential(1.0, size=inst.N.shape)
        ref = lagrangian_bound(inst, net, alpha, w)["bound"]
        m, arg = capacity_value(inst, normalise_weights(inst, w), net.coverable())
        U, arcs, _ = dual_value(inst, net, alpha, m)
        assert U == pytest.approx(ref, rel=1e-9)
        assert U >= opt - 1e-7
        # the argmax area attains m where m > 0
        k, z = np.nonzero(m > 0)
        assert len(k) > 0
        assert (inst.T_mbps[arg[k, z], z] > 0).all()


@pytest.mark.parametrize("seed", [0, 3])
def test_minimize_dual_lowers_the_bound_but_never_below_the_optimum(seed):
    inst = small(seed, radio=PAPER_LITERAL_T)
    net = build_network(inst)
    opt = exact_optimum(seed, "paper-literal")
    w0 = np.ones_like(inst.N)
    m, _ = capacity_value(inst, normalise_weights(inst, w0), net.coverable())
    start = min(dual_value(inst, net, th * m, m)[0] for th in (0.0, 0.25, 0.5, 0.75, 1.0))
    dr = minimize_dual(inst, net, w0, target=0.5 * opt, iterations=400)
    assert opt - 1e-7 <= dr.bound <= start + 1e-12
    assert dr.evaluations > 5
    # the returned multipliers reproduce the returned bound
    m2, _ = capacity_value(inst, normalise_weights(inst, dr.w), net.coverable())
    assert dual_value(inst, net, dr.alpha, m2)[0] == pytest.approx(dr.bound, rel=1e-9)


def test_greedy_fleet_is_feasible_and_spreads_over_zones():
    inst = small(4, n_areas=20, n_zones=12, n_sites=3, steps=20, drones=4, battery_steps=6, window_steps=4)
    net = build_network(inst)
    m, _ = capacity_value(inst, normalise_weights(inst, np.ones_like(inst.N)), net.coverable())
    plan = greedy_fleet(inst, net, m)
    from pipeline.planning.allocation import allocate_spectrum

    alloc = allocate_spectrum(inst, plan)
    assert contract_violations(inst, plan, alloc.allocation) == []
    assert (plan.action == COVER).sum() > 0 and alloc.objective > 0
    # spreading: every UAV on UAV 0's path covers fewer (k, z) and serves no better
    from pipeline.planning.instance import Plan

    dup = Plan(*(np.repeat(getattr(plan, f)[:1], inst.drones, axis=0)
                 for f in ("action", "zone", "to_zone", "battery_after")))
    distinct = (plan.coverage_count(inst.n_zones) > 0).sum()
    assert distinct > (dup.coverage_count(inst.n_zones) > 0).sum()
    assert alloc.objective >= allocate_spectrum(inst, dup).objective - 1e-9


@pytest.mark.parametrize("seed", [0, 1])
def test_dual_model_bound_valid_and_plan_feasible_on_small(seed):
    inst = small(seed)
    opt = exact_optimum(seed)
    res = plan_relaxed(inst, model="dual")
    assert res.report["method"] == "relaxed-dual"
    assert res.upper_bound >= opt * (1 - 1e-6)
    assert res.objective <= opt * (1 + 1e-6)
    assert res.gap == pytest.approx(1 - res.objective / res.upper_bound, abs=1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []


def test_dual_planner_certifies_gap_on_flat_radio_mid_size():
    # paper radio: T(a,z) flat over the square, the bottleneck at the first steps
    inst = random_instance(n_areas=80, n_zones=25, n_sites=3, steps=40, drones=6, battery_steps=10,
                           window_steps=12, seed=11, radio=PAPER_LITERAL_T)
    net = build_network(inst)
    out = plan_dual(inst, network=net, time_limit_s=60)
    assert contract_violations(inst, out["plan"], out["alloc"].allocation) == []
    assert out["bound"] >= out["alloc"].objective - 1e-9
    gap = 1 - out["alloc"].objective / out["bound"]
    assert gap <= 0.05
    assert out["history"] and out["history"][-1]["bound"] == out["bound"]


@pytest.mark.parametrize("seed", [0, 2])
def test_prefix_bounds_are_valid_and_non_increasing_in_prefix_length(seed):
    from pipeline.planning.lagrangian import prefix_bound

    inst = small(seed)
    opt = exact_optimum(seed)
    bounds = [prefix_bound(inst, k).bound for k in (1, 3, 6, inst.steps)]
    assert all(b >= opt * (1 - 1e-6) for b in bounds)
    assert all(b2 <= b1 * (1 + 1e-6) for b1, b2 in zip(bounds, bounds[1:]))
    # the whole-horizon "prefix" is the full LP relaxation
    full = plan_relaxed(inst, model="full", method="simplex", tie_break="none")
    assert bounds[-1] == pytest.approx(full.report["lp_value"], rel=1e-6)


def test_dual_planner_when_no_vehicle_appears_before_a_late_step():
    base = small(1, steps=14)
    N = base.N.copy()
    N[:, :6] = 0.0  # the first prefixes have nothing to serve: their bound is +inf, skipped
    from pipeline.planning.instance import Instance

    inst = Instance(T_mbps=base.T_mbps, N=N, is_recharge=base.is_recharge, links=base.links,
                    drones=base.drones, battery_steps=base.battery_steps, window_steps=base.window_steps)
    opt = plan_exact(inst, time_limit_s=30).objective
    out = plan_dual(inst, time_limit_s=30, prefix_steps=(2, 5, 10, 14))
    assert np.isfinite(out["bound"]) and out["bound"] >= opt * (1 - 1e-6)
    assert out["alloc"].objective <= opt * (1 + 1e-6)
    assert contract_violations(inst, out["plan"], out["alloc"].allocation) == []
    assert [h["prefix_steps"] for h in out["history"] if "prefix_steps" in h][0] == 2


@pytest.mark.parametrize("k_end,length", [(10, 1), (10, 3), (8, 2), (4, 4)])
def test_window_bounds_are_valid(k_end, length):
    from pipeline.planning.lagrangian import prefix_bound, window_instance

    inst = small(2)
    opt = exact_optimum(2)
    sub, warm, k0 = window_instance(inst, k_end, length)
    assert warm == min(inst.battery_steps, k0)
    kept = np.flatnonzero(sub.servable().any(axis=0))
    assert kept.min() >= warm + (k_end - length - k0) and kept.max() < sub.steps
    pb = prefix_bound(inst, k_end, length=length)
    assert pb.bound >= opt * (1 - 1e-6)
    assert pb.w[:, : k_end - length].sum() == 0 and pb.w[:, k_end:].sum() == 0


def test_late_bottleneck_is_bounded_by_a_window_lp():
    # vehicles only late: prefixes short of step 12 see nothing; the window LP near the
    # bottleneck bounds it
    base = small(3, steps=16)
    N = base.N.copy()
    N[:, :9] = 0.0
    from pipeline.planning.instance import Instance

    inst = Instance(T_mbps=base.T_mbps, N=N, is_recharge=base.is_recharge, links=base.links,
                    drones=base.drones, battery_steps=base.battery_steps, window_steps=base.window_steps)
    opt = plan_exact(inst, time_limit_s=30).objective
    out = plan_dual(inst, time_limit_s=30, prefix_steps=(2, 5))
    assert out["bound"] >= opt * (1 - 1e-6)
    assert any("window_end" in h for h in out["history"])
    assert np.isfinite(out["bound"])
