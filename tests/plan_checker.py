"""An independent checker of a dataset's plans, allocation, service and metrics.

It reads contract tables only (pandas DataFrames, or the Parquet files of a published
build) and re-derives everything from the contract's "Semantics every checker may rely
on" (``shared/CONTRACT.md``): it imports nothing from ``pipeline``, so a planner bug and
a checker bug cannot hide each other.

:func:`check_dataset_plans` returns a list of violations, one line each, beginning with
the table and a short name of the kind of violation (``teleport``, ``battery below 0``,
``recharge off-site``, ``travel over a non-link``, ``over-allocation``, ``wrong metric``,
...); an empty list means the tables are valid.
"""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path

import numpy as np
import pandas as pd

ACTIONS = {"cover", "travel", "recharge"}
#: at most this many messages per kind of violation (then one "... more" line)
MAX_PER_KIND = 20
RTOL = 1e-6


def _close(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Elementwise a ≈ b with relative tolerance 1e-6 (NaN matches NaN)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    both_nan = np.isnan(a) & np.isnan(b)
    scale = np.maximum(np.abs(a), np.abs(b))
    ok = np.abs(a - b) <= RTOL * scale + 1e-9
    return both_nan | ok


class _Report:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.counts: dict[str, int] = {}

    def add(self, kind: str, text: str) -> None:
        n = self.counts.get(kind, 0)
        self.counts[kind] = n + 1
        if n < MAX_PER_KIND:
            self.lines.append(f"{kind}: {text}")

    def result(self) -> list[str]:
        out = list(self.lines)
        for kind, n in sorted(self.counts.items()):
            if n > MAX_PER_KIND:
                out.append(f"{kind}: ... and {n - MAX_PER_KIND} more")
        return out


def earliest_reach(n_zones: int, zone_links: pd.DataFrame, recharge: np.ndarray) -> np.ndarray:
    """e(z): fewest zone links from any recharge site to z, by breadth-first search.

    float (Z,), ``inf`` where z cannot be reached.
    """
    succ: list[list[int]] = [[] for _ in range(n_zones)]
    for a, b in zip(zone_links["from_zone"].to_numpy(), zone_links["to_zone"].to_numpy()):
        if a != b:
            succ[int(a)].append(int(b))
    e = np.full(n_zones, np.inf)
    queue: deque[int] = deque()
    for z in np.flatnonzero(recharge):
        e[z] = 0
        queue.append(int(z))
    while queue:
        z = queue.popleft()
        for y in succ[z]:
            if e[y] == np.inf:
                e[y] = e[z] + 1
                queue.append(y)
    return e


def servable_pairs(
    T: np.ndarray, N: np.ndarray, e: np.ndarray, battery_steps: int, window_steps: int
) -> np.ndarray:
    """bool (A, K): N(a,k) > 0 and some h of [k-H+1, k] with N(a,h) > 0 has a usable z,
    T(a,z) > 0, e(z) <= h (usable: 2·e(z) + 1 <= B).  Computed by explicit windows."""
    A, K = N.shape
    usable = np.isfinite(e) & (2 * e + 1 <= battery_steps)
    out = np.zeros((A, K), dtype=bool)
    for a in range(A):
        zs = usable & (T[a] > 0)
        first = e[zs].min() if zs.any() else np.inf
        ok_h = (N[a] > 0) & (np.arange(K) >= first)
        for k in range(K):
            if N[a, k] > 0 and ok_h[max(0, k - window_steps + 1) : k + 1].any():
                out[a, k] = True
    return out


def _dense_tables(zones, throughput, vehicles):
    Z = int(zones["zone_id"].max()) + 1 if len(zones) else 0
    recharge = np.zeros(Z, dtype=bool)
    recharge[zones["zone_id"].to_numpy(dtype=int)] = zones["is_recharge"].to_numpy(dtype=bool)
    def top(col: pd.Series) -> int:
        return int(col.max()) if len(col) else -1

    A = max(top(vehicles["area_id"]), top(throughput["area_id"])) + 1
    K = top(vehicles["step"]) + 1
    T = np.zeros((A, Z))
    T[throughput["area_id"].to_numpy(dtype=int), throughput["zone_id"].to_numpy(dtype=int)] = (
        throughput["throughput_mbps"].to_numpy(dtype=float)
    )
    N = np.zeros((A, K))
    N[vehicles["area_id"].to_numpy(dtype=int), vehicles["step"].to_numpy(dtype=int)] = vehicles[
        "vehicles"
    ].to_numpy(dtype=float)
    return Z, A, K, recharge, T, N


def _check_action(rep: _Report, at: str, a: str, z: int, t: int, b: int, prev_batt: int, links: set,
                  recharge: np.ndarray, B: int) -> None:
    """One step's rules: travel over a link, recharge on a site, the battery (eq. 5)."""
    if a == "travel" and (z, t) not in links:
        rep.add("travel over a non-link", f"{at}: ({z}, {t}) is not in zone_links")
    if a == "recharge" and not recharge[z]:
        rep.add("recharge off-site", f"{at}: zone {z} has is_recharge false")
    expected = B if a == "recharge" else prev_batt - 1
    if b != expected:
        rep.add("wrong battery", f"{at}: battery_after {b}, expected {expected}")
    if b < 0:
        rep.add("battery below 0", f"{at}: battery_after {b}")


def _check_plans(rep: _Report, plans: pd.DataFrame, zone_links, recharge, K: int, B: int):
    """Per-(strategy, drone) sequence rules; returns covering counts per strategy."""
    links = set(
        zip(zone_links["from_zone"].to_numpy(dtype=int), zone_links["to_zone"].to_numpy(dtype=int))
    )
    cover_counts: dict[str, dict[tuple[int, int], int]] = {}
    dup = plans.duplicated(["strategy", "drone", "step"], keep=False)
    for r in plans[dup].itertuples(index=False):
        rep.add("duplicate row", f"plans[strategy={r.strategy}, drone={r.drone}, step={r.step}]")
    p = plans.sort_values(["strategy", "drone", "step"], kind="stable")
    for (strategy, drone), g in p.groupby(["strategy", "drone"], sort=True):
        where = f"plans[strategy={strategy}, drone={drone}"
        steps = g["step"].to_numpy(dtype=int)
        if not np.array_equal(np.unique(steps), np.arange(K)):
            missing = sorted(set(range(K)) - set(steps.tolist()))[:5]
            rep.add("missing steps", f"{where}]: steps must be exactly 0..{K - 1}; missing {missing}")
        act = g["action"].astype(str).to_numpy()
        zone = g["zone_id"].to_numpy(dtype=int)
        to = g["to_zone"].to_numpy(dtype=int)
        batt = g["battery_after"].to_numpy(dtype=int)
        prev_batt, prev_to = B, None
        counts = cover_counts.setdefault(str(strategy), {})
        for i in range(len(g)):
            k, a, z, t, b = steps[i], act[i], zone[i], to[i], batt[i]
            at = f"{where}, step={k}]"
            if a not in ACTIONS:
                rep.add("unknown action", f"{at}: {a!r} not in {sorted(ACTIONS)}")
            if not (0 <= z < len(recharge)) or not (0 <= t < len(recharge)):
                rep.add("unknown zone", f"{at}: zone_id {z} / to_zone {t} not in zones")
                prev_to, prev_batt = t, b
                continue
            if i == 0 and k == 0 and not recharge[z]:
                rep.add("start off-site", f"{at}: step 0 starts at zone {z}, not a recharge site")
            if prev_to is not None and z != prev_to:
                rep.add("teleport", f"{at}: zone_id {z} != to_zone {prev_to} of the step before")
            if a != "travel" and t != z:
                rep.add("moved without travel", f"{at}: action {a} but to_zone {t} != zone_id {z}")
            _check_action(rep, at, a, z, t, b, prev_batt, links, recharge, B)
            if a == "cover":
                counts[(int(k), int(z))] = counts.get((int(k), int(z)), 0) + 1
            prev_to, prev_batt = t, b
    return cover_counts


def _check_allocation(rep: _Report, allocation: pd.DataFrame, throughput, cover_counts):
    pairs = set(
        zip(throughput["area_id"].to_numpy(dtype=int), throughput["zone_id"].to_numpy(dtype=int))
    )
    share = allocation["share"].to_numpy(dtype=float)
    for r in allocation[~(share > 0) | ~np.isfinite(share)].itertuples(index=False):
        rep.add("bad share", f"allocation[strategy={r.strategy}, step={r.step}, zone={r.zone_id}, "
                f"area={r.area_id}]: share {r.share} must be > 0 and finite")
    for r in allocation.itertuples(index=False):
        if (int(r.area_id), int(r.zone_id)) not in pairs:
            rep.add("share off throughput", f"allocation[strategy={r.strategy}, step={r.step}, "
                    f"zone={r.zone_id}, area={r.area_id}]: pair not in throughput (T = 0)")
    sums = allocation.groupby(["strategy", "step", "zone_id"], sort=True)["share"].sum()
    for (strategy, step, zone), s in sums.items():
        n = cover_counts.get(str(strategy), {}).get((int(step), int(zone)), 0)
        cap = min(1.0, float(n))
        if s > cap + 1e-9:
            rep.add("over-allocation", f"allocation[strategy={strategy}, step={step}, "
                    f"zone={zone}]: Σ share {s:.9g} > min(1, {n} covering UAVs)")


def _recompute_service(allocation_s, T, N, H):
    """throughput (A,K), μ, μ̄ by explicit windows (independent of cumulative sums)."""
    A, K = N.shape
    thr = np.zeros((A, K))
    a = allocation_s["area_id"].to_numpy(dtype=int)
    k = allocation_s["step"].to_numpy(dtype=int)
    z = allocation_s["zone_id"].to_numpy(dtype=int)
    np.add.at(thr, (a, k), T[a, z] * allocation_s["share"].to_numpy(dtype=float))
    mu = np.full((A, K), np.nan)
    mu[N > 0] = thr[N > 0] / N[N > 0]
    mubar = np.full((A, K), np.nan)
    for kk in range(K):
        w = mu[:, max(0, kk - H + 1) : kk + 1]
        cnt = np.sum(~np.isnan(w), axis=1)
        tot = np.nansum(w, axis=1)
        mubar[cnt > 0, kk] = tot[cnt > 0] / cnt[cnt > 0]
    return thr, mu, mubar


#: contract 2's vehicle-weighted percentiles of μ̄ (metric name -> q)
PERCENTILES = {"mubar_p01_mbps": 0.01, "mubar_p05_mbps": 0.05, "mubar_p10_mbps": 0.10, "mubar_p50_mbps": 0.50}
#: contract 2's metrics every strategy reports
CONTRACT_2_METRICS = (*PERCENTILES, "fleet_idle_busy_steps", "jain_index_per_vehicle", "jain_areas",
                      "steps_with_vehicles", "leximin_levels")


def weighted_lower_percentile(values: list[float], weights: list[float], q: float) -> float:
    """The smallest value whose cumulative weight (ascending values) reaches q·Σ weights (plain loop)."""
    pairs = sorted(zip(values, weights))
    total = sum(w for _, w in pairs)
    if total <= 0:
        return float("nan")
    acc = 0.0
    for v, w in pairs:
        acc += w
        if acc >= q * total * (1 - 1e-12):
            return float(v)
    return float(pairs[-1][0])


def _jain(x: np.ndarray) -> float:
    if x.size == 0:
        return np.nan
    if float(np.sum(x**2)) == 0.0:
        return 1.0  # equal (all-zero) allocation
    return float(x.sum() ** 2 / (x.size * np.sum(x**2)))


def contract_2_metrics(plans_s: pd.DataFrame, thr: np.ndarray, mubar: np.ndarray, servable: np.ndarray,
                       N: np.ndarray) -> dict[str, float]:
    """Contract 2's metrics of one strategy, re-derived from its plan rows and service."""
    a_idx, k_idx = np.nonzero(servable)
    vals = [float(mubar[a, k]) for a, k in zip(a_idx, k_idx)]
    wts = [float(N[a, k]) for a, k in zip(a_idx, k_idx)]
    out = {name: weighted_lower_percentile(vals, wts, q) for name, q in PERCENTILES.items()}
    on_road = N.sum(axis=0)
    covering = set(plans_s.loc[plans_s["action"].astype(str) == "cover", "step"].astype(int).tolist())
    peak = float(on_road.max()) if on_road.size else 0.0
    idle = [k for k in range(N.shape[1]) if peak > 0 and on_road[k] >= 0.01 * peak and k not in covering]
    with_vehicles = (N > 0).any(axis=1)
    out.update(
        fleet_idle_busy_steps=float(len(idle)),
        jain_index_per_vehicle=_jain(thr.sum(axis=1)[with_vehicles] / N.sum(axis=1)[with_vehicles]),
        jain_areas=float(with_vehicles.sum()),
        steps_with_vehicles=float((on_road > 0).sum()),
    )
    return out


def _check_contract_2(rep: _Report, strategy: str, got_m: dict[str, float], expected: dict[str, float]) -> None:
    """Contract 2: every value finite (NaN only where undefined), the new metrics present and
    re-derived, a bound's gap = 1 − objective/bound, leximin_levels and rounding_repairs counts."""
    where = f"metrics[strategy={strategy}"
    for name, v in got_m.items():
        if np.isinf(v):
            rep.add("non-finite metric", f"{where}, metric={name}]: {v!r}")
    for name in CONTRACT_2_METRICS:
        if name not in got_m:
            rep.add("missing metric", f"{where}]: {name} absent")
        elif name in expected and not _close(got_m[name], expected[name]):
            rep.add("wrong metric", f"{where}, metric={name}]: {got_m[name]!r}, recomputed {expected[name]!r}")
    for name in ("leximin_levels", "rounding_repairs"):
        v = got_m.get(name)
        if v is not None and not (v >= 0 and float(v).is_integer()):
            rep.add("wrong metric", f"{where}, metric={name}]: {v!r} is not a count")
    if ("upper_bound" in got_m) != ("gap" in got_m):
        rep.add("wrong metric", f"{where}]: upper_bound and gap must come together")
    ub, obj = got_m.get("upper_bound"), got_m.get("min_avg_per_vehicle_mbps")
    if ub is not None and obj is not None and np.isfinite(ub) and "gap" in got_m:
        gap = 0.0 if ub <= 1e-12 else max(0.0, 1.0 - obj / ub)
        if not _close(got_m["gap"], gap) or obj > ub * (1 + 1e-6) + 1e-9:
            rep.add("wrong metric", f"{where}, metric=gap]: {got_m['gap']!r} with objective {obj!r} and "
                    f"upper_bound {ub!r}")


def _check_metrics(rep: _Report, strategy: str, metrics: pd.DataFrame, plans: pd.DataFrame, thr: np.ndarray,
                   mubar: np.ndarray, servable: np.ndarray, N: np.ndarray, contract_major: int) -> None:
    """One strategy's metric rows against the values re-derived from its tables."""
    unservable = (N > 0) & ~servable
    m = metrics[metrics["strategy"].astype(str) == strategy]
    got_m = dict(zip(m["metric"].astype(str), m["value"].to_numpy(dtype=float)))
    x = thr.sum(axis=1)[(N > 0).any(axis=1)]
    if x.size == 0:
        jain = np.nan
    elif float(np.sum(x**2)) == 0.0:
        jain = 1.0  # equal (all-zero) allocation
    else:
        jain = float(x.sum() ** 2 / (x.size * np.sum(x**2)))
    ps = plans[plans["strategy"].astype(str) == strategy]["action"].astype(str)
    expected = {
        "min_avg_per_vehicle_mbps": float(mubar[servable].min()) if servable.any() else np.nan,
        "mean_total_throughput_mbps": float(thr.sum(axis=0).mean()),
        "jain_index": jain,
        "share_cover": float((ps == "cover").mean()),
        "share_travel": float((ps == "travel").mean()),
        "share_recharge": float((ps == "recharge").mean()),
        "unservable_pairs": float(unservable.sum()),
        "unservable_vehicle_steps": float(N[unservable].sum()),
    }
    for name, ref in expected.items():
        if name not in got_m:
            rep.add("missing metric", f"metrics[strategy={strategy}]: {name} absent")
        elif not _close(got_m[name], ref):
            rep.add("wrong metric", f"metrics[strategy={strategy}, metric={name}]: "
                    f"{got_m[name]!r}, recomputed {ref!r}")
    for name in ("mean_recharge_units", "missions", "mission_mean_steps"):
        if name not in got_m:
            rep.add("missing metric", f"metrics[strategy={strategy}]: {name} absent")
    if contract_major >= 2:
        plans_s = plans[plans["strategy"].astype(str) == strategy]
        _check_contract_2(rep, strategy, got_m, contract_2_metrics(plans_s, thr, mubar, servable, N))


def check_dataset_plans(
    zones: pd.DataFrame,
    zone_links: pd.DataFrame,
    throughput: pd.DataFrame,
    vehicles: pd.DataFrame,
    plans: pd.DataFrame,
    allocation: pd.DataFrame,
    service: pd.DataFrame,
    metrics: pd.DataFrame,
    *,
    battery_steps: int,
    window_steps: int,
    contract_major: int = 2,
) -> list[str]:
    """Every violation of the contract's plan/allocation/service/metric rules (empty = valid);
    ``contract_major`` ≥ 2 adds contract 2's metrics (:func:`contract_2_metrics`)."""
    rep = _Report()
    B, H = int(battery_steps), int(window_steps)
    Z, A, K, recharge, T, N = _dense_tables(zones, throughput, vehicles)
    cover_counts = _check_plans(rep, plans, zone_links, recharge, K, B)
    strategies = sorted(set(plans["strategy"].astype(str)))
    for name, table in (("allocation", allocation), ("service", service), ("metrics", metrics)):
        extra = sorted(set(table["strategy"].astype(str)) - set(strategies))
        if extra:
            rep.add("unknown strategy", f"{name}: strategies {extra} have no plans")
    _check_allocation(rep, allocation, throughput, cover_counts)

    e = earliest_reach(Z, zone_links, recharge)
    servable = servable_pairs(T, N, e, B, H)
    for strategy in strategies:
        al = allocation[allocation["strategy"].astype(str) == strategy]
        thr, mu, mubar = _recompute_service(al, T, N, H)
        sv = service[service["strategy"].astype(str) == strategy]
        if len(sv) != A * K or sv.duplicated(["area_id", "step"]).any():
            rep.add("service rows", f"service[strategy={strategy}]: {len(sv)} rows, expected one "
                    f"per (area, step) = {A * K}")
        else:
            sa, sk = sv["area_id"].to_numpy(dtype=int), sv["step"].to_numpy(dtype=int)
            for col, ref in (
                ("vehicles", N),
                ("throughput_mbps", thr),
                ("per_vehicle_mbps", mu),
                ("per_vehicle_avg_mbps", mubar),
            ):
                got = sv[col].to_numpy(dtype=float, na_value=np.nan)
                bad = np.flatnonzero(~_close(got, ref[sa, sk]))
                for i in bad:
                    rep.add("wrong service", f"service[strategy={strategy}, area={sa[i]}, "
                            f"step={sk[i]}].{col}: {got[i]!r}, recomputed {ref[sa[i], sk[i]]!r}")
        _check_metrics(rep, strategy, metrics, plans, thr, mubar, servable, N, contract_major)
    return rep.result()


TABLES = ("zones", "zone_links", "throughput", "vehicles", "plans", "allocation", "service", "metrics")
_COLUMNS = {
    "zones": ["zone_id", "is_recharge"],
    "zone_links": ["from_zone", "to_zone"],
    "throughput": ["area_id", "zone_id", "throughput_mbps"],
}


def check_dataset_dir(
    path: str | Path, *, battery_steps: int | None = None, window_steps: int | None = None
) -> list[str]:
    """:func:`check_dataset_plans` on a published build's Parquet files.

    ``battery_steps`` / ``window_steps`` default to the manifest's ``parameters``.
    """
    path = Path(path)
    manifest = path / "manifest.json"
    try:
        major = int(str(json.loads(manifest.read_text()).get("contract_version", "2")).split(".")[0])
    except (OSError, ValueError):
        major = 2
    if battery_steps is None or window_steps is None:
        try:
            params = json.loads(manifest.read_text())["parameters"]
            battery_steps = params["battery_steps"] if battery_steps is None else battery_steps
            window_steps = params["window_steps"] if window_steps is None else window_steps
        except (OSError, KeyError, ValueError) as exc:
            return [f"manifest: path={manifest}: cannot read parameters.battery_steps/window_steps ({exc})"]
    frames = {}
    for name in TABLES:
        f = path / f"{name}.parquet"
        if not f.is_file():
            return [f"missing table: path={f}"]
        frames[name] = pd.read_parquet(f, columns=_COLUMNS.get(name))
    return check_dataset_plans(
        **frames, battery_steps=int(battery_steps), window_steps=int(window_steps), contract_major=major
    )


def tables_from_arrays(
    T_mbps: np.ndarray, N: np.ndarray, is_recharge: np.ndarray, links: np.ndarray
) -> dict[str, pd.DataFrame]:
    """Contract-shaped ``zones``, ``zone_links``, ``throughput``, ``vehicles`` frames from
    dense arrays (for tests that build instances by hand): T (A, Z), N (A, K), is_recharge
    (Z,), links (L, 2).  Throughput lists only pairs with T > 0, as the contract says."""
    A, Z = T_mbps.shape
    K = N.shape[1]
    ta, tz = np.nonzero(T_mbps > 0)
    va, vk = np.meshgrid(np.arange(A), np.arange(K), indexing="ij")
    links = np.asarray(links, dtype=np.int32).reshape(-1, 2)
    return {
        "zones": pd.DataFrame(
            {"zone_id": np.arange(Z, dtype=np.int32), "is_recharge": np.asarray(is_recharge, bool)}
        ),
        "zone_links": pd.DataFrame(
            {
                "from_zone": links[:, 0],
                "to_zone": links[:, 1],
                "distance_m": np.ones(len(links)),
            }
        ),
        "throughput": pd.DataFrame(
            {
                "area_id": ta.astype(np.int32),
                "zone_id": tz.astype(np.int32),
                "throughput_mbps": T_mbps[ta, tz].astype(float),
            }
        ),
        "vehicles": pd.DataFrame(
            {
                "area_id": va.ravel().astype(np.int32),
                "step": vk.ravel().astype(np.int32),
                "vehicles": N.ravel().astype(float),
            }
        ),
    }
