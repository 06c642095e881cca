"""Issue 12, third pass on the simulated cell (numerical checks only, never wall time).

- the roughness patch's samples of a slow, light process (seed 004) last up to 0.25 s instead of 0.05 s
  (:func:`finplan.sim.roughness.patch_sample_s`): its Sa, Sq and Ra stay within 1e-4 (relative) of the
  step-by-step replay (one sample per control step, the reference), and within 1e-4 of the figures the
  0.05 s samples gave (recorded before this pass); every other shipped recipe keeps 0.05 s (the same bits);
- the patch's passes replayed in two bands of rows by two threads give the heights of one thread, bit for bit;
- the patch's fast rows (no per-cell search: one bracket, beyond the table, brackets walked) are the bits of
  every cell searched, and within 1e-9 um of the reference kernel;
- trace.csv formatted by two threads, and with values repeated from the row above copied, is the bytes of
  one thread and of numpy.savetxt;
- the force loop's output made present by a second thread (sim.pages.Prefault) changes no value;
- the sensor noise drawn by a compiled loop (sim.noise) is rng.normal's, with the generator left in the
  same state;
- the removal map's FFTs on two threads give the same map;
- helper threads only where a CPU is free (not in a campaign's pool workers, not with FINPLAN_SIM_THREADS=1).
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest

from finplan.sim import engine
from finplan.sim.removal import SAMPLE_MAX_S
from finplan.sim.roughness import PATCH_SAMPLE_MAX_S, PATCH_SAMPLE_RATE, patch_sample_s

ROOT = Path(__file__).resolve().parent.parent
PATCH_KEYS = ("sa_after_um", "sq_after_um", "ra_um", "ra_x_um", "ra_y_um")
#: the patch's figures with the longer samples against the step-by-step replay and the 0.05 s samples
PATCH_REL = 1e-4
#: seed 004's patch figures with 0.05 s samples, recorded on the tree before this pass
OLD_SEED004_PATCH = {
    "sim-seed004-program.yaml process.duration_s=7": {
        "sa_after_um": 0.048717359198020574, "sq_after_um": 0.06062527231687627, "ra_um": 0.04571407297091425,
        "ra_x_um": 0.04388598365621615, "ra_y_um": 0.04571407297091425},
    "sim-seed004-hfi.yaml": {
        "sa_after_um": 0.04711179650478591, "sq_after_um": 0.0586287845862903, "ra_um": 0.04421216815868826,
        "ra_x_um": 0.04241739883022998, "ra_y_um": 0.04421216815868826},
}


def _plan(key: str):
    from finplan.planning import plan
    from finplan.recipe import load_recipe

    name, *sets = key.split()
    r = load_recipe(ROOT / "recipes" / name, sets)
    return r, plan(r)


def _simulate(r, p):
    return engine.simulate(p.trajectory, r.process, r.tool, r.seed, bounds_mm=p.surface.bounds_mm)


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b))


def test_patch_sample_length_only_grows_for_slow_light_processes():
    from finplan.recipe import load_recipe

    for path in sorted((ROOT / "recipes").glob("sim-*.yaml")):
        r = load_recipe(path)
        p = patch_sample_s(r.process.removal, r.tool.diameter_mm, float(r.motion.feed_mm_s))
        if path.name.startswith("sim-seed004"):
            assert p == PATCH_SAMPLE_MAX_S, path.name
        else:  # a sample of 0.05 s already removes more than PATCH_SAMPLE_RATE: as before
            assert p == SAMPLE_MAX_S, path.name
    # the bound itself: the length at which the rate reaches PATCH_SAMPLE_RATE, within [0.05, 0.25] s
    r = load_recipe(ROOT / "recipes" / "sim-seed004-program.yaml")
    rm = r.process.removal
    v_spin = math.pi * r.tool.diameter_mm * rm.spindle_rpm / 60.0
    per_s = rm.preston_mm2_n * rm.pad_stiffness_n_mm3 * v_spin
    assert PATCH_SAMPLE_RATE / per_s > PATCH_SAMPLE_MAX_S  # seed 004: 0.38 s, held to 0.25 s
    hot = dataclasses.replace(rm, preston_mm2_n=rm.preston_mm2_n * 4.0)  # 0.095 s: between the bounds
    assert patch_sample_s(hot, r.tool.diameter_mm, 0.5) == pytest.approx(PATCH_SAMPLE_RATE / (4.0 * per_s))
    assert SAMPLE_MAX_S < patch_sample_s(hot, r.tool.diameter_mm, 0.5) < PATCH_SAMPLE_MAX_S
    still = dataclasses.replace(rm, spindle_rpm=0.0, preston_mm2_n=0.0)  # no removal at all: the longest
    assert patch_sample_s(still, r.tool.diameter_mm, 0.5) == PATCH_SAMPLE_MAX_S


@pytest.mark.parametrize("key", sorted(OLD_SEED004_PATCH))
def test_longer_patch_samples_against_the_step_by_step_replay(key, monkeypatch):
    r, p = _plan(key)
    new = _simulate(r, p).summary
    monkeypatch.setattr(engine, "patch_sample_s", lambda *a: 1.0 / r.process.rate_hz)  # a sample per step
    ref = _simulate(r, p).summary
    monkeypatch.setattr(engine, "patch_sample_s", lambda *a: SAMPLE_MAX_S)             # the samples before
    old = _simulate(r, p).summary
    for k in PATCH_KEYS:
        assert _rel(new[k], ref[k]) <= PATCH_REL, k
        assert _rel(old[k], ref[k]) <= PATCH_REL, k
        assert _rel(new[k], OLD_SEED004_PATCH[key][k]) <= PATCH_REL, k
        assert old[k] == OLD_SEED004_PATCH[key][k], k  # the 0.05 s samples are still the recorded bits
    for k in new:  # everything but the patch's figures (and the wall time) is the same bits
        if k not in PATCH_KEYS and k != "wall_s":
            assert new[k] == old[k] or (math.isnan(new[k]) and math.isnan(old[k])), k
    assert np.isfinite([new[k] for k in PATCH_KEYS]).all()


@pytest.mark.parametrize("code", [0, 1])
def test_patch_replayed_in_two_bands_of_rows_is_the_same_bits(code, monkeypatch):
    """The roughness passes replayed by two threads (each a band of rows) give the heights of one thread."""
    from finplan.sim import roughness as R
    from finplan.sim.removal import Footprint, RemovalSamples
    from finplan.sim.spec import RemovalSpec

    rng = np.random.default_rng(8)
    m = 900
    x = np.linspace(-1.0, 1.0, m) + rng.normal(0.0, 0.01, m)
    y = 0.1 * np.sin(np.linspace(0.0, 9.0, m))
    d = np.column_stack([np.ones(m), np.zeros(m)])
    s = RemovalSamples(np.column_stack([x, y]), rng.uniform(5.0, 15.0, m), np.full(m, 3000.0), np.full(m, 0.0005),
                       d, np.full(m, 12.0))
    fp = Footprint("gaussian", 0.4, 1.2, 1.6) if code == 0 else Footprint("flat", 0.4, 0.5, 1.0)
    spec = RemovalSpec(patch_mm=0.6, resolution_um=10)
    monkeypatch.setattr(R, "PATCH_THREAD_WORK", 10 ** 18)
    assert len(R._row_bands(60, 10 ** 12)) == 1
    one = R.process_patch(s, fp, spec, (0.0, 0.0), np.random.default_rng(4))
    monkeypatch.setattr(R, "PATCH_THREAD_WORK", 0)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})  # two CPUs, whatever this machine has
    assert R._row_bands(60, 1) == [(0, 30), (30, 60)]
    two = R.process_patch(s, fp, spec, (0.0, 0.0), np.random.default_rng(4))
    assert one.passes == two.passes > 3
    assert np.array_equal(one.after_um, two.after_um) and not np.array_equal(one.after_um, one.before_um)
    assert (one.sa_after_um, one.ra_um) == (two.sa_after_um, two.ra_um)


@pytest.mark.parametrize("n, block", [(2, 4096), (7, 3), (1001, 64), (9000, 4096), (8193, 4096)])
def test_trace_formatted_by_two_threads_is_the_same_bytes(n, block, monkeypatch):
    """format_columns with its second half of the rows formatted by a second thread: the bytes of one thread
    and of numpy.savetxt, through block boundaries and the values left to Python's % (ties, |k| > 22)."""
    import io

    from finplan.sim import tracefmt

    rng = np.random.default_rng(n)
    special = np.array([0.0, -0.0, math.nan, math.inf, -math.inf, 1e-300, -5e-5, 1e22, 1e23, 123456789.5, 0.5,
                        1.0000000005, 2.5e-7, 99999999.95, 1e-4, 9.9999999995e-5])
    cols = [np.arange(n) * 0.002, rng.normal(0.0, 50.0, n), np.resize(special, n), rng.normal(0.0, 1.0, 2 * n)[::2],
            np.round(rng.normal(0.0, 5.0, n), 3), np.full(n, 20.0)]
    head = "a,b,c,d,e,f\n"
    monkeypatch.setattr(tracefmt, "BLOCK_ROWS", block)
    monkeypatch.setattr(tracefmt, "THREAD_VALUES", 10 ** 18)
    one = bytes(tracefmt.format_columns(cols, 9, header=head))
    monkeypatch.setattr(tracefmt, "THREAD_VALUES", 0)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    assert tracefmt._threads_for(1) == 2
    two = bytes(tracefmt.format_columns(cols, 9, header=head))
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), fmt="%.9g", delimiter=",")
    assert one == two == (head + buf.getvalue()).encode("ascii")


def test_prefault_thread_changes_nothing_the_loop_computes(monkeypatch):
    """The output's pages made present by a second thread (sim.pages.Prefault): the loop's values are the
    same bits as without it; the pages it reaches keep what was written in them (populate never zeroes a
    present page), and the thread is joined when the block ends, also when the block fails."""
    from finplan.sim import cell
    from finplan.sim import pages
    from finplan.sim.paths import straight_pass
    from finplan.sim.spec import ActuatorSpec, ContactSpec, FilterSpec, ProcessSpec, SensorSpec, VibrationSpec

    process = ProcessSpec(force_n=20, controller="hybrid-pi", estimator="meso", filter=("notch", "td"),
                          rate_hz=4000, contact=ContactSpec(stiffness_n_mm=10), actuator=ActuatorSpec(kind="adrc-joint"),
                          sensor=SensorSpec(noise_n=0.3), vibration=VibrationSpec(amp_n=4, freq_hz=110, drift_hz=5),
                          filters=FilterSpec(notch_k1=0.3, notch_k2=0.003, fft_hop_s=0.5), duration_s=12.0)
    traj = straight_pass(length_mm=100, feed_mm_s=15)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(pages, "MIN_BYTES", 1)
    a = cell.run_cell(traj, process, 3)
    monkeypatch.setattr(pages, "MIN_BYTES", 1 << 62)
    b = cell.run_cell(traj, process, 3)
    for name in ("force_n", "force_meas_n", "force_est_n", "z_cmd_mm", "z_mm", "drive", "notch_hz",
                 "surface_err_mm", "xy_mm", "speed_mm_s", "dir_xy"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name

    monkeypatch.setattr(pages, "MIN_BYTES", 1)
    buf = np.arange(6 * 300_000, dtype=float).reshape(6, 300_000)
    with pages.Prefault(buf) as pf:
        buf[:, ::7] = -1.0
    want = np.arange(6 * 300_000, dtype=float).reshape(6, 300_000)
    want[:, ::7] = -1.0
    assert np.array_equal(buf, want)
    assert pf._thread is None and (pf.done or not pf.started or pf._stop.is_set())
    with pytest.raises(RuntimeError), pages.Prefault(np.empty((14, 200_000))) as pf2:
        raise RuntimeError("the loop failed")
    assert pf2._thread is None


@pytest.mark.parametrize("scale", [0.3, 0.05, 1.0, 0.0, 1e-300])
def test_sensor_noise_drawn_by_the_compiled_loop_is_numpys(scale):
    """sim.noise.normal is rng.normal(0, scale, n): the same array (signs of zeros included) and the
    generator left where NumPy leaves it (the next draw is the same)."""
    from finplan.sim import noise

    for n in (0, 1, 7, 100_003):
        a, b = np.random.default_rng(n + 11), np.random.default_rng(n + 11)
        x = a.normal(0.0, scale, n)
        y = noise.normal(b, 0.0, scale, n)
        assert x.shape == y.shape == (n,)
        assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))
        assert a.random() == b.random()


@pytest.mark.parametrize("sigma_mm, dist_mm, sa_um", [(19.0, 0.0, 0.8), (19.0, 30.0, 0.8), (2.5, 1.0, 0.8),
                                                     (0.4, 0.2, 0.8), (1.0, 0.1, 10.0), (2.5, 0.0, 0.05)])
def test_rows_replayed_without_the_per_cell_search_are_the_same_bits(sigma_mm, dist_mm, sa_um, monkeypatch):
    """roughness._pass_kernel's fast rows (FAST_ROWS: one bracket for the whole row, every cell beyond the
    bearing table, or brackets walked from cell to cell) against every cell searched: the same heights bit
    for bit, for a footprint much wider than the patch (seed 001), narrower ones (seed 000, 004: a smooth
    surface under a high pressure); and within 1e-9 um of the reference kernel (every cell, binary search,
    exp of r^2)."""
    from finplan.sim import roughness as R
    from finplan.sim.removal import Footprint, RemovalSamples
    from finplan.sim.spec import RemovalSpec

    rng = np.random.default_rng(int(sigma_mm * 10 + dist_mm))
    m = 600
    x = np.linspace(-3.0, 3.0, m) * min(sigma_mm, 3.0) + rng.normal(0.0, 0.01, m)
    y = np.full(m, dist_mm) + 0.05 * np.sin(np.linspace(0.0, 7.0, m))
    s = RemovalSamples(np.column_stack([x, y]), rng.uniform(10.0, 30.0, m), np.full(m, 20000.0),
                       np.full(m, 0.05), np.column_stack([np.ones(m), np.zeros(m)]), np.full(m, 1.25))
    fp = Footprint("gaussian", sigma_mm, 3.0 * sigma_mm, 4.0 * sigma_mm)
    spec = RemovalSpec(patch_mm=0.3, resolution_um=5, sa_um=sa_um, scratch_depth_um=0.1)
    monkeypatch.setattr(R, "PATCH_THREAD_WORK", 10 ** 18)
    fast = R.process_patch(s, fp, spec, (0.0, 0.0), np.random.default_rng(4))
    monkeypatch.setattr(R, "FAST_ROWS", False)
    slow = R.process_patch(s, fp, spec, (0.0, 0.0), np.random.default_rng(4))
    ref = R.process_patch(s, fp, spec, (0.0, 0.0), np.random.default_rng(4), reference=True)
    assert fast.passes == slow.passes > 3
    assert np.array_equal(fast.after_um, slow.after_um) and not np.array_equal(fast.after_um, fast.before_um)
    assert np.abs(fast.after_um - ref.after_um).max() <= 1e-9 * max(1.0, sa_um)


def test_removal_map_convolution_with_two_fft_threads_is_the_same_bits(monkeypatch):
    from finplan.sim import removal

    rng = np.random.default_rng(2)
    a = rng.random((70, 900))
    k = rng.random((21, 21))
    monkeypatch.setattr(removal, "FFT_THREAD_CELLS", 10 ** 18)
    one = removal.convolve_same(a, k)
    monkeypatch.setattr(removal, "FFT_THREAD_CELLS", 0)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    assert removal._fft_workers(1) == 2
    two = removal.convolve_same(a, k)
    assert np.array_equal(one, two)


def test_helper_threads_only_where_a_cpu_is_free(monkeypatch):
    """sim.pages.helper_cpus: the process's CPUs, 1 with FINPLAN_SIM_THREADS=1 or in a worker of a process
    pool (a campaign's workers already use every CPU); then no helper thread anywhere."""
    import multiprocessing

    from finplan.sim import pages, removal, roughness, tracefmt

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.delenv("FINPLAN_SIM_THREADS", raising=False)
    assert pages.helper_cpus() == 2
    assert roughness._row_bands(100, 10 ** 12) == [(0, 50), (50, 100)]
    for env, want in (("1", 1), ("3", 3), ("x", 2)):
        monkeypatch.setenv("FINPLAN_SIM_THREADS", env)
        assert pages.helper_cpus() == want
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "1")
    assert roughness._row_bands(100, 10 ** 12) == [(0, 100)]
    assert tracefmt._threads_for(10 ** 12) == removal._fft_workers(10 ** 12) == 1
    with pages.Prefault(np.empty((14, 200_000))) as pf:
        assert not pf.started
    monkeypatch.delenv("FINPLAN_SIM_THREADS")
    monkeypatch.setattr(multiprocessing, "parent_process", lambda: object())  # as in a pool's worker
    assert pages.helper_cpus() == 1


@pytest.mark.parametrize("block", [3, 64, 4096])
def test_trace_values_repeated_from_the_row_above_are_savetxts_bytes(block, monkeypatch):
    """A value with the bits of the one above it in its column takes its text copied (tracefmt): runs of
    equal values, of ties left to Python's %, of NaN, of 0.0 and -0.0 alternating, through block ends."""
    import io

    from finplan.sim import tracefmt

    monkeypatch.setattr(tracefmt, "BLOCK_ROWS", block)
    rng = np.random.default_rng(block)
    n = 3000
    runs = np.repeat(rng.normal(0.0, 30.0, n // 25), 25)[:n]
    ties = np.repeat(np.array([0.5, 2.5e-7, 123456789.5, 1e23, -0.5, 7.0]), n // 6 + 1)[:n]
    zeros = np.where(np.arange(n) % 3 == 0, -0.0, 0.0)
    nans = np.where(np.arange(n) % 50 < 25, math.nan, -math.inf)
    steps = np.where(np.arange(n) < n // 2, 5.0, -20.0)
    cols = [np.arange(n) * 0.00025, runs, ties, zeros, nans, steps, rng.normal(0.0, 1.0, n)]
    got = bytes(tracefmt.format_columns(cols, 9, header="h\n"))
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), fmt="%.9g", delimiter=",")
    assert got == ("h\n" + buf.getvalue()).encode("ascii")
    assert tracefmt.format_rows(np.column_stack(cols), 9) == buf.getvalue()
