"""Issue 12, fourth pass on the simulated cell (numerical checks only, never wall time).

- every array a simulation gives back (each full-rate row of the force loop, the summary's floats
  exactly, the trace's bytes, the removal map, the removal along the path, the patch's heights) is the
  bits recorded on the tree before this pass (tests/data/perf_sim4_reference.json, made by
  tests/_sim4_fingerprint.py), on thirteen recipe cases and three straight passes of bench_sim's heavy
  process, with and without helper threads;
- the removal map's convolution, made axis by axis without the rows of zeros going in and the rows not
  kept coming out, is scipy.fft.rfft2 / irfft2's bit for bit;
- the compiled pairwise sum is numpy.add.reduce's and the removal samples' block means are
  reshape(nb, m).mean(axis=1)'s, bit for bit;
- a lean run (the five rows only the trace needs kept at the trace's rate, the surface error and the
  planned z in a ring) keeps every other row, those rows' trace samples, the planned points and directions
  of chosen steps, and makes their full-rate rows again on demand, all the bits of a full run; a
  lean run that diverges raises a full run's error; a lean result pickles; a prefault of part of the rows
  changes no value;
- the loop's force command made without np.where's mask, and the sensor noise drawn on a second thread,
  are the old arrays (and rng.normal's numbers);
- numpy's OpenBLAS is held to one thread inside simulate() (the same bits) and given back its count after;
- trace.csv formatted and written in chunks (each written while the next is formatted) is the trace's
  bytes, whatever the chunks;
- the loop's input maker (kernel.gen_chunk), compiled alone with its stated flags, makes the inputs it
  makes inside the loop, bit for bit (numba used to give it the loop's flags only when the loop compiled it
  first, so a run's bits hung on which was compiled first after the cache was emptied).
"""

from __future__ import annotations

import json

import pytest

import _sim4_fingerprint as FP

REFERENCE = json.loads(FP.REFERENCE.read_text())


@pytest.mark.parametrize("key", sorted(REFERENCE))
def test_simulation_bits_unchanged(key):
    got = FP.fingerprint(*FP.run_case(key))
    ref = REFERENCE[key]
    assert sorted(got) == sorted(ref)
    bad = {k: (ref[k], got[k]) for k in ref if ref[k] != got[k]}
    assert not bad


@pytest.mark.parametrize("key", ["sim-seed001-hybrid.yaml", "heavy 20.0 15.0"])
def test_simulation_bits_unchanged_without_helper_threads(key, monkeypatch):
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "1")
    assert FP.fingerprint(*FP.run_case(key)) == REFERENCE[key]


@pytest.mark.parametrize("shape,kshape,seed", [((26, 1801), (25, 25), 0), ((7, 5), (9, 9), 1), ((64, 63), (13, 13), 2),
                                                ((301, 177), (41, 41), 3), ((1, 40), (3, 3), 4), ((50, 2), (5, 5), 5)])
def test_convolve_same_by_axes_is_rfft2_bit_for_bit(shape, kshape, seed, monkeypatch):
    import numpy as np

    from finplan.sim import removal

    rng = np.random.default_rng(seed)
    a = rng.random(shape) * (rng.random(shape) < 0.3)
    a[: shape[0] // 3] = 0.0  # rows of zeros, as a narrow path leaves them
    k = rng.random(kshape)
    want = removal.convolve_same_2d(a, k)
    assert want.shape == a.shape
    assert np.array_equal(removal.convolve_same(a, k), want)
    monkeypatch.setattr(removal, "_fft_workers", lambda cells: 2)  # the transforms shared by two threads
    assert np.array_equal(removal.convolve_same(a, k), want)


def _rows(seed: int, n: int):
    import numpy as np

    rng = np.random.default_rng(seed)
    f = rng.normal(20.0, 3.0, n) * 10.0 ** rng.uniform(-3, 3, n)
    f[rng.integers(0, n, 5)] = -0.0
    c = np.where(np.arange(n) > n // 7, 20.0, 2.0)
    return f, c


@pytest.mark.parametrize("n", [1, 7, 8, 9, 127, 128, 129, 1000, 65_537, 1_300_001, 3_000_000])
def test_pairwise_sum_is_numpys_bit_for_bit(n):
    import numpy as np

    from finplan.sim import reduce as R

    f, _ = _rows(n, n)
    assert R.pairwise_sum(f, 0, n) == np.add.reduce(f)
    lo = n // 3
    assert R.pairwise_sum(f, lo, n - lo) == np.add.reduce(f[lo:])
    z = np.full(n, -0.0)
    assert np.signbit(R.pairwise_sum(z, 0, n)) == np.signbit(np.add.reduce(z))


@pytest.mark.parametrize("nb,m", [(46_153, 26), (1000, 1), (3, 200), (18_000, 66), (7, 129), (500, 8)])
def test_block_means_are_reshape_mean_bit_for_bit(nb, m):
    import numpy as np

    from finplan.sim import reduce as R

    f, _ = _rows(m, nb * m + 5)
    out = np.empty(nb)
    R.block_means(f, m, nb, out)
    assert np.array_equal(out, f[:nb * m].reshape(nb, m).mean(axis=1))


@pytest.mark.parametrize("key,stride", [("sim-seed001-hybrid.yaml", 8), ("sim-seed000-pidff.yaml", 3),
                                        ("sim-seed003-identified.yaml", 7), ("sim-seed004-hfi.yaml", 1000)])
def test_lean_run_keeps_the_trace_rows_and_makes_the_full_rows_again(key, stride):
    import numpy as np

    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim.cell import LEAN_FIELDS, RING_FIELDS, LeanCellRun, run_cell

    r = load_recipe(FP.ROOT / "recipes" / key)
    traj = plan(r).trajectory
    full = run_cell(traj, r.process, 5, duration_s=1.3)
    lean = run_cell(traj, r.process, 5, duration_s=1.3, out_stride=stride)
    assert isinstance(lean, LeanCellRun) and not isinstance(full, LeanCellRun)
    for name in ("t_s", "force_n", "force_est_n", "force_cmd_n", "speed_mm_s", "dir_xy"):
        assert np.array_equal(getattr(lean, name), getattr(full, name)), name
    rows = lean.trace_rows(stride)
    assert lean.trace_rows(stride + 1) is None
    for name in LEAN_FIELDS + ("surface_err_mm",):
        assert np.array_equal(rows[name], getattr(full, name)[::stride]), name
    assert np.array_equal(rows["x_mm"], full.xy_mm[::stride, 0]) and np.array_equal(rows["y_mm"], full.xy_mm[::stride, 1])
    idx = np.arange(3, len(full.t_s), 11)
    for a, b in zip(lean.path_at(idx), (full.xy_mm[idx, :2], full.dir_xy[idx])):
        assert np.array_equal(a, b) and a.flags.c_contiguous == b.flags.c_contiguous
    assert "_xy_mm" not in lean.__dict__ or lean.__dict__["_xy_mm"] is None  # nothing made again so far
    for name in LEAN_FIELDS + RING_FIELDS:  # asked for, the full-rate rows: the loop run again, the same bits
        assert np.array_equal(getattr(lean, name), getattr(full, name)), name


def test_lean_run_that_diverges_names_the_same_step_as_a_full_one():
    from finplan.errors import SimulationDivergedError
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim.cell import run_cell

    # unstable gains (tests/test_sim_backend.py's case)
    r = load_recipe(FP.ROOT / "recipes" / "sim-seed004-hfi.yaml",
                    ["process.controller=impedance", "process.gains.m=0.5", "process.gains.b=1"])
    traj = plan(r).trajectory
    msgs = []
    for stride in (1, 4):
        with pytest.raises(SimulationDivergedError) as exc:
            run_cell(traj, r.process, 0, out_stride=stride)
        msgs.append(str(exc.value))
    assert "diverged at t = " in msgs[0] and msgs[0] == msgs[1]


def test_prefault_of_part_of_the_rows_changes_no_value():
    import numpy as np

    from finplan.sim import pages

    out = np.zeros((5, 2_000_000))
    lens = [2_000_000, 10, 0, 250_001, 1_999_999]
    with pages.Prefault(out, lens):
        pass
    assert not out.any()


def test_input_maker_compiled_alone_gives_the_bits_it_gives_in_the_loop():
    """gen_chunk states the flags numba gave it when gen_loop compiled it first: compiled alone (first, as a
    test calling it directly after an emptied cache would), it makes the same inputs bit for bit."""
    import numba
    import numpy as np

    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim import kernel as K
    from finplan.sim.cell import loop_inputs

    opts = {k: v for k, v in K.gen_chunk.targetoptions.items() if k not in ("cache", "nopython", "boundscheck")}
    alone = numba.njit(**opts)(K._gen_chunk)
    for name in ("sim-seed001-hybrid.yaml", "sim-seed002-admittance.yaml"):
        r = load_recipe(FP.ROOT / "recipes" / name)
        li = loop_inputs(plan(r).trajectory, r.process, 0, duration_s=0.8)
        outs = []
        for fn in (alone, K.gen_chunk):
            gst = np.empty(K.N_GST)
            K.gen_init(gst)
            out = np.zeros((K.N_OUT, li.n))
            ring = np.zeros((3, 2 * K.GEN_BLOCK))
            gi = li.gi.copy()
            for k in range(0, li.n, K.GEN_BLOCK):
                fn(k, min(k + K.GEN_BLOCK, li.n), li.n, 1.0 / r.process.rate_hz, li.G, gi, li.tr_t, li.tr_v,
                   li.tr_q, li.sines, gst, out, ring)
            outs.append(out)
        assert np.array_equal(outs[0], outs[1])


@pytest.mark.parametrize("n,chunk", [(0, 5), (1, 5), (5, 5), (6, 5), (40_000, 16384), (1000, 7)])
def test_trace_chunks_join_to_the_trace_bytes(n, chunk, monkeypatch):
    import numpy as np

    from finplan.sim import tracefmt

    rng = np.random.default_rng(n)
    cols = [rng.normal(size=n) * 10.0 ** rng.integers(-6, 8, n), np.round(rng.normal(size=n), 2),
            np.repeat(rng.normal(size=(n + 9) // 10), 10)[:n], np.full(n, 0.5), rng.normal(size=n)[::-1]]
    if n > 3:
        cols[0][1] = np.nan
        cols[1][2] = -0.0
        cols[3][3] = 0.125  # a tie at nine digits: left to Python's %
    want = bytes(tracefmt.format_columns(cols, 9, header="a,b,c,d,e\n"))
    for threads in (1, 2):  # every second chunk by a helper thread, or all here
        monkeypatch.setattr(tracefmt, "_threads_for", lambda values, k=threads: k)
        chunks = list(tracefmt.format_column_chunks(cols, 9, header="a,b,c,d,e\n", chunk_rows=chunk))
        assert b"".join(bytes(c) for c in chunks) == want
        assert len(chunks) == max(1, -(-n // chunk))


def test_run_folder_trace_written_in_chunks_is_the_trace_bytes(tmp_path, monkeypatch):
    from finplan.backends.base import RunOptions
    from finplan.backends.sim import SimBackend, trace_csv_bytes
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim import tracefmt

    monkeypatch.setattr(tracefmt, "CHUNK_ROWS", 777)  # many chunks
    r = load_recipe(FP.ROOT / "recipes" / "sim-seed001-hybrid.yaml")
    res = SimBackend().run(plan(r), RunOptions(out_dir=tmp_path, extra={"wall_time": False}))
    written = (tmp_path / "trace.csv").read_bytes()
    assert written == bytes(trace_csv_bytes(res.trace)) and written.count(b"\n") > 3 * 777
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json", "trace.csv"]


@pytest.mark.parametrize("step_s,force_n,start_n", [(0.0, 20.0, 2.0), (0.05, 20.0, 0.0), (0.0125, 7, 3), (99.0, 5.0, 1.0),
                                                    (0.01, 1.5, 1.5)])
def test_loop_inputs_force_command_and_threaded_noise_are_the_old_arrays(step_s, force_n, start_n, monkeypatch):
    import numpy as np

    from finplan.sim import cell
    from finplan.sim.paths import straight_pass
    from finplan.sim.spec import ProcessSpec, SensorSpec

    p = ProcessSpec(force_n=force_n, force_start_n=start_n, step_s=step_s, rate_hz=4000,
                    sensor=SensorSpec(noise_n=0.3))
    traj = straight_pass(length_mm=10, feed_mm_s=10)
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "1")
    one = cell.loop_inputs(traj, p, 9)
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    monkeypatch.setattr(cell, "NOISE_THREAD_STEPS", 0)  # the noise drawn on a second thread
    two = cell.loop_inputs(traj, p, 9)
    for a in (one, two):
        t = np.arange(a.n) * (1.0 / p.rate_hz)
        want = np.where(t >= p.step_s, p.force_n, p.force_start_n)
        assert np.array_equal(a.t_s, t) and a.f_cmd.dtype == want.dtype and np.array_equal(a.f_cmd, want)
    assert np.array_equal(one.noise, two.noise) and np.array_equal(one.G, two.G)
    rng = np.random.default_rng(9)
    rng.uniform(size=3 + 32)  # wave phases, the 32 draws kept aligned without tracking, vibration phase
    assert np.array_equal(one.noise, rng.normal(0.0, 0.3, one.n))


def test_lean_run_result_pickles_and_makes_its_rows_after():
    import pickle

    import numpy as np

    from finplan.backends.sim import SimBackend
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim.cell import LeanCellRun

    res = SimBackend().run(plan(load_recipe(FP.ROOT / "recipes" / "sim-seed000-pidff.yaml")))
    again = pickle.loads(pickle.dumps(res))
    assert isinstance(again._sim.run, LeanCellRun)
    assert np.array_equal(again._sim.run.z_mm, res._sim.run.z_mm)
    assert again.summary == res.summary


def test_one_blas_thread_inside_the_simulation_and_restored_after(monkeypatch):
    from finplan.sim import engine, pages

    blas = pages._openblas()
    if blas is None:  # pragma: no cover - a numpy without its own OpenBLAS
        pytest.skip("numpy's OpenBLAS not found")
    before = blas[0]()
    seen = []
    real = engine._simulate

    def spy(*args):
        seen.append(blas[0]())
        return real(*args)

    monkeypatch.setattr(engine, "_simulate", spy)
    key = "sim-seed000-pidff.yaml"
    assert FP.fingerprint(*FP.run_case(key)) == REFERENCE[key]  # the same bits with one BLAS thread
    assert seen == [1] and blas[0]() == before
