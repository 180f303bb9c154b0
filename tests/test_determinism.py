"""Two clean builds of the same small scenario, in two roots, give identical tables.

One build runs in-process, the other as a subprocess with a different ``PYTHONHASHSEED``
(so set/dict-order dependence would show).  Every table's content sha256 (manifest
``tables[*].sha256``) and Parquet file sha256 must match, except ``metrics``: its
``solve_seconds`` rows are wall-clock times (the contract asks for them), so ``metrics``
is compared value by value with those rows left out, and they only have to be finite and
>= 0.  See docs/reliability.md.
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from flows.cli import main
from pipeline.dataset.publish import read_table

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bad_inputs as bi  # noqa: E402

UAVCOVER = Path(sys.executable).with_name("uavcover")
#: metric rows that are measurements of the machine, not results of the build
TIMING_METRICS = {"solve_seconds"}


#: one worker runs the module: its module-scoped builds are made once (under
#: ``--dist loadgroup`` a module split over both workers built them twice)
pytestmark = pytest.mark.xdist_group("determinism")


@pytest.fixture(scope="module")
def two_builds(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from pipeline.ingest.synthetic import generate_city

    city = tmp_path_factory.mktemp("city")
    generate_city(city, seed=0, scale=0.25)
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    scn_a, scn_b = bi.setup(a, city), bi.setup(b, city)
    assert main(["build", str(scn_a), "--no-prefect"]) == 0
    for h in list(logging.getLogger("uavcover").handlers):
        logging.getLogger("uavcover").removeHandler(h)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env["PYTHONHASHSEED"] = "12345" if os.environ.get("PYTHONHASHSEED") != "12345" else "54321"
    proc = subprocess.run([str(UAVCOVER), "build", str(scn_b), "--no-prefect"], capture_output=True, text=True,
                          timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return a / "out" / bi.NAME, b / "out" / bi.NAME


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def test_same_tables_listed(two_builds) -> None:
    ma, mb = (_manifest(f) for f in two_builds)
    assert sorted(ma["tables"]) == sorted(mb["tables"])
    assert len(ma["tables"]) == 12  # the eight scenario tables and the four planning ones
    assert {k: v["rows"] for k, v in ma["tables"].items()} == {k: v["rows"] for k, v in mb["tables"].items()}


def test_every_table_but_metrics_is_bit_identical(two_builds) -> None:
    ma, mb = (_manifest(f) for f in two_builds)
    differ = [t for t in sorted(ma["tables"])
              if t != "metrics" and ma["tables"][t]["sha256"] != mb["tables"][t]["sha256"]]
    assert differ == []
    files = [t for t in sorted(ma["tables"]) if t != "metrics"
             and ma["tables"][t]["file_sha256"] != mb["tables"][t]["file_sha256"]]
    assert files == []


def test_metrics_identical_except_wall_times(two_builds) -> None:
    a, b = (read_table(f, "metrics") for f in two_builds)
    key = ["strategy", "metric"]
    m = a.merge(b, on=key, suffixes=("_a", "_b"), how="outer", indicator=True)
    assert (m["_merge"] == "both").all()
    timing = m["metric"].isin(TIMING_METRICS)
    assert timing.any(), "solve_seconds rows expected (contract)"
    results = m.loc[~timing]
    same = (results["value_a"] == results["value_b"]) | (results["value_a"].isna() & results["value_b"].isna())
    assert same.all(), results.loc[~same, [*key, "value_a", "value_b"]].to_string()
    for v in pd.concat([m.loc[timing, "value_a"], m.loc[timing, "value_b"]]):
        assert math.isfinite(v) and v >= 0


def test_inputs_and_parameters_identical(two_builds) -> None:
    ma, mb = (_manifest(f) for f in two_builds)
    assert {k: v["sha256"] for k, v in ma["inputs"].items()} == {k: v["sha256"] for k, v in mb["inputs"].items()}
    assert ma["parameters"] == mb["parameters"]
