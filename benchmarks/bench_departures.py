"""What each departure choice does to N(a,k): stages 1-5 of a scenario per departure setting.

For each variant (``departure:mean_min``, e.g. ``alarm``, ``rayleigh:60``, ``logistic:60``,
optionally ``@<flood elevation m>``) runs the build's stages hazard, people, roads, traffic
and areas (``flows.stages``, the scenario's engine and settings otherwise) and prints, over
the N(a,k) the areas stage publishes (Σ_a per step):

- vehicles simulated, and those still on the network or waiting at the end;
- steps with vehicles (Σ_a N(a,k) > 0) and the last such step k_last;
- peak vehicles (max over k of Σ_a N(a,k)) and vehicle-steps (Σ_a Σ_k N(a,k));
- the clearance horizon K = min(steps, k_last + 1 + H) (``time.horizon = "clearance"``).

    .venv/bin/python benchmarks/bench_departures.py --scenario scenarios/san-francisco.toml \\
        --variants alarm,rayleigh:60,logistic:60,rayleigh:60@5
    .venv/bin/python benchmarks/bench_departures.py --scenario scenarios/default.toml

Figures only (no assertions); one JSON line per variant with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def parse_variant(text: str) -> dict:
    """``rayleigh:60@5`` → departure, mean response (min), flood elevation (m, or None)."""
    body, _, elev = text.partition("@")
    dep, _, mean = body.partition(":")
    return {"departure": dep, "mean_response_min": float(mean) if mean else None,
            "flood_elevation_m": float(elev) if elev else None, "label": text}


def run_variant(scenario: str, v: dict, cache: dict) -> dict:
    from flows import stages
    from pipeline.config import load_scenario

    traffic = {"departure": v["departure"]}
    if v["mean_response_min"] is not None:
        traffic["mean_response_min"] = v["mean_response_min"]
    over: dict = {"traffic": traffic, "time": {"horizon": "fixed"}}
    if v["flood_elevation_m"] is not None:
        over["hazard"] = {"flood_elevation_m": v["flood_elevation_m"]}
    sf = load_scenario(scenario, overrides=over)
    stages.ensure_synthetic_city(sf)
    key = v["flood_elevation_m"]
    if key not in cache:
        hz = stages.stage_hazard(sf)
        cache[key] = (hz, stages.stage_people(sf, hz), stages.stage_roads(sf, hz))
    hz, pe, rd = cache[key]
    t0 = time.perf_counter()
    tr = stages.stage_traffic(sf, pe, hz, rd)
    traffic_s = time.perf_counter() - t0
    ar = stages.stage_areas(sf, hz, rd, tr)
    per_step = ar.vehicles.groupby("step")["vehicles"].sum()
    busy = per_step.index[per_step.to_numpy() > 0]
    k_last = int(busy.max()) if len(busy) else -1
    s = sf.scenario
    return {
        "variant": v["label"],
        "evacuees": float(pe.tracts["evacuees"].sum()),
        "vehicles": int(tr.figures.get("vehicles", 0)),
        "left_at_end": int(tr.figures.get("on_network_at_end", 0)) + int(tr.figures.get("waiting_at_end", 0)),
        "steps": s.time.steps,
        "steps_with_vehicles": int(len(busy)),
        "last_step_with_vehicles": k_last,
        "peak_vehicles": float(per_step.max()),
        "peak_step": int(per_step.idxmax()),
        "vehicle_steps": float(per_step.sum()),
        "clearance_steps": min(s.time.steps, k_last + 1 + s.fleet.window_steps),
        "traffic_wall_s": round(traffic_s, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="scenarios/default.toml")
    ap.add_argument("--variants", default="alarm,rayleigh:60,logistic:60")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    cache: dict = {}
    cols = ["variant", "evacuees", "vehicles", "left_at_end", "steps_with_vehicles", "last_step_with_vehicles",
            "peak_vehicles", "peak_step", "vehicle_steps", "clearance_steps", "traffic_wall_s"]
    if not args.json:
        print(" | ".join(cols))
    for text in args.variants.split(","):
        row = run_variant(args.scenario, parse_variant(text), cache)
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            print(" | ".join(f"{row[c]:,.0f}" if isinstance(row[c], float) and c != "traffic_wall_s" else str(row[c])
                             for c in cols), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
