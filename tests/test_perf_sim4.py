"""Issue 12, fourth pass on the simulated cell (numerical checks only, never wall time).

- every array a simulation gives back (each full-rate row of the force loop, the summary's floats
  exactly, the trace's bytes, the removal map, the removal along the path, the patch's heights) is the
  bits recorded on the tree before this pass (tests/data/perf_sim4_reference.json, made by
  tests/_sim4_fingerprint.py), on thirteen recipe cases and three straight passes of bench_sim's heavy
  process, with and without helper threads;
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
