"""Variants never overwrite: a build with overrides publishes under a derived name or ``--name``."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import pytest
from conftest import PROJECT_ROOT, write_small_scenario

from flows.variants import resolve_variant, variant_label, variant_name
from pipeline.errors import ConfigError

VENV_BIN = Path(__import__("sys").executable).parent
SCN = PROJECT_ROOT / "scenarios" / "default.toml"


def test_labels_and_names():
    assert variant_label({"fleet": {"drones": 10}}) == "drones-10"
    assert variant_label({"fleet": {"drones": 3, "battery_steps": 6}}) == "battery_steps-6-drones-3"
    assert variant_label({"areas": {"seed": 1}, "zones": {"seed": 2}}) == "areas.seed-1-zones.seed-2"
    assert variant_label({"planning": {"strategies": ["exact", "relaxed"]}}) == "strategies-exact_relaxed"
    long1 = variant_label({"hazard": {"flood_elevation_m": 2.5}, "radio": {"tx_power_dbm": 27.0},
                           "traffic": {"mean_response_min": 12.5}})
    long2 = variant_label({"hazard": {"flood_elevation_m": 2.5}, "radio": {"tx_power_dbm": 27.0},
                           "traffic": {"mean_response_min": 12.25}})
    assert len(long1) <= 40 and long1 != long2  # cut, but never to the same name
    assert len(variant_name("x" * 60, {"fleet": {"drones": 10}})) == 64


def test_resolve_variant_derives_a_name_or_takes_the_one_given():
    v = resolve_variant(SCN, overrides={"fleet": {"drones": 10}})
    assert (v.how, v.sf.scenario.name, v.sf.scenario.fleet.drones) == ("derived", "default-drones-10", 10)
    assert "variant of 'default' (fleet.drones=10): publishing" in v.note()
    assert "default-drones-10" in v.note() and "is left as it is" in v.note()
    drones = resolve_variant(SCN).sf.scenario.fleet.drones
    same = resolve_variant(SCN, overrides={"fleet": {"drones": drones}})  # changes nothing: no variant
    assert (same.how, same.sf.scenario.name) == ("base", "default")
    pub = resolve_variant(SCN, overrides={"publish": {"keep_history": False}})  # how, not what
    assert (pub.how, pub.sf.scenario.name) == ("base", "default")
    named = resolve_variant(SCN, overrides={"fleet": {"drones": 10}}, name="ten")
    assert (named.how, named.sf.scenario.name) == ("named", "ten")
    with pytest.raises(ConfigError, match="use --name NAME"):
        resolve_variant(SCN, overrides={"name": "other"})
    with pytest.raises(ConfigError, match="name"):
        resolve_variant(SCN, overrides={"fleet": {"drones": 10}}, name="bad name!")


def _tree(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _build(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "uavcover"), "build", "--no-prefect", *args], capture_output=True,
                          text=True, timeout=600, cwd=PROJECT_ROOT)


def test_a_variant_build_leaves_the_base_build_byte_identical(tmp_path):
    scn = write_small_scenario(tmp_path / "scn")
    out = tmp_path / "scn" / "out"
    r = _build(str(scn))
    assert r.returncode == 0, r.stderr
    base = _tree(out / "small")
    history = _tree(out / ".history") if (out / ".history").exists() else {}
    r = _build(str(scn), "--set", "fleet.drones=2")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"published {out / 'small-drones-2'}"
    assert "variant of 'small' (fleet.drones=2): publishing" in r.stderr
    assert _tree(out / "small") == base  # not one byte changed ...
    assert (_tree(out / ".history") if (out / ".history").exists() else {}) == history  # ... nor moved away
    r = _build(str(scn), "--set", "fleet.drones=2", "--name", "two-uavs")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"published {out / 'two-uavs'}"
    assert _tree(out / "small") == base
