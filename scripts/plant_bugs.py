"""Plant each known mutation-testing survivor again in a copy and show the test that fails.

Issue #21 found plausible bugs that the suite let through.  Each now has a test with a
value derived by hand; this script proves it: for every bug it copies the project's
``pipeline``, ``flows``, ``schemas`` and ``tests`` into a temporary folder, replaces one
exact piece of source text (the bug), runs the named tests against the copy and reports
whether they failed, as they must.  The copy is imported first (``PYTHONPATH``), so the
working tree is never touched.

    .venv/bin/python scripts/plant_bugs.py            # every bug
    .venv/bin/python scripts/plant_bugs.py storage    # the bugs whose name contains "storage"

Exit status 0 when every planted bug is caught (and the unplanted copy passes), else 1.
A bug whose source text is no longer found (the code was rewritten) is reported as
``MISSING``: update its ``old``/``new`` text here, do not drop it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("pipeline", "flows", "schemas", "tests", "pyproject.toml")


@dataclass(frozen=True)
class Bug:
    name: str
    path: str  # file, relative to the project root
    old: str  # exact source text, found exactly once
    new: str  # what the bug writes instead
    tests: tuple[str, ...]  # pytest node ids that must fail


BUGS: tuple[Bug, ...] = (
    Bug(
        "storage-ceil-cT",
        "pipeline/traffic/queue_model.py",
        "np.ceil(flow_capacity_per_step * (freeflow_steps + 1.0) - _EPS)",
        "np.ceil(flow_capacity_per_step * freeflow_steps - _EPS)",
        ("tests/test_queue_sim.py::test_storage_holds_what_a_short_link_passes_at_capacity",),
    ),
    Bug(
        "flow-capacity-factor-ignored",
        "pipeline/traffic/queue_model.py",
        "capacity_veh_per_h / 3600.0 * dt_s * flow_capacity_factor",
        "capacity_veh_per_h / 3600.0 * dt_s",
        ("tests/test_queue_sim.py::test_flow_capacity_factor_scales_the_outflow",),
    ),
    Bug(
        "fractional-accumulator-starts-at-0",
        "pipeline/traffic/queue_model.py",
        "frac_acc = (flow_frac > 0).astype(np.float64)",
        "frac_acc = np.zeros(len(flow_frac))",
        ("tests/test_queue_sim.py::test_fractional_flow_accumulator_starts_full",),
    ),
    Bug(
        "running-sum-window-k-H-gt-0",
        "pipeline/planning/flow_model.py",
        "back = srv_k - H >= 0",
        "back = srv_k - H > 0",
        (
            "tests/test_mubar_window.py::test_window_of_exactly_h_steps_by_hand",
            "tests/test_mubar_window.py::test_direct_and_cumsum_windows_give_the_contract_mubar",
        ),
    ),
)


def _copy_project(dest: Path) -> None:
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dest / name)


def _run_tests(copy: Path, tests: tuple[str, ...]) -> tuple[int, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env["PYTHONPATH"] = str(copy)
    env.setdefault("UAVCOVER_SHARED_DATA", str(ROOT.parent / "shared" / "data"))
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests],
        cwd=copy, env=env, capture_output=True, text=True,
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    return proc.returncode, lines[-1] if lines else proc.stderr.strip()[-200:]


def _check_imports_copy(copy: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(copy)}
    out = subprocess.run([sys.executable, "-c", "import pipeline; print(pipeline.__file__)"],
                         cwd=copy, env=env, capture_output=True, text=True, check=True).stdout.strip()
    if not out.startswith(str(copy)):
        raise SystemExit(f"the copy is not what gets imported ({out}): cannot plant bugs safely")


def main(argv: list[str]) -> int:
    chosen = [b for b in BUGS if not argv or any(a in b.name for a in argv)]
    ok = True
    with tempfile.TemporaryDirectory(prefix="uavcover-plant-") as tmp:
        clean = Path(tmp) / "clean"
        _copy_project(clean)
        _check_imports_copy(clean)
        all_tests = tuple(sorted({t for b in chosen for t in b.tests}))
        rc, last = _run_tests(clean, all_tests)
        print(f"{'PASS' if rc == 0 else 'FAIL':8} unplanted copy: {last}")
        ok &= rc == 0
        for bug in chosen:
            copy = Path(tmp) / bug.name
            _copy_project(copy)
            target = copy / bug.path
            text = target.read_text()
            if text.count(bug.old) != 1:
                print(f"{'MISSING':8} {bug.name}: {bug.old!r} found {text.count(bug.old)} times in {bug.path}")
                ok = False
                continue
            target.write_text(text.replace(bug.old, bug.new))
            rc, last = _run_tests(copy, bug.tests)
            caught = rc == 1 and "failed" in last and "error" not in last  # a test failed, nothing broke
            print(f"{'CAUGHT' if caught else 'SURVIVED':8} {bug.name} ({bug.path}): {last}")
            ok &= caught
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
