"""The integrality gap of seeded wave instances, and ``optimized`` against the exact MILP
(issue 19; docs/benchmarks.md "The integrality gap, measured").

    python benchmarks/bench_integrality.py --size 20,9,12,3,4,4 --seeds 0-5 --exact-s 120 --optimized-s 10

``--size`` is areas, zones, steps, UAVs, B, H of
:func:`~pipeline.planning.random_instance.evacuation_waves` (2 sites, 3 waves, 800 m
zone spacing).  Per seed, one line of JSON: the flow LP's value (eqs. 1-10 with
integrality dropped: every bound of the column generation is at least it), the exact
MILP (:func:`~pipeline.planning.exact.plan_exact`, its incumbent, dual bound, status,
seconds), ``optimized`` (objective, bound, gap, seconds, and its whole-MILP row when it ran
one), the stay plan, and the LP's excess over the best known integer plan.  HiGHS on one
thread, everything in this process, one after the other.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="20,9,12,3,4,4", help="areas,zones,steps,UAVs,B,H")
    ap.add_argument("--seeds", default="0-5", help="'0-5' or '0,3,4'")
    ap.add_argument("--exact-s", type=float, default=120.0, help="the exact MILP's time limit")
    ap.add_argument("--optimized-s", type=float, default=10.0, help="optimized's time limit")
    args = ap.parse_args()

    from bench_planner import one_thread_highs

    from pipeline.planning import highs
    from pipeline.planning.exact import final_allocation, plan_exact
    from pipeline.planning.flow_model import build_model
    from pipeline.planning.optimized import plan_optimized
    from pipeline.planning.random_instance import evacuation_waves
    from pipeline.planning.stay import stay_plan

    one_thread_highs()
    A, Z, K, D, B, H = (int(x) for x in args.size.split(","))
    for seed in _seeds(args.seeds):
        inst = evacuation_waves(seed=seed, n_areas=A, n_zones=Z, n_sites=2, steps=K, drones=D, battery_steps=B,
                                window_steps=H, n_waves=3, spacing_m=800.0)
        t = time.perf_counter()
        m = build_model(inst, integral=False)
        lp = highs.solve(m.c, m.A, m.row_lo, m.row_hi, m.col_lo, m.col_hi, threads=1)
        lp_s = time.perf_counter() - t
        t = time.perf_counter()
        ex = plan_exact(inst, time_limit_s=args.exact_s)
        ex_s = time.perf_counter() - t
        t = time.perf_counter()
        op = plan_optimized(inst, time_limit_s=args.optimized_s, threads=1)
        op_s = time.perf_counter() - t
        fm = [h for h in op.report.get("history", []) if h.get("stage") == "full-milp"]
        best = max(ex.objective, op.objective)
        print(json.dumps({
            "size": args.size, "seed": seed, "servable_pairs": int(inst.servable().sum()), "columns": m.A.shape[1],
            "lp": lp.objective, "lp_seconds": round(lp_s, 2),
            "exact": ex.objective, "exact_bound": ex.upper_bound, "exact_status": ex.status,
            "exact_seconds": round(ex_s, 1),
            "optimized": op.objective, "optimized_bound": op.upper_bound, "optimized_gap": op.gap,
            "optimized_seconds": round(op_s, 1),
            "full_milp": ({k: fm[0][k] for k in ("status", "objective", "dual_bound", "seconds", "kept")}
                          if fm else None),
            "stay": final_allocation(inst, stay_plan(inst)).objective,
            "lp_over_best_integer": lp.objective / best - 1.0 if best > 0 else None,
        }), flush=True)


if __name__ == "__main__":
    main()
