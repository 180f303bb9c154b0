"""The stage registry is the one stage list; a stage's code digest follows what it really imports.

The digest is checked on a copy of the project's packages in tmp (the real files are never
edited): an edit of ``run_engine`` or ``traffic_input`` changes the traffic digest only, an
edit of a pipeline module changes the digests of the stages that import it.
"""

from __future__ import annotations

import inspect
import shutil
from pathlib import Path

import pytest

from flows import build, digest, prefect_flows, progress, registry

ROOT = Path(__file__).resolve().parents[1]
COMPUTED = ["hazard", "people", "roads", "traffic", "areas", "zones", "radio", "plan"]


def test_one_stage_list_everywhere():
    assert registry.STAGE_NAMES == (*COMPUTED, "publish")
    assert build.STAGES == registry.STAGE_NAMES
    assert progress.DEFAULT_STAGES == registry.STAGE_NAMES
    assert prefect_flows.STAGE_NAMES == registry.STAGE_NAMES
    assert list(prefect_flows.COMPUTED) == COMPUTED
    assert list(prefect_flows.STAGE_FLOWS) == COMPUTED
    assert [s.name for s in registry.STAGES if not s.cached] == ["publish"]


def test_upstream_matches_each_stage_function_signature():
    """fn(sf, *upstream): each upstream's result type is the type of the parameter it fills."""
    returns = {s.name: inspect.signature(s.fn).return_annotation for s in registry.STAGES if s.fn}
    for s in registry.STAGES:
        if s.fn is None:
            continue
        params = [p for p in inspect.signature(s.fn).parameters.values() if p.name != "progress"]
        assert params[0].annotation == "ScenarioFile", s.name
        assert [p.annotation for p in params[1:]] == [returns[u] for u in s.upstream], s.name


def test_registry_refuses_an_upstream_that_comes_later(monkeypatch):
    bad = (registry.Stage("a", None, upstream=("b",)), registry.Stage("b", None))
    monkeypatch.setattr(registry, "STAGES", bad)
    with pytest.raises(RuntimeError, match="stage a: upstream \\['b'\\] is not an earlier stage"):
        registry._check()


def test_stage_names_unknown_stage():
    with pytest.raises(KeyError, match="no stage 'nope'"):
        registry.stage("nope")


def test_digest_walks_the_stage_functions_helpers_and_imports():
    sources, _ = digest.function_closure(registry.stage("traffic").fn)
    names = sorted(src.split("(")[0].split(":")[0].split()[-1] for src in sources)
    # the helpers stage_traffic calls and the result types it names, from flows.stages
    assert {"stage_traffic", "traffic_input", "run_engine", "_link_origins", "_imported_traffic",
            "TrafficOut", "TrafficInput"} <= set(names)
    assert "stage_hazard" not in names and "_region" not in names
    mods = digest.modules_of(registry.stage("traffic").fn)
    assert {"pipeline.traffic.queue_model", "pipeline.traffic.demand", "pipeline.traffic.uxsim_engine",
            "pipeline.traffic.engine", "pipeline.ingest.roads", "pipeline.config"} <= set(mods)
    assert not any(m.startswith("pipeline.planning") for m in mods)
    assert "pipeline.coverage.radio" in digest.modules_of(registry.stage("radio").fn)
    # pipeline.config validates [radio] against the presets, so every stage that reads the
    # settings follows the radio package; the planner is still nobody's upstream
    assert not any(m.startswith("pipeline.planning") for m in digest.modules_of(registry.stage("areas").fn))


@pytest.fixture()
def project_copy(tmp_path, monkeypatch):
    """A copy of pipeline/, flows/, schemas/ that the digest reads instead of the real files."""
    for pkg in digest.PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(digest, "ROOT", tmp_path)
    digest._known_modules.cache_clear()
    yield tmp_path
    digest._known_modules.cache_clear()


def _digests() -> dict[str, str]:
    return {n: digest.code_digest(registry.stage(n).fn) for n in COMPUTED}


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert text.count(old) == 1, (path, old)
    path.write_text(text.replace(old, new))


def _changed(a, b):
    return sorted(k for k in a if a[k] != b[k])


def test_editing_run_engine_or_traffic_input_changes_the_traffic_digest(project_copy):
    base = _digests()
    assert _digests() == base
    stages_py = project_copy / "flows" / "stages.py"
    _edit(stages_py, "dt_s=t.dt_s,", "dt_s=2 * t.dt_s,")  # in run_engine
    after_engine = _digests()
    assert _changed(base, after_engine) == ["traffic"]
    _edit(stages_py, "seed=t.seed,\n    )\n    figures = {", "seed=t.seed + 1,\n    )\n    figures = {")
    assert _changed(after_engine, _digests()) == ["traffic"]  # in traffic_input


def test_editing_a_pipeline_module_changes_the_stages_that_import_it(project_copy):
    base = _digests()
    with open(project_copy / "pipeline" / "coverage" / "radio" / "table.py", "a") as f:
        f.write("\n# an edit\n")
    # the radio stage, and (pipeline.config checks [radio] against the presets, which runs
    # the radio package's __init__) every stage that reads the settings: conservative
    assert "radio" in _changed(base, (after := _digests()))
    with open(project_copy / "pipeline" / "traffic" / "queue_model.py", "a") as f:
        f.write("\n# an edit\n")
    assert _changed(after, (after2 := _digests())) == ["traffic"]
    with open(project_copy / "pipeline" / "errors.py", "a") as f:  # everyone imports errors
        f.write("\n# an edit\n")
    assert _changed(after2, _digests()) == sorted(COMPUTED)
