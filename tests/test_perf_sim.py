"""Issue 12, the simulated cell made faster: each fast path equals its kept reference (no wall time here).

- the loop's inputs made a block ahead (kernel.gen_chunk) equal cell_inputs' numpy arrays across block
  boundaries and at every length;
- the vibration's rotated sine (kernel.gen_vib) stays within a few hundred ulp of numpy's over 100 s;
- the trace writer (sim.tracefmt) writes numpy.savetxt's bytes.
"""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest

from finplan.sim import kernel as K
from finplan.sim.cell import run_cell
from finplan.sim.paths import straight_pass
from finplan.sim.spec import (ActuatorSpec, ContactSpec, FilterSpec, PayloadSpec, ProcessSpec, SensorSpec,
                              SurfaceErrorSpec, VibrationSpec)
from finplan.sim.tracefmt import format_rows

HEAVY = ProcessSpec(force_n=20, controller="hybrid-pi", estimator="meso", filter=("notch", "td"), rate_hz=4000,
                    contact=ContactSpec(stiffness_n_mm=10), actuator=ActuatorSpec(kind="adrc-joint"),
                    errors=SurfaceErrorSpec(offset_mm=0.01, tilt_deg=0.2, wave_amp_mm=0.5, wave_len_mm=15,
                                            tracking_mm=0.03),
                    sensor=SensorSpec(noise_n=0.3), vibration=VibrationSpec(amp_n=4, freq_hz=110, drift_hz=5),
                    filters=FilterSpec(notch_k1=0.3, notch_k2=0.003, fft_hop_s=0.5))
PAYLOAD = dataclasses.replace(HEAVY, payload=PayloadSpec(mass_kg=1.5, compensate=True, id_error_pct=1.0))
INPUT_FIELDS = ("t_s", "force_cmd_n", "surface_err_mm", "xy_mm", "speed_mm_s", "dir_xy")
LOOP_FIELDS = ("force_n", "force_meas_n", "force_est_n", "z_cmd_mm", "z_mm", "drive", "notch_hz")


def _close(new, ref, names, tol):
    for name in names:
        a, b = getattr(new, name), getattr(ref, name)
        scale = max(float(np.max(np.abs(b))), 1.0)
        assert a.shape == b.shape and np.max(np.abs(a - b)) <= tol * scale, name


@pytest.mark.parametrize("steps", [2, 3, K.GEN_BLOCK - 1, K.GEN_BLOCK, K.GEN_BLOCK + 1, 2 * K.GEN_BLOCK,
                                   2 * K.GEN_BLOCK + 1, 5 * K.GEN_BLOCK + 37])
@pytest.mark.parametrize("process", [HEAVY, PAYLOAD], ids=["heavy", "payload"])
def test_inputs_made_a_block_ahead_equal_the_numpy_reference_at_every_length(steps, process):
    """Compiled: the chunks' edges (the next step's point for the rate and the direction, the ring of the
    vibration and payload) change nothing: the inputs within 1e-12 of their scale, the loop within 1e-8."""
    p = dataclasses.replace(process, duration_s=steps / process.rate_hz)
    traj = straight_pass(length_mm=6, feed_mm_s=15, radius_mm=30.0, dwell_s=0.05)
    ref = run_cell(traj, p, 5, inputs="numpy")
    new = run_cell(traj, p, 5)
    assert len(new.t_s) == steps
    _close(new, ref, INPUT_FIELDS, 1e-12)
    _close(new, ref, LOOP_FIELDS, 1e-8)


def test_plain_python_block_loop_equals_the_numpy_reference_across_a_block_edge():
    """The same code as plain Python (the reference build of the loop) over two block edges."""
    p = dataclasses.replace(HEAVY, duration_s=(2 * K.GEN_BLOCK + 9) / HEAVY.rate_hz)
    traj = straight_pass(length_mm=6, feed_mm_s=15, dwell_s=0.05)
    ref = run_cell(traj, p, 3, python=True, inputs="numpy")
    new = run_cell(traj, p, 3, python=True)
    _close(new, ref, INPUT_FIELDS, 1e-12)
    _close(new, ref, LOOP_FIELDS, 1e-8)
    for name in ("t_s", "force_cmd_n", "xy_mm", "speed_mm_s", "dir_xy"):  # no sine in these: the same bits
        assert np.array_equal(getattr(new, name), getattr(ref, name)), name


@pytest.mark.parametrize("freq_hz, drift_hz, rate_hz", [(110.0, 5.0, 4000.0), (300.0, 40.0, 1000.0),
                                                        (900.0, 0.0, 1000.0)])
def test_rotated_vibration_stays_within_a_few_hundred_ulp_of_numpy_over_100_s(freq_hz, drift_hz, rate_hz):
    """gen_vib against cell_inputs' formula (numpy's cumsum and sin of the same phases), over 100 s; the
    last case turns by more than ANCHOR_RAD a step, so every step is exact."""
    n = int(100 * rate_hz)
    dt = 1.0 / rate_hz
    G = np.zeros(K.N_G)
    G[K.G_TWO_PI] = 2 * np.pi
    G[K.G_VIB_AMP], G[K.G_VIB_F], G[K.G_VIB_DRIFT], G[K.G_VIB_PERIOD], G[K.G_VIB_PH] = 4.0, freq_hz, drift_hz, 8.0, 2.5
    gst = np.empty(K.N_GST)
    K.gen_init(gst)
    ring = np.zeros((3, 2 * K.GEN_BLOCK))
    got = np.empty(n)
    for k0 in range(0, n, K.GEN_BLOCK):
        k1 = min(k0 + K.GEN_BLOCK, n)
        K.gen_vib(k0, k1, dt, G, gst, ring)
        got[k0:k1] = ring[0, np.arange(k0, k1) & K.RING_MASK]
    t = np.arange(n) * dt
    f_inst = freq_hz + drift_hz * np.sin(2 * np.pi * t / 8.0)
    phase = 2 * np.pi * np.cumsum(f_inst) * dt + 2.5
    ref = 4.0 * np.sin(phase)
    eps = np.finfo(float).eps
    # the rotation's rounding (about 3 ulp a step between exact anchors), and what the drift's rotated sine
    # (its own 2 ulp a step) moves the phase's sum by; the reference's phase itself is rounded at up to
    # 2 pi f 100 s (two ulp of it), which the rotation does not repeat
    bound = 4.0 * (3 * K.VIB_ANCHOR * eps + 2 * eps * float(np.max(np.abs(phase)))
                   + 2 * np.pi * dt * n * drift_hz * 2 * K.VIB_ANCHOR * eps)
    assert np.max(np.abs(got - ref)) <= bound


def _savetxt(data: np.ndarray, precision: int) -> str:
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", fmt=f"%.{precision}g")
    return buf.getvalue()


SPECIAL = [0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 1e-5, 1e-4, 9.9999999995e-5, 0.5, 1.5, 2.5, 1e9,
           999999999.5, 99999999.95, 123456789.0, 1234567890.0, 1e16, 1e-300, 5e-324, 1.7976931348623157e308,
           0.1, 0.2, 0.3, 1 / 3, 2 / 3, -1e-5, 12.5, 0.125, 1e22, 1e23, 1e-22, 1e-23, 9.99999999e8, 0.00999999999,
           2.2250738585072014e-308, 4.9e-310, 0.1234567895, 1234.56789500000001]


@pytest.mark.parametrize("precision", range(1, 10))
def test_trace_writer_writes_savetxts_bytes(precision):
    """Random magnitudes over 24 decades, the special values and their negatives, exact binary halves
    (rounding ties, left to Python), integers and trace-like values."""
    rng = np.random.default_rng(100 + precision)
    n = 30_000
    vals = np.concatenate([rng.normal(size=n) * 10.0 ** rng.integers(-12, 12, n), SPECIAL, -np.array(SPECIAL),
                           rng.integers(-1000, 1000, 600) / 8.0, rng.integers(-10 ** 9, 10 ** 9, 600) + 0.5,
                           rng.integers(-100, 100, 600).astype(float), rng.uniform(-400, 400, 6000)])
    vals = vals[: len(vals) // 12 * 12].reshape(-1, 12)
    assert format_rows(vals, precision) == _savetxt(vals, precision)


def test_trace_writer_shapes_separators_and_many_ties():
    assert format_rows(np.zeros((0, 3))) == ""
    assert format_rows(np.array([[1.0, 2.5]])) == "1,2.5\n"
    assert format_rows(np.array([[1.0, 2.5], [3.0, -0.25]]), delimiter=";") == "1;2.5\n3;-0.25\n"
    assert format_rows(np.array([[1.0, 2.5]]), delimiter=", ") == "1, 2.5\n"   # the reference path
    ties = np.full((50, 3), 0.1234567895)
    ties[:, 1] = -ties[:, 1]
    assert format_rows(ties) == _savetxt(ties, 9)
    assert format_rows(np.array([[1.0], [2.0]]), 12) == _savetxt(np.array([[1.0], [2.0]]), 12)
    with pytest.raises(ValueError):
        format_rows(np.zeros(3))


def test_trace_csv_of_a_run_is_savetxts():
    """The sim backend's trace.csv (header, then every column at %.9g) through the new writer."""
    from finplan.backends.sim import trace_csv
    from finplan.sim.engine import simulate

    res = simulate(straight_pass(length_mm=5, feed_mm_s=10), dataclasses.replace(HEAVY, duration_s=0.3), None, 1,
                   roughness=False)
    text = trace_csv(res.trace)
    data = np.column_stack([np.asarray(v, float) for v in res.trace.values()])
    assert text == ",".join(res.trace) + "\n" + _savetxt(data, 9)


def _recipes():
    import glob
    import os

    root = os.path.join(os.path.dirname(__file__), "..", "recipes")
    return sorted(glob.glob(os.path.join(root, "*.yaml")))


def test_recipe_yaml_through_libyaml_is_pythons_bytes():
    """Recipe.to_yaml (libyaml's emitter where the strings allow) writes what yaml.safe_dump writes, for every
    shipped recipe that loads, and for one whose name needs the pure-Python emitter (an emoji, a tab)."""
    import yaml

    from finplan.errors import RecipeError
    from finplan.recipe import load_recipe

    checked = 0
    for path in _recipes():
        try:
            r = load_recipe(path)
        except RecipeError:  # factor files, not recipes
            continue
        assert r.to_yaml() == yaml.safe_dump(r.to_dict(), sort_keys=False, allow_unicode=True), path
        checked += 1
    assert checked >= 10
    odd = load_recipe(_recipes()[0], ["name=\"polish \U0001F600\\tpass " + "x" * 90 + "\""])
    assert odd.to_yaml() == yaml.safe_dump(odd.to_dict(), sort_keys=False, allow_unicode=True)


def test_libyaml_and_python_emitters_agree_wherever_the_strings_are_plain():
    """Random nested data whose strings pass recipe._plain_strings (quotes, YAML indicators, non-ASCII
    letters, newlines, lengths around the 80-column fold): both emitters give the same bytes."""
    import math
    import random

    import yaml

    from finplan.recipe import _plain_strings

    if not getattr(yaml, "__with_libyaml__", False):
        pytest.skip("PyYAML without libyaml")
    rnd = random.Random(4)
    alphabet = "abc xyz-_:#'\"{}[],&*!|>%@`\n\\\u00e9\u20ac\u00a0\u3000\u00fc\u4e2d\U0001F600\u2028\u0085\t\x7f\ufeff?-"

    def text():
        while True:
            s = "".join(rnd.choice(alphabet) for _ in range(rnd.choice([0, 1, 5, 20, 79, 80, 81, 150])))
            if _plain_strings(s):
                return s

    def value(depth=0):
        c = rnd.random()
        if depth < 3 and c < 0.15:
            return {text()[:10] or "k": value(depth + 1) for _ in range(rnd.randint(0, 3))}
        if depth < 3 and c < 0.3:
            return [value(depth + 1) for _ in range(rnd.randint(0, 3))]
        if c < 0.6:
            return text()
        return rnd.choice([None, True, 0.1, 1e-9, -0.0, math.inf, math.nan, 1 / 3, 12, -(10 ** 20)])

    for _ in range(600):
        d = {"recipe": 1, "name": text(), "x": value(), "y": value()}
        assert _plain_strings(d)
        assert (yaml.dump(d, Dumper=yaml.CSafeDumper, sort_keys=False, allow_unicode=True)
                == yaml.safe_dump(d, sort_keys=False, allow_unicode=True))
    assert not _plain_strings({"name": "tab\there"}) and not _plain_strings(["\U0001F600"])


@pytest.mark.parametrize("footprint", ["gaussian", "flat"])
def test_roughness_pass_skipping_cells_below_the_rows_floor_changes_no_height(footprint, monkeypatch):
    """The pass kernel skips the cells at or below their row's lowest contact level: the patch after the
    L18's base run is bit for bit the one every cell's test gives (floor_rel = inf disables the skip)."""
    import math

    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim import roughness as R
    from finplan.sim.engine import simulate
    from finplan.tolerances import TOL

    path = [p for p in _recipes() if p.endswith("grinding-l18.yaml")][0]
    r = load_recipe(path, [f"tool.footprint={footprint}"])
    p = plan(r)
    runs = []
    for rel in (math.inf, TOL.level_floor_rel):
        monkeypatch.setattr(R, "TOL", dataclasses.replace(TOL, level_floor_rel=rel))
        runs.append(simulate(p.trajectory, r.process, r.tool, r.seed, bounds_mm=p.surface.bounds_mm))
    assert runs[0].patch.passes > 100
    assert np.array_equal(runs[0].patch.after_um, runs[1].patch.after_um)
    assert runs[0].summary["ra_um"] == runs[1].summary["ra_um"]
