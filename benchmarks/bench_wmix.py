"""Which w makes U*(w) small (issue 19, :mod:`pipeline.planning.coverage_dual`).

Runs the path master's stage 1 (eq. 10, no stabilisation, ipm, HiGHS 1 thread) for
``--master-time`` seconds on one case and keeps, for EVERY round, the master's w_M (the
duals of the ``maxmin_eq9_10`` rows) and μ̄(a,k) at the round's x (eq. 9).  Then U*(w) =
min_α U(α, w) (:func:`~pipeline.planning.coverage_dual.alpha_for_weights`, a fresh
coverage master seeded with the path master's columns, ``--inner-time`` s each) for:

* ``last``: the last w_M;
* ``avg``: the average of the (normalised) w_M over the rounds;
* ``tight1`` / ``tight5``: uniform over the servable pairs with μ̄ ≤ (1 + 1 %/5 %)·t at
  the last LP solution (t its objective);
* ``inv5`` / ``inv10``: w ∝ 1/μ̄ over the worst 5 % / 10 % of servable pairs (last x);
* ``exp``: w ∝ exp(−(μ̄ − t)/τ), τ = 0.05·t, over all servable pairs;
* ``mix``: ½·avg + ½·tight1;
* ``last2`` / ``last3``: the average of the last two / three w_M; ``ewa``: Σ_i 2^i·w_M(i);
  ``round<i>``: the w_M of round i;
* ``sharp`` / ``flat``: the last w_M squared / square-rooted (renormalised);
  ``last_tight``: 0.9·last + 0.1·tight1.

Every figure is a U(α, w) evaluated exactly (a certified bound for the whole problem).
The master's rounds are cached under ``--cache`` so a re-run measures the candidates only.

    python benchmarks/bench_wmix.py --case city --master-time 170 --inner-time 45
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def master_rounds(cut, net, master_time: float, cache: str | None) -> dict:
    """The path master for ``master_time`` s: per round w_M, μ̄ at x, t; its columns."""
    from bench_coverage_dual import cached, stage1_master

    from pipeline.planning.flow_model import ROW_MAXMIN
    from pipeline.planning.relaxation import _column_generation

    if (hit := cached(cache)) is not None:
        return hit
    t0 = time.perf_counter()
    mst = stage1_master(cut, net)
    model = mst.model
    lo, hi = model.rows[ROW_MAXMIN]
    rows = model.A.tocsr()[lo:hi].tocsc()
    t_col = model.t_col
    solves: list = []
    solve = mst.solve

    def recording_solve(*a, **k):
        r = solve(*a, **k)
        if r.optimal and r.x is not None and r.row_dual is not None:
            x = np.array(r.x[: mst.n_base_cols])
            x_t = float(x[t_col])
            x[t_col] = 0.0
            solves.append({"w": mst.duals(r.row_dual).w, "mu_bar": rows @ x, "t": x_t,
                           "objective": float(r.objective)})
        return r

    mst.solve = recording_solve  # type: ignore[method-assign]
    hist: list = []
    _column_generation(mst, stage=1, deadline=t0 + master_time, gap_tol=1e-6, rc_tol=1e-9, history=hist,
                       best_bound=float("inf"))
    out = {"rounds": solves, "paths": list(zip(mst.path_site, mst.path_arcs, strict=True)),
           "U_master": min((h.get("bound", np.inf) for h in hist), default=np.inf),
           "seconds": time.perf_counter() - t0, "columns": mst.n_columns}
    if cache:
        with open(cache, "wb") as g:
            pickle.dump(out, g)
    return out


def candidates(cut, md: dict) -> dict[str, np.ndarray]:
    """The w's to try (module docstring), each normalised on the servable pairs."""
    from pipeline.planning.lagrangian import normalise_weights

    srv = cut.servable()
    srv_a, srv_k = np.nonzero(srv)
    last = md["rounds"][-1]
    mu, t = last["mu_bar"], max(last["t"], 1e-12)

    def on_pairs(v: np.ndarray) -> np.ndarray:
        w = np.zeros(srv.shape)
        w[srv_a, srv_k] = v
        return normalise_weights(cut, w)

    def worst_inv(share: float) -> np.ndarray:
        m = max(1, int(np.ceil(share * len(mu))))
        idx = np.argsort(mu, kind="stable")[:m]
        v = np.zeros(len(mu))
        v[idx] = 1.0 / np.maximum(mu[idx], 1e-3 * t)
        return on_pairs(v)

    avg = normalise_weights(cut, np.mean([normalise_weights(cut, r["w"]) for r in md["rounds"]], axis=0))
    tight1 = on_pairs((mu <= 1.01 * t).astype(float))
    return {
        "last": normalise_weights(cut, last["w"]),
        "avg": avg,
        "tight1": tight1,
        "tight5": on_pairs((mu <= 1.05 * t).astype(float)),
        "inv5": worst_inv(0.05),
        "inv10": worst_inv(0.10),
        "exp": on_pairs(np.exp(-(mu - t) / (0.05 * t))),
        "mix": normalise_weights(cut, 0.5 * avg + 0.5 * tight1),
        "last2": normalise_weights(cut, np.sum([normalise_weights(cut, r["w"]) for r in md["rounds"][-2:]], axis=0)),
        "last3": normalise_weights(cut, np.sum([normalise_weights(cut, r["w"]) for r in md["rounds"][-3:]], axis=0)),
        "ewa": normalise_weights(cut, np.sum([2.0 ** i * normalise_weights(cut, r["w"])
                                              for i, r in enumerate(md["rounds"])], axis=0)),
        "sharp": normalise_weights(cut, normalise_weights(cut, last["w"]) ** 2),
        "flat": normalise_weights(cut, np.sqrt(normalise_weights(cut, last["w"]))),
        "last_tight": normalise_weights(cut, 0.9 * normalise_weights(cut, last["w"]) + 0.1 * tight1),
        **{f"round{i + 1}": normalise_weights(cut, r["w"]) for i, r in enumerate(md["rounds"][:-1])},
    }


def main() -> None:
    from bench_bound import load
    from bench_planner import one_thread_highs

    from pipeline.planning.coverage_dual import alpha_for_weights
    from pipeline.planning.network import build_network
    from pipeline.planning.relaxation import cut_horizon
    from pipeline.planning.start import start_sites

    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="city")
    ap.add_argument("--master-time", type=float, default=170.0)
    ap.add_argument("--inner-time", type=float, default=45.0)
    ap.add_argument("--only", default=None, help="comma-separated candidate names")
    ap.add_argument("--instance", default="/work/main/out/default")
    ap.add_argument("--sf", default="/work/main/out/san-francisco")
    ap.add_argument("--cache", default="/tmp/wmix")
    a = ap.parse_args()
    one_thread_highs()
    inst = load(a.case, a.instance, a.sf)
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    os.makedirs(a.cache, exist_ok=True)
    cache = os.path.join(a.cache, f"{a.case.replace(':', '_')}-{a.master_time:g}.pkl")
    md = master_rounds(cut, net, a.master_time, cache)
    last = md["rounds"][-1]
    print(json.dumps({"case": a.case, "master_s": round(md["seconds"], 1), "master_rounds": len(md["rounds"]),
                      "master_values": [round(r["objective"], 5) for r in md["rounds"]], "U_master": md["U_master"],
                      "columns": md["columns"], "pairs": int(len(last["mu_bar"])),
                      "tight1": int((last["mu_bar"] <= 1.01 * last["t"]).sum()),
                      "tight5": int((last["mu_bar"] <= 1.05 * last["t"]).sum()),
                      "load_1min": os.getloadavg()[0]}), flush=True)
    cands = candidates(cut, md)
    names = a.only.split(",") if a.only else list(cands)
    for name in names:
        w = cands[name]
        res = alpha_for_weights(cut, net, w, paths=md["paths"], time_limit_s=a.inner_time)
        print(json.dumps({"w": name, "support": int((w > 0).sum()), "U_star_bound": res.bound,
                          "coverage_lp": res.lp_value, "rounds": res.rounds, "converged": res.converged,
                          "seconds": round(res.seconds, 1), "load_1min": os.getloadavg()[0],
                          "rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 2)}),
              flush=True)


if __name__ == "__main__":
    main()
