"""Planner benchmark: build s, solve s, peak RSS, objective, bound, gap per method.

    python benchmarks/bench_planner.py --size tiny      # flow MILP vs paper-literal cvxpy MILP
    python benchmarks/bench_planner.py --size medium    # exact / relaxed (full, pooled)
    python benchmarks/bench_planner.py --size full      # the paper's size: pooled relaxation
    python benchmarks/bench_planner.py --size full --steps 30 --methods full-ipm,pooled-ipm

Prints one line per method; figures only (no assertions).  Peak RSS is the process
maximum so far (``ru_maxrss``), so run one heavy method per process for clean figures.
"""

from __future__ import annotations

import argparse
import resource
import time

from pipeline.planning.exact import plan_exact
from pipeline.planning.flow_model import build_model, build_network, build_pooled_model
from pipeline.planning.random_instance import random_instance
from pipeline.planning.relaxed import plan_relaxed

SIZES = {
    "tiny": dict(n_areas=6, n_zones=5, n_sites=2, steps=8, drones=2, battery_steps=4, window_steps=3, spacing_m=700),
    "small": dict(n_areas=6, n_zones=5, n_sites=2, steps=10, drones=2, battery_steps=4, window_steps=3, spacing_m=700),
    "medium": dict(n_areas=60, n_zones=25, n_sites=3, steps=40, drones=5, battery_steps=8, window_steps=6),
    "full": dict(n_areas=500, n_zones=100, n_sites=7, steps=150, drones=20, battery_steps=20, window_steps=30),
}
DEFAULT_METHODS = {
    "tiny": "exact-flow,exact-paper,relaxed-full-ipm,relaxed-paper-ipm",
    "small": "exact-flow,relaxed-full-ipm,relaxed-paper-ipm,relaxed-pooled-ipm",
    "medium": "exact-flow,relaxed-full-ipm,relaxed-pooled-ipm",
    "full": "relaxed-pooled-ipm",
}


def rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="small", choices=sorted(SIZES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--radio", default="paper", choices=["paper", "decay"])
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--methods", default=None)
    ap.add_argument("--time-limit", type=float, default=600)
    ap.add_argument("--improve-time", type=float, default=60)
    args = ap.parse_args()
    kw = dict(SIZES[args.size])
    if args.steps:
        kw["steps"] = args.steps
        kw["window_steps"] = min(kw["window_steps"], args.steps)
    t0 = time.perf_counter()
    inst = random_instance(**kw, seed=args.seed, radio=args.radio)
    print(f"instance {args.size} seed={args.seed} radio={args.radio} {kw} built in {time.perf_counter() - t0:.2f} s")
    t0 = time.perf_counter()
    net = build_network(inst)
    print(f"network: {net.n_states} states, {net.n_arcs} arcs, {time.perf_counter() - t0:.2f} s")
    for name, builder in (("full LP", build_model), ("pooled LP", build_pooled_model)):
        if args.size == "full" and name == "full LP" and kw["steps"] > 60:
            pass
        t0 = time.perf_counter()
        m = builder(inst, network=net)
        print(f"{name}: {m.size} build {time.perf_counter() - t0:.2f} s, rss {rss_gb():.2f} GB")
        del m
    methods = (args.methods or DEFAULT_METHODS[args.size]).split(",")
    print(f"{'method':26s} {'build+solve_s':>13s} {'objective':>12s} {'bound':>12s} {'gap':>8s} {'rss_GB':>7s}  details")
    times = {}
    for meth in methods:
        t0 = time.perf_counter()
        if meth.startswith("exact-"):
            res = plan_exact(inst, time_limit_s=args.time_limit, formulation=meth.split("-")[1])
            details = f"status={res.status} optimal={res.proven_optimal}"
        else:
            _, model, algo = meth.split("-")
            rounding = "paper" if model == "paper" else "flow"
            model = "full" if model == "paper" else model
            res = plan_relaxed(inst, method=algo, model=model, rounding=rounding, time_limit_s=args.time_limit,
                               run_crossover=False if algo == "ipm" else None, improve_time_s=args.improve_time)
            r = res.report
            details = (f"lp={r['lp_seconds']:.1f}s alloc={r['allocation_seconds']:.1f}s "
                       f"ls={r.get('local_search_seconds', 0):.1f}s ({r.get('local_search_accepted', 0)}/"
                       f"{r.get('local_search_tried', 0)}) bounds={ {k: round(v, 6) for k, v in r['bounds'].items()} } "
                       f"rows={r['size']['rows']} cols={r['size']['cols']} nnz={r['size']['nnz']}")
            if rounding == "paper":
                details += f" teleports={r['teleports']} battery_violations={r['battery_violations']}"
        dt = time.perf_counter() - t0
        times[meth] = dt
        print(f"{meth:26s} {dt:13.2f} {res.objective:12.6f} {res.upper_bound:12.6f} {res.gap:8.4f} {rss_gb():7.2f}  {details}")
    if "exact-flow" in times and "exact-paper" in times:
        print(f"paper-literal / flow MILP time ratio: {times['exact-paper'] / times['exact-flow']:.2f}")


if __name__ == "__main__":
    main()
