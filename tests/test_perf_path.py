"""Issue 12, ``path generate``: the faster writers and start-up keep their output byte for byte.

* the JSON trajectory written a block of rows at a time (``json_chunks``) against the text
  ``json.dumps`` made of the Python lists before (``json_data``);
* ``fixedfmt.repr_column`` against ``repr`` of numpy's rounding, value by value;
* the console script's lazy loading of command modules against the modules that register them.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from finplan.jsonio import json_text
from finplan.program.fixedfmt import join_rows, repr_column
from finplan.program.poses import json_chunks, json_data, write_json
from finplan.trajectory.model import Trajectory

ROOT = Path(__file__).resolve().parents[1]
SURFACES = ROOT / "surfaces"


def ref_json(tr: Trajectory, decimals: int = 6) -> bytes:
    """The JSON as the writer before issue 12's fix wrote it: Python lists through json.dumps."""
    return json_text(json_data(tr, decimals), separators=(",", ":")).encode("ascii")


def awkward_trajectory(n: int, seed: int, dt: float = 0.01) -> Trajectory:
    """Values that stress the text: exponent-form reprs (< 1e-4), values rounding to +-0, ties, big values."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.full(n, dt)) - dt
    p = rng.normal(0, 100, (n, 3))
    p[::5, 0] = rng.normal(0, 1e-4, len(p[::5]))  # many below 1e-4: repr writes 1.2e-05
    p[1::7, 1] = -3e-7  # rounds to -0.0, written 0.0
    p[2::9, 2] = 0.0078125 * rng.integers(-500, 500, len(p[2::9]))  # exact binary ties
    p[3::11, 0] = rng.normal(0, 1e8, len(p[3::11]))  # 13 significant digits
    p[4::13] = np.round(p[4::13], 2)  # trailing zeros
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    feed = np.abs(rng.normal(10, 5, n))
    feed[::17] = 0.0
    seg = np.repeat(np.arange(n // 10 + 1), 10)[:n]
    meta = {"pattern": "random", "corner": "stop", "feed_mm_s": 25.0, "note": "caf\u00e9 \u2713", "nan": float("nan"),
            "tool": {"diameter_mm": 4.0, "footprint": "flat", "footprint_sigma_mm": 1.0}}
    return Trajectory.from_arrays(t, p, q, feed, nrm, segment=seg, meta=meta)


@pytest.mark.parametrize("d", [1, 3, 6, 9, 15])
def test_repr_column_is_json_of_numpy_round(d):
    rng = np.random.default_rng(d)
    x = np.concatenate([rng.normal(0, 10.0 ** rng.integers(-8, 6, 4000)), [0.0, -0.0, 1e-4, -1e-4, 9.99e-5, 5e-5,
                                                                         0.5, -0.5, 2.5, 1.0, 123456.0]])
    x = x[np.abs(x) * 10.0 ** d < 2.0 ** 51]
    text = join_rows([repr_column(x, d)], sep=",", end="\n").decode().splitlines()
    assert text == [json.dumps(v) for v in (np.round(x, d) + 0.0).tolist()]


def test_repr_column_non_finite_and_huge_go_through_python():
    x = np.array([1.0, np.nan, -np.inf, 2.5e-5])
    assert join_rows([repr_column(x, 6)], sep=",", end=";") == b"1.0;null;null;2.5e-05;"
    big = np.array([1.5, 3e12, -7.25])  # 3e12 * 1e6 is beyond the exact range
    assert join_rows([repr_column(big, 6)], sep=",", end=";") == b"1.5;3000000000000.0;-7.25;"


@pytest.mark.parametrize("seed,dt,block", [(0, 0.01, 8192), (1, 0.001, 7), (2, 1e-7, 64), (3, 0.01, 1)])
def test_json_same_bytes_as_the_list_writer(tmp_path, seed, dt, block):
    tr = awkward_trajectory(300 + 41 * seed, seed, dt)
    assert b"".join(json_chunks(tr, block_rows=block)) == ref_json(tr)
    out = tmp_path / "t.json"
    write_json(tr, out)
    assert out.read_bytes() == ref_json(tr)
    json.loads(out.read_text())  # strict JSON


def test_json_one_row():
    one = awkward_trajectory(1, 5)
    assert b"".join(json_chunks(one)) == ref_json(one)


def test_json_same_bytes_on_a_plan_and_on_stdout(tmp_path):
    import io

    from finplan.planning import plan
    from finplan.recipe import recipe_from_dict

    r = recipe_from_dict({"name": "json", "surface": str(SURFACES / "die.json"), "tool": {"diameter_mm": 4},
                          "path": {"pattern": "hilbert", "order": 4}, "motion": {"sample_hz": 50}}, ROOT)
    tr = plan(r).trajectory
    buf = io.StringIO()
    write_json(tr, buf)
    assert buf.getvalue().encode("ascii") == ref_json(tr)


# -- start-up: the console script loads the command modules of the command it runs -----------------

def test_modules_of_every_group_are_the_modules_that_register_on_it():
    import importlib

    import finplan.cli as cli
    from finplan.cli._apps import root

    assert cli.app is root
    registered: dict[str, set[str]] = {}
    for info in root.registered_commands:
        registered.setdefault(info.name, set()).add(info.callback.__module__.rsplit(".", 1)[1])
    for group in root.registered_groups:
        for info in group.typer_instance.registered_commands:
            registered.setdefault(group.name, set()).add(info.callback.__module__.rsplit(".", 1)[1])
    assert set(registered) == set(cli.MODULES_OF)
    for word, modules in registered.items():
        assert modules == set(cli.MODULES_OF[word]), word
        order = [m for m in cli._COMMANDS if m in modules]
        assert list(cli.MODULES_OF[word]) == order, word
    for name in cli._COMMANDS:
        importlib.import_module(f"finplan.cli.{name}")
    assert cli.modules_for(["path", "generate", "r.yaml"]) == ("path", "reach")
    assert cli.modules_for(["--version"]) == ()
    assert cli.modules_for(["--version", "--help"]) == cli._COMMANDS
    assert cli.modules_for([]) == cli._COMMANDS
    assert cli.modules_for(["pth"]) == cli._COMMANDS


def test_console_script_version_loads_no_command_module_and_help_lists_all():
    code = ("import sys; sys.argv = ['finplan', '--version']\n"
            "import finplan.cli as c\n"
            "try:\n    c.main()\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.startswith('finplan.cli.') and not m.startswith('finplan.cli._')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.splitlines() == ["finplan 0.1.0", "[]"]
    helped = subprocess.run([sys.executable, "-m", "finplan", "--help"], capture_output=True, text=True, timeout=120)
    assert helped.returncode == 0
    for word in ("recipe", "surface", "path", "taguchi", "run", "backends", "ident", "tune", "calibrate"):
        assert f" {word} " in helped.stdout, word
    one = subprocess.run([sys.executable, "-m", "finplan", "path", "--help"], capture_output=True, text=True,
                         timeout=120)
    assert one.returncode == 0 and "generate" in one.stdout and "reach" in one.stdout and "stats" in one.stdout


# -- the NURBS evaluator: scipy's NdBSpline bits without importing scipy.interpolate -------------------

def _random_spline(rng, k):
    ts = []
    for d in range(2):
        inner = np.sort(rng.choice(np.round(rng.uniform(0, 1, 6), 3), size=int(rng.integers(0, 7))))
        ts.append(np.concatenate([np.zeros(k[d] + 1), inner, np.ones(k[d] + 1)]))
    n = (len(ts[0]) - k[0] - 1, len(ts[1]) - k[1] - 1)
    return ts, rng.normal(size=n + (int(rng.choice([1, 3, 4])),)) * 10 ** rng.uniform(-3, 3)


@pytest.mark.parametrize("seed", range(12))
def test_tensor_bspline_is_ndbspline_bit_for_bit(seed):
    from scipy.interpolate import NdBSpline

    from finplan.geometry.bspline import TensorBSpline

    rng = np.random.default_rng(seed)
    k = (int(rng.integers(0 if seed else 1, 6)), int(rng.integers(1, 6)))
    (tu, tv), c = _random_spline(rng, k)
    xi = rng.uniform(-0.01, 1.01, (5000, 2))  # outside [0, 1]: NaN, as extrapolate=False gives
    xi[:40] = rng.choice(np.concatenate([tu, tv]), (40, 2))  # on knots, repeated ones included
    xi[40:45, 0] = np.nan
    ref = NdBSpline((tu, tv), c, k, extrapolate=False)
    mine = TensorBSpline((tu, tv), c, k)
    got = mine.evaluate3(xi)
    want = (ref(xi), ref(xi, nu=(1, 0)), ref(xi, nu=(0, 1)))
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.shape == w.shape and np.array_equal(g, w, equal_nan=True)
    # called as NdBSpline is, in NurbsSurface.derivatives' order (the memo) and out of it
    for nu in (None, (1, 0), (0, 1), (0, 1), None):
        assert np.array_equal(mine(xi, nu=nu), ref(xi, nu=nu), equal_nan=True)


def test_tensor_bspline_memo_sees_a_changed_array():
    from scipy.interpolate import NdBSpline

    from finplan.geometry.bspline import TensorBSpline

    rng = np.random.default_rng(7)
    (tu, tv), c = _random_spline(rng, (3, 2))
    ref = NdBSpline((tu, tv), c, (3, 2), extrapolate=False)
    mine = TensorBSpline((tu, tv), c, (3, 2))
    xi = rng.uniform(0, 1, (100, 2))
    mine(xi)
    xi[:] = rng.uniform(0, 1, (100, 2))  # the same object, new values
    assert np.array_equal(mine(xi, nu=(1, 0)), ref(xi, nu=(1, 0)))


def test_nurbs_surfaces_plan_without_scipy_interpolate():
    """``path generate`` on the NURBS die imports no scipy.interpolate (0.3-0.7 s of its start-up)."""
    code = ("import sys, warnings; warnings.simplefilter('ignore')\n"
            "from finplan.planning import plan\nfrom finplan.recipe import load_recipe\n"
            f"plan(load_recipe({str(ROOT / 'recipes' / 'die-hilbert5.yaml')!r}, ['path.order=3']))\n"
            "print('scipy.interpolate' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("seed", range(10))
def test_pchip_is_scipys_bit_for_bit(seed):
    from scipy.interpolate import PchipInterpolator as Ref

    from finplan.pchip import PchipInterpolator

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    x = np.cumsum(rng.uniform(0.01, 3.0, n)) * 10 ** rng.uniform(-3, 3)
    kind = seed % 4
    y = (np.cumsum(rng.uniform(0, 2, n)) if kind == 0 else rng.normal(size=n) if kind == 1
         else np.round(rng.normal(size=n), 1) if kind == 2 else np.repeat(rng.normal(size=(n + 1) // 2), 2)[:n])
    q = np.concatenate([rng.uniform(x[0] - 1, x[-1] + 1, 3000), x, [np.nan, x[0], x[-1]]])
    want = Ref(x, y)(q)
    got = PchipInterpolator(x, y)(q)
    assert got.shape == want.shape and np.array_equal(got, want, equal_nan=True)
    assert np.array_equal(PchipInterpolator(x, y)(q[5]), Ref(x, y)(q[5]))
    with pytest.raises(ValueError):
        PchipInterpolator(x[::-1], y)


# -- the CSV rows: 6-decimal columns written a word at a time -----------------------------------------

@pytest.mark.parametrize("seed", range(6))
def test_join_rows_words_are_percent_f(seed):
    from finplan.program.fixedfmt import const_block, fixed_column, int_block

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    cols = []
    for _ in range(int(rng.integers(1, 7))):
        x = rng.normal(0, 10.0 ** rng.uniform(-7, 9.5), n)
        x[rng.random(n) < 0.1] = -1e-9  # -0.000000
        x[rng.random(n) < 0.1] = 0.0078125 * rng.integers(-9999, 9999)  # exact ties
        x[rng.random(n) < 0.05] = -123456789.5  # 9 integer digits: three words
        cols.append(x)
    seg = rng.integers(-5, 10 ** int(rng.integers(1, 12)), n)
    for sep, end, with_int, tail in ((",", "\n", True, "4.000000,flat"), (",", "\n", False, ""), (" ", ";\n", False, ""),
                                     ("", "\n", True, "")):
        blocks = [fixed_column(x, 6) for x in cols] + ([int_block(seg)] if with_int else [])
        if tail:
            blocks.append(const_block(tail, n))
        got = join_rows(blocks, sep=sep, end=end).decode()
        rows = []
        for i in range(n):
            fields = ["%.6f" % x[i] for x in cols] + ([str(seg[i])] if with_int else []) + ([tail] if tail else [])
            rows.append(sep.join(fields) + end)
        assert got == "".join(rows)
