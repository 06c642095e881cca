"""geomdl's reading of a JSON surface as a test, not a check at every load: every file geomdl refuses,
finplan's own reader refuses too (the shipped surfaces mutated field by field), and the two agree on
the surfaces both read.  ``FINPLAN_CHECK_GEOMDL=1`` still runs geomdl at every load."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from finplan.errors import SurfaceError
from finplan.geometry.files import load_geomdl_json

exchange = pytest.importorskip("geomdl.exchange")

ROOT = Path(__file__).resolve().parents[1]
DIE = ROOT / "surfaces" / "die.json"


def _mutations(doc: dict) -> list[tuple[str, dict]]:
    """(label, document) pairs: one field of the surface changed each."""
    out: list[tuple[str, dict]] = []

    def put(label: str, fn) -> None:
        d = copy.deepcopy(doc)
        fn(d["shape"]["data"][0], d)
        out.append((label, d))

    def setter(key, value):
        return lambda s, d: s.__setitem__(key, value)

    def deleter(key):
        return lambda s, d: s.pop(key)

    for key in ("degree_u", "degree_v", "knotvector_u", "knotvector_v", "size_u", "size_v", "control_points"):
        put(f"no {key}", deleter(key))
    for key in ("degree_u", "degree_v"):
        for value in (0, -1, 2, 4, 9, 2.5, "3", None, True):
            put(f"{key}={value!r}", setter(key, value))
    for key in ("size_u", "size_v"):
        for delta in (-1, 1):
            put(f"{key}{delta:+d}", lambda s, d, key=key, delta=delta: s.__setitem__(key, s[key] + delta))
        for value in (0, -3, 2.0, "9", None):
            put(f"{key}={value!r}", setter(key, value))
    for key in ("knotvector_u", "knotvector_v"):
        put(f"{key} one short", lambda s, d, key=key: s.__setitem__(key, s[key][:-1]))
        put(f"{key} one long", lambda s, d, key=key: s.__setitem__(key, s[key] + [s[key][-1]]))
        put(f"{key} reversed", lambda s, d, key=key: s.__setitem__(key, s[key][::-1]))
        put(f"{key} empty", setter(key, []))
        put(f"{key} a string", lambda s, d, key=key: s.__setitem__(key, ["a"] + s[key][1:]))
        put(f"{key} decreasing inside",
            lambda s, d, key=key: s.__setitem__(key, s[key][:5] + [s[key][4] - 0.5] + s[key][6:]))
        put(f"{key} not a list", setter(key, 3))
        put(f"{key} nan", lambda s, d, key=key: s.__setitem__(key, s[key][:-1] + [math.nan]))
    put("one point short", lambda s, d: s["control_points"].__setitem__("points", s["control_points"]["points"][:-1]))
    put("one point long",
        lambda s, d: s["control_points"].__setitem__("points", s["control_points"]["points"] + [[0.0, 0.0, 0.0]]))
    put("2-D points", lambda s, d: s["control_points"].__setitem__(
        "points", [p[:2] for p in s["control_points"]["points"]]))
    put("a 4-D point", lambda s, d: s["control_points"]["points"][3].append(1.0))
    put("a string coordinate", lambda s, d: s["control_points"]["points"][3].__setitem__(1, "x"))
    put("points not a list", lambda s, d: s["control_points"].__setitem__("points", 7))
    put("no points", lambda s, d: s["control_points"].pop("points"))
    n = len(doc["shape"]["data"][0]["control_points"]["points"])
    for label, w in (("weights of ones", [1.0] * n), ("weights one short", [1.0] * (n - 1)),
                     ("a zero weight", [0.0] + [1.0] * (n - 1)), ("a negative weight", [-1.0] + [1.0] * (n - 1)),
                     ("weights as text", ["1"] * n)):
        put(label, lambda s, d, w=w: s["control_points"].__setitem__("weights", w))
    put("rational without weights", setter("rational", True))
    put("type curve", lambda s, d: d["shape"].__setitem__("type", "curve"))
    put("no data", lambda s, d: d["shape"].__setitem__("data", []))
    put("dimension 2", setter("dimension", 2))
    return out


def _geomdl_reads(path: Path) -> bool:
    try:
        exchange.import_json(str(path))
    except Exception:  # geomdl raises GeomdlException, ValueError, KeyError, TypeError ...
        return False
    except SystemExit:  # pragma: no cover - old geomdl versions
        return False
    return True


def _finplan_reads(path: Path) -> bool:
    try:
        load_geomdl_json(path)
    except SurfaceError:
        return False
    return True


def test_finplan_refuses_every_mutation_geomdl_refuses(tmp_path, monkeypatch):
    monkeypatch.delenv("FINPLAN_CHECK_GEOMDL", raising=False)
    doc = json.loads(DIE.read_text())
    cases = _mutations(doc)
    assert len(cases) > 60
    refused_by_geomdl = 0
    for i, (label, d) in enumerate(cases):
        p = tmp_path / f"m{i}.json"
        p.write_text(json.dumps(d))
        g = _geomdl_reads(p)
        refused_by_geomdl += not g
        if not g:
            assert not _finplan_reads(p), f"{label}: geomdl refuses the file, finplan reads it"
    assert refused_by_geomdl >= 20  # the mutations reach geomdl's own checks


def test_both_read_the_shipped_surface_alike(monkeypatch):
    monkeypatch.delenv("FINPLAN_CHECK_GEOMDL", raising=False)
    g = exchange.import_json(str(DIE))[0]
    s = load_geomdl_json(DIE)
    uv = [(0.0, 0.0), (0.3, 0.7), (0.5, 0.5), (1.0, 0.25), (0.99, 1.0)]
    pts = np.array(g.evaluate_list(uv))  # the die's knots span [0, 1]: the same parameters
    mine = s.evaluate(np.array([u for u, _ in uv]), np.array([v for _, v in uv])).points_mm
    np.testing.assert_allclose(mine, pts, rtol=0, atol=1e-9)


def test_the_check_at_every_load_is_an_option(tmp_path):
    """FINPLAN_CHECK_GEOMDL=1 imports geomdl and runs it; the default load does not import geomdl."""
    code = ("import sys; from finplan.geometry.files import load_geomdl_json; "
            f"load_geomdl_json({str(DIE)!r}); print('geomdl.exchange' in sys.modules)")
    env_off = {k: v for k, v in __import__("os").environ.items() if k != "FINPLAN_CHECK_GEOMDL"}
    off = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env_off, timeout=120)
    on = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                        env={**env_off, "FINPLAN_CHECK_GEOMDL": "1"})
    assert off.returncode == 0 and on.returncode == 0, off.stderr + on.stderr
    assert off.stdout.strip() == "False" and on.stdout.strip() == "True"
