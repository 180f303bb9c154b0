"""Metrics and the service table on a hand-computed 2-area, 2-zone, 1-UAV case."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import InstanceError
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Allocation, Instance, Plan
from pipeline.planning.metrics import (
    METRIC_NAMES,
    jain_index,
    mission_lengths,
    per_area_total,
    per_step_total,
    service_table,
    strategy_metrics,
)

C, T_, R = COVER, TRAVEL, RECHARGE


@pytest.fixture()
def case():
    """Zone 0 is the site, zone 1 one link away; area 0 hears zone 0, area 1 zone 1.

    B = 5, H = 3, K = 6.  The UAV covers 0, covers 0, travels 0→1, covers 1, travels
    1→0, recharges.  Spectrum: steps 0 and 1 all of zone 0 to area 0 (step 1 has no
    vehicles there: wasted), step 3 all of zone 1 to area 1.
    """
    inst = Instance(
        T_mbps=np.array([[10.0, 0.0], [0.0, 8.0]]),
        N=np.array([[2.0, 0, 1, 0, 0, 0], [1.0, 0, 0, 2, 4, 0]]),
        is_recharge=np.array([True, False]),
        links=np.array([[0, 1], [1, 0]], dtype=np.int32),
        drones=1,
        battery_steps=5,
        window_steps=3,
    )
    plan = Plan(
        action=np.array([[C, C, T_, C, T_, R]], dtype=np.int8),
        zone=np.array([[0, 0, 0, 1, 1, 0]], dtype=np.int32),
        to_zone=np.array([[0, 0, 1, 1, 0, 0]], dtype=np.int32),
        battery_after=np.array([[4, 3, 2, 1, 0, 5]], dtype=np.int32),
    )
    alloc = Allocation(
        step=np.array([0, 1, 3]),
        zone=np.array([0, 0, 1]),
        area=np.array([0, 0, 1]),
        share=np.array([1.0, 1.0, 1.0]),
    )
    return inst, plan, alloc


def test_service_table_hand_computed(case):
    inst, _, alloc = case
    s = service_table(inst, alloc, "base")
    assert list(s.columns) == [
        "strategy", "area_id", "step", "vehicles", "throughput_mbps",
        "per_vehicle_mbps", "per_vehicle_avg_mbps",
    ]
    assert len(s) == 12 and (s["strategy"] == "base").all()
    a0, a1 = s[s.area_id == 0], s[s.area_id == 1]
    np.testing.assert_allclose(a0.throughput_mbps, [10, 10, 0, 0, 0, 0])
    np.testing.assert_allclose(a1.throughput_mbps, [0, 0, 0, 8, 0, 0])
    nan = np.nan
    # μ = throughput / N where N > 0
    np.testing.assert_allclose(a0.per_vehicle_mbps, [5, nan, 0, nan, nan, nan])
    np.testing.assert_allclose(a1.per_vehicle_mbps, [0, nan, nan, 4, 0, nan])
    # μ̄ over the H = 3 window, only steps with vehicles; NaN if none
    np.testing.assert_allclose(a0.per_vehicle_avg_mbps, [5, 5, 2.5, 0, 0, nan])
    np.testing.assert_allclose(a1.per_vehicle_avg_mbps, [0, 0, 0, 4, 2, 2])


def test_strategy_metrics_hand_computed(case):
    inst, plan, alloc = case
    m = strategy_metrics(inst, plan, alloc, strategy="base", extra={"solve_seconds": 1.5})
    assert list(m.metric) == [*METRIC_NAMES, "solve_seconds"]
    v = dict(zip(m.metric, m.value))
    # (1, 0) is unservable: area 1 is heard only from zone 1, e(1) = 1 > 0
    assert v["unservable_pairs"] == 1 and v["unservable_vehicle_steps"] == 1.0
    # servable μ̄: (0,0)=5, (0,2)=2.5, (1,3)=4, (1,4)=2
    assert v["min_avg_per_vehicle_mbps"] == pytest.approx(2.0)
    assert v["mean_total_throughput_mbps"] == pytest.approx(28 / 6)
    # x = (20, 8): (28)² / (2 · (400 + 64))
    assert v["jain_index"] == pytest.approx(784 / 928)
    assert v["share_cover"] == pytest.approx(0.5)
    assert v["share_travel"] == pytest.approx(1 / 3)
    assert v["share_recharge"] == pytest.approx(1 / 6)
    assert v["mean_recharge_units"] == 5.0
    assert v["missions"] == 1 and v["mission_mean_steps"] == 5.0
    assert v["solve_seconds"] == 1.5
    np.testing.assert_allclose(per_step_total(inst, alloc), [10, 10, 0, 8, 0, 0])
    np.testing.assert_allclose(per_area_total(inst, alloc), [20, 8])


def test_missions_cut_by_horizon_and_recharge_units():
    plan = Plan(
        action=np.array([[R, C, T_, R, C, C], [C, C, C, C, C, C]], dtype=np.int8),
        zone=np.zeros((2, 6), dtype=np.int32),
        to_zone=np.zeros((2, 6), dtype=np.int32),
        battery_after=np.array([[4, 3, 2, 4, 3, 2], [3, 2, 1, 0, 0, 0]], dtype=np.int32),
    )
    ml = mission_lengths(plan, strategy="x")
    assert ml.to_dict("list") == {
        "strategy": ["x", "x", "x"],
        "drone": [0, 0, 1],
        "mission": [0, 1, 0],
        "start_step": [1, 4, 0],
        "steps": [2, 2, 6],
    }
    inst = Instance(
        T_mbps=np.ones((1, 1)), N=np.ones((1, 6)), is_recharge=np.array([True]),
        links=np.zeros((0, 2), dtype=np.int32), drones=2, battery_steps=4, window_steps=2,
    )
    v = dict(zip(*strategy_metrics(inst, plan, Allocation.empty(), strategy="x")[["metric", "value"]].T.values))
    # recharge at step 0 replenishes 0 (battery B before step 0), at step 3 4 - 2 = 2
    assert v["mean_recharge_units"] == 1.0
    assert v["missions"] == 3 and v["mission_mean_steps"] == pytest.approx(10 / 3)
    # nothing served: min 0, Jain of an all-zero (equal) allocation is 1
    assert v["min_avg_per_vehicle_mbps"] == 0.0 and v["jain_index"] == 1.0


def test_jain_index_values():
    assert jain_index(np.array([3.0, 3.0, 3.0])) == pytest.approx(1.0)
    assert jain_index(np.array([1.0, 0.0, 0.0, 0.0])) == pytest.approx(0.25)
    assert jain_index(np.zeros(3)) == 1.0
    assert np.isnan(jain_index(np.zeros(0)))


def test_bad_allocation_and_plan_raise_instance_error(case):
    inst, plan, _ = case
    bad = Allocation(step=np.array([0]), zone=np.array([5]), area=np.array([0]), share=np.array([1.0]))
    with pytest.raises(InstanceError, match="allocation.zone_id"):
        service_table(inst, bad, "x")
    short = Plan(plan.action[:, :3], plan.zone[:, :3], plan.to_zone[:, :3], plan.battery_after[:, :3])
    with pytest.raises(InstanceError, match="plans"):
        strategy_metrics(inst, short, Allocation.empty(), strategy="x")


def test_service_nan_where_no_vehicles_is_pandas_missing(case):
    inst, _, alloc = case
    s = service_table(inst, alloc, "base")
    assert s["per_vehicle_mbps"].isna().sum() == 7 == int((inst.N == 0).sum())
    assert isinstance(s, pd.DataFrame) and s["strategy"].dtype == "string"
