"""The in-run α bound (issue 19, :func:`pipeline.planning.optimized._alpha_bound`) on a
recorded stage 1, and the coverage master's pricing against ``dual_search.evaluate``.

``--stage1 FILE``: a pickle of stage 1's rounds, either bench_wmix's cache
(``{"rounds": [{"w": ...}, ...], "paths": [(site, arcs), ...]}``, e.g.
/tmp/wmix/city-170.pkl) or ``{"w_rounds": [...], "paths": [...]}`` (the arguments
``_alpha_bound`` got in a ``plan_optimized`` run, its last w_M last).  Prints one JSON
line per ``_alpha_bound`` history row and the bound (every value a U(α, w) evaluated
exactly), then (``--pricing N``) the seconds of N pricings at random α by
:meth:`~pipeline.planning.coverage_dual.CoverageMaster.price` and by ``evaluate``, and
whether they agree (bound, paths).  HiGHS on 1 thread; no assertions.

    python benchmarks/bench_alpha_bound.py --stage1 /tmp/wmix/city-170.pkl --seconds 30 --pricing 3
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main() -> None:
    from bench_planner import load_case, one_thread_highs

    from pipeline.planning import optimized
    from pipeline.planning.coverage_dual import CoverageMaster, recent_weights
    from pipeline.planning.dual_search import evaluate
    from pipeline.planning.lagrangian import capacity_value
    from pipeline.planning.network import build_network
    from pipeline.planning.relaxation import cut_horizon
    from pipeline.planning.start import start_sites

    ap = argparse.ArgumentParser()
    ap.add_argument("--stage1", required=True)
    ap.add_argument("--instance", default="/work/main/out/default")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--pricing", type=int, default=0)
    a = ap.parse_args()
    one_thread_highs()
    with open(a.stage1, "rb") as f:
        d = pickle.load(f)
    ws = list(d["w_rounds"]) if "w_rounds" in d else [r["w"] for r in d["rounds"]]
    paths = list(d["paths"])
    inst = load_case("city", instance_dir=a.instance, size="full")
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    master = SimpleNamespace(instance=cut, net=net, path_site=[p[0] for p in paths],
                             path_arcs=[p[1] for p in paths], duals=lambda _row_dual: SimpleNamespace(w=ws[-1]))
    st = optimized._State(t0=time.perf_counter(), budget=600.0, w_rounds=ws[:-1])
    bound = optimized._alpha_bound(master, SimpleNamespace(row_dual=np.zeros(1)), st,  # type: ignore[arg-type]
                                   a.seconds)
    for h in st.history:
        print(json.dumps(h, default=float), flush=True)
    print(json.dumps({"stage1": a.stage1, "rounds": len(ws), "paths": len(paths), "seconds": a.seconds,
                      "alpha_bound": bound, "load_1min": os.getloadavg()[0]}), flush=True)
    if a.pricing:
        cm = CoverageMaster(cut, net)
        w = recent_weights(cut, ws, 2)
        m, _ = capacity_value(cut, w, net.coverable())
        rng = np.random.default_rng(0)
        cm.price(m, m)  # build the pricer's tables once
        for _ in range(a.pricing):
            alpha = m * rng.random(m.shape)
            t0 = time.perf_counter()
            ev = evaluate(cm, alpha, w)
            t1 = time.perf_counter()
            pr = cm.price(alpha, m)
            t2 = time.perf_counter()
            same = all(np.array_equal(x, y) for (_, x), (_, y) in zip(ev.paths, pr.paths, strict=True))
            print(json.dumps({"evaluate_s": round(t1 - t0, 3), "price_s": round(t2 - t1, 3),
                              "bound_rel_diff": abs(pr.bound - ev.bound) / abs(ev.bound), "same_paths": same,
                              "load_1min": os.getloadavg()[0]}), flush=True)


if __name__ == "__main__":
    main()
