"""`path generate`'s CPU cost, second pass (issue 12): the same bytes whatever the heap setting and the tables."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "die-hilbert5.yaml"
STL_RECIPE = ROOT / "recipes" / "die-stl-hilbert.yaml"

#: the command as the user runs it, with the heap setting of path generate turned into a no-op first
#: (``_done`` set: keep_freed_memory returns at once), so both runs differ only in where memory comes from
_CLI = r"""
import sys
if sys.argv[1] == "default-heap":
    import finplan.trajectory.heap as h
    h._done = True
from finplan.cli import main
sys.argv = ["finplan"] + sys.argv[2:]
main()
"""


def _generate(tmp: Path, heap: str, recipe: Path, order: int, ext: str) -> bytes:
    out = tmp / f"{heap}-{order}.{ext}"
    proc = subprocess.run([sys.executable, "-c", _CLI, heap, "path", "generate", str(recipe), "--set",
                           f"path.order={order}", "-o", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out.read_bytes()


@pytest.mark.parametrize("ext", ["csv", "json", "ngc", "parquet"])
def test_heap_setting_leaves_bytes_unchanged(tmp_path, ext):
    assert _generate(tmp_path, "default-heap", RECIPE, 5, ext) == _generate(tmp_path, "kept", RECIPE, 5, ext)


def test_heap_setting_leaves_stl_csv_unchanged(tmp_path):
    pytest.importorskip("trimesh")
    a = _generate(tmp_path, "default-heap", STL_RECIPE, 5, "csv")
    assert a == _generate(tmp_path, "kept", STL_RECIPE, 5, "csv")


def test_keep_freed_memory_is_idempotent():
    from finplan.trajectory.heap import keep_freed_memory

    first = keep_freed_memory()
    assert isinstance(first, bool)
    assert keep_freed_memory() is first
    if sys.platform.startswith("linux") and "glibc" in " ".join(__import__("platform").libc_ver()):
        assert first


def _string_table(texts):
    raw = "".join(t.rjust(4, "\0") for t in texts).encode("ascii")
    return np.frombuffer(raw, np.uint8).view(np.uint32)


def test_digit_tables_equal_the_string_built_ones():
    from finplan.program import fixedfmt

    assert np.array_equal(fixedfmt._ZF, _string_table([f"{k:04d}" for k in range(10000)]))
    assert np.array_equal(fixedfmt._NL, _string_table([str(k) if k else "" for k in range(10000)]))
    assert np.array_equal(fixedfmt._NL0, _string_table([str(k) for k in range(10000)]))
    for t in (fixedfmt._ZF, fixedfmt._NL, fixedfmt._NL0):
        assert t.dtype == np.uint32 and t.shape == (10000,) and t.flags.c_contiguous


def test_fixed_columns_match_python_formatting():
    from finplan.program.fixedfmt import fixed_column, join_rows

    rng = np.random.default_rng(12)
    x = np.r_[rng.normal(0, 300, 5000), rng.integers(0, 10 ** 6, 3000) / 1000.0, 0.0, -0.0, 0.5, -0.5, 1e-7,
              -1e-7, 9999.99995, 123456789.125, 10000.0, 99999999.0]
    for d in (0, 3, 6):
        text = join_rows([fixed_column(x, d)]).decode()
        assert text.split("\n")[:-1] == ["%.*f" % (d, v) for v in x]


def _old_minimal_quats(p, nrm, b, th, ph):
    """spin_frames' minimal quaternions as computed before the column-wise version: (N, 3, 3) matrices."""
    from finplan.trajectory import spin as sp
    from finplan.trajectory.orientation import _frame_columns, _shepperd, _travel_columns

    n = len(p)
    corners = b[1:-1]
    dcols = _travel_columns(p, b)
    d_in = sp._incoming_directions(p, np.column_stack(dcols), corners)
    f_out = sp._frames_matrix(_frame_columns(nrm, dcols, th, ph))
    f_in = sp._frames_matrix(_frame_columns(nrm[corners], sp._cols(d_in), th, ph))
    pos = np.arange(n) + np.searchsorted(corners, np.arange(n), side="right")
    pos_in = corners + np.arange(len(corners))
    N = n + len(corners)
    fr = np.empty((N, 3, 3))
    fr[pos], fr[pos_in] = f_out, f_in
    where = np.empty(N, dtype=np.intp)
    where[pos], where[pos_in] = np.arange(n), corners
    axes, xr, yr = fr[:, :, 2], fr[:, :, 0], fr[:, :, 1]
    psi = np.cumsum(sp._transport_angles(axes, xr, yr, where, p))
    cs, sn = np.cos(psi)[:, None], np.sin(psi)[:, None]
    out = np.stack([cs * xr + sn * yr, cs * yr - sn * xr, axes], axis=-1)
    qa = _shepperd(*(out[:, i, j] for i in range(3) for j in range(3)), continuous=True)
    return qa[pos], qa[pos_in]


@pytest.mark.parametrize("recipe,order", [("die-hilbert4.yaml", None), ("die-zigzag.yaml", None),
                                          ("violin-nurbs.yaml", None), ("die-hilbert5.yaml", 6)])
@pytest.mark.parametrize("th_deg,ph_deg", [(0.0, 0.0), (10.0, 0.0), (7.0, -4.0)])
def test_minimal_spin_columns_equal_the_matrix_version(recipe, order, th_deg, ph_deg):
    import math

    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.trajectory.spin import spin_frames

    r = load_recipe(ROOT / "recipes" / recipe, [] if order is None else [f"path.order={order}"])
    tp = plan(r).toolpath
    rng = np.random.default_rng(3)
    # the toolpath's own samples, and a jittered copy (other chords, other branches of Shepperd's method)
    for p, nrm in ((tp.points_mm, tp.normals),
                   (tp.points_mm + rng.normal(0, 0.05, tp.points_mm.shape), tp.normals + rng.normal(0, 0.2, tp.normals.shape))):
        b = np.asarray(tp.breaks, dtype=np.intp)
        th, ph = math.radians(th_deg), math.radians(ph_deg)
        fr = spin_frames(p, nrm, b, "minimal", None, th, ph)
        q, q_in = _old_minimal_quats(p, nrm, b, th, ph)
        assert fr.quats_wxyz.tobytes() == q.tobytes()
        assert fr.in_wxyz.tobytes() == (q_in * np.where(np.sign(np.einsum("ij,ij->i", q_in, q[b[1:-1] - 1])) < 0,
                                                        -1.0, 1.0)[:, None]).tobytes()
