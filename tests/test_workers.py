"""The ``workers`` setting (LPs the optimized planner solves side by side): resolved from
the argument, the environment or the cores; checked where a user gives it (scenario,
``uavcover plan --workers``, the plan API); carried to the planner and reported; the
sweep's local Dask workers get their share of the cores."""

from __future__ import annotations

import json

import pytest
from instances import small

from flows.cli import main
from pipeline.config import valid_workers
from pipeline.errors import ConfigError, InstanceError
from pipeline.planning.objectives import Objective
from pipeline.planning.run import run_strategies
from pipeline.planning.workers import MAX_WORKERS, WORKERS_ENV, resolve_workers, usable_cores


def test_workers_resolve_to_the_usable_cores_capped_and_reject_nonsense(monkeypatch):
    monkeypatch.delenv(WORKERS_ENV, raising=False)
    assert resolve_workers("auto") == resolve_workers(None) == max(1, min(MAX_WORKERS, usable_cores()))
    assert resolve_workers(1) == 1 and resolve_workers(3) == 3
    for bad in (0, -1, "two"):
        with pytest.raises(ValueError, match="workers"):
            resolve_workers(bad)


def test_the_environment_sets_auto_and_an_explicit_number_wins(monkeypatch):
    monkeypatch.setenv(WORKERS_ENV, "1")
    assert resolve_workers("auto") == 1 and resolve_workers(None) == 1
    assert resolve_workers(2) == 2  # a number given is kept
    monkeypatch.setenv(WORKERS_ENV, " 3 ")
    assert resolve_workers("auto") == 3
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv(WORKERS_ENV, bad)
        with pytest.raises(ConfigError, match=f"{WORKERS_ENV}={bad!r}: expected an int >= 1"):
            resolve_workers("auto")


def test_valid_workers_is_auto_or_a_small_positive_int():
    assert all(valid_workers(v) for v in ("auto", 1, 2, 64))
    assert not any(valid_workers(v) for v in (0, 65, -1, True, 2.0, "2", "two", None))


@pytest.mark.parametrize("bad", ["0", "65", "true", "2.5", '"two"'])
def test_a_bad_planning_workers_is_one_config_line(bad, tmp_path, capsys):
    from conftest import write_small_scenario

    scn = write_small_scenario(tmp_path)
    assert main(["build", str(scn), "--no-prefect", "--set", f"planning.workers={bad}"]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"uavcover: config error: {scn}: --set planning.workers: "), lines
    assert 'expected "auto" or an integer from 1 to 64' in lines[0], lines
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("bad", ["0", "two", "1.5"])
def test_plan_workers_on_the_command_line_is_checked(bad, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["plan", "x", "--strategy", "optimized", "--drones", "2", "--battery-steps", "5", "--window-steps", "3",
            "--workers", bad, "--out", "y"]
    assert main(argv) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("uavcover: usage error: ") and "--workers" in lines[0], lines
    assert "is not 'auto' or an integer from 1 to 64" in lines[0], lines
    assert list(tmp_path.iterdir()) == []


def test_the_plan_api_refuses_bad_workers_before_reading_anything(tmp_path):
    from flows.plan import plan_instance_dir

    for bad in (0, "2", 1.5, True):
        with pytest.raises(InstanceError, match="workers must be"):
            plan_instance_dir(tmp_path / "missing", strategies=["optimized"], drones=1, battery_steps=4,
                              window_steps=2, workers=bad, out=tmp_path / "o")
    assert list(tmp_path.iterdir()) == []


def test_the_planner_solves_with_the_workers_given_and_reports_them(monkeypatch):
    inst = small(2)
    monkeypatch.delenv(WORKERS_ENV, raising=False)
    one = run_strategies(inst, ["optimized", "stay"], objective=Objective("paper"), time_limit_s=20, workers=1)
    assert one.figures["optimized"]["workers"] == 1
    assert "workers" not in one.figures["stay"]  # a planner that solves one LP at a time says nothing
    two = run_strategies(inst, ["optimized"], objective=Objective("paper"), time_limit_s=20, workers=2)
    assert two.figures["optimized"]["workers"] == 2
    monkeypatch.setenv(WORKERS_ENV, "1")
    auto = run_strategies(inst, ["optimized"], objective=Objective("paper"), time_limit_s=20)
    assert auto.figures["optimized"]["workers"] == 1
    # the same flights' value whatever the workers (small(2) is solved to optimality)
    assert one.figures["optimized"]["objective_mbps"] == pytest.approx(two.figures["optimized"]["objective_mbps"],
                                                                        rel=1e-6)


def test_the_scenario_setting_reaches_the_planner(monkeypatch, tmp_path):
    """``planning.workers`` of a scenario is what stage 7 passes (and what the manifest says)."""
    from conftest import write_small_scenario

    from flows import stages
    from flows.build import planning_notes
    from pipeline.config import load_scenario

    seen: dict = {}

    def fake(inst, strategies, **kw):
        seen.update(kw)
        raise RuntimeError("stop here")

    monkeypatch.setattr("pipeline.planning.run.run_strategies", fake)
    monkeypatch.setattr(stages, "plan_instance", lambda sf, ar, zo, ra: None)
    sf = load_scenario(write_small_scenario(tmp_path), overrides={"planning": {"workers": 1}})
    with pytest.raises(RuntimeError, match="stop here"):
        stages.stage_plan(sf, None, None, None)
    assert seen["workers"] == 1
    assert planning_notes(sf.scenario, {})["workers"] == 1
    assert load_scenario(write_small_scenario(tmp_path)).scenario.planning.workers == "auto"


def test_the_sweeps_local_dask_workers_get_their_share_of_the_cores():
    """Each local Dask process's ``auto`` is usable cores // processes (2 builds on 2 cores: 1 LP each)."""
    from distributed import Client, LocalCluster

    from flows.sweep_flow import dask_task_runner, local_plan_workers

    assert local_plan_workers(1) == usable_cores()
    assert local_plan_workers(2) == max(1, usable_cores() // 2)
    assert local_plan_workers(10 * usable_cores()) == 1
    kwargs = dask_task_runner(n_workers=2).cluster_kwargs
    assert kwargs["env"] == {WORKERS_ENV: str(local_plan_workers(2))}
    assert not dask_task_runner(address="tcp://127.0.0.1:1").cluster_kwargs  # a remote cluster: its own env
    # the variable reaches the worker processes, where the planner resolves "auto" from it
    with LocalCluster(**{**kwargs, "n_workers": 1}) as cluster, Client(cluster) as client:
        got = client.submit(resolve_workers, "auto", pure=False).result(timeout=60)
    assert got == local_plan_workers(2)


def test_a_published_plan_records_its_workers(small_build, tmp_path):
    from flows.plan import plan_instance_dir

    out = plan_instance_dir(small_build, strategies=["optimized"], drones=2, battery_steps=5, window_steps=3,
                            time_limit_s=30, workers=1, out=tmp_path / "p")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["planning"]["workers"] == 1
    assert manifest["figures"]["plan"]["optimized"]["workers"] == 1
