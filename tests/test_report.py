"""``pipeline.report``: figures and summary from a published build (Parquet in, PNG out)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import matplotlib as mpl
import matplotlib.colors as mcolors
import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from pipeline import report
from pipeline.dataset.publish import validate_dataset
from pipeline.errors import InputError, SchemaError

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference  # noqa: E402
from report_fixture import STRATEGIES, make_small_dataset  # noqa: E402

#: one worker runs the module: its module-scoped build is made once (under
#: ``--dist loadgroup`` a module split over both workers built it twice)
pytestmark = pytest.mark.xdist_group("report")


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_small_dataset(tmp_path_factory.mktemp("rep") / "out")


@pytest.fixture(scope="module")
def build(build_dir: Path) -> dict:
    return report.read_build(build_dir)


def _metric(build: dict, strategy: str, name: str) -> float:
    m = build["metrics"]
    row = m[(m["strategy"] == strategy) & (m["metric"] == name)]
    assert len(row) == 1
    return float(row["value"].iloc[0])


# ---------------------------------------------------------------------------- render_report
def test_render_report_writes_every_png_and_summary_beside_the_build(build_dir: Path, build: dict) -> None:
    before = sorted(p.name for p in build_dir.iterdir())
    out = report.render_report(build_dir)
    assert out == build_dir.parent / "tiny-grid-report"
    pngs = sorted(p.stem for p in out.glob("*.png"))
    stems = [stem for stem, _ in report.figure_plan(build)]
    assert pngs == sorted(stems)
    # the build-wide figures, a per-area map per strategy, a change map per strategy against the baseline
    assert set(stems) == {stem for stem, _ in report.FIGURES} | {f"area_throughput_{s}" for s in STRATEGIES} | {
        f"throughput_change_{s}" for s in ("optimized", "relaxed", "stay")}
    for p in out.glob("*.png"):
        img = mpimg.imread(p)
        assert img.ndim == 3 and min(img.shape[:2]) > 200, p
        assert img[..., :3].std() > 0.01, f"{p} is blank"
    # the published build is untouched: same files, hashes still match the manifest
    assert sorted(p.name for p in build_dir.iterdir()) == before
    validate_dataset(build_dir)

    text = (out / "summary.md").read_text()
    assert "scenario `tiny-grid`" in text
    assert "| metric | optimized | relaxed | baseline | stay | paper |" in text
    # every metric of metrics.parquet is a row, with its values
    wide = report.metrics_wide(build["metrics"])
    for metric in wide.index:
        assert f"| {metric} |" in text
    jain_line = next(line for line in text.splitlines() if line.startswith("| jain_index |"))
    assert f"{_metric(build, 'baseline', 'jain_index'):.4g}" in jain_line
    assert f"{_metric(build, 'relaxed', 'jain_index'):.4g}" in jain_line
    assert "baseline 0.34, relaxed 0.40" in jain_line
    assert "| UAVs D | 3 | 20 |" in text and "| window H (steps) | 4 | 30 |" in text
    for stem in stems:
        assert f"({stem}.png)" in text
    # the μ̄ section: eq. (10) per strategy equals the build's metric; S_m over stay is 1 for stay
    mins = next(line for line in text.splitlines() if line.startswith("| min μ̄ (eq. 10) |"))
    for s in STRATEGIES:
        assert f"{_metric(build, s, 'min_avg_per_vehicle_mbps'):.4g}" in mins
    ratio = next(line for line in text.splitlines() if line.startswith("| S worst 10% / stay |"))
    assert ratio.rstrip(" |").endswith("| 1")


def test_render_report_to_explicit_out_and_refuses_inside_build(build_dir: Path, tmp_path: Path) -> None:
    out = report.render_report(build_dir, tmp_path / "r")
    assert out == (tmp_path / "r").resolve() and (out / "summary.md").is_file()
    with pytest.raises(InputError) as err:
        report.render_report(build_dir, build_dir / "report")
    assert "inside the published build" in str(err.value) and str(build_dir) in str(err.value)


# ---------------------------------------------------------------------------- reading errors
def test_read_build_errors_name_the_file(build_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="dataset folder not found"):
        report.read_build(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="manifest.json missing") as err:
        report.read_build(tmp_path / "empty")
    assert str(tmp_path / "empty") in str(err.value)
    # a manifest without what every reader relies on
    (tmp_path / "no-version").mkdir()
    (tmp_path / "no-version" / "manifest.json").write_text(json.dumps({"scenario": "bad"}))
    with pytest.raises(SchemaError, match="manifest.json lacks 'contract_version'"):
        report.read_build(tmp_path / "no-version")
    # a corrupt table: SchemaError naming its file
    bad = tmp_path / "bad"
    shutil.copytree(build_dir, bad)
    (bad / "plans.parquet").write_bytes(b"not parquet")
    with pytest.raises(SchemaError, match="unreadable Parquet") as err:
        report.read_build(bad)
    assert str(bad / "plans.parquet") in str(err.value)
    # a table breaking the contract: the validator's message, with the path
    pd.DataFrame({"strategy": ["x"]}).to_parquet(bad / "plans.parquet")
    with pytest.raises(SchemaError, match="column missing") as err:
        report.read_build(bad)
    assert "plans.parquet" in str(err.value)
    # a figure needing a table the build lacks
    with pytest.raises(InputError, match="table 'areas' is not in this build"):
        report.fig_areas({"manifest": {}, "roads": pd.DataFrame()})


# ---------------------------------------------------------------------------- derived quantities
def test_mission_durations_and_recharge_units_on_hand_made_plans() -> None:
    # drone 0: cover travel recharge travel travel | drone 1: recharge cover cover cover recharge
    acts = ["cover", "travel", "recharge", "travel", "travel", "recharge", "cover", "cover", "cover", "recharge"]
    batt = [4, 3, 5, 4, 3, 5, 4, 3, 2, 5]
    plans = pd.DataFrame({
        "strategy": pd.Series(["s"] * 10, dtype="string"),
        "drone": np.repeat([0, 1], 5).astype(np.int32),
        "step": np.tile(np.arange(5), 2).astype(np.int32),
        "action": pd.Series(acts, dtype="string"),
        "battery_after": np.array(batt, dtype=np.int32),
    }).sample(frac=1.0, random_state=3)  # order must not matter
    m = report.mission_durations(plans)
    assert m[["drone", "start_step", "steps"]].values.tolist() == [[0, 0, 2], [0, 3, 2], [1, 1, 3]]
    r = report.recharge_units(plans, battery_steps=5)
    # drone 0 recharges at step 2 from 3; drone 1 at step 0 from full (B), at step 4 from 2
    assert r[["drone", "step", "units"]].values.tolist() == [[0, 2, 2.0], [1, 0, 0.0], [1, 4, 3.0]]
    shares = report.action_shares(plans)
    assert shares.loc["s"].tolist() == [0.4, 0.3, 0.3]


def test_derived_quantities_agree_with_the_builds_metrics(build: dict) -> None:
    plans = build["plans"]
    m = report.mission_durations(plans)
    shares = report.action_shares(plans)
    units = report.recharge_units(plans, report.parameter(build, "battery_steps"))
    for s in STRATEGIES:
        ms = m[m["strategy"] == s]["steps"]
        assert len(ms) == _metric(build, s, "missions")
        assert ms.mean() == pytest.approx(_metric(build, s, "mission_mean_steps"))
        for a in ("cover", "travel", "recharge"):
            assert shares.loc[s, a] == pytest.approx(_metric(build, s, f"share_{a}"))
        assert units[units["strategy"] == s]["units"].mean() == pytest.approx(_metric(build, s, "mean_recharge_units"))
        x = report.area_throughput(build["service"], s)
        with_vehicles = build["vehicles"].groupby("area_id")["vehicles"].max() > 0
        assert report.jain_index(x[with_vehicles].to_numpy()) == pytest.approx(_metric(build, s, "jain_index"))
    assert report.strategies(build) == list(STRATEGIES)
    assert report.optimised_strategy(build) == "optimized"
    assert report.reference_strategy(build) == "baseline"
    assert report.compared_strategies(build) == ["optimized", "relaxed", "stay"]
    relaxed = plans[plans["strategy"] == "relaxed"]
    with_exact = dict(build, plans=pd.concat([relaxed, relaxed.assign(strategy=pd.Series(
        ["exact"] * len(relaxed), dtype="string", index=relaxed.index)), plans.assign(strategy=pd.Series(
            ["zeta"] * len(plans), dtype="string", index=plans.index))]))
    assert report.strategies(with_exact) == ["relaxed", "exact", "zeta"]
    assert report.optimised_strategy(with_exact) == "exact"


def test_jain_index() -> None:
    assert report.jain_index(np.array([1.0, 1.0, 1.0])) == 1.0
    assert report.jain_index(np.array([4.0, 0.0, 0.0, 0.0])) == pytest.approx(0.25)
    assert report.jain_index(np.zeros(3)) == 1.0
    assert np.isnan(report.jain_index(np.zeros(0)))


# ---------------------------------------------------------------------------- figures
def test_scale_bar_lengths(build: dict) -> None:
    assert report.nice_length_m(3000.0) == 500.0
    assert report.nice_length_m(12_000.0) == 2000.0
    assert report.nice_length_m(26_000.0) == 5000.0
    assert report.nice_length_m(480.0) == 50.0
    fig = report.fig_areas(build)  # 3 km wide: a 500 m bar
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.texts]
    assert "500 m" in labels and "N" in labels


def test_zones_figure_draws_blue_and_red_links(build: dict) -> None:
    fig = report.fig_zones(build)
    ax = fig.axes[0]
    cols = {c.get_label(): c for c in ax.collections if type(c).__name__ == "LineCollection"}
    blue, red = (len(cols[name].get_segments()) for name in ("zone links", "links from recharge sites"))
    assert "flood outline" in [h.get_label() for h in ax.get_legend().legend_handles]
    links = build["zone_links"]
    rech = build["zones"].set_index("zone_id")["is_recharge"]
    touch = rech.loc[links["from_zone"]].to_numpy() | rech.loc[links["to_zone"]].to_numpy()
    assert red == touch.sum() // 2 and blue == (~touch).sum() // 2
    assert red + blue == len(links) // 2
    assert "9 zones, 12 zone links, 2 recharge sites" in ax.get_title()


def test_change_map_is_symmetric_log_colour_blind_safe_and_shows_small_changes(build: dict) -> None:
    fig = report.fig_throughput_change_map(build, "relaxed")
    ax = fig.axes[0]
    assert "tiny-grid" in ax.get_title() and "baseline → relaxed" in ax.get_title()
    coll = ax.collections[0]
    norm = coll.norm
    assert isinstance(norm, mcolors.SymLogNorm) and norm.vmin == -norm.vmax
    assert coll.get_cmap().name == "PuOr"  # not red-green
    delta = (report.area_throughput(build["service"], "relaxed")
             - report.area_throughput(build["service"], "baseline"))
    assert norm.vmax == pytest.approx(float(np.abs(delta).max()))
    assert float(norm(0.0)) == pytest.approx(0.5)
    # as on the default city: changes spread over four decades up to ±14,000, a few small losses:
    # a loss of 5 gets a colour well away from "unchanged" (on a linear ±14,000 scale it sat
    # 0.02 % from the middle: pale yellow)
    deltas = np.r_[14_000.0, np.geomspace(1.0, 14_000.0, 60), -5.0, -20.0, -300.0]
    far = report.change_norm(deltas)
    assert far.vmax == 14_000.0 and far.linthresh <= 5.0
    cmap = mpl.colormaps[report.CHANGE_CMAP]
    assert np.abs(np.subtract(cmap(far(-5.0))[:3], cmap(0.5)[:3])).max() > 0.1
    assert float(far(-5.0)) < 0.45 and float(far(5.0)) > 0.55  # worse: the orange side
    assert float(far(-5.0)) > float(far(-20.0)) > float(far(-300.0)) > 0.0
    # the colorbar's label names both strategies and is not cut (inside the figure once drawn)
    cbar = fig.axes[1]
    assert "relaxed − baseline" in cbar.get_ylabel()
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    box = cbar.yaxis.label.get_window_extent(canvas.get_renderer())
    assert box.x0 > fig.axes[0].get_window_extent().x1 and box.x1 <= fig.bbox.x1
    # baseline against itself: all zero, still a valid centred map
    same = report.fig_throughput_change_map(build, "baseline")
    assert "0 areas better (purple), 0 worse" in same.axes[0].get_title()


def test_time_axes_are_in_hours(build: dict) -> None:
    fig = report.fig_vehicles(build)
    x = fig.axes[0].lines[0].get_xdata()
    assert x[0] == 0.0 and x[-1] == pytest.approx(11 * 10 / 60)
    total = build["vehicles"].groupby("step")["vehicles"].sum().to_numpy()
    assert np.allclose(fig.axes[0].lines[0].get_ydata(), total)
    fig = report.fig_total_throughput(build)
    assert [line.get_label().split(" ")[0] for line in fig.axes[0].lines] == ["Optimized", "Relax", "Base", "Stay"]


def test_spent_time_bars_carry_recharge_units(build: dict) -> None:
    fig = report.fig_spent_time(build)
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == [f"{_metric(build, s, 'mean_recharge_units'):.1f}" for s in STRATEGIES]
    heights = [p.get_height() for p in fig.axes[0].patches]
    for i, s in enumerate(STRATEGIES):
        assert heights[3 * i: 3 * i + 3] == pytest.approx([_metric(build, s, f"share_{a}")
                                                           for a in ("cover", "travel", "recharge")])


# ---------------------------------------------------------------------------- a real build
def test_report_on_a_tiny_real_build(tmp_path: Path) -> None:
    """The synthetic city at scale 0.25 with small settings, built by the real pipeline."""
    from flows.run import run_build

    root = Path(__file__).resolve().parents[1]
    overrides = {
        "synthetic": {"scale": 0.25}, "time": {"steps": 24}, "areas": {"n_areas": 30},
        "zones": {"n_zones": 15, "n_recharge": 2},
        "fleet": {"drones": 3, "battery_steps": 8, "window_steps": 6},
        "planning": {"strategies": ["relaxed", "baseline"], "time_limit_s": 30.0},
    }
    run_build(root / "scenarios" / "default.toml", output_root=tmp_path / "out",
              data_dir=tmp_path / "data", overrides=overrides, name="default")
    dataset = tmp_path / "out" / "default"
    # this build generated the city (16.5: it was recorded false) and names its data folder once
    man = json.loads((dataset / "manifest.json").read_text())
    assert man["synthetic"]["generated"] is True and man["data_dir"] == str((tmp_path / "data").resolve())
    assert "data_dir" not in man["synthetic"]
    out = report.render_report(dataset)
    assert out == tmp_path / "out" / "default-report"
    assert sorted(p.stem for p in out.glob("*.png")) == sorted(
        [stem for stem, _ in report.FIGURES] + ["area_throughput_relaxed", "area_throughput_baseline",
                                                "throughput_change_relaxed"])
    for p in out.glob("*.png"):
        assert mpimg.imread(p)[..., :3].std() > 0.01, p
    text = (out / "summary.md").read_text()
    assert "scenario `default`" in text and "| UAVs D | 3 | 20 |" in text
    # this module's missions, shares and Jain's index agree with the planner's metrics
    build = report.read_build(dataset)
    m = report.mission_durations(build["plans"])
    shares = report.action_shares(build["plans"])
    for s in report.strategies(build):
        assert (m["strategy"] == s).sum() == _metric(build, s, "missions")
        assert shares.loc[s, "cover"] == pytest.approx(_metric(build, s, "share_cover"))
        x = report.area_throughput(build["service"], s)
        with_vehicles = build["vehicles"].groupby("area_id")["vehicles"].max() > 0
        assert report.jain_index(x[with_vehicles].to_numpy()) == pytest.approx(_metric(build, s, "jain_index"))


# ---------------------------------------------------------------------------- μ̄ over the horizon
def _reference_mubar(build: dict, strategy: str) -> tuple[list, list]:
    """μ̄ and the servable pairs of one strategy by tests/reference.py's plain loops."""
    A, K = len(build["areas"]), int(build["vehicles"]["step"].max()) + 1
    Z = len(build["zones"])
    T = [[0.0] * Z for _ in range(A)]
    for a, z, t in build["throughput"][["area_id", "zone_id", "throughput_mbps"]].itertuples(index=False):
        T[a][z] = t
    N = [[0.0] * K for _ in range(A)]
    for a, k, n in build["vehicles"][["area_id", "step", "vehicles"]].itertuples(index=False):
        N[a][k] = n
    al = build["allocation"]
    al = al[al["strategy"] == strategy]
    thr = reference.area_throughput(T, al[["step", "zone_id", "area_id", "share"]].itertuples(index=False), A, K)
    links = build["zone_links"][["from_zone", "to_zone"]].itertuples(index=False)
    rech = build["zones"].sort_values("zone_id")["is_recharge"].tolist()
    srv = reference.servable(T, N, list(links), rech, report.parameter(build, "battery_steps"),
                             report.parameter(build, "window_steps"))
    return reference.mubar(thr, N, report.parameter(build, "window_steps")), srv


def test_servable_mubar_is_the_contracts_on_the_servable_pairs(build: dict) -> None:
    pairs = report.servable_mubar(build)
    assert report.served_strategies(build) == list(STRATEGIES)
    svc = build["service"].set_index(["strategy", "area_id", "step"])["per_vehicle_avg_mbps"]
    for s in STRATEGIES:
        mb, srv = _reference_mubar(build, s)
        p = pairs[pairs["strategy"] == s]
        want = [(a, k) for a in range(len(srv)) for k in range(len(srv[0])) if srv[a][k]]
        assert list(zip(p["area_id"], p["step"])) == want
        assert p["mubar_mbps"].tolist() == pytest.approx([mb[a][k] for a, k in want])
        # and the published column agrees
        assert p["mubar_mbps"].tolist() == pytest.approx(
            [float(svc[(s, a, k)]) for a, k in want])
        # eq. (10) is the smallest of them: the build's own metric
        assert p["mubar_mbps"].min() == pytest.approx(_metric(build, s, "min_avg_per_vehicle_mbps"))
        assert report.smallest_sum(p["mubar_mbps"].to_numpy(), 0.1) == pytest.approx(
            reference.smallest_sum(reference.servable_values(mb, srv), -(-len(want) // 10)))


def test_mubar_profile_is_sorted_and_weighted_by_vehicles(build: dict) -> None:
    pairs = report.servable_mubar(build)
    fig = report.fig_mubar_profile(build, pairs)
    ax = fig.axes[0]
    lines = ax.lines
    assert [line.get_label().split(":")[0] for line in lines] == ["Optimized", "Relax", "Base", "Stay"]
    assert "cumulative share of vehicle-steps" in ax.get_xlabel() and "weighted by N(a,k)" in ax.get_xlabel()
    for line, s in zip(lines, STRATEGIES):
        p = pairs[pairs["strategy"] == s].sort_values("mubar_mbps", kind="stable")
        x, y = line.get_xdata(), line.get_ydata()
        assert x[0] == 0.0 and x[-1] == pytest.approx(1.0)
        # each pair takes a stretch of the x axis equal to its share of the vehicle-steps
        assert np.diff(x) == pytest.approx(p["vehicles"].to_numpy() / p["vehicles"].sum())
        assert y[:-1] == pytest.approx(p["mubar_mbps"].to_numpy())
        assert np.all(np.diff(y) >= 0)


def test_min_mubar_per_step_is_the_per_step_minimum_over_servable_areas(build: dict) -> None:
    fig = report.fig_min_mubar_per_step(build)
    ax = fig.axes[0]
    assert [line.get_label().split(" ")[0] for line in ax.lines] == ["Optimized", "Relax", "Base", "Stay"]
    for line, s in zip(ax.lines, STRATEGIES):
        mb, srv = _reference_mubar(build, s)
        K = len(srv[0])
        want = [min(mb[a][k] for a in range(len(srv)) if srv[a][k]) for k in range(K)
                if any(srv[a][k] for a in range(len(srv)))]
        steps = [k for k in range(K) if any(srv[a][k] for a in range(len(srv)))]
        assert line.get_xdata() == pytest.approx(np.array(steps) * 10 / 60)
        assert line.get_ydata() == pytest.approx(want)
        assert f"eq. 10: {_metric(build, s, 'min_avg_per_vehicle_mbps'):.3g}" in line.get_label()


def test_weighted_quantile_and_the_vehicle_weighted_cdf(build: dict) -> None:
    # a value held by 0.005 vehicles moves no quantile; ties resolved by the inverted CDF
    v, w = np.array([5000.0, 1.0, 2.0]), np.array([0.005, 10.0, 10.0])
    assert report.weighted_quantile(v, w, 0.49) == 1.0  # 1.0 holds 10 / 20.005 of the weight
    assert report.weighted_quantile(v, w, 0.5) == 2.0
    assert report.weighted_quantile(v, w, 0.9995) == 2.0
    assert report.weighted_quantile(v, w, 1.0) == 5000.0
    assert np.isnan(report.weighted_quantile(v, np.zeros(3), 0.5))
    fig = report.fig_per_vehicle_avg(build)
    ax = fig.axes[0]
    assert "weighted by N(a,k)" in ax.get_ylabel()
    svc = build["service"]
    for line, s in zip(ax.lines, STRATEGIES):
        rows = svc[(svc["strategy"] == s) & svc["per_vehicle_avg_mbps"].notna() & (svc["vehicles"] > 0)]
        rows = rows.sort_values("per_vehicle_avg_mbps", kind="stable")
        y = line.get_ydata()
        assert y[0] == 0.0 and y[-1] == pytest.approx(1.0)
        assert np.diff(y) == pytest.approx(rows["vehicles"].to_numpy() / rows["vehicles"].sum())


def test_report_on_any_subset_of_strategies_and_missing_metrics(tmp_path: Path) -> None:
    """baseline + stay (no metrics rows) + exact; and a build with optimized alone."""
    d = make_small_dataset(tmp_path / "b", strategies=("baseline", "stay", "exact"), without_metrics=("stay",))
    b = report.read_build(d)
    assert report.strategies(b) == ["baseline", "stay", "exact"]
    out = report.render_report(d)
    stems = {p.stem for p in out.glob("*.png")}
    assert {"throughput_change_stay", "throughput_change_exact", "area_throughput_stay"} <= stems
    assert "throughput_change_baseline" not in stems
    # Jain: stay has no metrics row: recomputed from service (the reference's loops agree), marked *
    fig = report.fig_jain(b)
    texts = [t.get_text() for t in fig.axes[0].texts]
    thr = b["service"][b["service"]["strategy"] == "stay"].pivot(index="area_id", columns="step",
                                                                 values="throughput_mbps")
    N = b["vehicles"].pivot(index="area_id", columns="step", values="vehicles")
    want = reference.jain(thr.to_numpy().tolist(), N.to_numpy().tolist())
    assert f"{want:.2f}*" in texts and report.jain_from_service(b, "stay") == pytest.approx(want)
    assert "| stay |" not in (out / "summary.md").read_text().split("## Metrics")[0]
    # one strategy, no reference: no change map, every other figure
    d = make_small_dataset(tmp_path / "c", strategies=("optimized",))
    out = report.render_report(d)
    stems = {p.stem for p in out.glob("*.png")}
    assert stems == {stem for stem, _ in report.FIGURES} | {"area_throughput_optimized"}
    with pytest.raises(InputError, match="no reference strategy"):
        report.fig_throughput_change_map(report.read_build(d), "optimized")
