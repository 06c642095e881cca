"""The whole-text G-code reader (program_move_arrays, check_program) against the block-by-block originals.

The references below are the functions as they were before the reader was vectorised (one regex
per line, the modal state in Python variables), kept here verbatim so that every result of the
fast reader can be compared with them on random programs: comments, every mode group, G91, G93,
G20, signs, numbers without integer or fraction digits, long digit strings, words glued together.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from _gcode_old_reader import block_rows
from finplan.errors import InputError
from finplan.limits import LimitViolation, check_program, exceeds
from finplan.program.gcode import program_move_arrays, program_moves
from finplan.tolerances import TOL

def reference_moves(text):
    """The block-by-block reader (tests/_gcode_old_reader.py), one dict per move."""
    return [{"line": number, "motion": motion, "xyz_mm": tuple(pos), "feed_mm_s": feed_mm_s, "relative": rel}
            for number, motion, pos, feed_mm_s, rel in block_rows(text.splitlines())]


def reference_check(text, machine):
    worst, counts = {}, {}

    def note(v):
        counts[v.key] = counts.get(v.key, 0) + 1
        w = worst.get(v.key)
        if w is None or abs(v.value - v.limit) > abs(w.value - w.limit):
            worst[v.key] = v

    for mv in reference_moves(text):
        xyz = mv["xyz_mm"]
        if machine.workspace_mm is not None:
            if mv["relative"]:
                raise InputError(f"program line {mv['line']}: relative moves (G91) cannot be checked against "
                                 f"machine.workspace_mm")
            lo, hi = machine.workspace_mm
            for i, name in enumerate("xyz"):
                v = xyz[i]
                if math.isnan(v):
                    continue
                if v > hi[i] + TOL.length_mm:
                    note(LimitViolation(f"workspace {name}", v, float(hi[i]), "mm", f"machine.workspace_mm max {name}",
                                        point_mm=xyz, line=mv["line"]))
                elif v < lo[i] - TOL.length_mm:
                    note(LimitViolation(f"workspace {name}", v, float(lo[i]), "mm", f"machine.workspace_mm min {name}",
                                        point_mm=xyz, line=mv["line"]))
        feed = mv["feed_mm_s"]
        if machine.max_feed_mm_s is not None and feed is not None and exceeds(feed, machine.max_feed_mm_s):
            note(LimitViolation("feed", feed, float(machine.max_feed_mm_s), "mm/s", "machine.max_feed_mm_s",
                                point_mm=xyz, line=mv["line"]))
    return [dataclasses.replace(v, count=counts[k]) for k, v in worst.items()]


def same_moves(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x["line"] == y["line"] and x["motion"] == y["motion"] and x["relative"] == y["relative"]
        assert type(x["motion"]) is int and type(x["line"]) is int
        assert np.array_equal(x["xyz_mm"], y["xyz_mm"], equal_nan=True)
        assert all(type(v) is float for v in x["xyz_mm"])
        assert (x["feed_mm_s"] is None) == (y["feed_mm_s"] is None)
        if x["feed_mm_s"] is not None:
            assert np.array_equal(x["feed_mm_s"], y["feed_mm_s"], equal_nan=True)  # bit for bit


def number(rng):
    kind = rng.integers(8)
    sign = rng.choice(["", "-", "+"], p=[0.6, 0.3, 0.1])
    if kind == 0:
        return sign + str(int(rng.integers(0, 400)))
    if kind == 1:
        return sign + f".{rng.integers(0, 10**4):04d}"
    if kind == 2:
        return sign + f"{rng.integers(0, 400)}."
    if kind == 3:  # long digit strings: Python's float reads them
        return sign + "".join(rng.choice(list("0123456789"), size=int(rng.integers(14, 30)))) + "." + "7" * int(rng.integers(0, 9))
    if kind == 4:
        return sign + "0" * int(rng.integers(1, 20)) + "." + "".join(rng.choice(list("0123456789"), size=int(rng.integers(1, 12))))
    return sign + f"{rng.uniform(-500, 500):.{int(rng.integers(0, 9))}f}".lstrip("-")


def random_program(rng, n_lines, modes=True):
    lines = []
    gs = ["G0", "G1", "G2", "G3", "G1", "G1", "G01", "G0.95", "G1.04", "G61.1", "G64", "G17", "G21", "G90", "G94"]
    if modes:
        gs += ["G20", "G91", "G93", "G90", "G94", "G21"]
    for _ in range(n_lines):
        words = []
        for _ in range(int(rng.integers(0, 6))):
            r = rng.random()
            if r < 0.25:
                words.append(str(rng.choice(gs)))
            elif r < 0.75:
                words.append(str(rng.choice(list("XYZxyz"))) + number(rng))
            elif r < 0.85:
                words.append("F" + number(rng).lstrip("+-"))
            elif r < 0.9:
                words.append(str(rng.choice(["M3", "S2000", "P0.01", "T1", "N10", "X", "G", "X-", "X.", "X+-1",
                                             "X1.2.3", "Y1-2", "%"])))
            elif r < 0.95:
                words.append(str(rng.choice(["(comment X99 G91)", "(a;b) ", "; X77", "(nested (X5) Y6)"])))
            else:
                words.append(" ")
        lines.append(("" if rng.random() < 0.7 else " ").join(words))
    ends = ["\n", "\r\n", "\n"]
    return "".join(line + str(rng.choice(ends)) for line in lines)


@pytest.mark.parametrize("seed", range(12))
def test_moves_equal_the_block_by_block_reader(seed):
    rng = np.random.default_rng(seed)
    text = random_program(rng, 400, modes=seed % 2 == 0)
    same_moves(program_moves(text), reference_moves(text))


def test_moves_of_a_written_program_and_edge_texts():
    lines = ["%", "(header)", "G21 G90 G94 G17", "G0 Z20.0915", "G0 X-58.1382 Y-48.4252", "M3 S20000",
             "G61.1 G1 Z-5.4069 F300.0", "G64 P0.0100 G1 X-58.1382 Y-48.4244 Z-5.4069 F750.0"]
    lines += [f"G1 X{x:.4f} Y{y:.4f} Z{z:.4f}" for x, y, z in np.random.default_rng(1).uniform(-99, 99, (3000, 3))]
    lines += ["G0 Z20.0915", "M5", "M2", "%"]
    for text in ("\n".join(lines) + "\n", "\n".join(lines), "", "\n\n", "G1 X1", "X1 Y2\nG1\nZ3 F60",
                 "g1 x1 f600\n", "G1X1Y2Z3F600", "G1 X1 (unclosed\nY2", "G1 X1\x0cY2\x1cZ3\u2028X4",
                 "G1 X\u0663 F60", "G1 X1 (\u00e9) F60\n", "G20 G1 X1 F10\nG21 Y1"):
        same_moves(program_moves(text), reference_moves(text))
    mv = program_move_arrays("G0 X1 Y2\nG1 Z-3 F600\nG1 X4")
    assert mv.line.tolist() == [1, 2, 3] and mv.motion.tolist() == [0, 1, 1]
    assert mv.xyz_mm.tolist() == [[1, 2, math.nan], [1, 2, -3], [4, 2, -3]] or np.array_equal(
        mv.xyz_mm, [[1, 2, np.nan], [1, 2, -3], [4, 2, -3]], equal_nan=True)
    assert np.isnan(mv.feed_mm_s[0]) and mv.feed_mm_s[1:].tolist() == [10.0, 10.0]


def violations(v):
    return [(x.quantity, x.value, x.limit, x.unit, x.key, repr(x.point_mm), x.line, x.count) for x in v]


@pytest.mark.parametrize("seed", range(10))
def test_check_program_equals_the_block_by_block_check(seed):
    rng = np.random.default_rng(100 + seed)
    text = random_program(rng, 300, modes=False)
    machines = [SimpleNamespace(workspace_mm=((-100.0, -100.0, -50.0), (100.0, 100.0, 50.0)), max_feed_mm_s=5.0),
                SimpleNamespace(workspace_mm=None, max_feed_mm_s=2.0),
                SimpleNamespace(workspace_mm=((-300.0, -300.0, -300.0), (300.0, 300.0, 300.0)), max_feed_mm_s=None),
                SimpleNamespace(workspace_mm=None, max_feed_mm_s=None)]
    for m in machines:
        assert violations(check_program(text, m)) == violations(reference_check(text, m))


def test_check_program_relative_moves_and_ties():
    box = SimpleNamespace(workspace_mm=((0.0, 0.0, 0.0), (10.0, 10.0, 10.0)), max_feed_mm_s=1.0)
    text = "G1 X5 F30\nG91\nG1 X1\n"
    with pytest.raises(InputError, match="program line 3: relative moves"):
        check_program(text, box)
    with pytest.raises(InputError, match="program line 3: relative moves"):
        reference_check(text, box)
    # a box's max and min are two limits, in the order the program first breaches them; equal
    # breaches: the first in the program is the worst
    text = "G1 X12 F120\nG1 X-2\nG1 Y-2 X5\nG1 Z13 F30\nG1 X14\nG1 X-2\n"
    got = check_program(text, box)
    assert violations(got) == violations(reference_check(text, box))
    assert [(v.key, v.line, v.count) for v in got] == [
        ("machine.workspace_mm max x", 5, 2), ("machine.max_feed_mm_s", 1, 3), ("machine.workspace_mm min x", 2, 2),
        ("machine.workspace_mm min y", 3, 4), ("machine.workspace_mm max z", 4, 3)]
    assert got[0].value == 14.0 and got[0].limit == 10.0 and got[1].value == 2.0 and got[2].value == -2.0
