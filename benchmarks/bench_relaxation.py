"""The paper's LP relaxation (eqs. 1-10) at full size, one solver route per child process:
wall seconds, peak RSS, LP value, certified bound, gap, rounds.

    python benchmarks/bench_relaxation.py --cases /tmp/x/default,decay:0,late-decay:0 --methods paths
    python benchmarks/bench_relaxation.py --cases /tmp/x/default --methods full-ipm,full-simplex,full-pdlp,clarabel

Cases: a published instance folder (the four instance tables and a manifest; D, B, H,
areas and steps from its ``parameters``, else 20, 20, 30, 500, 150) or a seeded
``random_instance`` of the paper's size, ``decay:s`` / ``paper:s``, with ``late-`` for no
vehicle before step 60 (see ``bench_planner.py``).  Methods: ``paths`` (column
generation over flight paths, :func:`pipeline.planning.relaxation.solve_relaxation`,
stage 1 only unless ``--tie-break``), ``full-ipm`` (the flow LP, HiGHS interior point
without crossover), ``full-simplex`` (HiGHS dual simplex), ``full-pdlp`` (HiGHS PDLP),
``clarabel`` (the flow LP as a conic program for Clarabel).  Prints figures only.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def load(case: str):
    from bench_planner import load_case

    if os.path.isdir(case):
        return load_case("city", instance_dir=case, size="full")
    return load_case(case, instance_dir="", size="full")


def run_full(inst, solver: str, time_limit: float) -> dict:
    from pipeline.planning import highs
    from pipeline.planning.flow_model import build_model, dual_multipliers
    from pipeline.planning.lagrangian import lagrangian_bound
    from pipeline.planning.network import build_network
    from pipeline.planning.relaxation import cut_horizon
    from pipeline.planning.start import start_sites

    t0 = time.perf_counter()
    cut, K_cut = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    m = build_model(cut, network=net)
    build_s = time.perf_counter() - t0
    r = highs.solve(m.c, m.A, m.row_lo, m.row_hi, m.col_lo, m.col_hi, solver=solver, time_limit_s=time_limit,
                    run_crossover=False if solver == "ipm" else None)
    bound = float("nan")
    if r.row_dual is not None:
        alpha, w = dual_multipliers(m, r.row_dual, cut)
        bound = lagrangian_bound(cut, net, alpha, w)["bound"]
    return {"build_s": build_s, "solve_s": r.solve_seconds, "status": r.status, "lp": r.objective, "bound": bound,
            "iterations": r.iterations, "size": m.size, "steps_cut": K_cut}


def run_clarabel(inst, time_limit: float) -> dict:
    import clarabel
    import numpy as np
    import scipy.sparse as sp

    from pipeline.planning.flow_model import build_model
    from pipeline.planning.network import build_network
    from pipeline.planning.relaxation import cut_horizon
    from pipeline.planning.start import start_sites

    t0 = time.perf_counter()
    cut, K_cut = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    m = build_model(cut, network=net)
    A = sp.csc_matrix(m.A)
    n = A.shape[1]
    eq = np.isfinite(m.row_lo) & (m.row_lo == m.row_hi)
    up, lo = np.isfinite(m.row_hi) & ~eq, np.isfinite(m.row_lo) & ~eq
    cu, cl = np.isfinite(m.col_hi), np.isfinite(m.col_lo)
    eye = sp.identity(n, format="csc")
    AA = sp.vstack([A[eq], A[up], -A[lo], eye[cu], -eye[cl]], format="csc")
    b = np.r_[m.row_hi[eq], m.row_hi[up], -m.row_lo[lo], m.col_hi[cu], -m.col_lo[cl]]
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(len(b) - eq.sum()))]
    settings = clarabel.DefaultSettings()
    settings.time_limit = time_limit
    settings.verbose = False
    build_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = clarabel.DefaultSolver(sp.csc_matrix((n, n)), -m.c, AA, b, cones, settings).solve()
    return {"build_s": build_s, "solve_s": time.perf_counter() - t1, "status": str(sol.status), "lp": -sol.obj_val,
            "bound": float("nan"), "iterations": {"ipm": int(sol.iterations)}, "size": m.size, "steps_cut": K_cut}


def run_paths(inst, time_limit: float, tie_break: str) -> dict:
    from pipeline.planning.relaxation import solve_relaxation

    rel = solve_relaxation(inst, time_limit_s=time_limit, tie_break=tie_break, stage1_share=1.0 if tie_break == "none"
                           else 0.7)
    return {"build_s": rel.seconds["build"], "solve_s": rel.seconds["stage1"], "stage2_s": rel.seconds["stage2"],
            "status": "converged" if rel.converged else "not converged", "lp": rel.lp_value, "bound": rel.bound,
            "stage2": rel.stage2_value, "stage2_converged": rel.stage2_converged, "size": rel.size,
            "rounds": [h["master_seconds"] for h in rel.history]}


def run_one(case: str, method: str, time_limit: float, tie_break: str) -> dict:
    inst = load(case)
    w0 = time.perf_counter()
    if method == "paths":
        out = run_paths(inst, time_limit, tie_break)
    elif method == "clarabel":
        out = run_clarabel(inst, time_limit)
    else:
        out = run_full(inst, method.removeprefix("full-"), time_limit)
    gap = 1 - out["lp"] / out["bound"] if out["bound"] and out["bound"] == out["bound"] and out["bound"] > 0 else None
    return {"case": case, "method": method, "wall_s": time.perf_counter() - w0, "gap": gap,
            "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, **out}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", required=True)
    ap.add_argument("--methods", default="paths")
    ap.add_argument("--time-limit", type=float, default=600)
    ap.add_argument("--tie-break", default="none")
    ap.add_argument("--one", nargs=2, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(run_one(args.one[0], args.one[1], args.time_limit, args.tie_break), default=str))
        return
    for case in args.cases.split(","):
        for method in args.methods.split(","):
            cmd = [sys.executable, __file__, "--cases", case, "--one", case, method, "--time-limit",
                   str(args.time_limit), "--tie-break", args.tie_break]
            out = subprocess.run(cmd, capture_output=True, text=True)
            lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
            print(lines[-1] if lines else json.dumps({"case": case, "method": method,
                                                       "error": (out.stderr.strip().splitlines() or ["?"])[-1]}),
                  flush=True)


if __name__ == "__main__":
    main()
