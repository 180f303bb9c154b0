"""Malformed and hostile inputs: each gives ONE clear line naming the file and the problem,
exit status 2, no traceback (unless --verbose), and nothing published.

The cases live in tests/bad_inputs.py (one function per input); they run through
``flows.cli.main`` in-process, two of them also as a real ``uavcover`` subprocess.
"""

from __future__ import annotations

import bz2
import json
import logging
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from flows.cli import main
from pipeline.dataset.publish import validate_dataset
from pipeline.dataset.read import read_build
from pipeline.errors import InputError, UavcoverError
from pipeline.ingest._archive import check_archive
from pipeline.ingest._xml import check_xml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bad_inputs as bi  # noqa: E402

UAVCOVER = Path(sys.executable).with_name("uavcover")


@pytest.fixture(scope="session")
def city(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small synthetic city's input files (generated once)."""
    from pipeline.ingest.synthetic import generate_city

    out = tmp_path_factory.mktemp("city")
    generate_city(out, seed=0, scale=0.25)
    return out


@pytest.fixture(scope="session")
def good_build(city: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One good published build of the small scenario (copied in as 'the previous build')."""
    tmp = tmp_path_factory.mktemp("good")
    scn = bi.setup(tmp, city)
    assert main(["build", str(scn), "--no-prefect"]) == 0
    _drop_log_handlers()
    return tmp / "out" / bi.NAME


def _drop_log_handlers() -> None:
    """The build's log handler holds the stream of the test that created it: drop it."""
    log = logging.getLogger("uavcover")
    for h in list(log.handlers):
        log.removeHandler(h)


@pytest.fixture(autouse=True)
def _fresh_logging():
    _drop_log_handlers()
    yield
    _drop_log_handlers()


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("uavcover:")]


@pytest.mark.parametrize("case", bi.CASES, ids=[c.id for c in bi.CASES])
def test_bad_input_gives_one_clear_line_and_publishes_nothing(
    case: bi.Case, city: Path, good_build: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    idx = bi.CASES.index(case)
    bad = case.make(tmp_path, city)
    keep_previous = bad.out is not None and idx % 2 == 0 and tmp_path in bad.out.parents and bad.out.parent.is_dir()
    if keep_previous:  # half the cases: a previous build is there and must stay untouched
        shutil.copytree(good_build, bad.out / bi.NAME)
        before = (bad.out / bi.NAME / "manifest.json").read_bytes()
    capsys.readouterr()
    rc = main(bad.args)
    err = capsys.readouterr().err
    lines = _error_lines(err)
    assert rc == bad.exit_code, err
    assert len(lines) == 1, err
    line = lines[0]
    if bad.names_file:
        assert bad.names_file in line, line
    line = line.replace(str(tmp_path), "$TMP")  # fragments must be in the message, not the path
    assert line.startswith(f"uavcover: {bad.kind}: "), line
    for frag in bad.expect:
        assert frag.lower() in line.lower(), (frag, line)
    for text in bad.absent:
        assert text not in err, (text, err)
    assert "Traceback" not in err
    if bad.out is not None:
        target = bad.out / bi.NAME
        if keep_previous:
            assert (target / "manifest.json").read_bytes() == before
            validate_dataset(target)
        else:
            assert not target.exists()
        staging = bad.out / ".staging"
        assert not staging.exists() or not any(staging.iterdir())


def test_catalogue_is_large_and_ids_unique() -> None:
    ids = [c.id for c in bi.CASES]
    assert len(ids) >= 25 and len(set(ids)) == len(ids)


def test_verbose_adds_the_traceback(city: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = bi.dem_truncated(tmp_path, city)
    assert main(["--verbose", *bad.args]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and len(_error_lines(err)) == 1


@pytest.mark.parametrize("make", [bi.osm_billion_laughs_bz2, bi.tracts_zip_bomb_claimed])
def test_hostile_input_through_a_real_subprocess(make, city: Path, tmp_path: Path) -> None:
    bad = make(tmp_path, city)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    proc = subprocess.run([str(UAVCOVER), *bad.args], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2, proc.stderr
    lines = _error_lines(proc.stderr)
    assert len(lines) == 1 and bad.names_file in lines[0], proc.stderr
    assert all(f.lower() in lines[0].lower() for f in bad.expect), lines[0]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out" / bi.NAME).exists()


# ----------------------------------------------------------------------------- the guards alone
def test_check_archive_accepts_a_real_shapefile_zip(shared_data: Path) -> None:
    s = check_archive(shared_data / "sf" / "roads" / "sf_lines.zip")
    assert s.members >= 4 and s.total_bytes > s.compressed_bytes > 0 and 1 < s.max_ratio < 200


def test_check_archive_limits(tmp_path: Path) -> None:
    p = tmp_path / "a.zip"
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("a.dbf", os.urandom(3 << 20))  # incompressible: ratio ~1
    assert check_archive(p).max_ratio < 1.1
    with pytest.raises(InputError, match="more than the 1,000,000 accepted"):
        check_archive(p, max_total_bytes=1_000_000)
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("z.dbf", b"\0" * (2 << 20))
    with pytest.raises(InputError, match="zip bomb") as e:
        check_archive(p, max_ratio=50)
    assert e.value.field == "z.dbf" and str(p) in str(e.value)


def test_check_xml_accepts_real_osm_and_matsim(shared_data: Path) -> None:
    check_xml(shared_data / "osm" / "West-Oakland.osm.bz2")
    check_xml(shared_data / "matsim" / "equil" / "events.xml.gz")
    net = shared_data / "matsim" / "equil" / "network.xml.gz"
    check_xml(net, allow_external_dtd=True)  # a bare <!DOCTYPE network SYSTEM "...dtd">
    with pytest.raises(InputError, match="DOCTYPE"):
        check_xml(net)


def test_check_xml_is_not_fooled(tmp_path: Path) -> None:
    # a "<root>" hidden in a comment must not end the scan before the DTD
    p = tmp_path / "a.osm"
    p.write_text('<?xml version="1.0"?>\n<!-- <osm> -->\n<!DOCTYPE osm [<!ENTITY a "b">]>\n<osm>&a;</osm>\n')
    with pytest.raises(InputError, match="DOCTYPE"):
        check_xml(p, allow_external_dtd=True)
    # an entity without a DOCTYPE line, bz2-compressed under a misleading suffix
    q = tmp_path / "b.xml"
    q.write_bytes(bz2.compress(b'<?xml version="1.0"?>\n<!ENTITY x "y">\n<osm/>\n'))
    with pytest.raises(InputError, match="ENTITY"):
        check_xml(q)
    # a prolog padded beyond the scanned head is refused, not waved through
    r = tmp_path / "c.osm"
    r.write_text('<?xml version="1.0"?>\n' + "<!-- pad -->\n" * 2000 + "<osm/>\n")
    with pytest.raises(InputError, match="oversized prolog"):
        check_xml(r, head_bytes=4096)
    check_xml(r)  # within the default head it is fine


# ----------------------------------------------------------------------------- `uavcover validate`
def _edit_manifest(folder: Path, fn) -> None:
    p = folder / "manifest.json"
    man = json.loads(p.read_text())
    fn(man)
    p.write_text(json.dumps(man, indent=2))


def _edit_value(folder: Path) -> tuple[str, str]:
    import pandas as pd

    p = folder / "vehicles.parquet"
    df = pd.read_parquet(p)
    df.loc[0, "vehicles"] = df.loc[0, "vehicles"] + 1.0
    df.to_parquet(p, index=False)
    return "schema error", "content hash differs"


def _truncate_table(folder: Path) -> tuple[str, str]:
    p = folder / "throughput.parquet"
    p.write_bytes(p.read_bytes()[:500])
    return "schema error", "unreadable Parquet"


def _drop_manifest(folder: Path) -> tuple[str, str]:
    (folder / "manifest.json").unlink()
    return "input error", "manifest.json missing: not a published build"


def _drop_table(folder: Path) -> tuple[str, str]:
    (folder / "zones.parquet").unlink()
    return "schema error", "table file missing"


def _drop_table_and_its_entry(folder: Path) -> tuple[str, str]:
    """A table deleted together with its manifest entry: the contract's list still requires it."""
    (folder / "zones.parquet").unlink()
    _edit_manifest(folder, lambda m: m["tables"].pop("zones"))
    return "schema error", "manifest does not list table(s) ['zones']"


def _unlist_a_tampered_table(folder: Path) -> tuple[str, str]:
    """A table edited, then its entry removed so that no hash is there to disagree."""
    _edit_value(folder)
    _edit_manifest(folder, lambda m: m["tables"].pop("vehicles"))
    return "schema error", "manifest does not list table(s) ['vehicles']"


def _tables_as_a_list(folder: Path) -> tuple[str, str]:
    _edit_manifest(folder, lambda m: m.update(tables=sorted(m["tables"])))
    return "schema error", "tables: expected an object keyed by table name, got a JSON array"


def _hash_of_plans_edited(folder: Path) -> tuple[str, str]:
    def edit(m: dict) -> None:
        m["tables"]["plans"]["sha256"] = "0" * 64
        m["tables"]["plans"]["file_sha256"] = "0" * 64

    _edit_manifest(folder, edit)
    return "schema error", "plans: content hash differs"


def _foreign_file(folder: Path) -> tuple[str, str]:
    (folder / "notes.txt").write_text("my notes\n")
    return "schema error", "not part of the published build"


def _contract_edited(folder: Path) -> tuple[str, str]:
    p = folder / "CONTRACT.md"
    p.write_text(p.read_text().replace("μ̄(a,k) = mean", "μ̄(a,k) = median"))
    return "schema error", "CONTRACT.md: files.CONTRACT.md: file differs"


def _old_contract_major(folder: Path) -> tuple[str, str]:
    _edit_manifest(folder, lambda m: m.update(contract_version="0.9"))
    return "schema error", "built for contract 0.9"


SPOILS = [_edit_value, _truncate_table, _drop_manifest, _drop_table, _drop_table_and_its_entry,
          _unlist_a_tampered_table, _tables_as_a_list, _hash_of_plans_edited, _foreign_file, _contract_edited,
          _old_contract_major]


@pytest.mark.parametrize("spoil", SPOILS, ids=[f.__name__.strip("_") for f in SPOILS])
def test_validate_and_readers_refuse_a_spoiled_build(spoil, good_build: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """`validate`, `report` and the checked reader (notebooks) all refuse, in the same one line."""
    folder = tmp_path / bi.NAME
    shutil.copytree(good_build, folder)
    assert main(["validate", str(folder)]) == 0
    capsys.readouterr()
    kind, expect = spoil(folder)
    for argv in (["validate", str(folder)], ["report", str(folder), "--out", str(tmp_path / "rep")]):
        assert main(argv) == 2, argv
        lines = _error_lines(capsys.readouterr().err)
        assert len(lines) == 1 and lines[0].startswith(f"uavcover: {kind}: ") and expect in lines[0], lines
        assert str(folder) in lines[0]
    assert not (tmp_path / "rep").exists()  # nothing drawn
    with pytest.raises(UavcoverError, match=re.escape(expect)):
        read_build(folder, ["metrics"])  # a notebook reading one table checks the whole build first


def test_validate_of_a_missing_dataset_is_an_input_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(tmp_path / "nope")]) == 2
    lines = _error_lines(capsys.readouterr().err)
    assert lines == [f"uavcover: input error: {tmp_path / 'nope'}: dataset folder not found: expected a published "
                     "build"]
