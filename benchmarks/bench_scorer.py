"""The allocation LP on fixed flights (eq. 10, :func:`build_allocation_lp`): seconds per
HiGHS method, and what the scorer's warm path costs per local-search move (issue 19).

    .venv/bin/python benchmarks/bench_scorer.py --cases city,sf --flights stay,greedy,optimized \
        --methods dual,dual-nopresolve,primal,ipm,ipm-crossover,pdlp --time-limit 120
    .venv/bin/python benchmarks/bench_scorer.py --cases city --flights optimized --moves 10

Cases: ``city`` (/work/main/out/default) and ``sf`` (/work/main/out/san-francisco), full
size.  Flights: ``stay`` (stay.py), ``greedy`` (lagrangian.greedy_fleet on the capacity
value of uniform pair weights), ``optimized``/``relaxed`` (the build's published plan of
that strategy, plans.parquet).  One HiGHS thread.  One JSON line per (case, flights,
method): LP size, status, eq. (10) value, seconds, iterations, and the relative
difference to the dual simplex's value.  ``--moves N``: N local-search moves (one UAV
re-routed on the capacity value of the worst 10 % pairs) scored cold and by the warm
scorer (:class:`~pipeline.planning.scorer_lp.WarmScorer`), seconds and values.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import pandas as pd

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench_planner import load_case  # noqa: E402

from pipeline.planning import highs  # noqa: E402
from pipeline.planning.allocation_lp import build_allocation_lp, plan_capacity  # noqa: E402

FOLDERS = {"city": "/work/main/out/default", "sf": "/work/main/out/san-francisco"}

#: method → (HiGHS options, presolve)
METHODS: dict[str, dict] = {
    "dual": {"solver": "simplex", "simplex_strategy": 1},
    "dual-nopresolve": {"solver": "simplex", "simplex_strategy": 1, "presolve": "off"},
    "dual-devex": {"solver": "simplex", "simplex_strategy": 1, "simplex_dual_edge_weight_strategy": 1},
    "primal": {"solver": "simplex", "simplex_strategy": 4},
    "ipm": {"solver": "ipm", "run_crossover": "off"},
    "ipm-crossover": {"solver": "ipm", "run_crossover": "on"},
    "pdlp": {"solver": "pdlp"},
}


def flights(inst, name: str, folder: str):
    """The fixed flights ``name`` of ``inst`` (module docstring), a Plan."""
    if name == "stay":
        from pipeline.planning.stay import stay_plan

        return stay_plan(inst)
    if name == "greedy":
        from pipeline.planning.lagrangian import capacity_value, greedy_fleet, normalise_weights
        from pipeline.planning.network import build_network

        net = build_network(inst)
        m, _ = capacity_value(inst, normalise_weights(inst, np.zeros(inst.N.shape)), net.coverable())
        return greedy_fleet(inst, net, m)
    from pipeline.planning.instance import Plan

    plans = pd.read_parquet(os.path.join(folder, "plans.parquet"))
    return Plan.from_frame(plans[plans["strategy"] == name])


def solve_method(lp, method: str, time_limit: float) -> dict:
    """One cold solve of ``lp`` by ``method`` (one thread); figures as a dict."""
    opts = dict(METHODS[method])
    h = highs.new_highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    for k, v in opts.items():
        h.setOptionValue(k, v)
    highs.set_time_limit(h, time_limit)
    h.passModel(highs.highs_lp(lp.c, lp.A, lp.row_lo, lp.row_hi, lp.col_lo, lp.col_hi))
    r = highs.run(h, is_mip=False)
    t = float(r.x[lp.t_col]) if r.x is not None else float("nan")
    return {"method": method, "status": r.status, "t": t, "seconds": round(r.solve_seconds, 2),
            "iterations": {k: v for k, v in r.iterations.items() if v > 0}}


def bench_moves(inst, plan, n_moves: int, time_limit: float, form: str = "window",
                mode: str | bool = "hot") -> list[dict]:
    """``n_moves`` re-routes (UAV d = 0, 1, ... on the worst-10 % weights of the start
    plan's LP), each scored cold (build + dual simplex) and by the warm scorer."""
    from pipeline.planning.lagrangian import capacity_value, normalise_weights
    from pipeline.planning.local_search import reroute
    from pipeline.planning.network import build_network, plan_arcs
    from pipeline.planning.scorer_lp import WarmScorer

    net = build_network(inst)
    arcs = plan_arcs(net, plan)
    warm = WarmScorer(inst, threads=1, form=form)
    base = warm.solve(np.minimum(1.0, _cover(net, arcs)), time_limit_s=time_limit, warm=mode)
    out = [{"move": "start", "warm_t": base.t, "cold_seconds": round(base.seconds, 2),
            "iterations": base.iterations}]
    srv = inst.servable()
    pa, pk = np.nonzero(srv)
    worst = np.argsort(base.mubar, kind="stable")[: max(1, len(pa) // 10)]
    w = np.zeros(inst.N.shape)
    w[pa[worst], pk[worst]] = 1.0
    m_kz, _ = capacity_value(inst, normalise_weights(inst, w, srv), net.coverable())
    for d in range(min(n_moves, arcs.shape[0])):
        trial = arcs.copy()
        trial[d] = reroute(net, arcs, d, m_kz)
        t1 = time.perf_counter()
        lp = build_allocation_lp(inst, np.minimum(1.0, _cover(net, trial)))
        r = highs.solve(lp.c, lp.A, lp.row_lo, lp.row_hi, lp.col_lo, lp.col_hi, solver="simplex",
                        threads=1, time_limit_s=time_limit)
        cold_s = time.perf_counter() - t1
        cold_t = float(r.x[lp.t_col]) if r.x is not None else float("nan")
        t2 = time.perf_counter()
        sc = warm.solve(np.minimum(1.0, _cover(net, trial)), time_limit_s=time_limit, warm=mode)
        warm_s = time.perf_counter() - t2
        out.append({"move": d, "cold_t": cold_t, "cold_seconds": round(cold_s, 2),
                    "cold_iterations": r.iterations.get("simplex"), "warm_t": sc.t, "warm": sc.warm,
                    "warm_seconds": round(warm_s, 2), "warm_iterations": sc.iterations,
                    "rel_diff": abs(sc.t - cold_t) / max(abs(cold_t), 1e-300)})
    return out


def _cover(net, arcs):
    from pipeline.planning.local_search import cover_of

    return cover_of(net, arcs).astype(float)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="city,sf")
    ap.add_argument("--flights", default="stay,greedy,optimized")
    ap.add_argument("--methods", default="dual,dual-nopresolve,primal,ipm,ipm-crossover,pdlp")
    ap.add_argument("--time-limit", type=float, default=120.0)
    ap.add_argument("--moves", type=int, default=0)
    ap.add_argument("--warm", default="hot", help="hot (one model changed in place) or basis (mapped basis)")
    ap.add_argument("--form", default="window", help="the warm scorer's form: window or running")
    args = ap.parse_args(argv)
    print(json.dumps({"load": os.getloadavg(), "cpus": os.cpu_count(), "highspy_threads": 1}), flush=True)
    for case in args.cases.split(","):
        inst = load_case("city", instance_dir=FOLDERS[case], size="full")  # a published build
        for fname in args.flights.split(","):
            plan = flights(inst, fname, FOLDERS[case])
            if args.moves:
                for row in bench_moves(inst, plan, args.moves, args.time_limit, args.form,
                                       True if args.warm == "basis" else args.warm):
                    print(json.dumps({"case": case, "flights": fname, **row}, default=float), flush=True)
                continue
            t0 = time.perf_counter()
            lp = build_allocation_lp(inst, plan_capacity(inst, plan))
            build_s = time.perf_counter() - t0
            ref = None
            for method in [m for m in args.methods.split(",") if m]:
                row = solve_method(lp, method, args.time_limit)
                ref = row["t"] if ref is None else ref
                row["rel_diff_to_first"] = abs(row["t"] - ref) / max(abs(ref), 1e-300)
                print(json.dumps({"case": case, "flights": fname, "size": lp.size, "build_s": round(build_s, 2),
                                  "load1": round(os.getloadavg()[0], 2), **row}, default=float), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
