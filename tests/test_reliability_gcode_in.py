"""Numbers no machine could mean in a G-code program read in: one line, no RuntimeWarning (issue 16, D10)."""

from __future__ import annotations

import warnings

import pytest

from conftest import SURFACES
from finplan.errors import InputError
from finplan.program.gcode_read import parse_gcode


@pytest.mark.parametrize("number, shown", [
    ("99999999999999999999.5", "X99999999999999999999.5"),
    ("9" * 400, "X" + "9" * 23 + "..."),  # beyond the float range: inf
    ("-1000000001", "X-1000000001"),
])
def test_a_number_beyond_the_bound_is_refused_with_its_line_and_no_warning(number, shown):
    text = f"G21 G90\nG0 X0 Y0 Z5\nG1 X{number} Y0 Z0 F600\n"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "invalid value encountered in cast" was printed here
        with pytest.raises(InputError) as err:
            parse_gcode(text, "p.ngc")
    assert str(err.value) == f"p.ngc: line 3: {shown}: a number beyond +-1e+09 is not supported"


def test_a_large_number_within_the_bound_is_read():
    prog = parse_gcode("G21 G90\nG0 X0 Y0 Z5\nG1 X999999999 Y0 Z0 F600\n", "p.ngc")
    assert prog is not None


def test_the_command_refuses_it_in_one_line(tmp_path, cli):
    (tmp_path / "p.ngc").write_text("G21 G90\nG0 X0 Y0 Z5\nG1 X" + "9" * 400 + " Y0 Z0 F600\n")
    r = tmp_path / "r.yaml"
    r.write_text(f"recipe: 1\nname: gq\nsurface: {SURFACES / 'die.json'}\ntool: {{diameter_mm: 10}}\n"
                 "path: {pattern: program, file: p.ngc}\nmotion: {feed_mm_s: 5, accel_mm_s2: 50}\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        code, out, err = cli("path", "generate", str(r), "-o", str(tmp_path / "o.csv"))
    assert code == 2
    assert err.strip().splitlines() == [f"Error: {tmp_path / 'p.ngc'}: line 3: X{'9' * 23}...: a number beyond "
                                        "+-1e+09 is not supported"]
    assert not (tmp_path / "o.csv").exists()
