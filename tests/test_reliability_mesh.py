"""Meshes with non-finite or huge vertices are refused before trimesh processes them (D11, D12, D10's mesh cases).

trimesh's processing drops faces with NaN/inf vertices (a hole planned over, exit 0) and merges
vertices by rounding them to int64 (a 1e200 mm mesh loses half of itself, a mesh offset by 1e15 mm
comes out "degenerate", with RuntimeWarnings on stderr). finplan checks the file's own vertices
first: one ``Error:`` line, exit 2, no warning, no output file.
"""

from __future__ import annotations

import struct
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SURFACES = ROOT / "surfaces"


def grid_triangles(n: int = 10, size_mm: float = 100.0) -> np.ndarray:
    """(2 n^2, 3, 3) the triangles of a flat n x n grid of squares [mm] (200 faces by default)."""
    xs = np.linspace(0.0, size_mm, n + 1)
    tris = []
    for i in range(n):
        for j in range(n):
            a, b = (xs[i], xs[j], 0.0), (xs[i + 1], xs[j], 0.0)
            c, d = (xs[i + 1], xs[j + 1], 0.0), (xs[i], xs[j + 1], 0.0)
            tris += [[a, b, c], [a, c, d]]
    return np.array(tris, dtype=float)


def write_ascii_stl(tris: np.ndarray, path: Path) -> Path:
    lines = ["solid grid"]
    for t in tris:
        lines += [" facet normal 0 0 1", "  outer loop"]
        lines += [f"   vertex {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in t]
        lines += ["  endloop", " endfacet"]
    path.write_text("\n".join(lines + ["endsolid grid", ""]))
    return path


def write_binary_stl(tris: np.ndarray, path: Path) -> Path:
    with path.open("wb") as fh:
        fh.write(b"\0" * 80 + struct.pack("<I", len(tris)))
        for t in tris:
            fh.write(struct.pack("<3f", 0.0, 0.0, 1.0) + t.astype("<f4").tobytes() + b"\0\0")
    return path


def _nan_grid() -> np.ndarray:
    t = grid_triangles()
    t[57, 1, 2] = np.nan  # vertex 3 * 57 + 1 = 172 of the file
    return t


def _inf_grid() -> np.ndarray:
    t = grid_triangles()
    t[3, 0, 0] = np.inf  # vertex 9
    return t


BAD = {
    "nan-ascii": (lambda p: write_ascii_stl(_nan_grid(), p), "vertex 172: coordinates must be finite"),
    "nan-binary": (lambda p: write_binary_stl(_nan_grid(), p), "vertex 172: coordinates must be finite"),
    "inf-ascii": (lambda p: write_ascii_stl(_inf_grid(), p), "vertex 9: coordinates must be finite"),
    "huge-1e30": (lambda p: write_ascii_stl(grid_triangles() * 1e30, p), "vertex 1: coordinates beyond"),
    "huge-1e200": (lambda p: write_ascii_stl((grid_triangles() - 50.0) * 1e200, p), "vertex 0: coordinates beyond"),
    "offset-1e15": (lambda p: write_ascii_stl(grid_triangles() + 1e15, p), "vertex 0: coordinates beyond"),
}


@pytest.fixture(autouse=True)
def cache_home(tmp_path, monkeypatch):
    home = tmp_path / "xdg"
    monkeypatch.setenv("XDG_CACHE_HOME", str(home))
    monkeypatch.delenv("FINPLAN_NO_CACHE", raising=False)
    return home


def _recipe(tmp_path: Path, stl: Path) -> Path:
    r = tmp_path / "r.yaml"
    r.write_text(f"recipe: 1\nname: t\nsurface: {stl.name}\ntool: {{diameter_mm: 4, contact_angle_deg: 0}}\n"
                 "path: {pattern: hilbert, order: 3}\nmotion: {feed_mm_s: 15, accel_mm_s2: 500}\n")
    return r


def _invoke(cli, *args):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, out, err = cli(*args)
    runtime = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    return code, out, err, runtime


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_mesh_refused_by_surface_info(tmp_path, cli, case):
    make, message = BAD[case]
    stl = make(tmp_path / f"{case}.stl")
    code, out, err, runtime = _invoke(cli, "surface", "info", stl, "--format", "json")
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0], err
    assert "Traceback" not in err and out.strip() == ""
    assert runtime == []


@pytest.mark.parametrize("case", ["nan-ascii", "huge-1e30", "offset-1e15"])
def test_bad_mesh_refused_by_path_generate(tmp_path, cli, case):
    make, message = BAD[case]
    stl = make(tmp_path / "part.stl")
    out_csv = tmp_path / "p.csv"
    code, out, err, runtime = _invoke(cli, "path", "generate", _recipe(tmp_path, stl), "-o", out_csv)
    assert code == 2, (out, err)
    errors = [ln for ln in err.splitlines() if ln.startswith("Error: ")]
    assert len(errors) == 1 and message in errors[0], err
    assert "Traceback" not in err
    assert runtime == []
    assert not out_csv.exists()


def test_refusal_in_a_subprocess_has_one_stderr_line(tmp_path):
    """The whole contract as a user sees it: stderr is the one Error: line (no RuntimeWarning printed)."""
    for case in ("nan-binary", "offset-1e15"):
        make, message = BAD[case]
        stl = make(tmp_path / f"{case}.stl")
        proc = subprocess.run([sys.executable, "-m", "finplan", "surface", "info", str(stl)], capture_output=True,
                              text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("Error: ") and message in proc.stderr
        assert proc.stdout == ""


def test_the_library_refuses_before_processing(tmp_path):
    from finplan.errors import SurfaceError
    from finplan.geometry.mesh import MAX_COORD_MM, MeshSurface

    for case, (make, message) in BAD.items():
        stl = make(tmp_path / f"{case}.stl")
        with pytest.raises(SurfaceError, match=message):
            MeshSurface.load(stl, cache=False)
    # a trimesh handed over directly is checked too
    import trimesh

    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0 * MAX_COORD_MM, 0.0]])
    with pytest.raises(SurfaceError, match="vertex 2: coordinates beyond"):
        MeshSurface(trimesh.Trimesh(v, [[0, 1, 2]], process=False))


def test_a_large_mesh_within_the_bound_keeps_its_shape(tmp_path, cli):
    """Offset by 5e8 mm (inside the bound): all 200 faces, 121 merged vertices, the right bounds, no warning."""
    stl = write_ascii_stl(grid_triangles() + [0.0, 0.0, 5e8], tmp_path / "far.stl")
    code, out, err, runtime = _invoke(cli, "surface", "info", stl, "--format", "json")
    assert code == 0, err
    import json

    info = json.loads(out)
    assert info["faces"] == 200 and info["vertices"] == 121
    assert info["bounds_mm"] == [[0.0, 0.0, 5e8], [100.0, 100.0, 5e8]]
    assert info["area_mm2"] == 10000.0
    assert runtime == []


def test_a_cache_entry_of_the_repaired_mesh_is_not_read_back(tmp_path):
    """An entry written before the check (the 199-face repair, cache version 1) must not be used."""
    import trimesh

    from finplan.errors import SurfaceError
    from finplan.geometry import mesh as meshmod

    stl = write_ascii_stl(_nan_grid(), tmp_path / "nan.stl")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        repaired = meshmod.MeshSurface(trimesh.load(str(stl), force="mesh", process=True), source=str(stl))
    assert len(repaired._faces) == 199
    for version in (1, meshmod._CACHE_VERSION):
        old = meshmod._CACHE_VERSION
        meshmod._CACHE_VERSION = version
        try:
            entry = meshmod._cache_entry(stl)
        finally:
            meshmod._CACHE_VERSION = old
        if version == 1:
            meshmod._write_cache(entry, repaired)
    with pytest.raises(SurfaceError, match="vertex 172: coordinates must be finite"):
        meshmod.MeshSurface.load(stl)
    # and a refused mesh leaves no entry of its own
    assert meshmod._cache_entry(stl) is not None and not meshmod._cache_entry(stl).exists()


@pytest.mark.parametrize("suffix", [".stl", ".ply", ".obj", ".off"])
def test_checked_loading_processes_as_trimesh_did(tmp_path, suffix):
    """Reading unprocessed, checking, then processing gives trimesh.load(process=True)'s arrays bit for bit."""
    import trimesh

    from finplan.geometry.mesh import MeshSurface

    if suffix == ".stl":
        path = SURFACES / "die.stl"
    else:
        m = trimesh.load(str(SURFACES / "die.stl"), force="mesh")
        path = tmp_path / f"die{suffix}"
        m.export(path)
    ref = trimesh.load(str(path), force="mesh", process=True)
    got = MeshSurface.load(path, cache=False).mesh
    for k in ("vertices", "faces", "face_normals", "vertex_normals"):
        a, b = np.asarray(getattr(ref, k)), np.asarray(getattr(got, k))
        assert a.dtype == b.dtype and np.array_equal(a, b), k
