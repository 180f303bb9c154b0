"""Robustness sweep (issue 19): every strategy on seeded instances nobody tuned for.

    python benchmarks/sweep_robustness.py --suite edge            # seconds: the edge cases
    python benchmarks/sweep_robustness.py --suite small,medium --time-limit 30
    python benchmarks/sweep_robustness.py --suite paper --time-limit 60 --objectives leximin
    python benchmarks/sweep_robustness.py --suite paper --only waves140 --strategies optimized
    python benchmarks/sweep_robustness.py --list                  # the cases, no run

Each (case, strategy, objective) runs in its own child process (its own peak RSS),
HiGHS on 1 thread (every ``highspy.Highs`` of the child gets ``threads = 1``), through
:func:`pipeline.planning.run.run_strategies` as a build does.  Per run it checks:

* ``exception``: the run raised (type and message recorded);
* ``overrun``: planning wall > limit · 1.02 + 3 s (the child's wall around
  ``run_strategies``; process start and instance generation are outside it);
* ``schema``: the four planning tables fail ``schemas.validate`` (e.g. an infinite metric);
* ``nonfinite``: a metric is ±inf, or NaN where the instance does not explain it (NaN is
  allowed only for the objective and percentiles when no pair is servable, and for the
  mission/recharge means when there is none); no bound without ``bound_reason``;
* ``bound<obj``: a finite bound below eq. (10)'s value (1e-6 relative);
* ``checker``: tests/plan_checker.py (independent of ``pipeline``) finds a violation;
* ``plan-zero``: a pair with N > 0 left at μ̄ = 0 although the plan covers a zone with
  T > 0 for it at a step of its window with vehicles (the allocation could serve it):
  a defect for ``leximin`` and ``alpha-fair``, and for ``paper`` when the objective is 0
  and every servable pair could be served by the plan;
* ``zero-avoidable`` (parent, per case and objective): objective 0 while another strategy
  (or ``exact``) reached > 0 on the same instance: 0 was avoidable.  Objective 0 is called
  *unavoidable* when a valid bound (exact's) is 0, else *unknown*.

Prints one JSON line per run (``--jsonl FILE`` keeps them) and a Markdown table at the end.
No assertions: a finding is a row whose ``problems`` column is not empty.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))

STRATEGIES_ALL = ("exact", "relaxed", "baseline", "optimized", "stay")
#: the strategies that optimise the flights: objective 0 where another plan reaches > 0 is their defect
#: (baseline and stay are fixed rules: for them it is a note)
OPTIMISERS = ("exact", "relaxed", "optimized")
OBJECTIVES_ALL = ("leximin", "paper", "alpha-fair")
#: NaN allowed for these metrics when no pair is servable / no mission / no recharge
NAN_IF_NO_SERVABLE = {"min_avg_per_vehicle_mbps", "mubar_p01_mbps", "mubar_p05_mbps", "mubar_p10_mbps",
                      "mubar_p50_mbps"}
NAN_IF_NO_MISSION = {"mission_mean_steps"}
NAN_IF_NO_RECHARGE = {"mean_recharge_units"}


# ---------------------------------------------------------------------------------------
# the cases
# ---------------------------------------------------------------------------------------
def _small(seed: int, **kw: Any):
    from pipeline.planning.random_instance import random_instance

    args: dict[str, Any] = dict(n_areas=6, n_zones=5, n_sites=2, steps=10, drones=2, battery_steps=4,
                                window_steps=3, seed=seed, spacing_m=700)
    args.update(kw)
    return random_instance(**args)


def _replace(inst, **kw: Any):
    from pipeline.planning.instance import Instance

    args = dict(T_mbps=inst.T_mbps, N=inst.N, is_recharge=inst.is_recharge, links=inst.links,
                drones=inst.drones, battery_steps=inst.battery_steps, window_steps=inst.window_steps,
                zone_xy_m=inst.zone_xy_m)
    args.update(kw)
    return Instance(**args)


def _no_vehicles():
    inst = _small(0)
    return _replace(inst, N=inst.N * 0.0)


def _unreachable_service():
    """Vehicles everywhere, but T > 0 only at zones no UAV can cover and come back from (B = 2:
    only the sites are usable, and T is 0 at the sites)."""
    inst = _small(1, battery_steps=2)
    T = inst.T_mbps.copy()
    T[:, inst.is_recharge] = 0.0
    return _replace(inst, T_mbps=T)


def _late_small(first: int, **kw: Any):
    inst = _small(4, **kw)
    N = inst.N.copy()
    N[:, :first] = 0.0
    return _replace(inst, N=N)


def _waves(seed: int, first_step: int, **kw: Any):
    from pipeline.planning.random_instance import evacuation_waves

    return evacuation_waves(seed=seed, first_step=first_step, **kw)


def _paper_literal(d):
    from pipeline.coverage import radio

    return radio.distance_throughput(radio.preset("paper-literal"), h_bs_m=50.0)(d)


#: sizes of the medium waves (evacuation_waves keywords)
MEDIUM = dict(n_areas=120, n_zones=25, n_sites=3, battery_steps=10, window_steps=10)
#: a dense radio for evacuation_waves (the default is sparse: 0.7 km decay, 1.2 km cutoff)
DENSE = dict(decay_m=1500.0, cutoff_m=3000.0)

#: case name -> (suite, builder, strategies, note)
CASES: dict[str, tuple[str, Callable[[], Any], tuple[str, ...], str]] = {
    "nosrv-N0": ("edge", _no_vehicles, STRATEGIES_ALL, "no vehicle at all"),
    "nosrv-unreach": ("edge", _unreachable_service, STRATEGIES_ALL, "vehicles, T>0 only at unusable zones"),
    "fleet1": ("edge", lambda: _small(1, drones=1), STRATEGIES_ALL, "D = 1"),
    "B>K": ("edge", lambda: _small(2, battery_steps=15), STRATEGIES_ALL, "B = 15 > K = 10"),
    "K<H": ("edge", lambda: _small(3, window_steps=12), STRATEGIES_ALL, "H = 12 > K = 10"),
    "K1": ("edge", lambda: _small(5, steps=1, window_steps=1), STRATEGIES_ALL, "one step"),
    "H1": ("edge", lambda: _small(6, window_steps=1), STRATEGIES_ALL, "H = 1"),
    "Z1": ("edge", lambda: _small(7, n_zones=1, n_sites=1), STRATEGIES_ALL, "one zone, no link"),
    "late8": ("edge", lambda: _late_small(8), STRATEGIES_ALL, "no vehicle before step 8 of 10"),
    "D>Z": ("edge", lambda: _small(8, drones=9), STRATEGIES_ALL, "9 UAVs, 5 zones"),
    "small-decay:0": ("small", lambda: _small(10, steps=12, drones=3), STRATEGIES_ALL, "decay radio"),
    "small-flat:1": ("small", lambda: _small(11, steps=12, drones=3, radio=_paper_literal), STRATEGIES_ALL,
                     "paper-literal radio"),
    "small-waves:2": ("small", lambda: _waves(2, 4, n_areas=20, n_zones=9, n_sites=2, steps=16, drones=3,
                                              battery_steps=6, window_steps=4), STRATEGIES_ALL, "waves from step 4"),
    "med-waves:0/0": ("medium", lambda: _waves(0, 0, steps=30, drones=5, **MEDIUM),
                      STRATEGIES_ALL[1:], "K=30 D=5 sparse"),
    "med-waves:1/10": ("medium", lambda: _waves(1, 10, steps=60, drones=5, **MEDIUM),
                       STRATEGIES_ALL[1:], "K=60 D=5 first 10 sparse"),
    "med-dense:2/20": ("medium", lambda: _waves(2, 20, steps=60, drones=20, **MEDIUM, **DENSE),
                       STRATEGIES_ALL[1:], "K=60 D=20 first 20 dense"),
    "med-late:3/25": ("medium", lambda: _waves(3, 25, steps=30, drones=5, **MEDIUM),
                      STRATEGIES_ALL[1:], "K=30 D=5 first 25 of 30"),
    "waves0": ("paper", lambda: _waves(0, 0), STRATEGIES_ALL[1:], "paper size, sparse"),
    "waves60": ("paper", lambda: _waves(1, 60), STRATEGIES_ALL[1:], "paper size, first 60"),
    "waves100": ("paper", lambda: _waves(2, 100), STRATEGIES_ALL[1:], "paper size, first 100"),
    "waves140": ("paper", lambda: _waves(3, 140), STRATEGIES_ALL[1:], "paper size, first 140 of 150"),
    "dense60-D50": ("paper", lambda: _waves(4, 60, drones=50, **DENSE), STRATEGIES_ALL[1:],
                    "paper size, dense, D=50"),
    "waves0-D5-K60": ("paper", lambda: _waves(5, 0, drones=5, steps=60), STRATEGIES_ALL[1:],
                      "paper areas, D=5, K=60"),
}


# ---------------------------------------------------------------------------------------
# one run (child)
# ---------------------------------------------------------------------------------------
def _one_thread_highs() -> None:
    """Every ``highspy.Highs`` made from now on runs on 1 thread (the machine is shared)."""
    import highspy

    base = highspy.Highs

    class OneThread(base):  # type: ignore[misc, valid-type]
        def __init__(self, *a: Any, **kw: Any) -> None:
            super().__init__(*a, **kw)
            self.setOptionValue("threads", 1)

    highspy.Highs = OneThread


def plan_reachable(inst, plan):
    """bool (A, K): N(a,k) > 0 and some h of its window with N(a,h) > 0 has a zone z covered
    by the plan at h with T(a,z) > 0 (the allocation could give the pair μ̄ > 0)."""

    from pipeline.planning.instance import window_counts

    covered = plan.coverage_count(inst.n_zones) > 0  # (K, Z)
    can = (inst.T_mbps > 0).astype(float) @ covered.T.astype(float) > 0  # (A, K): served at h if shared
    ok_h = can & (inst.N > 0)
    return (window_counts(ok_h.astype(float), inst.window_steps) > 0) & (inst.N > 0)


def _metric_problems(inst, vals: dict[str, float], plan, figures: dict) -> list[str]:
    import numpy as np

    from pipeline.planning.instance import RECHARGE

    out = []
    none_servable = not inst.servable().any()
    no_mission = bool((plan.action == RECHARGE).all())
    no_recharge = not bool((plan.action == RECHARGE).any())
    for k, v in vals.items():
        if np.isinf(v):
            out.append(f"nonfinite: {k}={v}")
        elif np.isnan(v):
            ok = ((k in NAN_IF_NO_SERVABLE and none_servable) or (k in NAN_IF_NO_MISSION and no_mission)
                  or (k in NAN_IF_NO_RECHARGE and no_recharge) or (k == "jain_index" and not inst.N.any())
                  or (k == "jain_index_per_vehicle" and not inst.N.any()))
            if not ok:
                out.append(f"nonfinite: {k}=nan")
    if "upper_bound" not in vals and not figures.get("bound_reason"):
        out.append("nonfinite: no bound and no bound_reason")
    return out


def _zero_problems(inst, objective: str, plan, alloc, value: float) -> tuple[list[str], int]:
    import numpy as np

    mubar = inst.mubar_mbps(alloc.throughput_mbps(inst))
    reach = plan_reachable(inst, plan)
    zero = reach & ~(mubar > 0)
    n_zero = int(np.count_nonzero(zero))
    servable = inst.servable()
    out = []
    if n_zero and objective in ("leximin", "alpha-fair"):
        a, k = np.argwhere(zero)[0]
        out.append(f"plan-zero: {n_zero} pairs the plan can serve left at 0 (first a={a} k={k})")
    elif objective == "paper" and value == 0 and servable.any() and not (servable & ~reach).any():
        out.append(f"plan-zero: objective 0 though the plan can serve every servable pair ({n_zero} at 0)")
    return out, n_zero


def run_one(case: str, strategy: str, objective: str, limit_s: float) -> dict[str, Any]:
    _one_thread_highs()
    import numpy as np
    from instances import checker_problems

    from pipeline.errors import UavcoverError
    from pipeline.planning.objectives import Objective
    from pipeline.planning.run import run_strategies
    from schemas.validate import validate

    row: dict[str, Any] = {"case": case, "strategy": strategy, "objective": objective, "limit_s": limit_s,
                           "problems": []}
    try:
        inst = CASES[case][1]()
    except UavcoverError as exc:
        row.update(rejected=f"{type(exc).__name__}: {exc}", wall_s=0.0)
        return row
    row.update(A=inst.n_areas, Z=inst.n_zones, K=inst.steps, D=inst.drones, B=inst.battery_steps,
               H=inst.window_steps, servable=int(inst.servable().sum()))
    t0 = time.perf_counter()
    try:
        res = run_strategies(inst, [strategy], objective=Objective(objective, 1.0), time_limit_s=limit_s)
    except Exception as exc:  # noqa: BLE001 - the finding is the exception
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        row["problems"].append(f"exception: {type(exc).__name__}: {str(exc)[:300]}")
        row["rss_gb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)
        return row
    wall = time.perf_counter() - t0
    row["wall_s"] = round(wall, 1)
    row["rss_gb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)
    if wall > limit_s * 1.02 + 3.0:
        row["problems"].append(f"overrun: {wall:.1f} s for {limit_s:.0f} s")
    for name in ("plans", "allocation", "service", "metrics"):
        try:
            validate(name, getattr(res, name))
        except UavcoverError as exc:
            row["problems"].append(f"schema: {exc}")
    vals = dict(zip(res.metrics["metric"].astype(str), res.metrics["value"].astype(float)))
    fig = res.figures[strategy]
    out = res.outcomes[0]
    value = vals.get("min_avg_per_vehicle_mbps", float("nan"))
    bound = vals.get("upper_bound", float("nan"))
    row.update(value=value, bound=bound, gap=vals.get("gap", float("nan")), bound_reason=fig.get("bound_reason", ""),
               p10=vals.get("mubar_p10_mbps"), levels=vals.get("leximin_levels"),
               status=out.report.get("status"),
               phases={k: round(float(v), 1) for k, v in {
                   **(out.report.get("seconds") or {}),
                   **{k: out.report[k] for k in ("lp_seconds", "rounding_seconds", "flights_seconds", "milp_seconds")
                      if isinstance(out.report.get(k), int | float)}}.items()},
               allocation_s=round(float(out.report.get("allocation", {}).get("seconds", float("nan"))), 1),
               allocation_status=out.report.get("allocation", {}).get("status"))
    row["problems"] += _metric_problems(inst, vals, out.plan, fig)
    if np.isfinite(bound) and np.isfinite(value) and bound < value * (1 - 1e-6) - 1e-9:
        row["problems"].append(f"bound<obj: {bound} < {value}")
    extra = {k: vals[k] for k in ("upper_bound", "gap", "solve_seconds", "rounding_repairs") if k in vals}
    bad = checker_problems(inst, out.plan, out.allocation, strategy, extra=extra)
    row["checker_ok"] = not bad
    row["problems"] += [f"checker: {b}" for b in bad[:5]]
    zp, n_zero = _zero_problems(inst, objective, out.plan, out.allocation, value)
    row["plan_zero_pairs"] = n_zero
    row["problems"] += zp
    return row


# ---------------------------------------------------------------------------------------
# the sweep (parent)
# ---------------------------------------------------------------------------------------
def _child(runs: list[tuple[str, str, str]], limit_s: float) -> list[dict[str, Any]]:
    """Run ``runs`` (case, strategy, objective) in one child process, in order: one run per
    child unless ``--per-case`` (then ``rss_gb`` is the child's peak so far)."""
    spec = ";".join("|".join(r) for r in runs)
    cmd = [sys.executable, os.path.abspath(__file__), "--child", spec, "--time-limit", str(limit_s)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    proc_s = time.perf_counter() - t0
    rows = [json.loads(ln) for ln in out.stdout.splitlines() if ln.startswith("{")]
    for row in rows:
        row["process_s"] = round(proc_s, 1) if len(runs) == 1 else None
    if out.returncode or len(rows) < len(runs):
        tail = (out.stderr.strip().splitlines() or ["(no stderr)"])[-1]
        for case, strategy, objective in runs[len(rows):]:
            rows.append({"case": case, "strategy": strategy, "objective": objective, "limit_s": limit_s,
                         "process_s": round(proc_s, 1),
                         "problems": [f"exception: child exit {out.returncode}: {tail}"]})
    return rows


def _cross_check(rows: list[dict[str, Any]]) -> None:
    """``zero-avoidable`` / the ``zero`` column: objective 0 judged against the other strategies."""
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault((r["case"], r["objective"]), []).append(r)
    for group in by.values():
        best = max((r.get("value", float("nan")) for r in group if r.get("value") == r.get("value")), default=0.0)
        exact = next((r for r in group if r["strategy"] == "exact" and "value" in r), None)
        for r in group:
            if r.get("value") != 0.0:
                continue
            if best > 0 and r["strategy"] in OPTIMISERS:
                r["zero"] = "avoidable"
                r["problems"].append(f"zero-avoidable: objective 0, another strategy reached {best:.4g}")
            elif best > 0:
                r["zero"] = f"avoidable (a fixed rule; another strategy reached {best:.4g})"
            elif exact is not None and exact.get("bound") == 0.0:
                r["zero"] = "unavoidable (exact bound 0)"
            else:
                r["zero"] = "unknown"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if v != v else f"{v:.4g}"
    return "" if v is None else str(v)


def print_table(rows: list[dict[str, Any]]) -> None:
    cols = ("case", "strategy", "objective", "limit_s", "wall_s", "rss_gb", "value", "bound", "gap",
            "checker_ok", "problems")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        cells = []
        for c in cols:
            if c == "problems":
                probs = list(r.get("problems", []))
                if r.get("rejected"):
                    probs = [f"rejected: {r['rejected']}"] + probs
                if r.get("zero") and r["zero"] != "avoidable":
                    probs.append(f"0 {r['zero']}")
                cells.append("; ".join(p.replace("|", "/") for p in probs) or "ok")
            else:
                cells.append(_fmt(r.get(c)))
        print("| " + " | ".join(cells) + " |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="edge", help="comma list of edge,small,medium,paper")
    p.add_argument("--only", default="", help="comma list of case names (overrides --suite)")
    p.add_argument("--strategies", default=",".join(STRATEGIES_ALL))
    p.add_argument("--objectives", default=",".join(OBJECTIVES_ALL))
    p.add_argument("--time-limit", type=float, default=30.0)
    p.add_argument("--jsonl", default="", help="append every run's JSON line to this file")
    p.add_argument("--per-case", action="store_true", help="one child per case (cheap cases: saves imports)")
    p.add_argument("--list", action="store_true")
    p.add_argument("--child", default="")
    args = p.parse_args()
    if args.child:
        for run in args.child.split(";"):
            case, strategy, objective = run.split("|")
            print(json.dumps(run_one(case, strategy, objective, args.time_limit), default=float), flush=True)
        return
    names = args.only.split(",") if args.only else [n for n, c in CASES.items() if c[0] in args.suite.split(",")]
    if args.list:
        for n in names:
            print(n, CASES[n][0], CASES[n][3])
        return
    want_s, want_o = args.strategies.split(","), args.objectives.split(",")
    rows: list[dict[str, Any]] = []
    for case in names:
        runs = [(case, s, o) for o in want_o for s in CASES[case][2] if s in want_s]
        batches = [runs] if args.per_case else [[r] for r in runs]
        for batch in batches:
            for row in _child(batch, args.time_limit):
                rows.append(row)
                print(json.dumps(row, default=float), flush=True)
                if args.jsonl:
                    with open(args.jsonl, "a") as f:
                        f.write(json.dumps(row, default=float) + "\n")
    _cross_check(rows)
    print_table(rows)


if __name__ == "__main__":
    main()
