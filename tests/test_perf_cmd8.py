"""Issue 12, eighth pass: what a simulating process pays before its first step.

* finplan's kernels are loaded from numba's cache without numba's registry refresh
  (:mod:`finplan.jitload`): the same results as numba's own load, numba's registries left unimported, a
  later compilation in the same process still complete, and other code's cached functions loaded by numba
  itself.
"""

from __future__ import annotations

import json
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


def _run(code: str, *args: str, lean: str | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "FINPLAN_JIT_LEAN_LOAD"}
    if lean is not None:
        env["FINPLAN_JIT_LEAN_LOAD"] = lean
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


def test_a_compilation_after_lean_loads_is_complete():
    code = r"""
import json, sys
import numpy as np
import numba
from finplan.sim import reduce as R
x = np.arange(1.0, 1001.0)
got = float(R.tail_mean(x, 800))          # a finplan kernel, loaded from the cache
assert "numba.np.arraymath" not in sys.modules

@numba.njit
def fresh(a):                             # needs numba's array-math registry: compiled now
    return np.sum(np.sort(a)[::-1][:3])

print(json.dumps({"tail": got, "fresh": float(fresh(x))}))
"""
    _run(code)  # warm the cache
    out = _run(code)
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
