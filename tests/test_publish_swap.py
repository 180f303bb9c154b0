"""The swap of a new build into place, seen by a reader that polls the published folder.

``publish._swap_into_place`` exchanges the staging folder and ``ROOT/<name>`` with Linux
``renameat2(RENAME_EXCHANGE)``: a reader opening ``ROOT/<name>/manifest.json`` finds the
previous build or the new one, never nothing.  The two-rename fallback (other kernels)
leaves a gap of microseconds with no ``ROOT/<name>``; on a busy machine the publisher is
often descheduled inside it, and a reader polling in another process sees the build
missing (measured: 104 misses in 300 swaps at a load of 14 on 2 cores; 0 with the
exchange).  The first test asserts 0 misses; the second shows the reader can see a gap
when there is one (so a swap that silently stopped using the exchange fails the first).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.dataset import publish as pub

#: polls ``<target>/manifest.json`` until ``<stop>`` exists; prints polls and misses
READER = r"""
import json, os, sys
target, stop = sys.argv[1], sys.argv[2]
polls = misses = 0
print("ready", flush=True)
while not os.path.exists(stop):
    polls += 1
    try:
        with open(os.path.join(target, "manifest.json"), "rb") as f:
            json.loads(f.read())
    except (FileNotFoundError, NotADirectoryError, ValueError):
        misses += 1
print(json.dumps({"polls": polls, "misses": misses}), flush=True)
"""


def _build_folder(path: Path, iteration: int) -> Path:
    """A stand-in build: a manifest and a dozen small files (what the swap moves)."""
    path.mkdir(parents=True)
    (path / "manifest.json").write_text(json.dumps({"iteration": iteration}))
    for k in range(12):
        (path / f"t{k}.parquet").write_bytes(b"x" * 1000)
    return path


def _swaps_seen_by_a_reader(root: Path, n: int) -> dict[str, int]:
    """Swap ``n`` new folders into ``root/x`` while a reader process polls it."""
    target = _build_folder(root / "x", -1)
    stop = root / "stop"
    reader = subprocess.Popen([sys.executable, "-c", READER, str(target), str(stop)], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert reader.stdout is not None and reader.stdout.readline().strip() == "ready"
        for i in range(n):
            previous = pub._swap_into_place(_build_folder(root / f"staging-{i}", i), target)
            assert previous is not None
            shutil.rmtree(previous)
        stop.touch()
        seen = json.loads(reader.stdout.readline())
    finally:
        stop.touch()
        reader.wait(timeout=60)
    assert json.loads((target / "manifest.json").read_text())["iteration"] == n - 1
    return seen


def _exchange_supported(tmp: Path) -> bool:
    a, b = tmp / "probe-a", tmp / "probe-b"
    a.mkdir()
    b.mkdir()
    try:
        return pub._renameat2_exchange(a, b)
    finally:
        shutil.rmtree(a)
        shutil.rmtree(b)


def test_a_polling_reader_never_misses_the_build(tmp_path: Path) -> None:
    if not _exchange_supported(tmp_path):
        pytest.skip("renameat2(RENAME_EXCHANGE) is not available on this kernel")
    seen = _swaps_seen_by_a_reader(tmp_path, 200)
    print("exchange:", seen)
    assert seen["polls"] >= 200  # the reader really ran during the swaps
    assert seen["misses"] == 0


def test_the_reader_sees_the_gap_of_the_two_rename_fallback(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Sensitivity: without the exchange the same reader does see the build missing."""
    monkeypatch.setattr(pub, "_renameat2_exchange", lambda a, b: False)
    total = {"polls": 0, "misses": 0}
    for rnd in range(10):  # rounds of 100 swaps until the gap has been seen
        seen = _swaps_seen_by_a_reader(tmp_path / f"round-{rnd}", 100)
        total = {k: total[k] + seen[k] for k in total}
        if total["misses"]:
            break
    print("fallback:", total)
    assert total["misses"] > 0
