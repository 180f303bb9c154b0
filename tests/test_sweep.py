"""A 3-variant sweep (fleet sizes) on a 2-worker local Dask cluster against a real local Prefect server."""

from __future__ import annotations

import json
import subprocess

import pandas as pd
import pytest
from conftest_prefect import PROJECT_ROOT, VENV_BIN, write_small_scenario

pytestmark = [pytest.mark.prefect_server, pytest.mark.xdist_group("prefect-server")]


def test_sweep_fleet_sizes_on_dask(prefect_server, tmp_path):
    scn = write_small_scenario(tmp_path / "scn")
    out = tmp_path / "out"
    r = subprocess.run(
        [str(VENV_BIN / "python"), "-m", "flows.sweep", str(scn), "--set", "fleet.drones=10,1,2",
         "--workers", "2", "--out", str(out)],
        cwd=PROJECT_ROOT, env=prefect_server.env(), capture_output=True, text=True, timeout=900,
    )
    assert r.returncode == 0, r.stderr[-5000:]
    print(r.stdout)
    table = pd.read_parquet(out / "sweep-small.parquet")
    # one numeric column per swept key, sorted by value (1, 2, 10: not "10" before "2")
    assert pd.api.types.is_integer_dtype(table["fleet.drones"])
    assert table["fleet.drones"].tolist() == [1, 1, 2, 2, 10, 10]
    assert table["variant"].tolist()[::2] == ["drones-1", "drones-2", "drones-10"]
    assert set(table["strategy"]) == {"relaxed", "baseline"}
    csv = pd.read_csv(out / "sweep-small.csv")
    assert csv["fleet.drones"].tolist() == [1, 1, 2, 2, 10, 10]
    for d in (1, 2, 10):  # one published, valid dataset per variant; the metrics are the dataset's
        ds = out / f"small-drones-{d}"
        v = subprocess.run([str(VENV_BIN / "uavcover"), "validate", str(ds)], capture_output=True, text=True,
                           timeout=120)
        assert v.returncode == 0, v.stderr
        plans = pd.read_parquet(ds / "plans.parquet")
        assert plans.groupby("strategy")["drone"].nunique().max() <= d
        m = pd.read_parquet(ds / "metrics.parquet")
        row = table[table["fleet.drones"] == d].set_index("strategy")
        for strategy, part in m.groupby("strategy"):
            for metric, value in zip(part["metric"], part["value"]):
                assert row.loc[strategy, metric] == pytest.approx(value, rel=0, abs=0), (d, strategy, metric)
        assert json.loads((ds / "manifest.json").read_text())["parameters"]["drones"] == d
    assert not (out / "small").exists()  # the base build was never published over
    rel = table[table["strategy"] == "relaxed"].set_index("fleet.drones")["min_avg_per_vehicle_mbps"]
    # more UAVs never make the relaxed plan's max-min objective worse (nested fleets)
    assert rel[10] >= rel[1] * (1 - 1e-6)
    assert table["jain_index"].between(0, 1).all()
    # variants 2 and 3 reused every stage up to radio from the first variant's cache
    cached = table.groupby("variant")["stages_cached"].first()
    assert cached["drones-10"] == 0 and cached["drones-1"] == 7 and cached["drones-2"] == 7
    assert (out / "sweep-small.png").read_bytes()[:4] == b"\x89PNG"
    arts = subprocess.run([str(VENV_BIN / "prefect"), "artifact", "inspect", "sweep-small"], cwd=PROJECT_ROOT,
                          env=prefect_server.env(), capture_output=True, text=True, timeout=60)
    assert arts.returncode == 0 and "min_avg_per_vehicle_mbps" in arts.stdout
