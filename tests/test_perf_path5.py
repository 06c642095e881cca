"""Issue 12, fourth pass: the Parquet writer's limits gate runs beside pyarrow's write of the temporary
file; the file takes its name only when both ended well."""

from __future__ import annotations

import subprocess
import sys
import threading
import warnings

import numpy as np
import pytest

pytest.importorskip("pyarrow")

from conftest import RECIPES  # noqa: E402
from finplan.errors import LimitError  # noqa: E402
from finplan.planning import plan  # noqa: E402
from finplan.program import read_trajectory, write_trajectory  # noqa: E402
from finplan.program.poses import write_parquet  # noqa: E402
from finplan.threads import beside  # noqa: E402
from finplan.recipe import load_recipe  # noqa: E402


@pytest.fixture(scope="module")
def die():
    r = load_recipe(RECIPES / "die-hilbert5.yaml", ["path.order=3"])
    return r, plan(r)


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir())


def test_a_gate_that_passes_gives_the_same_file_as_no_gate(tmp_path, die):
    _, p = die
    calls = []
    write_parquet(p.trajectory, tmp_path / "a.parquet")
    write_parquet(p.trajectory, tmp_path / "b.parquet", gate=lambda: calls.append(threading.current_thread()))
    assert calls == [threading.main_thread()]  # the gate runs on the caller's thread (its warnings are the caller's)
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()
    assert _leftovers(tmp_path) == ["a.parquet", "b.parquet"]


def test_a_gate_that_fails_leaves_the_old_file_and_no_temporary(tmp_path, die):
    _, p = die
    out = tmp_path / "o.parquet"
    out.write_bytes(b"the user's old file")

    def gate():
        raise LimitError("feed 20 mm/s exceeds machine.max_feed_mm_s 15")

    with pytest.raises(LimitError, match="max_feed_mm_s"):
        write_parquet(p.trajectory, out, gate=gate)
    assert out.read_bytes() == b"the user's old file"
    assert _leftovers(tmp_path) == ["o.parquet"]


def test_a_write_that_fails_raises_its_error_after_the_gate():
    seen = []

    def work():
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        beside(work, lambda: seen.append("gate"))
    assert seen == ["gate"]

    def gate():
        raise LimitError("the gate's error comes first")

    with pytest.raises(LimitError, match="first"):
        beside(work, gate)


def test_the_recipe_writer_passes_the_gate_beside_the_write(tmp_path, die):
    r, p = die
    out = tmp_path / "t.parquet"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_trajectory(p.trajectory, r, out)
    back = read_trajectory(out)
    assert np.array_equal(back.points_mm, p.trajectory.points_mm)
    tight = load_recipe(RECIPES / "die-hilbert5.yaml", ["path.order=3", "machine.max_feed_mm_s=1"])
    old = out.read_bytes()
    with pytest.raises(LimitError, match="max_feed_mm_s"):
        write_trajectory(p.trajectory, tight, out)
    assert out.read_bytes() == old and _leftovers(tmp_path) == ["t.parquet"]


def test_the_command_refuses_a_trajectory_over_the_limits_and_writes_nothing(tmp_path):
    out = tmp_path / "o.parquet"
    proc = subprocess.run([sys.executable, "-m", "finplan", "path", "generate", str(RECIPES / "die-hilbert5.yaml"),
                           "--set", "path.order=3", "--set", "machine.max_feed_mm_s=1", "-o", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and "max_feed_mm_s" in lines[0]
    assert _leftovers(tmp_path) == []


# ---- the limits gate's G-code reader: one compiled pass over the text against the array reader ----

from finplan.program import gcode_read as GR  # noqa: E402

needs_compiled = pytest.mark.skipif(GR._move_words is None, reason="finplan._fastfmt not built")


def _same_words(a, b):
    """Two _line_words results: the same line count and the same bits in every array."""
    assert a[0] == b[0]
    for x, y in zip([*a[1], a[2], *a[3]], [*b[1], b[2], *b[3]]):
        assert x.shape == y.shape and np.array_equal(x.view(np.int64), y.view(np.int64))


@needs_compiled
@pytest.mark.parametrize("name", ["die-hilbert5.yaml", "die-stl-hilbert.yaml", "die-zigzag.yaml", "violin-nurbs.yaml", "saddle-gcode.yaml"])
def test_the_compiled_words_of_written_programs_are_the_array_readers(name, tmp_path):
    from finplan.program.gcode import gcode_program

    path = RECIPES / name
    if not path.exists():
        pytest.skip(f"{name} not shipped")
    r = load_recipe(path, ["path.order=3"] if "hilbert" in name else [])
    text = gcode_program(plan(r).trajectory, r)
    got = GR._line_words_compiled(text)
    assert got is not None
    _same_words(got, GR._line_words(text))


@needs_compiled
@pytest.mark.parametrize("text", [
    "", "\n", "G1 X1", "G1 X1\n", "g1 x-1.5 y .5 z+2.\nF600", "G0X1Y2Z3\r\nG1 F1200 X4\rX5\x0bX6\x0cX7\x1cX8\x1dX9\x1eX10",
    "(a(b)c) X1 (X2) ;X3 (\nG1 X(c)4 Y5 ; (Y6)\n((X7)) X8", "G1 X1 ;(x)\n(;) X2\nG91 G1 X1 X2\nG90 G20 X1 G21 X2",
    "G93 G1 X1 F2\nG94 G1 X3 F4", "G61.1 G1 X1\nG64 P0.01 G1 X2\nG17 G0 X3", "X\nG\nF.\nX-.\nY+", "G1 X1 X2 X3 F1 F2",
    "G2 X1 Y1 I1 J0\nG3 X0 Y0 R1", "G 1 X 1 . 5", "GX1 G-1 X2", "G1 X00001.50000 Y-0.0 Z-0", "\n\n\nG1 X1\n\n",
    "N10 G1 X1 (unclosed\nN20 G1 X2)", "G1 X1\r\n\r\nG1 X2\r", "M3 S1000\nT1 M6\nG1 X1 E5 A1 B2",
])
def test_the_compiled_words_of_edge_cases_are_the_array_readers(text):
    got = GR._line_words_compiled(text)
    assert got is not None, text
    _same_words(got, GR._line_words(text))


@needs_compiled
@pytest.mark.parametrize("text", ["G1 X1.12345678901234567", "G0.95 X1", "G1.0000001 X1", "G20.04 X1", "G1 X1 é",
                                  "G1 X\u0661"])
def test_the_compiled_reader_declines_what_the_array_reader_must_decide(text):
    assert GR._line_words_compiled(text) is None
    mv = GR.move_arrays(text)  # the array reader reads it
    assert len(mv.line) <= 1


@needs_compiled
def test_the_compiled_words_of_random_programs_are_the_array_readers():
    rng = np.random.default_rng(12)
    pieces = ["G0", "G1", "G2", "G3", "G20", "G21", "G90", "G91", "G93", "G94", "G61.1", "G64", "g1", "X", "Y", "Z",
              "F", "x", "f", "-", "+", ".", " ", "  ", "(", ")", ";", "\n", "\r\n", "\r", "\x0c", "1", "25", "0.5",
              "7.", ".25", "-3.125", "M3", "S", "N", "I", "J", "P0.01", "(note)", "((a)", "a)"]
    read = 0
    for _ in range(300):
        text = "".join(rng.choice(pieces, size=int(rng.integers(1, 80))).tolist())
        got = GR._line_words_compiled(text)
        if got is None:  # declined (a G value near a modal code): the array reader reads it
            continue
        read += 1
        _same_words(got, GR._line_words(text))
        assert got[0] == len(text.splitlines())
    assert read >= 250


# ---- finplan's own Parquet writer (finplan.program.parquet) against pyarrow's reader ----

import io  # noqa: E402

from finplan.program import parquet as PQ  # noqa: E402


def _read(data: bytes):
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pq.read_table(pa.BufferReader(data)), pq.ParquetFile(pa.BufferReader(data)).metadata


def _bits(a):
    a = np.asarray(a)
    return a.view(np.int64) if a.dtype.kind == "f" else a


@pytest.mark.parametrize("n", [0, 1, 2, PQ.PAGE_ROWS - 1, PQ.PAGE_ROWS, PQ.PAGE_ROWS + 1, 2 * PQ.PAGE_ROWS + 7])
def test_own_parquet_reads_back_in_pyarrow_bit_for_bit(n):
    rng = np.random.default_rng(n)
    special = np.array([-0.0, 0.0, np.inf, -np.inf, 5e-324, 1.7976931348623157e308, np.nan])
    f = rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, n)
    f[: min(n, len(special))] = special[: min(n, len(special))]
    cols = [("t_s", f), ("segment", rng.integers(-2 ** 62, 2 ** 62, n)), ("k", np.arange(n, dtype=np.int32)),
            ("strided", np.column_stack([f, f])[:, 1])]
    buf = io.BytesIO()
    size = PQ.write_table(buf, cols, {b"finplan": b'{"format": "x"}', b"other": b""}, "finplan test")
    data = buf.getvalue()
    assert size == len(data) and data[:4] == data[-4:] == b"PAR1"
    table, meta = _read(data)
    assert meta.num_rows == n and meta.num_row_groups == 1 and meta.num_columns == 4
    assert meta.created_by == "finplan test"
    assert table.schema.metadata == {b"finplan": b'{"format": "x"}', b"other": b""}
    assert [str(t) for t in table.schema.types] == ["double", "int64", "int64", "double"]
    for name, a in cols:
        got = table.column(name).to_numpy()
        assert got.dtype == (np.float64 if a.dtype.kind == "f" else np.int64)
        assert np.array_equal(_bits(got), _bits(a.astype(got.dtype))), name
    cc = meta.row_group(0).column(0)
    assert cc.compression == "UNCOMPRESSED" and cc.num_values == n


def test_own_parquet_refuses_columns_it_cannot_write():
    with pytest.raises(ValueError, match="at least one column"):
        PQ.write_table(io.BytesIO(), [], {}, "x")
    with pytest.raises(ValueError, match="column b"):
        PQ.write_table(io.BytesIO(), [("a", np.zeros(3)), ("b", np.zeros(2))], {}, "x")
    with pytest.raises(ValueError, match="column a"):
        PQ.write_table(io.BytesIO(), [("a", np.zeros((3, 2)))], {}, "x")
    with pytest.raises(ValueError, match="column a"):
        PQ.write_table(io.BytesIO(), [("a", np.array(["x", "y"]))], {}, "x")


def test_the_trajectory_file_is_pyarrows_table(tmp_path, die):
    """The file finplan writes holds what pyarrow's own writer would: the same columns, bits and metadata."""
    import pyarrow.parquet as pq

    from finplan.program.poses import parquet_table

    _, p = die
    out = tmp_path / "t.parquet"
    write_parquet(p.trajectory, out)
    got, ref = pq.read_table(out), parquet_table(p.trajectory)
    assert got.column_names == ref.column_names
    assert got.schema.metadata == ref.schema.metadata
    for name in ref.column_names:
        assert got.schema.field(name).type == ref.schema.field(name).type
        assert np.array_equal(_bits(got.column(name).to_numpy()), _bits(ref.column(name).to_numpy())), name
    batches = list(pq.ParquetFile(out).iter_batches(batch_size=1000, columns=["x_mm", "segment"]))
    assert sum(b.num_rows for b in batches) == p.trajectory.n
    back = read_trajectory(out)  # meta: as the JSON file's (tests/test_writers_fast.py)
    for name in ("t_s", "points_mm", "quats_wxyz", "normals", "segment"):
        assert np.array_equal(getattr(back, name), getattr(p.trajectory, name)), name


# ---- the trajectory CSV read in two halves at once ----

from finplan.program import poses as PO  # noqa: E402


def _big_csv(rows: int, texts=("gaussian", "gaussian")) -> str:
    rng = np.random.default_rng(rows)
    a = np.round(rng.normal(size=(rows, 3)) * 100, 6)
    lines = ["t_s,x_mm,tool_footprint"]
    half = rows // 2
    for i, (t, x, _) in enumerate(a):
        lines.append(f"{t:.6f},{x:.6f},{texts[0] if i < half else texts[1]}")
    return "\n".join(lines) + "\n"


@pytest.fixture()
def halves(monkeypatch):
    """Two CPUs, and small files split too."""
    import finplan.sim.pages as pages

    monkeypatch.setattr(PO, "CSV_SPLIT_BYTES", 1 << 12)
    monkeypatch.setattr(pages, "helper_cpus", lambda: 2)


def test_a_csv_read_in_halves_is_pandas_bit_for_bit(halves):
    import pandas as pd

    for rows, end in ((5000, "\n"), (5001, ""), (2, "\n")):
        text = _big_csv(rows)
        text = text if end else text[:-1]
        got = PO._csv_columns_compiled(text)
        if got is None:
            pytest.skip("finplan._fastfmt not built")
        cols, texts = got
        ref = pd.read_csv(io.StringIO(text))
        for k in ("t_s", "x_mm"):
            assert np.array_equal(cols[k].view(np.int64), ref[k].to_numpy(float).view(np.int64)), (rows, k)
        assert list(texts["tool_footprint"]) == list(ref["tool_footprint"])


def test_a_text_that_changes_in_the_second_half_goes_to_pandas(halves, monkeypatch):
    import finplan.sim.pages as pages

    if PO._csv_columns_compiled(_big_csv(4000)) is None:
        pytest.skip("finplan._fastfmt not built")
    assert PO._csv_columns_compiled(_big_csv(4000, ("gaussian", "flat"))) is None
    monkeypatch.setattr(pages, "helper_cpus", lambda: 1)  # one part: the reader itself sees the change
    assert PO._csv_columns_compiled(_big_csv(4000, ("gaussian", "flat"))) is None


@pytest.mark.skipif(__import__("os").environ.get("CI", "").lower() != "true",
                    reason="in CI only: there the install must have compiled both optional extensions")
def test_the_ci_install_compiled_both_extensions():
    """setup.py's extensions are optional, so a compile error would only skip their tests: CI says so."""
    import importlib

    for name in ("finplan._fastfmt", "finplan._fastgeom"):
        importlib.import_module(name)


@pytest.mark.parametrize("given, expected", [(None, "1"), ("3", "3")])
def test_the_console_script_holds_openblas_to_one_thread_unless_the_user_set_it(given, expected):
    import os

    code = ("import os, sys\nfrom finplan.cli import main\nsys.argv = ['finplan', '--version']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "import numpy\nprint(os.environ['OPENBLAS_NUM_THREADS'])\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if given is not None:
        env["OPENBLAS_NUM_THREADS"] = given
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == expected


def test_the_shared_helper_threads_keep_the_order_and_raise_the_first_error(monkeypatch):
    import finplan.sim.pages as pages
    from finplan import threads

    assert threads.on_threads(lambda k: k * k, list(range(20))) == [k * k for k in range(20)]
    with pytest.raises(ZeroDivisionError):
        threads.on_threads(lambda k: 1 // (k - 7), list(range(20)))
    monkeypatch.setattr(pages, "helper_cpus", lambda: 1)
    assert threads.row_pieces(10 ** 6, 10) == [(0, 10 ** 6)]
    monkeypatch.setattr(pages, "helper_cpus", lambda: 2)
    pieces = threads.row_pieces(1001, 10)
    assert len(pieces) == threads.THREAD_PIECES and pieces[0][0] == 0 and pieces[-1][1] == 1001
    assert all(a[1] == b[0] for a, b in zip(pieces, pieces[1:]))
    assert threads.row_pieces(9, 10) == [(0, 9)]
