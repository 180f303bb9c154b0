"""The allocation stage at full size: each objective on fixed flights of a built instance.

Reads the four instance tables (``zones``, ``zone_links``, ``throughput``, ``vehicles``)
of a build folder directly (any contract version: the instance columns are unchanged),
fixes the flights of a strategy (``stay`` or ``baseline``, no solver) and runs
:func:`pipeline.planning.objectives.allocate` for each objective, printing the LP size,
the seconds, eq. (10), the leximin levels reached (and levels per minute), the
vehicle-weighted p10 / p50 of μ̄ and S_m of the worst 1/10/25/50 % of servable pairs.

    .venv/bin/python benchmarks/bench_objectives.py /tmp/radio-out/default --flights stay \\
        --objectives leximin,paper,alpha-fair --time-limit 300

Figures only.  Solver threads: HiGHS runs with its defaults (one thread for IPX here).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def load_instance(folder: Path, drones: int, battery_steps: int, window_steps: int):
    from pipeline.planning.instance import Instance

    t = {n: pd.read_parquet(folder / f"{n}.parquet") for n in ("zones", "zone_links", "throughput", "vehicles")}
    areas = pd.read_parquet(folder / "areas.parquet", columns=["area_id"])
    return Instance.from_tables(t["zones"], t["zone_links"], t["throughput"], t["vehicles"], drones=drones,
                                battery_steps=battery_steps, window_steps=window_steps, n_areas=len(areas),
                                steps=int(t["vehicles"]["step"].max()) + 1)


def main(argv: list[str] | None = None) -> int:
    from pipeline.planning.metrics import MUBAR_PERCENTILES, weighted_percentile
    from pipeline.planning.objectives import Objective, allocate

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("build", type=Path)
    ap.add_argument("--flights", choices=["stay", "baseline", "optimized"], default="stay",
                    help="optimized: the published plan of the build's plans.parquet")
    ap.add_argument("--leximin-method", choices=["auto", "warm", "interior"], default="auto")
    ap.add_argument("--objectives", default="leximin,paper,alpha-fair")
    ap.add_argument("--alpha", type=float, default=1.0)
    ap.add_argument("--time-limit", type=float, default=300.0)
    ap.add_argument("--drones", type=int, default=20)
    ap.add_argument("--battery-steps", type=int, default=20)
    ap.add_argument("--window-steps", type=int, default=30)
    args = ap.parse_args(argv)
    inst = load_instance(args.build, args.drones, args.battery_steps, args.window_steps)
    if args.flights == "stay":
        from pipeline.planning.stay import stay_plan

        plan = stay_plan(inst)
    elif args.flights == "baseline":
        from pipeline.planning.baseline import baseline_flights

        plan = baseline_flights(inst).plan
    else:
        from pipeline.planning.instance import Plan

        plans = pd.read_parquet(args.build / "plans.parquet")
        plan = Plan.from_frame(plans[plans["strategy"] == args.flights])
    srv = inst.servable()
    print(json.dumps({"build": str(args.build), "flights": args.flights, "areas": inst.n_areas,
                      "steps": inst.steps, "servable_pairs": int(srv.sum())}))
    for name in args.objectives.split(","):
        t0 = time.perf_counter()
        res = allocate(inst, plan, Objective(name, args.alpha), time_limit_s=args.time_limit,
                       leximin_method=args.leximin_method)
        secs = time.perf_counter() - t0
        mub = inst.mubar_mbps(res.allocation.throughput_mbps(inst))
        vec = np.sort(mub[srv])
        n = len(vec)
        row = {
            "objective": name, "leximin_method": args.leximin_method, "seconds": round(secs, 1),
            "status": res.status, "lp": res.size,
            "eq10_mbps": res.objective, "levels": len(res.levels),
            "levels_per_min": round(60 * len(res.levels) / secs, 1) if res.levels else 0,
            "pairs_fixed": int(sum(lv.get("pairs") or 0 for lv in res.levels)),
            **{k: weighted_percentile(mub[srv], inst.N[srv], q) for k, q in MUBAR_PERCENTILES.items()},
            **{f"S_worst_{round(q * 100)}pct": float(vec[: max(1, math.ceil(q * n))].sum())
               for q in (0.01, 0.10, 0.25, 0.50)},
            "total_throughput_mbps": res.total_throughput_mbps,
        }
        print(json.dumps(row, default=float), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
