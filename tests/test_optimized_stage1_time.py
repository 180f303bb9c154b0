"""Stage 1's time on sparse instances (issue 19, session 8): the spread LP runs only when
it can fit (on waves:0 it hit its 90 s limit with no duals while stage 1 had had 3
rounds), else stage 1 keeps that time for master rounds; the stay floor's U(α, w) is
always a bound candidate."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import late, small

from pipeline.planning.exact import plan_exact
from pipeline.planning.network import build_network
from pipeline.planning.optimized import SPREAD_MASTER_RATIO, _spread_fits, _stage1_rule, _State, plan_optimized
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


def test_stage1_runs_on_into_the_spread_time_only_when_the_spread_lp_cannot_fit():
    now = time.perf_counter()
    # past stage 1's own deadline, 90 s of the spread's left: a 75 s master (waves:0) -> keep going
    slow = state_with_master(75.0)
    end, stop = _stage1_rule(slow, now - 1.0, 91.0)
    assert end == pytest.approx(now + 90.0)
    assert not stop(slow.history)
    assert not any(h.get("skipped") for h in slow.history)  # the stop rule records nothing
    # a 40 s master (the default city): the spread LP fits, stage 1 stops at its deadline
    fast = state_with_master(40.0)
    _, stop = _stage1_rule(fast, now - 1.0, 91.0)
    assert stop(fast.history)
    # before the deadline nothing stops a round that has not stalled
    _, stop = _stage1_rule(fast, now + 100.0, 91.0)
    assert not stop(fast.history)
    # a master that cannot finish by the end is not started (its solve would be cut: no duals)
    end, stop = _stage1_rule(slow, now + 10.0, 50.0)
    assert stop(slow.history)
    # the longest master counts (the last row may be one cut by the deadline)
    slow.history.append({"stage": 1, "master_status": "Time limit reached", "master_seconds": 20.0})
    assert not _spread_fits(slow, SPREAD_MASTER_RATIO * 75.0 - 1.0)
    # no spread LP (alpha_share 0): the deadline is stage 1's own
    end, stop = _stage1_rule(slow, now - 1.0, 0.0)
    assert end == pytest.approx(now - 1.0) and stop(slow.history)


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
