"""What Prefect costs per ``uavcover build`` call: no Prefect, the ephemeral API, a running server.

Builds the tiny synthetic scenario (``tests/conftest.py``'s ``small.toml``: scale 0.25,
24 steps, 40 areas, 12 zones, 3 UAVs) once cold to fill the stage cache, then times
``uavcover build`` with every stage from the cache (so the time is the overhead: start-up,
Prefect, keys, cache reads, publish) in three modes, ``--repeat`` times each, each a fresh
process:

* ``--no-prefect``: the stages through the stage cache, no Prefect at all;
* ephemeral: no ``PREFECT_API_URL``, Prefect starts a temporary API server per call;
* server: ``PREFECT_API_URL`` pointing at a ``prefect server start`` the script starts once.

Also times ``python -m flows.sweep`` with a misspelt ``--set`` key (refused before Prefect
or Dask start).  Temporary PREFECT_HOME and database; everything on loopback.

    .venv/bin/python benchmarks/bench_prefect_overhead.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
sys.path.insert(0, str(ROOT / "tests"))

from conftest import write_small_scenario  # noqa: E402  (the one tiny scenario)


def _env(home: Path, api: str | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PREFECT_HOME=str(home), PREFECT_API_DATABASE_CONNECTION_URL=f"sqlite+aiosqlite:///{home}/prefect.db",
               PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1", PREFECT_UI_ENABLED="false",
               PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="600", NO_PROXY="127.0.0.1,localhost")
    if api:
        env["PREFECT_API_URL"] = api
    return env


def _timed(args: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True, timeout=900)
    secs = time.perf_counter() - t0
    if r.returncode not in (0, 2):
        raise SystemExit(f"{args} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return secs


def _server(home: Path) -> tuple[subprocess.Popen, str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = open(home / "server.log", "wb")
    proc = subprocess.Popen([str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
                            env=_env(home), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}/api"
    for _ in range(600):
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2):
                return proc, url
        except OSError:
            time.sleep(0.5)
    raise SystemExit("server not healthy")


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp_:
        tmp = Path(tmp_)
        scn = write_small_scenario(tmp / "scn")
        home = tmp / "home"
        home.mkdir()
        build = [str(BIN / "uavcover"), "build", str(scn)]
        cold = _timed([*build, "--no-prefect"], _env(home))
        rows: dict[str, list[float]] = {"--no-prefect": [], "ephemeral API": [], "running server": []}
        for _ in range(args.repeat):
            rows["--no-prefect"].append(_timed([*build, "--no-prefect"], _env(home)))
            rows["ephemeral API"].append(_timed(build, _env(home)))
        t0 = time.perf_counter()
        proc, url = _server(home)
        server_start = time.perf_counter() - t0
        try:
            for _ in range(args.repeat):
                rows["running server"].append(_timed(build, _env(home, url)))
        finally:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(30)
        typo = _timed([str(BIN / "python"), "-m", "flows.sweep", str(scn), "--set", "fleet.dronez=1,2"], _env(home))
    print(f"load average at the end: {os.getloadavg()[0]:.1f} (2 cores)")
    print(f"cold build (--no-prefect, empty cache): {cold:.1f} s; server start: {server_start:.1f} s")
    print("| uavcover build, every stage from the cache | median s | runs |")
    print("|---|---:|---|")
    for k, v in rows.items():
        print(f"| {k} | {statistics.median(v):.1f} | {', '.join(f'{x:.1f}' for x in v)} |")
    print(f"flows.sweep with a misspelt --set key: {typo:.1f} s (rc 2, one line)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
