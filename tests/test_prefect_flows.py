"""The Prefect build: cache keys from inputs, cached re-runs, the live display.

The flow run goes in ONE subprocess with a temporary PREFECT_HOME and Prefect's ephemeral
API (never ~/.prefect): build, rebuild unchanged, change ``fleet.drones``, rebuild.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import textwrap

import pytest
from conftest_prefect import PROJECT_ROOT, VENV_BIN, prefect_env, write_small_scenario

from pipeline.config import load_scenario
from pipeline.ingest.synthetic import generate_city

CACHED = ["hazard", "people", "roads", "traffic", "areas", "zones", "radio", "plan"]


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pf-keys")
    scn = write_small_scenario(folder)
    generate_city(folder / "city", seed=0, scale=0.25)
    return scn


def _keys(scn, **overrides):
    from flows.prefect_flows import stage_keys

    return stage_keys(load_scenario(scn, overrides=overrides))


def _changed(a, b):
    return sorted(k for k in a if a[k] != b[k])


def test_keys_follow_the_settings_each_stage_uses(city):
    base = _keys(city)
    assert sorted(base) == sorted(CACHED) and len(set(base.values())) == len(base)
    assert _keys(city) == base  # deterministic
    assert _changed(base, _keys(city, fleet={"drones": 7})) == ["plan"]
    # the zones stage chooses recharge sites with the battery: zones and downstream, not areas
    assert _changed(base, _keys(city, fleet={"battery_steps": 8})) == ["plan", "radio", "zones"]
    assert _changed(base, _keys(city, radio={"tx_power_dbm": 27.0})) == ["plan", "radio"]
    assert _changed(base, _keys(city, traffic={"seed": 3})) == ["areas", "plan", "radio", "traffic", "zones"]
    assert _changed(base, _keys(city, hazard={"flood_elevation_m": 2.5})) == sorted(CACHED)
    # the scenario's name and where it publishes are not inputs
    assert _keys(city, name="other", output_root=str(city.parent / "elsewhere")) == base


def test_keys_follow_input_content_not_paths(city, tmp_path):
    base = _keys(city)
    moved = tmp_path / "moved"
    shutil.copytree(city.parent / "city", moved / "city")
    scn2 = write_small_scenario(moved)
    assert _keys(scn2) == base  # same content elsewhere: same keys
    pop = moved / "city" / "population.csv"
    lines = pop.read_text().splitlines()
    head, first = lines[0], lines[1].split(",")
    first[-1] = str(int(first[-1]) + 100)  # one more person in the first tract (GEOID,P001001)
    pop.write_text("\n".join([head, ",".join(first), *lines[2:]]) + "\n")
    assert _changed(base, _keys(scn2)) == ["areas", "people", "plan", "radio", "traffic", "zones"]


DRIVER = textwrap.dedent(
    """
    import hashlib, json, sys, time
    from pathlib import Path
    from flows.prefect_flows import build_scenario_flow
    scn, out = sys.argv[1], sys.argv[2]

    def tree(folder):  # every file of a published dataset, byte for byte
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(Path(folder).iterdir())}

    runs = []
    for label, ov in [("first", {}), ("unchanged", {}), ("drones", {"fleet": {"drones": 4}})]:
        before = tree(Path(out) / "small") if (Path(out) / "small").is_dir() else None
        t0 = time.perf_counter()
        res = build_scenario_flow(scn, output_root=out, overrides=ov, quiet=True)
        runs.append({"label": label, "wall_s": round(time.perf_counter() - t0, 2), "cached": res["cached"],
                     "keys": res["keys"], "path": res["path"], "variant": res["variant"],
                     "base_before": before, "base_after": tree(Path(out) / "small")})
    print("RESULT " + json.dumps(runs))
    """
)


def test_cached_reruns_in_one_flow_process(tmp_path):
    scn = write_small_scenario(tmp_path / "scn")
    out = tmp_path / "out"
    home = tmp_path / "prefect-home"
    home.mkdir()
    r = subprocess.run([str(VENV_BIN / "python"), "-c", DRIVER, str(scn), str(out)], cwd=PROJECT_ROOT,
                       env=prefect_env(home), capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stderr[-4000:]
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT "))
    first, unchanged, drones = json.loads(line[len("RESULT "):])
    print({x["label"]: x["wall_s"] for x in (first, unchanged, drones)})
    assert first["cached"] == []
    assert unchanged["cached"] == CACHED and unchanged["keys"] == first["keys"]
    assert drones["cached"] == [s for s in CACHED if s != "plan"]
    # results stored as data under <output_root>/.stage-cache, one record per key; no Prefect results
    stored = {p.name for p in (out / ".stage-cache").iterdir() if not p.name.startswith(".")}
    for run in (first, drones):
        assert {f"{s}-{k}" for s, k in run["keys"].items()} <= stored
    assert not (out / ".prefect-results").exists()
    assert (home / "prefect.db").is_file()
    # the variant published beside the base build, which is byte-identical
    assert drones["variant"] == "derived" and drones["path"] == str(out / "small-drones-4")
    assert drones["base_after"] == drones["base_before"] == unchanged["base_after"]
    m = json.loads((out / "small-drones-4" / "manifest.json").read_text())
    assert m["parameters"]["drones"] == 4 and m["scenario"] == "small-drones-4"
    assert m["stages_from_cache"] == [s for s in CACHED if s != "plan"]
    assert json.loads((out / "small" / "manifest.json").read_text())["parameters"]["drones"] == 3
    v = subprocess.run([str(VENV_BIN / "uavcover"), "validate", str(out / "small-drones-4")], capture_output=True,
                       text=True, timeout=120)
    assert v.returncode == 0, v.stderr
    # the stage logs carry the figures, in numbers
    assert "traffic computed" in r.stderr and "vehicles=" in r.stderr


def test_flow_run_names_say_the_variant():
    from flows.prefect_flows import build_run_name

    scn = str(PROJECT_ROOT / "scenarios" / "default.toml")
    assert build_run_name({"scenario": scn}) == "default"
    assert build_run_name({"scenario": scn, "overrides": {"fleet": {"drones": 20}}}) == "default · drones=20"
    assert build_run_name({"scenario": scn, "overrides": {"fleet": {"drones": 20}, "areas": {"seed": 1},
                                                          "zones": {"seed": 2}}}) == \
        "default · areas.seed=1, drones=20, zones.seed=2"
    assert build_run_name({"scenario": scn, "name": "mine", "overrides": {"fleet": {"drones": 2}}}) == "mine · drones=2"
    assert build_run_name({"scenario": "/nowhere/x.toml"}) == "x"


def test_live_display_renders_stages_bars_and_cache():
    from rich.console import Console

    from flows.progress import LiveDisplay, PlainDisplay, make_display

    c = Console(width=120, record=True, force_terminal=False)
    d = LiveDisplay(console=c)
    d.done("hazard", 1.25, {"flooded_area_km2": 0.44, "flood_polygons": 1}, cached=True)
    d.start("traffic")
    d.progress("traffic", 0.42)
    c.print(d)
    text = c.export_text()
    rows = {ln.split()[1]: ln for ln in text.splitlines() if len(ln.split()) > 1}
    assert "cached" in rows["hazard"] and "flooded_area_km2=0.44" in rows["hazard"] and "1.2 s" in rows["hazard"]
    assert "42.0%" in rows["traffic"]
    assert set(rows) == {"hazard", "people", "roads", "traffic", "areas", "zones", "radio", "plan", "publish"}
    d.start("plan")
    c.print(d)
    assert "solving" in c.export_text()
    # not a terminal (pytest captures stderr): plain log lines
    assert type(make_display(live=True)) is PlainDisplay
