"""Issue 12, seventh pass: a campaign's pool starts sooner, and a run finds its backend without a scan.

* ``taguchi run`` starts the fork server before it loads the recipe (``start_server_early``): only for the
  local executor, the fork server start method and a backend that moves no hardware; the results are those
  of a pool whose server started late; the server is stopped when the command ends (a refused campaign's
  pipes close with it).
* The backends' entry points are scanned once per state of sys.path (and its folders), not on every run.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from campaign_fakes import FakeBackend, HardwareBackend

ROOT = Path(__file__).resolve().parents[1]
LINUX = sys.platform.startswith("linux")


def _py(code: str, env: dict | None = None) -> str:
    import os

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, **(env or {})})
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_no_early_server_for_hardware_other_executors_or_start_methods():
    from multiprocessing import forkserver

    from finplan.campaign.executors import start_server_early

    before = forkserver._forkserver._forkserver_pid
    assert not start_server_early(HardwareBackend)
    assert not start_server_early("sim", executor="dask")
    assert not start_server_early("sim", start_method="spawn")
    assert not start_server_early("no-such-backend")
    assert forkserver._forkserver._forkserver_pid == before  # nothing was started


EARLY = r'''
import multiprocessing as mp
from multiprocessing import forkserver
from finplan.campaign.executors import LocalExecutor, forkserver_preload, start_server_early
ok = start_server_early("sim")
pid = forkserver._forkserver._forkserver_pid
ex = LocalExecutor(1)
ex.prestart("sim", 2)
ex._settle()
w = ex.workers[0]
import psutil
parent = psutil.Process(w.proc.pid).ppid()
print(ok, pid is not None, parent == pid, forkserver._forkserver._preload_modules == forkserver_preload("sim"))
ex.close()
'''


def test_the_pool_forks_its_workers_from_the_server_started_early():
    if not LINUX:
        pytest.skip("the fork server is the Linux start method")
    pytest.importorskip("psutil")
    assert _py(EARLY).split() == ["True", "True", "True", "True"]


def test_taguchi_run_gives_the_same_results_with_the_server_started_early(tmp_path):
    if not LINUX:
        pytest.skip("the fork server is the Linux start method")
    from finplan.campaign.runner import run_campaign
    from finplan.recipe import load_recipe

    sets = ["path.order=3", "process.duration_s=0.5", "experiment.array=L4",
            "experiment.factors={feed_mm_s: {key: motion.feed_mm_s, levels: [12.5, 25]}, "
            "force_n: {key: process.force_n, levels: [0.556, 1.111]}}"]
    cli = subprocess.run([sys.executable, "-m", "finplan", "taguchi", "run", str(ROOT / "recipes" / "grinding-l18.yaml"),
                          "--jobs", "2", "-o", str(tmp_path / "cli")] + [a for s in sets for a in ("--set", s)],
                         capture_output=True, text=True, timeout=600)
    assert cli.returncode == 0, cli.stderr
    inline = run_campaign(load_recipe(ROOT / "recipes" / "grinding-l18.yaml", sets), tmp_path / "inline", "sim",
                          executor="inline")
    assert (tmp_path / "cli" / "results.csv").read_bytes() == inline.results_csv.read_bytes()


def test_the_backends_entry_points_are_looked_up_again_when_the_path_changes(tmp_path):
    import time

    from backend_install import activate, deactivate, write_dist_info
    from finplan.backends import backend_names

    names = backend_names()
    assert "sim" in names and backend_names() == names  # the second lookup from the cache
    site = tmp_path / "site-packages"
    site.mkdir()
    activate(site)  # a new folder on sys.path
    try:
        assert backend_names() == names
        time.sleep(0.05)  # past the filesystem's timestamp granularity
        write_dist_info(site, "finplan-late", "1.0", {"finplan.backends": {"late": "finplan_late_mod:Backend"}})
        assert "late" in backend_names()  # installed into a folder already on the path
    finally:
        deactivate(site)
    assert backend_names() == names


def test_a_refused_campaign_does_not_wait_for_the_early_servers_imports(tmp_path):
    if not LINUX:
        pytest.skip("the fork server is the Linux start method")
    import time

    cmd = [sys.executable, "-m", "finplan", "taguchi", "run", str(ROOT / "recipes" / "grinding-l18.yaml"),
           "-o", str(tmp_path / "c"), "--set", "experiment.response=nope"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.wait(timeout=300)
    t = time.monotonic()
    _, err = p.communicate(timeout=300)  # the pipes close with the command: no server left holding them
    assert p.returncode == 2 and b"experiment.response" in err and err.count(b"\n") == 1
    assert time.monotonic() - t < 0.5 * max(1.0, _loaded())  # a held pipe waited out the server's imports (1-2 s)
    assert not (tmp_path / "c").exists()


def _loaded() -> float:
    import os

    try:
        return os.getloadavg()[0] / (os.cpu_count() or 1)
    except OSError:  # pragma: no cover
        return 1.0


def test_the_early_server_is_stopped_and_a_later_pool_starts_its_own():
    if not LINUX:
        pytest.skip("the fork server is the Linux start method")
    out = _py(r'''
import os
from multiprocessing import forkserver
from finplan.campaign.executors import LocalExecutor, server_started_early
with server_started_early("sim") as started:
    pid = forkserver._forkserver._forkserver_pid
try:
    os.kill(pid, 0)
    alive = True
except ProcessLookupError:
    alive = False
ex = LocalExecutor(1)
ex.prestart("sim", 1)
ex._settle()
ok = ex.workers[0].proc.is_alive()
ex.close()
print(started, alive, forkserver._forkserver._forkserver_pid not in (None, pid), ok)
''')
    assert out.split() == ["True", "False", "True", "True"]


# --- the roughness patch's passes, a compiled call each -------------------------------------------------------

def _samples(m, seed, spread=1.0, dist=0.0):
    from finplan.sim.removal import RemovalSamples

    rng = np.random.default_rng(seed)
    x = np.linspace(-spread, spread, m) + rng.normal(0.0, 0.01, m)
    y = dist + 0.1 * np.sin(np.linspace(0.0, 9.0, m))
    ang = rng.uniform(0.0, 2.0 * np.pi, m)
    return RemovalSamples(np.column_stack([x, y]), rng.uniform(5.0, 15.0, m), np.full(m, 3000.0),
                          np.full(m, 0.0005), np.column_stack([np.cos(ang), np.sin(ang)]), np.full(m, 12.0))


CASES = [  # footprint (kind, sigma, radius, diameter), spec overrides, samples' spread and offset
    (("gaussian", 0.4, 1.2, 1.6), {}, 1.0, 0.0),
    (("gaussian", 19.0, 57.0, 76.0), {"sa_um": 0.8}, 3.0, 0.0),       # a pad far wider than the patch
    (("gaussian", 0.2, 0.6, 0.8), {"scratch_depth_um": 0.0}, 1.0, 0.2),  # no scratch: no grit drawn
    (("flat", 0.4, 0.5, 1.0), {}, 1.0, 0.0),
    (("gaussian", 0.4, 1.2, 1.6), {"pad_stiffness_n_mm3": 1e-6}, 1.0, 0.0),  # every cell beyond the table
    (("gaussian", 0.4, 1.2, 1.6), {}, 1.0, 50.0),                     # no sample reaches the patch: no pass
]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_the_passes_replayed_a_compiled_call_each_are_the_loops_bits(case, monkeypatch):
    """roughness._replay_one_call (the random draws first, then a pass a compiled call after numpy's sort)
    against the Python loop over the passes: the same heights and figures, bit for bit, and the generator
    left in the same state."""
    pytest.importorskip("numba")
    from finplan.sim import roughness as R
    from finplan.sim.removal import Footprint
    from finplan.sim.spec import RemovalSpec

    fp_args, over, spread, dist = CASES[case]
    s = _samples(700, case, spread, dist)
    fp = Footprint(*fp_args)
    spec = RemovalSpec(patch_mm=0.5, resolution_um=10, **over)
    monkeypatch.setattr(R, "PATCH_THREAD_WORK", 10 ** 18)  # one band: the compiled call
    ra, rb = np.random.default_rng(4), np.random.default_rng(4)
    fast = R.process_patch(s, fp, spec, (0.0, 0.0), ra)
    monkeypatch.setattr(R, "COMPILED_REPLAY", False)
    loop = R.process_patch(s, fp, spec, (0.0, 0.0), rb)
    assert fast.passes == loop.passes
    assert (fast.passes >= 1) if dist < 10.0 else (fast.passes == 0)
    assert np.array_equal(fast.after_um, loop.after_um)
    assert (fast.sa_after_um, fast.sq_after_um, fast.ra_um) == (loop.sa_after_um, loop.sq_after_um, loop.ra_um)
    assert ra.random() == rb.random()
    if dist < 10.0:
        assert not np.array_equal(fast.after_um, fast.before_um)


@pytest.mark.parametrize("n", [8, 9, 100, 2500, 10000])
def test_the_compiled_bearing_table_is_numpys(n):
    """roughness._bearing_into (compiled) against _bearing_table and level_slopes (numpy): the same levels,
    pressures and slopes, with repeated heights, zeros of both signs and a flat field among the cases."""
    pytest.importorskip("numba")
    from finplan.sim import roughness as R
    from finplan.tolerances import TINY

    rng = np.random.default_rng(n)
    fields = [rng.normal(0.0, 3.0, n), np.round(rng.normal(0.0, 3.0, n), 1), np.full(n, 2.5),
              np.where(rng.random(n) < 0.3, 0.0, rng.normal(0.0, 1.0, n)) * np.where(rng.random(n) < 0.5, 1, -1)]
    for h in fields:
        for k_pad in (50.0, 1e-6):
            hc, p = R._bearing_table(h, k_pad)
            sl = R.level_slopes(hc, p)
            hs = np.sort(h)
            lv, cs, hc2, p2, sl2 = np.empty(160), np.empty(n + 1), np.empty(160), np.empty(160), np.empty(160)
            R._bearing_into(hs, k_pad, lv, cs, hc2, p2, sl2, TINY)
            assert np.array_equal(hc, hc2) and np.array_equal(p, p2) and np.array_equal(sl, sl2)


# --- the plane chart's undecided seeds without scipy.spatial ---------------------------------------------------

def _plate_seed():
    from finplan.geometry import load_surface
    from finplan.toolpaths import region

    from conftest import SURFACES

    surf = load_surface(SURFACES / "plate.yaml")
    return region, region._seed_grid(surf, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))


def test_the_undecided_seeds_are_cKDTrees_where_unique_and_the_first_nearest_on_a_tie():
    cKDTree = pytest.importorskip("scipy.spatial").cKDTree
    region, seed = _plate_seed()
    pts = seed.pts
    rng = np.random.default_rng(11)
    q = rng.uniform(pts.min(axis=0), pts.max(axis=0), (3000, 2))
    tree = cKDTree(pts)
    assert (seed._closest(q) == tree.query(q)[1]).all()  # unique nearest: cKDTree's answer
    mid = 0.5 * (pts[:-1] + pts[1:])[::97]  # halfway between neighbours: exact ties
    got = seed._closest(mid)
    d = ((pts[None, :, :] - mid[:, None, :]) ** 2).sum(axis=2)
    best = d.min(axis=1)
    assert (d[np.arange(len(mid)), got] == best).all()  # a nearest one ...
    assert (got == np.argmax(d == best[:, None], axis=1)).all()  # ... the first of them
    with pytest.raises(ValueError):  # a point that is not finite: cKDTree's error, as before
        seed.nearest(np.array([[np.nan, 0.0]]))


@pytest.mark.parametrize("name", ["sim-seed000-pidff.yaml", "sim-seed004-hfi.yaml", "hybrid-seed004-saddle.yaml"])
def test_plans_with_undecided_seeds_are_the_same_bits_without_cKDTree(name, monkeypatch):
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.toolpaths import region

    calls = []
    seen = region._SeedGrid.nearest

    def counting(self, c):
        out = seen(self, c)
        calls.append(len(c))
        return out

    monkeypatch.setattr(region._SeedGrid, "nearest", counting)
    fast = plan(load_recipe(ROOT / "recipes" / name)).trajectory
    monkeypatch.setattr(region, "SEED_BRUTE_MAX", -1)  # every undecided point to cKDTree, as before
    ref = plan(load_recipe(ROOT / "recipes" / name)).trajectory
    assert calls
    for key in ("t_s", "points_mm", "quats_wxyz", "feed_mm_s", "normals"):
        assert np.asarray(getattr(fast, key)).tobytes() == np.asarray(getattr(ref, key)).tobytes(), key


def test_a_sim_recipe_on_the_plate_plans_without_importing_scipy_spatial():
    out = _py("import sys\nfrom finplan.recipe import load_recipe\nfrom finplan.planning import plan\n"
              f"plan(load_recipe({str(ROOT / 'recipes' / 'sim-seed000-pidff.yaml')!r}))\n"
              "print('scipy.spatial' in sys.modules)")
    assert out.split() == ["False"]


# --- the removal map without scipy ------------------------------------------------------------------------------

def test_next_fast_len_real_is_scipys():
    sfft = pytest.importorskip("scipy.fft")
    from finplan.sim.removal import next_fast_len_real

    ns = list(range(1, 5001)) + [9973, 65537, 100_003, 1_000_003, 2 ** 20 + 1]
    assert [next_fast_len_real(n) for n in ns] == [sfft.next_fast_len(n, True) for n in ns]


@pytest.mark.parametrize("shape, kshape", [((1, 1), (1, 1)), ((7, 300), (21, 21)), ((120, 95), (33, 9)),
                                           ((251, 257), (64, 64))])
def test_the_removal_maps_numpy_fft_is_scipy_ffts_bits(shape, kshape, monkeypatch):
    """convolve_spectrum with numpy.fft (one thread) against scipy.fft on one and on two threads, and the
    whole-grid reference: the same values bit for bit (pocketfft in both)."""
    pytest.importorskip("scipy.fft")
    from finplan.sim import removal as RM

    rng = np.random.default_rng(shape[0])
    a, k = rng.random(shape), rng.random(kshape)
    RM._LAST_SPECTRUM.clear()
    one = RM.convolve_spectrum(a, RM.kernel_spectrum(a.shape, k))
    for workers in (1, 2):
        RM._LAST_SPECTRUM.clear()
        monkeypatch.setattr(RM, "_fft_module", lambda w: __import__("scipy.fft", fromlist=["fft"]))
        monkeypatch.setattr(RM, "_fft_workers", lambda cells, w=workers: w)
        ref = RM.convolve_spectrum(a, RM.kernel_spectrum(a.shape, k))
        monkeypatch.undo()
        assert np.array_equal(one, ref), workers
    full = RM.convolve_same_2d(a, k)
    assert np.allclose(one, full, rtol=1e-12, atol=1e-12 * np.abs(full).max())


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1), (40, 33)])
def test_the_removal_maps_bilinear_depth_is_map_coordinates_bits(shape):
    ndimage = pytest.importorskip("scipy.ndimage")
    from finplan.sim.removal import RemovalMap

    rng = np.random.default_rng(sum(shape))
    depth = rng.normal(0.0, 5.0, shape) * 10 ** rng.uniform(-3, 3)
    rm = RemovalMap(depth, (-1.5, 2.0), 0.25)
    m = 4000
    xy = np.column_stack([rng.uniform(-4.0, -1.5 + shape[1] * 0.25 + 2.0, m),
                          rng.uniform(-1.0, 2.0 + shape[0] * 0.25 + 3.0, m)])
    xy[:50] = np.round(xy[:50] * 4.0) / 4.0  # on the cells' corners and centres
    xy[50] = [-1e9, 1e9]  # far outside: the edge cells
    j = (xy[:, 0] + 1.5) / 0.25 - 0.5
    i = (xy[:, 1] - 2.0) / 0.25 - 0.5
    ref = ndimage.map_coordinates(depth, [i, j], order=1, mode="nearest")
    assert np.array_equal(rm.at(xy), ref)
    bad = xy[:3].copy()
    bad[1, 0] = np.nan  # a point that is not finite: map_coordinates itself answers
    assert np.array_equal(rm.at(bad), ndimage.map_coordinates(depth, [(bad[:, 1] - 2.0) / 0.25 - 0.5,
                                                                      (bad[:, 0] + 1.5) / 0.25 - 0.5],
                                                              order=1, mode="nearest"), equal_nan=True)


def test_a_sim_run_imports_no_scipy_fft_or_ndimage():
    out = _py("import sys\nfrom finplan.recipe import load_recipe\nfrom finplan.planning import plan\n"
              "from finplan.backends.sim import SimBackend\n"
              f"r = load_recipe({str(ROOT / 'recipes' / 'sim-seed000-pidff.yaml')!r})\n"
              "SimBackend().run(plan(r))\n"
              "print(any(m.startswith(('scipy.fft', 'scipy.ndimage', 'scipy.spatial')) for m in sys.modules))")
    assert out.split() == ["False"]
