"""CLI verbs not covered elsewhere (generate, matsim-counts, report), and the command line itself:
--version, help with examples, one-line usage errors, "did you mean", a missing --data-dir."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pandas as pd
import pytest

from flows.cli import main


def test_generate_is_deterministic_through_the_cli(tmp_path: Path, capsys) -> None:
    for d in ("a", "b"):
        assert main(["generate", "--out", str(tmp_path / d), "--scale", "0.2", "--seed", "3"]) == 0
    summary = json.loads(capsys.readouterr().out.split("\n}\n")[0] + "\n}")
    assert summary["seed"] == 3 and summary["n_directed_links"] > 0
    for f in ("dem.tif", "tracts.gpkg", "population.csv", "roads.osm", "city.json"):
        ha = hashlib.sha256((tmp_path / "a" / f).read_bytes()).hexdigest()
        hb = hashlib.sha256((tmp_path / "b" / f).read_bytes()).hexdigest()
        assert ha == hb, f


def test_matsim_counts_verb(shared_data: Path, tmp_path: Path) -> None:
    eq = shared_data / "matsim" / "equil"
    out = tmp_path / "counts.parquet"
    assert main(["matsim-counts", str(eq / "network.xml.gz"), str(eq / "events.xml.gz"),
                 "--step-minutes", "10", "--out", str(out)]) == 0
    df = pd.read_parquet(out)
    assert list(df.columns) == ["link_id", "step", "vehicles"]
    assert str(df["step"].dtype) == "int32" and (df["vehicles"] >= 0).all() and df["vehicles"].sum() > 0
    assert df["link_id"].nunique() == 23


def test_matsim_counts_bad_events_is_one_line(shared_data: Path, tmp_path: Path, capsys) -> None:
    bad = tmp_path / "events.xml.gz"
    bad.write_bytes((shared_data / "matsim" / "equil" / "events.xml.gz").read_bytes()[:300])
    code = main(["matsim-counts", str(shared_data / "matsim" / "equil" / "network.xml.gz"), str(bad),
                 "--out", str(tmp_path / "c.parquet")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and str(bad) in err and "\n" not in err
    assert not (tmp_path / "c.parquet").exists()


def test_report_verb(small_build: Path, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    assert main(["report", str(small_build), "--out", str(out)]) == 0
    assert (out / "summary.md").is_file() and len(list(out.glob("*.png"))) >= 10


# ----------------------------------------------------------------------------- the command line itself
def _err_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip()]


def test_version(capsys) -> None:
    from pipeline import __version__
    from schemas import CONTRACT_VERSION

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"uavcover {__version__} (dataset contract {CONTRACT_VERSION})"


def test_every_argument_has_help_with_an_example() -> None:
    import argparse

    from flows.cli import _parser

    parser = _parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(subs.choices) == {"generate", "build", "validate", "plan", "matsim-counts", "report"}
    for name, sub in subs.choices.items():
        assert "example:" in (sub.epilog or ""), name
        for action in sub._actions:
            if action.help in (None, argparse.SUPPRESS) or isinstance(action, argparse._HelpAction):
                continue
            assert "e.g." in action.help, (name, action.dest, action.help)
        hidden = [a.dest for a in sub._actions if a.help is None]
        assert hidden == [], (name, hidden)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["plan", "x", "--strategy", "baseline", "--drones", "2", "--battery-steps", "5", "--window-steps", "3",
          "--time-limit", "nan", "--out", "y"], "argument --time-limit: expected a positive number of seconds"),
        (["plan", "x", "--strategy", "baseline", "--drones", "2", "--battery-steps", "5", "--window-steps", "3",
          "--time-limit", "-1", "--out", "y"], "(got '-1')"),
        (["plan", "x", "--strategy", "baseline", "--drones", "2", "--battery-steps", "5", "--window-steps", "3",
          "--time-limit", "inf", "--out", "y"], "(got 'inf')"),
        (["plan", "x", "--strategy", "baseline", "--drones", "2", "--battery-steps", "5", "--window-steps", "3",
          "--objective", "alpha-fair", "--alpha", "-1", "--out", "y"], "is not a number >= 0"),
        (["plan", "x", "--strategy", "optimised", "--drones", "2", "--battery-steps", "5", "--window-steps", "3",
          "--out", "y"], "did you mean 'optimized'?"),
        (["matsim-counts", "n", "e", "--step-minutes", "0", "--out", "c"], "positive number of minutes"),
        (["generate", "--scale", "9"], "scale in (0, 4]"),
        (["bild", "x.toml"], "did you mean 'build'?"),
        (["build"], "the following arguments are required: scenario"),
    ],
)
def test_a_mistyped_command_line_is_one_usage_line(argv, words, capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    lines = _err_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("uavcover: usage error: ") and words in lines[0], lines
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_plan_api_refuses_a_meaningless_time_limit(tmp_path) -> None:
    from flows.plan import plan_instance_dir
    from pipeline.errors import InstanceError

    for bad in (float("nan"), -1.0, 0.0, float("inf")):
        with pytest.raises(InstanceError, match="time limit must be a positive number of seconds"):
            plan_instance_dir(tmp_path, strategies=["baseline"], drones=1, battery_steps=4, window_steps=2,
                              time_limit_s=bad, out=tmp_path / "o")


def test_a_data_dir_that_does_not_exist_is_an_error_not_a_new_city(tmp_path, capsys) -> None:
    from conftest import write_small_scenario

    scn = write_small_scenario(tmp_path)
    missing = tmp_path / "no-such-data"
    assert main(["build", str(scn), "--no-prefect", "--data-dir", str(missing)]) == 2
    lines = _err_lines(capsys.readouterr().err)
    assert lines == [f"uavcover: input error: {missing}: --data-dir: data folder not found (--data-dir); for a "
                     f"synthetic city write it first with 'uavcover generate --out {missing}'"]
    assert not missing.exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ("a = " + "[" * 5000 + "]" * 5000 + "\n", None, "nested too deeply to read"),
        ("[radio]\nfrequncy_ghz = 1.8\n", "radio.frequncy_ghz", "unknown key; did you mean 'frequency_ghz'?"),
        ("[flet]\ndrones = 3\n", "flet", "unknown key; did you mean 'fleet'?"),
        ("[publish]\nzzz = 3\n", "publish.zzz", "unknown key; keys here: keep_history, lock_timeout_s"),
    ],
)
def test_scenario_file_mistakes_are_one_config_line(text, field, words, tmp_path, capsys) -> None:
    from conftest import write_small_scenario

    scn = write_small_scenario(tmp_path)
    scn.write_text(text if text.startswith("a =") else scn.read_text() + text)
    assert main(["build", str(scn), "--no-prefect"]) == 2
    lines = _err_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith(f"uavcover: config error: {scn}: "), lines
    assert words in lines[0] and (field is None or f": {field}: " in lines[0]), lines


def test_set_typo_says_it_came_from_set(tmp_path, capsys) -> None:
    from conftest import write_small_scenario

    scn = write_small_scenario(tmp_path)
    assert main(["build", str(scn), "--no-prefect", "--set", "fleet.dornes=3"]) == 2
    lines = _err_lines(capsys.readouterr().err)
    assert lines == [f"uavcover: config error: {scn}: --set fleet.dornes: unknown key; did you mean 'drones'?"]
    assert main(["build", str(scn), "--no-prefect", "--set", "fleet.drones=" + "[" * 3000]) == 2
    lines = _err_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("uavcover: config error: "), lines


def test_report_of_a_missing_dataset_is_an_input_error(tmp_path, capsys) -> None:
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert _err_lines(capsys.readouterr().err) == [
        f"uavcover: input error: {tmp_path / 'nope'}: dataset folder not found: expected a published build"]
