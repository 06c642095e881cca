"""Issue 12, fifth pass on the simulated cell (numerical checks only, never wall time).

- every array a simulation gives back is the bits recorded before the fourth pass
  (tests/data/perf_sim4_reference.json) when every helper thread is used however short the run: the loop's
  inputs made on a thread of their own beside the loop (kernel.gen_ahead, the loop's ``gen == 2``), with
  the usual ring and with a ring of a single block (the two threads waiting on each other at every block);
- a maker of the inputs that fails, at once or after some blocks, stops the loop and its error is raised;
- a run that diverges with its inputs made beside it names the step a run without the thread names.
"""

from __future__ import annotations

import json

import pytest

import _sim4_fingerprint as FP

REFERENCE = json.loads(FP.REFERENCE.read_text())


@pytest.fixture
def every_thread(monkeypatch):
    """Every helper thread of a simulation on, whatever the run's length (two CPUs assumed)."""
    from finplan.sim import cell, engine

    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    monkeypatch.setattr(cell, "AHEAD_THREAD_STEPS", 0)
    monkeypatch.setattr(cell, "AHEAD_LIGHT_STEPS", 0)  # light inputs too
    monkeypatch.setattr(cell, "NOISE_THREAD_STEPS", 0)
    monkeypatch.setattr(engine, "STAGE_THREAD_STEPS", 0)
    return monkeypatch


def _check(key):
    got = FP.fingerprint(*FP.run_case(key))
    ref = REFERENCE[key]
    assert sorted(got) == sorted(ref)
    bad = {k: (ref[k], got[k]) for k in ref if ref[k] != got[k]}
    assert not bad


@pytest.mark.parametrize("key", sorted(REFERENCE))
def test_simulation_bits_with_the_inputs_made_beside_the_loop(key, every_thread):
    _check(key)


@pytest.mark.parametrize("key", ["sim-seed001-hybrid.yaml", "sim-seed004-program.yaml process.duration_s=7",
                                 "heavy 3.0001 0.0", "sim-seed002-admittance.yaml process.trace_hz=null "
                                 "process.duration_s=1.3"])
def test_simulation_bits_with_a_ring_of_one_block(key, every_thread):
    from finplan.sim import kernel as K

    every_thread.setattr(K, "AHEAD_STEPS", K.GEN_BLOCK)
    every_thread.setattr("finplan.sim.cell.AHEAD_SLEEP_S", 0.0)
    _check(key)


def test_inputs_made_beside_the_loop_are_the_loops_own(every_thread):
    """The loop's rows with the inputs made on another thread (gen == 2) and by the loop itself (gen == 1)."""
    import numpy as np

    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim import cell
    from finplan.sim import kernel as K

    r = load_recipe(FP.ROOT / "recipes" / "sim-seed002-admittance.yaml")
    traj = plan(r).trajectory
    runs = []
    for ahead in (False, True):
        every_thread.setattr(cell, "AHEAD_THREAD_STEPS", 0 if ahead else 10 ** 12)
        every_thread.setattr(cell, "AHEAD_LIGHT_STEPS", 0 if ahead else 10 ** 12)
        runs.append(cell.run_cell(traj, r.process, 7, duration_s=2.5))
    for name in FP.RUN_FIELDS:
        assert np.array_equal(getattr(runs[0], name), getattr(runs[1], name)), name
    assert K.AHEAD_STEPS & (K.AHEAD_STEPS - 1) == 0


@pytest.mark.parametrize("after", [0, 3])
def test_a_maker_that_fails_stops_the_loop_and_its_error_is_raised(after, every_thread):
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim import cell
    from finplan.sim import kernel as K

    real = K.gen_ahead
    calls = []

    def failing(*args):
        calls.append(1)
        if len(calls) > after:
            raise RuntimeError("the maker failed")
        made = real(*args)
        assert not made
        return made

    every_thread.setattr(K, "AHEAD_STEPS", K.GEN_BLOCK)  # the maker stops after every block
    every_thread.setattr(K, "gen_ahead", failing)
    r = load_recipe(FP.ROOT / "recipes" / "sim-seed001-hybrid.yaml")
    traj = plan(r).trajectory
    with pytest.raises(RuntimeError, match="the maker failed"):
        cell.run_cell(traj, r.process, 0, duration_s=1.0, out_stride=4)
    assert len(calls) == after + 1


def test_a_diverging_run_with_its_inputs_made_beside_it_names_the_same_step(monkeypatch):
    from finplan.errors import SimulationDivergedError
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim import cell

    r = load_recipe(FP.ROOT / "recipes" / "sim-seed004-hfi.yaml",
                    ["process.controller=impedance", "process.gains.m=0.5", "process.gains.b=1"])
    traj = plan(r).trajectory
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    msgs = []
    for limit, stride in ((10 ** 12, 1), (0, 1), (0, 4)):
        monkeypatch.setattr(cell, "AHEAD_THREAD_STEPS", limit)
        monkeypatch.setattr(cell, "AHEAD_LIGHT_STEPS", limit)
        with pytest.raises(SimulationDivergedError) as exc:
            cell.run_cell(traj, r.process, 0, out_stride=stride)
        msgs.append(str(exc.value))
    assert "diverged at t = " in msgs[0] and msgs[0] == msgs[1] == msgs[2]


def _figure_cases():
    import numpy as np

    rng = np.random.default_rng(11)
    n = 5000
    t = np.arange(n) / 1000.0
    rise = 20.0 * (1.0 - np.exp(-t / 0.05))
    cases = {}
    cases["step"] = (t, rise + rng.normal(0, 0.3, n), np.where(t >= 0.0, 20.0, 0.0), rise + rng.normal(0, 0.5, n), 0.0)
    f = rise + rng.normal(0, 0.3, n)
    cases["late step"] = (t, np.where(t < 1.0, 2.0, f), np.where(t >= 1.0, 20.0, 2.0), f + 0.1, 1.0)
    cases["negative step"] = (t, 30.0 - rise, np.full(n, 10.0), 30.0 - rise + 0.2, 0.0)
    cases["no step"] = (t, np.full(n, 5.0), np.full(n, 5.0), np.full(n, 5.1), 0.0)
    cases["step after the end"] = (t, rise, np.full(n, 20.0), rise, 10.0)
    f = rise.copy()
    f[3000] = np.nan
    cases["nan in the contact phase"] = (t, f, np.full(n, 20.0), rise, 0.0)
    f = rise.copy()
    f[2] = np.nan
    cases["nan in the rise"] = (t, f, np.full(n, 20.0), rise, 0.0)
    f = rise.copy()
    f[4000:] = -0.0
    f[4100:4200] = 0.0
    cases["zeros of both signs"] = (t, f, np.full(n, 20.0), rise, 0.0)
    c = np.full(n, 20.0)
    c[4500] = 0.0
    cases["command off in the contact phase"] = (t, rise, c, rise, 0.0)
    e = rise.copy()
    e[4000] = np.inf
    cases["infinite estimate"] = (t, rise, np.full(n, 20.0), e, 0.0)
    cases["never reaches 90 %"] = (t, 0.5 * rise, np.full(n, 20.0), rise, 0.0)
    cases["two steps"] = (t[:2], rise[:2], np.full(2, 20.0), rise[:2], 0.0)
    return cases


@pytest.mark.parametrize("name", sorted(_figure_cases()))
def test_compiled_force_figures_are_numpys_bit_for_bit(name):
    import dataclasses

    from finplan.sim.engine import _force_figures
    from finplan.sim.spec import ProcessSpec

    t, f, cmd, est, step_s = _figure_cases()[name]
    for settle in (0.0, 0.2, 100.0):
        process = dataclasses.replace(ProcessSpec(), step_s=step_s, settle_s=settle)
        fast = _force_figures(t, f, cmd, est, process)
        ref = _force_figures(t, f, cmd, est, process, compiled=False)
        assert repr(fast) == repr(ref), (name, settle)


@pytest.mark.parametrize("key", ["heavy 20.0 15.0", "sim-seed001-hybrid.yaml", "sim-seed004-hfi.yaml"])
def test_path_work_made_beside_the_loop_gives_the_recorded_bits(key, every_thread):
    """The removal samples' points and speeds, the map's grid and spectrum and the patch's samples made from
    the path while the loop runs (engine._PathWork on the inputs' thread) are used, and give the bits."""
    from finplan.sim import engine

    made = []
    real = engine._PathWork.__call__

    def spy(self, view):
        real(self, view)
        if view is not None:
            made.append(dict(self._parts))

    every_thread.setattr(engine._PathWork, "__call__", spy)
    every_thread.setattr("finplan.sim.cell.AHEAD_SLEEP_S", 0.0)
    _check(key)
    assert made and all("removal" in d and "patch" in d for d in made)


def test_sample_plan_and_map_plan_are_the_one_step_functions():
    import numpy as np

    from finplan.recipe import ToolSpec
    from finplan.sim import removal as R

    rng = np.random.default_rng(3)
    n = 40_000
    t = np.arange(n) / 4000.0
    xy = np.stack([np.cumsum(rng.uniform(0, 0.004, n)), 0.3 * np.sin(t), np.zeros(n)], axis=1)
    d = np.tile([1.0, 0.0], (n, 1))
    speed = rng.uniform(5, 15, n)
    force = np.abs(rng.normal(10, 3, n))
    fp = R.footprint_of(ToolSpec())
    for step_mm, max_dt in ((0.25, R.SAMPLE_MAX_S), (0.1, 0.2), (1e-6, 0.05)):
        ref = R.removal_samples(t, force, xy, speed, d, fp.diameter_mm, 600.0, step_mm, max_dt)
        plan = R.sample_plan(t, xy, speed, d, fp.diameter_mm, 600.0, step_mm, max_dt,
                             vmax_mm_s=float(np.max(speed)))
        got = plan.samples(force)
        for name in ("xy_mm", "force_n", "v_rel_mm_s", "dt_s", "dir_xy", "speed_mm_s"):
            assert np.array_equal(getattr(got, name), getattr(ref, name)), name
        a = R.removal_map(ref, fp, 0.01, 0.25)
        b = R.removal_map_on(R.map_plan(plan, fp, 0.25), got, 0.01)
        assert np.array_equal(a.depth_um, b.depth_um) and a.origin_mm == b.origin_mm and a.cell_mm == b.cell_mm
    with pytest.raises(ValueError):
        R.convolve_spectrum(np.zeros((3, 4)), R.kernel_spectrum((3, 5), np.ones((3, 3))))


def test_kernel_spectrum_kept_for_the_same_kernel_only():
    import numpy as np

    from finplan.sim import removal as R

    a = np.random.default_rng(5).random((9, 40))
    k1 = np.random.default_rng(6).random((5, 5))
    k2 = k1.copy()
    k2[2, 2] += 1e-12
    s1 = R.kernel_spectrum(a.shape, k1)
    assert R.kernel_spectrum(a.shape, k1.copy()) is s1 and not s1.spec.flags.writeable
    s2 = R.kernel_spectrum(a.shape, k2)
    assert s2 is not s1 and not np.array_equal(s2.spec, s1.spec)
    assert R.kernel_spectrum((9, 41), k2).shape == (9, 41)
    for k in (k1, k2):
        assert np.array_equal(R.convolve_same(a, k), R.convolve_same_2d(a, k))


@pytest.mark.parametrize("key", ["heavy 20.0 15.0", "sim-seed001-hybrid.yaml"])
def test_a_wrong_peak_speed_for_the_gathering_falls_back_to_the_rows_made_again(key, every_thread):
    """The maker gathers the samples' middle steps for the grouping of the peak speed it computes first; if
    the made row's peak differs, nothing gathered is used: the same bits from the rows made again."""
    from finplan.sim import cell
    from finplan.sim import kernel as K

    real = K.gen_speed_max
    every_thread.setattr(K, "gen_speed_max", lambda *a: 0.5 * real(*a))
    made = []
    real_rerun = cell._Rerun.__call__

    def rerun(self):
        made.append(1)
        return real_rerun(self)

    every_thread.setattr(cell._Rerun, "__call__", rerun)
    res, trace = FP.run_case(key)
    assert made  # the path rows were made again for the path work
    got = FP.fingerprint(res, trace)
    assert got == REFERENCE[key]


def test_path_rows_kept_whole_when_asked(every_thread):
    from finplan.sim import cell

    every_thread.setattr(cell, "PATH_RING", False)
    _check("heavy 20.0 15.0")
    _check("sim-seed003-vcm.yaml")


@pytest.mark.parametrize("m", [1, 7, 8, 9, 127, 128, 129, 1000, 65_537, 300_001])
def test_contact_stats_are_numpys_at_every_pairwise_size(m):
    import math

    import numpy as np

    from finplan.sim import metrics as M
    from finplan.sim import reduce as R

    rng = np.random.default_rng(m)
    lo = 13
    n = lo + m
    f = rng.normal(20, 3, n)
    cmd = np.full(n, 20.0)
    est = f + rng.normal(0, 0.2, n)
    o = np.empty(5)
    assert R.contact_stats(f, cmd, est, lo, o) == 1
    ref = M.force_stats(f, cmd, slice(lo, None))
    err = np.abs(est[lo:] - f[lo:])
    assert repr(float(o[0])) == repr(ref["force_mean_n"]) and repr(float(o[1])) == repr(ref["force_std_n"])
    assert float(o[2]) == ref["force_max_abs_error_n"]
    assert repr(float(o[3])) == repr(float(np.mean(err))) and float(o[4]) == float(np.max(err))
    cmd[-1] = 0.0
    assert R.contact_stats(f, cmd, est, lo, o) == 0
    cmd[-1] = 20.0
    f[lo + m // 2] = math.nan
    assert R.contact_stats(f, cmd, est, lo, o) == 0


@pytest.mark.parametrize("n", [1, 7, 8, 9, 127, 128, 129, 130, 257, 1031, 65_537, 300_001])
def test_the_makers_block_mean_is_numpys(n):
    import numpy as np

    from finplan.sim import kernel as K

    a = np.random.default_rng(n).normal(3, 2, n)
    assert K.pw_mean(a, n) == np.mean(a) == a.reshape(1, n).mean(axis=1)[0]
    assert np.signbit(K.pw_mean(np.full(n, -0.0), n)) == np.signbit(np.mean(np.full(n, -0.0)))


@pytest.mark.parametrize("name", ["sim-seed001-hybrid.yaml", "sim-seed003-vcm.yaml", "sim-seed004-program.yaml",
                                  "sim-seed000-pidff.yaml", "random feeds"])
def test_the_peak_speed_made_first_is_the_made_rows(name):
    import numpy as np

    from finplan.sim import cell as C
    from finplan.sim import kernel as K

    if name == "random feeds":
        from finplan.trajectory.model import Trajectory

        rng = np.random.default_rng(4)
        m = 400
        t = np.cumsum(rng.uniform(0.001, 0.02, m))
        pts = np.stack([np.cumsum(rng.uniform(0, 0.1, m)), np.zeros(m), np.zeros(m)], axis=1)
        traj = Trajectory.from_arrays(t - t[0], pts, np.tile([1.0, 0.0, 0.0, 0.0], (m, 1)), rng.uniform(0.5, 9, m),
                                      np.tile([0.0, 0.0, 1.0], (m, 1)))
        from finplan.sim.spec import ProcessSpec

        process = ProcessSpec(rate_hz=3000)
    else:
        from finplan.planning import plan
        from finplan.recipe import load_recipe

        r = load_recipe(FP.ROOT / "recipes" / name)
        traj, process = plan(r).trajectory, r.process
    li = C.loop_inputs(traj, process, 0, None)
    gi = li.gi.copy()
    out = np.zeros((K.N_OUT, li.n))
    ring = np.zeros((3, 2 * K.GEN_BLOCK))
    gst = np.empty(K.N_GST)
    K.gen_init(gst)
    dt = 1.0 / process.rate_hz
    for k in range(0, li.n, K.GEN_BLOCK):
        K.gen_chunk(k, min(k + K.GEN_BLOCK, li.n), li.n, dt, li.G, gi, li.tr_t, li.tr_v, li.tr_q, li.sines, gst,
                    out, ring)
    assert K.gen_speed_max(li.n, dt, li.G, li.tr_t, li.tr_v) == np.max(out[K.O_SPEED])


def test_a_lean_run_with_its_path_rows_in_a_ring_pickles_and_makes_them_after(every_thread):
    import pickle

    import numpy as np

    from finplan.sim.cell import LeanCellRun

    res, _ = FP.run_case("heavy 20.0 15.0")
    run = res.run
    assert isinstance(run, LeanCellRun) and run._path is None and run.__dict__.get("_dir_xy") is None
    back = pickle.loads(pickle.dumps(run))
    ref = REFERENCE["heavy 20.0 15.0"]
    for name in ("dir_xy", "speed_mm_s", "xy_mm", "force_n", "t_s"):
        assert FP._sha(getattr(back, name)) == ref["run." + name], name
    idx = np.arange(5, len(run.t_s), 97)
    a, b = run.path_at(idx), back.path_at(idx)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
