"""Every file a reader opens for an input, and their hashes (cache keys and the manifest).

A scenario names one file per input (``people.tracts = "tracts.shp"``), but the reader
opens more: a shapefile's ``.shx``, ``.dbf`` (the attributes: the GEOIDs), ``.prj`` and
``.cpg``; a raster's ``.aux.xml`` and world file; a GDAL virtual file's (``.vrt``)
sources, each with its own companions; every file of a folder given as a data source.
:func:`input_parts` lists them; :func:`input_digests` hashes them, so that fixing the
GEOIDs in ``tracts.dbf`` alone changes the people stage's key and the manifest's hash.

A ``.vrt`` obeys the inputs-inside-``data_dir`` rule of
:meth:`pipeline.config.ScenarioFile.input_path` for each of its sources: a source that
resolves outside the data folder (or, for a ``.vrt`` given by absolute path outside it,
outside the ``.vrt``'s own folder), a remote source (``/vsicurl/``, ``http://``, ...) and
a Python pixel function (code GDAL would run) are refused in one line naming the setting.
The ``.vrt`` is checked for DTDs and entities (:func:`pipeline.ingest._xml.check_xml`)
before it is parsed.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.config import ScenarioFile
from pipeline.dataset.publish import file_sha256
from pipeline.errors import ConfigError, InputError
from pipeline.ingest._xml import check_xml

#: the files of one shapefile, by extension after the stem (GDAL's shapefile driver)
SHAPEFILE_PARTS = (".shp", ".shx", ".dbf", ".prj", ".cpg", ".qpj", ".sbn", ".sbx", ".qix", ".fbn", ".fbx",
                   ".ain", ".aih", ".atx", ".ixs", ".mxs", ".shp.xml")
#: sidecar files GDAL reads beside a raster (PAM metadata, world files, overviews, masks)
RASTER_SIDECARS = (".aux.xml", ".ovr", ".msk")
WORLD_FILES = (".tfw", ".tifw", ".wld", ".hgw", ".prj")
RASTER_SUFFIXES = (".tif", ".tiff", ".hgt", ".img", ".asc", ".dem", ".nc", ".vrt")
#: VRT elements that name a source file (raster VRT, warped VRT, OGR VRT)
_VRT_SOURCE_TAGS = ("SourceFilename", "SourceDataset", "SrcDataSource")
_REMOTE = ("/vsicurl", "/vsis3", "/vsigs", "/vsiaz", "/vsiadls", "/vsioss", "/vsiswift", "/vsihdfs",
           "/vsiwebhdfs", "http://", "https://", "ftp://")
_VSI_LOCAL = ("/vsizip/", "/vsitar/", "/vsigzip/")
MAX_VRT_DEPTH = 8


@dataclass
class InputFile:
    """One input: the file the scenario names and every file a reader opens for it."""

    key: str
    path: Path
    parts: list[Path] = field(default_factory=list)  # path first (when a file), then the others, sorted

    def digests(self) -> dict[str, str]:
        """sha256 of each part, by its path relative to the input's folder."""
        base = self.path if self.path.is_dir() else self.path.parent
        return {_rel(p, base): file_sha256(p) for p in self.parts}

    def sha256(self) -> str:
        """One digest for the input: the file's own hash when it is one file, else the hash of all parts."""
        d = self.digests()
        if self.path.is_file() and len(d) == 1:
            return next(iter(d.values()))
        return hashlib.sha256("\n".join(f"{k}\t{v}" for k, v in sorted(d.items())).encode()).hexdigest()


def _rel(p: Path, base: Path) -> str:
    try:
        return p.relative_to(base).as_posix()
    except ValueError:
        return str(p)


def _siblings(path: Path, suffixes: tuple[str, ...], *, stem: str) -> list[Path]:
    """Files beside ``path`` named ``stem + suffix`` (suffix compared without case)."""
    wanted = {(stem + s).lower() for s in suffixes}
    try:
        return sorted(p for p in path.parent.iterdir() if p.is_file() and p.name.lower() in wanted and p != path)
    except OSError:
        return []


def _lower_suffix(path: Path) -> str:
    return path.suffix.lower()


def companion_files(path: Path) -> list[Path]:
    """The files a reader opens beside ``path`` (not ``path`` itself, not VRT sources)."""
    suffix = _lower_suffix(path)
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    if suffix == ".shp":
        return _siblings(path, SHAPEFILE_PARTS, stem=stem)
    if suffix in RASTER_SUFFIXES:
        return _siblings(path, RASTER_SIDECARS, stem=path.name) + _siblings(path, WORLD_FILES, stem=stem)
    return []


def _local_source(text: str, vrt: Path, relative: bool, key: str) -> Path:
    """The local file a VRT source names (``/vsizip/a.zip/member`` -> ``a.zip``)."""
    t = text.strip()
    if t.lower().startswith(_REMOTE) or "://" in t:
        raise InputError(f"virtual file source {t!r} is remote; only local files in the data folder are read",
                         path=vrt, field=key)
    for prefix in _VSI_LOCAL:
        if t.startswith(prefix):
            t = t[len(prefix):]
            low = t.lower()
            for ext in (".zip", ".tar.gz", ".tgz", ".tar", ".gz"):
                cut = low.find(ext)
                if cut >= 0:
                    t = t[: cut + len(ext)]
                    break
            break
    if t.startswith("/vsi"):
        raise InputError(f"virtual file source {t!r}: GDAL virtual file system not supported here",
                         path=vrt, field=key)
    p = Path(t)
    if relative or not p.is_absolute():
        # relativeToVRT="0" with a relative name would resolve against the process's working
        # directory: read it against the VRT's folder, as GDAL does for relativeToVRT="1"
        p = vrt.parent / p
    return p.resolve()


def vrt_sources(vrt: Path, key: str) -> list[Path]:
    """The local files a GDAL ``.vrt`` names as sources (refusing Python pixel functions and remote sources)."""
    check_xml(vrt, what="virtual file (.vrt)")
    try:
        root = ET.parse(vrt).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InputError(f"virtual file (.vrt) is not readable XML: {exc}", path=vrt, field=key) from None
    out: list[Path] = []
    for el in root.iter():
        if el.tag == "PixelFunctionLanguage" and (el.text or "").strip().lower() == "python":
            raise InputError("virtual file (.vrt) holds a Python pixel function (code GDAL would run); refused",
                             path=vrt, field=key)
        if el.tag in _VRT_SOURCE_TAGS and (el.text or "").strip():
            rel = el.get("relativeToVRT", el.get("relativetoVRT", "0")).strip() == "1"
            out.append(_local_source(el.text or "", vrt, rel, key))
    return out


def input_parts(path: Path, *, key: str, within: Path, _depth: int = 0) -> list[Path]:
    """Every file a reader opens for input ``path`` (``path`` first), VRT sources recursively.

    Parameters
    ----------
    path:
        The input (resolved): a file or a folder.
    key:
        Its setting key (for messages).
    within:
        The folder every VRT source must stay inside.

    Raises
    ------
    ConfigError
        A VRT source outside ``within`` (setting ``key``).
    InputError
        A missing VRT source, a remote source, a Python pixel function, a VRT nested
        deeper than :data:`MAX_VRT_DEPTH`.
    """
    if path.is_dir():
        return sorted(p for p in path.rglob("*") if p.is_file())
    parts = [path, *companion_files(path)]
    if _lower_suffix(path) == ".vrt":
        if _depth >= MAX_VRT_DEPTH:
            raise InputError(f"virtual files (.vrt) nested more than {MAX_VRT_DEPTH} deep", path=path, field=key)
        for src in vrt_sources(path, key):
            try:
                src.relative_to(within)
            except ValueError:
                raise ConfigError(
                    f"virtual file {path.name} names source {str(src)!r}, which leaves the data folder {within} "
                    "(inputs and their sources stay inside data_dir)",
                    path=path, field=key,
                ) from None
            if not src.exists():
                raise InputError(f"virtual file source {src.name} not found", path=path, field=key)
            parts += input_parts(src, key=key, within=within, _depth=_depth + 1)
    seen: dict[Path, None] = {}
    for p in parts:
        seen.setdefault(p, None)
    first, *rest = list(seen)
    return [first, *sorted(rest)]


def resolve_inputs(sf: ScenarioFile, files: Mapping[str, Path]) -> dict[str, InputFile]:
    """Every input of ``sf`` (``files`` = :func:`flows.stages.input_files`) with all its parts."""
    data = sf.data_dir.resolve()
    out: dict[str, InputFile] = {}
    for key, p in files.items():
        p = p.resolve()
        try:
            p.relative_to(data)
            within = data
        except ValueError:  # named by absolute path outside data_dir: its sources stay beside it
            within = p if p.is_dir() else p.parent
        out[key] = InputFile(key=key, path=p, parts=input_parts(p, key=key, within=within))
    return out


def input_digests(inputs: Mapping[str, InputFile]) -> dict[str, str]:
    """One sha256 per input key, over all its parts (cache keys)."""
    return {k: f.sha256() for k, f in inputs.items()}


def manifest_inputs(inputs: Mapping[str, InputFile]) -> dict[str, dict[str, Any]]:
    """The manifest's ``inputs``: per key the path and the sha256 of the named file; for an
    input of several files also ``parts`` (each file's sha256, by its path relative to the
    input's folder) and ``parts_sha256`` (the digest over all of them, as in the cache keys)."""
    out: dict[str, dict[str, Any]] = {}
    for k, f in inputs.items():
        d = f.digests()
        entry: dict[str, Any] = {"path": str(f.path), "sha256": file_sha256(f.path) if f.path.is_file() else f.sha256()}
        if len(d) > 1 or f.path.is_dir():
            entry["parts"] = d
            entry["parts_sha256"] = f.sha256()
        out[k] = entry
    return out
