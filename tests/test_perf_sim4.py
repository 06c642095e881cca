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
