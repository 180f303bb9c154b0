"""``pipeline.report``: figures and summary from a published build (Parquet in, PNG out)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from pipeline import report
from pipeline.dataset.publish import validate_dataset
from pipeline.errors import InputError, SchemaError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_fixture import make_small_dataset  # noqa: E402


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
    assert pngs == sorted(stem for stem, _ in report.FIGURES)
    for p in out.glob("*.png"):
        img = mpimg.imread(p)
        assert img.ndim == 3 and min(img.shape[:2]) > 200, p
        assert img[..., :3].std() > 0.01, f"{p} is blank"
    # the published build is untouched: same files, hashes still match the manifest
    assert sorted(p.name for p in build_dir.iterdir()) == before
    validate_dataset(build_dir)

    text = (out / "summary.md").read_text()
    assert "scenario `tiny-grid`" in text
    assert "| metric | baseline | relaxed | paper |" in text
    # every metric of metrics.parquet is a row, with its values
    wide = report.metrics_wide(build["metrics"])
    for metric in wide.index:
        assert f"| {metric} |" in text
    jain_line = next(line for line in text.splitlines() if line.startswith("| jain_index |"))
    assert f"{_metric(build, 'baseline', 'jain_index'):.4g}" in jain_line
    assert f"{_metric(build, 'relaxed', 'jain_index'):.4g}" in jain_line
    assert "baseline 0.34, relaxed 0.40" in jain_line
    assert "| UAVs D | 3 | 20 |" in text and "| window H (steps) | 4 | 30 |" in text
    for stem, _ in report.FIGURES:
        assert f"({stem}.png)" in text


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
    for s in ("baseline", "relaxed"):
        ms = m[m["strategy"] == s]["steps"]
        assert len(ms) == _metric(build, s, "missions")
        assert ms.mean() == pytest.approx(_metric(build, s, "mission_mean_steps"))
        for a in ("cover", "travel", "recharge"):
            assert shares.loc[s, a] == pytest.approx(_metric(build, s, f"share_{a}"))
        assert units[units["strategy"] == s]["units"].mean() == pytest.approx(_metric(build, s, "mean_recharge_units"))
        x = report.area_throughput(build["service"], s)
        with_vehicles = build["vehicles"].groupby("area_id")["vehicles"].max() > 0
        assert report.jain_index(x[with_vehicles].to_numpy()) == pytest.approx(_metric(build, s, "jain_index"))
    assert report.strategies(build) == ["baseline", "relaxed"]
    assert report.optimised_strategy(build) == "relaxed"
    with_exact = dict(build, plans=pd.concat([plans, plans.assign(strategy=pd.Series(
        ["exact"] * len(plans), dtype="string", index=plans.index))]))
    assert report.strategies(with_exact) == ["baseline", "relaxed", "exact"]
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
    cols = [c for c in ax.collections if type(c).__name__ == "LineCollection"]
    blue, red = (len(c.get_segments()) for c in cols)
    links = build["zone_links"]
    rech = build["zones"].set_index("zone_id")["is_recharge"]
    touch = rech.loc[links["from_zone"]].to_numpy() | rech.loc[links["to_zone"]].to_numpy()
    assert red == touch.sum() // 2 and blue == (~touch).sum() // 2
    assert red + blue == len(links) // 2
    assert "9 zones, 12 zone links, 2 recharge sites" in ax.get_title()


def test_change_map_is_centred_at_zero_and_titled(build: dict) -> None:
    fig = report.fig_throughput_change_map(build)
    ax = fig.axes[0]
    assert "tiny-grid" in ax.get_title() and "baseline → relaxed" in ax.get_title()
    coll = ax.collections[0]
    norm = coll.norm
    assert norm.vcenter == 0.0 and norm.vmin == -norm.vmax
    assert coll.get_cmap().name == "RdYlGn"
    delta = (report.area_throughput(build["service"], "relaxed")
             - report.area_throughput(build["service"], "baseline"))
    assert norm.vmax == pytest.approx(float(np.abs(delta).max()))
    # baseline against itself: all zero, still a valid centred map
    same = report.fig_throughput_change_map(build, "baseline")
    assert "0 areas better, 0 worse" in same.axes[0].get_title()


def test_time_axes_are_in_hours(build: dict) -> None:
    fig = report.fig_vehicles(build)
    x = fig.axes[0].lines[0].get_xdata()
    assert x[0] == 0.0 and x[-1] == pytest.approx(11 * 10 / 60)
    total = build["vehicles"].groupby("step")["vehicles"].sum().to_numpy()
    assert np.allclose(fig.axes[0].lines[0].get_ydata(), total)
    fig = report.fig_total_throughput(build)
    assert [line.get_label().split(" ")[0] for line in fig.axes[0].lines] == ["Base", "Relax"]


def test_spent_time_bars_carry_recharge_units(build: dict) -> None:
    fig = report.fig_spent_time(build)
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == [f"{_metric(build, s, 'mean_recharge_units'):.1f}" for s in ("baseline", "relaxed")]
    heights = [p.get_height() for p in fig.axes[0].patches]
    assert heights[:3] == pytest.approx([_metric(build, "baseline", f"share_{a}")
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
    assert sorted(p.stem for p in out.glob("*.png")) == sorted(stem for stem, _ in report.FIGURES)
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
