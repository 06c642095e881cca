"""One G-code reader: the limits gate's move arrays (gcode_read.move_arrays, what
finplan.program.gcode.program_move_arrays returns) against the separate reader they replaced
(tests/_gcode_old_reader.py, kept verbatim), bit for bit, on every shipped recipe's program (three-
and five-axis, linuxcnc and grbl), the golden and shipped program files and random programs with
many G91 and G93 stretches; the arc point cap in the reader's polyline."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import _gcode_old_reader as old
from finplan.errors import InputError, PathError
from finplan.program.gcode import gcode_program, program_move_arrays
from finplan.program.gcode_read import (check_polyline_points, move_arrays, parse_gcode, polyline_point_count,
                                        scan_words)

ROOT = Path(__file__).resolve().parents[1]
RECIPES = sorted(p for p in (ROOT / "recipes").glob("*.yaml") if not p.name.startswith("factors-"))
PROGRAM_FILES = sorted((ROOT / "tests" / "data" / "gcode").glob("*.ngc")) + sorted((ROOT / "recipes" / "programs").glob("*.ngc"))
VARIANTS = {"linuxcnc-3": ["output.dialect=linuxcnc", "output.five_axis=false"],
            "linuxcnc-5": ["output.dialect=linuxcnc", "output.five_axis=true"],
            "grbl-3": ["output.dialect=grbl", "output.five_axis=false"]}


def same(a, b):
    assert a._fields == b._fields
    for name, x, y in zip(a._fields, a, b):
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=True), name  # bit for bit (NaN where NaN)


def agrees_with_the_full_model(text):
    """Where the full reader (parse_gcode, which starts at the origin) reads a program, its move ends are the
    limits gate's positions wherever the gate has them set."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = parse_gcode(text, "p.ngc", lenient=True)
    mv = move_arrays(text)
    assert mv.line.tolist() == prog.line.tolist() and mv.motion.tolist() == prog.motion.tolist()
    set_ = mv.xyz_mm == mv.xyz_mm
    assert np.array_equal(mv.xyz_mm[set_], prog.end_mm[set_])


@pytest.fixture(scope="module")
def plans():
    from finplan.planning import plan
    from finplan.recipe import load_recipe

    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for p in RECIPES:
            out[p.name] = plan(load_recipe(p)).trajectory
    return out


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("recipe", [p.name for p in RECIPES])
def test_every_shipped_recipes_program_reads_the_same(plans, recipe, variant):
    from finplan.recipe import load_recipe

    r = load_recipe(ROOT / "recipes" / recipe, VARIANTS[variant])
    try:
        text = gcode_program(plans[recipe], r)
    except InputError as e:  # a dialect the recipe cannot be written in (hybrid-bonnet needs five axes)
        assert "hybrid-bonnet" in str(e) or "grbl" in str(e)
        pytest.skip(str(e)[:80])
    mv = program_move_arrays(text)
    same(mv, old.program_move_arrays(text))
    assert len(mv.line) > 2 and mv.fed[-2] and not mv.relative.any()
    agrees_with_the_full_model(text)


@pytest.mark.parametrize("path", PROGRAM_FILES, ids=lambda p: p.name)
def test_golden_and_shipped_program_files_read_the_same(path):
    text = path.read_text()
    same(move_arrays(text), old.program_move_arrays(text))
    agrees_with_the_full_model(text)


def runs_program(rng, n_lines, run_len):
    """G90/G91 and G93/G94 switched every ``run_len`` lines on average, inch stretches, signs, blanks."""
    lines = ["G21 G90 G94 G17", "G0 X0 Y0 Z5"]
    for _ in range(n_lines):
        words = []
        if rng.random() < 1.0 / run_len:
            words.append(str(rng.choice(["G91", "G90"])))
        if rng.random() < 0.5 / run_len:
            words.append(str(rng.choice(["G93", "G94"])))
        if rng.random() < 0.2 / run_len:
            words.append(str(rng.choice(["G20", "G21"])))
        words.append(str(rng.choice(["G1", "G0", "", ""])))
        for ch in "XYZ":
            if rng.random() < 0.7:
                words.append(f"{ch}{rng.uniform(-3, 3):.{int(rng.integers(0, 6))}f}")
        if rng.random() < 0.3:
            words.append(f"F{rng.uniform(1, 900):.3f}")
        lines.append(" ".join(words))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("run_len", [1, 2, 50, 500])
def test_incremental_and_inverse_time_stretches_read_the_same(run_len):
    """Both ways of summing incremental runs (few long runs, many short ones) give the controller's own sums."""
    rng = np.random.default_rng(run_len)
    text = runs_program(rng, 3000, run_len)
    mv = move_arrays(text)
    assert mv.relative.any() and not mv.relative.all()
    same(mv, old.program_move_arrays(text))
    same(mv, old._program_moves_blocks(text.splitlines()))


def test_an_axis_never_set_is_set_by_its_first_incremental_word():
    mv = move_arrays("G91 G1 X-0 F60\nX1.5 Y2\nG90 Y7\nG91 Y0.1 Z-1\n")
    same(mv, old.program_move_arrays("G91 G1 X-0 F60\nX1.5 Y2\nG90 Y7\nG91 Y0.1 Z-1\n"))
    assert np.array_equal(mv.xyz_mm, [[0, np.nan, np.nan], [1.5, 2, np.nan], [1.5, 7, np.nan], [1.5, 7.1, -1]],
                          equal_nan=True)


def test_scan_words_reads_every_number_form_as_float_does():
    text = b"X1 Y-2.5 Z+.25 F300. G61.1 X0000.1000 Y123456789012345678.9 Z-\nX1.2.3 A"
    letter, line, value, pos, stop, ok = scan_words(np.frombuffer(text, np.uint8), b"XYZFGA", every=True)
    assert bytes(letter) == b"XYZFGXYZXA" and line.tolist() == [0] * 8 + [1, 1]
    assert ok.tolist() == [True] * 7 + [False, True, False]
    assert value[ok].tolist() == [1.0, -2.5, 0.25, 300.0, 61.1, 0.1, float("123456789012345678.9"), 1.2]
    assert [text[p:s].decode() for p, s, k in zip(pos, stop, ok) if k][-2:] == ["Y123456789012345678.9", "X1.2"]
    letter, line, value, *_ = scan_words(np.frombuffer(text, np.uint8), b"XYZFGA")
    assert len(letter) == 8


ARCS = "G21 G90 G94 G17\nG0 X0 Y0 Z1\nG1 Z0 F300\nG2 X10 Y0 I5 J0 F300\nG2 X0 Y0 I-5 J0\nG2 X10 Y0 I5 J0\nM2\n"


def test_the_arc_point_cap_is_the_polylines():
    prog = parse_gcode(ARCS, "arc.ngc")
    with pytest.raises(PathError) as err:
        prog.polyline(1e-12, max_points=5_000_000)
    assert str(err.value) == ("arc.ngc: path.chord_tol_mm 1e-12 mm divides the program's 3 arcs (radius up to 5 mm) "
                              "into about 7,451,857 points, more than the 5,000,000 a path may have; raise "
                              "path.chord_tol_mm")
    with pytest.raises(PathError):
        check_polyline_points(prog, 1e-12, 5_000_000)
    poly = prog.polyline(0.01, max_points=5_000_000)
    # the count is the points' own within one per move (each arc's pieces rounded up, its move counted once more)
    n = polyline_point_count(prog, 0.01)
    assert abs(len(poly.points_mm) - n) <= prog.n_moves
    assert polyline_point_count(parse_gcode("G1 X1 F60\nX2\n"), 1e-12) == 3.0


def test_the_program_pattern_uses_no_private_reader_function():
    src = (ROOT / "src" / "finplan" / "toolpaths" / "program.py").read_text()
    assert "gcode_read import _" not in src and "_arc_geometry" not in src


@pytest.mark.parametrize("run_len", [1, 3, 400])
def test_the_full_model_carries_incremental_words_as_the_gate_does(run_len):
    """parse_gcode's positions are the same running sums as move_arrays' (one carry, rs274's order)."""
    rng = np.random.default_rng(10 + run_len)
    lines = ["G21 G90 G94 G17", "G0 X0 Y0 Z5", "G1 Z0 F300"]
    for _ in range(2000):
        mode = str(rng.choice(["G90 ", "G91 "])) if rng.random() < 1.0 / run_len else ""
        words = " ".join(f"{ch}{rng.uniform(-3, 3):.4f}" for ch in "XYZ" if rng.random() < 0.8)
        lines.append(mode + "G1 " + (words or "X0.1"))
    text = "\n".join(lines) + "\nM2\n"
    prog = parse_gcode(text, "runs.ngc")
    mv = move_arrays(text)
    assert mv.relative.any() and np.array_equal(prog.end_mm, mv.xyz_mm)


@pytest.mark.parametrize("text, message", [
    ("G1 X1.2.3 F1", "a stray decimal point"), ("G1 X1-2 F1", "a sign without a number"),
    ("G1 X- F1", "a X word without a number"), ("G1 X. F1", "a X word without a number"),
    ("G1 XY1 F1", "a X word without a number"), ("1 G1", "a number without a word letter"),
    ("G1 X1 F1 X2", "two X words on one line (X2)"), ("G61.13 X1", "G61.13 (this G code)")])
def test_the_full_reader_still_refuses_malformed_words(text, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        parse_gcode(text, "s.ngc")
    move_arrays(text)  # the gate's reader never refuses


def test_the_full_reader_reads_every_number_form():
    # (a number beyond +-1e9 is refused: tests/test_reliability_gcode_in.py)
    prog = parse_gcode("G1 X+.5 Y1. Z-0000.2500 F1\nX999999999.1234567890123 Y0.1234567890123456789\n", "n.ngc")
    assert prog.end_mm.tolist() == [[0.5, 1.0, -0.25], [float("999999999.1234567890123"), float("0.1234567890123456789"),
                                                         -0.25]]
