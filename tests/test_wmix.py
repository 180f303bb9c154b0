"""Which w to certify at (:func:`pipeline.planning.coverage_dual.recent_weights`, issue 19).

The average of the last master rounds' w: in the simplex of the servable pairs (hand
values on one-hot weights), and, U* being convex in w, its U* is ≤ the mean of the
rounds' own U* and still ≥ the LP optimum of the whole relaxation."""

from __future__ import annotations

import numpy as np
import pytest
from instances import RADIOS, flow_lp_value, late, small

from pipeline.errors import InstanceError
from pipeline.planning.coverage_dual import (
    SPREAD_SHARE,
    alpha_for_weights,
    candidate_weights,
    effective_support,
    recent_weights,
)
from pipeline.planning.network import build_network

CASES = {
    "seed0": lambda: small(0),
    "seed2-paper-literal": lambda: small(2, radio=RADIOS["paper-literal"]),
    "seed1-late4": lambda: late(small(1, steps=10), 4),
}


def test_average_of_one_hot_rounds_by_hand():
    inst = small(0)
    srv = inst.servable()
    (a, k), (b, h) = np.argwhere(srv)[[0, -1]]
    off = np.argwhere(~srv)
    w_old, w_p, w_q = np.ones(srv.shape), np.zeros(srv.shape), np.zeros(srv.shape)
    w_p[a, k] = 3.0  # each round is normalised first: its scale does not count
    w_q[b, h] = 1.0
    if len(off):
        w_q[tuple(off[0])] = 5.0  # a non-servable pair's weight is dropped
    w = recent_weights(inst, [w_old, w_p, w_q], rounds=2)
    expect = np.zeros(srv.shape)
    expect[a, k] = expect[b, h] = 0.5
    assert np.array_equal(w, expect)
    # rounds larger than the history: all of them; rounds=1: the last round
    assert w_p[a, k] / 3.0 == recent_weights(inst, [w_p], rounds=5)[a, k] == 1.0
    assert recent_weights(inst, [w_old, w_p], rounds=1)[a, k] == 1.0


@pytest.mark.parametrize("case", list(CASES))
def test_u_star_of_the_average_is_a_valid_bound_below_the_rounds_mean(case):
    inst = CASES[case]()
    net = build_network(inst)
    rng = np.random.default_rng(11)
    rounds = [rng.random(inst.N.shape) ** 4 for _ in range(3)]  # uneven, like the master's w
    w = recent_weights(inst, rounds, rounds=2)
    srv = inst.servable()
    assert (w >= 0).all() and not w[~srv].any() and w.sum() == pytest.approx(1.0, abs=1e-12)
    own = [alpha_for_weights(inst, net, r, time_limit_s=60) for r in rounds[-2:]]
    res = alpha_for_weights(inst, net, w, time_limit_s=60)
    assert res.converged and all(o.converged for o in own)
    assert res.bound <= np.mean([o.bound for o in own]) * (1 + 1e-9)
    assert res.bound >= flow_lp_value(inst) * (1 - 1e-9)


def test_no_rounds_is_refused_with_a_reason():
    inst = small(0)
    with pytest.raises(InstanceError, match="at least one"):
        recent_weights(inst, [])
    with pytest.raises(InstanceError, match="rounds"):
        recent_weights(inst, [np.ones_like(inst.N)], rounds=0)


def test_effective_support_by_hand():
    assert effective_support(np.array([0.0, 4.0, 0.0])) == pytest.approx(1.0, abs=1e-12)  # a vertex dual
    assert effective_support(np.full(8, 0.3)) == pytest.approx(8.0, rel=1e-12)  # uniform over 8
    # two pairs at ¼, ¾: exp(−¼ ln ¼ − ¾ ln ¾)
    expect = np.exp(-(0.25 * np.log(0.25) + 0.75 * np.log(0.75)))
    assert effective_support(np.array([1.0, 3.0])) == pytest.approx(expect, rel=1e-12)
    assert effective_support(np.zeros(3)) == 0.0


def test_candidate_weights_add_the_average_of_the_spread_rounds():
    """Rounds: uniform over the servable pairs (spread), then two vertex duals (all weight
    on one pair: support 1 < 10 % of n): last2 = ½·(e_p + e_q), spread = the uniform round."""
    inst = small(0)
    srv = inst.servable()
    n = int(srv.sum())
    assert n > 1 / SPREAD_SHARE  # a vertex dual is not spread next to the uniform round
    (a, k), (b, h) = np.argwhere(srv)[[0, -1]]
    e_p, e_q = np.zeros(srv.shape), np.zeros(srv.shape)
    e_p[a, k], e_q[b, h] = 2.0, 7.0
    cands = candidate_weights(inst, [srv.astype(float), e_p, e_q])
    assert [name for name, _ in cands] == ["last2", "spread"]
    last2 = np.zeros(srv.shape)
    last2[a, k] = last2[b, h] = 0.5
    assert np.array_equal(cands[0][1], last2)
    assert np.allclose(cands[1][1], srv / n, rtol=0, atol=1e-15)
    # all rounds spread and only two of them: "spread" is last2, listed once
    assert [name for name, _ in candidate_weights(inst, [srv.astype(float), srv * 2.0])] == ["last2"]
    with pytest.raises(InstanceError, match="at least one"):
        candidate_weights(inst, [])


@pytest.mark.parametrize("case", list(CASES))
def test_alpha_bound_over_the_candidates_is_their_smallest_and_valid(case):
    """optimized._alpha_bound at rounds [uniform, e_p, e_q]: one row per candidate run
    (both candidates screened), the bound returned is the smallest row's, and it is ≥
    the LP optimum of the whole relaxation (≥ the exact optimum: test_coverage_dual
    checks plan_exact on these instances); a third row, if any, continues the better
    screened candidate."""
    import time

    from pipeline.planning import optimized
    from pipeline.planning.relaxation import build_master

    inst = CASES[case]()
    net = build_network(inst)
    master, _ = build_master(inst, net, "path")
    r = master.solve(30)
    srv = inst.servable()
    (a, k), (b, h) = np.argwhere(srv)[[0, -1]]
    e_p, e_q = np.zeros(srv.shape), np.zeros(srv.shape)
    e_p[a, k], e_q[b, h] = 1.0, 1.0
    st = optimized._State(t0=time.perf_counter(), budget=60.0, w_rounds=[srv.astype(float), e_p, e_q])
    st.w_rounds.append(master.duals(r.row_dual).w)  # the last master's w is the last round (not repeated)
    bound = optimized._alpha_bound(master, r, st, 20.0)
    rows = [x for x in st.history if x.get("stage") == "alpha"]
    assert bound == min(x["bound"] for x in rows)
    assert bound >= flow_lp_value(inst) * (1 - 1e-9)
    assert [x["w"] for x in rows[:2]] == ["last2", "spread"] and len(rows) <= 3
    if len(rows) == 3:
        assert not rows[int(np.argmin([x["bound"] for x in rows[:2]]))]["converged"]
        assert rows[2]["w"] == rows[int(np.argmin([x["bound"] for x in rows[:2]]))]["w"]
