"""Stage 1's time on sparse instances (issue 19, session 8): the spread LP runs only when
it can fit (on waves:0 it hit its 90 s limit with no duals while stage 1 had had 3
rounds); the stay floor's U(α, w) is always a bound candidate."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import late, small

from pipeline.planning.exact import plan_exact
from pipeline.planning.network import build_network
from pipeline.planning.optimized import SPREAD_MASTER_RATIO, _spread_fits, _State, plan_optimized
from pipeline.planning.relaxation import cut_horizon
from pipeline.planning.start import start_sites
from pipeline.planning.stay_floor import floor_bound, stay_floor


def state_with_master(seconds: float) -> _State:
    st = _State(t0=time.perf_counter(), budget=600.0)
    st.history.append({"stage": 1, "objective": 0.1, "bound": 5.0, "master_seconds": seconds})
    return st


def test_the_spread_lp_fits_only_within_its_ratio_of_the_last_master():
    st = state_with_master(60.0)
    assert _spread_fits(st, SPREAD_MASTER_RATIO * 60.0)
    assert not any(h.get("skipped") for h in st.history)
    assert not _spread_fits(st, SPREAD_MASTER_RATIO * 60.0 - 1.0)
    assert st.history[-1] == {"stage": "spread-lp", "skipped": "cannot fit", "last_master_s": 60.0,
                              "limit_s": SPREAD_MASTER_RATIO * 60.0 - 1.0}


def test_the_longest_master_counts_not_a_cut_last_one():
    """The last stage-1 row may be a master cut by the deadline (waves:0, 600 s: 46 s
    after a 92 s one): the spread LP is judged on the longest."""
    st = state_with_master(75.0)
    st.history.append({"stage": 1, "master_status": "Time limit reached", "master_seconds": 20.0})
    assert not _spread_fits(st, SPREAD_MASTER_RATIO * 75.0 - 1.0)
    assert _spread_fits(st, SPREAD_MASTER_RATIO * 75.0)


@pytest.mark.parametrize("seed,first_step", [(1, 0), (2, 4), (0, 6)])
def test_the_bound_is_at_most_the_floors_and_never_below_the_optimum(seed, first_step):
    inst = late(small(seed), first_step)
    res = plan_optimized(inst, time_limit_s=8)
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    fb = floor_bound(cut, net, stay_floor(inst, net, time_limit_s=10).w)
    rows = [h for h in res.report["history"] if h.get("stage") == "floor-bound"]
    assert len(rows) == 1 and rows[0]["bound"] == pytest.approx(fb, rel=1e-6)
    assert res.report["lp_bound"] <= fb * (1 + 1e-9)
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    assert np.isfinite(res.upper_bound) and res.upper_bound >= exact.objective * (1 - 1e-6) - 1e-9
