"""Refuse XML files that declare a DTD or entities before a parser sees them.

osmnx parses OSM XML with Python's ``xml.sax`` (expat), which expands internal entities:
an OSM file with a "billion laughs" entity (a few nested ``<!ENTITY>`` declarations that
expand to gigabytes) exhausts memory, and a ``<!DOCTYPE ... SYSTEM "file:///...">``
external entity can pull local files into the parsed data.  Real OSM XML and MATSim
files never need a DTD with entities, so :func:`check_xml` refuses any file whose prolog
holds ``<!DOCTYPE`` or ``<!ENTITY``, after finding the file's encoding (XML 1.0 Appendix F:
a BOM-less UTF-16LE ``<!DOCTYPE`` is no plain-byte match).  A DTD can only appear in the prolog (before the
root element), so scanning the head of the (decompressed) file is enough; compressed
files are recognised by their magic bytes (bzip2, gzip), not by their suffix.

Reference: OWASP XML External Entity Prevention Cheat Sheet; Python documentation,
"XML vulnerabilities" (``xml`` module).
"""

from __future__ import annotations

import bz2
import gzip
import re
import zlib
from os import PathLike
from pathlib import Path

from pipeline.errors import InputError

__all__ = ["check_xml", "detect_encoding", "open_maybe_compressed", "DEFAULT_HEAD_BYTES"]

#: bytes of decompressed text scanned for a DTD (a prolog is a few hundred bytes)
DEFAULT_HEAD_BYTES = 1 << 20

_DTD = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)
#: the root element's start: "<" followed by a name character (not "?" or "!")
_ROOT = re.compile(rb"<[A-Za-z_:]")
#: comments and processing instructions, which may precede the root element
_SKIP = re.compile(rb"<!--.*?-->|<\?.*?\?>", re.DOTALL)


def open_maybe_compressed(path: Path):
    """A binary file object over ``path``, decompressing bzip2 or gzip by magic bytes."""
    with open(path, "rb") as f:
        magic = f.read(3)
    if magic[:3] == b"BZh":
        return bz2.open(path, "rb")
    if magic[:2] == b"\x1f\x8b":
        return gzip.open(path, "rb")
    return open(path, "rb")


#: (leading bytes, encoding) of XML 1.0 Appendix F "Autodetection of Character Encodings":
#: byte-order marks first, then the first character "<" (or "<?") in each UTF-16/32 layout
_SIGNATURES: tuple[tuple[bytes, str], ...] = (
    (b"\x00\x00\xfe\xff", "utf-32-be"),
    (b"\xff\xfe\x00\x00", "utf-32-le"),
    (b"\xfe\xff", "utf-16-be"),
    (b"\xff\xfe", "utf-16-le"),
    (b"\xef\xbb\xbf", "utf-8"),
    (b"\x00\x00\x00<", "utf-32-be"),
    (b"<\x00\x00\x00", "utf-32-le"),
    (b"\x00<", "utf-16-be"),
    (b"<\x00", "utf-16-le"),
)


def detect_encoding(head: bytes) -> str:
    """The encoding of an XML file's head, found before any markup is read.

    XML 1.0 Appendix F: a byte-order mark, or the layout of the first ``<`` (UTF-16 and
    UTF-32, big- or little-endian, with or without a mark: ``<!DOCTYPE`` in BOM-less
    UTF-16LE is ``<\\x00!\\x00``).  Past leading whitespace, the NUL bytes tell the same
    (every other byte NUL: UTF-16; three of four: UTF-32).  Otherwise an ASCII-compatible
    encoding ("utf-8"), in which the markup scanned for is plain bytes.
    """
    for sig, enc in _SIGNATURES:
        if head.startswith(sig):
            return enc
    sample = head[:4096]
    if b"\x00" not in sample:
        return "utf-8"
    n = len(sample) - len(sample) % 4
    if n >= 4:
        zero = [sample[i:n:4].count(0) / (n // 4) for i in range(4)]
        if min(zero[1], zero[2], zero[3]) > 0.9 and zero[0] < 0.5:
            return "utf-32-le"
        if min(zero[0], zero[1], zero[2]) > 0.9 and zero[3] < 0.5:
            return "utf-32-be"
    even, odd = sample[0::2].count(0), sample[1::2].count(0)
    half = max(len(sample) // 2, 1)
    if odd / half > 0.4 and even / half < 0.1:
        return "utf-16-le"
    if even / half > 0.4 and odd / half < 0.1:
        return "utf-16-be"
    return "binary"


def _as_utf8(head: bytes, path: Path, what: str) -> bytes:
    """The head decoded by :func:`detect_encoding` and re-encoded as UTF-8 bytes for the scan."""
    enc = detect_encoding(head)
    if enc == "utf-8":
        return head
    if enc == "binary":
        raise InputError(
            f"{what} is not text XML (NUL bytes in no UTF-16/UTF-32 pattern); refused before parsing",
            path=path,
            field="encoding",
        )
    # a head cut inside a character: drop the incomplete end
    return head.decode(enc, errors="ignore").encode("utf-8")


def check_xml(
    path: str | PathLike[str],
    *,
    head_bytes: int = DEFAULT_HEAD_BYTES,
    what: str = "XML file",
    allow_external_dtd: bool = False,
) -> None:
    """Refuse an XML file (plain, .bz2 or .gz) whose prolog declares a DTD or entities.

    Parameters
    ----------
    path:
        The file.
    head_bytes:
        How many decompressed bytes to scan at most (the scan stops at the root element).
    what:
        What the file is, for messages (``"OSM XML"``, ``"MATSim network"``).
    allow_external_dtd:
        Accept a bare ``<!DOCTYPE root SYSTEM "url">`` (no internal subset, no entity), as
        MATSim files carry; the parser must then not fetch it.  ``<!ENTITY`` and an
        internal subset ``[...]`` are refused always.

    Raises
    ------
    InputError
        ``field="DOCTYPE"``/``"ENTITY"`` when a declaration is found (XXE, billion laughs);
        or when the compressed stream is corrupt.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{what} not found", path=p)
    try:
        with open_maybe_compressed(p) as f:
            head = f.read(head_bytes)
    except (OSError, EOFError, zlib.error) as exc:
        raise InputError(f"{what} cannot be decompressed (truncated or corrupt: {exc})", path=p) from None
    complete = len(head) < head_bytes
    head = _as_utf8(head, p, what)
    # a DTD is only legal in the prolog, but scan the whole head: a "<root" hidden in a
    # comment must not end the scan early
    m = _DTD.search(head)
    if m is not None and allow_external_dtd and m.group(1).upper() == b"DOCTYPE":
        end = head.find(b">", m.end())
        decl = head[m.start(): end if end >= 0 else len(head)]
        if b"[" not in decl and _DTD.search(head, m.end()) is None:
            m = None
    if m is None and not complete and _ROOT.search(_SKIP.sub(b"", head)) is None:
        raise InputError(
            f"{what}: no root element in the first {head_bytes:,} bytes (an oversized prolog); refused",
            path=p,
            field="prolog",
        )
    if m is not None:
        kind = m.group(1).decode().upper()
        raise InputError(
            f"{what} declares <!{kind}> (a DTD or entity: external-entity / billion-laughs "
            "risk); refused before parsing. OSM and MATSim files need no DTD: remove it",
            path=p,
            field=kind,
        )
