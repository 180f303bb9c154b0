"""The best α for the path master's w (issue 19, :mod:`pipeline.planning.coverage_dual`):
per case, the path master's stage 1 (eq. 10, no stabilisation) for ``--master-time``
seconds, then at its last duals (α_M, w_M):

* ``U_master``: the smallest U over the master's rounds; ``U(α_M, w_M)`` at the last;
* ``U*(w_M)``: :func:`~pipeline.planning.coverage_dual.alpha_for_weights` seeded with the
  master's paths (bound = the smallest U(α, w_M) evaluated; rounds, seconds, converged);
* after the outer loop over w (:func:`~pipeline.planning.coverage_dual.improve_weights`,
  Polyak target = the restricted path master's value), the smallest U over all w.

    python benchmarks/bench_coverage_dual.py --cases city,sf,waves:0,waves60:1 \\
        --master-time 180 --outer-time 240
    python benchmarks/bench_coverage_dual.py --cases city --optimized 0.1 --time-limit 600

``--optimized SHARE``: instead, ``plan_optimized(time_limit_s=--time-limit, threads=1,
alpha_share=SHARE)`` (the opt-in hook; objective = the build default), printing its
objective, certified bound, gap, the hook's history row and peak RSS.

Each case runs in its own child process (own peak RSS), HiGHS on 1 thread.  The master's
duals and columns are cached under ``--cache`` (``<case>-<master-time>.npz``) so that a
re-run measures the coverage LP alone.  Prints one JSON line per case (no assertions).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def cached(cache: str | None) -> dict | None:
    """A master run pickled by an earlier run of this benchmark (or bench_wmix), if any."""
    if cache and os.path.isfile(cache):
        with open(cache, "rb") as f:
            return pickle.load(f)
    return None


def stage1_master(cut, net):
    """A fresh path master with its first columns, interior point as in stage 1."""
    from pipeline.planning.relaxation import PathMaster, build_master

    mst, _ = build_master(cut, net, "path")
    assert isinstance(mst, PathMaster)
    mst.use_solver("auto")
    return mst


def master_duals(cut, net, master_time: float, cache: str | None) -> dict:
    """The path master's stage 1 for ``master_time`` s: its last duals, columns, bounds."""
    if (hit := cached(cache)) is not None:
        return hit
    from pipeline.planning.dual_search import evaluate
    from pipeline.planning.relaxation import _column_generation

    t0 = time.perf_counter()
    mst = stage1_master(cut, net)
    hist: list = []
    r, bound, conv = _column_generation(mst, stage=1, deadline=t0 + master_time, gap_tol=1e-6, rc_tol=1e-9,
                                        history=hist, best_bound=float("inf"))
    assert r is not None and r.row_dual is not None
    d = mst.duals(r.row_dual)
    out = {"alpha": d.alpha, "w": d.w, "paths": list(zip(mst.path_site, mst.path_arcs)),
           "master_value": float(r.objective), "U_master": float(bound), "converged": conv,
           "U_last": evaluate(mst, d.alpha, d.w).bound, "rounds": len(hist),
           "seconds": time.perf_counter() - t0, "columns": mst.n_columns}
    if cache:
        with open(cache, "wb") as f:
            pickle.dump(out, f)
    return out


def run_one(case: str, master_time: float, outer_time: float, inner_time: float | None, city: str, sf: str,
            cache_dir: str) -> dict:
    from bench_bound import load
    from bench_planner import one_thread_highs

    from pipeline.planning.coverage_dual import improve_weights
    from pipeline.planning.network import build_network
    from pipeline.planning.relaxation import cut_horizon
    from pipeline.planning.start import start_sites

    one_thread_highs()
    inst = load(case, city, sf)
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    os.makedirs(cache_dir, exist_ok=True)
    md = master_duals(cut, net, master_time, os.path.join(cache_dir, f"{case.replace(':', '_')}-{master_time:g}.pkl"))
    ws = improve_weights(cut, net, md["w"], target=max(md["master_value"], 0.0), paths=md["paths"],
                         time_limit_s=outer_time, inner_time_s=inner_time)
    f = ws.first
    return {
        "case": case, "master_s": round(md["seconds"], 1), "master_rounds": md["rounds"],
        "master_columns": md["columns"], "master_value": md["master_value"], "U_master": md["U_master"],
        "U_last": md["U_last"], "U_star_wM": f.bound, "U_star_wM_lp": f.lp_value, "alpha_rounds": f.rounds,
        "alpha_s": round(f.seconds, 1), "alpha_converged": f.converged, "alpha_columns": f.columns,
        "outer_bound": ws.bound, "outer_steps": ws.steps, "outer_s": round(ws.seconds, 1),
        "best": min(md["U_master"], ws.bound),
        "rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 2),
        "load_1min": os.getloadavg()[0],
        "alpha_history": [{k: (round(v, 6) if isinstance(v, float) else v) for k, v in h.items()}
                          for h in f.history[:: max(1, len(f.history) // 15)]],
        "outer_history": [{k: (round(v, 6) if isinstance(v, float) else v) for k, v in h.items()}
                          for h in ws.history],
    }


def run_optimized(case: str, share: float, time_limit: float, city: str, sf: str) -> dict:
    from bench_bound import load

    from pipeline.planning.optimized import plan_optimized

    inst = load(case, city, sf)
    t0 = time.perf_counter()
    res = plan_optimized(inst, time_limit_s=time_limit, threads=1, alpha_share=share)
    rep = res.report
    return {"case": case, "alpha_share": share, "wall_s": round(time.perf_counter() - t0, 1),
            "objective": res.objective, "bound": res.upper_bound, "gap": res.gap, "lp_value": rep.get("lp_value"),
            "alpha": next((h for h in rep["history"] if h.get("stage") == "alpha"), None),
            "master_bounds": [h.get("bound") for h in rep["history"] if h.get("stage") == 1],
            "rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 2),
            "load_1min": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="city,sf,waves:0,waves60:1")
    ap.add_argument("--master-time", type=float, default=180.0)
    ap.add_argument("--outer-time", type=float, default=240.0)
    ap.add_argument("--inner-time", type=float, default=None, help="seconds per w (default: the time left)")
    ap.add_argument("--instance", default="/work/main/out/default")
    ap.add_argument("--sf", default="/work/main/out/san-francisco")
    ap.add_argument("--cache", default="/tmp/alphadual")
    ap.add_argument("--one")
    ap.add_argument("--optimized", type=float, default=None, metavar="SHARE")
    ap.add_argument("--time-limit", type=float, default=600.0)
    a = ap.parse_args()
    if a.optimized is not None:
        for case in a.cases.split(","):
            print(json.dumps(run_optimized(case, a.optimized, a.time_limit, a.instance, a.sf)), flush=True)
        return
    if a.one:
        print(json.dumps(run_one(a.one, a.master_time, a.outer_time, a.inner_time, a.instance, a.sf, a.cache)),
              flush=True)
        return
    for case in a.cases.split(","):
        cmd = [sys.executable, __file__, "--one", case, "--master-time", str(a.master_time),
               "--outer-time", str(a.outer_time), "--instance", a.instance, "--sf", a.sf, "--cache", a.cache]
        if a.inner_time is not None:
            cmd += ["--inner-time", str(a.inner_time)]
        out = subprocess.run(cmd, capture_output=True, text=True)
        line = out.stdout.strip().splitlines()[-1:] or [json.dumps({"case": case, "error": out.stderr[-2000:]})]
        print(line[0], flush=True)


if __name__ == "__main__":
    main()
