"""A real local Prefect server, the served deployments, ``prefect deployment run`` as a user runs it.

Starts ``prefect server start`` on a free loopback port (temporary home and database),
serves ``build-scenario/default`` and ``build-scenario/san-francisco`` with
``python -m flows.deploy serve`` pointed at a tiny synthetic scenario in tmp, triggers the
default one with the CLI (``--watch``), and checks the published dataset passes
``uavcover validate``.  Everything is stopped by the fixture finalizers (process groups).
"""

from __future__ import annotations

import json
import re
import subprocess
import time

import pytest
from conftest_prefect import PROJECT_ROOT, VENV_BIN, write_small_scenario

pytestmark = [pytest.mark.prefect_server, pytest.mark.xdist_group("prefect-server")]


def _cli(server, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "prefect"), *args], cwd=PROJECT_ROOT, env=server.env(),
                          capture_output=True, text=True, timeout=timeout)


def _wait_deployments(server, names: list[str], proc, timeout_s: float = 120.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if proc.poll() is not None:
            log = (server.tmp / "serve.log").read_text(errors="replace")[-3000:]
            raise AssertionError(f"flows.deploy serve exited with {proc.returncode}:\n{log}")
        r = _cli(server, "deployment", "ls")
        if all(n in r.stdout for n in names):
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
               "--watch-timeout", "150", timeout=170)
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
    # the served run cached its stages under <output root>/.prefect-results
    cached = sorted(p.name.split("-")[1] for p in (out / ".prefect-results").glob("uavcover-*"))
    assert cached == sorted(["hazard", "people", "roads", "traffic", "areas", "zones", "radio", "plan"])
    arts = _cli(prefect_server, "artifact", "inspect", "small-metrics")
    assert arts.returncode == 0, arts.stderr
    assert "jain_index" in arts.stdout and "relaxed" in arts.stdout  # the run's metrics artifact
