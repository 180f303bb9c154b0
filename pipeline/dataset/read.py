"""Checked reading of a published build: the one way notebooks, reports and `validate` read one.

Before a single table reaches a caller, :func:`check_build` makes sure the folder is a
whole, unedited build of the contract (``schemas/CONTRACT.md``):

1. the folder exists and holds ``manifest.json`` (else :class:`InputError`: not a build);
2. the manifest parses, is of this code's contract major version, lists ``tables`` as an
   object keyed by table name and holds the required ``parameters``
   (:func:`schemas.validate_manifest`);
3. it lists **every table of the contract** (:data:`schemas.REQUIRED_TABLES`), not only
   the ones it happens to name, and no table the contract does not know;
4. every table file is there, and no other file is (hidden files aside);
5. every table file, and every other file the manifest lists (``files``: the copy of
   ``CONTRACT.md``), has the sha256 the manifest records.  A table file re-encoded with the
   same content (same :func:`table_content_sha256`) is accepted.

Anything wrong is one :class:`SchemaError` naming the file (and the table or key).
:func:`read_build` then reads the tables asked for, validates each against its schema and,
when all are read, the references between them; :func:`validate_build` is
``uavcover validate``: every table, every check.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline.dataset.tables import MANIFEST, file_sha256, read_table, table_content_sha256
from pipeline.errors import InputError, SchemaError
from schemas import REQUIRED_TABLES, TABLES, validate, validate_all, validate_manifest


@dataclass(frozen=True)
class CheckedBuild:
    """A build folder that passed :func:`check_build`: its path and its manifest."""

    folder: Path
    manifest: dict[str, Any]

    def path(self, table: str) -> Path:
        return self.folder / TABLES[table].filename


def _load_manifest(folder: Path) -> dict[str, Any]:
    """Steps 1 and 2: the folder, its manifest, the manifest's own structure."""
    if not folder.is_dir():
        raise InputError("dataset folder not found: expected a published build", path=folder)
    mpath = folder / MANIFEST
    if not mpath.is_file():
        present = sorted(p.name for p in folder.iterdir())[:10]
        raise InputError(f"manifest.json missing: not a published build; files present: {present}", path=folder)
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise SchemaError(f"manifest.json is not valid JSON ({type(exc).__name__}: {exc})", path=mpath) from None
    try:
        validate_manifest(manifest)
    except SchemaError as exc:
        exc.path = str(mpath)
        raise
    return manifest


def _check_table_list(folder: Path, manifest: Mapping[str, Any]) -> None:
    """Steps 3 and 4: the contract's full table list, in the manifest and on disk, and nothing else."""
    mpath = folder / MANIFEST
    listed = manifest["tables"]
    unknown = sorted(set(listed) - set(TABLES))
    if unknown:
        raise SchemaError(f"manifest lists tables the contract does not know: {unknown}", path=mpath,
                          field=unknown[0])
    unlisted = [t for t in REQUIRED_TABLES if t not in listed]
    if unlisted:
        raise SchemaError(f"manifest does not list table(s) {unlisted}: a build holds every contract table "
                          f"({len(REQUIRED_TABLES)}); the build is incomplete or its manifest was edited",
                          path=mpath, field=unlisted[0])
    for t in REQUIRED_TABLES:
        if not (folder / TABLES[t].filename).is_file():
            raise SchemaError("table file missing", path=folder / TABLES[t].filename, field=t)
    files = manifest.get("files", {})
    for name in files:
        if not (folder / name).is_file():
            raise SchemaError("file listed in the manifest is missing", path=folder / name, field=f"files.{name}")
    known = {MANIFEST, *(TABLES[t].filename for t in REQUIRED_TABLES), *files}
    foreign = sorted(p.name for p in folder.iterdir() if p.name not in known and not p.name.startswith("."))
    if foreign:
        raise SchemaError(f"{len(foreign)} file(s) not part of the published build, e.g. {foreign[:5]}; "
                          "a published build is never edited: move them elsewhere", path=folder,
                          field=foreign[0])


def _check_hashes(folder: Path, manifest: Mapping[str, Any]) -> None:
    """Step 5: every table file and listed file has the sha256 the manifest records."""
    for t in REQUIRED_TABLES:
        meta = manifest["tables"][t]
        path = folder / TABLES[t].filename
        if meta.get("file_sha256") == file_sha256(path):
            continue
        df = read_table(folder, t)
        if table_content_sha256(df) != meta["sha256"]:
            _schema_error_first(t, df, path)
            raise SchemaError("content hash differs from the manifest's: the table was changed after publishing",
                              path=path, field=t)
    for name, digest in manifest.get("files", {}).items():
        if file_sha256(folder / name) != digest:
            raise SchemaError("file differs from the manifest's sha256: it was changed after publishing",
                              path=folder / name, field=f"files.{name}")


def _schema_error_first(name: str, df: pd.DataFrame, path: Path) -> None:
    """A changed table that also breaks its schema: say how (``throughput.snr_db: column missing``)."""
    try:
        validate(name, df)
    except SchemaError as exc:
        exc.path = str(path)
        exc.message += " (and its content hash differs from the manifest's: changed after publishing)"
        raise


def check_build(folder: str | os.PathLike[str]) -> CheckedBuild:
    """Check that ``folder`` is a whole, unedited published build (steps 1-5); read no table."""
    folder = Path(folder)
    manifest = _load_manifest(folder)
    _check_table_list(folder, manifest)
    _check_hashes(folder, manifest)
    return CheckedBuild(folder=folder, manifest=manifest)


def read_build(
    folder: str | os.PathLike[str],
    tables: Iterable[str] | None = None,
    *,
    check_schema: bool = True,
) -> dict[str, Any]:
    """Read a published build after :func:`check_build`: ``{table: DataFrame, ..., "manifest": dict}``.

    Parameters
    ----------
    folder:
        A published build (``<output root>/<scenario>/``).
    tables:
        The tables to read (default: every table of the contract).  The whole build is
        checked (every file's hash) whichever are read.
    check_schema:
        Validate each table read against its schema (and, when every table is read, the
        references between them).

    Raises
    ------
    InputError
        The folder is missing or holds no ``manifest.json``.
    SchemaError
        Anything else: a table missing, unlisted, changed, unreadable or breaking the contract.
    """
    build = check_build(folder)
    names = list(REQUIRED_TABLES) if tables is None else list(tables)
    unknown = sorted(set(names) - set(TABLES))
    if unknown:
        raise SchemaError(f"no such table(s) {unknown}; tables: {list(TABLES)}", field=unknown[0])
    out: dict[str, Any] = {"manifest": build.manifest}
    frames: dict[str, pd.DataFrame] = {}
    for name in names:
        df = read_table(build.folder, name)
        if check_schema:
            try:
                validate(name, df)
            except SchemaError as exc:
                exc.path = str(build.path(name))
                raise
        frames[name] = df
    if check_schema and set(frames) >= set(REQUIRED_TABLES):
        validate_all(frames)
    out.update(frames)
    return out


def validate_build(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """``uavcover validate``: every check of :func:`read_build` on every table, plus content hashes.

    Returns ``{"contract_version", "tables": {name: rows}}`` when all is well.
    """
    build = read_build(folder)
    manifest = build["manifest"]
    for name in REQUIRED_TABLES:
        if table_content_sha256(build[name]) != manifest["tables"][name]["sha256"]:
            raise SchemaError("content hash differs from the manifest's: the table was changed after publishing",
                              path=Path(folder) / TABLES[name].filename, field=name)
    return {"contract_version": manifest["contract_version"],
            "tables": {n: len(build[n]) for n in REQUIRED_TABLES}}
