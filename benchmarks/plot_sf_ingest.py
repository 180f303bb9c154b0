"""Map of the ingest (stages 1-3): flood, tracts by evacuees, roads.

Runs :func:`flows.stages.stage_hazard`, :func:`~flows.stages.stage_people` and
:func:`~flows.stages.stage_roads` for a scenario and draws, in the scenario's projected
CRS (San Francisco: EPSG:32610, UTM 10N) with axes in km of easting/northing:

- the census tracts clipped to the study region, filled by evacuees (colour bar) and
  outlined;
- the FIT level-1 flood (blue) and the open water the flood comes from (pale grey-blue);
- the drivable road links (thin grey lines);
- a few landmarks (Ferry Building, Oracle Park, ...) when they lie in the region;
- a scale bar, a north arrow (grid north; the UTM meridian convergence is printed) and
  a title with the scenario and the flood elevation;
- with ``--reach 5,10,20``: the outlines of the FIT floods at those flood elevations, each
  with its flooded area and evacuees (what a larger flood would put in the water within
  the same roads).

Run (from the project root)::

    .venv/bin/python benchmarks/plot_sf_ingest.py [--scenario scenarios/san-francisco.toml]
        [--out docs/figures/sf_ingest_map.png] [--reach 5,10,20]
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import shapely  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402
from pyproj import CRS, Proj, Transformer  # noqa: E402

from flows.stages import ensure_synthetic_city, stage_hazard, stage_people, stage_roads  # noqa: E402
from pipeline.config import load_scenario  # noqa: E402
from pipeline.errors import UavcoverError  # noqa: E402

# reference points to read the map by (lon, lat, WGS84); drawn when inside the region
LANDMARKS = {
    "Ferry Building": (-122.3937, 37.7955),
    "Oracle Park": (-122.3893, 37.7786),
    "UCSF Mission Bay": (-122.3930, 37.7680),
    "Civic Center": (-122.4193, 37.7793),
    "Mission Dolores": (-122.4269, 37.7644),
}


def meridian_convergence_deg(crs: str, x_m: float, y_m: float) -> float:
    """Angle (degrees) between grid north and true north at (x_m, y_m) in ``crs`` (pyproj)."""
    lon, lat = Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(x_m, y_m)
    return float(Proj(CRS.from_user_input(crs)).get_factors(lon, lat).meridian_convergence)


def _scale_bar(ax: plt.Axes, x0: float, y0: float, length_m: float, height_m: float) -> None:
    """Alternating black/white scale bar of ``length_m`` in 4 segments, labelled in km."""
    seg = length_m / 4
    for i in range(4):
        ax.add_patch(Rectangle((x0 + i * seg, y0), seg, height_m, facecolor="k" if i % 2 == 0 else "w",
                               edgecolor="k", linewidth=0.8, zorder=10))
    for d in (0.0, length_m / 2, length_m):
        ax.text(x0 + d, y0 + 1.6 * height_m, f"{d / 1000:g}", ha="center", va="bottom", fontsize=8, zorder=10)
    ax.text(x0 + length_m + 0.6 * seg, y0 + 0.5 * height_m, "km", ha="left", va="center", fontsize=8, zorder=10)


def _north_arrow(ax: plt.Axes, x: float, y: float, length_m: float) -> None:
    ax.annotate("", xy=(x, y + length_m), xytext=(x, y),
                arrowprops=dict(facecolor="k", edgecolor="k", width=3, headwidth=11, headlength=12), zorder=10)
    ax.text(x, y + length_m * 1.12, "N", ha="center", va="bottom", fontsize=12, fontweight="bold", zorder=10)


REACH_STYLES = ("-.", "--", ":", (0, (5, 1, 1, 1)))


def reach_floods(scenario: str, elevations: list[float]) -> list[tuple[float, object, dict]]:
    """(elevation, flood polygons, figures with evacuees) of the FIT flood at each elevation."""
    out = []
    for e in elevations:
        sf = load_scenario(scenario, overrides={"hazard": {"flood_elevation_m": e}})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            hz = stage_hazard(sf)
            pe = stage_people(sf, hz)
        out.append((e, hz.flood, {**hz.figures, "evacuees": pe.figures["evacuees"]}))
    return out


def plot_ingest(scenario: str, out: str | Path, dpi: int = 200, reach: list[float] | None = None) -> dict[str, float]:
    """Draw the map to ``out`` (PNG); returns the figures it shows."""
    sf = load_scenario(scenario)
    ensure_synthetic_city(sf)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hz = stage_hazard(sf)
        pe = stage_people(sf, hz)
        rd = stage_roads(sf, hz)
    crs = sf.scenario.crs
    tracts, flood, water, links = pe.tracts, hz.flood, hz.water, rd.links
    x0, y0, x1, y1 = hz.region.bounds
    w, h = x1 - x0, y1 - y0

    fig, ax = plt.subplots(figsize=(10, 10 * h / w * 0.92 + 2.0), constrained_layout=True)
    ev = tracts["evacuees"].to_numpy()
    cmap = plt.get_cmap("YlOrRd")
    norm = matplotlib.colors.Normalize(vmin=0.0, vmax=max(float(ev.max()), 1.0))
    tracts.plot(ax=ax, column="evacuees", cmap=cmap, norm=norm, edgecolor="none", zorder=1)
    if len(water):
        water.plot(ax=ax, facecolor="#c9d7e3", edgecolor="none", zorder=2)
    # the flood hatched over a light blue fill, so the tracts' colour stays readable under it
    flood.plot(ax=ax, facecolor=(0.12, 0.44, 0.82, 0.22), edgecolor="none", zorder=3)
    flood.plot(ax=ax, facecolor="none", edgecolor="#0b3d91", hatch="////", linewidth=0.0, zorder=3)
    flood.boundary.plot(ax=ax, color="#0b3d91", linewidth=0.8, zorder=3)
    segs = [np.asarray(g.coords)[:, :2] for g in links.geometry.values]
    ax.add_collection(LineCollection(segs, colors="0.35", linewidths=0.25, alpha=0.8, zorder=4))
    tracts.boundary.plot(ax=ax, color="0.15", linewidth=0.6, zorder=5)
    reach_handles = []
    for i, (e, fl, figs) in enumerate(reach_floods(scenario, reach or [])):
        style = REACH_STYLES[i % len(REACH_STYLES)]
        fl.boundary.plot(ax=ax, color="#6a1b9a", linewidth=1.1, linestyle=style, zorder=6)
        reach_handles.append(Line2D([], [], color="#6a1b9a", linestyle=style, linewidth=1.1,
                                    label=f"flood at {e:g} m: {figs['flooded_area_km2']:.1f} km², "
                                          f"{figs['evacuees']:,.0f} evacuees"))
    for part in getattr(hz.region, "geoms", [hz.region]):
        ax.plot(*part.exterior.xy, color="k", linewidth=1.0, linestyle="--", zorder=6)

    lx, ly = Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(
        *np.array(list(LANDMARKS.values())).T)
    for name, x, y in zip(LANDMARKS, lx, ly):
        if hz.region.contains(shapely.Point(x, y)):
            ax.plot(x, y, marker="o", markersize=4, color="k", zorder=7)
            ax.annotate(name, (x, y), xytext=(4, 3), textcoords="offset points", fontsize=7, zorder=7,
                        bbox=dict(boxstyle="round,pad=0.15", facecolor="w", edgecolor="none", alpha=0.75))

    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, ax=ax, shrink=0.7, pad=0.01)
    cb.set_label("evacuees per tract (population x flooded share of its land)")

    pad = 0.02 * max(w, h)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    km = FuncFormatter(lambda v, _: f"{v / 1000:.0f}")
    ax.xaxis.set_major_formatter(km)
    ax.yaxis.set_major_formatter(km)
    ax.set_xlabel(f"easting (km, {crs})")
    ax.set_ylabel(f"northing (km, {crs})")

    bar_m = 2000.0 if w > 5000 else 1000.0
    _scale_bar(ax, x0 + 0.04 * w, y0 + 0.05 * h, bar_m, 0.012 * h)
    _north_arrow(ax, x1 - 0.05 * w, y1 - 0.20 * h, 0.10 * h)
    conv = meridian_convergence_deg(crs, (x0 + x1) / 2, (y0 + y1) / 2)

    hf, pf, rf = hz.figures, pe.figures, rd.figures
    ax.legend(handles=[
        Patch(facecolor=(0.12, 0.44, 0.82, 0.22), edgecolor="#0b3d91", hatch="////",
              label=f"flood: {hf['flooded_area_km2']:.2f} km² ({hf['flooded_share_of_region']:.1%} of the box)"),
        Patch(facecolor="#c9d7e3", label="open water (sea/bay, ground <= sea level)"),
        Line2D([], [], color="0.35", linewidth=0.8,
               label=f"roads: {rf['links']:,} directed links, {rf['road_length_km']:.0f} km"),
        Line2D([], [], color="0.15", linewidth=0.8,
               label=f"tracts: {pf['tracts']} in the box, {pf['evacuees']:,.0f} evacuees"),
        Line2D([], [], color="k", linestyle="--", linewidth=1.0, label="study region (roads' box)"),
        *reach_handles,
    ], loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8, frameon=False)
    ax.set_title(f"{sf.scenario.name}: ingest (stages 1-3), flood elevation {sf.scenario.hazard.flood_elevation_m:g} m"
                 f"\n{sf.scenario.description}", fontsize=11)
    ax.text(0.99, 0.01, f"grid north; meridian convergence {conv:+.2f}°", transform=ax.transAxes,
            ha="right", va="bottom", fontsize=7, color="0.3")

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return {"flooded_area_km2": hf["flooded_area_km2"], "evacuees": pf["evacuees"], "links": rf["links"],
            "meridian_convergence_deg": conv}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/san-francisco.toml")
    ap.add_argument("--out", default="docs/figures/sf_ingest_map.png")
    ap.add_argument("--dpi", type=int, default=200)
    ap.add_argument("--reach", default="", help="flood elevations (m) to outline, e.g. 5,10,20")
    args = ap.parse_args(argv)
    reach = [float(x) for x in args.reach.split(",") if x.strip()]
    figs = plot_ingest(args.scenario, args.out, dpi=args.dpi, reach=reach)
    print(f"wrote {args.out}: " + ", ".join(f"{k} {v:,.3f}" for k, v in figs.items()))
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except UavcoverError as exc:  # bad scenario or input: one line, no traceback
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
