"""The warm leximin levels past pins that drifted apart (``_WarmModel.repin``).

Each warm level pins its blocked pairs at their values at that level's exact point.
Every point meets the older pins to the solver's tolerance, but after some levels no
point meets all of them together: HiGHS then reports the next level LP ``Infeasible``
(or ``Unknown``), and the levels stopped there, short of the leximin vector (on these
instances 80 of 90 and 105 of 154 pairs; San Francisco's stay flights 638 of 1,497).
The re-pin sets every fixed pair at ONE point, the last level's, and the levels go on.

Checked against tests/leximin_check.py's textbook filling (scipy, one saturation LP per
pair), which imports nothing from ``pipeline``, and tests/reference.py's leximin vector
of the published allocation.
"""

from __future__ import annotations

import numpy as np
import pytest
import reference as ref
from instances import leximin_filling, servable_ref

from pipeline.planning.allocation_lp import build_allocation_lp, plan_capacity
from pipeline.planning.leximin import leximin_shares_warm
from pipeline.planning.objectives import Objective, allocate
from pipeline.planning.random_instance import evacuation_waves
from pipeline.planning.stay import stay_plan

#: (areas, zones, steps): waves instances whose warm levels stopped at an infeasible
#: level LP before the re-pin (3 UAVs, 2 sites, B = 6, H = 4, seed 0)
CASES = [(10, 4, 12), (14, 5, 14)]


def _instance(n_areas: int, n_zones: int, steps: int):
    return evacuation_waves(n_areas=n_areas, n_zones=n_zones, n_sites=2, steps=steps, drones=3, battery_steps=6,
                            window_steps=4, seed=0)


@pytest.mark.parametrize(("n_areas", "n_zones", "steps"), CASES)
def test_warm_levels_reach_the_whole_vector_past_drifted_pins(n_areas: int, n_zones: int, steps: int) -> None:
    """The levels re-pin at least once and then fix every pair, at the textbook values;
    the published allocation's own leximin vector is the same."""
    inst = _instance(n_areas, n_zones, steps)
    plan = stay_plan(inst)
    want = leximin_filling(inst, plan)
    run = leximin_shares_warm(build_allocation_lp(inst, plan_capacity(inst, plan)))
    assert run.repins >= 1, "the instance no longer needs a re-pin: pick one that does"
    assert run.complete and run.status == "Optimal", run.status
    assert np.allclose(np.sort(run.fixed_value), want, rtol=1e-5, atol=1e-9)
    levels = [lv["value"] for lv in run.levels]
    assert all(b > a for a, b in zip(levels, levels[1:])), "level values must increase"

    res = allocate(inst, plan, Objective("leximin"), leximin_method="warm")
    assert res.status == "Optimal" and res.info["repins"] >= 1
    thr = ref.area_throughput(inst.T_mbps, zip(res.allocation.step, res.allocation.zone, res.allocation.area,
                                               res.allocation.share), inst.n_areas, inst.steps)
    got = np.asarray(ref.leximin_vector(ref.mubar(thr, inst.N, inst.window_steps), servable_ref(inst)))
    assert np.allclose(got, want, rtol=1e-5, atol=1e-9)
