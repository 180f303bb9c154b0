"""Benchmark both traffic engines on a scenario's real demand (default: the synthetic city).

Runs stages 1-3 once, builds the evacuation demand as the build does, then runs each
engine in its own child process (so that peak RSS is the engine's own) and prints wall
time, peak RSS, vehicles arrived, vehicle-hours, and the N(a,k) difference between the
engines (areas by k-means as in the build).

    .venv/bin/python benchmarks/bench_traffic_city.py [--scenario scenarios/default.toml]
        [--uxsim-horizon-h 6] [--engines queue,uxsim]

UXsim keeps per-link arrays over its whole horizon (a 13,500-link city over 25 h needs
> 10 GB), so it runs on a shorter horizon (--uxsim-horizon-h); N(a,k) is compared on the
steps both engines cover.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB RAM, Python {platform.python_version()}"


def _inputs(scenario: str, horizon_h: float | None):
    from flows import stages
    from pipeline.config import load_scenario

    over = {}
    if horizon_h is not None:
        sf0 = load_scenario(scenario)
        steps = int(round(horizon_h * 60 / sf0.scenario.time.step_minutes))
        over = {"time": {"steps": steps}, "fleet": {"window_steps": min(steps, sf0.scenario.fleet.window_steps)}}
    sf = load_scenario(scenario, overrides=over)
    stages.ensure_synthetic_city(sf)
    hz = stages.stage_hazard(sf)
    pe = stages.stage_people(sf, hz)
    rd = stages.stage_roads(sf, hz)
    return sf, hz, pe, rd


def child(scenario: str, engine: str, horizon_h: float | None, out: str) -> None:
    from flows import stages
    from pipeline.coverage.areas import kmeans_areas

    sf, hz, pe, rd = _inputs(scenario, horizon_h)
    ti = stages.traffic_input(sf, pe, hz, rd)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    res = stages.run_engine(sf, ti, engine=engine)
    wall = time.perf_counter() - t0
    import shapely

    mid = shapely.line_interpolate_point(rd.links.geometry.values, 0.5, normalized=True)
    xy = np.column_stack([shapely.get_x(mid), shapely.get_y(mid)])
    area = kmeans_areas(xy, rd.links["length_m"].to_numpy(), sf.scenario.areas.n_areas, seed=sf.scenario.areas.seed)
    n_ak = np.zeros((sf.scenario.areas.n_areas, res.link_vehicles.shape[1]))
    np.add.at(n_ak, area, res.link_vehicles)
    np.save(out + ".npy", n_ak)
    summary = {
        "engine": engine,
        "links": int(ti.network.n_links),
        "vehicles": int(ti.demand.n_vehicles),
        "horizon_h": res.link_vehicles.shape[1] * res.step_s / 3600,
        "wall_s": round(wall, 2),
        "peak_rss_mb_before_engine": round(rss0, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "arrived": int(res.arrived[-1]),
        "on_network_at_end": int(res.on_network[-1]),
        "waiting_at_end": int(res.waiting[-1]),
        "vehicle_hours": round(res.vehicle_hours(), 1),
        "max_occupancy_ratio": float(np.nanmax(res.max_occupancy_ratio)),
        "max_outflow_ratio": float(np.nanmax(res.max_outflow_ratio)),
        **{k: v for k, v in res.report.items()
           if k in ("vehicles_requested", "vehicles_simulated", "rounding_difference", "platoons")},
    }
    Path(out + ".json").write_text(json.dumps(summary))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "default.toml"))
    ap.add_argument("--engines", default="queue,uxsim")
    ap.add_argument("--uxsim-horizon-h", type=float, default=6.0)
    ap.add_argument("--queue-horizon-h", type=float, default=None, help="default: the scenario's")
    ap.add_argument("--child", nargs=3, metavar=("ENGINE", "HORIZON", "OUT"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        engine, horizon, out = a.child
        child(a.scenario, engine, None if horizon == "none" else float(horizon), out)
        return 0
    print(f"machine: {machine()}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    results = {}
    tmp = Path("/tmp") / f"bench-traffic-{os.getpid()}"
    for engine in a.engines.split(","):
        horizon = a.uxsim_horizon_h if engine == "uxsim" else a.queue_horizon_h
        out = f"{tmp}-{engine}"
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, __file__, "--scenario", a.scenario, "--child", engine,
             "none" if horizon is None else str(horizon), out],
            check=True,
        )
        s = json.loads(Path(out + ".json").read_text())
        s["process_wall_s"] = round(time.perf_counter() - t0, 1)
        results[engine] = (s, np.load(out + ".npy"))
        print(json.dumps(s))
    if len(results) == 2:
        (sa, na), (sb, nb) = results.values()
        k = min(na.shape[1], nb.shape[1])
        d = np.abs(na[:, :k] - nb[:, :k])
        tot = max(na[:, :k].sum(), 1e-9)
        print(json.dumps({
            "compare_steps": k,
            "N_ak_mean_abs_diff": round(float(d.mean()), 3),
            "N_ak_max_abs_diff": round(float(d.max()), 2),
            "N_ak_sum_abs_diff_over_total": round(float(d.sum() / tot), 3),
            "vehicle_hours_queue_first_k": round(float(na[:, :k].sum() / 6), 1),
            "vehicle_hours_uxsim_first_k": round(float(nb[:, :k].sum() / 6), 1),
        }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
