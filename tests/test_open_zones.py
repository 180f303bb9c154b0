"""Stage 1 on a share-pooled master with the q best covered zones of every pair open
(issue 19, session 8): :meth:`MasterLP.open_zones_on_add` must open, per (a,k), the q best
shares on every (k,z) the columns cover, now and as columns are added; the column
generation must still end at the full LP's value; ``plan_optimized`` must then skip the
separate spread LP and keep a valid bound; the restricted MILP is skipped when its root
LP cannot fit (:func:`optimized._milp_root_fits`)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import checker_problems, flow_lp_value, small

from pipeline.planning import optimized
from pipeline.planning.exact import plan_exact
from pipeline.planning.network import build_network
from pipeline.planning.relaxation import PathMaster, _column_generation, _initial_paths, cut_horizon
from pipeline.planning.share_pool import covered_shares, top_zones
from pipeline.planning.spread_duals import covered_cells
from pipeline.planning.start import start_sites

MID = dict(n_areas=12, n_zones=8, n_sites=2, steps=12, drones=3, battery_steps=5, window_steps=3)


def _master(inst):
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    m = PathMaster(cut, net, share_pool=1)
    return cut, net, m


def _want(m: PathMaster, q: int) -> np.ndarray:
    """bool (shares,): per (a,k), the q best shares on the (k,z) the master's columns cover."""
    return top_zones(m.model, q, covered_shares(m.model, covered_cells(m) & m.useful))


def test_open_zones_on_add_opens_the_q_best_covered_zones_now_and_for_new_columns():
    inst = small(1, **MID)
    cut, net, m = _master(inst)
    paths = _initial_paths(cut, net, m)
    m.add_paths(paths[:1])
    want = _want(m, 3)
    assert (want & ~m.pool.open).any()  # a one-zone pool does not hold them: the test can fail
    assert m.open_zones_on_add(3) > 0
    assert np.all(m.pool.open[want])
    # a column added later opens its cells' best zones too (the union's top 3 per pair)
    before = m.pool.open.copy()
    m.add_paths(paths[1:2])
    want = _want(m, 3)
    assert np.all(m.pool.open[want]) and (m.pool.open & ~before).any()
    # the HiGHS bounds follow the pool: open shares have upper bound 1, closed ones 0
    s0 = m.pool.col0
    hi = np.asarray(m.h.getLp().col_upper_)[s0: s0 + m.pool.n_shares]
    assert np.array_equal(hi == 1.0, m.pool.open)
    # off again: a new column opens nothing
    m.open_zones_on_add(None)
    n = m.pool.n_open
    m.add_paths(paths[2:])
    assert (_want(m, 3) & ~m.pool.open).any() and m.pool.n_open == n


@pytest.mark.parametrize("seed", [0, 1])
def test_column_generation_with_open_zones_ends_at_the_flow_lp(seed):
    inst = small(seed, **MID)
    cut, net, m = _master(inst)
    m.open_zones_on_add(2)
    m.add_paths(_initial_paths(cut, net, m))
    r, bound, conv = _column_generation(m, stage=1, deadline=time.perf_counter() + 60, gap_tol=1e-9, rc_tol=1e-9,
                                        history=[], best_bound=float("inf"))
    lp = flow_lp_value(cut)
    assert conv and float(r.objective) == pytest.approx(lp, rel=1e-6, abs=1e-9)
    assert bound >= lp * (1 - 1e-9)


def test_optimized_with_open_zones_runs_no_spread_lp_and_stays_valid(monkeypatch):
    """Stage 1 opens the zones after its first round (:data:`OPEN_ZONES_MASTERS` huge) and
    is cut after its second: the history says the zones were opened, no spread LP was
    solved, the bound is ≥ the exact optimum and the plan passes the independent checker."""
    inst = small(0, steps=8, n_areas=5, n_zones=4)
    cg = optimized.relaxation_cg

    def two_rounds(master, *, stage, stop=None, **kw):
        if stage == 1:
            inner = stop
            stop = lambda h: bool(inner(h)) | (sum(r.get("stage") == 1 for r in h) >= 2)  # noqa: E731
        return cg(master, stage=stage, stop=stop, **kw)

    monkeypatch.setattr(optimized, "relaxation_cg", two_rounds)
    monkeypatch.setattr(optimized, "OPEN_ZONES_MASTERS", 1e9)
    # the stay plan is this instance's optimum (1.5194): with its columns the first master
    # converges and certifies it, so no zone would be opened; without them, two rounds
    monkeypatch.setattr(optimized, "_add_stay_columns", lambda *a: 0)
    res = optimized.plan_optimized(inst, time_limit_s=8, alpha_share=0.2, spread_share=0.1, share_pool=1,
                                   open_zones=2)
    hist = res.report["history"]
    assert [h["zones"] for h in hist if h.get("stage") == "open-zones"] == [2]
    assert not [h for h in hist if h.get("stage") == "spread-lp"]
    alpha = [h for h in hist if h.get("stage") == "alpha"]
    assert alpha and alpha[0]["w"] == "opened-last"  # the opened master's own w first
    assert res.report["lp_bound"] <= min(h["bound"] for h in alpha) + 1e-12
    assert res.upper_bound >= plan_exact(inst, time_limit_s=60).objective * (1 - 1e-9)
    assert res.upper_bound >= res.objective
    extra = {"upper_bound": res.upper_bound, "gap": res.gap}
    assert checker_problems(inst, res.plan, res.allocation, "optimized", extra) == []


def test_milp_root_fits_scales_the_last_master_by_the_shares():
    inst = small(1, **MID)
    _, _, m = _master(inst)
    n = len(m.model.s_a)
    st = optimized._State(t0=time.perf_counter(), budget=100.0)
    assert optimized._milp_root_fits(m, st, 0.0)  # no stage-1 master measured: no reason to skip
    st.history += [{"stage": 1, "objective": 0.1, "master_seconds": 99.0, "shares_open": n},
                   {"stage": 1, "objective": 0.2, "master_seconds": 10.0, "shares_open": n // 4}]
    need = 10.0 * n / (n // 4)  # ~40 s: the last master times 4x its shares
    margin = optimized.MILP_ROOT_MARGIN  # the root, then time to branch
    assert margin >= 1.0
    assert optimized._milp_root_fits(m, st, margin * need + 0.5)
    assert st.milp_root_s == pytest.approx(need)  # the MILP's history row reports it
    assert not optimized._milp_root_fits(m, st, margin * need - 0.5)
    assert st.history[-1]["skipped"] == "its root LP does not fit"
    assert st.history[-1]["need_s"] == pytest.approx(need)


def test_stage1_stops_when_the_next_master_cannot_end_by_the_deadline():
    st = optimized._State(t0=time.perf_counter(), budget=100.0)
    row = {"stage": 1, "objective": 0.1, "bound": 1.0, "master_seconds": 5.0}
    m = _master(small(1, **MID))[2]
    far = optimized._Stage1Stop(m, st, time.perf_counter() + 60.0, None)
    assert not far(st.history + [row])  # one round: not stalled, 5 s fit in 60
    near = optimized._Stage1Stop(m, st, time.perf_counter() + 3.0, None)
    assert near([row])  # 5 s do not fit in 3
    assert st.history[-1]["stage"] == "stage1-stop" and st.history[-1]["next_master_s"] == 5.0
    # the stall rule still holds: three rounds within 1 % stop even far from the deadline
    rows = [{"stage": 1, "objective": 0.1, "bound": 1.0, "master_seconds": 1.0} for _ in range(3)]
    assert far(rows)


def test_stage1_opens_the_zones_when_two_opened_masters_are_left_or_at_a_stall():
    inst = small(1, **MID)
    cut, net, m = _master(inst)
    m.add_paths(_initial_paths(cut, net, m)[:1])
    st = optimized._State(t0=time.perf_counter(), budget=100.0)
    grow = m.open_after(3) / m.pool.n_open
    assert grow > 1.0
    row = {"stage": 1, "objective": 0.1, "bound": 1.0, "master_seconds": 1.0}
    # 2 opened masters (2 x 1 s x grow) fit in 60 s: pooled rounds go on, nothing opened
    hook = optimized._Stage1Stop(m, st, time.perf_counter() + 60.0, 3)
    assert not hook([row]) and not hook.opened
    # within 1.5 x grow s: the zones open and stage 1 goes on (one opened master fits)
    n = m.pool.n_open
    hook = optimized._Stage1Stop(m, st, time.perf_counter() + 1.5 * grow, 3)
    assert not hook([row]) and hook.opened and m.pool.n_open > n
    assert st.history[-1]["stage"] == "open-zones"
    # an opened master (grow x 10 s) would not fit but a pooled one (10 s) does: the
    # pooled rounds go on, nothing opened, no stop
    _, _, m3 = _master(inst)
    m3.add_paths(_initial_paths(cut, net, m3)[:1])
    grow3 = m3.open_after(3) / m3.pool.n_open
    assert grow3 > 1.1
    slow = dict(row, master_seconds=10.0)
    hook = optimized._Stage1Stop(m3, st, time.perf_counter() + 10.0 * (1.0 + grow3) / 2, 3)
    n = m3.pool.n_open
    assert not hook([slow]) and not hook.opened and m3.pool.n_open == n
    # a stalled pooled stage 1 opens the zones instead of stopping
    _, _, m2 = _master(inst)
    m2.add_paths(_initial_paths(cut, net, m2)[:1])
    hook = optimized._Stage1Stop(m2, st, time.perf_counter() + 60.0, 3)
    assert not hook([dict(row) for _ in range(3)]) and hook.opened


def test_stage2_is_skipped_when_its_time_cannot_hold_two_stage1_masters():
    st = optimized._State(t0=time.perf_counter(), budget=100.0)
    assert optimized._stage2_fits(st, 0.5)  # nothing measured
    st.history.append({"stage": 1, "objective": 0.2, "master_seconds": 10.0})
    assert optimized._stage2_fits(st, 20.0)
    assert not optimized._stage2_fits(st, 19.0)
    assert st.history[-1] == {"stage": 2, "skipped": "no master fits", "limit_s": 19.0, "last_master_s": 10.0}
