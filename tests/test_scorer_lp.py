"""The scorer LP (pipeline/planning/scorer_lp.py): eq. (10) on fixed flights equals the
plain allocation LP's optimum (build_allocation_lp + HiGHS at tight tolerances) to 1e-7,
cold and warm (from the basis of other flights), in both forms; its μ̄ meet t; and
PlanScorer scores the same with and without it along a sequence of one-UAV moves."""

from __future__ import annotations

import numpy as np
import pytest
from instances import late, small

from pipeline.planning import highs
from pipeline.planning.allocation_lp import build_allocation_lp
from pipeline.planning.instance import Instance
from pipeline.planning.local_search import PlanScorer, cover_of, reroute
from pipeline.planning.network import FlightNetwork, build_network
from pipeline.planning.random_instance import evacuation_waves
from pipeline.planning.relaxation import PathMaster, _initial_paths
from pipeline.planning.scorer_lp import WarmScorer

REL = 1e-7


def plain_value(inst: Instance, cap: np.ndarray) -> float:
    """Eq. (10) by the compact LP, dual simplex at tolerances 1e-10 (the reference)."""
    lp = build_allocation_lp(inst, cap)
    r = highs.solve(lp.c, lp.A, lp.row_lo, lp.row_hi, lp.col_lo, lp.col_hi, solver="simplex",
                    primal_tol=1e-10, dual_tol=1e-10)
    assert r.optimal and r.x is not None
    return max(0.0, float(r.x[lp.t_col]))


def flights(inst: Instance, seed: int, n: int) -> tuple[FlightNetwork, list[np.ndarray]]:
    """The greedy first flights, then ``n`` random one-UAV re-routes of them (random
    values per cell; each a feasible plan by construction)."""
    net = build_network(inst)
    arcs = np.asarray([a for _, a in _initial_paths(inst, net, PathMaster(inst, net))])
    rng = np.random.default_rng(seed)
    out = [arcs]
    for i in range(n):
        trial = out[rng.integers(len(out))].copy()
        d = i % inst.drones
        trial[d] = reroute(net, trial, d, rng.random((inst.steps, inst.n_zones)))
        out.append(trial)
    return net, out


def instances() -> list[tuple[str, Instance]]:
    return [
        ("small0", small(0)),
        ("small1-big", small(1, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5)),
        ("late", late(small(2, n_areas=10, n_zones=8, steps=14, drones=3, battery_steps=5), 5)),
        ("waves", evacuation_waves(seed=1, first_step=0, n_areas=12, n_zones=8, n_sites=2, steps=16,
                                   drones=3, battery_steps=5, window_steps=4)),
    ]


@pytest.mark.parametrize("form", ["window", "running"])
@pytest.mark.parametrize("name,inst", instances(), ids=[n for n, _ in instances()])
def test_value_equals_plain_lp_cold_and_warm(name: str, inst: Instance, form: str) -> None:
    net, seq = flights(inst, seed=7, n=6)
    ws = WarmScorer(inst, form=form)
    ws.warm_max_change = np.inf  # warm from any kept basis (small instances: one UAV is half the cover)
    warm_seen = 0
    for arcs in seq:
        cap = np.minimum(1.0, cover_of(net, arcs).astype(float))
        ref = plain_value(inst, cap)
        for warm in (True, False):
            sol = ws.solve(cap, warm=warm)
            assert sol.status == "Optimal"
            assert sol.t == pytest.approx(ref, rel=REL, abs=1e-12), (name, form, warm)
            warm_seen += int(sol.warm)
            # μ̄ at the LP's point meets t on every servable pair, and t is its minimum
            assert sol.mubar is not None and len(sol.mubar) == inst.servable().sum()
            assert sol.mubar.min() == pytest.approx(sol.t, rel=1e-6, abs=1e-9)
            assert (sol.mubar >= sol.t * (1 - 1e-6) - 1e-9).all()
            if sol.pair_dual is not None and ref > 0:
                assert sol.pair_dual.sum() == pytest.approx(1.0, rel=1e-6)  # the t column's dual row
    assert warm_seen >= len(seq) - 1  # every solve after the first started from a basis


def test_plan_scorer_warm_matches_cold() -> None:
    inst = small(1, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5)
    net, seq = flights(inst, seed=3, n=8)
    warm = PlanScorer(inst, net, secondary="throughput", warm=True)
    cold = PlanScorer(inst, net, secondary="throughput", warm=False)
    for arcs in seq:
        a, b = warm.score(arcs), cold.score(arcs)
        assert a.zeros == b.zeros
        assert a.t == pytest.approx(b.t, rel=1e-6, abs=1e-12)
        warm.second(a)
        cold.second(b)
        assert a.second == pytest.approx(b.second, rel=1e-6, abs=1e-9)  # the secondary LP built on demand
        assert a.w is not None and a.mubar is not None
    assert warm.warm is not None and warm.warm.solves == len({a.tobytes() for a in seq})


def test_far_flights_are_solved_cold() -> None:
    """Flights that differ from every kept basis in more than ``warm_max_change`` of
    their cells start cold (a far basis is no head start)."""
    inst = small(1, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5)
    net, seq = flights(inst, seed=3, n=1)
    cap0 = np.minimum(1.0, cover_of(net, seq[0]).astype(float))
    ws = WarmScorer(inst)
    ws.solve(cap0)
    ws.warm_max_change = 0.0
    assert not ws.solve(1.0 - cap0).warm  # every cell differs
    ws.warm_max_change = np.inf
    assert ws.solve(1.0 - cap0).warm


def test_no_servable_pair_gives_zero() -> None:
    inst = small(0)
    empty = Instance(T_mbps=inst.T_mbps, N=np.zeros_like(inst.N), is_recharge=inst.is_recharge,
                     links=inst.links, drones=inst.drones, battery_steps=inst.battery_steps,
                     window_steps=inst.window_steps)
    sol = WarmScorer(empty).solve(np.ones((empty.steps, empty.n_zones)))
    assert sol.status == "Optimal" and sol.t == 0.0


def test_warm_from_flights_that_cover_nothing() -> None:
    """A grounded fleet (no cell covered: every pair a structural zero, t = 0), then flights
    that cover: the warm start maps an empty cell set."""
    inst = small(0)
    net, seq = flights(inst, seed=1, n=2)
    ws = WarmScorer(inst)
    ws.warm_max_change = np.inf
    assert ws.solve(np.zeros((inst.steps, inst.n_zones))).t == 0.0
    for arcs in seq:
        cap = np.minimum(1.0, cover_of(net, arcs).astype(float))
        sol = ws.solve(cap)
        assert sol.warm and sol.t == pytest.approx(plain_value(inst, cap), rel=REL, abs=1e-12)


def test_a_failed_tight_solve_is_solved_again_at_default_tolerances(monkeypatch) -> None:
    """A status other than optimal / time limit at the tight tolerances (numerical trouble):
    the same LP again, cold at HiGHS' defaults, and its value is the plain LP's."""
    import pipeline.planning.scorer_lp as mod

    inst = small(1, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5)
    net, seq = flights(inst, seed=3, n=0)
    cap = np.minimum(1.0, cover_of(net, seq[0]).astype(float))
    real, calls = highs.run, []

    def flaky(h, *, is_mip, size=(0, 0, 0)):
        r = real(h, is_mip=is_mip, size=size)
        calls.append(r.status)
        if len(calls) == 1:
            r.status, r.x = "Unknown", None
        return r

    monkeypatch.setattr(mod.highs, "run", flaky)
    sol = WarmScorer(inst).solve(cap)
    assert len(calls) == 2 and sol.status == "Optimal"
    assert sol.t == pytest.approx(plain_value(inst, cap), rel=1e-6)
