"""``optimized`` (issue 19) at the paper's size: per instance, solve seconds, peak RSS,
objective (eq. 10), certified bound, gap, and what ``stay`` scores on the same instance.

    python benchmarks/bench_optimized.py --cases city --instance /tmp/solver-out/default-strategies-baseline
    python benchmarks/bench_optimized.py --cases waves:0,waves60:1,late-decay:0 --time-limit 600
    python benchmarks/bench_optimized.py --cases waves:0 --drones 5 --steps 60

Instances: ``city`` / ``sf`` / ``<radio>:<seed>`` / ``late-decay:<seed>`` as in
``bench_planner.py``; ``waves:<seed>`` is ``random_instance.evacuation_waves`` (sparse
radio, waves of traffic arriving at different steps), ``waves60:<seed>`` the same with
no vehicle before step 60.  ``--steps`` / ``--drones`` scale the instance.  ``stay``:
every UAV hovers at its start site (cover) while its battery lasts, then recharges
there, with the same allocation stage (the trivial plan every result is compared with).
Each case runs in its own child process (its own peak RSS), HiGHS on 1 thread.  Prints
figures only (no assertions).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))


def stay_plan(instance):
    """Every UAV at its start site: cover while the battery lasts, then recharge (eq. 5)."""
    import numpy as np

    from pipeline.planning.instance import COVER, RECHARGE, Plan
    from pipeline.planning.start import start_sites

    D, K, B = instance.drones, instance.steps, instance.battery_steps
    site = start_sites(instance).astype(np.int64)
    action = np.empty((D, K), dtype=np.int8)
    battery = np.empty((D, K), dtype=np.int64)
    b = np.full(D, B)
    for k in range(K):
        rech = b == 0
        action[:, k] = np.where(rech, RECHARGE, COVER)
        b = np.where(rech, B, b - 1)
        battery[:, k] = b
    zone = np.repeat(site[:, None], K, axis=1)
    return Plan(action=action, zone=zone, to_zone=zone.copy(), battery_after=battery)


def load(case: str, args):
    from bench_planner import load_case

    from pipeline.planning.instance import Instance
    from pipeline.planning.random_instance import evacuation_waves

    if case.startswith("waves"):
        kind, seed = case.split(":")
        inst = evacuation_waves(seed=int(seed), first_step=60 if kind == "waves60" else 0)
    else:
        inst = load_case(case, instance_dir=args.instance, size="full")
    if args.steps or args.drones:
        K = min(args.steps or inst.steps, inst.steps)
        inst = Instance(T_mbps=inst.T_mbps, N=inst.N[:, :K].copy(), is_recharge=inst.is_recharge, links=inst.links,
                        drones=args.drones or inst.drones, battery_steps=inst.battery_steps,
                        window_steps=min(inst.window_steps, K), zone_xy_m=inst.zone_xy_m)
    return inst


def run_one(case: str, args) -> dict:
    from pipeline.planning.exact import final_allocation
    from pipeline.planning.objectives import Objective
    from pipeline.planning.optimized import plan_optimized

    inst = load(case, args)
    pool = None if args.share_pool == "none" else args.share_pool if args.share_pool == "auto" else int(args.share_pool)
    objective = Objective(args.objective) if args.objective != "none" else None
    t0 = time.perf_counter()
    extra = {} if args.alpha_share < 0 else {"alpha_share": args.alpha_share}
    if args.polish_share >= 0:
        extra["polish_share"] = args.polish_share
    res = plan_optimized(inst, time_limit_s=args.time_limit, threads=1, objective=objective, share_pool=pool, **extra)
    secs = time.perf_counter() - t0
    rss_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    stay = final_allocation(inst, stay_plan(inst)).objective
    rep = res.report
    return {
        "case": case, "A": inst.n_areas, "K": inst.steps, "D": inst.drones, "seconds": round(secs, 1),
        "peak_rss_gb": round(rss_gb, 2), "objective": res.objective, "bound": res.upper_bound, "gap": res.gap,
        "stay": stay, "integer_plan": rep["integer_plan"], "lp_value": rep["lp_value"],
        "servable_pairs": rep["size"]["servable_pairs"], "columns": rep["size"]["path_columns"],
        "phase_seconds": {k: round(v, 1) for k, v in rep["seconds"].items()}, "bound_reason": res.bound_reason,
        "candidates": next((h for h in rep["history"] if h.get("stage") == "candidates"), None),
        "floor_bound": next((h for h in rep["history"] if h.get("stage") == "floor-bound"), None),
        "bound_steps": [h for h in rep["history"] if h.get("stage") in ("alpha", "bound-polish")],
        "stage1_rounds": [(round(h["seconds"], 1), h.get("objective"), h.get("bound")) for h in rep["history"]
                          if h.get("stage") == 1],
        "integer_phase": [h for h in rep["history"] if h.get("stage") in ("lp-dive", "milp", "dive", "milp-tie-break",
                                                                           "restarts", "full-milp")],
        "repair": rep.get("repair"), "local_search": rep.get("local_search"),
        "support_swaps": rep.get("support_swaps"), "scorer": rep.get("scorer"),
        "background": [h for h in rep["history"] if h.get("stage") in ("background", "background-offer")],
        "moves": [{k: h.get(k) for k in ("weights", "uav", "t", "seconds", "accepted", "ceiling")}
                  for h in rep["history"] if h.get("stage") == "local-search"],
        "levels": len(res.levels or []),
        "allocation_start": rep.get("allocation_start"), "allocation_status": rep.get("allocation_status"),
        "level_table": [{k: lv.get(k) for k in ("level", "value", "bound", "gap", "bound_seconds",
                                                "bound_multipliers", "bound_reason")} for lv in res.levels or []],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default="waves:0,waves60:1,late-decay:0")
    p.add_argument("--instance", default="/tmp/solver-out/default-strategies-baseline")
    p.add_argument("--time-limit", type=float, default=600.0)
    p.add_argument("--steps", type=int, default=0)
    p.add_argument("--drones", type=int, default=0)
    p.add_argument("--objective", default="none", help="none (the paper's allocation) | leximin | paper | alpha-fair")
    p.add_argument("--share-pool", default="auto", help="auto (the default) | none (all shares open) | q")
    p.add_argument("--alpha-share", type=float, default=-1.0, help="plan_optimized's alpha_share (<0: its default)")
    p.add_argument("--polish-share", type=float, default=-1.0, help="plan_optimized's polish_share (<0: its default)")
    p.add_argument("--child", default="")
    args = p.parse_args()
    if args.child:
        print(json.dumps(run_one(args.child, args)))
        return
    for case in args.cases.split(","):
        cmd = [sys.executable, __file__, "--child", case, "--instance", args.instance, "--time-limit",
               str(args.time_limit), "--steps", str(args.steps), "--drones", str(args.drones),
               "--objective", args.objective, "--share-pool", args.share_pool,
               "--alpha-share", str(args.alpha_share), "--polish-share", str(args.polish_share)]
        out = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
        if out.returncode or not lines:
            print(f"{case}: failed ({out.returncode}): {out.stderr.strip().splitlines()[-1:]}", flush=True)
            continue
        print(lines[-1], flush=True)


if __name__ == "__main__":
    main()
