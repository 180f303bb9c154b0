"""Phase 1 of the path master (pipeline.planning.phase1): the first columns cover every
servable pair, so the master's first LP is > 0 wherever the LP relaxation is."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from instances import flow_lp_value, late, small

from pipeline.planning.exact import plan_exact
from pipeline.planning.instance import Instance
from pipeline.planning.network import build_network
from pipeline.planning.phase1 import coverable_pairs, covering_paths, pair_weight, pairs_covered, uncovered_pairs
from pipeline.planning.relaxation import build_master, cut_horizon, price, solve_relaxation
from pipeline.planning.start import start_sites


def _hand() -> Instance:
    """Area 0 is served by zone 0 (the site) only, area 1 by zone 1 (one link away) only."""
    return Instance(T_mbps=np.array([[5.0, 0.0], [0.0, 3.0]]), N=np.array([[1.0, 1, 0, 1], [0, 2, 2, 2]]),
                    is_recharge=np.array([True, False]), links=np.array([[0, 1], [1, 0]], dtype=np.int32),
                    drones=1, battery_steps=4, window_steps=2)


def test_pairs_covered_and_pair_weight_by_hand():
    inst = _hand()
    # servable: N > 0 and a reachable serving zone (area 1's zone from step 1 on)
    np.testing.assert_array_equal(inst.servable(), [[1, 1, 0, 1], [0, 1, 1, 1]])
    cover = np.zeros((4, 2), dtype=bool)
    cover[1, 0] = True  # zone 0 covered at step 1: area 0 served at h = 1, in the windows of k = 1, 2
    np.testing.assert_array_equal(pairs_covered(inst, cover), [[0, 1, 0, 0], [0, 0, 0, 0]])  # (0,2) has N = 0
    # weight(h, z) = Σ_a [T(a,z) > 0]·[N(a,h) > 0]·#{uncovered servable k in [h, h+1]}
    np.testing.assert_array_equal(pair_weight(inst, inst.servable()), [[2, 0], [1, 2], [0, 2], [1, 1]])
    left = inst.servable() & ~pairs_covered(inst, cover)
    np.testing.assert_array_equal(pair_weight(inst, left), [[1, 0], [0, 2], [0, 2], [1, 1]])


#: instances whose greedy first columns (relaxation._initial_paths) leave servable pairs uncovered
CASES = {"small-2": lambda: small(2), "late-7": lambda: late(small(7, steps=14), 4)}


@functools.cache
def _exact_optimum(case: str) -> float:
    return plan_exact(CASES[case](), time_limit_s=60).objective


def _master(inst: Instance, share_pool=None):
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    mst, initial = build_master(cut, net, "path", share_pool=share_pool)
    return cut, net, mst, initial


@pytest.mark.parametrize("case", CASES)
def test_first_columns_cover_every_servable_pair(case):
    cut, net, mst, initial = _master(CASES[case]())
    srv = cut.servable()
    assert uncovered_pairs(cut, net, [a for _, a in initial]).sum() == 6  # the greedy fleet misses 6 pairs
    np.testing.assert_array_equal(coverable_pairs(cut, net), srv)  # every servable pair is coverable
    assert not uncovered_pairs(cut, net, list(mst.path_arcs)).any()
    assert mst.n_columns == len(initial) + 1  # one covering path is enough here
    assert covering_paths(mst, list(mst.path_arcs)) == []  # nothing left to cover


@pytest.mark.parametrize("share_pool", [None, 1])
@pytest.mark.parametrize("case", CASES)
def test_first_master_lp_is_positive_and_its_bound_certified(case, share_pool):
    inst = CASES[case]()
    lp = flow_lp_value(inst)
    assert lp > 0
    cut, net, mst, _ = _master(inst, share_pool)
    r = mst.solve(60)
    assert r.optimal
    assert 0 < r.objective <= lp * (1 + 1e-7)  # a feasible point of the LP relaxation, off 0
    bound = price(mst, mst.duals(r.row_dual)).bound  # U(α, w) at the first master's duals
    opt = _exact_optimum(case)
    assert bound >= lp * (1 - 1e-9) >= opt * (1 - 1e-9)
    assert np.isfinite(bound)


@pytest.mark.parametrize("case", CASES)
def test_relaxation_leaves_zero_in_its_first_round_and_converges(case):
    inst = CASES[case]()
    rel = solve_relaxation(inst, tie_break="none")
    lp = flow_lp_value(inst)
    first = rel.history[0]
    assert first["objective"] > 0 and first["bound"] >= lp * (1 - 1e-9)
    assert rel.converged and rel.lp_value == pytest.approx(lp, rel=1e-7)
    assert rel.bound >= lp * (1 - 1e-9)
