"""Parser limits and strictness (issue 16: D9, D17, and the placements of D3).

Every bad input here gives exit 2 and exactly one ``Error:`` line on stderr:

- D9: scalars a YAML tag cannot read (``!!float abc``, a 5,000-digit integer)
  were ``ValueError`` tracebacks from PyYAML's constructor; a geomdl JSON
  nested 100,000 deep was a ``RecursionError`` from ``json.loads`` and one
  with ``size_u: -4`` a numpy ``reshape`` traceback; ``/dev/zero`` (or a
  symlink to it) as a recipe or surface was read until the memory ran out.
  Deep nesting in recipe YAML and ``--set`` values was already refused by
  :mod:`finplan.yamlio` on this tree: those cases are regression tests.
- D17: a key given twice kept its last value; a lone UTF-16 surrogate in a
  name was accepted and killed the summary echo with ``UnicodeEncodeError``
  after the program was on disk.
- D3: the alias bomb in every placement the report lists, the YAML surface
  spec and ``--set`` included (already fixed: regression tests).

Cases that did not return on the old tree (bombs, endless reads) run in a
child interpreter with a timeout and an address-space cap, so a regression
fails the test instead of hanging the suite or eating the machine's memory.
No wall time is asserted.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from finplan.errors import FileInputError, RecipeError
from finplan import fileio
from finplan.fileio import read_text
from finplan.recipe import load_recipe, parse_set
from finplan.yamlio import load_yaml

GUARD_S = 120  # generous: each case takes milliseconds when refused, minutes (or for ever) when not
SPEC_CAP_BYTES = 64 * 2**20  # the documented cap on a recipe, surface spec or geomdl JSON
MEMORY_CAP_BYTES = 3 * 2**30  # the child's address space: an unbounded read dies of MemoryError, not the machine

PLANE = "kind: plane\nsize_mm: [20, 20]\n"
RECIPE = ("recipe: 1\nname: plate\nseed: 0\nsurface: plane.yaml\ntool: {diameter_mm: 4}\n"
          "path: {pattern: zigzag, stepover_mm: 4}\nmotion: {feed_mm_s: 12.5}\n")


@pytest.fixture
def plate(tmp_path: Path) -> Path:
    """A recipe for a quick zigzag on a 20 mm plate (its surface beside it)."""
    (tmp_path / "plane.yaml").write_text(PLANE)
    p = tmp_path / "r.yaml"
    p.write_text(RECIPE)
    return p


def one_error_line(code: int, stdout: str, stderr: str) -> str:
    """The contract for bad input: exit 2, one ``Error:`` line, nothing else on stderr."""
    assert code == 2, (code, stdout[-500:], stderr[-2000:])
    assert stderr.startswith("Error: ") and stderr.count("\n") == 1, stderr[-2000:]
    assert "Traceback" not in stderr and "Warning" not in stderr
    return stderr.strip()


def cli_in_a_child(cases: list[list[str]], cwd: Path) -> list[tuple[int, str, str]]:
    """Run each argv through the CLI in one fresh interpreter, bounded in time and memory."""
    code = textwrap.dedent(f"""
        import json, resource, sys
        resource.setrlimit(resource.RLIMIT_AS, ({MEMORY_CAP_BYTES}, {MEMORY_CAP_BYTES}))
        from typer.testing import CliRunner
        from finplan.cli import app
        out = []
        for args in json.loads(sys.argv[1]):
            res = CliRunner().invoke(app, args)
            out.append((res.exit_code, res.stdout, res.stderr))
        print(json.dumps(out))
    """)
    res = subprocess.run([sys.executable, "-c", code, json.dumps(cases)], capture_output=True, text=True,
                         timeout=GUARD_S, cwd=cwd)
    assert res.returncode == 0, res.stderr[-2000:]
    return [tuple(r) for r in json.loads(res.stdout)]


# --- D9: scalars the constructor cannot read ------------------------------------------------------

@pytest.mark.parametrize("text, message", [
    ("a: 1\nfeed: !!float abc\n", r"^src:2: not a valid float: 'abc'$"),
    ("a: !!int abc\n", r"^src:1: not a valid int: 'abc'$"),
    ("a: !!int ''\n", r"^src:1: not a valid int: ''$"),
    ("a: !!bool maybe\n", r"^src:1: not a valid bool: 'maybe'$"),
    ("a: !!timestamp abc\n", r"^src:1: not a valid timestamp: 'abc'$"),
    ("x:\n  d: 2020-02-30\n", r"^src:2: not a valid timestamp: '2020-02-30' \(day is out of range"),
    ("seed: 1" + "0" * 5000 + "\n", r"^src:1: an integer of 5,001 digits \(at most 4,300\)$"),
])
def test_scalars_a_tag_cannot_read_are_one_line_with_their_line(text, message):
    with pytest.raises(RecipeError, match=message):
        load_yaml(text, "src")


def test_bad_scalars_in_a_recipe_and_in_set_exit_2(cli, plate):
    plate.write_text(RECIPE.replace("feed_mm_s: 12.5", "feed_mm_s: !!float abc"))
    msg = one_error_line(*cli("recipe", "check", plate))
    assert msg == f"Error: {plate}:7: not a valid float: 'abc'"
    plate.write_text(RECIPE.replace("seed: 0", "seed: 1" + "0" * 5000))
    msg = one_error_line(*cli("recipe", "check", plate))
    assert msg == f"Error: {plate}:3: an integer of 5,001 digits (at most 4,300)"
    plate.write_text(RECIPE)
    msg = one_error_line(*cli("recipe", "check", plate, "--set", "motion.feed_mm_s=!!float abc"))
    assert msg == "Error: --set motion.feed_mm_s: not a valid float: 'abc'"
    msg = one_error_line(*cli("recipe", "check", plate, "--set", "seed=1" + "0" * 5000))
    assert msg == "Error: --set seed: an integer of 5,001 digits (at most 4,300)"


# --- D9: deep nesting (recipe YAML and --set: regression; geomdl JSON: new) ------------------------

def test_deep_nesting_in_a_recipe_or_set_is_refused_in_one_line(cli, plate):
    cases = {
        "deep-list-1000": RECIPE + "bogus: " + "[" * 1000 + "]" * 1000 + "\n",
        "deep-list-100000": RECIPE + "bogus: " + "[" * 100_000 + "]" * 100_000 + "\n",
        "deep-map-1000": RECIPE + "bogus: " + "{a: " * 1000 + "1" + "}" * 1000 + "\n",
        "deep-block-map-1000": RECIPE + "".join("  " * i + "k:\n" for i in range(1000)) + "  " * 1000 + "x\n",
        "deep-in-points": RECIPE.replace("pattern: zigzag", "pattern: nurbs, points_mm: "
                                         + "[" * 1000 + "]" * 1000),
    }
    for name, text in cases.items():
        plate.write_text(text)
        msg = one_error_line(*cli("recipe", "check", plate))
        assert msg.startswith(f"Error: {plate}: refused: line ") and "nested more than 100 deep" in msg, name
    plate.write_text(RECIPE)
    for key, depth in (("path.points_mm", 5000), ("name", 3000)):
        msg = one_error_line(*cli("recipe", "check", plate, "--set", f"{key}={'[' * depth}{']' * depth}"))
        assert msg == f"Error: --set {key}: refused: line 1: lists and mappings nested more than 100 deep"


def geomdl(size_u=4, size_v=4, points=None) -> dict:
    pts = points if points is not None else [[float(i % 4), float(i // 4), 0.0] for i in range(16)]
    knots = [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]
    return {"shape": {"type": "surface", "count": 1, "data": [{
        "type": "spline", "rational": False, "dimension": 3, "degree_u": 3, "degree_v": 3,
        "knotvector_u": knots, "knotvector_v": knots, "size_u": size_u, "size_v": size_v,
        "control_points": {"points": pts}}]}}


def test_a_good_geomdl_json_still_loads(cli, tmp_path):
    p = tmp_path / "ok.json"
    p.write_text(json.dumps(geomdl()))
    code, out, err = cli("surface", "info", p)
    assert code == 0, err
    assert "control net 4 x 4" in out


def test_geomdl_json_nested_deeply_is_one_line(cli, tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    msg = one_error_line(*cli("surface", "info", p))
    assert msg == f"Error: {p}: refused: lists and objects nested too deeply for a geomdl surface"
    p.write_text('{"shape": ' + "[" * 500 + "]" * 500 + "}")  # within the recursion limit: not a surface
    msg = one_error_line(*cli("surface", "info", p))
    assert msg.startswith(f"Error: {p}: not a geomdl JSON surface")


def test_geomdl_json_with_a_huge_integer_is_one_line(cli, tmp_path):
    p = tmp_path / "big.json"
    p.write_text(json.dumps(geomdl()).replace('"size_u": 4', '"size_u": 1' + "0" * 5000))
    msg = one_error_line(*cli("surface", "info", p))
    assert msg == f"Error: {p}: not valid JSON for finplan (Exceeds the limit (4300 digits) for integer string conversion)"


@pytest.mark.parametrize("size_u, size_v, shown", [(-4, -4, "-4"), (0, 16, "0"), (4.0, 4, "4.0"), (True, 16, "True"),
                                                   ("4", 4, "'4'")])
def test_geomdl_net_sizes_must_be_whole_numbers_from_1(cli, tmp_path, size_u, size_v, shown):
    p = tmp_path / "size.json"
    p.write_text(json.dumps(geomdl(size_u, size_v)))
    msg = one_error_line(*cli("surface", "info", p))
    assert msg == f"Error: {p}: shape.data[0].size_u: must be a whole number >= 1, got {shown}"


# --- D9: unbounded reads --------------------------------------------------------------------------

def test_devices_as_recipe_or_surface_are_refused_before_reading(tmp_path, plate):
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    (tmp_path / "zero.json").symlink_to("/dev/zero")
    (tmp_path / "zero.yaml").symlink_to("/dev/zero")
    (tmp_path / "zero-recipe.yaml").write_text(RECIPE.replace("plane.yaml", "zero.yaml"))
    results = cli_in_a_child([["recipe", "check", "/dev/zero"],
                              ["surface", "info", str(tmp_path / "zero.json")],
                              ["surface", "info", str(tmp_path / "zero.yaml")],
                              ["path", "generate", str(tmp_path / "zero-recipe.yaml"), "-o", str(tmp_path / "p.csv")]],
                             tmp_path)
    msgs = [one_error_line(*r) for r in results]
    assert msgs[0] == "Error: /dev/zero: is a character device, not a regular file; expected a recipe"
    assert msgs[1] == f"Error: {tmp_path / 'zero.json'}: is a character device, not a regular file; expected a surface file"
    assert msgs[2] == f"Error: {tmp_path / 'zero.yaml'}: is a character device, not a regular file; expected a surface spec"
    assert "zero.yaml: is a character device, not a regular file" in msgs[3]
    assert not (tmp_path / "p.csv").exists()


def test_a_recipe_beyond_the_size_cap_is_refused_before_reading(cli, tmp_path):
    assert getattr(fileio, "MAX_SPEC_BYTES", None) == SPEC_CAP_BYTES
    p = tmp_path / "huge.yaml"
    with open(p, "wb") as fh:  # sparse: no disk used, nothing read
        fh.write(b"recipe: 1\n")
        fh.truncate(SPEC_CAP_BYTES + 1)
    msg = one_error_line(*cli("recipe", "check", p))
    assert msg == (f"Error: {p}: recipe is larger than 64 MB ({SPEC_CAP_BYTES + 1:,} bytes); "
                   f"finplan reads at most 64 MB of it")


def test_read_text_bounds_a_pipe_and_keeps_newlines(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)

    def writer() -> None:
        with open(fifo, "wb") as fh:
            try:
                fh.write(b"x" * 5000)
            except BrokenPipeError:
                pass

    t = threading.Thread(target=writer, daemon=True)
    t.start()
    with pytest.raises(FileInputError, match=r"fifo: data is larger than 0.00\d+ MB; finplan reads at most"):
        read_text(fifo, "data", max_bytes=1000)
    t.join(timeout=30)
    p = tmp_path / "crlf.txt"
    p.write_bytes(b"a\r\nb\rc\n")
    assert read_text(p) == "a\nb\nc\n"  # as Path.read_text reads it


# --- D17: duplicate keys, lone surrogates ---------------------------------------------------------

def test_a_key_given_twice_is_an_error_naming_both_lines(cli, plate):
    plate.write_text(RECIPE + "name: other\n")
    msg = one_error_line(*cli("recipe", "check", plate))
    assert msg == f"Error: {plate}:8: duplicate key 'name' (first given at line 2): give each key once"
    plate.write_text(RECIPE + "output:\n  decimals: 3\n  \"decimals\": 4\n")
    msg = one_error_line(*cli("recipe", "check", plate))
    assert msg == f"Error: {plate}:10: duplicate key 'decimals' (first given at line 9): give each key once"
    with pytest.raises(RecipeError, match=r"^src:1: duplicate key 'a' \(first given at line 1\)"):
        load_yaml("{a: 1, b: 2, a: 3}", "src")
    plate.write_text(RECIPE)
    msg = one_error_line(*cli("recipe", "check", plate, "--set", "tool={a: 1, a: 2}"))
    assert msg == "Error: --set tool: duplicate key 'a' (first given at line 1): give each key once"


def test_keys_that_only_look_alike_and_merges_are_not_duplicates():
    data = load_yaml("a: 1\n'1': x\n1: y\nm: {a: 1}\nn: {a: 2}\n"
                     "base: &b {x: 1, y: 2}\nderived:\n  <<: *b\n  x: 5\n", "src").data
    assert data["a"] == 1 and data["1"] == "x" and data[1] == "y" and data["derived"] == {"x": 5, "y": 2}


def test_a_lone_surrogate_is_refused_at_load(cli, plate):
    plate.write_text(RECIPE.replace("name: plate", 'name: "\\ud83d x"'))
    out = plate.with_name("p.csv")
    msg = one_error_line(*cli("path", "generate", plate, "-o", out))
    assert msg == (f"Error: {plate}:2: a lone UTF-16 surrogate (\\ud83d) in '\\ud83d x': write the character "
                   f"itself (or its \\U0001xxxx escape)")
    assert not out.exists()
    plate.write_text(RECIPE)
    msg = one_error_line(*cli("path", "generate", plate, "-o", out, "--set", 'name="x \\udc00"'))
    assert msg.startswith("Error: --set name: a lone UTF-16 surrogate (\\udc00)")
    assert not out.exists()


def test_surrogate_pairs_and_real_characters_still_load(plate):
    assert parse_set('name="\\ud83d\\ude00 x"') == ("name", "\U0001F600 x")  # a pair, as JSON writes it
    plate.write_text(RECIPE.replace("name: plate", "name: \"\U0001F600 \\U0001F600 gr\u00fcn\""))
    assert load_recipe(plate).name == "\U0001F600 \U0001F600 gr\u00fcn"


# --- D3: the alias bomb in every placement of the report ------------------------------------------

def lol(indent: str, first: str = "l") -> str:
    """Ten levels of ten: 10^9 'lol's expanded from a few hundred bytes."""
    rows = [f"&{first}0 [{', '.join(['lol'] * 10)}]"]
    rows += [f"&{first}{i} [{', '.join([f'*{first}{i - 1}'] * 10)}]" for i in range(1, 10)]
    return "".join(f"{indent}- {r}\n" for r in rows)


def test_alias_bombs_are_refused_in_every_placement(tmp_path):
    (tmp_path / "plane.yaml").write_text(PLANE)
    head = "recipe: 1\nsurface: plane.yaml\n"
    files = {
        "lol-unknown-key": head + "bogus:\n" + lol("  "),
        "lol-name": head + "name:\n" + lol("  "),
        "lol-points": head + "path:\n  pattern: nurbs\n  points_mm:\n" + lol("    "),
        "lol-diameter": head + "tool:\n  diameter_mm:\n" + lol("    "),
        "lol-gains": head + "process:\n  gains:\n    x:\n" + lol("      "),
        "alias-recursive": head + "name: &a [*a]\n",
        "lol-surface": "h:\n" + lol("  ") + "kind: nurbs\ncontrol_points_mm: *l9\n",
    }
    for name, text in files.items():
        (tmp_path / f"{name}.yaml").write_text(text)
    (tmp_path / "r.yaml").write_text(RECIPE)
    (tmp_path / "lol-surface-recipe.yaml").write_text(RECIPE.replace("plane.yaml", "lol-surface.yaml"))
    set_lol = "name=[" + ", ".join(r[2:] for r in lol("").splitlines()) + "]"
    cases = [["recipe", "check", f"{name}.yaml"] for name in files if name != "lol-surface"]
    cases += [["surface", "info", "lol-surface.yaml"],
              ["path", "generate", "lol-surface-recipe.yaml", "-o", "p.csv"],
              ["recipe", "check", "r.yaml", "--set", set_lol],
              ["recipe", "check", "r.yaml", "--set", "path.points_mm=&p [*p]"]]
    results = cli_in_a_child(cases, tmp_path)
    for args, res in zip(cases, results):
        msg = one_error_line(*res)
        assert ": refused: line " in msg, (args, msg)
        assert "alias bomb" in msg or "refers to itself" in msg, (args, msg)
    assert not (tmp_path / "p.csv").exists()
