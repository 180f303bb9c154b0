"""A sweep's grid is checked before anything starts; its table has numeric columns; its figure."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from conftest import PROJECT_ROOT, write_small_scenario

from flows.sweep_table import check_variants, figure_metrics, grid, parse_values, sweep_figure, sweep_table
from flows.variants import variant_label
from pipeline.errors import ConfigError

VENV_BIN = Path(sys.executable).parent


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


def test_parse_values():
    assert parse_values(["fleet.drones=5,10", "traffic.engine=queue,uxsim"]) == {
        "fleet.drones": [5, 10], "traffic.engine": ["queue", "uxsim"]}
    assert parse_values(["hazard.flood_elevation_m=2.5, 3"]) == {"hazard.flood_elevation_m": [2.5, 3]}
    with pytest.raises(ConfigError, match="expected SECTION.KEY=V1,V2"):
        parse_values(["drones=5"])
    with pytest.raises(ConfigError, match="given twice"):
        parse_values(["fleet.drones=5", "fleet.drones=6"])


def test_every_variant_is_checked_before_anything_runs(tmp_path):
    scn = write_small_scenario(tmp_path)
    sfs = check_variants(scn, grid({"fleet.drones": [1, 2]}))
    assert [s.scenario.name for s in sfs] == ["small-drones-1", "small-drones-2"]
    with pytest.raises(ConfigError, match="unknown key") as exc:
        check_variants(scn, grid({"fleet.dronez": [1, 2]}))
    assert exc.value.field == "--set fleet.dronez"  # the key came from an override
    with pytest.raises(ConfigError, match="window_steps"):
        check_variants(scn, grid({"fleet.window_steps": [4, 99]}))  # the second variant is invalid


def test_a_typo_in_set_is_one_line_without_prefect_or_dask(tmp_path):
    scn = write_small_scenario(tmp_path)
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}  # no PREFECT_API_URL: the check comes first
    r = subprocess.run([str(VENV_BIN / "python"), "-m", "flows.sweep", str(scn), "--set", "fleet.dronez=1,2"],
                       capture_output=True, text=True, timeout=120, cwd=PROJECT_ROOT, env=env)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"flows.sweep: config error: {scn.resolve()}: --set fleet.dronez: unknown key; did you mean 'drones'?"]
    assert r.stdout == ""


ROWS = [
    {"variant": f"drones-{d}", "fleet.drones": d, "strategy": s, "min_avg_per_vehicle_mbps": obj * d,
     "jain_index": 0.2 + 0.01 * d, "mubar_p10_mbps": 0.5 * d, "mubar_p50_mbps": d, "stages_cached": 7,
     "path": f"/x/small-drones-{d}"}
    for d in (10, 5, 2) for s, obj in (("relaxed", 0.1), ("baseline", 0.05))
]


def test_the_table_is_sorted_by_the_numeric_swept_value():
    t = sweep_table(ROWS, ["fleet.drones"])
    assert pd.api.types.is_integer_dtype(t["fleet.drones"])
    assert t["fleet.drones"].tolist() == [2, 2, 5, 5, 10, 10]  # 5 before 10, not "10" before "5"
    assert list(t.columns[:3]) == ["variant", "fleet.drones", "strategy"]
    assert list(t.columns[-2:]) == ["stages_cached", "path"]
    text = sweep_table([{**r, "fleet.drones": str(r["fleet.drones"])} for r in ROWS], ["fleet.drones"])
    assert pd.api.types.is_integer_dtype(text["fleet.drones"])  # "10" read back as a number
    engines = sweep_table([{**r, "traffic.engine": e} for r, e in zip(ROWS, "ab" * 3)], ["traffic.engine"])
    assert not pd.api.types.is_numeric_dtype(engines["traffic.engine"])


def test_the_figure_draws_what_exists_by_name(tmp_path):
    t = sweep_table(ROWS, ["fleet.drones"])
    assert figure_metrics(t) == ["min_avg_per_vehicle_mbps", "jain_index", "mubar_p10_mbps", "mubar_p50_mbps"]
    assert figure_metrics(t.drop(columns=["mubar_p10_mbps", "mubar_p50_mbps"])) == [
        "min_avg_per_vehicle_mbps", "jain_index"]
    png = sweep_figure(t, ["fleet.drones"], tmp_path / "sweep.png")
    assert png is not None and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image as mpimg

    h, w = mpimg.imread(png).shape[:2]
    assert w > 3 * h  # four panels side by side
    engines = sweep_table([{**r, "traffic.engine": e} for r, e in zip(ROWS, "ab" * 3)], ["traffic.engine"])
    assert sweep_figure(engines, ["traffic.engine"], tmp_path / "none.png") is None  # nothing numeric swept
