"""Integer plans near the restricted master's LP (issue 19, session 6): save a master
state once, then compare integer-plan methods against it.

    python benchmarks/bench_primal.py save --instance /work/main/out/default --seconds 250 --out /tmp/primal2/city.npz
    python benchmarks/bench_primal.py measure --state /tmp/primal2/city.npz --methods paper,pool-milp,dive,top

``save`` runs stage 1 (eq. 10) of ``optimized``'s column generation (share_pool="auto",
the greedy fleet columns each round) for ``--seconds`` and dumps the master's path
columns (path_arcs, path_site), the pool's open shares and the LP's λ.  ``measure``
rebuilds the master (build_master + add_paths + the same open shares), solves its LP once
and scores each method's plan by :class:`~pipeline.planning.local_search.PlanScorer`
(eq. 10 of the plan's own allocation LP).  HiGHS on one thread.  Prints JSON lines.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _load(case: str, instance_dir: str):
    """``city`` (from ``instance_dir``) or ``waves:<seed>`` / ``waves60:<seed>``
    (:func:`~pipeline.planning.random_instance.evacuation_waves`)."""
    from bench_planner import load_case

    from pipeline.planning.random_instance import evacuation_waves

    if case.startswith("waves"):
        kind, seed = case.split(":")
        return evacuation_waves(seed=int(seed), first_step=60 if kind == "waves60" else 0)
    return load_case(case, instance_dir=instance_dir, size="full")


def _setup(instance_dir: str, share_pool="auto", case: str = "city"):
    from bench_planner import one_thread_highs

    from pipeline.planning.network import build_network
    from pipeline.planning.relaxation import build_master, cut_horizon
    from pipeline.planning.start import start_sites

    one_thread_highs()
    inst = _load(case, instance_dir)
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    master, first = build_master(cut, net, "path", share_pool=share_pool)
    master.h.setOptionValue("threads", 1)
    return inst, cut, net, master, first


def save(args) -> None:
    from pipeline.planning.optimized import _column_generation, _State

    t0 = time.perf_counter()
    _, _, _, master, _ = _setup(args.instance, case=args.case)
    st = _State(t0=t0, budget=args.seconds)
    master.use_solver("auto")
    r, bound, conv = _column_generation(master, st, stage=1, deadline=t0 + args.seconds, rc_tol=1e-9,
                                        best_bound=float("inf"))
    lam = master.path_flows(r.x)
    np.savez_compressed(
        args.out, path_arcs=np.asarray(master.path_arcs), path_site=np.asarray(master.path_site),
        lam=lam, lp_value=float(r.objective), bound=bound,
        pool_open=master.pool.open if master.pool is not None else np.zeros(0, bool),
    )
    print(json.dumps({"saved": args.out, "paths": len(master.path_arcs), "lp_value": float(r.objective),
                      "bound": bound, "converged": conv, "seconds": time.perf_counter() - t0,
                      "rounds": len(st.history)}))


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("save")
    s.add_argument("--instance", default="/work/main/out/default")
    s.add_argument("--case", default="city")
    s.add_argument("--seconds", type=float, default=250.0)
    s.add_argument("--out", default="/tmp/primal2/city.npz")
    m = sub.add_parser("measure")
    m.add_argument("--instance", default="/work/main/out/default")
    m.add_argument("--case", default="city")
    m.add_argument("--state", default="/tmp/primal2/city.npz")
    m.add_argument("--methods", default="paper")
    m.add_argument("--seconds", type=float, default=120.0)
    m.add_argument("--save-arcs", default="", help="a folder: each method's arcs as METHOD.npy")
    args = ap.parse_args()
    if args.cmd == "save":
        save(args)
    else:
        measure(args)


def _rebuild(args):
    t0 = time.perf_counter()
    z = np.load(args.state)
    inst, cut, net, master, first_paths = _setup(args.instance, case=args.case)
    master.add_paths([(int(s), np.asarray(a)) for s, a in zip(z["path_site"], z["path_arcs"], strict=True)])
    if len(z["pool_open"]):
        master.add_shares(np.flatnonzero(z["pool_open"]))
    master.use_solver("auto")
    r = master.solve(None)
    info = {"paths": len(master.path_arcs), "lp_value": float(r.objective), "saved_lp": float(z["lp_value"]),
            "lp_seconds": r.solve_seconds, "rebuild_seconds": time.perf_counter() - t0,
            "shares_open": int(master.pool.n_open) if master.pool is not None else -1}
    print(json.dumps({"rebuild": info}), flush=True)
    first = np.asarray([a for _, a in first_paths])
    return inst, cut, net, master, r, first


def measure(args) -> None:
    from pipeline.planning import primal
    from pipeline.planning.local_search import PlanScorer
    from pipeline.planning.optimized import _fallback_plan

    inst, cut, net, master, r, first = _rebuild(args)
    lp_value = float(r.objective)
    lam = master.path_flows(r.x)
    scorer = PlanScorer(cut, net, secondary="leximin", threads=1)
    for method in args.methods.split(","):
        t = time.perf_counter()
        extra: dict = {}
        if method == "paper":
            arcs, _ = _fallback_plan(master, r, first)
        elif method == "top":
            arcs = primal.arcs_from_counts(master, primal.largest_remainder(master, lam))
        elif method.startswith("dive"):
            parts = method.split("-")[1:]  # dive[-site][-ipm|-warm][-batchN][-probeN][-priceN]
            kw = {"per_site": "site" in parts,
                  "solver": "auto" if "ipm" in parts else "warm" if "warm" in parts else "simplex"}
            for p in parts:
                if p.startswith("lps"):
                    kw["max_lps"] = int(p[3:])
                if p.startswith("tol"):
                    kw["ipm_tol"] = float("1e-" + p[3:])
                if p.startswith("batch"):
                    kw["batch"] = int(p[5:])
                if p.startswith("probe"):
                    kw["probe"] = int(p[5:])
                if p.startswith("price"):
                    kw["price_rounds"] = int(p[5:])
            res = primal.dive(master, lam, time_limit_s=args.seconds, **kw)
            extra["dive_lp"] = res.lp_value
            arcs = res.arcs
            extra.update(res.info)
        elif method == "pool-milp":
            from pipeline.planning.optimized import RestrictedMILP
            start = primal.largest_remainder(master, lam)
            rm = RestrictedMILP(master, threads=1, verbose=False).solve(args.seconds, start=start)
            extra = {"status": rm.status, "objective": rm.objective, "dual_bound": rm.dual_bound}
            arcs = None if rm.x is None else primal.arcs_from_counts(
                master, np.rint(rm.x[np.asarray(master.path_cols)]).astype(np.int64))
        else:
            raise SystemExit(f"unknown method {method}")
        seconds = time.perf_counter() - t
        if args.save_arcs and arcs is not None:
            np.save(os.path.join(args.save_arcs, f"{method}.npy"), arcs)
        sc = scorer.score(arcs, time_limit_s=300.0) if arcs is not None else None
        out = {"method": method, "seconds": round(seconds, 1), "value": None if sc is None else sc.t,
               "zeros": None if sc is None else sc.zeros, "ratio_to_lp": None if sc is None else sc.t / lp_value,
               "score_seconds": None if sc is None else round(sc.seconds, 1), "load": os.getloadavg()[0], **extra}
        print(json.dumps(out, default=float), flush=True)


if __name__ == "__main__":
    main()
