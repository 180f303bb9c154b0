"""Planner benchmark at the paper's size: build s, solve s, CPU s, peak RSS, objective,
bound, gap, Jain per (instance, method).

    python benchmarks/bench_planner.py                       # city, sf, random; relaxed + baseline
    python benchmarks/bench_planner.py --instance DIR        # another published instance folder
    python benchmarks/bench_planner.py --cases decay:0,paper:1 --methods relaxed,baseline
    python benchmarks/bench_planner.py --paper-compare       # paper-literal cvxpy MILP vs flow MILP
    python benchmarks/bench_planner.py --size medium --methods relaxed-full,relaxed-pooled

Instances: ``city`` (the published default city, ``--instance``, read with
``flows.plan.load_instance_tables``; D, B, H, areas and steps from its manifest, else
20, 20, 30, 500, 150), ``sf`` (the published San Francisco build, ``SF_CITY``) and
seeded ``random_instance`` of the same size with radio ``decay`` (T decaying with
distance, the hard case) or a radio preset of ``pipeline.coverage.radio`` passed as T(d):
``paper`` (= ``paper-literal``, nearly flat T), ``m2135-umi-los``, ``a2g-urban``; e.g.
``decay:0``, ``m2135-umi-los:1``; ``late-decay:0``
is that instance with no vehicle before step 60 (a bottleneck away from the start).  Methods: ``relaxed`` (the
the paper's method, ``plan_relaxed``), ``relaxed-full`` (the same LP solved directly, IPM),
``optimized`` (the dual planner, ``plan_relaxed(model="dual")``),
``baseline`` (``plan_baseline`` + ``allocate_spectrum``).  Each (instance, method) runs
in its own child process so that its peak RSS (``ru_maxrss``) and CPU time are its own.
Prints figures only (no assertions).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

DEFAULT_CITY = "/tmp/default-noplan/default"
SF_CITY = "/tmp/sf-noplan/san-francisco"
FULL = dict(n_areas=500, n_zones=100, n_sites=7, steps=150, drones=20, battery_steps=20, window_steps=30)
SIZES = {
    "tiny": dict(n_areas=6, n_zones=5, n_sites=2, steps=8, drones=2, battery_steps=4, window_steps=3, spacing_m=700),
    "medium": dict(n_areas=60, n_zones=25, n_sites=3, steps=40, drones=5, battery_steps=8, window_steps=6),
    "full": FULL,
}
PAPER_COMPARE = dict(n_areas=12, n_zones=9, n_sites=2, steps=12, drones=3, battery_steps=5, window_steps=3,
                     spacing_m=700)


def radio_for(name: str):
    """``decay``, or T(d) of a radio preset (``paper`` is ``paper-literal``) for a UAV at 50 m."""
    if name == "decay":
        return "decay"
    from pipeline.coverage import radio

    return radio.distance_throughput(radio.preset("paper-literal" if name == "paper" else name), h_bs_m=50.0)



def one_thread_highs() -> None:
    """Every HiGHS object ``pipeline.planning.highs.new_highs`` makes from now on runs on
    1 thread (a shared 2-core machine)."""
    from pipeline.planning import highs

    new = highs.new_highs

    def one_thread(verbose: bool = False):
        h = new(verbose)
        h.setOptionValue("threads", 1)
        return h

    highs.new_highs = one_thread

def load_case(case: str, *, instance_dir: str, size: str, steps: int | None = None, n_areas: int | None = None):
    """``city`` or ``<radio>:<seed>`` → an Instance (optionally cut to ``steps`` / ``n_areas``)."""
    from pipeline.planning.instance import Instance
    from pipeline.planning.random_instance import random_instance

    if case in ("city", "sf"):
        from flows.plan import load_instance_tables

        folder = instance_dir if case == "city" else SF_CITY
        t = load_instance_tables(folder)
        par = {"drones": 20, "battery_steps": 20, "window_steps": 30, "n_areas": 500, "steps": 150}
        man = os.path.join(folder, "manifest.json")
        if os.path.isfile(man):
            with open(man) as f:
                got = json.load(f).get("parameters", {})
            par.update({k: int(got[k]) for k in par if k in got})
        inst = Instance.from_tables(t["zones"], t["zone_links"], t["throughput"], t["vehicles"], **par)
    else:
        late = case.startswith("late-")
        radio, seed = case.removeprefix("late-").split(":")
        inst = random_instance(**SIZES[size], seed=int(seed), radio=radio_for(radio))
        if late:  # no vehicle before step 60: the bottleneck is not at the start
            N = inst.N.copy()
            N[:, : min(60, inst.steps - 1)] = 0.0
            inst = Instance(T_mbps=inst.T_mbps, N=N, is_recharge=inst.is_recharge, links=inst.links,
                            drones=inst.drones, battery_steps=inst.battery_steps,
                            window_steps=inst.window_steps, zone_xy_m=inst.zone_xy_m)
    if steps is not None or n_areas is not None:
        import numpy as np

        K = inst.steps if steps is None else min(steps, inst.steps)
        A = inst.n_areas if n_areas is None else min(n_areas, inst.n_areas)
        keep = np.sort(np.argsort(-inst.N.sum(axis=1), kind="stable")[:A])  # the busiest A areas
        inst = Instance(T_mbps=inst.T_mbps[keep], N=inst.N[keep, :K].copy(), is_recharge=inst.is_recharge,
                        links=inst.links, drones=inst.drones, battery_steps=inst.battery_steps,
                        window_steps=min(inst.window_steps, K), zone_xy_m=inst.zone_xy_m)
    return inst


def run_one(args) -> dict:
    """One (case, method) in this process; returns the figures as a dict."""
    from pipeline.planning.allocation import allocate_spectrum
    from pipeline.planning.baseline import baseline_flights
    from pipeline.planning.metrics import strategy_metrics
    from pipeline.planning.network import build_network
    from pipeline.planning.relaxed import plan_relaxed

    inst = load_case(args.one_case, instance_dir=args.instance, size=args.size, steps=args.steps,
                     n_areas=args.areas)
    t0 = time.perf_counter()
    net = build_network(inst)
    build_s = time.perf_counter() - t0
    del net
    w0, c0 = time.perf_counter(), time.process_time()
    meth = args.one_method
    ub = gap = float("nan")
    detail: dict = {}
    if meth == "baseline":
        plan = baseline_flights(inst).plan
        alloc = allocate_spectrum(inst, plan, time_limit_s=args.time_limit)
        allocation, objective = alloc.allocation, alloc.objective
        detail = {"allocation_s": round(alloc.solve_seconds, 1), "share_vars": alloc.size["share_vars"]}
    else:
        model = {"relaxed": "paths", "relaxed-full": "full", "optimized": "dual"}[meth]
        kw = {"method": "ipm"} if model == "full" else {}
        res = plan_relaxed(inst, time_limit_s=args.time_limit, model=model, **kw)
        plan, allocation, objective, ub, gap = res.plan, res.allocation, res.objective, res.upper_bound, res.gap
        r = res.report
        detail = {"method": r["method"], "status": res.status, "allocation_s": round(r["allocation_seconds"], 1)}
        hist = r.get("dual_history") or []
        pre = [h["prefix_steps"] for h in hist if "prefix_steps" in h]
        if pre:
            detail["prefix_steps"] = pre
    solve_s = time.perf_counter() - w0
    cpu_s = time.process_time() - c0
    m = strategy_metrics(inst, plan, allocation, strategy=meth)
    vals = dict(zip(m["metric"], m["value"], strict=True))
    return {
        "case": args.one_case, "method": meth, "areas": inst.n_areas, "steps": inst.steps,
        "build_s": build_s, "solve_s": solve_s, "cpu_s": cpu_s,
        "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        "objective": objective, "bound": ub, "gap": gap, "jain": vals["jain_index"], **detail,
    }


def spawn(case: str, method: str, args, extra: list[str] | None = None) -> dict:
    cmd = [sys.executable, __file__, "--one-case", case, "--one-method", method, "--instance", args.instance,
           "--size", args.size, "--time-limit", str(args.time_limit)] + (extra or [])
    out = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        return {"case": case, "method": method, "error": (out.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(lines[-1])


HEADER = (f"{'case':10s} {'method':15s} {'A':>4s} {'K':>4s} {'build_s':>7s} {'solve_s':>8s} {'cpu_s':>8s} "
          f"{'rss_GB':>6s} {'objective':>10s} {'bound':>10s} {'gap':>9s} {'jain':>6s}  details")


def fmt(r: dict) -> str:
    if "error" in r:
        return f"{r['case']:10s} {r['method']:15s} ERROR {r['error']}"
    keys = ("case", "method", "areas", "steps", "build_s", "solve_s", "cpu_s", "rss_gb", "objective", "bound",
            "gap", "jain")
    rest = {k: v for k, v in r.items() if k not in keys}
    return (f"{r['case']:10s} {r['method']:15s} {r['areas']:4d} {r['steps']:4d} {r['build_s']:7.2f} "
            f"{r['solve_s']:8.1f} {r['cpu_s']:8.1f} {r['rss_gb']:6.2f} {r['objective']:10.6f} {r['bound']:10.6f} "
            f"{r['gap']:9.2e} {r['jain']:6.3f}  {rest}")


def paper_compare(time_limit: float) -> None:
    """Paper-literal per-UAV MILP (cvxpy, eqs. 1-10) beside the flow MILP, one run."""
    from pipeline.planning.exact import plan_exact
    from pipeline.planning.random_instance import random_instance

    inst = random_instance(**PAPER_COMPARE, seed=0, radio="decay")
    print(f"paper-literal vs flow MILP on {PAPER_COMPARE}")
    times = {}
    for form in ("flow", "paper"):
        t0 = time.perf_counter()
        res = plan_exact(inst, time_limit_s=time_limit, formulation=form)
        times[form] = time.perf_counter() - t0
        print(f"  exact-{form:5s} {times[form]:8.2f} s  objective {res.objective:.6f}  bound {res.upper_bound:.6f}  "
              f"status {res.status}  size {res.report['size']}")
    from pipeline.planning.relaxed import plan_relaxed

    t0 = time.perf_counter()
    res = plan_relaxed(inst, time_limit_s=time_limit)
    times["relaxed"] = time.perf_counter() - t0
    print(f"  relaxed      {times['relaxed']:8.2f} s  objective {res.objective:.6f}  bound {res.upper_bound:.6f}  "
          f"gap {res.gap:.2e}  {res.report['method']}")
    print(f"  paper-literal / flow MILP time ratio: {times['paper'] / times['flow']:.1f}; "
          f"paper-literal / default relaxed: {times['paper'] / times['relaxed']:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--instance", default=DEFAULT_CITY)
    ap.add_argument("--size", default="full", choices=sorted(SIZES))
    ap.add_argument("--cases", default="city,sf,decay:0,decay:1,decay:2,paper:0")
    ap.add_argument("--methods", default="relaxed,baseline")
    ap.add_argument("--time-limit", type=float, default=600)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--areas", type=int, default=None)
    ap.add_argument("--paper-compare", action="store_true")
    ap.add_argument("--one-case", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--one-method", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one_case:
        print(json.dumps(run_one(args)))
        return
    if args.paper_compare:
        paper_compare(args.time_limit)
        return
    print(HEADER, flush=True)
    extra = (["--steps", str(args.steps)] if args.steps else []) + (["--areas", str(args.areas)] if args.areas else [])
    for case in args.cases.split(","):
        folder = {"city": args.instance, "sf": SF_CITY}.get(case)
        if folder and not os.path.isdir(folder):
            print(f"{case:10s} skipped: {folder} not found")
            continue
        for meth in args.methods.split(","):
            print(fmt(spawn(case, meth, args, extra)), flush=True)


if __name__ == "__main__":
    main()
