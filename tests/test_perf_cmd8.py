"""Issue 12, eighth pass: what a simulating process pays before its first step.

* finplan's kernels are loaded from numba's cache without numba's registry refresh
  (:mod:`finplan.jitload`): the same results as numba's own load, numba's registries left unimported, a
  later compilation in the same process still complete, and other code's cached functions loaded by numba
  itself.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("numba")

# a short simulated run: its trace and summary digested, and what numba imported on the way
_SIM = r"""
import hashlib, json, sys
import numpy as np
from finplan.recipe import load_recipe
from finplan.planning import plan
from finplan.sim.engine import simulate
r = load_recipe(sys.argv[1], ["process.duration_s=1.5"])
p = plan(r)
res = simulate(p.trajectory, r.process, r.tool, r.seed, bounds_mm=p.surface.bounds_mm)
h = hashlib.sha256()
for k in sorted(res.trace):
    h.update(k.encode()); h.update(np.ascontiguousarray(res.trace[k]).tobytes())
summary = {k: repr(v) for k, v in res.summary.items() if k != "wall_s"}
from finplan import jitload
print(json.dumps({"trace": h.hexdigest(), "summary": summary, "lean": jitload.lean_loads_active(),
                  "registries": "numba.np.arraymath" in sys.modules}))
"""


def _run(code: str, *args: str, lean: str | None = None, cache_dir: "Path | None" = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "FINPLAN_JIT_LEAN_LOAD"}
    if lean is not None:
        env["FINPLAN_JIT_LEAN_LOAD"] = lean
    if cache_dir is not None:  # numba's cache there instead of beside the modules
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600,
                         env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("recipe", ["sim-seed001-hybrid.yaml", "sim-seed003-identified.yaml"])
def test_lean_load_gives_numbas_results_without_its_registries(recipe):
    path = str(ROOT / "recipes" / recipe)
    _run(_SIM, path)  # compiles into the on-disk cache where it is cold (a fresh clone)
    lean = _run(_SIM, path)
    full = _run(_SIM, path, lean="0")
    assert lean["lean"] and not full["lean"]
    assert lean["trace"] == full["trace"] and lean["summary"] == full["summary"]
    # the kernels came from the cache without numba's refresh, which numba's own load makes
    assert not lean["registries"]
    assert full["registries"]


def test_a_compilation_after_lean_loads_is_complete(tmp_path):
    code = r"""
import json, sys
import numpy as np
import numba
from finplan.sim import reduce as R
x = np.arange(1.0, 1001.0)
got = float(R.tail_mean(x, 800))          # a finplan kernel, loaded from the cache (compiled when it is cold)
lean = "numba.np.arraymath" not in sys.modules

@numba.njit
def fresh(a):                             # needs numba's array-math registry: compiled now
    return np.sum(np.sort(a)[::-1][:3])

print(json.dumps({"tail": got, "fresh": float(fresh(x)), "lean": lean}))
"""
    cold = _run(code, cache_dir=tmp_path)  # an empty cache: compiled, with numba's refresh
    out = _run(code, cache_dir=tmp_path)   # then loaded from it
    assert not cold["lean"] and cold["tail"] == out["tail"]
    assert out["lean"]  # the kernel came from the cache without the registries
    assert out["tail"] == pytest.approx(900.5)
    assert out["fresh"] == 1000.0 + 999.0 + 998.0


def test_only_finplans_functions_skip_the_refresh(tmp_path):
    mod = tmp_path / "userkernels.py"
    mod.write_text("import numba\n\n@numba.njit(cache=True)\ndef twice(x):\n    return 2.0 * x\n")
    code = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import numba
from finplan import jitload
assert jitload.lean_cache_loads()
from numba.core.runtime import rtsys
import userkernels
v = userkernels.twice(2.5)
print(json.dumps({"v": v, "registries": "numba.np.arraymath" in sys.modules}))
"""
    _run(code, str(tmp_path))          # compiles into the user's cache
    out = _run(code, str(tmp_path))    # loaded by numba itself: with its refresh
    assert out["v"] == 5.0
    assert out["registries"]


def test_install_is_idempotent_and_keeps_numbas_load():
    from numba.core import caching

    from finplan import jitload

    assert jitload.lean_cache_loads()
    first = caching.Cache.load_overload
    assert jitload.lean_cache_loads()
    assert caching.Cache.load_overload is first
    assert first.__wrapped__ is jitload._STATE["original"]


@pytest.mark.parametrize("code", [0, 1])
def test_scratch_band_cuts_the_cells_every_cell_test_cuts(code, monkeypatch):
    import numpy as np

    from finplan.sim import roughness as R
    from finplan.tolerances import TOL

    rng = np.random.default_rng(7 + code)
    n, res_um = 41, 20.0
    h0 = rng.normal(0.0, 1.0, (n, n))
    hc_tab, p_tab = R._bearing_table(h0, 50.0)
    slope = R.level_slopes(hc_tab, p_tab)
    k = 64
    ang = np.r_[rng.uniform(0, 2 * math.pi, k - 10), 0.0, math.pi / 2, math.pi, 1.5 * math.pi, 1e-12, 3e-8,
                math.pi / 2 + 1e-13, math.pi / 4, -math.pi / 4, 2.0]
    ux, uy = np.cos(ang), np.sin(ang)
    ux[-1], uy[-1] = 0.6, -0.8
    span = n * res_um
    offsets = np.r_[rng.uniform(-0.8 * span, 0.8 * span, k - 2), 0.75 * span, -0.75 * span]
    gx, gy = rng.uniform(-300, 300, k), rng.uniform(-300, 300, k)
    gf = rng.uniform(0.5, 3.0, k)
    args = (gx, gy, gf, ux, uy, offsets, 2.0, 5.0, 1.5, 35.0, res_um, code, 0.4, 1.0, hc_tab, p_tab,
            float(h0.mean()), 50.0, 0.1, slope)
    kern = R._scratch_kernel
    py = getattr(kern, "py_func", kern)
    # the reference: the same kernel with no band, every cell of every row tested (as before the band)
    monkeypatch.setattr(R, "GROOVE_ROW_UM", math.inf)
    want = py(h0.copy(), *args)
    ref = None
    if hasattr(kern, "py_func"):  # compiled now, without the band (numba's exp and pow, as the kernel's)
        import numba

        ref = numba.njit(error_model="numpy")(py)
        ref_h = ref(h0.copy(), *args)
    monkeypatch.setattr(R, "GROOVE_ROW_UM", TOL.groove_row_um)
    assert not np.array_equal(want, h0)  # the grooves cut
    assert np.array_equal(py(h0.copy(), *args), want)
    if ref is not None:
        assert np.array_equal(kern(h0.copy(), *args), ref_h)


def test_removal_map_workspace_gives_the_same_map_again_and_from_two_threads(monkeypatch):
    """The removal map's FFTs into a kept workspace (numpy.fft's out=): the same bits as the transforms that
    make their own arrays, on the next map of the same shape, and from two threads at once."""
    import threading

    import numpy as np

    from finplan.sim import removal as RM

    rng = np.random.default_rng(3)
    k = np.exp(-np.add.outer(np.arange(-6, 7) ** 2, np.arange(-6, 7) ** 2) / 18.0)
    maps = [rng.uniform(0, 1, (21, 700)) for _ in range(4)]
    ks = RM.kernel_spectrum(maps[0].shape, k)
    monkeypatch.setattr(RM, "_NUMPY_FFT_OUT", False)
    want = [RM.convolve_spectrum(m, ks) for m in maps]
    assert np.array_equal(want[0], RM.convolve_same_2d(maps[0], k))  # scipy's rfft2 / irfft2: the same bits
    monkeypatch.setattr(RM, "_NUMPY_FFT_OUT", RM._numpy_fft_out())
    for _ in range(2):  # the second round takes the workspace the first left
        assert all(np.array_equal(RM.convolve_spectrum(m, ks), w) for m, w in zip(maps, want))
    got: dict[int, list] = {}

    def work(i: int) -> None:
        got[i] = [RM.convolve_spectrum(m, ks) for m in maps for _ in range(5)]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(2):
        assert all(np.array_equal(g, want[j // 5]) for j, g in enumerate(got[i]))
    # a float32 map takes numpy's own arrays, as before (single precision throughout)
    m32 = maps[2].astype(np.float32)
    got32 = RM.convolve_spectrum(m32, ks)
    monkeypatch.setattr(RM, "_NUMPY_FFT_OUT", False)
    assert np.array_equal(got32, RM.convolve_spectrum(m32, ks))
    monkeypatch.setattr(RM, "_NUMPY_FFT_OUT", RM._numpy_fft_out())
    # a map too large for the kept workspace is made the same and not kept
    monkeypatch.setattr(RM, "FFT_KEEP_BYTES", 0)
    RM._FFT_SPARE.clear()
    assert np.array_equal(RM.convolve_spectrum(maps[1], ks), want[1])
    assert not RM._FFT_SPARE
