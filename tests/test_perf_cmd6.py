"""Issue 12, sixth pass: a campaign's fixed start and the plane chart's seed on a parametric surface.

* The plane chart's Newton seed (region._SeedGrid): the compiled nearest point (_fastgeom.nearest_2d) gives
  scipy's cKDTree answer wherever it decides, and leaves ties to cKDTree; the seed grid is made once per
  surface and plane; the plans are the same bits with and without the compiled search.
* The local pool's workers start and warm up while the runs are checked (LocalExecutor.prestart): the same
  results, nothing left running when a check refuses the campaign, no early warm-up for hardware, and the
  fork server preloads what the backend's runs need instead of pandas and scipy.interpolate.
"""

from __future__ import annotations

import multiprocessing as mp
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from campaign_fakes import FakeBackend, HardwareBackend, fake_plan
from finplan.campaign.runner import run_campaign
from finplan.errors import LimitError
from finplan.recipe import load_recipe, recipe_from_dict

from conftest import SURFACES

ROOT = Path(__file__).resolve().parents[1]
fg = pytest.importorskip("finplan._fastgeom")
cKDTree = pytest.importorskip("scipy.spatial").cKDTree


def _nearest(pts, q):
    idx = np.empty(len(q), dtype=np.int64)
    undecided = fg.nearest_2d(np.ascontiguousarray(pts, float), np.ascontiguousarray(q, float), idx, 1e-9)
    return idx, undecided


def _grid(n=129, scale=10.0):
    g = np.linspace(0.0, 1.0, n)
    gu, gv = np.meshgrid(g, g, indexing="ij")
    return np.column_stack([gu.ravel() * scale - scale / 2, gv.ravel() * scale - scale / 2])


def _agrees(pts, q):
    idx, undecided = _nearest(pts, q)
    ref = cKDTree(pts).query(q)[1]
    sure = idx >= 0
    assert (idx[sure] == ref[sure]).all()
    assert undecided == int((~sure).sum())
    return idx, undecided


def test_the_compiled_nearest_point_is_cKDTrees_wherever_it_decides():
    rng = np.random.default_rng(12)
    reg = _grid()
    _, und = _agrees(reg, rng.uniform(-6, 6, (20000, 2)))
    assert und == 0  # random points on a regular grid: a unique nearest every time
    c = (np.arange(32) + 0.5) / 32 * 8 - 4  # Hilbert cell centres over a box
    cx, cy = np.meshgrid(c, c)
    _agrees(reg, np.column_stack([cx.ravel(), cy.ravel()]))
    idx, und = _agrees(reg, reg[::7].copy())  # on the points themselves
    assert und == 0 and (idx == np.arange(0, len(reg), 7)).all()
    warped = np.column_stack([np.sinh(reg[:, 0] / 3) * 4, reg[:, 1] + 0.3 * reg[:, 0] ** 2])
    _, und = _agrees(warped, rng.uniform(-8, 8, (20000, 2)))
    assert und == 0
    _agrees(warped, rng.uniform(-80, 80, (300, 2)))  # far outside the points' box
    for scale in (1e-300, 1e-12, 1e150):  # points spanning a sliver, or a vast box: cells sized safely
        pts = np.column_stack([rng.uniform(0, 1, 3000), rng.uniform(0, 1, 3000) * scale])
        _agrees(pts, np.column_stack([rng.uniform(0, 1, 300), rng.uniform(0, 1, 300) * scale]))


def test_ties_and_degenerate_points_are_left_to_cKDTree():
    rng = np.random.default_rng(3)
    reg = _grid()
    # exactly half-way between two points of a regular grid: a tie
    q = np.array([[reg[0, 0] + 0.5 * (reg[129, 0] - reg[0, 0]), reg[0, 1]]])
    idx, und = _nearest(reg, q)
    assert und == 1 and idx[0] == -1
    collapsed = reg.copy()
    collapsed[:129] = collapsed[0]  # a degenerate edge: 129 parameters at one point
    _, und = _agrees(collapsed, rng.uniform(-6, 6, (5000, 2)))
    assert und > 0
    line = np.column_stack([np.linspace(0, 1, 50), np.zeros(50)])  # no area: every query undecided
    idx, und = _nearest(line, rng.uniform(0, 1, (10, 2)))
    assert und == 10 and (idx == -1).all()
    q = rng.uniform(-6, 6, (10, 2))
    q[4] = np.nan
    idx, und = _nearest(reg, q)
    assert idx[4] == -1 and und == 1
    assert _nearest(reg, np.empty((0, 2)))[1] == 0


def test_the_seed_grid_answers_as_cKDTree_and_is_made_once_per_surface_and_plane(monkeypatch):
    from finplan.geometry import load_surface
    from finplan.toolpaths import region

    surf = load_surface(SURFACES / "die.json")
    e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    seed = region._seed_grid(surf, e1, e2)
    assert region._seed_grid(surf, e1, e2) is seed
    assert region._seed_grid(surf, e2, e1) is not seed
    assert region._seed_grid(load_surface(SURFACES / "die.json"), e1, e2) is not seed
    rng = np.random.default_rng(5)
    lo, hi = seed.pts.min(axis=0), seed.pts.max(axis=0)
    q = rng.uniform(lo, hi, (4000, 2))
    q[:5] = seed.pts[[0, 10, 200, 3000, 16000]]
    ref = cKDTree(seed.pts).query(q)[1]
    assert (seed.nearest(q) == ref).all()
    monkeypatch.setattr(region, "_fg", None)  # without the compiled module: cKDTree for every point
    assert (region._SeedGrid(seed.pts, seed.guv).nearest(q) == ref).all()


@pytest.mark.parametrize("sets", [[], ["path.pattern=zigzag", "path.stepover_mm=0.2"], ["path.order=4"],
                                  ["tool.diameter_mm=3"]])
def test_plane_chart_plans_are_the_same_bits_with_and_without_the_compiled_seed(monkeypatch, sets):
    from finplan.planning import plan
    from finplan.toolpaths import region

    recipe = load_recipe(ROOT / "recipes" / "grinding-l18.yaml", sets)
    fast = plan(recipe).trajectory
    monkeypatch.setattr(region, "_fg", None)
    ref = plan(recipe).trajectory
    for name in ("t_s", "points_mm", "quats_wxyz", "feed_mm_s", "normals"):
        a, b = np.asarray(getattr(fast, name)), np.asarray(getattr(ref, name))
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), name


def _recipe(**machine):
    exp = {"array": "L4", "response": "ra_um", "goal": "smaller",
           "factors": {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
                       "force": {"key": "process.force_n", "levels": [0.556, 1.111]}}}
    d = {"name": "camp", "surface": str(SURFACES / "die.json"), "experiment": exp}
    if machine:
        d["machine"] = machine
    return recipe_from_dict(d)


def _children() -> list:
    return [p for p in mp.active_children() if p.name == "finplan-campaign-worker"]


def test_prestarted_workers_give_the_same_results_and_are_stopped(tmp_path):
    from finplan.campaign.executors import LocalExecutor

    inline = run_campaign(_recipe(), tmp_path / "a", FakeBackend, planner=fake_plan, executor="inline")
    pooled = run_campaign(_recipe(), tmp_path / "b", FakeBackend, planner=fake_plan, jobs=2)
    def plain(res):
        return [(r.key, {k: v for k, v in r.summary.items() if k != "wall_s"}) for r in res.runs]

    assert plain(pooled) == plain(inline) and len(pooled.runs) == 4
    assert _children() == []
    ex = LocalExecutor(2)
    ex.prestart(FakeBackend, 5)  # returns at once; the workers start on a helper thread
    ex._settle()
    assert len(ex.workers) == 2 and all(w.proc.is_alive() for w in ex.workers)
    ex.close()
    assert ex.workers == [] and _children() == []


def test_a_refused_campaign_leaves_no_prestarted_worker_running(tmp_path):
    with pytest.raises(LimitError):
        run_campaign(_recipe(max_feed_mm_s=20.0), tmp_path / "c", FakeBackend, planner=fake_plan, jobs=2)
    deadline = time.monotonic() + 30.0
    while _children() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _children() == [] and not (tmp_path / "c").exists()


def test_a_bad_level_is_refused_before_any_worker_starts(tmp_path, monkeypatch):
    from finplan.campaign.executors import LocalExecutor
    from finplan.errors import InputError

    started = []
    monkeypatch.setattr(LocalExecutor, "prestart", lambda self, *a: started.append(a))
    exp = {"array": "L4", "response": "ra_um", "goal": "smaller",
           "factors": {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, -25]},
                       "force": {"key": "process.force_n", "levels": [0.556, 1.111]}}}
    bad = recipe_from_dict({"name": "camp", "surface": str(SURFACES / "die.json"), "experiment": exp})
    with pytest.raises(InputError, match="feed_mm_s"):
        run_campaign(bad, tmp_path / "c", FakeBackend, planner=fake_plan, jobs=2)
    assert started == [] and _children() == []
    run_campaign(_recipe(), tmp_path / "d", FakeBackend, planner=fake_plan, jobs=2)
    assert len(started) == 1  # a good campaign starts its workers once its recipes passed


def test_no_workers_start_ahead_for_a_folder_the_store_cannot_be_written_in(tmp_path):
    from finplan.campaign.runner import _writable

    assert _writable(tmp_path) and _writable(tmp_path / "new" / "deeper")  # made in a writable parent
    (tmp_path / "a-file").write_text("x")
    assert not _writable(tmp_path / "a-file" / "c")  # under a file: the store cannot be made there
    (tmp_path / "theirs").mkdir()
    (tmp_path / "theirs" / "notes.txt").write_text("mine")
    assert not _writable(tmp_path / "theirs")  # a folder of someone else's files: the store refuses it


def test_no_early_warm_up_for_hardware():
    from finplan.backends.sim import SimBackend
    from finplan.campaign.runner import _warms_ahead

    assert _warms_ahead(SimBackend(), None)
    assert _warms_ahead(FakeBackend(), None)
    assert not _warms_ahead(HardwareBackend(), None)
    assert not _warms_ahead(object(), None)  # no capabilities declared: nothing ahead


def test_the_fork_server_preloads_what_the_backends_runs_need():
    from finplan.backends.sim import SimBackend
    from finplan.campaign.executors import forkserver_preload

    mods = forkserver_preload("sim")
    assert set(SimBackend.warm_modules) <= set(mods) and "finplan.backends.sim" in mods
    assert "pandas" not in mods and "scipy.interpolate" not in mods
    assert "campaign_fakes" not in forkserver_preload(FakeBackend)  # a user's module: each worker imports it
    assert forkserver_preload() == forkserver_preload(FakeBackend)


PRESTART = r'''
from multiprocessing import forkserver
from finplan.campaign.executors import LocalExecutor, forkserver_preload
ex = LocalExecutor(1)
ex.prestart("sim", 3)
ex._settle()
print(len(ex.workers), forkserver._forkserver._preload_modules == forkserver_preload("sim"))
ex.close()
'''


def test_prestart_starts_the_fork_server_with_the_backends_preload():
    if not sys.platform.startswith("linux"):
        pytest.skip("the fork server is the Linux start method")
    out = subprocess.run([sys.executable, "-c", PRESTART], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "True"]


def _bspline_pairs(sp, xi):
    import finplan.geometry.bspline as B

    fast = sp.evaluate3(xi)
    saved, B._fg = B._fg, None
    try:
        ref = sp.evaluate3(xi)
    finally:
        B._fg = saved
    return fast, ref


@pytest.mark.parametrize("name", ["die.json", "plate.yaml", "saddle.yaml", "violin-top.yaml", "sphere-cap.yaml",
                                  "curved-plate-r1000.yaml"])
def test_the_compiled_bspline_is_the_numpy_references_bits_on_the_shipped_surfaces(name):
    from finplan.geometry import load_surface
    from finplan.geometry.bspline import TensorBSpline

    surf = load_surface(SURFACES / name)
    sp = next(v for v in vars(surf).values() if isinstance(v, TensorBSpline))
    rng = np.random.default_rng(7)
    xi = rng.uniform(-0.1, 1.1, (4000, 2))  # some outside the knot domain: NaN rows
    xi[:len(sp.tu), 0] = sp.tu  # at the knots themselves, repeated ones included
    xi[:len(sp.tv), 1] = sp.tv
    xi[-3:] = [[np.nan, 0.5], [0.0, 0.0], [1.0, 1.0]]
    fast, ref = _bspline_pairs(sp, xi)
    for a, b in zip(fast, ref):
        assert a.shape == b.shape and a.tobytes() == b.tobytes()
    assert np.isnan(fast[0][-3]).all() and np.isfinite(fast[0][-2]).all()


@pytest.mark.parametrize("ku,kv,nc", [(0, 1, 1), (1, 1, 4), (5, 2, 3), (3, 4, 4), (7, 7, 2)])
def test_the_compiled_bspline_is_the_numpy_references_bits_at_any_degree(ku, kv, nc):
    from finplan.geometry.bspline import TensorBSpline

    rng = np.random.default_rng(ku * 10 + kv)
    nu, nv = ku + 6, kv + 5
    inner_u = np.sort(np.r_[rng.uniform(0, 1, nu - ku - 3), 0.5, 0.5])  # a double interior knot
    tu = np.r_[np.zeros(ku + 1), inner_u, np.ones(ku + 1)]
    tv = np.r_[np.zeros(kv + 1), np.sort(rng.uniform(0, 1, nv - kv - 1)), np.ones(kv + 1)]
    sp = TensorBSpline((tu, tv), rng.normal(size=(len(tu) - ku - 1, len(tv) - kv - 1, nc)), (ku, kv))
    xi = rng.uniform(-0.05, 1.05, (5000, 2))
    xi[:len(tu), 0] = tu
    xi[:len(tv), 1] = tv
    fast, ref = _bspline_pairs(sp, xi)
    for a, b in zip(fast, ref):
        assert a.tobytes() == b.tobytes()
