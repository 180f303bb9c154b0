"""The certified bound of the LP relaxation at full size over time (issue 19): per case
and stabilisation method, the master LP value and the smallest U(α, w) after every
round, stage 1 (eq. 10) only.

    python benchmarks/bench_bound.py --cases city,sf,waves:0,waves60:1 --time-limit 300 --methods none,auto
    python benchmarks/bench_bound.py --cases city --methods none --master mission   # missions, not paths

Cases: ``city`` (``--instance``, default /work/main/out/default), ``sf``
(``--sf``, default /work/main/out/san-francisco), ``waves:<seed>`` / ``waves60:<seed>``
(``random_instance.evacuation_waves`` with first_step 0 / 60).  Methods: the
``stabilization`` argument of :func:`pipeline.planning.relaxation.solve_relaxation`
(``main``: call it without that argument, i.e. the code before it existed).
``--master``: the restricted master, ``path`` (full-horizon flight paths) or ``mission``
(missions between recharges, :mod:`pipeline.planning.mission_master`).  ``--share-pool``:
comma list of ``all`` (every share column in the master) or q (a pool of the q best
zones per (a,k), the rest priced: :mod:`pipeline.planning.share_pool`), one run each;
``auto`` = a pool of 1 above 60k shares; ``default`` = the code's default (all).

    python benchmarks/bench_bound.py --cases city,sf --methods none --share-pool all,2 --time-limit 300
    SHARE_CAP=5000 EXTRA_PATHS=2 python benchmarks/bench_bound.py ...   # cap per round; more paths per site  Each
(case, method) runs in its own child process (own peak RSS), HiGHS on 1 thread.
Prints one JSON line per run (no assertions).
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


def load(case: str, city: str, sf: str):
    from bench_planner import load_case

    if case == "city":
        return load_case("city", instance_dir=city, size="full")
    if case == "sf":
        return load_case("city", instance_dir=sf, size="full")
    from pipeline.planning.random_instance import evacuation_waves

    kind, seed = case.split(":")
    return evacuation_waves(seed=int(seed), first_step=60 if kind == "waves60" else 0)


def run_one(case: str, method: str, time_limit: float, city: str, sf: str, master: str = "path",
            pool: str = "default") -> dict:
    from bench_planner import one_thread_highs

    from pipeline.planning.relaxation import solve_relaxation

    one_thread_highs()
    inst = load(case, city, sf)
    t0 = time.perf_counter()
    kw: dict = {} if method == "main" else dict(zip(("stabilization", "master_solver"), method.split("+")))
    if master != "path":
        kw["master"] = master
    if pool != "default":
        kw["share_pool"] = None if pool == "all" else pool if pool == "auto" else int(pool)
    if os.environ.get("SHARE_CAP"):  # shares opened per round at most (share_pool.SHARE_CAP_PER_ROUND)
        from pipeline.planning import share_pool

        share_pool.SHARE_CAP_PER_ROUND = int(os.environ["SHARE_CAP"])
    if os.environ.get("EXTRA_PATHS"):  # solve_relaxation(extra_paths=...): complementary paths per site
        kw["extra_paths"] = int(os.environ["EXTRA_PATHS"])
    rel = solve_relaxation(inst, time_limit_s=time_limit, tie_break="none", stage1_share=1.0, **kw)
    rounds = [{k: (round(v, 6) if isinstance(v, float) else v) for k, v in h.items()
               if k in ("seconds", "objective", "bound", "columns", "master_seconds", "dual_steps", "dual_seconds",
                        "beta", "master_status", "dual_evaluations", "shares_open", "shares_priced")}
              for h in rel.history]
    return {"case": case, "method": method, "master": master, "share_pool": pool,
            "share_cap": os.environ.get("SHARE_CAP"), "extra_paths": kw.get("extra_paths", 0),
            "shares_open": rel.size.get("shares_open"), "wall_s": round(time.perf_counter() - t0, 1),
            "build_s": round(rel.seconds["build"], 1), "lp": rel.lp_value, "bound": rel.bound, "gap": rel.gap,
            "converged": rel.converged, "columns": rel.size.get("path_columns"),
            "rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 2),
            "load_1min": os.getloadavg()[0], "rounds": rounds}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="city,sf,waves:0,waves60:1")
    ap.add_argument("--methods", default="none,auto")
    ap.add_argument("--time-limit", type=float, default=300.0)
    ap.add_argument("--instance", default="/work/main/out/default")
    ap.add_argument("--sf", default="/work/main/out/san-francisco")
    ap.add_argument("--master", default="path", choices=("path", "mission", "mission-cont", "mission-top"))
    ap.add_argument("--share-pool", default="default")
    ap.add_argument("--one", nargs=2, metavar=("CASE", "METHOD"))
    a = ap.parse_args()
    if a.one:
        print(json.dumps(run_one(a.one[0], a.one[1], a.time_limit, a.instance, a.sf, a.master, a.share_pool)),
              flush=True)
        return
    for case in a.cases.split(","):
        for method in a.methods.split(","):
            for pool in a.share_pool.split(","):
                cmd = [sys.executable, __file__, "--one", case, method, "--time-limit", str(a.time_limit),
                       "--instance", a.instance, "--sf", a.sf, "--master", a.master, "--share-pool", pool]
                out = subprocess.run(cmd, capture_output=True, text=True)
                line = out.stdout.strip().splitlines()[-1:] or [json.dumps({"case": case, "method": method,
                                                                             "error": out.stderr[-2000:]})]
                print(line[0], flush=True)


if __name__ == "__main__":
    main()
