"""A Parquet writer for flat tables of float64 and int64 columns: PLAIN pages, uncompressed.

The trajectory file (:func:`finplan.program.poses.write_parquet`) is 15 flat numeric columns with
no nulls.  For such a table a Parquet file is the columns' own bytes cut into pages, each page
behind a small header, and a footer that says where everything is (the Parquet format's
``FileMetaData``, in Thrift's compact protocol).  Writing it is then a copy of the arrays to the
file: 0.03-0.05 s for the order-8 trajectory's 100 MB, where pyarrow's writer (snappy) took
0.12-0.19 s and its import another 0.03-0.05 s.  Any Parquet reader reads it: pyarrow is the
reference the tests compare against (the same values, bit for bit, and the same metadata).

What it does not do: compression (the trajectory's floats gain 15 % by snappy), dictionaries,
statistics (they are optional), nulls, nested or text columns.

References: the Parquet format's ``parquet.thrift`` (FileMetaData, RowGroup, ColumnChunk,
ColumnMetaData, PageHeader, DataPageHeader, SchemaElement) and Thrift's compact protocol.
"""

from __future__ import annotations

from typing import IO, Any, Sequence

import numpy as np

MAGIC = b"PAR1"
#: rows of one data page (1 MiB of float64): pages of about the size other writers use
PAGE_ROWS = 1 << 17

# parquet.thrift enums
_TYPE = {np.dtype("<f8"): 5, np.dtype("<i8"): 2}  # Type.DOUBLE, Type.INT64
_REQUIRED = 0  # FieldRepetitionType.REQUIRED
_PLAIN, _RLE = 0, 3  # Encoding
_UNCOMPRESSED = 0  # CompressionCodec
_DATA_PAGE = 0  # PageType

# Thrift compact protocol: the type of a field
_I32, _I64, _BINARY, _LIST, _STRUCT = 5, 6, 8, 9, 12


def _varint(n: int) -> bytes:
    out = bytearray()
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


class _Struct:
    """One Thrift struct in the compact protocol, its fields added in increasing id order."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.last = 0

    def _head(self, fid: int, ftype: int) -> None:
        delta = fid - self.last
        if 0 < delta <= 15:
            self.buf.append((delta << 4) | ftype)
        else:
            self.buf.append(ftype)
            self.buf += _varint(_zigzag(fid))
        self.last = fid

    def i32(self, fid: int, v: int) -> "_Struct":
        self._head(fid, _I32)
        self.buf += _varint(_zigzag(int(v)))
        return self

    def i64(self, fid: int, v: int) -> "_Struct":
        self._head(fid, _I64)
        self.buf += _varint(_zigzag(int(v)))
        return self

    def binary(self, fid: int, v: bytes) -> "_Struct":
        self._head(fid, _BINARY)
        self.buf += _varint(len(v)) + v
        return self

    def struct(self, fid: int, v: "_Struct") -> "_Struct":
        self._head(fid, _STRUCT)
        self.buf += v.end()
        return self

    def list(self, fid: int, etype: int, items: Sequence[Any]) -> "_Struct":
        self._head(fid, _LIST)
        n = len(items)
        self.buf += bytes([(n << 4) | etype]) if n < 15 else bytes([0xF0 | etype]) + _varint(n)
        for it in items:
            if etype == _STRUCT:
                self.buf += it.end()
            elif etype == _BINARY:
                self.buf += _varint(len(it)) + it
            else:  # i32 / i64
                self.buf += _varint(_zigzag(int(it)))
        return self

    def end(self) -> bytes:
        return bytes(self.buf) + b"\x00"


def _page_header(rows: int, nbytes: int) -> bytes:
    data = _Struct().i32(1, rows).i32(2, _PLAIN).i32(3, _RLE).i32(4, _RLE)
    return _Struct().i32(1, _DATA_PAGE).i32(2, nbytes).i32(3, nbytes).struct(5, data).end()


def write_table(fh: IO[bytes], columns: Sequence[tuple[str, np.ndarray]], metadata: dict[bytes, bytes],
                created_by: str) -> int:
    """Write the columns as one Parquet file (one row group, PLAIN pages, no compression) to ``fh``.

    columns : (name, (n,) float64 or int64 array) pairs, all of one length n; each is written as a
        REQUIRED column of type DOUBLE or INT64, little-endian as Parquet stores them.
    metadata : the file's key-value metadata.
    Returns the bytes written.
    """
    if not columns:
        raise ValueError("a Parquet file needs at least one column")
    n = len(columns[0][1])
    arrays = []
    for name, values in columns:
        a = np.asarray(values)
        dt = np.dtype("<f8") if a.dtype.kind == "f" else np.dtype("<i8")
        if a.dtype.kind not in "fiu" or a.ndim != 1 or len(a) != n:
            raise ValueError(f"column {name}: a 1-D numeric array of {n} values is needed")
        arrays.append((name, a if a.dtype == dt else a.astype(dt)))
    # a strided column (a column of an (n, 3) array) goes out a page at a time through one reused buffer,
    # not as a contiguous copy of the whole column (its fresh pages cost more than the copy)
    page_buf = np.empty(PAGE_ROWS * 8, np.uint8)
    at = 0

    def put(b: Any) -> None:
        nonlocal at
        fh.write(b)
        at += memoryview(b).nbytes

    put(MAGIC)
    chunks = []
    for name, a in arrays:
        start = at
        width = a.dtype.itemsize
        for lo in range(0, max(n, 1), PAGE_ROWS):
            hi = min(n, lo + PAGE_ROWS)
            put(_page_header(hi - lo, (hi - lo) * width))
            if hi > lo:
                part = a[lo:hi]
                if not part.flags.c_contiguous:
                    staged = page_buf[:(hi - lo) * width].view(a.dtype)
                    np.copyto(staged, part)
                    part = staged
                put(memoryview(part).cast("B"))
        size = at - start
        meta = (_Struct().i32(1, _TYPE[a.dtype]).list(2, _I32, [_PLAIN, _RLE]).list(3, _BINARY, [name.encode()])
                .i32(4, _UNCOMPRESSED).i64(5, n).i64(6, size).i64(7, size).i64(9, start))
        chunks.append((_Struct().i64(2, start).struct(3, meta), size))
    schema = [_Struct().binary(4, b"schema").i32(5, len(arrays))]
    schema += [_Struct().i32(1, _TYPE[a.dtype]).i32(3, _REQUIRED).binary(4, name.encode()) for name, a in arrays]
    group = (_Struct().list(1, _STRUCT, [c for c, _ in chunks]).i64(2, sum(s for _, s in chunks)).i64(3, n))
    kv = [_Struct().binary(1, k).binary(2, v) for k, v in metadata.items()]
    footer = (_Struct().i32(1, 1).list(2, _STRUCT, schema).i64(3, n).list(4, _STRUCT, [group])
              .list(5, _STRUCT, kv).binary(6, created_by.encode()).end())
    put(footer)
    put(len(footer).to_bytes(4, "little"))
    put(MAGIC)
    return at
