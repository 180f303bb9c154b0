"""The planning instance: the contract's servable rule and clear errors on bad instance input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from flows.plan import load_instance_tables
from pipeline.errors import InstanceError
from pipeline.planning.instance import UNREACHABLE, Instance
from pipeline.planning.run import run_strategies


def tables(*, T: np.ndarray, N: np.ndarray, sites: list[int], links: list[tuple[int, int]]):
    A, Z = T.shape
    zones = pd.DataFrame({"zone_id": np.arange(Z, dtype=np.int32),
                          "is_recharge": np.isin(np.arange(Z), sites)})
    zl = pd.DataFrame(links, columns=["from_zone", "to_zone"]).astype(np.int32)
    a, z = np.nonzero(T)
    thr = pd.DataFrame({"area_id": a.astype(np.int32), "zone_id": z.astype(np.int32),
                        "throughput_mbps": T[a, z]})
    aa, kk = np.meshgrid(np.arange(A), np.arange(N.shape[1]), indexing="ij")
    veh = pd.DataFrame({"area_id": aa.ravel().astype(np.int32), "step": kk.ravel().astype(np.int32),
                        "vehicles": N.ravel()})
    return zones, zl, thr, veh


def line_instance(**kw) -> Instance:
    """4 zones on a line 0-1-2-3, site at 0; area 2 only seen from zone 3."""
    T = np.array([[5.0, 0, 0, 0], [0, 4.0, 0, 0], [0, 0, 0, 3.0]])
    N = np.ones((3, 8))
    links = [(0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 2)]
    z, zl, thr, veh = tables(T=T, N=N, sites=[0], links=links)
    args = dict(drones=1, battery_steps=kw.pop("battery_steps", 10), window_steps=kw.pop("window_steps", 2))
    return Instance.from_tables(z, zl, thr, veh, n_areas=3, steps=8, **args)


def test_earliest_reach_usable_and_servable() -> None:
    inst = line_instance(battery_steps=6)
    assert inst.earliest_reach().tolist() == [0, 1, 2, 3]
    # 2 e(z) + 1 <= B = 6: zones 0, 1, 2 usable; zone 3 (e = 3) is not
    assert inst.usable_zones().tolist() == [True, True, True, False]
    serv = inst.servable()
    assert serv[0].all()  # site area: from step 0
    assert not serv[1, 0] and serv[1, 1:].all()  # zone 1 reachable from step 1
    assert not serv[2].any()  # only zone 3 sees area 2: unservable, excluded


def test_unservable_area_is_reported_in_metrics() -> None:
    inst = line_instance(battery_steps=6)
    res = run_strategies(inst, ["baseline"], time_limit_s=30)
    m = dict(zip(res.metrics["metric"], res.metrics["value"], strict=True))
    assert m["unservable_pairs"] == 8 + 1  # area 2 at every step, area 1 at step 0
    assert m["unservable_vehicle_steps"] == pytest.approx(9.0)
    # the min runs over the servable pairs only (area 2 would make it 0 otherwise)
    svc = res.service.set_index(["area_id", "step"])["per_vehicle_avg_mbps"]
    serv = inst.servable()
    want = min(svc[(a, k)] for a in range(3) for k in range(8) if serv[a, k])
    assert m["min_avg_per_vehicle_mbps"] == pytest.approx(want)


def test_zone_without_links_is_unreachable_not_a_crash() -> None:
    T = np.array([[5.0, 2.0]])
    z, zl, thr, veh = tables(T=T, N=np.ones((1, 5)), sites=[0], links=[])
    inst = Instance.from_tables(z, zl, thr, veh, drones=1, battery_steps=4, window_steps=2)
    assert inst.earliest_reach()[1] == UNREACHABLE and not inst.usable_zones()[1]
    res = run_strategies(inst, ["relaxed", "baseline"], time_limit_s=30)
    assert (res.plans["zone_id"] == 0).all()


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda z, zl, t, v: (z, zl.assign(to_zone=np.int32(9)), t, v), "zone_links.to_zone"),
        (lambda z, zl, t, v: (z, zl, t.assign(area_id=np.int32(-1)), v), "throughput.area_id"),
        (lambda z, zl, t, v: (z.assign(zone_id=np.int32(3)), zl, t, v), "zones.zone_id"),
        (lambda z, zl, t, v: (z.assign(is_recharge=False), zl, t, v), "zones.is_recharge"),
        (lambda z, zl, t, v: (z, zl, t, v.assign(vehicles=-1.0)), "vehicles.vehicles"),
        (lambda z, zl, t, v: (z, zl, t.drop(columns=["throughput_mbps"]), v), "throughput"),
    ],
)
def test_bad_instance_tables_name_the_field(mutate, field) -> None:
    T = np.array([[5.0, 2.0]])
    z, zl, thr, veh = tables(T=T, N=np.ones((1, 5)), sites=[0], links=[(0, 1), (1, 0)])
    z, zl, thr, veh = mutate(z, zl, thr, veh)
    with pytest.raises(InstanceError) as err:
        Instance.from_tables(z, zl, thr, veh, drones=1, battery_steps=4, window_steps=2, n_areas=1, steps=5)
    assert field in str(err.value)


def test_h_larger_than_k_and_b_below_two() -> None:
    with pytest.raises(InstanceError, match="window_steps"):
        line_instance(window_steps=9)
    with pytest.raises(InstanceError, match="battery_steps"):
        line_instance(battery_steps=1)


def test_missing_instance_tables(tmp_path: Path) -> None:
    with pytest.raises(InstanceError, match="missing instance table"):
        load_instance_tables(tmp_path)
    with pytest.raises(InstanceError, match="not found"):
        load_instance_tables(tmp_path / "nope")
