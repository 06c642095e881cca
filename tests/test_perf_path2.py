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
