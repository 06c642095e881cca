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
from finplan.program.poses import _beside, write_parquet  # noqa: E402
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
        _beside(work, lambda: seen.append("gate"))
    assert seen == ["gate"]

    def gate():
        raise LimitError("the gate's error comes first")

    with pytest.raises(LimitError, match="first"):
        _beside(work, gate)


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
