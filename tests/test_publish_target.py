"""Publishing never destroys a folder: only a previous build may stand where a build goes.

The two cases of issue 20.2: ``uavcover plan inst --out .`` run in a folder holding a
thesis moved the thesis to ``../.history`` and made the folder a dataset; with
``publish.keep_history = false`` a ``notes.txt`` in ``ROOT/<name>/`` was deleted.  Now each
is refused in one line, before anything is computed, and the folder stays byte-identical.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest
from conftest import write_small_scenario
from report_fixture import NAME, make_small_dataset, small_manifest, small_tables

from flows import plan as plan_module
from flows.build import execute_build
from flows.cli import main
from pipeline.config import load_scenario
from pipeline.dataset.publish import check_replaceable, publish
from pipeline.dataset.read import validate_build
from pipeline.errors import PublishError


def tree(folder: Path) -> dict[str, str]:
    """Every entry below ``folder`` (hidden ones too): relative path -> sha256 of a file, 'dir', or link target."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(folder))
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() + f":{p.stat().st_mode:o}"
    return out


def users_folder(path: Path) -> Path:
    (path / "chapters").mkdir(parents=True)
    (path / "thesis.txt").write_text("Chapter 1. Floods.\n")
    (path / "chapters" / "2.tex").write_text("\\section{UAVs}\n")
    (path / ".git").mkdir()
    (path / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    return path


@pytest.fixture(scope="module")
def instance(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_small_dataset(tmp_path_factory.mktemp("inst") / "out")


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("uavcover:")]
    assert len(lines) == 1, err
    return lines[0]


def test_plan_out_dot_in_a_users_folder_refuses_and_leaves_it_byte_identical(
    instance: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    thesis = users_folder(tmp_path / "thesis")
    before, parent_before = tree(thesis), sorted(os.listdir(tmp_path))
    monkeypatch.chdir(thesis)
    monkeypatch.setattr(plan_module, "run_strategies", lambda *a, **k: pytest.fail("planned before refusing"))
    rc = main(["plan", str(instance), "--strategy", "baseline", "--drones", "2", "--battery-steps", "5",
               "--window-steps", "3", "--out", "."])
    line = _one_error_line(capsys.readouterr().err)
    assert rc == 2 and line.startswith(f"uavcover: publish error: {thesis}: ")
    assert "not a published build (no manifest.json); refusing to replace it" in line
    assert tree(thesis) == before
    assert sorted(os.listdir(tmp_path)) == parent_before  # no .history, .staging or .locks beside it


def test_keep_history_false_never_deletes_a_users_folder(tmp_path: Path) -> None:
    root = tmp_path / "root"
    users = root / NAME
    users.mkdir(parents=True)
    (users / "notes.txt").write_text("do not delete\n")
    before = tree(users)
    with pytest.raises(PublishError, match="not a published build") as err:
        publish(root, NAME, small_tables(), small_manifest(), keep_history=False)
    assert str(users) in str(err.value)
    assert tree(users) == before and not (root / ".history").exists()


def test_a_build_someone_added_a_file_to_is_not_replaced(tmp_path: Path) -> None:
    build = make_small_dataset(tmp_path / "root")
    (build / "notes.txt").write_text("my reading of the results\n")
    before = tree(build)
    for keep in (False, True):
        with pytest.raises(PublishError, match=r"holds 1 file\(s\) that are not part of it, e\.g\. \['notes\.txt'\]"):
            publish(tmp_path / "root", NAME, small_tables(), small_manifest(), keep_history=keep)
        assert tree(build) == before
    (build / "notes.txt").unlink()  # a clean previous build is replaced as before
    res = publish(tmp_path / "root", NAME, small_tables(), {**small_manifest(), "run": 2})
    assert res.previous is not None and validate_build(res.path)


@pytest.mark.parametrize("kind", ["file", "symlink", "bad-manifest"])
def test_a_file_a_link_or_a_non_build_manifest_is_refused(kind: str, tmp_path: Path) -> None:
    root = tmp_path / "root"
    root.mkdir()
    target = root / NAME
    if kind == "file":
        target.write_text("a file, not a folder\n")
    elif kind == "symlink":
        users_folder(tmp_path / "elsewhere")
        target.symlink_to(tmp_path / "elsewhere")
    else:
        target.mkdir()
        (target / "manifest.json").write_text('{"name": "my own manifest"}')
    before = tree(root)
    with pytest.raises(PublishError, match="refusing to replace"):
        check_replaceable(target)
    with pytest.raises(PublishError, match="refusing to replace"):
        publish(root, NAME, small_tables(), small_manifest())
    after = tree(root)
    assert {k: v for k, v in after.items() if not k.startswith(".locks")} == before


def test_a_build_over_a_users_folder_is_refused_before_any_stage(tmp_path: Path) -> None:
    sf = load_scenario(write_small_scenario(tmp_path))
    users = users_folder(sf.output_root / sf.scenario.name)
    before = tree(users)
    ran: list[str] = []

    def runner(name, fn, *args, **kwargs):
        ran.append(name)
        return fn(*args, **kwargs)

    with pytest.raises(PublishError, match="refusing to replace it"):
        execute_build(sf, runner)
    assert ran == [] and tree(users) == before


def test_cli_build_over_a_users_folder_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scn = write_small_scenario(tmp_path)
    users = users_folder(tmp_path / "out" / "small")
    before = tree(users)
    assert main(["build", str(scn), "--no-prefect"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"uavcover: publish error: {users}: folder exists and is not a published build")
    assert tree(users) == before
    assert not (tmp_path / "city").exists()  # refused before the synthetic city was even generated


def test_plan_over_a_previous_build_replaces_it(instance: Path, tmp_path: Path) -> None:
    out = tmp_path / "planned"
    shutil.copytree(instance, out)
    assert main(["plan", str(instance), "--strategy", "baseline", "--drones", "2", "--battery-steps", "5",
                 "--window-steps", "3", "--out", str(out)]) == 0
    assert validate_build(out)["tables"]["plans"] == 2 * 12
