"""Issue 12, third pass: the compiled CSV formatter (finplan._fastfmt) and the overlapped writer.

The compiled formatter must write the bytes of the numpy formatter (finplan.program.fixedfmt, the
reference, itself byte for byte Python's ``'%.<d>f' % x``) for every value, including the ones it
hands to the C library (rounding ties, |x| 10**d >= 2**52, infinities) and NaN.
"""

from __future__ import annotations

import io
import os

import numpy as np
import pytest

from finplan.program import fixedfmt
from finplan.program.fixedfmt import HAVE_COMPILED, compiled_rows, fixed_column, int_block, join_rows

needs_c = pytest.mark.skipif(not HAVE_COMPILED, reason="finplan._fastfmt was not built (no C compiler)")


def _python_rows(columns, tail=""):
    """Row text by Python's own % operator: the definition of the bytes."""
    n = len(columns[0][0])
    lines = []
    for i in range(n):
        fields = []
        for v, d in columns:
            x = v[i]
            fields.append(str(int(x)) if d is None else ("" if x != x else f"%.{d}f" % float(x)))
        if tail:
            fields.append(tail)
        lines.append(",".join(fields) + "\n")
    return "".join(lines).encode("ascii")


def _numpy_rows(columns, tail=""):
    blocks = [int_block(v) if d is None else fixed_column(v, d) for v, d in columns]
    if tail:
        blocks.append(fixedfmt.const_block(tail, len(columns[0][0])))
    return join_rows(blocks, sep=",", end="\n")


def _hard_values(rng, n):
    """Ties of every kind, values at 2**52 / 10**d, signed zeros, huge and tiny values, NaN and infinities."""
    x = np.concatenate([
        rng.normal(0, 10, n), rng.uniform(-1, 1, n) * 10.0 ** rng.integers(-12, 16, n),
        np.arange(-2000, 2000) / 8.0,                    # exact binary ties at 1, 2, 3 decimals
        (np.arange(-500, 500) + 0.5) * 1e-6,             # near-ties at 6 decimals
        [0.0, -0.0, -1e-9, 1e-9, 0.0000005, -0.0000005, 0.0000015, 2.5e-7, 4503599627.370496,
         4503599627.3704967, 2.0 ** 52 / 1e6, -(2.0 ** 52) / 1e6, 9.9999995, 1e15, 1e22, 1.7e308, -1.7e308,
         5e-324, np.nan, -np.nan, np.inf, -np.inf, 123456789.1234565, 0.1 + 0.2],
    ])
    return x


@needs_c
@pytest.mark.parametrize("decimals", [0, 1, 2, 3, 6, 7, 9, 12, 15])
def test_compiled_rows_equal_python_formatting(decimals):
    rng = np.random.default_rng(decimals)
    x = _hard_values(rng, 3000)
    seg = rng.integers(-(2 ** 63), 2 ** 63 - 1, len(x), dtype=np.int64, endpoint=True)
    seg[:3] = [np.iinfo(np.int64).min, np.iinfo(np.int64).max, 0]
    cols = [(x, decimals), (x[::-1].copy(), 6), (seg, None)]
    want = _python_rows(cols, "4.000000,gaussian")
    for threads in (1, 2):
        got = b"".join(compiled_rows(cols, "4.000000,gaussian", threads=threads, chunk_bytes=64 * 1024))
        assert got == want


@needs_c
def test_compiled_rows_equal_numpy_reference_on_finite_columns():
    rng = np.random.default_rng(7)
    n = 50_000
    cols = [(np.cumsum(rng.uniform(0, 0.01, n)), 8), (rng.normal(0, 300, n), 6), (rng.uniform(-1, 1, n), 6),
            (rng.integers(0, 5000, n), None)]
    want = _numpy_rows(cols, "4.000000")
    assert b"".join(compiled_rows(cols, "4.000000")) == want
    assert b"".join(compiled_rows(cols, "4.000000", threads=1)) == want


@needs_c
def test_snprintf_reference_path_equals_the_fast_path():
    """``exact=True`` writes every value through the C library: the same bytes as the integer fast path."""
    from finplan._fastfmt import format_rows

    rng = np.random.default_rng(3)
    x = _hard_values(rng, 5000)
    out = []
    for exact in (False, True):
        buf = bytearray(1 << 16)
        parts, row = [], 0
        while row < len(x):
            row, used = format_rows(buf, (x, x), (6, 9), b"", row, len(x), exact=exact)
            parts.append(bytes(buf[:used]))
        out.append(b"".join(parts))
    assert out[0] == out[1]


@needs_c
def test_strided_columns_and_stops_at_a_full_buffer():
    """Columns may be strided views (a point array's x); a small buffer makes the call stop early and go on."""
    from finplan._fastfmt import format_rows

    pts = np.random.default_rng(1).normal(0, 100, (1000, 3))
    from finplan._fastfmt import MAX_VALUE_BYTES

    buf = bytearray(MAX_VALUE_BYTES)  # less than one row's worst case bound: no row fits
    assert format_rows(buf, (pts[:, 0],), (6,), b"", 0, 1000) == (0, 0)
    buf = bytearray(20000)
    row, used = format_rows(buf, (pts[:, 0], pts[:, 2]), (6, 6), b"", 0, 1000)
    assert 0 < row < 1000
    assert bytes(buf[:used]) == _python_rows([(pts[:row, 0], 6), (pts[:row, 2], 6)])


@needs_c
def test_format_rows_refuses_wrong_columns():
    from finplan._fastfmt import format_rows

    buf = bytearray(1 << 16)
    with pytest.raises(TypeError):
        format_rows(buf, (np.arange(3, dtype=np.int32),), (-1,), b"", 0, 3)
    with pytest.raises(TypeError):
        format_rows(buf, (np.arange(3.0),), (-1,), b"", 0, 3)  # a float column given as an integer one
    with pytest.raises(ValueError):
        format_rows(buf, (np.arange(3.0),), (6,), b"", 0, 4)  # past the column's end
    with pytest.raises(ValueError):
        format_rows(buf, (np.arange(3.0),), (23,), b"", 0, 3)
    with pytest.raises(ValueError):
        format_rows(buf, (np.zeros((3, 2)),), (6,), b"", 0, 3)


def test_trajectory_csv_compiled_equals_numpy(tmp_path):
    """The order-5 die's CSV: the compiled path (where built) and the numpy path give the same bytes."""
    from finplan.planning import plan
    from finplan.program.poses import csv_chunks, write_csv
    from finplan.recipe import load_recipe

    root = os.path.join(os.path.dirname(__file__), "..", "recipes")
    tr = plan(load_recipe(os.path.join(root, "die-hilbert5.yaml"))).trajectory
    want = b"".join(csv_chunks(tr, compiled=False))
    assert b"".join(csv_chunks(tr)) == want
    out = tmp_path / "t.csv"
    write_csv(tr, out)
    assert out.read_bytes() == want
    buf = io.StringIO()
    write_csv(tr, buf)
    assert buf.getvalue().encode("ascii") == want


def test_write_chunks_keeps_order_and_raises_the_write_error():
    from finplan.fileio import write_chunks

    sink = io.BytesIO()
    write_chunks(sink, (bytes([65 + k % 26]) * (1000 + k) for k in range(200)))
    assert sink.getvalue() == b"".join(bytes([65 + k % 26]) * (1000 + k) for k in range(200))

    class Full(io.RawIOBase):
        def writable(self):
            return True

        def write(self, b):
            raise OSError(28, "No space left on device")

    made = []

    def chunks():
        for k in range(100):
            made.append(k)
            yield b"x" * 10

    with pytest.raises(OSError, match="No space"):
        write_chunks(Full(), chunks())
    assert len(made) <= 3  # the maker stops at the first failed write (one chunk ahead at most)


def test_keep_freed_memory_switches_numpy_huge_pages_off_unless_the_user_chose(tmp_path):
    """In a fresh process: off after the call; left alone when NUMPY_MADVISE_HUGEPAGE is set."""
    import subprocess
    import sys

    code = ("import numpy as np\n"
            "from finplan.trajectory.heap import keep_freed_memory, _small_pages\n"
            "from numpy._core.multiarray import _set_madvise_hugepage as sw\n"
            "keep_freed_memory()\n"
            "print(sw(True))\n")
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    if sys.platform.startswith("linux"):
        assert out.stdout.strip() == "False"  # the previous setting: switched off
    env["NUMPY_MADVISE_HUGEPAGE"] = "1"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True"


def test_start_writeback_only_for_regular_files(tmp_path):
    import sys

    from finplan.fileio import start_writeback

    assert start_writeback(io.BytesIO()) is None
    r, w = os.pipe()
    try:
        with os.fdopen(w, "wb", closefd=False) as fh:
            assert start_writeback(fh) is None
    finally:
        os.close(r)
        os.close(w)
    with open(tmp_path / "f.bin", "wb") as fh:
        call = start_writeback(fh)
        if sys.platform.startswith("linux"):
            assert callable(call)
            fh.write(b"x" * 100_000)
            fh.flush()
            call()  # starts the write-out; the file's bytes are unchanged
    assert (tmp_path / "f.bin").read_bytes() == b"x" * 100_000


def test_writeback_file_is_transparent_to_pyarrow(tmp_path):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    from finplan.fileio import WRITEBACK_BYTES, WritebackFile

    n = WRITEBACK_BYTES // 4  # two columns of float64: more than one write-out started
    table = pa.table({"a": np.arange(n, dtype=float), "b": np.sqrt(np.arange(n, dtype=float))})
    ref = io.BytesIO()
    pq.write_table(table, ref, compression="snappy", use_dictionary=False)
    with open(tmp_path / "t.parquet", "wb") as fh:
        wrapped = WritebackFile(fh)
        pq.write_table(table, wrapped, compression="snappy", use_dictionary=False)
        assert wrapped.name == fh.name  # everything else is the wrapped file's
    assert (tmp_path / "t.parquet").read_bytes() == ref.getvalue()


def _random_program(rng, n_lines):
    """G-code-like text with every kind of number the word pattern meets: signs, dots, long digit runs."""
    pieces = []
    alphabet = np.array(list(b"XYZABCFGMNIJKR"))
    for _ in range(n_lines):
        words = []
        for _ in range(int(rng.integers(0, 7))):
            letter = chr(int(rng.choice(alphabet)))
            sign = ["", "+", "-"][int(rng.integers(0, 3))]
            kind = int(rng.integers(0, 8))
            d1 = "".join(rng.choice(list("0123456789"), int(rng.integers(0, 22))))
            d2 = "".join(rng.choice(list("0123456789"), int(rng.integers(0, 22))))
            num = {0: d1, 1: d1 + "." + d2, 2: "." + d2, 3: d1 + ".", 4: ".", 5: "", 6: d1[:6] + "." + d2[:6],
                   7: d1[:3]}[kind]
            words.append(letter + sign + num + [" ", "", "\t", "?"][int(rng.integers(0, 4))])
        pieces.append("".join(words))
    return ("\n".join(pieces) + ["", "\n"][int(rng.integers(0, 2))]).encode("ascii")


@needs_c
@pytest.mark.parametrize("seed", range(6))
def test_compiled_gcode_number_reader_equals_the_array_reader(seed, monkeypatch):
    """finplan._fastfmt.scan_numbers gives the words of the numpy tokeniser bit for bit (values, signed
    zeros, positions, ends, found or not), with and without ``every``, on chunked text."""
    from finplan.program import gcode_read

    rng = np.random.default_rng(seed)
    b = np.frombuffer(_random_program(rng, 3000), np.uint8)
    monkeypatch.setattr(gcode_read, "_CHUNK_BYTES", 4096)  # many chunks, lines split at chunk ends
    for every in (False, True):
        got = gcode_read.scan_words(b, b"XYZABCFIJKR", every)
        with monkeypatch.context() as m:
            m.setattr(gcode_read, "_scan_numbers", None)
            want = gcode_read.scan_words(b, b"XYZABCFIJKR", every)
        for g, w in zip(got, want):
            assert g.dtype == w.dtype and g.shape == w.shape
            if g.dtype.kind == "f":
                assert np.array_equal(g, w, equal_nan=True)
                assert np.array_equal(np.signbit(g), np.signbit(w))
            else:
                assert np.array_equal(g, w)


@needs_c
def test_compiled_reader_refuses_positions_outside_the_text():
    from finplan._fastfmt import scan_numbers

    text = b"X1 Y2"
    pos = np.array([0, 9], np.int64)
    out = (np.empty(2), np.empty(2, np.int64), np.empty(2, np.uint8), np.empty(2, np.uint8))
    with pytest.raises(ValueError, match="outside"):
        scan_numbers(text, pos, *out)
    with pytest.raises(ValueError, match="one length"):
        scan_numbers(text, pos[:1], *out)


@needs_c
@pytest.mark.parametrize("decimals", [0, 1, 4, 5, 6, 9, 12, 15])
def test_compiled_repr_style_equals_json_dumps_of_rounded_values(decimals):
    """``style="repr"``: each value as ``repr(np.round(x, d) + 0.0)``, what json.dumps writes, exponent
    forms below 1e-4 ("1.2e-05"), "0.0" for a rounded zero of either sign, as repr_column does."""
    import json

    rng = np.random.default_rng(100 + decimals)
    x = _hard_values(rng, 3000)
    x = np.concatenate([x, [1e-4, 9.9e-5, 1.2e-5, 5e-324, -4.9999e-5, 0.00015, 123.0, -0.0]])
    with np.errstate(over="ignore", invalid="ignore"):
        x = x[np.isfinite(x) & (np.abs(x) * 10.0 ** decimals < 2.0 ** 51)]
    cols = [(x, decimals), (x[::-1].copy(), decimals), (np.arange(len(x)), None)]
    from finplan.program.fixedfmt import repr_ready

    assert repr_ready(x, decimals)
    want = "".join("[" + json.dumps(np.round(a, decimals) + 0.0) + "," + json.dumps(np.round(b, decimals) + 0.0)
                   + f",{i}],"
                   for i, (a, b) in enumerate(zip(x.tolist(), x[::-1].tolist()))).encode("ascii")
    for threads in (1, 2):
        got = b"".join(compiled_rows(cols, lead="[", end="],", style="repr", threads=threads, chunk_bytes=1 << 16))
        assert got == want
    if decimals >= 1:  # the numpy reference gives the same bytes
        ref = join_rows([fixedfmt.repr_column(x, decimals), fixedfmt.repr_column(x[::-1].copy(), decimals),
                         int_block(np.arange(len(x)))], sep=",", end="],")
        assert b"".join(bytes([91]) + r + b"]," for r in ref.split(b"],")[:-1]) == want


@needs_c
def test_compiled_repr_style_refuses_values_it_cannot_write():
    from finplan.program.fixedfmt import repr_ready

    for bad in (np.nan, np.inf, 1e12):
        x = np.array([1.0, bad])
        assert not repr_ready(x, 6)
        with pytest.raises(ValueError, match="row 1, column 0"):
            b"".join(compiled_rows([(x, 6)], style="repr"))


def test_trajectory_json_compiled_equals_numpy_and_json_dumps(tmp_path):
    from finplan.jsonio import json_text
    from finplan.planning import plan
    from finplan.program.poses import json_chunks, json_data, write_json
    from finplan.recipe import load_recipe

    root = os.path.join(os.path.dirname(__file__), "..", "recipes")
    for name in ("die-hilbert5.yaml", "violin-nurbs.yaml"):
        tr = plan(load_recipe(os.path.join(root, name))).trajectory
        want = json_text(json_data(tr), separators=(",", ":")).encode("ascii")
        assert b"".join(json_chunks(tr)) == want
        assert b"".join(json_chunks(tr, compiled=False)) == want
    write_json(tr, tmp_path / "t.json")
    assert (tmp_path / "t.json").read_bytes() == want


SURFACES = os.path.join(os.path.dirname(__file__), "..", "surfaces")


def test_a_mesh_read_from_the_cache_projects_as_the_processed_one(tmp_path, monkeypatch):
    """The cached surface (no trimesh) gives the processed mesh's hits, normals, faces and info, bit for bit."""
    from finplan.geometry.mesh import MeshSurface

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("FINPLAN_NO_CACHE", raising=False)
    stl = os.path.join(SURFACES, "die.stl")
    fresh = MeshSurface.load(stl, cache=False)
    MeshSurface.load(stl)  # writes the entry
    cached = MeshSurface.load(stl)
    assert cached._mesh is None  # nothing built from trimesh
    rng = np.random.default_rng(5)
    lo, hi = fresh.bounds_mm
    xy = np.column_stack([rng.uniform(lo[0] - 5, hi[0] + 5, 20000), rng.uniform(lo[1] - 5, hi[1] + 5, 20000)])
    for d in ([0.0, 0.0, -1.0], [0.2, -0.1, -1.0]):
        for normal in ("vertex", "face"):
            a = fresh.project(xy, d, normal=normal, strict=False)
            b = cached.project(xy, d, normal=normal, strict=False)
            assert np.array_equal(a.face, b.face) and (a.face < 0).any()  # some rays miss, off the die
            assert np.array_equal(a.points_mm, b.points_mm, equal_nan=True)
            assert np.array_equal(a.normals, b.normals, equal_nan=True)
    assert cached.info() == fresh.info()
    assert np.array_equal(cached.bounds_mm, fresh.bounds_mm) and cached.area_mm2 == fresh.area_mm2
    assert cached.mesh.faces.shape == fresh.mesh.faces.shape  # the trimesh, built when asked for
    assert np.array_equal(cached.mesh.triangles, fresh.mesh.triangles)


def test_unitize_rows_is_trimesh_unitize_bit_for_bit():
    trimesh_util = pytest.importorskip("trimesh.util")
    from finplan.geometry.mesh import unitize_rows

    rng = np.random.default_rng(9)
    for _ in range(300):
        d = rng.normal(size=(int(rng.integers(1, 4)), 3)) * 10.0 ** rng.uniform(-6, 6)
        assert np.array_equal(unitize_rows(d), trimesh_util.unitize(d))
    zero = np.zeros((1, 3))
    assert np.array_equal(unitize_rows(zero), trimesh_util.unitize(zero))


def test_a_cached_mesh_command_does_not_import_trimesh(tmp_path):
    """``path generate`` on an STL read from the cache never imports trimesh (0.5 s of scipy.spatial)."""
    pytest.importorskip("embreex")
    import subprocess
    import sys

    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path))
    env.pop("FINPLAN_NO_CACHE", None)
    code = ("import sys\n"
            "from finplan.planning import plan\n"
            "from finplan.recipe import load_recipe\n"
            f"p = plan(load_recipe({os.path.join(os.path.dirname(__file__), '..', 'recipes', 'die-stl-hilbert.yaml')!r}))\n"
            "print(p.trajectory.n, 'trimesh' in sys.modules)\n")
    first = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    second = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert first.returncode == 0 and second.returncode == 0, first.stderr + second.stderr
    n1, imported1 = first.stdout.split()
    n2, imported2 = second.stdout.split()
    assert n1 == n2 and imported1 == "True" and imported2 == "False"


RECIPES = os.path.join(os.path.dirname(__file__), "..", "recipes")


@needs_c
@pytest.mark.parametrize("name,sets", [
    ("die-hilbert5.yaml", []),
    ("die-hilbert5.yaml", ["output.dialect=grbl"]),
    ("die-hilbert5.yaml", ["motion.corner=stop"]),
    ("die-hilbert5.yaml", ["motion.corner=stop", "output.dialect=grbl", "output.decimals=3"]),
    ("die-hilbert5.yaml", ["output.five_axis=true"]),
    ("die-zigzag.yaml", ["output.five_axis=true", "motion.corner=stop"]),
    ("saddle-gcode.yaml", []),
    ("hybrid-seed004-saddle.yaml", []),
    ("violin-nurbs.yaml", ["output.decimals=2"]),
])
def test_compiled_gcode_lines_equal_the_numpy_writer(name, sets, monkeypatch):
    """The G1 lines by finplan._fastfmt.format_words: the whole program byte for byte the numpy writer's."""
    import warnings

    from finplan.planning import plan
    from finplan.program.gcode import gcode_program
    from finplan.recipe import load_recipe

    warnings.simplefilter("ignore")
    r = load_recipe(os.path.join(RECIPES, name), sets)
    tr = plan(r).trajectory
    got = gcode_program(tr, r)
    monkeypatch.setattr(fixedfmt, "HAVE_COMPILED", False)
    want = gcode_program(tr, r)
    assert got == want and got.count("\n") > 100


@needs_c
def test_compiled_words_nan_inf_and_unsigned_zero():
    from finplan.program.fixedfmt import compiled_words, fixed_block

    x = np.array([np.nan, np.inf, -np.inf, -0.0, -1e-9, -0.0004, -0.0005, -0.0006, 0.0005, 2.5e-3, -1e300, 1e20])
    for d in (0, 1, 3, 6):
        got = compiled_words([x], [d], ["X"], np.zeros(len(x), np.uint8), [""], np.zeros(len(x), np.uint8), [""])
        want = b"".join(b"X" + bytes(r[r != 0]) + b"\n" for r in fixed_block(x, d, nan="nan", signed_zero=False))
        assert got == want


def _pandas_columns(text):
    import pandas as pd

    df = pd.read_csv(io.StringIO(text))
    out = {}
    for c in df.columns:
        out[str(c).strip()] = df[c].to_numpy() if str(c).strip() == "tool_footprint" else \
            pd.to_numeric(df[c]).to_numpy().astype(float)
    return out


@needs_c
def test_compiled_csv_reader_reads_what_pandas_reads(tmp_path):
    """The trajectory CSVs path generate writes (with tool columns, NaN fields, signed zeros): the compiled
    reader's columns are pandas' bit for bit; read_trajectory gives the same trajectory either way."""
    from finplan.planning import plan
    from finplan.program import poses, read_trajectory
    from finplan.recipe import load_recipe

    for name in ("die-hilbert5.yaml", "die-stl-hilbert.yaml", "violin-nurbs.yaml"):
        tr = plan(load_recipe(os.path.join(RECIPES, name))).trajectory
        text = b"".join(poses.csv_chunks(tr)).decode("ascii")
        lines = text.splitlines(keepends=True)
        lines[3] = lines[3].replace(lines[3].split(",")[9], "", 1)  # an empty field: NaN
        lines[4] = "-0.000000," + lines[4].split(",", 1)[1]
        text = "".join(lines)
        fast = poses._csv_columns_compiled(text)
        assert fast is not None
        want = _pandas_columns(text)
        got = {**fast[0], **fast[1]}
        assert set(got) == set(want)
        for c, w in want.items():
            g = got[c]
            if c == "tool_footprint":
                assert list(g) == list(w)
            else:
                assert np.array_equal(g, w, equal_nan=True) and np.array_equal(np.signbit(g), np.signbit(w)), c
    good = b"".join(poses.csv_chunks(tr)).decode("ascii")
    (tmp_path / "t.csv").write_text(good)
    a = read_trajectory(tmp_path / "t.csv")
    with pytest.MonkeyPatch.context() as m:
        m.setattr(poses, "_csv_columns_compiled", lambda text: None)
        b = read_trajectory(tmp_path / "t.csv")
    for field in ("t_s", "points_mm", "quats_wxyz", "feed_mm_s", "normals", "s_mm", "accel_mm_s2", "segment"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert a.meta == b.meta


@needs_c
@pytest.mark.parametrize("seed", range(4))
def test_compiled_csv_reader_hands_anything_unusual_to_pandas(seed):
    """Random edits of a small CSV: the compiled reader either reads exactly what pandas reads or declines."""
    rng = np.random.default_rng(seed)
    base = ["t_s,x_mm,y_mm,tool_footprint"] + [f"{i * 0.01:.6f},{rng.normal():.6f},{rng.normal() * 100:.6f},gaussian"
                                               for i in range(50)]
    edits = ["", " ", '"', "\r", "e5", "1e-3", ",", "--1", "+", ".", "1234567890123456.5", "nan", "inf", "\n", "x",
             "+.5", "-.25", "7.", "flat", "0x10"]
    declined = read = 0
    for _ in range(300):
        lines = list(base)
        for _ in range(int(rng.integers(1, 3))):
            i = int(rng.integers(0, len(lines)))
            fields = lines[i].split(",")
            j = int(rng.integers(0, len(fields)))
            fields[j] = str(rng.choice(edits)) if rng.random() < 0.7 else fields[j] + str(rng.choice(edits))
            lines[i] = ",".join(fields)
        text = "\n".join(lines) + ("\n" if rng.random() < 0.8 else "")
        from finplan.program import poses

        fast = poses._csv_columns_compiled(text)
        if fast is None:
            declined += 1
            continue
        try:
            want = _pandas_columns(text)
        except Exception:  # noqa: BLE001 - pandas refuses it: the compiled reader must have declined
            raise AssertionError(f"the compiled reader read a text pandas refuses:\n{text}")
        got = {**fast[0], **fast[1]}
        assert set(got) == set(want), text
        for c, w in want.items():
            if c == "tool_footprint":
                assert list(got[c]) == list(w), text
            else:
                assert np.array_equal(got[c], w, equal_nan=True), (c, text)
                assert np.array_equal(np.signbit(got[c]), np.signbit(w)), (c, text)
        read += 1
    assert declined > 50 and read > 10  # both kinds met


def test_feed_lines_colour_each_segment_as_a_line_collection_would():
    """The picture's path: one polyline per colour, each segment's colour the one
    LineCollection(seg, cmap, norm).set_array(values) gives it (NaN values not drawn)."""
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    from finplan.plots.path import _feed_cmap, _feed_lines

    rng = np.random.default_rng(2)
    n = 5000
    pts = np.cumsum(rng.normal(size=(n + 1, 2)), axis=0)
    seg = np.stack([pts[:-1], pts[1:]], axis=1)
    values = rng.uniform(0, 12, n)
    values[[0, 10, 4999]] = [0.0, 12.0, np.nan]
    cmap, norm = _feed_cmap(), Normalize(vmin=0.0, vmax=12.0)
    ref = LineCollection(seg, cmap=cmap, norm=norm)
    ref.set_array(values)
    want = ref.to_rgba(values)
    lc = _feed_lines(seg, values, cmap, norm, 1.0)
    colours = lc.get_colors()
    drawn = {}
    for line, colour in zip(lc.get_segments(), colours):
        pairs = line[np.isfinite(line[:, 0])].reshape(-1, 2, 2)
        for a, b in pairs:
            drawn[(tuple(a), tuple(b))] = tuple(colour)
    assert len(lc.get_segments()) <= cmap.N
    for i in range(n):
        key = (tuple(seg[i, 0]), tuple(seg[i, 1]))
        if np.isnan(values[i]):
            assert key not in drawn
        else:
            assert drawn[key] == tuple(want[i])


@needs_c
def test_compiled_csv_reader_text_of_the_last_column_of_a_one_row_file():
    from finplan.program import poses

    for text in ("a,tool_footprint\n1.5,flat\n", "a,tool_footprint\n1.5,flat"):
        cols, texts = poses._csv_columns_compiled(text)
        assert list(texts["tool_footprint"]) == ["flat"] and cols["a"].tolist() == [1.5]


def test_compiled_rows_threads_follow_the_helper_thread_rule(monkeypatch):
    """threads=None: one thread with FINPLAN_SIM_THREADS=1 (or in a pool's worker), the same bytes either way."""
    if not HAVE_COMPILED:
        pytest.skip("finplan._fastfmt was not built")
    from concurrent import futures

    x = np.random.default_rng(4).normal(size=200_000)
    want = b"".join(compiled_rows([(x, 6), (x, 3)], threads=1))
    made = []
    real = futures.ThreadPoolExecutor

    class Counting(real):
        def __init__(self, *a, **k):
            made.append(1)
            super().__init__(*a, **k)

    monkeypatch.setattr(futures, "ThreadPoolExecutor", Counting)
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "1")
    assert b"".join(compiled_rows([(x, 6), (x, 3)], chunk_bytes=1 << 16)) == want and not made
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    assert b"".join(compiled_rows([(x, 6), (x, 3)], chunk_bytes=1 << 16)) == want and made
