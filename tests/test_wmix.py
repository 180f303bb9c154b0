"""Which w to certify at (:func:`pipeline.planning.coverage_dual.recent_weights`, issue 19).

The average of the last master rounds' w: in the simplex of the servable pairs (hand
values on one-hot weights), and, U* being convex in w, its U* is ≤ the mean of the
rounds' own U* and still ≥ the LP optimum of the whole relaxation."""

from __future__ import annotations

import numpy as np
import pytest
from instances import RADIOS, flow_lp_value, late, small

from pipeline.errors import InstanceError
from pipeline.planning.coverage_dual import alpha_for_weights, recent_weights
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
