"""Issue 12, second pass on the simulated cell (numerical equivalence only, never wall time).

- the running median of seed 004's filter (binary searches, only the values between the leaving one and
  the new one's place moved) is still numpy's median of the trailing window, with many equal values;
- the trace written straight from its columns (``tracefmt.format_columns``, a block at a time) is the
  bytes of ``numpy.savetxt(fmt="%.9g")``, through block boundaries and the values left to Python;
- every shipped sim recipe (and a longer variant of each) gives the summary and the trace.csv bytes
  recorded before this pass (tests/data/perf_sim2_reference.json, made on the tree before it).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from finplan.sim import kernel as K
from finplan.sim import tracefmt
from finplan.sim.cell import build_config, check_process
from finplan.sim.spec import ActuatorSpec, ContactSpec, FilterSpec, ProcessSpec, SensorSpec

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = json.loads((ROOT / "tests" / "data" / "perf_sim2_reference.json").read_text())
#: summaries must agree with the recorded ones to this relative difference (the brief's bound)
SUMMARY_REL = 1e-9


def _median_run(window: int, noise: np.ndarray, python: bool) -> tuple[np.ndarray, np.ndarray]:
    """The loop on a process that never touches (a 1 m gap): the measured force is the given noise."""
    process = ProcessSpec(force_n=1.0, controller="pidff", actuator=ActuatorSpec(kind="torque-motor"),
                          contact=ContactSpec(stiffness_n_mm=1.324, gap_mm=1000.0), rate_hz=1000,
                          filter=("median",), filters=FilterSpec(median_n=window), sensor=SensorSpec(noise_n=0.0))
    icfg, P = build_config(process, check_process(process))
    P[K.P_DIV_MM] = P[K.P_DIV_F] = math.inf  # the tool drifts in the air: no divergence check stops it
    n = noise.shape[0]
    out = np.zeros((K.N_OUT, n))
    status = np.full(2, -1, dtype=np.int64)
    z = np.zeros(n)
    loop = K.step_loop_py if python else K.step_loop
    loop(icfg, P, z, z, z, z, noise, z, out, status)
    assert status[0] < 0 and np.array_equal(out[K.O_FORCE], z)  # it ran to the end, never in contact
    return out[K.O_MEAS], out[K.O_EST]


@pytest.mark.parametrize("window", [1, 2, 3, 8, 150])
@pytest.mark.parametrize("kind", ["ties", "trend", "steps"])
def test_running_median_with_equal_values(window, kind):
    rng = np.random.default_rng(window)
    n = 3000
    if kind == "ties":        # a few distinct values: the leaving value has many equals
        noise = np.round(rng.normal(0.0, 1.0, n), 0) * 0.25
    elif kind == "trend":     # new values mostly above the window
        noise = np.linspace(0.0, 3.0, n) + rng.normal(0.0, 0.01, n)
    else:                     # long runs of one value, then jumps both ways
        noise = np.repeat(rng.normal(0.0, 1.0, n // 50), 50)
    meas, est = _median_run(window, noise, python=False)
    ref = np.array([np.median(meas[max(0, k - window + 1):k + 1]) for k in range(n)])
    assert np.array_equal(est, ref)
    assert len(np.unique(meas)) > 3


def test_running_median_python_twin_is_the_compiled_loop():
    noise = np.round(np.random.default_rng(5).normal(0.0, 1.0, 600), 1)
    meas_c, est_c = _median_run(7, noise, python=False)
    meas_p, est_p = _median_run(7, noise, python=True)
    assert np.array_equal(est_c, est_p)
    assert np.array_equal(meas_c, meas_p)


def _savetxt(cols: list[np.ndarray], header: str) -> bytes:
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), fmt="%.9g", delimiter=",")
    return (header + buf.getvalue()).encode("ascii")


def _awkward_columns(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    base = rng.normal(0.0, 50.0, (5, 3 * n))
    special = np.array([0.0, -0.0, math.nan, math.inf, -math.inf, 1e-300, -5e-5, 1e22, 1e23, 123456789.5,
                        0.5, 1.0000000005, 2.5e-7, 99999999.95, 1e-4, 9.9999999995e-5])
    tiles = np.resize(special, n)
    return [np.arange(n) * 0.002, base[0, ::3], base[1, :n] * 1e-6, tiles, np.round(base[2, :n], 3),
            base[3, 1::3] * 1e12, np.full(n, 20.0), -base[4, :n]]


@pytest.mark.parametrize("n, block", [(1, 4096), (7, 3), (1000, 64), (5000, 4096), (4097, 4096)])
def test_format_columns_is_savetxt(monkeypatch, n, block):
    monkeypatch.setattr(tracefmt, "BLOCK_ROWS", block)
    cols = _awkward_columns(n, n)
    head = "a,b,c,d,e,f,g,h\n"
    got = bytes(tracefmt.format_columns(cols, 9, header=head))
    assert got == _savetxt(cols, head)
    assert got.decode("ascii") == head + tracefmt.format_rows(np.column_stack(cols), 9)


def test_format_columns_empty_and_other_precisions():
    assert bytes(tracefmt.format_columns([np.zeros(0)], 9, header="t_s\n")) == b"t_s\n"
    cols = _awkward_columns(300, 1)
    for p in (1, 4, 12):
        want = io.StringIO()
        np.savetxt(want, np.column_stack(cols), fmt=f"%.{p}g", delimiter=",")
        assert bytes(tracefmt.format_columns(cols, p)) == want.getvalue().encode("ascii")


def _close(a: float | None, b: float) -> bool:
    if a is None:
        return math.isnan(b)
    return a == b or abs(a - b) <= SUMMARY_REL * max(abs(a), abs(b))


@pytest.mark.parametrize("key", sorted(REFERENCE))
def test_shipped_recipes_summary_and_trace_bytes_unchanged(key, tmp_path):
    from finplan.backends.base import RunOptions
    from finplan.backends.sim import SimBackend, trace_csv
    from finplan.planning import plan
    from finplan.recipe import load_recipe

    ref = REFERENCE[key]
    r = load_recipe(ROOT / "recipes" / ref["recipe"], ref["sets"])
    res = SimBackend().run(plan(r), RunOptions(out_dir=tmp_path, extra={"wall_time": False}))
    bad = {k: (v, res.summary[k]) for k, v in ref["summary"].items() if not _close(v, res.summary[k])}
    assert not bad
    written = (tmp_path / "trace.csv").read_bytes()
    assert hashlib.sha256(written).hexdigest() == ref["trace_sha256"]
    assert written.decode("ascii") == trace_csv(res.trace)
    cols = list(res.trace)
    assert written == _savetxt([np.asarray(res.trace[c], float) for c in cols], ",".join(cols) + "\n")


def test_small_pages_restores_numpy_setting_and_yields_to_the_user(monkeypatch):
    from finplan.sim import engine

    switch = engine._hugepage_switch()
    if switch is None:  # pragma: no cover - a numpy without the switch
        pytest.skip("this numpy has no madvise switch")
    monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE", raising=False)
    before = switch(True)
    try:
        with engine.small_pages():
            assert switch(False) is False  # off inside
        assert switch(True) is True        # back on after
        with pytest.raises(RuntimeError), engine.small_pages():
            raise RuntimeError("the block failed")
        assert switch(True) is True
        monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", "1")
        with engine.small_pages():
            assert switch(True) is True    # the user's choice stands
    finally:
        switch(bool(before))
