"""A minimal OpenStreetMap PBF writer, so tests can make a real ``.osm.pbf`` file.

Nothing installed here writes PBF: GDAL's OSM driver only reads it, osmium (the ``osmium``
package on PyPI, pyosmium) would be a new dependency for one test.  The format is small
(https://wiki.openstreetmap.org/wiki/PBF_Format): a sequence of blobs, each a 4-byte
big-endian length, a ``BlobHeader`` and a zlib-compressed ``Blob``; the first blob holds
a ``HeaderBlock`` (required features ``OsmSchema-V0.6`` and ``DenseNodes``), the next a
``PrimitiveBlock`` with a string table, one group of ``DenseNodes`` and one of ``Way``s.
Protocol buffers are written by hand (varints, zigzag for ``sint64``, packed repeated
fields, delta coding of ids, coordinates and node refs).  GDAL reading the file back is
the test that it is right.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

Node = tuple[int, float, float, dict[str, str]]  # id, lon, lat, tags
Way = tuple[int, Sequence[int], dict[str, str]]  # id, node refs, tags


def _varint(n: int) -> bytes:
    out = bytearray()
    n &= (1 << 64) - 1  # negative int64 as two's complement, 10 bytes
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _zigzag(n: int) -> int:
    return (n << 1) ^ (n >> 63)


def _key(field: int, wire: int) -> bytes:
    return _varint((field << 3) | wire)


def _bytes(field: int, data: bytes) -> bytes:
    return _key(field, 2) + _varint(len(data)) + data


def _int(field: int, n: int) -> bytes:
    return _key(field, 0) + _varint(n)


def _packed(field: int, values: Sequence[int], *, signed: bool = False) -> bytes:
    return _bytes(field, b"".join(_varint(_zigzag(v) if signed else v) for v in values))


def _delta(values: Sequence[int]) -> list[int]:
    return [v - (values[i - 1] if i else 0) for i, v in enumerate(values)]


def _blob(kind: str, payload: bytes) -> bytes:
    blob = _int(2, len(payload)) + _bytes(3, zlib.compress(payload))
    header = _bytes(1, kind.encode()) + _int(3, len(blob))
    return struct.pack(">I", len(header)) + header + blob


def write_pbf(path: Path, nodes: Sequence[Node], ways: Sequence[Way]) -> Path:
    """Write ``nodes`` (id, lon, lat, tags) and ``ways`` (id, refs, tags) as an OSM PBF file."""
    strings: dict[str, int] = {"": 0}

    def sid(text: str) -> int:
        return strings.setdefault(text, len(strings))

    ids = [n[0] for n in nodes]
    lat = [round(n[2] * 1e7) for n in nodes]  # granularity 100 nanodegrees
    lon = [round(n[1] * 1e7) for n in nodes]
    keys_vals: list[int] = []
    for *_, tags in nodes:
        for k, v in sorted(tags.items()):
            keys_vals += [sid(k), sid(v)]
        keys_vals.append(0)
    dense = (_packed(1, _delta(ids), signed=True) + _packed(8, _delta(lat), signed=True)
             + _packed(9, _delta(lon), signed=True) + _packed(10, keys_vals))
    way_msgs = b""
    for wid, refs, tags in ways:
        items = sorted(tags.items())
        msg = (_int(1, wid) + _packed(2, [sid(k) for k, _ in items]) + _packed(3, [sid(v) for _, v in items])
               + _packed(8, _delta(list(refs)), signed=True))
        way_msgs += _bytes(3, msg)
    table = b"".join(_bytes(1, s.encode()) for s in sorted(strings, key=strings.__getitem__))
    block = _bytes(1, table) + _bytes(2, _bytes(2, dense)) + _bytes(2, way_msgs) + _int(17, 100)
    header = _bytes(4, b"OsmSchema-V0.6") + _bytes(4, b"DenseNodes") + _bytes(16, b"uavcover tests/osm_pbf.py")
    path.write_bytes(_blob("OSMHeader", header) + _blob("OSMData", block))
    return path
