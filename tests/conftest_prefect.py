"""Prefect fixtures shared by the Prefect test modules (``prefect_server`` is registered in
``tests/conftest.py``, so one server per test session and xdist worker).

- :func:`small_scenario`: a tiny synthetic-city scenario file in a tmp dir (the city is
  generated there at the first build).
- :func:`prefect_server`: a real ``prefect server start`` on a free loopback port with a
  temporary PREFECT_HOME and SQLite database, in its own process group; stopped (SIGTERM,
  then SIGKILL) by the finalizer even when a test fails.
- :func:`prefect_env`: the environment for processes that talk to a server or run flows
  offline: telemetry off, loopback only, temporary PREFECT_HOME.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent

from conftest import write_small_scenario  # noqa: E402,F401  (the one tiny scenario)


def prefect_env(home: Path, api_url: str | None = None, **extra: str) -> dict[str, str]:
    """A clean environment for a Prefect process: temporary home, no telemetry, loopback."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(
        PREFECT_HOME=str(home),
        PREFECT_API_DATABASE_CONNECTION_URL=f"sqlite+aiosqlite:///{home}/prefect.db",
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        DO_NOT_TRACK="1",
        PREFECT_UI_ENABLED="false",
        PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="90",
        PREFECT_LOGGING_LEVEL="INFO",
        NO_PROXY="127.0.0.1,localhost",
        no_proxy="127.0.0.1,localhost",
    )
    if api_url:
        env["PREFECT_API_URL"] = api_url
    env.update(extra)
    return env


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop_group(proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """SIGTERM the process group of ``proc`` (started with start_new_session), then SIGKILL."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(10)


@dataclass
class PrefectServer:
    url: str  # http://127.0.0.1:PORT/api
    home: Path
    log: Path
    tmp: Path
    children: list[subprocess.Popen] = field(default_factory=list)

    def env(self, **extra: str) -> dict[str, str]:
        return prefect_env(self.home, self.url, **extra)

    def spawn(self, args: list[str], log_name: str, **extra_env: str) -> subprocess.Popen:
        """Start a long-running client (runner, worker) in its own process group; stopped at teardown."""
        logf = open(self.tmp / log_name, "wb")
        p = subprocess.Popen(args, cwd=PROJECT_ROOT, env=self.env(**extra_env), stdout=logf,
                             stderr=subprocess.STDOUT, start_new_session=True)
        self.children.append(p)
        return p


def wait_healthy(url: str, proc: subprocess.Popen, timeout_s: float = 300.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if proc.poll() is not None:
            raise RuntimeError(f"prefect server exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise TimeoutError(f"prefect server at {url} not healthy after {timeout_s} s")


@pytest.fixture(scope="session")
def prefect_server(tmp_path_factory: pytest.TempPathFactory):
    """A real local Prefect server (loopback, free port, temporary home and database)."""
    tmp = tmp_path_factory.mktemp("prefect-server")
    home = tmp / "home"
    home.mkdir()
    port = free_port()
    log = tmp / "server.log"
    env = prefect_env(home)
    logf = open(log, "wb")
    proc = subprocess.Popen(
        [str(VENV_BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
        cwd=tmp, env=env, stdout=logf, stderr=subprocess.STDOUT, start_new_session=True,
    )
    server = PrefectServer(url=f"http://127.0.0.1:{port}/api", home=home, log=log, tmp=tmp)
    try:
        wait_healthy(server.url, proc)
        yield server
    finally:
        for child in reversed(server.children):  # runners and workers before the server
            stop_group(child)
        stop_group(proc)
        logf.close()
