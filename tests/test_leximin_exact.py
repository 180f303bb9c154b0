"""Exact leximin over flights and shares (plan_exact, objective leximin) against brute force.

The independent formulation is tests/leximin_check.py's :func:`brute_force_leximin`: every
coverage pattern of the fleet (each UAV's flights enumerated step by step), the leximin
vector of each by textbook progressive filling with one saturation LP per pair (scipy),
the best by tests/reference.py's order.  It imports nothing from ``pipeline``.
"""

from __future__ import annotations

import leximin_check as lc
import numpy as np
import pytest
import reference as ref
from instances import RADIOS, contract_violations, small

from pipeline.planning.exact import plan_exact
from pipeline.planning.objectives import Objective
from pipeline.planning.start import start_sites


def tiny(seed: int, radio: str):
    """2 UAVs, 5 steps, 4 zones (2 sites), 4 areas: a few hundred coverage patterns."""
    return small(seed, steps=5, n_areas=4, n_zones=4, radio=RADIOS[radio])


def reference_vector(inst, alloc) -> list[float]:
    thr = ref.area_throughput(inst.T_mbps, zip(alloc.step, alloc.zone, alloc.area, alloc.share),
                              inst.n_areas, inst.steps)
    srv = ref.servable(inst.T_mbps, inst.N, [tuple(x) for x in inst.links.tolist()], list(inst.is_recharge),
                       inst.battery_steps, inst.window_steps)
    return ref.leximin_vector(ref.mubar(thr, inst.N, inst.window_steps), srv)


@pytest.mark.parametrize(
    ("seed", "radio"),
    [(0, "decay"), (2, "paper-literal"),
     pytest.param(1, "decay", marks=pytest.mark.slow), pytest.param(0, "paper-literal", marks=pytest.mark.slow),
     pytest.param(2, "decay", marks=pytest.mark.slow), pytest.param(1, "paper-literal", marks=pytest.mark.slow)],
)
def test_exact_leximin_equals_brute_force_over_every_plan(seed: int, radio: str) -> None:
    inst = tiny(seed, radio)
    res = plan_exact(inst, objective=Objective("leximin"), time_limit_s=120)
    assert res.status == "Optimal" and res.proven_optimal
    got = reference_vector(inst, res.allocation)
    want, _, patterns = lc.brute_force_leximin(
        inst.T_mbps, inst.N, inst.window_steps, inst.links.tolist(), list(inst.is_recharge),
        list(start_sites(inst)), inst.steps, inst.battery_steps)
    assert patterns > 100 and len(got) == len(want) > 10
    # the MILP levels, each value repeated by its count, are the leximin vector to 1e-6
    vals = np.array([lv["value"] for lv in res.levels])
    assert np.all(np.diff(vals) > 0) and sum(lv["pairs"] for lv in res.levels) == len(want)
    expanded = np.repeat(vals, [lv["pairs"] for lv in res.levels])
    assert np.allclose(expanded, want, rtol=1e-6, atol=1e-9)
    # the plan's shares come from the allocation stage (LP progressive filling), whose
    # saturation test is exact to WITNESS_RTOL per candidate: measured 2.1e-6 relative
    # below on seed 1 paper-literal (one entry of a 13-way near-tie)
    assert np.allclose(got, want, rtol=5e-6, atol=1e-9)
    for lv in res.levels:  # each level's dual bound is at least its value, and tight when solved
        assert lv["value"] <= lv["bound"] <= lv["value"] * (1 + 1e-6) + 1e-9
    assert res.upper_bound == pytest.approx(want[0], rel=1e-6)
    assert contract_violations(inst, res.plan, res.allocation) == []


def test_exact_leximin_first_level_is_the_paper_optimum() -> None:
    """Level 1 is eq. (10): the same optimum as the paper's MILP; the later levels improve
    on the paper plan's own leximin allocation (or tie it)."""
    inst = tiny(0, "decay")
    lex = plan_exact(inst, objective=Objective("leximin"), time_limit_s=60)
    paper = plan_exact(inst, objective=Objective("leximin"), time_limit_s=60, formulation="paper")
    assert lex.levels[0]["value"] == pytest.approx(paper.objective, rel=1e-6)
    assert ref.leximin_compare(reference_vector(inst, lex.allocation), reference_vector(inst, paper.allocation),
                               rel_tol=1e-6) >= 0
