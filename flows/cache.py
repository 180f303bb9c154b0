"""The stage cache: each stage's result stored as data (Parquet, ``.npy``, JSON), never as a pickle.

A cached stage result is a folder ``<cache dir>/<stage>-<key>/`` (the cache dir is
``<output_root>/.stage-cache`` unless a flow is given another one) holding:

* one file per field of the stage's result dataclass (:mod:`flows.stages`): a
  GeoDataFrame as GeoParquet, a DataFrame as Parquet, an array as ``.npy`` (written and
  read with ``allow_pickle=False``), a shapely geometry as WKB;
* ``record.json``: the format, the stage, the key, the result class's name, and per
  field its kind and file with the file's sha256, or its value inline when it is plain
  JSON (figures, radio parameters).

Loading verifies everything before it reads a table: the format, the stage, the key and
the class the registry expects (a class is never looked up by the name a record gives),
exactly the expected fields and files, each file's sha256; then it reads with readers that
execute nothing (Parquet through pyarrow, ``numpy.load(allow_pickle=False)``,
``shapely.from_wkb``, ``json``).  A record that fails any check is reported in one
WARNING line, removed and recomputed.  Nothing in the cache is ever unpickled.

What the hashes protect against: a record damaged or edited after it was written (a
truncated Parquet file, a value changed in a table, a file swapped in).  They are not a
signature: whoever can write the output root can write a consistent forged record, as
they could write a forged dataset; keep the output root writable by its owner only.

Writes are atomic: a record is written into ``<cache dir>/.tmp-<pid>-<n>/`` and renamed
into place; two builds computing the same key at once both succeed, the first rename
wins.  Keys (:func:`stage_keys`) come from inputs only, so CLI builds, Prefect deployment
runs, workers and Dask tasks that see the same scenario share every record.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import logging
import os
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd
import shapely
from shapely.geometry.base import BaseGeometry

from flows import registry, stages
from flows.digest import code_digest
from flows.inputs import InputFile, input_digests, resolve_inputs
from pipeline.config import ScenarioFile
from pipeline.dataset.publish import file_sha256

log = logging.getLogger("uavcover")

#: the cache folder's name under the output root
CACHE_DIRNAME = ".stage-cache"
#: the record layout; bump to invalidate every record
FORMAT = "uavcover-stage-cache/1"
#: bump to invalidate every cached stage (a change of what keys mean)
CACHE_VERSION = "2"
RECORD = "record.json"
MAX_RECORD_BYTES = 16 << 20
_counter = itertools.count()

#: file suffix by kind of field
_SUFFIX = {"geoparquet": ".parquet", "parquet": ".parquet", "npy": ".npy", "wkb": ".wkb"}


class CacheRecordError(Exception):
    """A record that fails a check (the message says which)."""


def cache_dir(output_root: str | os.PathLike[str]) -> Path:
    """The default stage cache of an output root: ``<output_root>/.stage-cache``."""
    return Path(output_root) / CACHE_DIRNAME


# --------------------------------------------------------------------------- keys
def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def stage_settings(sf: ScenarioFile, stage: str) -> dict[str, Any]:
    """The settings that matter to ``stage``, as JSON values (``section`` or ``section.key``)."""
    s = sf.scenario.model_dump(mode="json")
    out: dict[str, Any] = {}
    for item in registry.stage(stage).settings:
        node: Any = s
        for part in item.split("."):
            node = node[part]
        out[item] = node
    return out


def stage_code_digest(stage: str) -> str:
    """sha256 of the code the stage runs (derived from its imports: :func:`flows.digest.code_digest`)."""
    fn = registry.stage(stage).fn
    if fn is None:
        raise ValueError(f"stage {stage!r} has no function")
    return code_digest(fn)


def _versions() -> dict[str, str]:
    from flows.build import versions

    return versions()


def stage_keys(
    sf: ScenarioFile, files: Mapping[str, Path] | None = None, inputs: Mapping[str, InputFile] | None = None
) -> dict[str, str]:
    """The cache key of every computing stage of ``sf``: inputs' content, settings, upstream keys, code.

    The content of an input is every file its reader opens (:mod:`flows.inputs`: a
    shapefile's ``.dbf``, a ``.vrt``'s sources).  ``files`` is
    :func:`flows.stages.input_files` (computed when not given; call after the synthetic
    city is generated).  The versions of Python and of the main dependencies enter every
    key.  No paths, names or times.
    """
    if inputs is None:
        inputs = resolve_inputs(sf, stages.input_files(sf) if files is None else files)
    hashes = input_digests(inputs)
    versions = _versions()
    versions.pop("uavcover", None)  # the code itself enters by its digest
    keys: dict[str, str] = {}
    for st in registry.STAGES:
        if not st.cached or st.fn is None:
            continue
        doc: dict[str, Any] = {
            "cache_version": CACHE_VERSION,
            "stage": st.name,
            "settings": stage_settings(sf, st.name),
            "inputs": {k: hashes[k] for k in st.files if k in hashes},
            "upstream": {u: keys[u] for u in st.upstream},
            "code": stage_code_digest(st.name),
            "versions": versions,
        }
        if st.name == "hazard" and sf.scenario.region.bbox is None and sf.scenario.region.polygon is None:
            meta = sf.data_dir / "city.json"  # the region is the synthetic city's extent
            doc["inputs"]["city.json"] = file_sha256(meta) if meta.is_file() else None
        keys[st.name] = _sha256(json.dumps(doc, sort_keys=True))
    return keys


# --------------------------------------------------------------------------- encoding
def _plain(x: Any) -> Any:
    """``x`` as plain JSON values (numpy scalars to Python); TypeError on anything else."""
    if isinstance(x, bool | str) or x is None:
        return x
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Mapping):
        if not all(isinstance(k, str) for k in x):
            raise TypeError("a mapping with non-text keys")
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_plain(v) for v in x]
    raise TypeError(f"a value of type {type(x).__name__}")


def _kind(value: Any) -> str:
    if isinstance(value, gpd.GeoDataFrame):
        return "geoparquet"
    if isinstance(value, pd.DataFrame):
        return "parquet"
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise TypeError("an array of Python objects")
        return "npy"
    if isinstance(value, BaseGeometry):
        return "wkb"
    return "json"


def _write_field(kind: str, value: Any, path: Path) -> None:
    if kind == "geoparquet":
        value.to_parquet(path, compression="zstd")
    elif kind == "parquet":
        value.to_parquet(path, compression="zstd")
    elif kind == "npy":
        with open(path, "wb") as f:
            np.save(f, value, allow_pickle=False)
    elif kind == "wkb":
        path.write_bytes(shapely.to_wkb(value))


def _read_field(kind: str, path: Path) -> Any:
    if kind == "geoparquet":
        return gpd.read_parquet(path)
    if kind == "parquet":
        return pd.read_parquet(path)
    if kind == "npy":
        with open(path, "rb") as f:
            return np.load(f, allow_pickle=False)
    if kind == "wkb":
        return shapely.from_wkb(path.read_bytes())
    raise CacheRecordError(f"unknown field kind {kind!r}")


def result_class(stage: str) -> type:
    """The result dataclass of ``stage``, from its function's return annotation in :mod:`flows.stages`."""
    fn = registry.stage(stage).fn
    ann = getattr(fn, "__annotations__", {}).get("return")
    cls = getattr(stages, ann, None) if isinstance(ann, str) else ann
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"stage {stage!r}: return annotation {ann!r} is not a dataclass of flows.stages")
    return cls


# --------------------------------------------------------------------------- the cache
class StageCache:
    """Stage results as data under ``root`` (see the module docstring)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    def record_dir(self, stage: str, key: str) -> Path:
        return self.root / f"{stage}-{key}"

    def __contains__(self, item: tuple[str, str]) -> bool:
        return (self.record_dir(*item) / RECORD).is_file()

    # ----------------------------------------------------------------- store
    def store(self, stage: str, key: str, value: Any) -> Path | None:
        """Write ``value`` (the stage's result dataclass) as a record; return its folder.

        A value that cannot be stored as data (a field of an unexpected type) is not
        cached: one WARNING line, ``None``.
        """
        cls = result_class(stage)
        if type(value) is not cls:
            raise TypeError(f"stage {stage!r} returned {type(value).__name__}, expected {cls.__name__}")
        final = self.record_dir(stage, key)
        if (final / RECORD).is_file():
            return final
        tmp = self.root / f".tmp-{os.getpid()}-{next(_counter)}"
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            self._clean_tmp()
            tmp.mkdir()
            record = self._write(stage, key, value, tmp)
            (tmp / RECORD).write_text(json.dumps(record, allow_nan=True))
        except TypeError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            log.warning("stage %s: result not cached (%s cannot be stored as data)", stage, exc)
            return None
        except OSError as exc:  # a full disk, a file size limit: the build goes on without the record
            shutil.rmtree(tmp, ignore_errors=True)
            log.warning("stage %s: result not cached (cannot write %s: %s)", stage, self.root,
                        exc.strerror or str(exc).splitlines()[0])
            return None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        try:
            os.rename(tmp, final)
        except OSError:  # another build stored the same key first: keep theirs
            shutil.rmtree(tmp, ignore_errors=True)
        return final

    def _write(self, stage: str, key: str, value: Any, folder: Path) -> dict[str, Any]:
        fields: dict[str, Any] = {}
        for f in dataclasses.fields(value):
            v = getattr(value, f.name)
            kind = _kind(v)
            if kind == "json":
                fields[f.name] = {"kind": "json", "value": _plain(v)}
                continue
            path = folder / f"{f.name}{_SUFFIX[kind]}"
            _write_field(kind, v, path)
            fields[f.name] = {"kind": kind, "file": path.name, "sha256": file_sha256(path)}
        return {"format": FORMAT, "stage": stage, "key": key, "class": type(value).__name__, "fields": fields}

    def _clean_tmp(self) -> None:
        """Remove the temporary folders of writers that died."""
        for entry in self.root.glob(".tmp-*"):
            parts = entry.name.split("-")
            if len(parts) == 3 and parts[1].isdigit() and not _pid_alive(int(parts[1])):
                shutil.rmtree(entry, ignore_errors=True)

    # ----------------------------------------------------------------- load
    def load(self, stage: str, key: str) -> Any | None:
        """The cached result of ``stage`` at ``key``, or ``None`` (absent, or refused and removed)."""
        folder = self.record_dir(stage, key)
        if not folder.is_dir():
            return None
        try:
            return self._read(stage, key, folder)
        except CacheRecordError as exc:
            log.warning("stage %s: cache record %s refused (%s); recomputing", stage, folder, exc)
            shutil.rmtree(folder, ignore_errors=True)
            return None
        except OSError as exc:  # unreadable (permissions, I/O error): recompute, leave it to its owner
            log.warning("stage %s: cache record %s unreadable (%s); recomputing", stage, folder,
                        exc.strerror or exc.__class__.__name__)
            return None

    def _read(self, stage: str, key: str, folder: Path) -> Any:
        cls = result_class(stage)
        rec = self._record(folder)
        for name, want in (("format", FORMAT), ("stage", stage), ("key", key), ("class", cls.__name__)):
            if rec.get(name) != want:
                raise CacheRecordError(f"{name} is {rec.get(name)!r}, expected {want!r}")
        fields = rec.get("fields")
        names = [f.name for f in dataclasses.fields(cls)]
        if not isinstance(fields, dict) or sorted(fields) != sorted(names):
            raise CacheRecordError(f"fields {sorted(fields) if isinstance(fields, dict) else fields!r}, "
                                   f"expected {sorted(names)}")
        files = {RECORD}
        for name in names:
            spec = fields[name]
            if isinstance(spec, dict) and spec.get("kind") in _SUFFIX:
                files.add(f"{name}{_SUFFIX[spec['kind']]}")
        present = {p.name for p in folder.iterdir()}
        if present != files:
            raise CacheRecordError(f"files {sorted(present)}, expected {sorted(files)}")
        values = {name: self._field(folder, name, fields[name]) for name in names}
        return cls(**values)

    @staticmethod
    def _record(folder: Path) -> dict[str, Any]:
        path = folder / RECORD
        try:
            if path.stat().st_size > MAX_RECORD_BYTES:
                raise CacheRecordError(f"{RECORD} larger than {MAX_RECORD_BYTES} bytes")
            rec = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise CacheRecordError(f"{RECORD} unreadable ({exc.__class__.__name__})") from None
        if not isinstance(rec, dict):
            raise CacheRecordError(f"{RECORD} is not an object")
        return rec

    @staticmethod
    def _field(folder: Path, name: str, spec: Any) -> Any:
        if not isinstance(spec, dict):
            raise CacheRecordError(f"field {name}: not an object")
        kind = spec.get("kind")
        if kind == "json":
            return spec.get("value")
        if kind not in _SUFFIX:
            raise CacheRecordError(f"field {name}: unknown kind {kind!r}")
        expected = f"{name}{_SUFFIX[kind]}"
        if spec.get("file") != expected:
            raise CacheRecordError(f"field {name}: file {spec.get('file')!r}, expected {expected!r}")
        path = folder / expected
        if file_sha256(path) != spec.get("sha256"):
            raise CacheRecordError(f"field {name}: {expected} does not match its sha256")
        try:
            return _read_field(kind, path)
        except CacheRecordError:
            raise
        except Exception as exc:  # a file that matches its hash but is not what its kind says
            raise CacheRecordError(f"field {name}: {expected} unreadable ({exc.__class__.__name__})") from None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# --------------------------------------------------------------------------- runners
def cached_call(
    cache: StageCache, stage: str, key: str, fn: Callable[..., Any], *args: Any, **kwargs: Any
) -> tuple[Any, bool]:
    """``fn(*args, **kwargs)`` through the cache: ``(value, True)`` on a hit, else compute and store it."""
    hit = cache.load(stage, key)
    if hit is not None:
        return hit, True
    value = fn(*args, **kwargs)
    cache.store(stage, key, value)
    return value, False


class CachingRunner:
    """A :data:`flows.build.Runner` without Prefect that reads and fills the stage cache.

    ``cached`` lists the stages served from the cache.  Keys are computed at the first
    stage (after the synthetic city exists).
    """

    def __init__(self, sf: ScenarioFile, cache: StageCache | None = None, *,
                 inner: Callable[..., Any] | None = None) -> None:
        self.sf = sf
        self.inner = inner  # the runner that computes a stage (e.g. marks it on a display)
        self.cache = cache or StageCache(cache_dir(sf.output_root))
        self.keys: dict[str, str] | None = None
        self.cached: list[str] = []

    def __call__(self, name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        def compute(*a: Any, **k: Any) -> Any:
            return fn(*a, **k) if self.inner is None else self.inner(name, fn, *a, **k)

        st = registry.BY_NAME.get(name)
        if st is None or not st.cached:
            return compute(*args, **kwargs)
        if self.keys is None:
            self.keys = stage_keys(self.sf)
        value, hit = cached_call(self.cache, name, self.keys[name], compute, *args, **kwargs)
        if hit:
            self.cached.append(name)
        return value
