"""Mutation testing of the model code (``make mutate``; not part of the default test run).

mutmut (pinned in constraints.txt) plants one small bug at a time — a ``<`` for a
``<=``, a ``+ 1`` dropped, a constant changed, an argument removed — and runs the tests
that cover the mutated function; a mutant the tests do not notice *survived*.  This
script runs it on one scope in a copy of the project under ``.mutate/<scope>/`` (the
working tree is never touched) and prints the score per file.

    .venv/bin/python scripts/mutate.py traffic            # pipeline/traffic
    .venv/bin/python scripts/mutate.py publish            # pipeline/dataset/publish.py
    .venv/bin/python scripts/mutate.py planning           # pipeline/planning (last: others edit it)
    .venv/bin/python scripts/mutate.py traffic --only pipeline/traffic/queue_model.py
    .venv/bin/python scripts/mutate.py traffic --summary  # the last run's score again

Score = killed / (killed + survived + no tests); timeouts count as killed (the mutant
hung the tests).  Reading the survivor list (``.mutate/<scope>/survivors.txt``): one
mutant per line, ``pipeline.traffic.queue_model.x_refill__mutmut_7``, i.e. the 7th
mutation of ``refill``; ``cd .mutate/<scope> && ../../.venv/bin/mutmut show NAME`` prints
its diff.  A survivor is either a missing test (write one with a value derived by hand),
or an equivalent mutant (the change cannot alter any result, e.g. ``np.maximum(x, 0)`` on
values already >= 0): say so where the score is recorded (docs/mutation.md).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("pipeline", "flows", "schemas", "scenarios", "tests", "pyproject.toml")

SCOPES: dict[str, tuple[list[str], list[str]]] = {
    # scope: (files to mutate, the unit tests that run against each mutant)
    "traffic": (
        ["pipeline/traffic/*"],
        ["tests/test_queue_sim.py", "tests/test_demand.py", "tests/test_uxsim_engine.py", "tests/test_matsim.py",
         "tests/test_link_counts.py", "tests/test_matsim_vs_queue.py"],
    ),
    "publish": (["pipeline/dataset/publish.py"], ["tests/test_schemas_publish.py"]),
    "planning": (
        ["pipeline/planning/*"],
        ["tests/test_planning_exact.py", "tests/test_planning_relaxed.py", "tests/test_allocation.py",
         "tests/test_baseline.py", "tests/test_instance.py", "tests/test_metrics.py", "tests/test_mubar_window.py",
         "tests/test_start_sites.py"],
    ),
}
KILLED = {"killed", "timeout", "segfault", "suspicious"}


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(f'"{x}"' for x in items) + "]"


def _prepare(scope: str, only: list[str] | None) -> Path:
    files, tests = SCOPES[scope]
    tests = [t for t in tests if (ROOT / t).is_file()]
    work = ROOT / ".mutate" / scope
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, work / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, work / name)
    text = (work / "pyproject.toml").read_text()
    text = re.sub(r"\n\[tool\.mutmut\][^\[]*", "\n", text)  # the scope's own settings below
    text += (
        "\n[tool.mutmut]\n"
        'source_paths = ["pipeline/"]\n'
        f"only_mutate = {_toml_list(only or files)}\n"
        'also_copy = ["flows/", "schemas/", "scenarios/"]\n'
        'pytest_add_cli_args = ["-p", "no:cacheprovider"]\n'
        f"pytest_add_cli_args_test_selection = {_toml_list(tests)}\n"
    )
    (work / "pyproject.toml").write_text(text)
    return work


def _mutmut(work: Path, *args: str, log: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env.setdefault("UAVCOVER_SHARED_DATA", str(ROOT.parent / "shared" / "data"))
    exe = str(Path(sys.executable).with_name("mutmut"))
    if log is None:
        return subprocess.run([exe, *args], cwd=work, env=env, capture_output=True, text=True)
    with log.open("w") as fh:  # mutmut redraws a progress line: keep it out of the terminal
        return subprocess.run([exe, *args], cwd=work, env=env, stdout=fh, stderr=subprocess.STDOUT, text=True)


def summary(work: Path) -> str:
    """Score per file and in all, from ``mutmut results``; writes survivors.txt."""
    out = _mutmut(work, "results", "--all", "true").stdout
    status: dict[str, Counter[str]] = defaultdict(Counter)
    survivors = []
    for line in out.splitlines():
        if ":" not in line:
            continue
        name, st = (x.strip() for x in line.rsplit(":", 1))
        module = name.split(".x_")[0].split(".xǁ")[0]
        status[module][st] += 1
        if st == "survived":
            survivors.append(name)
    (work / "survivors.txt").write_text("\n".join(survivors) + ("\n" if survivors else ""))
    rows = ["| module | mutants | killed | survived | no tests | not run | score |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    total: Counter[str] = Counter()
    for module in sorted(status):
        c = status[module]
        total.update(c)
        rows.append(_row(module, c))
    rows.append(_row("**all**", total))
    return "\n".join(rows)


def _row(label: str, c: Counter[str]) -> str:
    killed = sum(c[s] for s in KILLED)
    survived, no_tests = c["survived"], c["no tests"]
    done = killed + survived + no_tests
    score = f"{100 * killed / done:.1f} %" if done else "-"
    return f"| {label} | {sum(c.values())} | {killed} | {survived} | {no_tests} | {c['not checked']} | {score} |"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scope", choices=sorted(SCOPES))
    ap.add_argument("--only", action="append", help="mutate only these files (glob), within the scope")
    ap.add_argument("--max-children", type=int, default=2)
    ap.add_argument("--summary", action="store_true", help="print the last run's score only")
    args = ap.parse_args(argv)
    work = ROOT / ".mutate" / args.scope
    if not args.summary:
        work = _prepare(args.scope, args.only)
        proc = _mutmut(work, "run", "--max-children", str(args.max_children), log=work / "mutmut.log")
        if proc.returncode not in (0, 1):
            print(f"mutmut failed (exit {proc.returncode}); see {work / 'mutmut.log'}", file=sys.stderr)
            return proc.returncode
    print(summary(work))
    print(f"\nsurvivors: {work / 'survivors.txt'}  (diff of one: cd {work} && mutmut show NAME)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
