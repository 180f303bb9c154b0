"""Certified bounds per leximin level (issue 19, :mod:`pipeline.planning.level_bounds`)
on a published plan: per level t_ℓ, U_ℓ, gap_ℓ and seconds.

    python benchmarks/bench_level_bounds.py --instance /work/main/out/san-francisco --strategy optimized

The plan is read from the build's ``plans.parquet``; its flights get the leximin
allocation (no time limit), then every level is certified with ``--level-seconds``
each (HiGHS one thread); ``--master``: the multipliers of a fresh path master.  Prints figures only (no assertions)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))


def main() -> None:
    import pandas as pd
    from bench_planner import load_case

    from pipeline.planning.instance import Plan
    from pipeline.planning.level_bounds import certify_levels
    from pipeline.planning.network import build_network
    from pipeline.planning.objectives import Objective, allocate
    from pipeline.planning.relaxation import cut_horizon
    from pipeline.planning.start import start_sites

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--instance", required=True)
    p.add_argument("--strategy", default="optimized")
    p.add_argument("--level-seconds", type=float, default=30.0)
    p.add_argument("--level1-bound", type=float, default=float("inf"))
    p.add_argument("--master", action="store_true", help="a fresh path master (phase-1 columns) for the multipliers")
    args = p.parse_args()
    inst = load_case("city", instance_dir=args.instance, size="full")
    plans = pd.read_parquet(os.path.join(args.instance, "plans.parquet"))
    plan = Plan.from_frame(plans[plans["strategy"] == args.strategy])
    t0 = time.perf_counter()
    alloc = allocate(inst, plan, Objective("leximin"))
    t_alloc = time.perf_counter() - t0
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    t0 = time.perf_counter()
    master = None
    if args.master:
        from pipeline.planning.relaxation import build_master

        master, _ = build_master(cut, net, "path", share_pool="auto")
        master.h.setOptionValue("threads", 1)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    levels = certify_levels(cut, net, alloc, level1_bound=args.level1_bound,
                            time_limit_s=args.level_seconds * len(alloc.levels), master=master, plan=plan)
    print(json.dumps({"allocation_s": round(t_alloc, 1), "master_build_s": round(t_build, 1),
                      "levels_s": round(time.perf_counter() - t0, 1),
                      "load": os.getloadavg()[0]}))
    for lv in levels:
        print(json.dumps({k: lv.get(k) for k in ("level", "value", "bound", "gap", "bound_seconds",
                                                 "bound_multipliers", "pairs", "bound_reason")}))


if __name__ == "__main__":
    main()
