"""The independent plan checker: valid hand-made tables pass, each violation is named."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from plan_checker import check_dataset_dir, check_dataset_plans, tables_from_arrays

from pipeline.planning.instance import Allocation, Instance, Plan
from pipeline.planning.metrics import service_table, strategy_metrics

B, H = 5, 3


def base_tables() -> dict[str, pd.DataFrame]:
    """3 zones on a line 0-1-2 (site 0), 2 areas, 6 steps, one UAV; a valid plan:
    cover 0, cover 0, travel 0→1, cover 1, travel 1→0, recharge 0."""
    T = np.array([[10.0, 4.0, 0.0], [0.0, 8.0, 6.0]])
    N = np.array([[2.0, 0, 1, 0, 3, 0], [1.0, 0, 0, 2, 4, 1]])
    is_r = np.array([True, False, False])
    links = np.array([[0, 1], [1, 0], [1, 2], [2, 1]])
    tables = tables_from_arrays(T, N, is_r, links)
    plans = pd.DataFrame(
        {
            "strategy": pd.Series(["base"] * 6, dtype="string"),
            "drone": np.zeros(6, np.int32),
            "step": np.arange(6, dtype=np.int32),
            "action": pd.Series(["cover", "cover", "travel", "cover", "travel", "recharge"],
                                dtype="string"),
            "zone_id": np.array([0, 0, 0, 1, 1, 0], np.int32),
            "to_zone": np.array([0, 0, 1, 1, 0, 0], np.int32),
            "battery_after": np.array([4, 3, 2, 1, 0, 5], np.int32),
        }
    )
    alloc = Allocation(
        step=np.array([0, 1, 3, 3]), zone=np.array([0, 0, 1, 1]),
        area=np.array([0, 0, 0, 1]), share=np.array([1.0, 0.5, 0.25, 0.75]),
    )
    inst = Instance.from_tables(**tables, drones=1, battery_steps=B, window_steps=H)
    codes = {"cover": 0, "travel": 1, "recharge": 2}
    plan = Plan(
        action=np.array([[codes[a] for a in plans["action"]]], np.int8),
        zone=plans["zone_id"].to_numpy()[None, :],
        to_zone=plans["to_zone"].to_numpy()[None, :],
        battery_after=plans["battery_after"].to_numpy()[None, :],
    )
    return {
        **tables,
        "plans": plans,
        "allocation": alloc.to_frame("base"),
        "service": service_table(inst, alloc, "base"),
        "metrics": strategy_metrics(inst, plan, alloc, strategy="base"),
    }


def run(tables) -> list[str]:
    return check_dataset_plans(**tables, battery_steps=B, window_steps=H)


def test_valid_tables_pass():
    assert run(base_tables()) == []


def test_metric_values_recomputed_independently():
    t = base_tables()
    v = dict(zip(t["metrics"].metric, t["metrics"].value))
    # the checker agrees with pipeline.metrics, and this is what both say
    assert v["unservable_pairs"] == 1  # (1, 0): area 1 hears zones 1, 2 only, e(1) = 1
    # x_0 = 10·1 + 10·0.5 + 4·0.25 = 16, x_1 = 8·0.75 = 6
    assert v["jain_index"] == pytest.approx(22**2 / (2 * (16**2 + 6**2)))


def edit(t, table, mask_col, mask_val, col, value):
    df = t[table].copy()
    df.loc[df[mask_col] == mask_val, col] = value
    t[table] = df
    return t


@pytest.mark.parametrize(
    ("mutate", "kind"),
    [
        # step 3 starts at zone 2 although step 2 ended at zone 1 (and so on)
        (lambda t: edit(t, "plans", "step", 3, "zone_id", 2), "teleport"),
        (lambda t: edit(t, "plans", "step", 4, "battery_after", -1), "battery below 0"),
        (lambda t: _recharge_off_site(t), "recharge off-site"),
        (lambda t: _travel_non_link(t), "travel over a non-link"),
        (lambda t: _over_allocate(t), "over-allocation"),
        (lambda t: _wrong_metric(t), "wrong metric"),
        (lambda t: edit(t, "plans", "step", 2, "battery_after", 3), "wrong battery"),
        (lambda t: _alloc_uncovered(t), "over-allocation"),
        (lambda t: _wrong_service(t), "wrong service"),
        (lambda t: _duplicate_row(t), "duplicate row"),
        (lambda t: edit(t, "plans", "step", 0, "zone_id", 1), "start off-site"),
    ],
)
def test_each_violation_is_named(mutate, kind):
    found = run(mutate(base_tables()))
    assert any(line.startswith(f"{kind}:") for line in found), found


def _recharge_off_site(t):
    # recharge at zone 1 (not a site) at step 3, battery back to B
    t = edit(t, "plans", "step", 3, "action", "recharge")
    return edit(t, "plans", "step", 3, "battery_after", B)


def _travel_non_link(t):
    # travel 0 → 2 at step 2 (no link), then the rest starts from 2
    t = edit(t, "plans", "step", 2, "to_zone", 2)
    return edit(t, "plans", "step", 3, "zone_id", 2)


def _over_allocate(t):
    a = t["allocation"].copy()
    a.loc[(a.step == 3) & (a.area_id == 1), "share"] = 0.9  # 0.25 + 0.9 > 1
    t["allocation"] = a
    return t


def _alloc_uncovered(t):
    # share at step 2 in zone 1: the UAV is travelling then, nobody covers it
    row = pd.DataFrame({"strategy": pd.Series(["base"], dtype="string"), "step": [2],
                        "zone_id": [1], "area_id": [0], "share": [0.5]})
    t["allocation"] = pd.concat([t["allocation"], row], ignore_index=True)
    return t


def _wrong_metric(t):
    m = t["metrics"].copy()
    m.loc[m.metric == "min_avg_per_vehicle_mbps", "value"] += 0.1
    t["metrics"] = m
    return t


def _wrong_service(t):
    s = t["service"].copy()
    s.loc[(s.area_id == 1) & (s.step == 5), "per_vehicle_avg_mbps"] *= 1.01
    t["service"] = s
    return t


def _duplicate_row(t):
    t["plans"] = pd.concat([t["plans"], t["plans"].iloc[[2]]], ignore_index=True)
    return t


def test_messages_name_the_place():
    found = run(edit(base_tables(), "plans", "step", 4, "battery_after", -1))
    assert any("drone=0, step=4" in line and "battery below 0" in line for line in found)


def test_check_dataset_dir_reads_parquet_and_manifest(tmp_path):
    t = base_tables()
    for name, df in t.items():
        df.to_parquet(tmp_path / f"{name}.parquet")
    (tmp_path / "manifest.json").write_text(
        json.dumps({"parameters": {"battery_steps": B, "window_steps": H}})
    )
    assert check_dataset_dir(tmp_path) == []
    # the wrong B makes every battery value wrong
    assert any(x.startswith("wrong battery") for x in check_dataset_dir(tmp_path, battery_steps=6,
                                                                        window_steps=H))
    (tmp_path / "service.parquet").unlink()
    assert check_dataset_dir(tmp_path)[0].startswith("missing table")


def test_contract_2_metrics_by_hand():
    """base_tables by hand: servable (a,k) with μ̄ (weight N): (0,0) 5 (2), (0,2) 2.5 (1),
    (0,4) 0 (3), (1,3) 3 (2), (1,4) 1.5 (4), (1,5) 1 (1) [(1,0) is not servable: zone 1 is
    one link away]; cumulative weights of the sorted values 3, 4, 8, 9, 11, 13 -> p01 = p05 =
    p10 = 0, p50 = 1.5 (cumulative 8 >= 6.5).  Vehicles per step 3, 0, 1, 2, 7, 1 (peak 7):
    steps 2, 4, 5 are busy with no UAV covering.  Per-vehicle totals 16/6 and 6/8: Jain
    = (41/12)² / (2·1105/144) = 1681/2210."""
    t = base_tables()
    got = dict(zip(t["metrics"]["metric"], t["metrics"]["value"], strict=True))
    expected = {"mubar_p01_mbps": 0.0, "mubar_p05_mbps": 0.0, "mubar_p10_mbps": 0.0, "mubar_p50_mbps": 1.5,
                "fleet_idle_busy_steps": 3.0, "jain_index_per_vehicle": 1681 / 2210, "jain_areas": 2.0,
                "steps_with_vehicles": 5.0, "leximin_levels": 0.0}
    assert {k: got[k] for k in expected} == pytest.approx(expected, rel=1e-12)
    wrong = t["metrics"].copy()
    wrong.loc[wrong["metric"] == "mubar_p50_mbps", "value"] = 2.5
    wrong.loc[wrong["metric"] == "jain_areas", "value"] = np.inf
    out = run({**t, "metrics": wrong})
    assert any(x.startswith("wrong metric") and "mubar_p50_mbps" in x for x in out)
    assert any(x.startswith("non-finite metric") and "jain_areas" in x for x in out)
