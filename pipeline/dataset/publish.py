"""Stage 8: publish a build whole or not at all.

A build writes every table into a staging folder beside the target
(``ROOT/.staging/<name>-<pid>-<n>``), re-reads each one and validates it against the
contract (``schemas.validate``), hashes its content, writes ``manifest.json``, and only
then swaps the staging folder into ``ROOT/<name>``:

* with Linux ``renameat2(RENAME_EXCHANGE)`` the swap of the old and the new folder is
  one atomic step: a reader sees the previous build or the new one, never a mix;
* where that call is missing (other kernels/OSes) the old folder is renamed away and the
  new one renamed in: two atomic renames, with a gap of microseconds in which the name
  is absent (never a partial build).

The previous build is then moved to ``ROOT/.history/<name>/<published time>`` (setting
``publish.keep_history``) or deleted; so only a previous build may stand at ``ROOT/<name>``:
a user's folder, a file, or a build holding files that are not its own is refused in one
line and left untouched (:func:`check_replaceable`).  Every build holds every table of the
contract, a copy of ``CONTRACT.md`` and a manifest that passes
:func:`schemas.validate_manifest`; reading one back goes through
:mod:`pipeline.dataset.read`.  A file lock (``ROOT/.locks/<name>.lock``), held
from the first staged byte to the swap, stops two builds of the same scenario from
publishing over each other: the second waits up to ``lock_timeout_s`` and then refuses
with a clear message.  Each publish first removes the staging folders of killed builds
(:func:`clean_stale_staging`: a folder whose pid is dead).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import datetime as _dt
import errno
import itertools
import json
import os
import shutil
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from filelock import FileLock, Timeout

from pipeline.dataset.read import validate_build
from pipeline.dataset.tables import (
    CONTRACT_NAME,
    MANIFEST,
    file_sha256,
    read_table,
    table_content_sha256,
    write_table,
)
from pipeline.errors import PublishError, SchemaError
from schemas import CONTRACT_VERSION, REQUIRED_TABLES, TABLES, contract_text, validate, validate_all, validate_manifest

__all__ = [
    "MANIFEST", "PublishResult", "check_replaceable", "check_root", "clean_stale_staging", "file_sha256", "publish",
    "read_dataset", "read_table", "scenario_lock", "table_content_sha256", "validate_dataset", "write_table",
]

_counter = itertools.count()

#: ``uavcover validate``'s check (kept here under its old name for callers of this module)
validate_dataset = validate_build


def read_dataset(folder: str | Path) -> dict[str, pd.DataFrame]:
    """Every contract table present in a folder, read without checks (to re-publish them)."""
    folder = Path(folder)
    return {n: read_table(folder, n) for n, t in TABLES.items() if (folder / t.filename).is_file()}


# ---------------------------------------------------------------------------- swap
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _renameat2_exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths (Linux >= 3.15). False if unsupported."""
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return False
    libc = ctypes.CDLL(libc_name, use_errno=True)
    fn = getattr(libc, "renameat2", None)
    if fn is None:
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(a))


def _swap_into_place(staging: Path, target: Path) -> Path | None:
    """Move ``staging`` to ``target``; return where the previous build now is (or None)."""
    if not target.exists():
        os.rename(staging, target)
        return None
    if _renameat2_exchange(staging, target):
        return staging  # the old build now lives at the staging path
    old = staging.with_name(staging.name + ".old")
    os.rename(target, old)
    os.rename(staging, target)
    return old


# ---------------------------------------------------------------------------- publish
@dataclass
class PublishResult:
    path: Path
    manifest: dict[str, Any]
    previous: Path | None

    @property
    def figures(self) -> dict[str, Any]:
        """The publish stage's figures (its progress line): tables written, where the previous build went."""
        return {"tables": len(self.manifest.get("tables", {})),
                "previous": "none" if self.previous is None else str(self.previous)}


#: the per-scenario locks this process holds (re-entrant: a build that already holds the
#: lock, e.g. around all its stages, can publish without waiting on itself)
_held: dict[str, FileLock] = {}


@contextlib.contextmanager
def scenario_lock(root: Path, name: str, timeout_s: float = 0.0) -> Iterator[None]:
    """Hold the per-scenario publish lock; refuse clearly if another build holds it.

    The lock is ``ROOT/.locks/<name>.lock`` (an OS file lock: released by the kernel when
    its holder dies, so a killed build never leaves a stale lock).  Re-entrant within one
    process.
    """
    locks = Path(root) / ".locks"
    locks.mkdir(parents=True, exist_ok=True)
    key = str((locks / f"{name}.lock").resolve())
    lock = _held.get(key)
    if lock is None:
        lock = _held[key] = FileLock(key, thread_local=False)
    try:
        lock.acquire(timeout=timeout_s)
    except Timeout:
        raise PublishError(
            f"another build of scenario {name!r} holds the lock (waited {timeout_s:g} s); "
            "try again when it has finished",
            path=locks / f"{name}.lock",
        ) from None
    try:
        yield
    finally:
        lock.release()


def _pid_alive(pid: int) -> bool:
    """True if a process ``pid`` exists (signal 0 probes without sending anything)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _staging_owner(entry: Path, name: str) -> int | None:
    """The pid in a staging folder's name ``<name>-<pid>-<n>[.old]`` (None if not ours)."""
    stem = entry.name[: -len(".old")] if entry.name.endswith(".old") else entry.name
    if not stem.startswith(name + "-"):
        return None
    parts = stem[len(name) + 1:].split("-")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        return None
    return int(parts[0])


def clean_stale_staging(root: str | Path, name: str, *, keep_history: bool = True) -> list[Path]:
    """Remove the staging leftovers of killed builds of scenario ``name``; return them.

    A folder ``ROOT/.staging/<name>-<pid>-<n>`` whose process is gone is a build that was
    killed before (or while) swapping: it is deleted.  Two leftovers are builds that were
    published, and are put back instead:

    * killed between the two renames of the non-atomic fallback swap (``ROOT/<name>``
      absent, the previous build left at ``<staging>.old``): moved back into place;
    * killed after the atomic exchange but before the history move (a complete folder
      whose ``published_utc`` is older than the current build's): moved to ``.history``
      (when ``keep_history``).

    Folders of live processes (a concurrent build) are left alone.
    """
    root = Path(root)
    staging_parent = root / ".staging"
    target = root / name
    removed: list[Path] = []
    if not staging_parent.is_dir():
        return removed
    for entry in sorted(staging_parent.iterdir()):
        pid = _staging_owner(entry, name)
        if pid is None or pid == os.getpid() or _pid_alive(pid):
            continue
        if entry.name.endswith(".old") and not target.exists() and (entry / MANIFEST).is_file():
            os.rename(entry, target)  # restore the previous build
            continue
        if keep_history and _was_published_before(entry, target):
            hist = root / ".history" / name
            hist.mkdir(parents=True, exist_ok=True)
            kept = hist / _previous_stamp(entry)
            if not kept.exists():
                os.rename(entry, kept)
                continue
        shutil.rmtree(entry, ignore_errors=True)
        removed.append(entry)
    return removed


def _was_published_before(folder: Path, target: Path) -> bool:
    """True if ``folder`` holds a whole build stamped strictly before the one at ``target``."""
    try:
        old = json.loads((folder / MANIFEST).read_text()).get("published_utc")
        new = json.loads((target / MANIFEST).read_text()).get("published_utc")
    except (OSError, ValueError):
        return False
    return isinstance(old, str) and isinstance(new, str) and old < new


def check_root(root: Path) -> None:
    """Create the output root if needed; PublishError if it cannot be written."""
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PublishError(f"output root cannot be created ({exc.strerror})", path=root) from None
    if not os.access(root, os.W_OK | os.X_OK):
        raise PublishError("output root is not writable", path=root)


def _build_files(manifest: Mapping[str, Any]) -> set[str]:
    """The names a published build's folder may hold: its manifest, tables and listed files."""
    tables = manifest.get("tables", {})
    names = tables if isinstance(tables, Mapping) else {}
    files = manifest.get("files", {})
    return {MANIFEST, *(f"{t}.parquet" for t in names), *(TABLES[t].filename for t in TABLES),
            *(files if isinstance(files, Mapping) else {})}


def check_replaceable(target: str | Path) -> None:
    """Refuse, in one line, to publish over anything but a previous build at ``target``.

    ``target`` may be absent, or a folder holding a published build: a ``manifest.json``
    with a ``contract_version`` and ``tables``, and no file that is not part of that build
    (its tables and the files its manifest lists).  Anything else (a user's folder, a file,
    a symbolic link, a build someone added notes to) is left untouched and refused with
    :class:`PublishError`: publishing moves the previous build to ``.history`` or deletes
    it, which must never happen to a user's files.
    """
    target = Path(target)
    hint = "choose another output folder (--out) or scenario name, or move it away"
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        raise PublishError(f"exists and is not a build folder; refusing to replace it: {hint}", path=target)
    if not target.exists():
        return
    try:
        manifest = json.loads((target / MANIFEST).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PublishError(f"folder exists and is not a published build (no manifest.json); refusing to replace "
                           f"it: {hint}", path=target) from None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        raise PublishError(f"folder's manifest.json is unreadable: not a build this tool may replace: {hint}",
                           path=target) from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("contract_version"), str) \
            or not isinstance(manifest.get("tables"), dict):
        raise PublishError("folder's manifest.json has no contract_version and tables: not a published build; "
                           f"refusing to replace it: {hint}", path=target)
    foreign = sorted(p.name for p in target.iterdir() if p.name not in _build_files(manifest))
    if foreign:
        raise PublishError(f"the previous build holds {len(foreign)} file(s) that are not part of it, e.g. "
                           f"{foreign[:5]}; refusing to replace (or delete) them: move them out of the build first",
                           path=target)


def publish(
    root: str | Path,
    name: str,
    tables: Mapping[str, pd.DataFrame],
    manifest: Mapping[str, Any],
    *,
    keep_history: bool = True,
    lock_timeout_s: float = 0.0,
    extra_files: Mapping[str, bytes] | None = None,
) -> PublishResult:
    """Write, re-read, validate and hash every table, then swap the build into place.

    ``tables`` must hold every table of the contract (:data:`schemas.REQUIRED_TABLES`).
    ``manifest`` is completed with ``contract_version``, ``tables`` (per-table content
    sha256, file sha256 and rows), ``files`` (the copy of ``CONTRACT.md`` and the
    ``extra_files``, with their sha256) and ``published_utc``, and must then pass
    :func:`schemas.validate_manifest`.  Nothing is visible under ``ROOT/name`` unless every
    step succeeded; the staging folder is removed on failure.  ``ROOT/name`` may only hold
    a previous build (:func:`check_replaceable`).
    """
    root = Path(root).resolve()
    check_root(root)
    missing = [t for t in REQUIRED_TABLES if t not in tables]
    unknown = sorted(set(tables) - set(TABLES))
    if missing or unknown:
        raise SchemaError(f"a build publishes every contract table: missing {missing}, unknown {unknown}",
                          field=(missing or unknown)[0])
    validate_all(tables)
    try:
        with scenario_lock(root, name, lock_timeout_s):
            check_replaceable(root / name)
            clean_stale_staging(root, name, keep_history=keep_history)
            return _publish_locked(root, name, tables, manifest, keep_history, extra_files)
    except OSError as exc:  # lock/staging folders cannot be made (disk full, read-only)
        raise PublishError(f"could not write the build ({exc.strerror or exc})", path=root / name) from None


def _stage_tables(tables: Mapping[str, pd.DataFrame], staging: Path) -> dict[str, Any]:
    """Write each table, re-read and re-validate it; return the manifest's ``tables`` entry."""
    table_meta: dict[str, Any] = {}
    for tname in sorted(tables):
        path = write_table(tname, tables[tname], staging)
        back = read_table(staging, tname)
        validate(tname, back)
        table_meta[tname] = {
            "sha256": table_content_sha256(back),
            "file_sha256": file_sha256(path),
            "rows": int(len(back)),
        }
    return table_meta


def _stage_files(extra_files: Mapping[str, bytes] | None, staging: Path) -> dict[str, str]:
    """Write ``CONTRACT.md`` and the extra files; return ``{name: sha256}`` (the manifest's ``files``)."""
    files = {CONTRACT_NAME: contract_text(), **dict(extra_files or {})}
    taken = {MANIFEST, *(t.filename for t in TABLES.values())}
    out = {}
    for fname, data in files.items():
        if fname in taken or "/" in fname or fname.startswith("."):
            raise SchemaError(f"extra file name {fname!r} is a table's, the manifest's or not a plain name",
                              field="extra_files")
        (staging / fname).write_bytes(data)
        out[fname] = file_sha256(staging / fname)
    return out


def _write_manifest(staging: Path, man: Mapping[str, Any]) -> None:
    """Validate the completed manifest and write it (fsync'd) into the staging folder."""
    try:
        validate_manifest(man)
    except SchemaError as exc:
        exc.field = f"manifest.{exc.field}" if exc.field else "manifest"
        raise
    text = json.dumps(man, indent=2, sort_keys=True, default=_json_default)
    with open(staging / MANIFEST, "w", encoding="utf-8") as f:
        f.write(text + "\n")
        f.flush()
        os.fsync(f.fileno())
    _fsync_dir(staging)


def _retire_previous(root: Path, name: str, previous: Path | None, keep_history: bool) -> Path | None:
    """Move the build that was replaced to ``ROOT/.history/<name>/<its published time>`` (or delete it)."""
    if previous is None:
        return None
    if not keep_history:
        shutil.rmtree(previous, ignore_errors=True)
        return None
    hist = root / ".history" / name
    hist.mkdir(parents=True, exist_ok=True)
    stamp = _previous_stamp(previous)
    kept = hist / stamp
    n = 1
    while kept.exists():
        kept = hist / f"{stamp}-{n}"
        n += 1
    os.rename(previous, kept)
    return kept


def _publish_locked(
    root: Path,
    name: str,
    tables: Mapping[str, pd.DataFrame],
    manifest: Mapping[str, Any],
    keep_history: bool,
    extra_files: Mapping[str, bytes] | None,
) -> PublishResult:
    """:func:`publish` once the scenario lock is held."""
    staging_parent = root / ".staging"
    staging_parent.mkdir(exist_ok=True)
    staging = staging_parent / f"{name}-{os.getpid()}-{next(_counter)}"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    target = root / name
    try:
        man = dict(manifest)
        man["tables"] = _stage_tables(tables, staging)
        man["files"] = _stage_files(extra_files, staging)
        man["contract_version"] = CONTRACT_VERSION
        man["scenario"] = name
        man["published_utc"] = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        _write_manifest(staging, man)
        check_replaceable(target)  # again: a user may have put a file into the old build meanwhile
        previous = _swap_into_place(staging, target)
        _fsync_dir(root)
        kept = _retire_previous(root, name, previous, keep_history)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise PublishError(f"could not write the build ({exc.strerror or exc})", path=root / name) from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return PublishResult(path=target, manifest=man, previous=kept)


def _previous_stamp(folder: Path) -> str:
    try:
        m = json.loads((folder / MANIFEST).read_text())
        return str(m.get("published_utc", "unknown")).replace(":", "")
    except (OSError, ValueError):
        return "unknown"


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _json_default(o: Any) -> Any:
    if hasattr(o, "item"):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, set | frozenset | tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
