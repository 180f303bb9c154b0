"""How much flying adds: every strategy of a published build against ``stay`` (issue 18).

Reads a published build (``uavcover build`` or ``uavcover plan``: its ``service``,
``metrics``, ``vehicles``, ``throughput``, ``zones``, ``zone_links`` tables and the
manifest) and prints, per strategy:

- S_m, the sum of the m smallest μ̄(a,k) over the servable (a,k) pairs (the contract's
  rule, every pair once, unweighted), for the worst 1 %, 10 %, 25 %, 50 % of pairs
  (m = ⌈q·n⌉), and its ratio to ``stay``'s S_m (> 1: the strategy's worst pairs are
  better served than by a fleet that never leaves its sites);
- eq. (10) (``min_avg_per_vehicle_mbps``), the vehicle-weighted p10 / p50 of μ̄
  (``mubar_p10_mbps``, ``mubar_p50_mbps``), ``fleet_idle_busy_steps``, Jain's indices,
  ``leximin_levels``;
- the leximin order of every pair of strategies: ``A > B`` when A's sorted μ̄ vector is
  lexicographically larger (the first rank where they differ by more than 1e-6
  relative, and the two values there).

    .venv/bin/python benchmarks/compare_strategies.py out/default
    .venv/bin/python benchmarks/compare_strategies.py out/default out/san-francisco --json
    .venv/bin/python benchmarks/compare_strategies.py out/default --with /tmp/default-paper

``--with`` adds the strategies of other builds of the *same* instance (e.g. a
``uavcover plan ... --objective paper`` re-plan), named ``strategy@objective``, to every
comparison (the instances must have the same servable pairs: checked).

Figures only (no assertions).  A build without ``stay`` prints no ratios.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WORST = (0.01, 0.10, 0.25, 0.50)
METRICS = ("min_avg_per_vehicle_mbps", "mubar_p10_mbps", "mubar_p50_mbps", "fleet_idle_busy_steps",
           "jain_index", "jain_index_per_vehicle", "leximin_levels", "solve_seconds")


def smallest_sums(sorted_values: np.ndarray, qs=WORST) -> dict[str, float]:
    """S_m for m = ⌈q·n⌉ of each q (values sorted ascending)."""
    n = len(sorted_values)
    return {f"S_worst_{round(q * 100)}pct": float(sorted_values[: max(1, math.ceil(q * n))].sum()) for q in qs}


def leximin_order(x: np.ndarray, y: np.ndarray, rel_tol: float = 1e-6) -> tuple[int, int | None]:
    """(+1 / −1 / 0, first differing rank) of sorted x against sorted y."""
    diff = np.abs(x - y) > rel_tol * np.maximum(1.0, np.maximum(np.abs(x), np.abs(y)))
    if not diff.any():
        return 0, None
    i = int(np.argmax(diff))
    return (1 if x[i] > y[i] else -1), i


def _read(folder: Path):
    """(build tables, Instance) of a published build."""
    from pipeline.dataset.read import read_build
    from pipeline.planning.instance import Instance

    build = read_build(folder)
    p = build["manifest"]["parameters"]
    inst = Instance.from_tables(build["zones"], build["zone_links"], build["throughput"], build["vehicles"],
                                drones=p["drones"], battery_steps=p["battery_steps"], window_steps=p["window_steps"],
                                n_areas=len(build["areas"]), steps=p["steps"])
    return build, inst


def _strategies(build: dict, inst, srv: np.ndarray, suffix: str = "") -> tuple[dict, dict]:
    """Per strategy of one build: its sorted μ̄ vector over ``srv`` and its row of figures."""
    sv, mt = build["service"], build["metrics"]
    vectors, rows = {}, {}
    for s in sorted(set(sv["strategy"].astype(str))):
        g = sv[sv["strategy"].astype(str) == s]
        mub = np.zeros((inst.n_areas, inst.steps))
        mub[g["area_id"].to_numpy(int), g["step"].to_numpy(int)] = g["per_vehicle_avg_mbps"].to_numpy(
            dtype=float, na_value=0.0)
        vec = np.sort(mub[srv])
        m = mt[mt["strategy"].astype(str) == s]
        vals = dict(zip(m["metric"].astype(str), m["value"].astype(float), strict=True))
        vectors[s + suffix] = vec
        rows[s + suffix] = {**smallest_sums(vec), **{k: vals.get(k) for k in METRICS}}
    return vectors, rows


def compare_build(folder: Path, others: tuple[Path, ...] = ()) -> dict:
    build, inst = _read(folder)
    srv = inst.servable()
    out: dict = {"build": str(folder), "objective": build["manifest"]["parameters"].get("objective"),
                 "servable_pairs": int(srv.sum()), "strategies": {}}
    vectors, out["strategies"] = _strategies(build, inst, srv)
    for other in others:
        ob, oi = _read(other)
        if oi.servable().shape != srv.shape or not np.array_equal(oi.servable(), srv):
            raise SystemExit(f"{other}: not the same instance as {folder} (its servable (a,k) pairs differ)")
        v, r = _strategies(ob, oi, srv, suffix="@" + str(ob["manifest"]["parameters"].get("objective")))
        vectors.update(v)
        out["strategies"].update(r)
    if "stay" in vectors:
        ref = out["strategies"]["stay"]
        for row in out["strategies"].values():
            for key in [k for k in row if k.startswith("S_worst_")]:
                row[key.replace("S_", "ratio_vs_stay_")] = row[key] / ref[key] if ref[key] > 0 else float("nan")
    order = []
    names = sorted(vectors)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            sign, rank = leximin_order(vectors[a], vectors[b])
            rel = "=" if sign == 0 else (">" if sign > 0 else "<")
            order.append({"a": a, "b": b, "order": rel, "rank": rank,
                          "values": None if rank is None else [float(vectors[a][rank]), float(vectors[b][rank])]})
    out["leximin_order"] = order
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    return f"{v:.4g}"


def print_build(res: dict) -> None:
    print(f"\n== {res['build']} (objective {res['objective']}, {res['servable_pairs']} servable pairs)")
    rows = res["strategies"]
    cols = sorted({k for r in rows.values() for k in r}, key=lambda k: (not k.startswith("ratio"), k))
    print("strategy".ljust(16) + "".join(c[:22].rjust(24) for c in cols))
    for s, r in rows.items():
        print(s.ljust(16) + "".join(_fmt(r.get(c)).rjust(24) for c in cols))
    for o in res["leximin_order"]:
        where = "" if o["rank"] is None else f" (rank {o['rank']}: {_fmt(o['values'][0])} vs {_fmt(o['values'][1])})"
        print(f"leximin: {o['a']} {o['order']} {o['b']}{where}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("builds", nargs="+", type=Path, help="published build folders, e.g. out/default")
    ap.add_argument("--json", action="store_true", help="one JSON line per build")
    ap.add_argument("--with", dest="others", action="append", type=Path, default=[],
                    help="another build of the same instance whose strategies join the comparison, "
                         "e.g. --with /tmp/default-paper")
    args = ap.parse_args(argv)
    for b in args.builds:
        res = compare_build(b, tuple(args.others))
        print(json.dumps(res, default=float)) if args.json else print_build(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
