"""Small planning instances and the contract's plan rules, shared by the planner tests.

A support module (not a test file): the planner tests import it instead of each other.
"""

from __future__ import annotations

import math
import time

import leximin_check as lc
import numpy as np
import reference as ref
from plan_checker import check_dataset_plans, tables_from_arrays

from pipeline.coverage import radio
from pipeline.planning import highs
from pipeline.planning.flow_model import build_model
from pipeline.planning.instance import RECHARGE, TRAVEL, Allocation, Instance, Plan
from pipeline.planning.metrics import service_table, strategy_metrics
from pipeline.planning.network import build_network
from pipeline.planning.random_instance import random_instance
from pipeline.planning.relaxation import _column_generation, build_master, cut_horizon
from pipeline.planning.start import start_sites

#: T(d) of the paper's radio reading (``paper-literal``: flat, CQI 15 to ~6.6 km) for a UAV
#: at 50 m: what ``random_instance(radio=...)`` takes for a flat-radio instance.
PAPER_LITERAL_T = radio.distance_throughput(radio.preset("paper-literal"), h_bs_m=50.0)

#: The radios the planner tests run over, by name (pytest ids).
RADIOS = {"decay": "decay", "paper-literal": PAPER_LITERAL_T}


def small(seed: int, **kw) -> Instance:
    args = dict(n_areas=6, n_zones=5, n_sites=2, steps=10, drones=2, battery_steps=4, window_steps=3,
                seed=seed, spacing_m=700)
    args.update(kw)
    return random_instance(**args)


def late(inst: Instance, first_step: int) -> Instance:
    """``inst`` with no vehicle before ``first_step`` (a bottleneck away from the start)."""
    N = inst.N.copy()
    N[:, :first_step] = 0.0
    return Instance(T_mbps=inst.T_mbps, N=N, is_recharge=inst.is_recharge, links=inst.links,
                    drones=inst.drones, battery_steps=inst.battery_steps, window_steps=inst.window_steps)


def flow_lp_value(inst: Instance) -> float:
    """The LP relaxation's optimum by the direct flow LP (flow_model, simplex): what every
    column-generation master must end at."""
    m = build_model(inst, network=build_network(inst))
    r = highs.solve(m.c, m.A, m.row_lo, m.row_hi, m.col_lo, m.col_hi, solver="simplex")
    assert r.optimal
    return float(r.objective)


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


def reference_objective(inst: Instance, alloc: Allocation) -> float:
    """Eq. (10) of an allocation by the contract's definitions in plain loops
    (tests/reference.py), not the planner's μ̄ helpers; 0 when no pair is servable."""
    T, N = inst.T_mbps.tolist(), inst.N.tolist()
    rows = zip(alloc.step.tolist(), alloc.zone.tolist(), alloc.area.tolist(), alloc.share.tolist())
    thr = ref.area_throughput(T, rows, inst.n_areas, inst.steps)
    srv = ref.servable(T, N, inst.links.tolist(), inst.is_recharge.tolist(), inst.battery_steps, inst.window_steps)
    value = ref.paper_objective(ref.mubar(thr, N, inst.window_steps), srv)
    return 0.0 if math.isnan(value) else value


def checker_problems(inst: Instance, plan: Plan, alloc: Allocation, strategy: str,
                     extra: dict | None = None) -> list[str]:
    """What the independent checker (tests/plan_checker.py) finds wrong with one
    strategy's plan, allocation, service and metrics tables on ``inst``."""
    return check_dataset_plans(
        **tables_from_arrays(inst.T_mbps, inst.N, inst.is_recharge, inst.links),
        plans=plan.to_frame(strategy),
        allocation=alloc.to_frame(strategy),
        service=service_table(inst, alloc, strategy),
        metrics=strategy_metrics(inst, plan, alloc, strategy=strategy, extra=extra),
        battery_steps=inst.battery_steps,
        window_steps=inst.window_steps,
    )


def servable_ref(inst: Instance) -> np.ndarray:
    """The servable pairs by tests/reference.py's definitions (independent of the planner)."""
    return ref.servable(inst.T_mbps, inst.N, [tuple(x) for x in inst.links.tolist()], list(inst.is_recharge),
                        inst.battery_steps, inst.window_steps)


def leximin_filling(inst: Instance, plan: Plan) -> np.ndarray:
    """The leximin vector of ``plan``'s coverage by tests/leximin_check.py's textbook filling."""
    cover = np.minimum(1, plan.coverage_count(inst.n_zones)).astype(float)
    return np.asarray(lc.leximin_vector_filling(inst.T_mbps, inst.N, inst.window_steps, cover, servable_ref(inst)))


def solved_path_master(inst: Instance):
    """(cut instance, network, path master, its stage-1 LP solved to convergence, the
    greedy first flights (D, K)): the LP the roundings, the dive and the swaps start from."""
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    master, first = build_master(cut, net, "path")
    r, _, converged = _column_generation(master, stage=1, deadline=time.perf_counter() + 60, gap_tol=1e-7,
                                         rc_tol=1e-9, history=[], best_bound=np.inf)
    assert converged and r.x is not None
    return cut, net, master, r, np.asarray([a for _, a in first])


# ---------------------------------------------------------------------------------------
# the integer phase's tests (local search, support swaps, parallel and background scoring)
# ---------------------------------------------------------------------------------------
#: a small wave instance (two waves, a sparse radio)
WAVES_SMALL = dict(n_areas=8, n_zones=6, n_sites=2, steps=12, drones=2, battery_steps=4, window_steps=3, seed=3,
                   n_waves=2, first_step=3, spacing_m=700, cutoff_m=1200)


def scorer_setup(inst: Instance):
    """(cut instance, its network, the greedy first flights of ``optimized``)."""
    from pipeline.planning.relaxation import PathMaster, _initial_paths

    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    first = np.asarray([a for _, a in _initial_paths(cut, net, PathMaster(cut, net))])
    return cut, net, first


def eq10(inst: Instance, net, arcs: np.ndarray) -> float:
    """Eq. (10) of the flights ``arcs`` by the paper's allocation."""
    from pipeline.planning.allocation import allocate_spectrum
    from pipeline.planning.rounding import plan_from_arcs, tail_plan

    plan = tail_plan(inst, plan_from_arcs(net, arcs))
    return allocate_spectrum(inst, plan, lexicographic=False).objective


def grounded(net, cut: Instance) -> np.ndarray:
    """Every UAV recharging at its site all the time (a feasible plan that serves only
    the areas its sites reach)."""
    from pipeline.planning.network import plan_arcs

    site = np.asarray(net.start_zone)[:, None].repeat(cut.steps, axis=1)
    plan = Plan(action=np.full(site.shape, RECHARGE, dtype=np.int8), zone=site, to_zone=site,
                battery_after=np.full(site.shape, cut.battery_steps))
    return plan_arcs(net, plan)


def worst_rounding(master, lam: np.ndarray) -> np.ndarray:
    """Counts per path column: every UAV of a site on its path of smallest positive λ."""
    from pipeline.planning import primal

    site = primal.site_of_paths(master)[: len(lam)]
    cnt = np.zeros(len(lam), dtype=np.int64)
    for i, n_r in enumerate(master.site_uavs):
        mine = np.flatnonzero((site == i) & (lam > 1e-6))
        cnt[mine[np.argmin(lam[mine])]] = n_r
    return cnt

