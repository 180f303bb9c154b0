"""A 4-variant sweep (fleet sizes) on a 2-worker local Dask cluster against a real local Prefect server."""

from __future__ import annotations

import subprocess

import pandas as pd
import pytest
from conftest_prefect import PROJECT_ROOT, VENV_BIN, write_small_scenario

from flows.sweep import grid, variant_label

pytestmark = [pytest.mark.prefect_server, pytest.mark.xdist_group("prefect-server")]


def test_grid_and_labels():
    g = grid({"fleet.drones": [2, 3], "fleet.battery_steps": [6, 8]})
    assert g == [
        {"fleet": {"battery_steps": 6, "drones": 2}},
        {"fleet": {"battery_steps": 6, "drones": 3}},
        {"fleet": {"battery_steps": 8, "drones": 2}},
        {"fleet": {"battery_steps": 8, "drones": 3}},
    ]
    assert variant_label(g[1]) == "battery_steps-6-drones-3"
    assert variant_label({"hazard": {"flood_elevation_m": 2.5}}) == "flood_elevation_m-2.5"


def test_sweep_fleet_sizes_on_dask(prefect_server, tmp_path):
    scn = write_small_scenario(tmp_path / "scn")
    out = tmp_path / "out"
    r = subprocess.run(
        [str(VENV_BIN / "python"), "-m", "flows.sweep", str(scn), "--set", "fleet.drones=1,2,3,4",
         "--workers", "2", "--out", str(out)],
        cwd=PROJECT_ROOT, env=prefect_server.env(), capture_output=True, text=True, timeout=240,
    )
    assert r.returncode == 0, r.stderr[-5000:]
    print(r.stdout)
    table = pd.read_csv(out / "sweep-small.csv")
    assert sorted(table["variant"].unique()) == ["drones-1", "drones-2", "drones-3", "drones-4"]
    assert set(table["strategy"]) == {"relaxed", "baseline"}
    for d in (1, 2, 3, 4):  # one published, valid dataset per variant
        ds = out / f"small-drones-{d}"
        v = subprocess.run([str(VENV_BIN / "uavcover"), "validate", str(ds)], capture_output=True, text=True,
                           timeout=120)
        assert v.returncode == 0, v.stderr
        plans = pd.read_parquet(ds / "plans.parquet")
        assert plans.groupby("strategy")["drone"].nunique().max() <= d
    rel = table[table["strategy"] == "relaxed"].set_index("variant")["objective_mbps"]
    # more UAVs never make the relaxed plan's max-min objective worse (nested fleets)
    assert rel["drones-4"] >= rel["drones-1"] * (1 - 1e-6)
    assert (table["jain_index"].between(0, 1)).all()
    # variants 2-4 reused every stage up to radio from the first variant's cache
    cached = table.groupby("variant")["stages_cached"].first()
    assert cached["drones-1"] == 0 and (cached.drop("drones-1") == 7).all()
