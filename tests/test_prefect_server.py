"""A real local Prefect server, the served deployments and a work pool, as a user runs them.

Starts ``prefect server start`` on a free loopback port (temporary home and database).
Serve path: serves ``build-scenario/default`` and ``build-scenario/san-francisco`` with
``python -m flows.deploy serve`` pointed at a tiny synthetic scenario in tmp, triggers the
default one with the CLI (``--watch``), and checks the published dataset passes
``uavcover validate``.  Work-pool path: ``prefect deploy --all`` from the project's
``prefect.yaml``, ``prefect worker start``, a run with the tiny scenario as parameter,
then ``uavcover build`` of the same scenario: every stage from the worker's cache.
Everything is stopped by the fixture finalizers (process groups).
"""

from __future__ import annotations

import json
import re
import subprocess
import time
import urllib.request

import pytest
from conftest_prefect import PROJECT_ROOT, VENV_BIN, write_small_scenario

pytestmark = [pytest.mark.prefect_server, pytest.mark.xdist_group("prefect-server")]

STAGES = ["hazard", "people", "roads", "traffic", "areas", "zones", "radio", "plan"]


def _cli(server, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "prefect"), *args], cwd=PROJECT_ROOT, env=server.env(),
                          capture_output=True, text=True, timeout=timeout)


def _wait_deployments(server, names: list[str], proc, timeout_s: float = 120.0, log: str = "serve.log") -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if proc.poll() is not None:
            text = (server.tmp / log).read_text(errors="replace")[-3000:]
            raise AssertionError(f"{proc.args} exited with {proc.returncode}:\n{text}")
        if all(_cli(server, "deployment", "inspect", n).returncode == 0 for n in names):
            return
        time.sleep(1.0)
    raise AssertionError(f"deployments {names} not registered after {timeout_s} s")


def test_served_deployment_builds_a_valid_dataset(prefect_server, tmp_path):
    scenario = write_small_scenario(tmp_path / "scn")
    out = tmp_path / "published"
    serve = prefect_server.spawn(
        [str(VENV_BIN / "python"), "-m", "flows.deploy", "serve",
         "--default-scenario", str(scenario), "--output-root", str(out)],
        "serve.log",
        PREFECT_RUNNER_POLL_FREQUENCY="1",
    )
    _wait_deployments(prefect_server, ["build-scenario/default", "build-scenario/san-francisco"], serve)

    r = _cli(prefect_server, "deployment", "inspect", "build-scenario/default")
    assert r.returncode == 0, r.stderr
    # the deployment carries the scenario path (rich wraps long strings at the terminal
    # width, even inside a string: compare with all whitespace removed)
    unfolded = re.sub(r"\s+", "", r.stdout)
    assert str(scenario.resolve()) in unfolded, r.stdout

    run = _cli(prefect_server, "deployment", "run", "build-scenario/default", "--watch",
               "--watch-timeout", "400", timeout=420)
    log = (prefect_server.tmp / "serve.log").read_text(errors="replace")
    assert run.returncode == 0, f"{run.stdout}\n{run.stderr}\n--- serve log ---\n{log[-4000:]}"
    assert "Completed" in run.stdout + run.stderr

    dataset = out / "small"
    v = subprocess.run([str(VENV_BIN / "uavcover"), "validate", str(dataset)], capture_output=True, text=True,
                       timeout=120)
    assert v.returncode == 0, v.stderr
    assert v.stdout.startswith("valid:")
    manifest = json.loads((dataset / "manifest.json").read_text())
    assert manifest["parameters"]["drones"] == 3
    # the served run cached its stages as data under <output root>/.stage-cache
    cached = sorted(p.name.split("-")[0] for p in (out / ".stage-cache").iterdir() if not p.name.startswith("."))
    assert cached == sorted(STAGES)
    arts = _cli(prefect_server, "artifact", "inspect", "small-metrics")
    assert arts.returncode == 0, arts.stderr
    assert "jain_index" in arts.stdout and "relaxed" in arts.stdout  # the run's metrics artifact


def test_a_worker_run_and_a_cli_run_share_the_cache(prefect_server, tmp_path):
    scenario = write_small_scenario(tmp_path / "scn")
    out = tmp_path / "published"
    r = _cli(prefect_server, "work-pool", "create", "uavcover", "--type", "process")
    assert r.returncode == 0, r.stdout + r.stderr
    r = _cli(prefect_server, "--no-prompt", "deploy", "--all", timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    worker = prefect_server.spawn([str(VENV_BIN / "prefect"), "worker", "start", "--pool", "uavcover"],
                                  "worker.log", PREFECT_WORKER_QUERY_SECONDS="1", PREFECT_WORKER_PREFETCH_SECONDS="5")
    _wait_deployments(prefect_server, ["build-scenario/default-pool", "build-scenario/san-francisco-pool"], worker,
                      log="worker.log")
    run = _cli(prefect_server, "deployment", "run", "build-scenario/default-pool",
               "--param", f"scenario={scenario.resolve()}", "--param", f"output_root={out.resolve()}",
               "--watch", "--watch-timeout", "240", timeout=260)
    log = (prefect_server.tmp / "worker.log").read_text(errors="replace")
    assert run.returncode == 0, f"{run.stdout}\n{run.stderr}\n--- worker log ---\n{log[-4000:]}"
    m1 = json.loads((out / "small" / "manifest.json").read_text())
    assert m1["stages_from_cache"] == []  # the worker computed every stage
    cli = subprocess.run([str(VENV_BIN / "uavcover"), "build", str(scenario), "--out", str(out)],
                         cwd=PROJECT_ROOT, env=prefect_server.env(), capture_output=True, text=True, timeout=300)
    assert cli.returncode == 0, cli.stderr[-4000:]
    m2 = json.loads((out / "small" / "manifest.json").read_text())
    assert m2["stages_from_cache"] == STAGES  # the second is all cache hits
    assert {t: v["sha256"] for t, v in m2["tables"].items()} == {t: v["sha256"] for t, v in m1["tables"].items()}
    # both runs are named after the scenario (the REST API: the CLI's table cuts names)
    req = urllib.request.Request(f"{prefect_server.url}/flow_runs/filter", data=b"{}", method="POST",
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as resp:
        names = [r["name"] for r in json.loads(resp.read())]
    assert names.count("small") >= 2, names
