"""CSV, JSON and Parquet pose files (SPEC.md columns), written atomically, and read back."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, TextIO

import numpy as np

from ..errors import FileInputError
from ..fileio import WritebackFile, atomic_write, read_text, write_beside_gate, write_chunks
from ..jsonio import json_safe, json_text
from ..threads import helper_allowed, on_threads
from ..tolerances import TOL

if TYPE_CHECKING:  # pragma: no cover
    from ..trajectory.model import Trajectory

#: SPEC.md column order, then the extra columns finplan adds
COLUMNS = ("t_s", "x_mm", "y_mm", "z_mm", "qw", "qx", "qy", "qz", "feed_mm_s", "nx", "ny", "nz")
EXTRA = ("s_mm", "accel_mm_s2", "segment")
#: CSV: trailing columns, constant down the file, carrying the tool it was planned for (column
#: ``tool_<key>`` is the recipe's ``tool.<key>``; the Gaussian sigma resolved), so that ``path stats``
#: on the file measures removal with that tool; JSON carries the same in ``meta["tool"]``
TOOL_COLUMNS = ("tool_diameter_mm", "tool_footprint", "tool_footprint_sigma_mm")
#: CSV: then the path's own measures that ``path stats`` reports (column -> ``meta`` key), also constant
PATH_COLUMNS = {"path_spacing_spread": "spacing_spread"}


def _table(tr: "Trajectory") -> np.ndarray:
    return np.column_stack([tr.t_s, tr.points_mm, tr.quats_wxyz, tr.feed_mm_s, tr.normals,
                            tr.s_mm, tr.accel_mm_s2, tr.segment.astype(float)])


def time_decimals(t_s: Any, decimals: int) -> int:
    """Decimals for ``t_s`` [s]: ``decimals``, or more when samples are closer than 10**-decimals s.

    Rounded to a step no larger than the closest spacing, strictly increasing times stay
    strictly increasing in the file.  Raises PathError if ``t_s`` does not strictly increase.
    """
    from ..errors import PathError

    t = np.asarray(t_s, float)
    dt = np.diff(t)
    if len(dt) and not np.all(dt > 0):
        i = int(np.argmax(~(dt > 0)))
        raise PathError(f"trajectory: t_s must strictly increase, got {t[i]:.9g} s at sample {i} and "
                        f"{t[i + 1]:.9g} s at sample {i + 1}")
    if not len(dt):
        return decimals
    return max(decimals, min(15, int(math.ceil(-math.log10(float(dt.min()) * (1 - TOL.round_slack))))))


def _tool_row(tr: "Trajectory") -> dict[str, Any] | None:
    """The :data:`TOOL_COLUMNS` values of a trajectory (None if it carries no tool)."""
    tool = tr.tool()
    if tool is None:
        return None
    from ..metrics.removal import footprint_sigma_mm

    return {"tool_diameter_mm": float(tool.diameter_mm), "tool_footprint": tool.footprint,
            "tool_footprint_sigma_mm": footprint_sigma_mm(tool)}


#: rows formatted per block by :func:`write_csv` (the block's temporaries stay in the cache)
CSV_BLOCK_ROWS = 8192


def csv_layout(tr: "Trajectory", decimals: int = 6) -> tuple[list[str], list[tuple[np.ndarray, int | None]], str]:
    """What :func:`write_csv` writes: the header names, the varying columns and the constant tail.

    Returns ``(names, columns, tail)``: ``columns`` holds ``(values, decimals)`` per varying
    column (``decimals`` None for an integer column), ``tail`` the text of the trailing
    constant columns (``"<tool_diameter_mm>,..."``, empty when there are none).
    """
    td = time_decimals(tr.t_s, decimals)
    p, q, nrm = tr.points_mm, tr.quats_wxyz, tr.normals
    columns: list[tuple[np.ndarray, int | None]] = [(tr.t_s, td)]
    columns += [(p[:, i], decimals) for i in range(3)] + [(q[:, i], decimals) for i in range(4)]
    columns += [(tr.feed_mm_s, decimals)] + [(nrm[:, i], decimals) for i in range(3)]
    columns += [(tr.s_mm, decimals), (tr.accel_mm_s2, decimals)]
    seg = np.asarray(tr.segment)
    columns.append((seg, None) if np.issubdtype(seg.dtype, np.integer) else (seg, decimals))
    names = list(COLUMNS + EXTRA)
    tail: list[str] = []
    fmt = f"%.{decimals}f"
    tool = _tool_row(tr)
    if tool is not None:
        for name in TOOL_COLUMNS:
            v = tool[name]
            names.append(name)
            tail.append(v if isinstance(v, str) else ("" if v != v else fmt % v))
    for name, key in PATH_COLUMNS.items():
        value = tr.meta.get(key)
        if isinstance(value, (int, float)) and math.isfinite(value):
            names.append(name)
            tail.append(fmt % float(value))
    return names, columns, ",".join(tail)


def csv_chunks(tr: "Trajectory", decimals: int = 6, block_rows: int = CSV_BLOCK_ROWS, compiled: bool = True):
    """The bytes of the trajectory CSV, header first, then blocks of ``block_rows`` rows.

    Byte for byte the text pandas' ``to_csv(float_format="%.<decimals>f")`` writes for the same
    frame: formatted by the compiled formatter (:func:`finplan.program.fixedfmt.compiled_rows`)
    where it was built and ``compiled`` is True, else a whole column at a time by numpy
    (:func:`finplan.program.fixedfmt.join_rows`, the reference).
    """
    from .fixedfmt import HAVE_COMPILED, compiled_rows, const_block, fixed_column, int_block, join_rows

    names, columns, tail = csv_layout(tr, decimals)
    yield (",".join(names) + "\n").encode("ascii")
    if compiled and HAVE_COMPILED:
        yield from compiled_rows(columns, tail)
        return
    n = len(tr.t_s)
    for a in range(0, n, block_rows):
        b = min(a + block_rows, n)
        blocks = [int_block(v[a:b]) if d is None else fixed_column(v[a:b], d) for v, d in columns]
        if tail:
            blocks.append(const_block(tail, b - a))
        yield join_rows(blocks, sep=",", end="\n")


def write_csv(tr: "Trajectory", path: "str | os.PathLike[str] | TextIO", decimals: int = 6) -> "Path | None":
    """Write the trajectory as CSV, atomically; ``path`` may also be an open text stream (e.g. stdout).

    Columns: :data:`COLUMNS` (SPEC.md), :data:`EXTRA`, then :data:`TOOL_COLUMNS` when the
    trajectory knows its tool, then :data:`PATH_COLUMNS`; ``t_s`` gets more decimals when
    samples are closer than the rest's (:func:`time_decimals`).  Values are written with
    ``decimals`` decimals, NaN as an empty field.
    """
    if is_text_stream(path):
        for chunk in csv_chunks(tr, decimals):
            path.write(chunk.decode("ascii"))
        return None
    with atomic_write(path, "wb") as fh:
        write_chunks(fh, csv_chunks(tr, decimals))  # each write overlaps the formatting of the next chunk
    return Path(path)


def is_text_stream(target: object) -> bool:
    """True for an open text stream (something with ``write``), False for a path."""
    return hasattr(target, "write") and not isinstance(target, (str, bytes, os.PathLike))


def json_data(tr: "Trajectory", decimals: int = 6) -> dict[str, Any]:
    """JSON-able poses: ``{"format", "meta", "columns", "rows"}`` (the tool in ``meta["tool"]``)."""
    data = np.round(_table(tr), decimals) + 0.0
    data[:, 0] = np.round(tr.t_s, time_decimals(tr.t_s, decimals)) + 0.0
    meta = json_safe(tr.meta)
    return {"format": "finplan-trajectory", "version": 1, "meta": meta,
            "columns": list(COLUMNS + EXTRA), "rows": data.tolist()}


def json_chunks(tr: "Trajectory", decimals: int = 6, block_rows: int = CSV_BLOCK_ROWS, compiled: bool = True):
    """The bytes of the trajectory JSON: ``json_text(json_data(tr, decimals), separators=(",", ":"))``.

    The ``rows`` are formatted by the compiled formatter (:func:`finplan.program.fixedfmt.compiled_rows`,
    ``style="repr"``) where it was built, ``compiled`` is True and every value is finite and small
    enough for it, else a whole column at a time (:func:`finplan.program.fixedfmt.repr_column`, the
    reference), byte for byte :func:`json.dumps`' text of the rounded values, in blocks of
    ``block_rows`` rows, instead of as Python lists of floats.
    """
    from .fixedfmt import HAVE_COMPILED, compiled_rows, join_rows, repr_column, repr_ready

    data = {"format": "finplan-trajectory", "version": 1, "meta": json_safe(tr.meta),
            "columns": list(COLUMNS + EXTRA), "rows": []}
    head = json_text(data, separators=(",", ":"))
    n = len(tr.t_s)
    if n == 0:
        yield head.encode("ascii")
        return
    assert head.endswith('"rows":[]}')
    yield head[:-2].encode("ascii")  # up to the open rows list: "rows":[
    td = time_decimals(tr.t_s, decimals)
    p, q, nrm = tr.points_mm, tr.quats_wxyz, tr.normals
    columns = [(tr.t_s, td)] + [(p[:, i], decimals) for i in range(3)] + [(q[:, i], decimals) for i in range(4)]
    columns += [(tr.feed_mm_s, decimals)] + [(nrm[:, i], decimals) for i in range(3)]
    columns += [(tr.s_mm, decimals), (tr.accel_mm_s2, decimals), (np.asarray(tr.segment).astype(float), decimals)]
    if compiled and HAVE_COMPILED and all(repr_ready(v, d) for v, d in columns):
        # rows "[a,b,...]," then the last one's comma dropped: the list's "[r1],[r2],...,[rn]"
        last = None
        for chunk in compiled_rows(columns, lead="[", end="],", style="repr"):
            if last is not None:
                yield last
            last = chunk
        if last is not None:
            del last[-1:]
            yield last
        yield b"]}"
        return
    for a in range(0, n, block_rows):
        b = min(a + block_rows, n)
        text = join_rows([repr_column(v[a:b], d) for v, d in columns], sep=",", end="],[")
        chunk = text if b < n else text[:-2]  # each row ends "],["; the last one "]"
        yield b"[" + chunk if a == 0 else chunk
    yield b"]}"


def write_json(tr: "Trajectory", path: "str | os.PathLike[str] | TextIO", decimals: int = 6) -> "Path | None":
    """Write the trajectory as JSON, atomically; ``path`` may also be an open text stream (e.g. stdout).

    The text is :func:`json_data`'s, written by :func:`json_chunks` a block of rows at a time.
    """
    if is_text_stream(path):
        for chunk in json_chunks(tr, decimals):
            path.write(chunk.decode("ascii"))
        return None
    with atomic_write(path, "wb") as fh:
        for chunk in json_chunks(tr, decimals):
            fh.write(chunk)
    return Path(path)


#: the Parquet file's schema metadata key holding ``{"format", "version", "meta"}`` as JSON
PARQUET_META_KEY = b"finplan"


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ModuleNotFoundError:
        from ..errors import InputError

        raise InputError("reading .parquet needs pyarrow: pip install 'finplan[parquet]'") from None
    return pa, pq


def _arrow_column(pa, values, dtype, arrow_type):
    """A pyarrow array over a contiguous copy (or view) of ``values``, without a validity bitmap."""
    a = np.ascontiguousarray(values, dtype=dtype)
    return pa.Array.from_buffers(arrow_type, len(a), [None, pa.py_buffer(a)])


def _parquet_columns(tr: "Trajectory") -> list[tuple[str, np.ndarray]]:
    """:data:`COLUMNS` and :data:`EXTRA` of the trajectory as (name, 1-D array) pairs, float64 and int64."""
    p, q, nrm = tr.points_mm, tr.quats_wxyz, tr.normals
    arrays = [tr.t_s, p[:, 0], p[:, 1], p[:, 2], q[:, 0], q[:, 1], q[:, 2], q[:, 3], tr.feed_mm_s,
              nrm[:, 0], nrm[:, 1], nrm[:, 2], tr.s_mm, tr.accel_mm_s2]
    cols = [np.asarray(a, np.float64) for a in arrays] + [np.asarray(tr.segment, np.int64)]
    return list(zip(COLUMNS + EXTRA, cols))


def _parquet_doc(tr: "Trajectory") -> bytes:
    """The schema metadata's value under :data:`PARQUET_META_KEY`: the trajectory's ``meta`` as the JSON file has it."""
    doc = {"format": "finplan-trajectory", "version": 1, "meta": json_safe(tr.meta)}
    return json_text(doc).encode("utf-8")


def parquet_table(tr: "Trajectory"):
    """The trajectory as a ``pyarrow.Table``: :data:`COLUMNS` and :data:`EXTRA`, full float64 precision.

    ``segment`` is int64; the schema metadata (:data:`PARQUET_META_KEY`) carries the
    trajectory's ``meta`` (the tool in ``meta["tool"]``) as JSON, as the JSON file does.
    (What pyarrow would write; :func:`write_parquet` writes the same columns itself.)
    """
    pa, _ = _pyarrow()
    # arrays over the numpy buffers themselves (no nulls): pa.array() would import pandas, 0.25 s of the command
    cols = [_arrow_column(pa, a, a.dtype, pa.float64() if a.dtype.kind == "f" else pa.int64())
            for _, a in _parquet_columns(tr)]
    return pa.Table.from_arrays(cols, names=list(COLUMNS + EXTRA), metadata={PARQUET_META_KEY: _parquet_doc(tr)})


def write_parquet(tr: "Trajectory", path: "str | os.PathLike[str]", gate: "Callable[[], Any] | None" = None) -> Path:
    """Write the trajectory as Parquet, atomically; lossless: float64 as planned.

    Columns :data:`COLUMNS` and :data:`EXTRA` (``segment`` int64, the others float64, no nulls); the
    key-value metadata :data:`PARQUET_META_KEY` carries the trajectory's ``meta`` as JSON, as the JSON
    file does.  Written by finplan's own writer (:mod:`finplan.program.parquet`: PLAIN pages, no
    compression, about 4x faster than pyarrow's writer and without its import); reading it back
    (:func:`read_parquet`) needs pyarrow, the ``parquet`` extra.

    gate : the check the file must pass (the machine-limits gate), or None.  It runs beside the
        write, on this thread, while the temporary file is written on another; the file takes
        ``path``'s name only after both ended well.  If the gate raises, its error is raised once
        the write has stopped, the temporary file is removed and ``path`` is left as it was.
    """
    from .. import __version__
    from .parquet import write_table

    cols = _parquet_columns(tr)
    meta = {PARQUET_META_KEY: _parquet_doc(tr)}
    def write(fh: Any) -> None:  # the disk write started as it goes (the final fsync has little left)
        write_table(WritebackFile(fh), cols, meta, f"finplan {__version__}")

    if gate is None:
        with atomic_write(path, "wb") as fh:
            write(fh)
    else:  # beside the gate to a file; to a device or a pipe nothing before the gate passed
        write_beside_gate(path, "wb", write, gate)
    return Path(path)


def read_parquet(path: str | os.PathLike[str]) -> "Trajectory":
    """Read a trajectory Parquet file written by :func:`write_parquet` (or any with the SPEC.md columns)."""
    _, pq = _pyarrow()
    p = Path(path)
    if not p.is_file():
        raise FileInputError(f"{path}: trajectory Parquet not found")
    try:
        table = pq.read_table(p)
    except Exception as exc:  # pyarrow raises several kinds on corrupt files
        raise FileInputError(f"{path}: not a readable Parquet file ({type(exc).__name__})") from None
    cols: dict[str, np.ndarray] = {}
    for name in table.column_names:
        col = table.column(name)
        try:
            cols[name] = col.to_numpy()
        except Exception:  # noqa: BLE001 - nested or otherwise unconvertible
            raise FileInputError(f"{path}: column {name} must be numeric") from None
        if not (np.issubdtype(cols[name].dtype, np.number) or cols[name].dtype == bool):
            raise FileInputError(f"{path}: column {name} must be numeric")
    meta: dict[str, Any] = {}
    raw = (table.schema.metadata or {}).get(PARQUET_META_KEY)
    if raw is not None:
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise FileInputError(f"{path}: its finplan metadata is not a JSON object") from None
        doc = _parse_json(text, f"{path}: finplan metadata")
        try:
            meta = dict(doc.get("meta") or {})
        except (ValueError, AttributeError, TypeError):
            raise FileInputError(f"{path}: its finplan metadata is not a JSON object") from None
    if meta.get("tool") is not None:
        meta["tool"] = _checked_tool(meta["tool"], str(path), "meta.tool.")
    return _from_columns(cols, meta, str(path))


def _from_columns(cols: dict[str, np.ndarray], meta: dict[str, Any], source: str) -> "Trajectory":
    from ..trajectory.model import Trajectory

    missing = [c for c in COLUMNS if c not in cols]
    if missing:
        raise FileInputError(f"{source}: not a finplan trajectory: missing columns {', '.join(missing)}")
    t = np.asarray(cols["t_s"], float)
    if len(t) < 2:
        raise FileInputError(f"{source}: a trajectory needs at least 2 rows, got {len(t)}")
    for name in COLUMNS:
        if not np.all(np.isfinite(np.asarray(cols[name], float))):
            i = int(np.argmax(~np.isfinite(np.asarray(cols[name], float))))
            raise FileInputError(f"{source}: row {i + 1}: column {name} must be a finite number")
    if np.any(np.diff(t) < 0):
        i = int(np.argmax(np.diff(t) < 0)) + 1
        raise FileInputError(f"{source}: row {i + 1}: t_s must not decrease")
    p = np.column_stack([cols["x_mm"], cols["y_mm"], cols["z_mm"]]).astype(float, copy=False)
    q = np.column_stack([cols["qw"], cols["qx"], cols["qy"], cols["qz"]]).astype(float, copy=False)
    n = np.column_stack([cols["nx"], cols["ny"], cols["nz"]]).astype(float, copy=False)
    return Trajectory.from_arrays(t, p, q, np.asarray(cols["feed_mm_s"], float), n,
                                  s_mm=cols.get("s_mm"), accel_mm_s2=cols.get("accel_mm_s2"),
                                  segment=None if cols.get("segment") is None else
                                  np.asarray(cols["segment"]).astype(np.int64), meta=meta)


def read_csv(path: str | os.PathLike[str]) -> "Trajectory":
    """Read a trajectory CSV written by :func:`write_csv` (or any file with the SPEC.md columns)."""
    import io

    text = read_text(path, "trajectory CSV")
    fast = _csv_columns_compiled(text)
    if fast is not None:
        cols, text_cols = fast
    else:
        import pandas as pd

        try:
            df = pd.read_csv(io.StringIO(text))
        except Exception as exc:  # pandas raises several kinds on malformed text
            raise FileInputError(f"{path}: not a readable CSV ({type(exc).__name__})") from None
        cols = {}
        text_cols = {}
        for c in df.columns:
            name = str(c).strip()
            if name == "tool_footprint":
                text_cols[name] = df[c].to_numpy()
                continue
            try:
                cols[name] = pd.to_numeric(df[c]).to_numpy()
            except (ValueError, TypeError):
                raise FileInputError(f"{path}: column {c} must be numeric") from None
    meta: dict[str, Any] = {"source": str(path)}
    tool = _tool_from_columns({**cols, **text_cols}, str(path))
    if tool is not None:
        meta["tool"] = tool
    for name, key in PATH_COLUMNS.items():
        if name in cols:
            meta[key] = _constant(cols[name], name, str(path))
    return _from_columns(cols, meta, str(path))


#: CSV columns read as text (the rest are numbers)
_TEXT_COLUMNS = ("tool_footprint",)


def _csv_columns_compiled(text: str) -> "tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None":
    """The columns of a plain trajectory CSV (the kind :func:`write_csv` writes) read by the compiled
    reader (``finplan._fastfmt.parse_csv_numbers``), or None for pandas to read it: anything beyond
    comma-separated decimal numbers of at most 15 digits, empty fields (NaN) and one constant text
    per text column (quotes, spaces, exponents, blank lines, repeated names, rows of another length)
    goes to pandas, as does everything where the reader was not built.  The numbers are the floats
    pandas reads (m / 10**k, correctly rounded, as its high-precision parser rounds these).
    """
    try:
        from .._fastfmt import count_rows, parse_csv_numbers
    except ImportError:  # pragma: no cover - installed without a C compiler
        return None
    if not text.isascii():
        return None
    nl = text.find("\n")
    if nl < 0:
        return None
    header = text[:nl]
    if '"' in header or "\r" in header or not header.strip():
        return None
    names = [h.strip() for h in header.split(",")]
    if len(names) < 2 or len(set(names)) != len(names) or not all(names):
        return None
    # the rows in two halves, cut at a line end, read at once on two threads where the process may use two CPUs
    parts = [nl + 1, len(text)]
    if len(text) - nl - 1 >= CSV_SPLIT_BYTES and helper_allowed():
        mid = text.find("\n", nl + 1 + (len(text) - nl - 1) // 2)
        parts = [nl + 1, len(text) if mid < 0 else mid + 1, len(text)]
    spans = list(zip(parts[:-1], parts[1:]))
    counts = on_threads(lambda ab: count_rows(text, *ab), spans)
    rows = sum(counts)
    if rows * len(names) > len(text):  # each field takes a byte at least: not a well-formed table
        return None
    numeric = bytes(0 if n in _TEXT_COLUMNS else 1 for n in names)
    out = np.empty((len(names), rows))  # column after column: each column a contiguous row of out
    row0 = np.cumsum([0] + counts[:-1]).tolist()
    got = on_threads(lambda abr: parse_csv_numbers(text, abr[0], len(names), numeric, out, abr[1], abr[2]),
                     [(a, b, r) for (a, b), r in zip(spans, row0)])
    if got != counts:
        return None
    # a text column holds one text in each part (checked by the reader): the parts' first rows must agree
    firsts = [text[a:(text.find("\n", a, b) + 1 or b + 1) - 1].split(",") for (a, b), c in zip(spans, counts) if c]
    cols, text_cols = {}, {}
    for i, name in enumerate(names):
        if numeric[i]:
            cols[name] = out[i]
        else:  # one text down the file: its first row's
            if any(f[i] != firsts[0][i] for f in firsts):
                return None
            text_cols[name] = np.full(rows, firsts[0][i], dtype=object)
    return cols, text_cols


#: a trajectory CSV of this many bytes or more is read in two halves at once (:func:`_csv_columns_compiled`)
CSV_SPLIT_BYTES = 1 << 22


def _tool_from_columns(cols: dict[str, np.ndarray], source: str) -> dict[str, Any] | None:
    """``meta["tool"]`` from the :data:`TOOL_COLUMNS` of a CSV (None when it has none).

    Each must hold one value down the whole file; the values are checked like the recipe's.
    """
    given = [c for c in TOOL_COLUMNS if c in cols]
    if not given:
        return None
    if "tool_diameter_mm" not in cols:
        raise FileInputError(f"{source}: column {given[0]} needs a tool_diameter_mm column beside it")
    values: dict[str, Any] = {}
    for name in given:
        col = cols[name]
        if name == "tool_footprint":  # text
            first = col[0] if len(col) else None
            bad = np.flatnonzero(col != first)
            if len(bad):
                raise FileInputError(f"{source}: row {int(bad[0]) + 1}: column {name} must hold one value down "
                                     f"the file, got {col[bad[0]]!r} after {first!r}")
        else:
            first = _constant(col, name, source)
        values[name[len("tool_"):]] = first
    sigma = values.get("footprint_sigma_mm")
    if sigma is not None and math.isnan(sigma):
        values["footprint_sigma_mm"] = None
    return _checked_tool(values, source, "column tool_")


def _constant(col: np.ndarray, name: str, source: str) -> float:
    """The one value of a constant numeric column (NaN for an empty one)."""
    col = np.asarray(col, float)
    first = float(col[0]) if len(col) else math.nan
    bad = np.flatnonzero(~((col == first) | (np.isnan(col) & math.isnan(first))))
    if len(bad):
        raise FileInputError(f"{source}: row {int(bad[0]) + 1}: column {name} must hold one value down the "
                             f"file, got {col[bad[0]]!r} after {first!r}")
    return first


def _checked_tool(info: Any, source: str, where: str) -> dict[str, Any]:
    """A file's tool (``meta["tool"]``) with its footprint fields checked like the recipe's."""
    if not isinstance(info, dict):
        raise FileInputError(f"{source}: meta.tool must be an object, got {info!r}")
    out = dict(info)
    d = out.get("diameter_mm")
    if not (isinstance(d, (int, float)) and math.isfinite(d) and d > 0):
        raise FileInputError(f"{source}: {where}diameter_mm: must be a number > 0, got {d!r}")
    kind = out.setdefault("footprint", "gaussian")
    if kind not in ("gaussian", "flat"):
        raise FileInputError(f"{source}: {where}footprint: must be gaussian or flat, got {kind!r}")
    sigma = out.get("footprint_sigma_mm")
    if sigma is not None and not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
        raise FileInputError(f"{source}: {where}footprint_sigma_mm: must be a number > 0, got {sigma!r}")
    return out


class _NonFinite(ValueError):
    pass


def _no_constant(text: str) -> float:
    raise _NonFinite(text)


def _nonfinite_in(obj: Any, where: str = "meta", depth: int = 0) -> str | None:
    """Where a small JSON value (``meta``) holds a non-finite number (``1e400`` reads as inf), or None."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return where
    if depth < 100 and isinstance(obj, dict):
        for k, v in obj.items():
            if (found := _nonfinite_in(v, f"{where}.{k}", depth + 1)) is not None:
                return found
    if depth < 100 and isinstance(obj, list):
        for i, v in enumerate(obj):
            if (found := _nonfinite_in(v, f"{where}[{i}]", depth + 1)) is not None:
                return found
    return None


def _parse_json(text: str, source: str) -> Any:
    """Strict ``json.loads`` of a trajectory file's JSON text, its failures as one FileInputError line.

    finplan writes strict JSON (finplan/jsonio.py): ``NaN`` and ``Infinity`` are refused, so are
    nesting beyond the decoder's recursion limit and an integer beyond Python's digit limit (a
    number beyond the float range, read as inf, is refused by the callers' finiteness checks).
    """
    try:
        return json.loads(text, parse_constant=_no_constant)
    except _NonFinite as exc:
        raise FileInputError(f"{source}: refused: {str(exc)[:40]} is not a finite number") from None
    except json.JSONDecodeError as exc:
        raise FileInputError(f"{source}:{exc.lineno}: not valid JSON ({exc.msg})") from None
    except RecursionError:  # the C decoder unwinds cleanly; a trajectory is 3 deep
        raise FileInputError(f"{source}: refused: lists and objects nested too deeply for a trajectory") from None
    except ValueError as exc:  # 'Exceeds the limit (4300 digits) for integer string conversion ...'
        raise FileInputError(f"{source}: not valid JSON for finplan ({str(exc).split(':')[0]})") from None


def read_json(path: str | os.PathLike[str]) -> "Trajectory":
    """Read a trajectory JSON written by :func:`write_json`."""
    text = read_text(path, "trajectory JSON")
    doc = _parse_json(text, str(path))
    try:
        columns, rows = doc["columns"], np.asarray(doc["rows"], float)
    except OverflowError:  # an integer of up to 4300 digits, beyond the float range
        raise FileInputError(f"{path}: rows: a number is beyond the float range") from None
    except (ValueError, KeyError, TypeError):
        raise FileInputError(f"{path}: not a finplan trajectory JSON (needs 'columns' and 'rows')") from None
    if not isinstance(columns, list) or not all(isinstance(c, str) for c in columns):
        raise FileInputError(f"{path}: columns must be a list of names")
    if rows.ndim == 2 and rows.shape[1] == len(columns) and not np.isfinite(rows).all():
        i, j = (int(x[0]) for x in np.nonzero(~np.isfinite(rows)))
        raise FileInputError(f"{path}: row {i + 1}: column {columns[j]} must be a finite number")
    if (where := _nonfinite_in(doc.get("meta"))) is not None:
        raise FileInputError(f"{path}: {where}: must be a finite number")
    if rows.ndim != 2 or rows.shape[1] != len(columns):
        raise FileInputError(f"{path}: rows must have {len(columns)} values each")
    cols = {name: rows[:, i] for i, name in enumerate(columns)}
    meta = dict(doc.get("meta") or {})
    if meta.get("tool") is not None:
        meta["tool"] = _checked_tool(meta["tool"], str(path), "meta.tool.")
    return _from_columns(cols, meta, str(path))
