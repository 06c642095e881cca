"""The compiled caster of rays along an axis (mesh._AxisCaster, _fastgeom.axis_cast): the same triangle ids as
embree's scene, ray for ray, on the shipped meshes and on meshes made to be hard for it (vertical walls, seen
edge-on or oblique, overhangs, stacked and coincident layers, slivers), at the Hilbert points of the STL recipe,
at points on the mesh's vertices and edges (the worst case) and at random points, for each axis and sign; and
the STL recipe's outputs unchanged (tests/data of this module: the SHA-256 of its CSV and G-code before the
caster).  Where the caster is not certain it hands the ray to embree; the fraction it hands back is checked
to stay small on the STL (it is what makes it fast), never asserted as a time."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("embreex")
fg = pytest.importorskip("finplan._fastgeom")

AXES = [(k, s) for k in range(3) for s in (-1.0, 1.0)]


def _scene(surf):
    return surf._own_embree() if surf._mesh is None else surf.mesh.ray._scene


def _direction(axis: int, sign: float) -> np.ndarray:
    d = np.zeros(3)
    d[axis] = sign
    return d


def _origins(surf, lateral: np.ndarray, axis: int, sign: float) -> np.ndarray:
    """Rays through the (n, 2) lateral points along +-axis, from outside the box as MeshSurface.project puts them."""
    lo, hi = surf.bounds_mm
    la, lb = [k for k in range(3) if k != axis]
    pts = np.empty((len(lateral), 3))
    pts[:, la], pts[:, lb], pts[:, axis] = lateral[:, 0], lateral[:, 1], hi[axis] if sign < 0 else lo[axis]
    d = _direction(axis, sign)
    centre, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo)) + 1.0
    back = np.abs((pts - centre) @ d) + diag
    return pts - back[:, None] * d


def _embree(surf, origins: np.ndarray, d: np.ndarray) -> np.ndarray:
    from finplan.geometry.mesh import unitize_rows

    du = unitize_rows(d[None, :])
    return np.asarray(_scene(surf).run(origins, np.broadcast_to(du, (len(origins), 3))), dtype=np.int64)


def _check(surf, origins: np.ndarray, d: np.ndarray, *, caster: bool | None = True) -> float:
    """Assert the ids of _first_hits (with the caster where it is built) equal embree's; the fraction handed back."""
    from finplan.geometry.mesh import CAST_MIN_RAYS

    assert len(origins) >= CAST_MIN_RAYS
    c = surf._caster(_scene(surf), d)
    if caster is not None:
        assert (c is not None) == caster
    ref = _embree(surf, origins, d)
    surf._cast_stats = None
    got = surf._first_hits(origins, d)
    assert got.dtype == np.int64
    bad = np.flatnonzero(got != ref)
    assert len(bad) == 0, f"{len(bad)} rays differ, first {bad[:5]}: {got[bad[:5]]} vs embree {ref[bad[:5]]}"
    if c is None:
        return 1.0
    n, unsure = surf._cast_stats
    assert n == len(origins)
    # the caster alone: its certain answers are embree's, the others are -1
    raw, unsure2 = c.cast(origins)
    assert unsure2 == unsure == int(np.count_nonzero(raw < 0))
    assert np.array_equal(raw[raw >= 0], ref[raw >= 0])
    return unsure / n


def _on_edges(surf, axis: int, rng, per_edge: int = 3) -> np.ndarray:
    """Lateral points on the mesh's corners, edge midpoints and edges, each also moved off them by 1e-12 to
    1e-3 of the mesh's size in a random direction (the rays the float32 tests could decide either way)."""
    la, lb = [k for k in range(3) if k != axis]
    tri = surf._tri[:, :, [la, lb]]
    size = float(np.max(surf.bounds_mm[1] - surf.bounds_mm[0]))
    pts = [tri.reshape(-1, 2)]
    for _ in range(per_edge):
        w = rng.uniform(0.0, 1.0, (len(tri), 1))
        k = rng.integers(0, 3, len(tri))
        a, b = tri[np.arange(len(tri)), k], tri[np.arange(len(tri)), (k + 1) % 3]
        pts.append(a + w * (b - a))
    pts.append(0.5 * (tri[:, 0] + tri[:, 1]))
    p = np.concatenate(pts)
    scale = size * 10.0 ** rng.uniform(-12, -3, len(p))
    ang = rng.uniform(0, 2 * np.pi, len(p))
    moved = p + (scale * np.array([np.cos(ang), np.sin(ang)])).T
    return np.concatenate([p, moved])


def _stl(cache: bool):
    """The die STL through trimesh's scene (cache=False: processed now) or through finplan's own (cache entry)."""
    from finplan.geometry.mesh import MeshSurface, _CACHE_ARRAYS

    surf = MeshSurface.load(ROOT / "surfaces" / "die.stl", cache=False)
    if not cache:
        return surf
    arrays = {"vertices": surf._vertices, "faces": surf._faces, "face_normals": surf._face_n,
              "vertex_normals": surf._vert_n, "rows": surf._face_rows(np.array([0.0, 0.0, -1.0])),
              "bounds": surf._bounds, "area": np.float64(surf._area), "scale": np.float64(surf._scale),
              "watertight": np.bool_(surf.watertight)}
    assert set(arrays) == set(_CACHE_ARRAYS)
    return MeshSurface._from_arrays(arrays, source="die.stl")


# --- the shipped meshes ------------------------------------------------------------------------------


@pytest.mark.parametrize("order", [5, 6, 7, 8, 9])
def test_die_stl_hilbert_points(order) -> None:
    """The STL recipe's own rays (its Hilbert points) at orders 5 to 9: embree's ids, few handed back."""
    from finplan.recipe import load_recipe
    from finplan.toolpaths import generate_toolpath

    r = load_recipe(ROOT / "recipes" / "die-stl-hilbert.yaml", [f"path.order={order}"])
    surf = _stl(cache=True)
    tp = generate_toolpath(surf, r.path, r.tool)
    xy = tp.points_mm[:, :2]
    if len(xy) < 1_024:
        xy = np.concatenate([xy] * (1_024 // len(xy) + 1))
    frac = _check(surf, _origins(surf, xy, 2, -1.0), _direction(2, -1.0))
    assert frac < 0.05


@pytest.mark.parametrize("cache", [False, True])
@pytest.mark.parametrize("axis,sign", AXES)
def test_die_stl_every_axis(cache, axis, sign) -> None:
    """Random rays (some missing the mesh) and rays on its corners and edges along each axis; along x and y
    the height field is seen edge-on and the caster declines (embree answers)."""
    surf = _stl(cache)
    rng = np.random.default_rng(axis * 2 + (sign > 0))
    la, lb = [k for k in range(3) if k != axis]
    lo, hi = surf.bounds_mm
    pad = 0.05 * (hi - lo)
    rand = np.column_stack([rng.uniform(lo[la] - pad[la], hi[la] + pad[la], 30000),
                            rng.uniform(lo[lb] - pad[lb], hi[lb] + pad[lb], 30000)])
    edges = _on_edges(surf, axis, rng, per_edge=1)
    built = axis == 2
    for lateral in (rand, edges):
        frac = _check(surf, _origins(surf, lateral, axis, sign), _direction(axis, sign),
                      caster=built if axis == 2 else None)
        if built and lateral is rand:
            assert frac < 0.2  # the misses (about 17 %) and rays near an edge


def test_die_stl_in_pieces_on_two_threads(monkeypatch) -> None:
    """The cast in pieces on two threads (as a plan's large casts run): the same ids and the same count."""
    from finplan.geometry import mesh

    monkeypatch.setattr(mesh, "THREAD_MIN_ROWS", 10)
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    surf = _stl(cache=True)
    rng = np.random.default_rng(4)
    lateral = np.r_[rng.uniform(-58, 58, (20000, 2)), _on_edges(surf, 2, rng, per_edge=1)[:20000]]
    frac = _check(surf, _origins(surf, lateral, 2, -1.0), _direction(2, -1.0))
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "1")
    assert _check(surf, _origins(surf, lateral, 2, -1.0), _direction(2, -1.0)) == frac


def test_die_stl_vertex_grid() -> None:
    """A grid of rays through the die's own corner coordinates and halfway between them (its corners lie on
    a grid): every ray on a corner or an edge line."""
    surf = _stl(cache=True)
    xs, ys = np.unique(surf._vertices[:, 0]), np.unique(surf._vertices[:, 1])
    xs = np.sort(np.r_[xs, 0.5 * (xs[1:] + xs[:-1])])[::3]
    ys = np.sort(np.r_[ys, 0.5 * (ys[1:] + ys[:-1])])[::3]
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    lateral = np.column_stack([gx.ravel(), gy.ravel()])
    for sign in (-1.0, 1.0):
        _check(surf, _origins(surf, lateral, 2, sign), _direction(2, sign))


def test_step_mesh() -> None:
    """The holed die's STEP file tessellated as a mesh (its holes' edges, its slivers)."""
    pytest.importorskip("OCP")
    from finplan.geometry.step import load_cad

    surf = load_cad(str(ROOT / "surfaces" / "die-holed.step") + "#mesh")
    rng = np.random.default_rng(5)
    lo, hi = surf.bounds_mm
    for axis, sign in AXES:
        la, lb = [k for k in range(3) if k != axis]
        rand = np.column_stack([rng.uniform(lo[la], hi[la], 20000), rng.uniform(lo[lb], hi[lb], 20000)])
        edges = _on_edges(surf, axis, rng, per_edge=1)
        for lateral in (rand, edges):
            _check(surf, _origins(surf, lateral, axis, sign), _direction(axis, sign),
                   caster=True if axis == 2 else None)


# --- meshes made to be hard ---------------------------------------------------------------------------


def _hard_mesh(up: int, seed: int = 0):
    """A closed box of a height field (its vertical walls along the axes, seen edge-on from above) with, over
    it: an overhanging tilted sheet, a fold (two sheets 1e-9 apart), a coincident copy of some triangles, an
    oblique vertical wall, a steep (almost vertical) strip, slivers and needles; ``up`` is the axis the height
    field's z is put on."""
    import trimesh

    from finplan.geometry.mesh import MeshSurface

    rng = np.random.default_rng(seed)
    v: list[np.ndarray] = []
    f: list[np.ndarray] = []

    def add(verts, faces) -> None:
        n0 = sum(len(x) for x in v)
        v.append(np.asarray(verts, float))
        f.append(np.asarray(faces, np.int64) + n0)

    m = 16
    x = np.linspace(0.0, 10.0, m + 1)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    gz = 1.0 + 0.4 * np.sin(gx) * np.cos(0.7 * gy) + rng.uniform(-0.01, 0.01, gx.shape)
    top = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    idx = np.arange((m + 1) ** 2).reshape(m + 1, m + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    add(top, np.r_[np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    # the box's walls and bottom (walls exactly vertical, along the axes)
    for i0, i1 in ((0, 0), (m, m)):
        for along in (0, 1):
            line = idx[i0, :] if along == 0 else idx[:, i0]
            pts = top[line]
            low = pts.copy()
            low[:, 2] = -1.0
            k = len(pts)
            q = np.arange(k - 1)
            add(np.r_[pts, low], np.r_[np.column_stack([q, q + 1, q + k]), np.column_stack([q + 1, q + k + 1, q + k])])
    add([[0, 0, -1], [10, 0, -1], [10, 10, -1], [0, 10, -1]], [[0, 2, 1], [0, 3, 2]])
    # an overhanging tilted sheet over part of the field
    add([[2, 2, 3.0], [7, 2, 4.5], [7, 6, 4.5], [2, 6, 3.0]], [[0, 1, 2], [0, 2, 3]])
    # a fold: two sheets 1e-9 mm apart, the lower one larger
    add([[1, 7, 5.0], [4, 7, 5.0], [4, 9, 5.0]], [[0, 1, 2]])
    add([[0.5, 6.5, 5.0 - 1e-9], [4.5, 6.5, 5.0 - 1e-9], [4.5, 9.5, 5.0 - 1e-9]], [[0, 1, 2]])
    # coincident copies of a few top triangles (exact ties)
    add(top, np.column_stack([a, b, c])[:20])
    # an oblique vertical wall and a steep strip
    add([[6, 7, 0.5], [9, 9.5, 0.5], [9, 9.5, 4.0], [6, 7, 4.0]], [[0, 1, 2], [0, 2, 3]])
    add([[8, 1, 1.0], [8.0001, 4, 1.0], [8.0, 4, 6.0], [7.9999, 1, 6.0]], [[0, 1, 2], [0, 2, 3]])
    # slivers and needles
    add([[3, 8, 6.0], [6, 8.00001, 6.0], [4, 8, 6.0]], [[0, 1, 2]])
    add([[5, 3, 6.5], [5.00002, 5, 6.5], [5.00001, 3, 6.6]], [[0, 1, 2]])
    verts, faces = np.concatenate(v), np.concatenate(f)
    perm = {2: [0, 1, 2], 0: [1, 2, 0], 1: [2, 0, 1]}[up]  # the height field's z on axis `up`
    out = np.empty_like(verts)
    out[:, perm[2]], out[:, perm[0]], out[:, perm[1]] = verts[:, 2], verts[:, 0], verts[:, 1]
    mesh = trimesh.Trimesh(out * 3.7 - 11.0, faces, process=False)
    return MeshSurface(mesh, source="hard")


@pytest.mark.parametrize("up", [0, 1, 2])
@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_hard_mesh(up, sign) -> None:
    surf = _hard_mesh(up)
    rng = np.random.default_rng(up)
    la, lb = [k for k in range(3) if k != up]
    lo, hi = surf.bounds_mm
    rand = np.column_stack([rng.uniform(lo[la] - 1, hi[la] + 1, 40000), rng.uniform(lo[lb] - 1, hi[lb] + 1, 40000)])
    edges = _on_edges(surf, up, rng)
    fracs = [_check(surf, _origins(surf, lateral, up, sign), _direction(up, sign)) for lateral in (rand, edges)]
    assert fracs[0] < 0.5  # it answers most rays itself
    c = surf._caster(_scene(surf), _direction(up, sign))
    assert 0 < len(c.bad) <= 64  # the oblique wall and the slivers: tested by every ray
    # across: the walls in front, the height field edge-on (the caster may decline)
    for axis in (la, lb):
        lat = [k for k in range(3) if k != axis]
        pts = np.column_stack([rng.uniform(lo[lat[0]], hi[lat[0]], 5000), rng.uniform(lo[lat[1]], hi[lat[1]], 5000)])
        _check(surf, _origins(surf, pts, axis, sign), _direction(axis, sign), caster=None)


def test_hard_mesh_a_grid_on_its_corners() -> None:
    """Rays exactly through the hard mesh's corner coordinates (many on edges and corners of several triangles,
    on the walls' planes, on the coincident copies)."""
    surf = _hard_mesh(2, seed=3)
    xs, ys = np.unique(surf._vertices[:, 0]), np.unique(surf._vertices[:, 1])
    xs, ys = np.r_[xs, 0.5 * (xs[1:] + xs[:-1])], np.r_[ys, 0.5 * (ys[1:] + ys[:-1])]
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    lateral = np.column_stack([gx.ravel(), gy.ravel()])
    for sign in (-1.0, 1.0):
        _check(surf, _origins(surf, lateral, 2, sign), _direction(2, sign))


@pytest.mark.parametrize("offset,unit", [(0.0, 1.0), (1e5, 1.0), (-3e4, 1e-3), (0.0, 50.0)])
def test_random_meshes(offset, unit) -> None:
    """Random triangle soups (overlapping at random depths, some nearly tied), near the origin and far from it,
    small and large: every certain answer is embree's."""
    import trimesh

    from finplan.geometry.mesh import MeshSurface

    rng = np.random.default_rng(42)
    for trial in range(6):
        n = 300
        centres = rng.uniform(0, 20, (n, 3))
        size = 10.0 ** rng.uniform(-1.5, 0.5, (n, 1, 1))
        verts = (centres[:, None, :] + size * rng.normal(size=(n, 3, 3))).reshape(-1, 3) * unit + offset
        if trial % 2:
            verts[1::3, 2] = verts[0::3, 2] + 1e-7 * rng.normal(size=n)  # near ties in depth
        mesh = trimesh.Trimesh(verts, np.arange(3 * n).reshape(-1, 3), process=False)
        surf = MeshSurface(mesh, source="soup")
        lo, hi = surf.bounds_mm
        for axis, sign in AXES:
            la, lb = [k for k in range(3) if k != axis]
            pts = np.column_stack([rng.uniform(lo[la], hi[la], 4000), rng.uniform(lo[lb], hi[lb], 4000)])
            _check(surf, _origins(surf, np.r_[pts, _on_edges(surf, axis, rng, per_edge=1)], axis, sign),
                   _direction(axis, sign), caster=None)


# --- the plan and its outputs --------------------------------------------------------------------------


def _toolpath(order: int, caster: bool, monkeypatch):
    from finplan.geometry.mesh import MeshSurface
    from finplan.recipe import load_recipe
    from finplan.toolpaths import generate_toolpath

    r = load_recipe(ROOT / "recipes" / "die-stl-hilbert.yaml", [f"path.order={order}"])
    surf = _stl(cache=True)
    with monkeypatch.context() as m:
        if caster:  # built before the plan casts (a small plan would not build it)
            assert surf._caster(_scene(surf), _direction(2, -1.0)) is not None
        else:
            m.setattr(MeshSurface, "_caster", lambda self, scene, d, build=True: None)
        return generate_toolpath(surf, r.path, r.tool)


@pytest.mark.parametrize("order", [5, 7, 9])
def test_toolpath_bit_for_bit(order, monkeypatch) -> None:
    fast = _toolpath(order, True, monkeypatch)
    ref = _toolpath(order, False, monkeypatch)
    for f in ("points_mm", "normals", "s_mm", "breaks", "corner_rad"):
        a, b = getattr(fast, f), getattr(ref, f)
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), f


#: SHA-256 of `finplan path generate recipes/die-stl-hilbert.yaml --set path.order=N -o oN.csv|.ngc` before
#: the caster (recorded on the tree of 772256b)
OUTPUTS = {
    5: ("21c8b0dd5b50c1b89cdf6a605197c3ef051b47cdcab5cb5a9de1bf9fb2edafb7",
        "f94db7fc167890cf60474c5ce7744b4b4758bfdc1aa5ca92804148623d4aaa7e"),
    6: ("1e9d1c4d8ca201aac2e8181ca01752cfbea6f6089c749ab8b48b96f9f06ab22b",
        "d4e4fe07f4dea071355c6bc17474a95a46ccb807d3605c9665d25a2d6c2b2c0d"),
    7: ("7e05ea51a46e7597c3dc076d069d22a4cdf7f9e0c141ff28a7d3cd56fa486500",
        "c7e79944051dced9a6a202a88e60f5a733e3e15adab40e9f9df453381ef9170a"),
    8: ("fa3f039f9f2807a262504b4d73d9387698d7944a0e70484e8283b1d299506bc7",
        "c74a171a55919679df635ba0e7c2f69bdc987fc586694e55a9bb3696563000ec"),
    9: ("efc0604f48575024c5c35d6751e9aa2f2091f12aec9b18c2ad849f8424512236",
        "c9ea15d69c5f21fbf4f5c2887f50f535c0e9781ebb1a4fc95bfa13b9f9826dbe"),
}


@pytest.mark.parametrize("order", sorted(OUTPUTS))
def test_stl_recipe_outputs_unchanged(order, cli, tmp_path) -> None:
    for suffix, want in zip((".csv", ".ngc"), OUTPUTS[order]):
        out = tmp_path / f"o{order}{suffix}"
        code, _, err = cli("path", "generate", ROOT / "recipes" / "die-stl-hilbert.yaml", "--set",
                           f"path.order={order}", "-o", out)
        assert code == 0, err
        assert hashlib.sha256(out.read_bytes()).hexdigest() == want, suffix


def test_caster_built_for_large_casts_only() -> None:
    """The grid is built by a cast of CAST_BUILD_RAYS rays or more (it costs what it saves on about as many);
    smaller casts leave every ray to embree until then, and use it after."""
    from finplan.geometry import mesh

    surf = _stl(cache=True)
    d = _direction(2, -1.0)
    rng = np.random.default_rng(9)
    lo, hi = surf.bounds_mm

    def rays(n):
        return _origins(surf, np.column_stack([rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n)]), 2, -1.0)

    small, large = rays(5000), rays(mesh.CAST_BUILD_RAYS)
    assert np.array_equal(surf._first_hits(small, d), _embree(surf, small, d))
    assert surf._cast_stats is None and surf._caster(_scene(surf), d, build=False) is None
    assert np.array_equal(surf._first_hits(large, d), _embree(surf, large, d))
    assert surf._cast_stats[0] == len(large) and surf._caster(_scene(surf), d, build=False) is not None
    assert np.array_equal(surf._first_hits(small, d), _embree(surf, small, d))
    assert surf._cast_stats[0] == len(small)


@pytest.mark.parametrize("cache", [False, True])
def test_caster_prepared_on_a_helper_thread(cache, monkeypatch) -> None:
    """PlaneChart.prepare -> MeshSurface.prepare_cast builds the caster on a helper thread for the key the cast
    then asks (embree's frame, trimesh's scene or finplan's own): one grid, the same ids; nothing without a
    helper thread or for fewer rays than repay it."""
    from finplan.geometry import mesh

    d = _direction(2, -1.0)
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    surf = _stl(cache)
    surf.prepare_cast(d, mesh.CAST_BUILD_RAYS - 1)
    assert not getattr(surf, "_cast_pending", {})
    surf.prepare_cast(d, mesh.CAST_BUILD_RAYS)
    assert len(surf._cast_pending) == 1
    c = surf._caster(_scene(surf), d, build=True)  # waits for the helper's grid
    assert c is not None and len(surf._casters) == 1 and not surf._cast_pending
    _check(surf, _origins(surf, np.random.default_rng(1).uniform(-50, 50, (5000, 2)), 2, -1.0), d)
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "1")
    other = _stl(cache)
    other.prepare_cast(d, mesh.CAST_BUILD_RAYS)
    assert not getattr(other, "_cast_pending", {})


def test_caster_refusals() -> None:
    """Bad arguments to the compiled pass are refused (ValueError), not read out of bounds."""
    surf = _stl(cache=True)
    d = _direction(2, -1.0)
    c = surf._caster(_scene(surf), d)
    o = _origins(surf, np.zeros((4, 2)), 2, -1.0)
    out = np.empty(4, dtype=np.int64)
    args = [c.tab, c.cell_start, c.cell_tri, c.bad, c.grid, o, c.origin, c.scale, c.axes]
    with pytest.raises(ValueError):
        fg.axis_cast(*args, 0, 5, out)
    with pytest.raises(ValueError):
        fg.axis_cast(*args, 0, 4, np.empty(3, dtype=np.int64))
    wrong = c.cell_tri.copy()
    wrong[0] = len(c.tab)
    with pytest.raises(ValueError):
        fg.axis_cast(c.tab, c.cell_start, wrong, c.bad, c.grid, o, c.origin, c.scale, c.axes, 0, 4, out)
    with pytest.raises(ValueError):
        fg.axis_cast(c.tab, c.cell_start[:-1], c.cell_tri, c.bad, c.grid, o, c.origin, c.scale, c.axes, 0, 4, out)
    # non-finite rays are left to embree
    o[1] = (np.nan, 0.0, 0.0)
    o[2] = (np.inf, 0.0, 30.0)
    assert fg.axis_cast(*args, 0, 4, out) >= 2
    assert out[1] == -1 and out[2] == -1
