"""What a build prints off a terminal: one line per stage, rounded figures, warnings as one
line, and a failure as the CLI's one line only, even through Prefect.

One subprocess runs ``uavcover build`` (with Prefect and its ephemeral API, the default)
four times with its output (file descriptors 1 and 2, so Prefect's own console handler
too) captured per run:

1. a first build of the tiny scenario, which generates the synthetic city;
2. the same build with ``--quiet``;
3. a user error raised inside a stage (``flood_elevation_m = 3000``);
4. an unexpected error raised inside a stage (the zones stage replaced by one raising
   ``KeyError``), which Prefect used to surround with up to 283 lines of tracebacks.
"""

from __future__ import annotations

import json
import re
import subprocess
import textwrap

import pytest
from conftest_prefect import PROJECT_ROOT, VENV_BIN, prefect_env, write_small_scenario

#: one worker runs the module: its module-scoped builds are made once (under
#: ``--dist loadgroup`` a module split over both workers built them twice)
pytestmark = pytest.mark.xdist_group("build-log")

DRIVER = textwrap.dedent(
    """
    import json, os, sys
    scn, logs = sys.argv[1], sys.argv[2]
    from flows.cli import main

    def run(name, argv):
        sys.stdout.flush(); sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        fd = os.open(os.path.join(logs, name + ".log"), os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(fd, 1); os.dup2(fd, 2)
        try:
            rc = main(argv)
        finally:
            sys.stdout.flush(); sys.stderr.flush()
            os.dup2(saved[0], 1); os.dup2(saved[1], 2)
        print(name, rc, flush=True)

    run("build", ["build", scn])
    run("quiet", ["build", scn, "--quiet"])
    run("user-error", ["build", scn, "--set", "hazard.flood_elevation_m=3000"])
    import dataclasses

    from flows import registry

    def zones_stage_with_a_bug(*args, **kwargs):
        raise KeyError("x")

    registry.BY_NAME["zones"] = dataclasses.replace(registry.BY_NAME["zones"], fn=zones_stage_with_a_bug)
    registry.STAGES = tuple(registry.BY_NAME[s.name] for s in registry.STAGES)
    run("internal-error", ["build", scn, "--set", "zones.n_zones=11"])
    """
)

STAGES = ("hazard", "people", "roads", "traffic", "areas", "zones", "radio", "plan", "publish")


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int, str]]:
    tmp = tmp_path_factory.mktemp("build-log")
    scn = write_small_scenario(tmp / "scn")
    home = tmp / "prefect-home"
    home.mkdir()
    out = tmp / "logs"
    out.mkdir()
    driver = tmp / "driver.py"  # a file, so that the planted stage has source code for its cache key
    driver.write_text(DRIVER)
    r = subprocess.run([str(VENV_BIN / "python"), str(driver), str(scn), str(out)], cwd=PROJECT_ROOT,
                       env=prefect_env(home, PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="600"),
                       capture_output=True, text=True, timeout=2400)
    assert r.returncode == 0, r.stderr[-4000:]
    codes = dict(line.split() for line in r.stdout.splitlines() if line.strip())
    result = {name: (int(rc), (out / f"{name}.log").read_text()) for name, rc in codes.items()}
    result["manifest"] = (0, (tmp / "scn" / "out" / "small" / "manifest.json").read_text())
    (first,) = (tmp / "scn" / "out" / ".history" / "small").iterdir()  # build 1, replaced by build 2
    result["first-manifest"] = (0, (first / "manifest.json").read_text())
    return result


def test_a_build_off_a_terminal_logs_at_most_15_lines(logs) -> None:
    rc, text = logs["build"]
    lines = text.splitlines()
    print(text)
    assert rc == 0 and len(lines) <= 15, text
    for stage in STAGES:  # each stage exactly once
        assert len([ln for ln in lines if re.match(rf"^\d\d:\d\d:\d\d {stage} +\d+\.\d s ", ln)]) == 1, (stage, text)
    assert lines[-1].startswith("published ")
    assert not re.search(r"\d\.\d{6,}", text)  # figures rounded, no 16-digit floats
    assert "report_" not in text and "Flow run" not in text and "Task run" not in text
    assert "Traceback" not in text and "stages.py" not in text  # a warning is one line, without its source
    warnings = [ln for ln in lines if " WARNING " in ln]
    assert all(ln.count(":") >= 2 for ln in warnings)


def test_the_build_records_that_it_generated_the_city(logs) -> None:
    first = json.loads(logs["first-manifest"][1])
    assert first["synthetic"]["generated"] is True and "generated the synthetic city" in logs["build"][1]
    again = json.loads(logs["manifest"][1])
    assert again["synthetic"] == {"generated": False}  # the --quiet rebuild found the city the first one made
    assert isinstance(again["data_dir"], str) and again["data_dir"] == first["data_dir"]


def test_quiet_prints_warnings_and_the_result_only(logs) -> None:
    rc, text = logs["quiet"]
    assert rc == 0
    assert all(" WARNING " in ln for ln in text.splitlines()[:-1]), text
    assert text.splitlines()[-1].startswith("published ")


@pytest.mark.parametrize(("run", "kind"), [("user-error", "input error"), ("internal-error", "internal error")])
def test_a_failure_inside_a_prefect_stage_is_our_one_line(logs, run: str, kind: str) -> None:
    rc, text = logs[run]
    print(text)
    assert rc == (2 if kind == "input error" else 1)
    errors = [ln for ln in text.splitlines() if ln.startswith("uavcover:")]
    assert len(errors) == 1 and errors[0].startswith(f"uavcover: {kind}: "), text
    assert "Traceback" not in text and "Finished in state" not in text and "Encountered exception" not in text
    assert len(text.splitlines()) <= 12, text  # the stage lines before the failure, and the error
