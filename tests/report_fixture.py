"""A small but realistic contract dataset for the report and notebook tests.

:func:`make_small_dataset` publishes (``pipeline.dataset.publish.publish``, which validates every
table against the contract) a 3 km × 3 km grid city in UTM 10N (EPSG:32610, San
Francisco's zone): a flood polygon over its south-west, 9 census tracts, a 7 × 7 grid of
two-way roads, 6 rectangular areas, 9 zones (2 recharge sites) with links between zones
at most 1 km apart, throughput from the contract's path-loss formula, a rise-and-fall of
vehicles over K = 12 ten-minute steps, and the contract-2 strategies (by default
``optimized``, ``relaxed``, ``baseline``, ``stay``; ``exact`` on request) with feasible
plans (start at a recharge site, travel only over links, recharge only at sites, battery
never below 0), their allocation, service and metrics, all recomputed here
from the contract's definitions.
"""

from __future__ import annotations

from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
from plan_checker import contract_2_metrics
from shapely.geometry import LineString, Point, Polygon, box

from pipeline.dataset.publish import publish

CRS = "EPSG:32610"
X0, Y0 = 551_000.0, 4_179_000.0  # south-west corner (metres, UTM 10N)
K, STEP_MIN, B, H, D = 12, 10.0, 5, 4, 3
ALT_M, UE_M, F_GHZ, TX_DBM, NOISE_DBM, RB = 50.0, 1.5, 1.8, 30.0, -121.45, 50
NAME = "tiny-grid"


def _flood() -> gpd.GeoDataFrame:
    main = Polygon([(X0, Y0), (X0 + 1800, Y0), (X0 + 1400, Y0 + 900), (X0 + 600, Y0 + 1500), (X0, Y0 + 1600)])
    pond = box(X0 + 2300, Y0 + 2300, X0 + 2700, Y0 + 2600)
    return gpd.GeoDataFrame({"depth_m_max": [1.8, np.nan]}, geometry=[main, pond], crs=CRS)


def _tracts(flood: gpd.GeoDataFrame) -> gpd.GeoDataFrame:
    geoms, geoids = [], []
    for i in range(3):
        for j in range(3):
            geoms.append(box(X0 + 1000 * i, Y0 + 1000 * j, X0 + 1000 * (i + 1), Y0 + 1000 * (j + 1)))
            geoids.append(f"06075{10100 + 100 * (3 * i + j):06d}")
    t = gpd.GeoDataFrame({"geoid": pd.Series(geoids, dtype="string")}, geometry=geoms, crs=CRS)
    rng = np.random.default_rng(7)
    t["population"] = rng.integers(2_000, 6_000, len(t)).astype(np.int64)
    wet = flood.union_all()
    t["flooded_fraction"] = (t.geometry.intersection(wet).area / t.geometry.area).clip(0, 1).astype(float)
    t["evacuees"] = (t["population"] * t["flooded_fraction"] * 0.9).astype(float)
    return t


def _areas() -> gpd.GeoDataFrame:
    geoms = [box(X0 + 1000 * i, Y0 + 1500 * j, X0 + 1000 * (i + 1), Y0 + 1500 * (j + 1))
             for j in range(2) for i in range(3)]
    a = gpd.GeoDataFrame({"area_id": np.arange(6, dtype=np.int32)}, geometry=geoms, crs=CRS)
    a["x_m"] = a.geometry.centroid.x.astype(float)
    a["y_m"] = a.geometry.centroid.y.astype(float)
    return a


def _roads(areas: gpd.GeoDataFrame) -> gpd.GeoDataFrame:
    n, step = 7, 500.0
    node = lambda i, j: 100 + i * n + j  # noqa: E731
    rows = []
    for i in range(n):
        for j in range(n):
            for di, dj in ((1, 0), (0, 1)):
                if i + di < n and j + dj < n:
                    p = (X0 + step * i, Y0 + step * j)
                    q = (X0 + step * (i + di), Y0 + step * (j + dj))
                    rows.append((node(i, j), node(i + di, j + dj), LineString([p, q])))
                    rows.append((node(i + di, j + dj), node(i, j), LineString([q, p])))
    r = gpd.GeoDataFrame({"u": [u for u, _, _ in rows], "v": [v for _, v, _ in rows]},
                         geometry=[g for _, _, g in rows], crs=CRS)
    r["u"] = r["u"].astype(np.int64)
    r["v"] = r["v"].astype(np.int64)
    r.insert(0, "link_id", np.arange(len(r), dtype=np.int64))
    r["length_m"] = r.geometry.length.astype(float)
    arterial = (r["u"] % 3 == 0).to_numpy()
    r["freespeed_mps"] = np.where(arterial, 13.4, 8.9)
    r["lanes"] = np.where(arterial, 2.0, 1.0)
    r["capacity_veh_per_h"] = r["lanes"] * 1800.0
    mid = r.geometry.interpolate(0.5, normalized=True)
    ai = np.clip(((mid.x - X0) // 1000).to_numpy(), 0, 2)
    aj = np.clip(((mid.y - Y0) // 1500).to_numpy(), 0, 1)
    r["area_id"] = (aj * 3 + ai).astype(np.int32)
    return r


def _zones() -> gpd.GeoDataFrame:
    xy = np.array([(X0 + 500 + 1000 * i, Y0 + 500 + 1000 * j) for j in range(3) for i in range(3)])
    z = gpd.GeoDataFrame({"zone_id": np.arange(9, dtype=np.int32)},
                         geometry=[Point(x, y) for x, y in xy], crs=CRS)
    z["x_m"], z["y_m"] = xy[:, 0].astype(float), xy[:, 1].astype(float)
    z["altitude_m"] = ALT_M
    z["is_recharge"] = np.isin(z["zone_id"], [0, 8])
    return z


def _zone_links(zones: gpd.GeoDataFrame) -> gpd.GeoDataFrame:
    xy = zones[["x_m", "y_m"]].to_numpy()
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    f, t = np.nonzero((d <= 1000.0 + 1e-6) & (d > 0))
    lines = [LineString([xy[i], xy[j]]) for i, j in zip(f, t)]
    return gpd.GeoDataFrame({"from_zone": f.astype(np.int32), "to_zone": t.astype(np.int32),
                             "distance_m": d[f, t].astype(float)}, geometry=lines, crs=CRS)


_EFF = np.array([0.1523, 0.2344, 0.3770, 0.6016, 0.8770, 1.1758, 1.4766, 1.9141, 2.4063,
                 2.7305, 3.3223, 3.9023, 4.5234, 5.1152, 5.5547])  # CQI 1..15 (bit/s/Hz)


def _throughput(areas: gpd.GeoDataFrame, zones: gpd.GeoDataFrame) -> pd.DataFrame:
    a, z = np.meshgrid(areas["area_id"].to_numpy(), zones["zone_id"].to_numpy(), indexing="ij")
    dx = areas["x_m"].to_numpy()[a] - zones["x_m"].to_numpy()[z]
    dy = areas["y_m"].to_numpy()[a] - zones["y_m"].to_numpy()[z]
    d = np.sqrt(dx**2 + dy**2 + (ALT_M - UE_M) ** 2)
    pl = 40 * np.log10(d) + 7.8 - 18 * np.log10(ALT_M) - 18 * np.log10(UE_M) + 2 * np.log10(F_GHZ)
    snr = TX_DBM - pl - NOISE_DBM - 45.0  # 45 dB: per-resource-block and noise-figure term
    cqi = np.clip(np.floor((snr + 6.0) / 2.0) + 1, 0, 15).astype(np.int8)
    keep = cqi >= 1
    t = pd.DataFrame({"area_id": a[keep].astype(np.int32), "zone_id": z[keep].astype(np.int32),
                      "distance_m": d[keep], "path_loss_db": pl[keep], "snr_db": snr[keep],
                      "cqi": cqi[keep]})
    t["throughput_mbps"] = _EFF[t["cqi"].to_numpy() - 1] * 0.18 * RB
    return t.sort_values(["area_id", "zone_id"]).reset_index(drop=True)


def _vehicles(n_areas: int) -> pd.DataFrame:
    k = np.arange(K)
    peak = np.array([3, 4, 5, 6, 7, 8])[:n_areas]
    scale = np.array([40, 25, 10, 30, 15, 0.0])[:n_areas]  # area 5: never any vehicles
    N = scale[:, None] * np.exp(-0.5 * ((k[None, :] - peak[:, None]) / 2.0) ** 2)
    N[N < 0.5] = 0.0
    a, kk = np.meshgrid(np.arange(n_areas), k, indexing="ij")
    return pd.DataFrame({"area_id": a.ravel().astype(np.int32), "step": kk.ravel().astype(np.int32),
                         "vehicles": N.ravel().astype(float)})


# ---------------------------------------------------------------------------- plans
#: per strategy and drone: home site, then a loop of (action, zone) steps, repeated to K.
#: ("travel", z) flies to z; ("cover", None) covers where the UAV is; ("recharge", None).
_LOOPS = {
    "baseline": [
        (0, [("travel", 1), ("cover", None), ("cover", None), ("travel", 0), ("recharge", None)]),
        (8, [("travel", 5), ("cover", None), ("travel", 4), ("travel", 5), ("travel", 8), ("recharge", None)]),
        (0, [("cover", None), ("travel", 3), ("cover", None), ("travel", 0), ("recharge", None)]),
    ],
    "relaxed": [
        (0, [("travel", 1), ("cover", None), ("cover", None), ("cover", None), ("travel", 0), ("recharge", None)]),
        (8, [("travel", 7), ("travel", 4), ("cover", None), ("travel", 5), ("travel", 8), ("recharge", None)]),
        (0, [("travel", 3), ("cover", None), ("cover", None), ("travel", 0), ("recharge", None)]),
    ],
    "optimized": [
        (0, [("cover", None), ("travel", 1), ("cover", None), ("travel", 0), ("recharge", None)]),
        (8, [("travel", 5), ("travel", 4), ("cover", None), ("travel", 5), ("travel", 8), ("recharge", None)]),
        (0, [("travel", 3), ("cover", None), ("cover", None), ("travel", 0), ("recharge", None)]),
    ],
    "stay": [  # the reference: every UAV at its site, covering or recharging there
        (0, [("cover", None), ("cover", None), ("cover", None), ("cover", None), ("recharge", None)]),
        (8, [("cover", None), ("cover", None), ("cover", None), ("cover", None), ("recharge", None)]),
        (0, [("recharge", None), ("recharge", None), ("cover", None), ("cover", None), ("cover", None)]),
    ],
    "exact": [
        (0, [("travel", 1), ("cover", None), ("travel", 0), ("recharge", None)]),
        (8, [("cover", None), ("travel", 5), ("cover", None), ("travel", 8), ("recharge", None)]),
        (0, [("travel", 3), ("cover", None), ("travel", 0), ("recharge", None)]),
    ],
}
#: the strategies of the default small build (a real build's, without the small-instance ``exact``)
STRATEGIES = ("optimized", "relaxed", "baseline", "stay")


def _plans(strategies: tuple[str, ...] = STRATEGIES) -> pd.DataFrame:
    rows = []
    for strategy in strategies:
        for drone, (home, loop) in enumerate(_LOOPS[strategy]):
            here, battery = home, B
            for k in range(K):
                action, to = loop[k % len(loop)]
                frm = here
                if action == "travel":
                    here = to
                battery = B if action == "recharge" else battery - 1
                assert battery >= 0, (strategy, drone, k)
                rows.append((strategy, drone, k, action, frm, here, battery))
    p = pd.DataFrame(rows, columns=["strategy", "drone", "step", "action", "zone_id", "to_zone", "battery_after"])
    for c in ("strategy", "action"):
        p[c] = p[c].astype("string")
    for c in ("drone", "step", "zone_id", "to_zone", "battery_after"):
        p[c] = p[c].astype(np.int32)
    return p


def _allocation(plans: pd.DataFrame, throughput: pd.DataFrame, vehicles: pd.DataFrame) -> pd.DataFrame:
    """Each covered zone's spectrum split over its reachable areas with vehicles, ∝ N·T."""
    cov = plans[plans["action"] == "cover"].groupby(["strategy", "step", "zone_id"]).size().rename("uavs")
    cov = cov.reset_index()
    pairs = cov.merge(throughput[["area_id", "zone_id", "throughput_mbps"]], on="zone_id")
    pairs = pairs.merge(vehicles, on=["area_id", "step"])
    pairs = pairs[pairs["vehicles"] > 0].copy()
    pairs["w"] = pairs["vehicles"] * pairs["throughput_mbps"]
    tot = pairs.groupby(["strategy", "step", "zone_id"])["w"].transform("sum")
    pairs["share"] = (pairs["w"] / tot * np.minimum(1.0, pairs["uavs"])).astype(float)
    out = pairs[["strategy", "step", "zone_id", "area_id", "share"]]
    out = out[out["share"] > 0].sort_values(["strategy", "step", "zone_id", "area_id"]).reset_index(drop=True)
    return out.astype({"strategy": "string", "step": np.int32, "zone_id": np.int32, "area_id": np.int32})


def _service(allocation: pd.DataFrame, throughput: pd.DataFrame, vehicles: pd.DataFrame,
             strategies: list[str]) -> pd.DataFrame:
    al = allocation.merge(throughput[["area_id", "zone_id", "throughput_mbps"]], on=["area_id", "zone_id"])
    al["x"] = al["share"] * al["throughput_mbps"]
    thr = al.groupby(["strategy", "area_id", "step"])["x"].sum()
    frames = []
    for s in strategies:
        v = vehicles.sort_values(["area_id", "step"]).reset_index(drop=True)
        v.insert(0, "strategy", pd.Series([s] * len(v), dtype="string"))
        idx = pd.MultiIndex.from_arrays([v["strategy"].astype(str), v["area_id"], v["step"]])
        v["throughput_mbps"] = thr.reindex(idx).fillna(0.0).to_numpy(dtype=float)
        N = v["vehicles"].to_numpy()
        mu = np.where(N > 0, v["throughput_mbps"].to_numpy() / np.where(N > 0, N, 1.0), np.nan)
        v["per_vehicle_mbps"] = mu
        mu2 = mu.reshape(-1, K)
        mubar = np.full_like(mu2, np.nan)
        for k in range(K):  # K = 12: a loop over steps, not over items
            w = mu2[:, max(0, k - H + 1): k + 1]
            cnt = np.sum(np.isfinite(w), axis=1)
            mubar[cnt > 0, k] = np.nansum(w[cnt > 0], axis=1) / cnt[cnt > 0]
        v["per_vehicle_avg_mbps"] = mubar.ravel()
        frames.append(v)
    return pd.concat(frames, ignore_index=True)


def _servable(zones, zone_links, throughput, vehicles) -> np.ndarray:
    """The contract's servable (a,k) pairs (e(z) = fewest links from a site; 2e+1 ≤ B)."""
    Z = len(zones)
    e = np.full(Z, np.inf)
    e[zones["is_recharge"].to_numpy()] = 0
    f, t = zone_links["from_zone"].to_numpy(), zone_links["to_zone"].to_numpy()
    for _ in range(Z):
        np.minimum.at(e, t, e[f] + 1)  # Bellman-Ford relaxations; Z = 9
    usable = 2 * e + 1 <= B
    A = int(vehicles["area_id"].max()) + 1
    N = vehicles.pivot(index="area_id", columns="step", values="vehicles").to_numpy()
    tp = throughput[usable[throughput["zone_id"].to_numpy()]]
    earliest = np.full(A, np.inf)
    np.minimum.at(earliest, tp["area_id"].to_numpy(), e[tp["zone_id"].to_numpy()])
    serv = np.zeros((A, K), bool)
    for k in range(K):
        h = np.arange(max(0, k - H + 1), k + 1)
        serv[:, k] = ((N[:, h] > 0) & (earliest[:, None] <= h[None, :])).any(axis=1)
    return serv & (N > 0), N


def _metrics(plans, service, zones, zone_links, throughput, vehicles, strategies) -> pd.DataFrame:
    servable, N = _servable(zones, zone_links, throughput, vehicles)
    rows = []
    for s in strategies:
        p = plans[plans["strategy"] == s].sort_values(["drone", "step"])
        act = p["action"].astype(str).to_numpy().reshape(D, K)
        batt = p["battery_after"].to_numpy().reshape(D, K)
        before = np.c_[np.full(D, B), batt[:, :-1]]
        units = (B - before)[act == "recharge"]
        fly = np.c_[np.zeros(D, int), (act != "recharge").astype(int), np.zeros(D, int)]
        starts, ends = np.nonzero(np.diff(fly, axis=1) == 1), np.nonzero(np.diff(fly, axis=1) == -1)
        runs = ends[1] - starts[1]
        sv = service[service["strategy"] == s].sort_values(["area_id", "step"])
        thr = sv["throughput_mbps"].to_numpy().reshape(-1, K)
        mubar = sv["per_vehicle_avg_mbps"].to_numpy(dtype=float, na_value=np.nan).reshape(-1, K)
        x = thr.sum(axis=1)[(N > 0).any(axis=1)]
        vals = {
            "min_avg_per_vehicle_mbps": float(np.nanmin(mubar[servable])),
            "mean_total_throughput_mbps": float(thr.sum(axis=0).mean()),
            "jain_index": float(x.sum() ** 2 / (x.size * np.sum(x**2))),
            "share_cover": float((act == "cover").mean()),
            "share_travel": float((act == "travel").mean()),
            "share_recharge": float((act == "recharge").mean()),
            "mean_recharge_units": float(units.mean()),
            "missions": float(runs.size),
            "mission_mean_steps": float(runs.mean()),
            "unservable_pairs": float(((N > 0) & ~servable).sum()),
            "unservable_vehicle_steps": float(N[(N > 0) & ~servable].sum()),
        }
        # contract 2's metrics, by the independent checker's definitions
        vals |= contract_2_metrics(p, thr, mubar, servable, N) | {"leximin_levels": 0.0}
        if s in ("relaxed", "optimized", "exact"):
            ub = max(1.25 * vals["min_avg_per_vehicle_mbps"], 0.05)
            vals |= {"upper_bound": ub, "gap": 1.0 - vals["min_avg_per_vehicle_mbps"] / ub, "solve_seconds": 0.42}
        rows += [(s, k, v) for k, v in vals.items()]
    m = pd.DataFrame(rows, columns=["strategy", "metric", "value"])
    return m.astype({"strategy": "string", "metric": "string", "value": float})


def small_tables(strategies: tuple[str, ...] = STRATEGIES, without_metrics: tuple[str, ...] = ()
                 ) -> dict[str, pd.DataFrame]:
    """Every contract table of the small grid city (see the module doc), for ``strategies``;
    the strategies in ``without_metrics`` have plans and service but no ``metrics`` rows."""
    flood = _flood()
    areas = _areas()
    roads = _roads(areas)
    areas["road_length_m"] = roads.groupby("area_id")["length_m"].sum().reindex(areas["area_id"]).to_numpy()
    zones = _zones()
    zone_links = _zone_links(zones)
    throughput = _throughput(areas, zones)
    vehicles = _vehicles(len(areas))
    plans = _plans(strategies)
    allocation = _allocation(plans, throughput, vehicles)
    service = _service(allocation, throughput, vehicles, list(strategies))
    metrics = _metrics(plans, service, zones, zone_links, throughput, vehicles,
                       [s for s in strategies if s not in without_metrics])
    return {
        "flood": flood, "tracts": _tracts(flood), "roads": roads, "areas": areas, "zones": zones,
        "zone_links": zone_links, "throughput": throughput, "vehicles": vehicles, "plans": plans,
        "allocation": allocation, "service": service, "metrics": metrics,
    }


def small_manifest() -> dict:
    """The manifest fields a build records (publish adds contract_version, scenario, tables)."""
    return {
        "parameters": {
            "steps": K, "step_minutes": STEP_MIN, "drones": D, "battery_steps": B, "window_steps": H,
            "zone_link_max_m": 1000.0, "uav_altitude_m": ALT_M, "ue_height_m": UE_M,
            "frequency_ghz": F_GHZ, "tx_power_dbm": TX_DBM, "noise_dbm": NOISE_DBM, "resource_blocks": RB,
            # contract 2: the objective and each UAV's start site (the home sites of _LOOPS)
            "objective": "leximin", "alpha": 1.0, "start_sites": [home for home, _ in _LOOPS["baseline"]],
            "radio_model": "paper-literal",
        },
        "inputs": {},
        "versions": {"uavcover": "test"},
        "stage_seconds": {},
    }


def make_small_dataset(root: str | Path, name: str = NAME, *, strategies: tuple[str, ...] = STRATEGIES,
                       without_metrics: tuple[str, ...] = ()) -> Path:
    """Publish the small grid city under ``root/name`` and return that folder (see :func:`small_tables`)."""
    return publish(root, name, small_tables(strategies, without_metrics), small_manifest()).path
