"""Benchmark of the simulated cell: compiled loop vs real time and vs the same loop in plain Python.

    python bench/bench_sim.py [--quick] [--only cell|run] [--recipe NAME ...] [--repeat N]

Prints ratios measured in this run (absolute times are noisy; ratios are the signal):

1. the 4 kHz loop with an estimator and filters (hybrid-pi over the PD-ADRC joint, MESO on joint
   torques through the FFT-tracked notch and the tracking differentiator, seed 001), compiled,
   as a multiple of real time, and against its plain-Python twin (``finplan.sim.kernel.step_loop_py``,
   the same code run by the interpreter);
2. how the wall time grows with the simulated duration (force loop alone and the whole simulate(), as a
   multiple of real time and of the loop alone; simulate()'s CPU time and its wall time without helper
   threads beside it);
3. how it grows with the height-map resolution of the roughness patch;
4. ``finplan run -o DIR`` from the command line on every shipped sim recipe: the marginal wall time per
   simulated second, against real time and the loop alone (``--only run`` for this section alone).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from finplan.sim import kernel as K  # noqa: E402
from finplan.sim.cell import build_config, cell_inputs, check_process  # noqa: E402
from finplan.sim.engine import simulate  # noqa: E402
from finplan.sim.paths import straight_pass  # noqa: E402
from finplan.sim.spec import (ActuatorSpec, ContactSpec, FilterSpec, ProcessSpec, RemovalSpec,  # noqa: E402
                              SensorSpec, SurfaceErrorSpec, VibrationSpec)

HEAVY = ProcessSpec(force_n=20, controller="hybrid-pi", estimator="meso", filter=("notch", "td"), rate_hz=4000,
                    contact=ContactSpec(stiffness_n_mm=10), actuator=ActuatorSpec(kind="adrc-joint"),
                    errors=SurfaceErrorSpec(wave_amp_mm=0.5, wave_len_mm=150, tracking_mm=0.03),
                    sensor=SensorSpec(noise_n=0.3), vibration=VibrationSpec(amp_n=4, freq_hz=110, drift_hz=5),
                    filters=FilterSpec(notch_k1=0.3, notch_k2=0.003, fft_hop_s=0.5))


def _prepare(process: ProcessSpec, duration_s: float):
    traj = straight_pass(length_mm=max(15 * duration_s, 1.0), feed_mm_s=15)
    resolved = check_process(process)
    icfg, P = build_config(process, resolved)
    inp = cell_inputs(traj, process, 0, duration_s)
    n = inp["t_s"].shape[0]
    return icfg, P, inp, n


def time_loop(process: ProcessSpec, duration_s: float, python: bool = False, repeat: int = 3) -> float:
    """Best wall time [s] of the force loop alone over ``duration_s`` of simulated time."""
    icfg, P, inp, n = _prepare(process, duration_s)
    loop = K.step_loop_py if python else K.step_loop
    best = float("inf")
    for _ in range(repeat):
        out = np.zeros((K.N_OUT, n))
        status = np.full(2, -1, dtype=np.int64)
        t0 = time.perf_counter()
        loop(icfg, P, inp["f_cmd"], inp["err"], inp["errdot"], inp["vib"], inp["noise"], inp["payload"], out, status)
        best = min(best, time.perf_counter() - t0)
        assert status[0] < 0, "the benchmark loop diverged"
    return best


def _reference_pi_loop(n, dt, k, noise, out):
    """A minimal 1-DOF contact + PI force loop (the NOTES.md reference) to show this machine's speed."""
    x = 0.0
    v = 0.0
    ei = 0.0
    for i in range(n):
        f = k * x if x > 0 else 0.0
        e = 10.0 - (f + noise[i])
        ei += e * dt
        u = 0.5 * e + 20.0 * ei
        v = v + dt * 1000.0 * (u - f) / 2.0 - 0.001 * v
        x += v * dt
        out[0, i] = f
        out[1, i] = x
    return x


def time_reference(duration_s: float, rate_hz: float = 4000.0) -> float:
    """Best wall time [s] of the compiled reference loop."""
    from numba import njit

    fn = njit(cache=True)(_reference_pi_loop)
    n = int(duration_s * rate_hz)
    noise = np.random.default_rng(0).normal(0, 0.1, n)
    out = np.zeros((2, n))
    fn(10, 1 / rate_hz, 10.0, noise, out)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        fn(n, 1 / rate_hz, 10.0, noise, out)
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--only", choices=("cell", "run"), default=None,
                    help="only sections 1-3 (the cell) or only section 4 (finplan run)")
    ap.add_argument("--recipe", action="append", default=None, metavar="NAME",
                    help="section 4: only the sim recipes whose file name contains NAME (repeatable)")
    ap.add_argument("--repeat", type=int, default=2, metavar="N",
                    help="section 2: timed calls of simulate() after the first, best kept (default 2)")
    args = ap.parse_args()
    if args.only == "run":
        end_to_end(args.quick, args.recipe)
        return
    cell(args.quick, max(1, args.repeat))
    if args.only is None:
        end_to_end(args.quick, args.recipe)


def cell(q: bool, repeat: int = 2) -> None:
    """Sections 1-3 (``repeat``: section 2's timed calls of simulate() after the first)."""
    print(f"numba: {K.HAVE_NUMBA}")
    t0 = time.perf_counter()
    time_loop(HEAVY, 0.01, repeat=1)          # compile or load from the on-disk cache
    print(f"first call (compile or cache load): {time.perf_counter() - t0:.2f} s")

    sim_s = 10.0 if q else 30.0
    py_s = 0.5 if q else 2.0
    t_c = time_loop(HEAVY, sim_s, repeat=7)
    t_p = time_loop(HEAVY, py_s, python=True, repeat=1)
    steps_c, steps_p = sim_s * HEAVY.rate_hz, py_s * HEAVY.rate_hz
    per_c, per_p = t_c / steps_c, t_p / steps_p
    print("\n1. 4 kHz loop, hybrid-pi + PD-ADRC joint + MESO + notch (FFT tracking) + TD")
    print(f"   compiled : {sim_s:g} s simulated in {t_c * 1e3:.1f} ms = {per_c * 1e9:.0f} ns/step "
          f"-> {sim_s / t_c:,.0f}x real time (goal >= 5,000x)")
    print(f"   python   : {py_s:g} s simulated in {t_p:.2f} s = {per_p * 1e6:.1f} us/step "
          f"-> {py_s / t_p:,.1f}x real time")
    print(f"   compiled / python speed-up: {per_p / per_c:,.0f}x (goal >= 50x)")
    if K.HAVE_NUMBA:
        t_ref = time_reference(sim_s)
        print(f"   reference: a minimal 1-DOF PI loop (NOTES.md) runs {sim_s / t_ref:,.0f}x real time here; "
              f"the full loop costs {t_c / t_ref:.1f}x it")

    print("\n2. wall time against simulated duration (force loop alone; whole simulate() with removal and patch)")
    print(f"   load average {os.getloadavg()[0]:.2f} (2-core machine shared with other jobs); best of {repeat} "
          "calls after the first")
    print("   duration_s   loop_ms   loop_ratio   simulate_s")
    simulate(straight_pass(length_mm=15, feed_mm_s=15), dataclasses.replace(HEAVY, duration_s=1.0), None, 0)  # warm
    base = None
    for dur in ((5, 20, 80) if q else (10, 30, 100, 300)):
        tl = time_loop(HEAVY, dur, repeat=2)
        p = dataclasses.replace(HEAVY, duration_s=float(dur),
                                removal=RemovalSpec(patch_mm=0.5, resolution_um=10))
        traj = straight_pass(length_mm=15 * dur, feed_mm_s=15)
        t1, c1 = time.perf_counter(), time.process_time()
        simulate(traj, p, None, 0)   # the first call of this spec: what a command pays
        first = time.perf_counter() - t1
        ts, cs = first, time.process_time() - c1
        for _ in range(repeat):
            t1, c1 = time.perf_counter(), time.process_time()
            simulate(traj, p, None, 0)
            ts, cs = min(ts, time.perf_counter() - t1), min(cs, time.process_time() - c1)
        one = _single_threaded_s(traj, p)
        base = base or tl / dur
        print(f"   {dur:10g}   {tl * 1e3:7.1f}   {tl / dur / base:10.2f}   {ts:10.3f}   "
              f"(simulate() {dur / ts:,.0f}x real time, CPU {dur / cs:,.0f}x, one thread {dur / one:,.0f}x "
              f"(first call {dur / first:,.0f}x); loop alone {dur / tl:,.0f}x: simulate() costs {ts / tl:.2f}x the "
              f"loop; goal >= 3,000x)")
    print("   (loop_ratio: wall time per simulated second relative to the first row; 1.0 = linear; 'one thread': "
          "FINPLAN_SIM_THREADS=1, no helper thread)")

    print("\n3. wall time against height-map resolution (1 mm patch, zigzag 0.2 mm over 3 x 3 mm at 12.5 mm/s)")
    from finplan.trajectory.model import Trajectory

    ys = np.arange(-1.5, 1.5001, 0.2)
    pts, t, tt = [], [], 0.0
    for i, y in enumerate(ys):
        xs = np.linspace(-1.5, 1.5, 61) if i % 2 == 0 else np.linspace(1.5, -1.5, 61)
        for x in xs:
            pts.append((x, y, 0.0))
            t.append(tt)
            tt += 0.05 / 12.5
    pts = np.array(pts)
    n = len(pts)
    quats = np.tile([0.0, 1.0, 0.0, 0.0], (n, 1))
    traj = Trajectory.from_arrays(np.array(t), pts, quats, np.full(n, 12.5), np.tile([0, 0, 1.0], (n, 1)))
    print("   resolution_um   cells      simulate_s   per_cell_us")
    for res_um in ((20, 10, 5) if q else (20, 10, 5, 2.5)):
        p = ProcessSpec(force_n=1.1, controller="pidff", actuator=ActuatorSpec(kind="torque-motor"),
                        contact=ContactSpec(stiffness_n_mm=1.324), rate_hz=1000,
                        removal=RemovalSpec(patch_mm=1.0, resolution_um=res_um))
        simulate(traj, p, None, 0)  # warm
        t1 = time.perf_counter()
        r = simulate(traj, p, None, 0)
        ts = time.perf_counter() - t1
        cells = int(round(1000 / res_um)) ** 2
        print(f"   {res_um:13g}   {cells:8d}   {ts:10.3f}   {ts / cells * 1e6:10.2f}   (Ra {r.summary['ra_um']:.2f} um)")


def _single_threaded_s(traj, p, repeat: int = 2) -> float:
    """Best wall time [s] of simulate() without its helper threads (FINPLAN_SIM_THREADS=1)."""
    before = os.environ.get("FINPLAN_SIM_THREADS")
    os.environ["FINPLAN_SIM_THREADS"] = "1"
    try:
        best = float("inf")
        for _ in range(repeat):
            t1 = time.perf_counter()
            simulate(traj, p, None, 0)
            best = min(best, time.perf_counter() - t1)
        return best
    finally:
        if before is None:
            del os.environ["FINPLAN_SIM_THREADS"]
        else:
            os.environ["FINPLAN_SIM_THREADS"] = before


def _longer(recipe, factor: float) -> list[str]:
    """--set arguments that make the recipe's simulated process ``factor`` times as long: its feed divided by
    ``factor``, or, for a recipe with a fixed ``process.duration_s``, that duration multiplied."""
    if recipe.process.duration_s is not None:
        return [f"process.duration_s={recipe.process.duration_s * factor:g}"]
    return [f"motion.feed_mm_s={float(recipe.motion.feed_mm_s) / factor:g}"]


def _cli_run_s(recipe: str, sets: list[str], out_dir: str | None) -> tuple[float, float, float]:
    """Wall time [s] of ``finplan run RECIPE --set ... [-o OUT_DIR]`` from the command line (with ``-o``: the
    run folder written, trace.csv included), its CPU time (user + system, from the child's rusage) [s], and
    the simulated duration [s] it reports."""
    import json
    import resource
    import subprocess

    cmd = [sys.executable, "-m", "finplan", "run", recipe, "--format", "json"]
    for kv in sets:
        cmd += ["--set", kv]
    if out_dir is not None:
        cmd += ["-o", out_dir]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    data = json.loads(out.stdout)
    summary = data.get("summary", data)
    return wall, cpu, float(summary["duration_s"])


def _in_process_s(recipe: str, sets: list[str], repeat: int) -> tuple[float, float, float]:
    """Best wall and CPU time [s] of what ``finplan run`` does per simulated second, in this process:
    simulate() and the trace.csv text (planning and start-up left out), and the simulated duration [s]."""
    from finplan.backends.sim import trace_csv
    from finplan.planning import plan
    from finplan.recipe import load_recipe

    r = load_recipe(recipe, sets)
    p = plan(r)
    best = cpu = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        res = simulate(p.trajectory, r.process, r.tool, r.seed, bounds_mm=p.surface.bounds_mm)
        trace_csv(res.trace)
        best, cpu = min(best, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return best, cpu, float(res.summary["duration_s"])


def _ratio(d_s: float, dt_s: float) -> str:
    return f"{d_s / dt_s:,.0f}x" if dt_s > 0 else "(noise)"


def end_to_end(quick: bool, only: "list[str] | None" = None) -> None:
    """4. ``finplan run -o DIR`` from the command line on each shipped sim recipe: the marginal wall time per
    simulated second (the recipe as shipped and made 8-64 times as long, at least 240 s: a lower feed, or a
    longer process.duration_s where the recipe fixes it; best of a few runs each), as a multiple of real time and
    against the control loop alone on the same process (its inputs given as arrays), measured here.  Beside
    it the same marginal in CPU time (the child's rusage: what a loaded machine's scheduling does not
    inflate), and in this process (simulate() and the trace text, without start-up and planning)."""
    import glob
    import tempfile

    from finplan.recipe import load_recipe

    root = os.path.join(os.path.dirname(__file__), "..")
    reps = 3 if quick else 5
    long_s = 120.0 if quick else 240.0
    tmp = tempfile.mkdtemp(prefix="finplan-bench-sim-")
    print("\n4. finplan run -o DIR, marginal time per simulated second (the recipe, and made 8-64x as long, at "
          f"least {long_s:g} s: a start-up of a second or more jitters by 0.1 s on a loaded machine; the short and "
          "the long run alternate, best of each)")
    from finplan.sim.pages import helper_cpus

    print(f"   load average {os.getloadavg()[0]:.2f} (2-core machine shared with other jobs); the simulation's "
          f"helper threads may use {helper_cpus()} CPUs")
    print("   recipe                       sim_s (short/long)  wall_s (short/long)  CLI wall   CLI cpu  "
          "in-process wall/cpu  loop alone  CLI cpu / loop")
    for rec in sorted(glob.glob(os.path.join(root, "recipes", "sim-*.yaml"))):
        if only and not any(name in os.path.basename(rec) for name in only):
            continue
        r = load_recipe(rec)
        d0 = r.process.duration_s or _in_process_s(rec, [], 1)[2]
        longer = _longer(r, min(64.0, max(8.0, round(long_s / d0))))
        out = os.path.join(tmp, os.path.basename(rec))
        _cli_run_s(rec, [], out)  # warm the on-disk caches
        short, long_ = [], []
        for _ in range(reps):  # alternating: a burst of load elsewhere falls on both
            short.append(_cli_run_s(rec, [], out))
            long_.append(_cli_run_s(rec, longer, out))
        w1, c1, d1 = min(x[0] for x in short), min(x[1] for x in short), short[0][2]
        w2, c2, d2 = min(x[0] for x in long_), min(x[1] for x in long_), long_[0][2]
        _in_process_s(rec, [], 1)
        i1, ic1, _ = _in_process_s(rec, [], reps)
        i2, ic2, _ = _in_process_s(rec, longer, reps)
        ref_s = min(d2, 30.0)  # the loop alone over 30 s of a straight 15 mm/s pass (a longer one leaves the
        loop_s = time_loop(load_recipe(rec, longer).process, ref_s, repeat=reps) * d2 / ref_s  # tilt's range)
        dd = d2 - d1
        cpu_vs_loop = f"{(c2 - c1) / loop_s * d2 / dd:.2f}" if c2 > c1 else "(noise)"
        print(f"   {os.path.basename(rec):28s} {d1:6.2f} / {d2:7.2f}   {w1:6.2f} / {w2:6.2f}     "
              f"{_ratio(dd, w2 - w1):>9s} {_ratio(dd, c2 - c1):>9s}   {_ratio(dd, i2 - i1):>9s} / "
              f"{_ratio(dd, ic2 - ic1):>9s}  {d2 / loop_s:9,.0f}x   {cpu_vs_loop:>6s}")
    print("   (goal: CLI marginal >= 1,000x real time; 'CLI cpu / loop': the command's marginal CPU time per "
          "simulated second in multiples of the loop alone's)")


if __name__ == "__main__":
    main()
