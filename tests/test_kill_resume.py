"""Faults: SIGKILL at random (seeded) moments, a full disk, an unwritable root, a held
lock, a solver out of time.

After every kill the published folder is the previous build or the new complete one
(manifest present, ``validate`` passes), never partial; the next publish removes the
killed builds' ``.staging`` leftovers and succeeds.  Kills land in two places:

* whole ``uavcover build`` subprocesses, killed anywhere in their run;
* a publish loop (the tables of a finished build re-published over and over, each time
  with a new ``iteration`` in the manifest), killed at random moments, so that kills
  fall inside staging, hashing, the swap and the history move; half the loops use the
  two-rename fallback swap instead of ``renameat2(RENAME_EXCHANGE)``.

The default suite kills 4 builds and 14 publish loops (18 kills); ``-m slow`` runs 60 more.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from flows.cli import main
from pipeline.dataset import publish as pub
from pipeline.dataset.publish import clean_stale_staging, validate_dataset
from pipeline.errors import PublishError

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bad_inputs as bi  # noqa: E402
import plan_checker  # noqa: E402

#: one worker runs the module: its module-scoped build is made once (under
#: ``--dist loadgroup`` a module split over both workers built it twice)
pytestmark = pytest.mark.xdist_group("kill-resume")

UAVCOVER = Path(sys.executable).with_name("uavcover")
NAME = bi.NAME
SEED = 20260214

# the publish loop: read a build's tables once, then publish them again and again
PUBLISH_LOOP = textwrap.dedent(
    """
    import json, sys
    from pipeline.dataset import publish as pub
    root, source, fallback, i = sys.argv[1], sys.argv[2], sys.argv[3] == "1", int(sys.argv[4])
    if fallback:
        pub._renameat2_exchange = lambda a, b: False
    tables = pub.read_dataset(source)
    base = json.load(open(source + "/manifest.json"))
    man = {k: base[k] for k in ("parameters", "scenario")}
    print("ready", flush=True)
    while True:
        i += 1
        print("start", i, flush=True)
        pub.publish(root, "NAME", tables, {**man, "iteration": i}, keep_history=True)
        print("done", i, flush=True)
    """.replace('"NAME"', repr(NAME))
)


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}


def _drop_log_handlers() -> None:
    log = logging.getLogger("uavcover")
    for h in list(log.handlers):
        log.removeHandler(h)


@pytest.fixture(autouse=True)
def _fresh_logging():
    _drop_log_handlers()
    yield
    _drop_log_handlers()


@pytest.fixture(scope="module")
def city(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from pipeline.ingest.synthetic import generate_city

    out = tmp_path_factory.mktemp("city")
    generate_city(out, seed=0, scale=0.25)
    return out


@pytest.fixture(scope="module")
def built(city: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished build (its tables feed the publish loops)."""
    tmp = tmp_path_factory.mktemp("built")
    assert main(["build", str(bi.setup(tmp, city)), "--no-prefect"]) == 0
    _drop_log_handlers()
    return tmp / "out" / NAME


def _params(build: Path) -> dict:
    """The manifest parameters of a build (the contract requires them in every manifest)."""
    return json.loads((build / "manifest.json").read_text())["parameters"]


def _iteration(folder: Path) -> int | None:
    return json.loads((folder / "manifest.json").read_text()).get("iteration")


def _stale(root: Path) -> list[Path]:
    st = root / ".staging"
    return sorted(st.iterdir()) if st.is_dir() else []


def _check_published(target: Path) -> None:
    """A published build is whole: manifest present and validate passes."""
    assert (target / "manifest.json").is_file(), f"partial build at {target}: {sorted(os.listdir(target))}"
    validate_dataset(target)


# ----------------------------------------------------------------------------- kills
def _kill_builds(city: Path, tmp: Path, n: int, rng: random.Random) -> dict[str, int]:
    scn = bi.setup(tmp, city)
    target = tmp / "out" / NAME
    args = [str(UAVCOVER), "build", str(scn), "--no-prefect"]
    t0 = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, env=_env(), timeout=300)
    full_s = time.perf_counter() - t0
    first = (target / "manifest.json").read_bytes()
    seen = {"killed_running": 0, "finished_first": 0, "new_build_after_kill": 0, "stale_staging_seen": 0}
    for _ in range(n):
        before = (target / "manifest.json").read_bytes()
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env())
        time.sleep(rng.uniform(0.3, 1.1 * full_s))
        proc.kill()
        rc = proc.wait()
        # the build was either killed while running, or had finished (rc 0) before the kill
        assert rc in (-signal.SIGKILL, 0), f"build exited {rc} on its own"
        _check_published(target)
        changed = (target / "manifest.json").read_bytes() != before
        if rc == 0:
            assert changed, "a build that finished did not publish"
            seen["finished_first"] += 1
        else:
            seen["killed_running"] += 1
            seen["new_build_after_kill"] += changed  # killed after its swap, before exiting
        seen["stale_staging_seen"] += bool(_stale(tmp / "out"))
    # the next build succeeds and sweeps the killed builds' staging folders
    assert main(["build", str(scn), "--no-prefect"]) == 0
    _check_published(target)
    assert (target / "manifest.json").read_bytes() != first
    assert _stale(tmp / "out") == []
    return seen


def _kill_publish_loops(built: Path, tmp: Path, n: int, rng: random.Random) -> dict[str, int]:
    root = tmp / "root"
    target = root / NAME
    shutil.copytree(built, target)  # the previous build
    seen = {"kills_mid_publish": 0, "kills_mid_publish_fallback": 0, "publishes_done": 0,
            "stale_staging_seen": 0, "restored_fallback_gap": 0}
    errlog = tmp / "loop.err"
    for k in range(n):
        fallback = k % 2 == 1
        prev_it = _iteration(target)
        proc = subprocess.Popen(
            [sys.executable, "-c", PUBLISH_LOOP, str(root), str(built), "1" if fallback else "0", str(1000 * k)],
            stdout=subprocess.PIPE, stderr=errlog.open("w"), text=True, env=_env(),
        )
        assert proc.stdout.readline().strip() == "ready", errlog.read_text()
        time.sleep(rng.uniform(0.0, 1.2))
        proc.kill()
        proc.wait()
        out = proc.stdout.read()  # the same buffered reader as readline (no lost read-ahead)
        proc.stdout.close()
        lines = out.split()
        started = [int(x) for a, x in zip(lines, lines[1:]) if a == "start"]
        done = [int(x) for a, x in zip(lines, lines[1:]) if a == "done"]
        seen["kills_mid_publish"] += len(started) > len(done)
        seen["kills_mid_publish_fallback"] += fallback and len(started) > len(done)
        seen["publishes_done"] += len(done)
        if not target.exists():
            # only possible between the two renames of the fallback swap: the previous
            # build waits complete at .staging/<name>-<pid>-<n>.old, the next publish restores it
            assert fallback
            olds = [p for p in _stale(root) if p.name.endswith(".old")]
            assert olds and (olds[0] / "manifest.json").is_file()
            clean_stale_staging(root, NAME)
            seen["restored_fallback_gap"] += 1
        _check_published(target)
        it = _iteration(target)
        assert it == prev_it or it in started  # the previous build, or one this loop published
        if it is not None and done:
            assert it >= done[-1]
        seen["stale_staging_seen"] += bool(_stale(root))
    # a fresh publish cleans every leftover of the killed loops and succeeds
    res = pub.publish(root, NAME, pub.read_dataset(built), {"parameters": _params(built), "iteration": -1})
    assert _iteration(res.path) == -1 and _stale(root) == []
    _check_published(target)
    for h in sorted((root / ".history" / NAME).iterdir())[-3:]:  # history entries are whole builds
        assert (h / "manifest.json").is_file()
    return seen


def test_killed_builds_leave_the_previous_or_the_new_build(city: Path, tmp_path: Path) -> None:
    seen = _kill_builds(city, tmp_path, n=4, rng=random.Random(SEED))
    print("build kills:", seen)
    assert seen["killed_running"] >= 1  # a kill really hit a running build, not only finished ones


def test_killed_publishes_never_leave_a_partial_build(built: Path, tmp_path: Path) -> None:
    seen = _kill_publish_loops(built, tmp_path, n=14, rng=random.Random(SEED + 1))
    print("publish kills:", seen)
    assert seen["kills_mid_publish"] >= 8  # the kills really hit publishing, not just start-up
    assert seen["kills_mid_publish_fallback"] >= 1  # and the two-rename swap too


@pytest.mark.slow
def test_many_kills(city: Path, built: Path, tmp_path: Path) -> None:
    rng = random.Random(SEED + 2)
    a = _kill_builds(city, tmp_path / "builds", n=20, rng=rng)
    b = _kill_publish_loops(built, tmp_path / "loops", n=40, rng=rng)
    print("slow kills:", a, b)
    assert a["killed_running"] >= 5 and b["kills_mid_publish"] >= 20
    assert b["kills_mid_publish_fallback"] >= 5


def test_stale_staging_of_a_dead_pid_is_removed_and_a_live_one_kept(built: Path, tmp_path: Path) -> None:
    root = tmp_path / "root"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = root / ".staging" / f"{NAME}-{dead.pid}-0"
    live = root / ".staging" / f"{NAME}-{os.getppid()}-0"  # our parent is alive
    other = root / ".staging" / f"other-{dead.pid}-0"  # another scenario's: not ours to touch
    for p in (stale, live, other):
        shutil.copytree(built, p)
    (stale / "roads.parquet").unlink()  # a half-written staging folder
    pub.publish(root, NAME, pub.read_dataset(built), {"parameters": _params(built)})
    assert not stale.exists() and live.exists() and other.exists()
    _check_published(root / NAME)


def test_fallback_gap_is_repaired_by_the_next_publish(built: Path, tmp_path: Path) -> None:
    """Killed between the fallback's two renames: no ROOT/name, the old build at .old."""
    root = tmp_path / "root"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    old = root / ".staging" / f"{NAME}-{dead.pid}-3.old"
    shutil.copytree(built, old)
    assert clean_stale_staging(root, NAME) == []
    _check_published(root / NAME)
    assert not old.exists()


def test_build_swapped_out_but_not_yet_in_history_goes_to_history(built: Path, tmp_path: Path) -> None:
    """Killed after the atomic exchange, before the history move: the old build is kept."""
    root = tmp_path / "root"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    pub.publish(root, NAME, pub.read_dataset(built), {"parameters": _params(built), "iteration": 2})
    old = root / ".staging" / f"{NAME}-{dead.pid}-0"
    shutil.copytree(built, old)
    man = json.loads((old / "manifest.json").read_text())
    man["published_utc"] = "2000-01-01T00:00:00Z"  # published long before the current build
    (old / "manifest.json").write_text(json.dumps(man))
    staged = root / ".staging" / f"{NAME}-{dead.pid}-1"  # staged after it, never swapped in
    shutil.copytree(built, staged)
    man["published_utc"] = "2999-01-01T00:00:00Z"
    (staged / "manifest.json").write_text(json.dumps(man))
    assert clean_stale_staging(root, NAME) == [staged]
    assert (root / ".history" / NAME / "2000-01-01T000000Z" / "manifest.json").is_file()
    assert _stale(root) == [] and _iteration(root / NAME) == 2


# ----------------------------------------------------------------------------- disk, root, lock
def _previous(built: Path, root: Path) -> bytes:
    shutil.copytree(built, root / NAME)
    return (root / NAME / "manifest.json").read_bytes()


def _assert_untouched(root: Path, before: bytes) -> None:
    assert (root / NAME / "manifest.json").read_bytes() == before
    validate_dataset(root / NAME)
    assert _stale(root) == []


def test_disk_full_midway_is_a_clear_error_and_publishes_nothing(
    built: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "root"
    before = _previous(built, root)
    real = pub.write_table
    calls = {"n": 0}

    def write_then_fill(name, df, folder):
        calls["n"] += 1
        if calls["n"] == 4:  # the disk fills while the 4th table is written
            (folder / "partial.parquet").write_bytes(b"PAR1")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder / name))
        return real(name, df, folder)

    monkeypatch.setattr(pub, "write_table", write_then_fill)
    with pytest.raises(PublishError, match="No space left on device") as e:
        pub.publish(root, NAME, pub.read_dataset(built), {"parameters": _params(built)})
    assert str(root / NAME) in str(e.value)
    _assert_untouched(root, before)


def _limit_file_size(limit: int):
    def pre() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    return pre


def test_file_size_limit_build_is_a_clear_error(city: Path, built: Path, tmp_path: Path) -> None:
    """A real write failure (RLIMIT_FSIZE: EFBIG from the kernel) in a real build."""
    scn = bi.setup(tmp_path, city)
    before = _previous(built, tmp_path / "out")
    proc = subprocess.run([str(UAVCOVER), "build", str(scn), "--no-prefect"], capture_output=True, text=True,
                          env=_env(), timeout=300, preexec_fn=_limit_file_size(20_000))
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("uavcover:")]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("uavcover: publish error: "), proc.stderr[-2000:]
    assert "File too large" in lines[0] and str(tmp_path / "out" / NAME) in lines[0]
    assert "Traceback" not in proc.stderr
    _assert_untouched(tmp_path / "out", before)


def test_tiny_tmpfs_disk_full(built: Path, tmp_path: Path) -> None:
    """A real full disk: a 256 KiB tmpfs holds one build but not a second beside it."""
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        tables = pub.read_dataset(built)
        pub.publish(mnt, NAME, tables, {"parameters": _params(built), "iteration": 1})
        before = (mnt / NAME / "manifest.json").read_bytes()
        with pytest.raises(PublishError, match="No space left on device"):
            pub.publish(mnt, NAME, tables, {"parameters": _params(built), "iteration": 2})
        _assert_untouched(mnt, before)
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


@pytest.mark.parametrize("where", ["file", "proc"])
def test_unwritable_root(where: str, built: Path, tmp_path: Path) -> None:
    """Root is exempt from chmod: use a path below a regular file, or below /proc."""
    if where == "file":
        (tmp_path / "plain-file").write_text("x")
        root = tmp_path / "plain-file" / "out"
    else:
        root = Path("/proc") / f"uavcover-test-{os.getpid()}"
    with pytest.raises(PublishError, match="output root") as e:
        pub.publish(root, NAME, pub.read_dataset(built), {"parameters": _params(built)})
    assert str(root) in str(e.value)
    assert not (root / NAME).exists()


def _hold_lock(root: Path, seconds: float) -> subprocess.Popen:
    code = textwrap.dedent(f"""
        import time
        from filelock import FileLock
        from pathlib import Path
        p = Path({str(root)!r}) / ".locks"; p.mkdir(parents=True, exist_ok=True)
        lock = FileLock(str(p / "{NAME}.lock")); lock.acquire()
        print("held", flush=True); time.sleep({seconds})
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_concurrent_build_refused_then_waits(built: Path, tmp_path: Path) -> None:
    root = tmp_path / "root"
    before = _previous(built, root)
    tables = pub.read_dataset(built)
    holder = _hold_lock(root, 30)
    try:
        with pytest.raises(PublishError, match="another build of scenario 'small' holds the lock"):
            pub.publish(root, NAME, tables, {"parameters": _params(built)}, lock_timeout_s=0.2)
        _assert_untouched(root, before)
    finally:
        holder.kill()
        holder.wait()
    # the lock dies with its holder: no stale lock after a kill
    pub.publish(root, NAME, tables, {"parameters": _params(built), "iteration": 1})
    assert _iteration(root / NAME) == 1
    # a build that waits (lock_timeout_s) publishes once the holder is done
    holder = _hold_lock(root, 1.0)
    try:
        pub.publish(root, NAME, tables, {"parameters": _params(built), "iteration": 2}, lock_timeout_s=30)
    finally:
        holder.wait()
    assert _iteration(root / NAME) == 2


def test_lock_is_reentrant_in_one_process(built: Path, tmp_path: Path) -> None:
    root = tmp_path / "root"
    with pub.scenario_lock(root, NAME):  # e.g. a flow holding it around all its stages
        pub.publish(root, NAME, pub.read_dataset(built), {"parameters": _params(built), "iteration": 7})
    assert _iteration(root / NAME) == 7


# ----------------------------------------------------------------------------- solver limits
def test_solver_out_of_time_is_a_feasible_plan_or_a_clear_error(city: Path, built: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    scn = bi.setup(tmp_path, city)
    before = _previous(built, tmp_path / "out")
    tight = f"{NAME}-tight"
    rc = main(["build", str(scn), "--no-prefect", "--set", "planning.time_limit_s=0.001", "--name", tight])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("uavcover:")]
    if rc == 2:  # no plan at all in time: then one clear solver line, nothing touched
        assert len(lines) == 1 and lines[0].startswith("uavcover: solver error: "), err
        assert not (tmp_path / "out" / tight).exists()
        _assert_untouched(tmp_path / "out", before)
        return
    # the planners fall back to a feasible plan (relaxed: its initial paths; baseline: its
    # rule) rather than fail: a valid build, every plan checked, no non-finite metric
    assert rc == 0 and lines == [], err
    target = tmp_path / "out" / tight
    validate_dataset(target)
    assert plan_checker.check_dataset_dir(target) == []
    _assert_untouched(tmp_path / "out", before)


def test_exact_stopped_by_its_time_limit_publishes_a_feasible_plan_with_its_gap(
    city: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scn = bi.setup(tmp_path, city)
    rc = main(["build", str(scn), "--no-prefect", "--set", "planning.time_limit_s=0.05",
               "--set", 'planning.strategies=["exact"]', "--name", NAME])
    err = capsys.readouterr().err
    if rc == 2:  # not even a feasible plan in time: must then be the clear solver error
        assert "uavcover: solver error: exact" in err and not (tmp_path / "out" / NAME).exists()
        return
    assert rc == 0, err
    target = tmp_path / "out" / NAME
    validate_dataset(target)
    assert plan_checker.check_dataset_dir(target) == []
    m = pd.read_parquet(target / "metrics.parquet")
    vals = dict(zip(m["metric"], m["value"], strict=True))
    bounds = json.loads((target / "manifest.json").read_text())["planning"]["bounds"]
    if "gap" not in vals:  # the MILP had no incumbent: the stay plan, and the manifest says so
        assert "upper_bound" not in vals and "stay plan is reported instead" in bounds["exact"]
        return
    assert 0.0 <= vals["gap"] <= 1.0 and vals["upper_bound"] >= vals["min_avg_per_vehicle_mbps"]
