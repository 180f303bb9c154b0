"""T(a,z) on published builds under every radio preset: share of pairs served, radii, mean T.

Reads a build's ``areas`` and ``zones`` (and its ``throughput`` table, checked against a
recomputation under the build's own model), recomputes T(a,z) for every preset of
:data:`pipeline.coverage.radio.PRESETS` on the same areas and zones, and prints per preset:
pairs with T > 0 (and their share of A x Z), the same share over the areas that ever hold
a vehicle (Σ_k N(a,k) > 0: the pairs a plan can use) and weighted by those vehicles, the
CQI-15 and CQI-1 radii (largest 3-D distance of a pair with CQI 15 / with T > 0), and mean
T over the pairs listed and over all A x Z pairs (T = 0 for those not listed).

    .venv/bin/python benchmarks/radio_builds.py out/default out/san-francisco
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.coverage import radio  # noqa: E402


def summarise(table: pd.DataFrame, n_pairs: int, weight: pd.Series) -> dict:
    """``weight``: Σ_k N(a,k) per area (index area_id, every area)."""
    t = table["throughput_mbps"].to_numpy()
    c15 = table["cqi"].to_numpy() == 15
    n_zones = n_pairs // len(weight)
    served = table.groupby("area_id").size().reindex(weight.index, fill_value=0) / n_zones
    busy = weight > 0
    return {
        "pairs_with_T": len(table),
        "share_with_T": len(table) / n_pairs,
        "share_busy_areas": float(served[busy].mean()) if busy.any() else 0.0,
        "share_vehicle_weighted": float((served * weight).sum() / weight.sum()) if busy.any() else 0.0,
        "cqi15_radius_m": float(table["distance_m"].to_numpy()[c15].max()) if c15.any() else 0.0,
        "cqi1_radius_m": float(table["distance_m"].max()) if len(table) else 0.0,
        "mean_T_listed_mbps": float(t.mean()) if len(t) else 0.0,
        "mean_T_all_pairs_mbps": float(t.sum() / n_pairs),
        "pairs_cqi15": int(c15.sum()),
    }


def build_summary(folder: Path) -> dict:
    man = json.loads((folder / "manifest.json").read_text())
    areas = pd.read_parquet(folder / "areas.parquet", columns=["area_id", "x_m", "y_m"]).sort_values("area_id")
    zones = pd.read_parquet(folder / "zones.parquet", columns=["zone_id", "x_m", "y_m", "altitude_m"]) \
        .sort_values("zone_id")
    published = pd.read_parquet(folder / "throughput.parquet")
    veh = pd.read_parquet(folder / "vehicles.parquet")
    weight = veh.groupby("area_id")["vehicles"].sum().reindex(areas["area_id"], fill_value=0.0)
    n_pairs = len(areas) * len(zones)
    out = {"build": man["scenario"], "radio_model": man["parameters"].get("radio_model"),
           "steps": man["parameters"]["steps"], "busy_areas": int((weight > 0).sum()),
           "published": summarise(published, n_pairs, weight), "presets": {}}
    for model in radio.MODELS:
        tab = radio.throughput_table(areas[["x_m", "y_m"]].to_numpy(), zones[["x_m", "y_m", "altitude_m"]].to_numpy(),
                                     radio.preset(model))
        out["presets"][model] = summarise(tab, n_pairs, weight)
        if model == out["radio_model"]:
            same = len(tab) == len(published) and np.allclose(tab["throughput_mbps"], published["throughput_mbps"])
            out["published_matches_recomputation"] = bool(same)
    return out


def main(argv: list[str]) -> int:
    for arg in argv:
        s = build_summary(Path(arg))
        print(f"## {s['build']} (model {s['radio_model']}, K = {s['steps']}, {s['busy_areas']} areas with vehicles; "
              f"published table matches the recomputation: {s.get('published_matches_recomputation')})")
        print("| preset | pairs T > 0 | share | share, busy areas | vehicle-weighted | CQI-15 radius | CQI-1 radius "
              "| mean T listed | mean T all pairs |")
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for model, r in s["presets"].items():
            print(f"| {model} | {r['pairs_with_T']:,} | {r['share_with_T']:.1%} | {r['share_busy_areas']:.1%} | "
                  f"{r['share_vehicle_weighted']:.1%} | {r['cqi15_radius_m']:,.0f} m | {r['cqi1_radius_m']:,.0f} m | "
                  f"{r['mean_T_listed_mbps']:.2f} | {r['mean_T_all_pairs_mbps']:.2f} |")
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
