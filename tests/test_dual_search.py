"""Stabilised column generation (:mod:`pipeline.planning.dual_search`, issue 19): every
U(α, w) it evaluates is a valid bound (never below the exact MILP optimum, never below the
LP optimum), with stabilisation the column generation still ends at the LP optimum (the
direct flow LP's value), and a bound that cannot be computed is NaN with a reason."""

from __future__ import annotations

import numpy as np
import pytest
from instances import RADIOS, late, small

from pipeline.errors import InstanceError
from pipeline.planning import highs, relaxation
from pipeline.planning.dual_search import STABILIZATIONS, Stabilizer, evaluate
from pipeline.planning.exact import plan_exact
from pipeline.planning.flow_model import build_model
from pipeline.planning.instance import Instance
from pipeline.planning.lagrangian import lagrangian_bound
from pipeline.planning.network import build_network
from pipeline.planning.random_instance import evacuation_waves
from pipeline.planning.relaxation import PathMaster, _initial_paths, cut_horizon, solve_relaxation
from pipeline.planning.relaxed import plan_relaxed
from pipeline.planning.start import start_sites

MID = dict(n_areas=20, n_zones=12, n_sites=3, steps=20, drones=4, battery_steps=6, window_steps=4)




def waves(seed: int) -> Instance:
    return evacuation_waves(n_areas=6, n_zones=5, n_sites=2, steps=12, drones=2, battery_steps=4, window_steps=3,
                            seed=seed, n_waves=2, first_step=3, spacing_m=700, cutoff_m=1500)


CASES = {
    "seed0": lambda: small(0),
    "seed3": lambda: small(3),
    "seed2-paper-literal": lambda: small(2, radio=RADIOS["paper-literal"]),
    "seed4-paper-literal": lambda: small(4, radio=RADIOS["paper-literal"]),
    "seed1-late4": lambda: late(small(1, steps=10), 4),
    "seed5-late6": lambda: late(small(5, steps=12), 6),
    "waves1": lambda: waves(1),
    "waves2": lambda: waves(2),
}


def flow_lp_value(inst: Instance) -> float:
    """The LP relaxation solved directly (the flow LP of flow_model, dual simplex)."""
    m = build_model(inst, network=build_network(inst))
    r = highs.solve(m.c, m.A, m.row_lo, m.row_hi, m.col_lo, m.col_hi, solver="simplex")
    assert r.optimal
    return float(r.objective)


def _recording(monkeypatch) -> list[Stabilizer]:
    """Keep every Stabilizer solve_relaxation makes, to read the U values it evaluated."""
    made: list[Stabilizer] = []

    class Recording(Stabilizer):
        def __post_init__(self) -> None:
            super().__post_init__()
            made.append(self)

    monkeypatch.setattr(relaxation, "Stabilizer", Recording)
    return made


@pytest.mark.parametrize("case", list(CASES))
def test_every_bound_evaluated_is_above_the_exact_optimum_and_the_lp_optimum_is_reached(case, monkeypatch):
    inst = CASES[case]()
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    lp = flow_lp_value(inst)
    made = _recording(monkeypatch)
    rel = solve_relaxation(inst, tie_break="none", stabilization="auto")
    tol = 1e-6 * max(1.0, exact.objective)
    assert rel.converged
    assert rel.lp_value == pytest.approx(lp, rel=1e-6, abs=1e-9)  # the CG ends at the LP optimum
    assert rel.bound >= exact.objective - tol and rel.bound >= lp * (1 - 1e-9) - 1e-12
    (stab,) = made
    finite = [u for u in stab.history if np.isfinite(u)]
    assert finite, "no U evaluated"
    assert min(finite) == pytest.approx(rel.bound, rel=1e-12) or rel.bound <= min(finite)
    assert min(finite) >= lp * (1 - 1e-9) - 1e-12  # every point evaluated: a valid bound
    assert min(finite) >= exact.objective - tol


@pytest.mark.parametrize("method", [*STABILIZATIONS, "auto+ipm", "none+ipm"])
@pytest.mark.parametrize("seed", [1, 4])
def test_every_stabilisation_ends_at_the_direct_flow_lp(method, seed):
    """Each stabilisation, and the interior-point master (used at full size), ends at
    the LP optimum with a bound equal to it."""
    inst = small(seed, **MID)
    stab, _, solver = method.partition("+")
    rel = solve_relaxation(inst, tie_break="none", stabilization=stab, master_solver=solver or "auto")
    lp = flow_lp_value(inst)
    assert rel.converged
    assert rel.lp_value == pytest.approx(lp, rel=1e-6, abs=1e-9)
    assert rel.bound >= lp * (1 - 1e-9)
    assert rel.bound == pytest.approx(lp, rel=1e-6)  # converged: the bound is certified tight


def _master(inst: Instance) -> PathMaster:
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    master = PathMaster(cut, net)
    master.add_paths(_initial_paths(cut, net, master))
    return master


def test_evaluate_is_the_lagrangian_bound_and_its_paths_are_the_site_optima():
    """U of evaluate = lagrangian_bound's U at the same (α, w); each site's path is worth
    its P_r(α) (the path value reported), on α and w drawn at random."""
    inst = small(2, **MID)
    master = _master(inst)
    rng = np.random.default_rng(0)
    K, Z = master.instance.steps, master.instance.n_zones
    alpha = rng.uniform(0, 2, (K, Z))
    w = rng.uniform(0, 1, (master.instance.n_areas, K))
    ev = evaluate(master, alpha, w)
    ref = lagrangian_bound(master.instance, master.net, alpha, w)["bound"]
    assert ev.bound == pytest.approx(ref, rel=1e-12)
    net = master.net
    for (i, arcs), v in zip(ev.paths, ev.path_value, strict=True):
        cov = arcs[net.arc_kind[arcs] == 0]
        assert net.arc_z[arcs[0]] == master.sites[i]
        assert alpha[net.arc_k[cov], net.arc_z[cov]].sum() == pytest.approx(v, rel=1e-12)


def test_the_subgradient_is_one():
    """U(π + εd) − U(π) ≥ ε·g·d (convexity) for the subgradient g of evaluate, on random
    directions d that keep α ≥ 0 and w in the simplex."""
    inst = small(0, **MID)
    master = _master(inst)
    rng = np.random.default_rng(1)
    K, Z = master.instance.steps, master.instance.n_zones
    srv = master.instance.servable()
    alpha = rng.uniform(0.5, 2, (K, Z))
    w = np.where(srv, rng.uniform(0, 1, srv.shape), 0.0)
    ev = evaluate(master, alpha, w)
    for _ in range(5):
        da = rng.normal(size=alpha.shape)
        w2 = np.where(srv, rng.uniform(0, 1, srv.shape), 0.0)
        w2 /= w2.sum()
        dw = w2 - ev.w
        for eps in (1e-3, 0.1):
            ev2 = evaluate(master, alpha + eps * da, ev.w + eps * dw)
            lin = eps * (np.sum(ev.g_alpha * da) + np.sum(ev.g_w * dw))
            assert ev2.bound - ev.bound >= lin - 1e-9 * max(1.0, abs(ev.bound))


def test_a_bound_that_cannot_be_computed_is_nan_with_a_reason(monkeypatch):
    """Master duals that are not numbers (a solver failure) give no bound: the stabiliser's
    bound stays inf (a NaN never becomes the centre), the plan still comes, and the
    strategy reports upper_bound = gap = NaN with a reason instead of crashing."""
    inst = small(3, **MID)
    master = _master(inst)
    K, Z = master.instance.steps, master.instance.n_zones
    st = Stabilizer("auto")
    rr = st.price_round(master, np.full((K, Z), np.nan), np.zeros(len(master.sites)),
                        np.full((master.instance.n_areas, K), np.nan), master_value=0.0, master_seconds=1.0,
                        deadline=1e18)
    assert rr.bound == float("inf") and st.center is None

    real = PathMaster.duals

    def nan_duals(self, row_dual):
        d = real(self, row_dual)
        d.alpha[:] = np.nan
        d.w[:] = np.nan
        return d

    monkeypatch.setattr(PathMaster, "duals", nan_duals)
    res = plan_relaxed(inst, time_limit_s=30)
    assert np.isnan(res.upper_bound) and np.isnan(res.gap)
    assert res.bound_reason != ""
    assert np.isfinite(res.objective)


def test_an_unknown_stabilisation_or_master_solver_is_an_instance_error():
    with pytest.raises(InstanceError, match="stabilization"):
        solve_relaxation(small(0), stabilization="bundle")
    with pytest.raises(InstanceError, match="master_solver"):
        solve_relaxation(small(0), master_solver="barrier")


def test_a_re_solved_master_gets_its_own_time_limit():
    """HiGHS counts ``time_limit`` against the run time of all earlier ``run()`` calls
    of the object: a limit below that stops the next solve at once.  highs.set_time_limit
    gives the next solve its own limit (before it, every master re-solve after the first
    minutes of column generation stopped at once, and the loop ended early)."""
    master = _master(small(1, **MID))
    h = master.h
    assert highs.run(h, is_mip=False).optimal
    spent = float(h.getRunTime())
    assert spent > 0
    h.setOptionValue("time_limit", spent / 2)  # what a limit of spent/2 s used to mean
    h.clearSolver()
    assert highs.run(h, is_mip=False).status == "Time limit reached"
    highs.set_time_limit(h, spent / 2 + 60.0)
    h.clearSolver()
    assert highs.run(h, is_mip=False).optimal
    r = master.solve(spent / 2 + 60.0, cold=True)  # PathMaster.solve uses it
    assert r.optimal
