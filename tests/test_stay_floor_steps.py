"""The stay floor without its eq. (10) LP (issue 19, session 8): on late-decay:0 that LP
(43,144 pairs, 1.35M nonzeros) took 75-170 s and left the master no time; the per-step
max-min shares (:func:`~pipeline.planning.stay_floor.step_allocation`) are a feasible
allocation of the same flights in about a second."""

from __future__ import annotations

import numpy as np
import pytest
from instances import checker_problems, late, reference_objective, small

from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.allocation_lp import build_allocation_lp, plan_capacity
from pipeline.planning.network import build_network
from pipeline.planning.start import start_sites
from pipeline.planning.stay import stay_plan
from pipeline.planning.stay_floor import floor_bound, stay_floor, step_allocation

MID = dict(n_areas=30, n_zones=16, n_sites=3, steps=40, drones=5, battery_steps=8, window_steps=6)


def lp_value(inst) -> float:
    return reference_objective(inst, allocate_spectrum(inst, stay_plan(inst), lexicographic=False).allocation)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_step_windows_make_the_per_step_shares_the_lp_optimum(seed):
    """H = 1: μ̄(a,k) = μ(a,k) (eq. 9), so eq. (10) is min over steps of each step's own
    max-min: the per-step shares reach the LP's optimum exactly (the floor without its LP)."""
    inst = small(seed, **{**MID, "window_steps": 1})
    floor = stay_floor(inst, time_limit_s=10, lp_limit_s=0.0)
    assert not floor.optimal and "per-step" in floor.result.status
    want = lp_value(inst)
    assert want > 0
    assert floor.objective == pytest.approx(want, rel=1e-6)
    assert floor.objective == pytest.approx(reference_objective(inst, floor.result.allocation), rel=1e-9)
    assert checker_problems(inst, floor.plan, floor.result.allocation, "stay") == []


@pytest.mark.parametrize("seed,first_step", [(0, 0), (1, 12), (2, 20), (3, 12)])
def test_per_step_shares_are_feasible_and_never_above_the_lp(seed, first_step):
    inst = late(small(seed, **MID), first_step)
    lp = build_allocation_lp(inst, plan_capacity(inst, stay_plan(inst)))
    s, w = step_allocation(inst, lp)
    tot = np.zeros(lp.capacity.shape)
    np.add.at(tot, (lp.s_k, lp.s_z), s)
    assert (s >= 0).all() and (tot <= lp.capacity + 1e-12).all()
    floor = stay_floor(inst, time_limit_s=10, lp_limit_s=0.0)
    full = stay_floor(inst, time_limit_s=10)
    assert full.optimal and "eq. (10) LP" in full.result.status
    want = lp_value(inst)
    assert full.objective == pytest.approx(want, rel=1e-5)
    assert floor.objective <= want * (1 + 1e-6)
    assert floor.objective == pytest.approx(reference_objective(inst, floor.result.allocation), rel=1e-9)
    assert checker_problems(inst, floor.plan, floor.result.allocation, "stay") == []
    # its duals are pair weights: floor_bound at them is a certified bound (≥ any plan's value)
    assert w is not None and (w >= 0).all()
    net = build_network(inst, start_zone=start_sites(inst))
    assert np.isfinite(floor_bound(inst, net, w)) and floor_bound(inst, net, w) >= full.objective * (1 - 1e-6)


def test_the_floor_keeps_the_better_of_the_two():
    """H = 6 on small(1): the window lets the LP trade steps; the full floor is never
    below the per-step one, and at lp_limit_s = 0 no LP runs."""
    inst = small(1, **MID)
    quick = stay_floor(inst, time_limit_s=10, lp_limit_s=0.0)
    full = stay_floor(inst, time_limit_s=10)
    assert "eq. (10) LP" not in quick.result.status.replace("(eq. (10) LP no time)", "")
    assert full.objective >= quick.objective * (1 - 1e-9)
    assert full.result.levels and not quick.result.levels  # only an LP optimum claims its level's bound
