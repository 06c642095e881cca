"""Issue 12, fifth pass: the fixed costs cut from ``path generate`` keep every answer.

* ``finplan.doe`` loads its submodules on first use (a recipe load needs only ``doe.spec``);
* ``np.unique`` replaced where the plan called it (its import of numpy.ma) by a sort-and-compare with
  the same bits;
* the limits gate's finiteness check answers the usual case by one sum per quantity;
* the command imports none of what it does not use.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_doe_names_resolve_lazily():
    code = ("import sys, finplan.recipe; import finplan.doe as d; "
            "print(sorted(m for m in sys.modules if m.startswith('finplan.doe')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['finplan.doe', 'finplan.doe.spec']"
    import finplan.doe as doe
    from finplan.doe import analysis, arrays, design, snr, spec

    mods = {"analysis": analysis, "arrays": arrays, "design": design, "snr": snr, "spec": spec}
    for name in doe.__all__:
        assert getattr(doe, name) is getattr(mods[doe._WHERE[name]], name)
        assert name in dir(doe)
    with pytest.raises(AttributeError):
        doe.no_such_name  # noqa: B018


def test_sorted_unique_is_np_unique_bit_for_bit():
    from finplan.trajectory.build import _sorted_unique

    rng = np.random.default_rng(12)
    for trial in range(4000):
        n = int(rng.integers(0, 60))
        a = np.round(rng.normal(size=n) * rng.choice([1e-3, 1, 10, 1e6]), int(rng.integers(0, 4)))
        if n and trial % 5 == 0:
            a[rng.integers(0, n, 3)] = 0.0
        if n and trial % 7 == 0:
            a[rng.integers(0, n, 2)] = -0.0
        if n and trial % 11 == 0:
            a[rng.integers(0, n)] = np.nan
        if n and trial % 13 == 0:
            a[rng.integers(0, n)] = -np.inf
        want = np.unique(a.copy())
        got = _sorted_unique(a.copy())
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes(), a


def test_every_is_np_unique_of_the_rounded_spread():
    from finplan.toolpaths.spacing import _every

    for n in range(0, 400, 3):
        for most in (0, 1, 2, 3, 7, 33, 64, 129, 1000):
            want = np.unique(np.round(np.linspace(0, n - 1, min(n, most))).astype(np.int64))
            got = _every(n, most)
            assert got.dtype == want.dtype and np.array_equal(got, want), (n, most)


def _old_check_finite(traj):
    """The finiteness check as it was: the reference of the one-sum answer."""
    from finplan.limits import FINITE_KEY, LimitViolation

    out = []
    n = traj.n
    if n == 0:
        return out
    t = np.asarray(traj.t_s, float)
    p = np.asarray(traj.points_mm, float).reshape(n, -1)
    for quantity, values in (("position", p), ("orientation", traj.quats_wxyz), ("time", t),
                             ("feed", traj.feed_mm_s)):
        bad = ~np.isfinite(np.asarray(values, float).reshape(n, -1)).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            out.append(LimitViolation(quantity, float("nan"), float("nan"), "", FINITE_KEY, i,
                                      tuple(float(c) for c in p[i, :3]), float(t[i]), int(bad.sum()),
                                      text="not finite (NaN or infinite)"))
    return out


@pytest.fixture(scope="module")
def small_trajectory():
    from finplan.planning import plan
    from finplan.recipe import load_recipe

    return plan(load_recipe(ROOT / "recipes" / "die-hilbert4.yaml")).trajectory


def _same(a, b):
    def key(v):
        return (v.quantity, v.key, v.index, v.count, v.text, np.array(v.point_mm).tobytes(),
                np.float64(v.t_s).tobytes())
    return [key(v) for v in a] == [key(v) for v in b]


def test_check_finite_finds_what_the_old_check_found(small_trajectory):
    from finplan.limits import check_finite

    tr = small_trajectory
    assert check_finite(tr) == [] == _old_check_finite(tr)
    rng = np.random.default_rng(3)
    n = tr.n
    cases = []
    for field in ("points_mm", "quats_wxyz", "t_s", "feed_mm_s"):
        for bad in (np.nan, np.inf, -np.inf):
            arr = np.array(getattr(tr, field), copy=True)
            idx = rng.integers(0, n, 3)
            if arr.ndim == 2:
                arr[idx, rng.integers(0, arr.shape[1], 3)] = bad
            else:
                arr[idx] = bad
            cases.append(replace(tr, **{field: arr}))
    both = np.array(tr.points_mm, copy=True)
    both[5, 0], both[9, 1] = np.inf, -np.inf  # +inf and -inf: their sum is NaN
    cases.append(replace(tr, points_mm=both))
    for case in cases:
        got, want = check_finite(case), _old_check_finite(case)
        assert got and _same(got, want)


def test_check_finite_an_overflowing_sum_is_no_violation(small_trajectory):
    from finplan.limits import check_finite

    feed = np.full(small_trajectory.n, 1.7e308)  # finite, but its sum overflows to inf
    case = replace(small_trajectory, feed_mm_s=feed)
    with np.errstate(over="ignore"):
        assert np.isinf(np.add.reduce(feed))
    assert check_finite(case) == [] == _old_check_finite(case)


def test_the_command_imports_only_what_it_uses(tmp_path):
    code = (
        "import sys\n"
        "sys.argv = ['finplan', 'path', 'generate', sys.argv[1], '--set', 'path.order=3', '-o', sys.argv[2]]\n"
        "from finplan.cli import main\n"
        "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print(sorted(m for m in ('numpy.ma', 'geomdl', 'geomdl.exchange', 'finplan.doe.analysis',\n"
        "                         'finplan.doe.design', 'pyarrow', 'pandas', 'scipy', 'numba')\n"
        "             if m in sys.modules))\n")
    env = {k: v for k, v in os.environ.items() if k != "FINPLAN_CHECK_GEOMDL"}
    out = subprocess.run([sys.executable, "-c", code, str(ROOT / "recipes" / "die-hilbert5.yaml"),
                          str(tmp_path / "o3.parquet")], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
    assert (tmp_path / "o3.parquet").stat().st_size > 0


POPULATE = r'''
import os, resource, sys, time
import numpy as np
from finplan.trajectory import heap
assert heap.populate_ahead(64 << 20) is None  # not before keep_freed_memory
heap.keep_freed_memory()
h = heap.populate_ahead(64 << 20)
if h is None:
    print("none"); sys.exit(0)
end = time.monotonic() + 60
while not h.done and time.monotonic() < end and h._thread.is_alive():
    time.sleep(0.01)
h.stop()
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
a = np.ones((48 << 20) // 8)  # 48 MB from the heap's top, which the helper made present
f1 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
print(h.done, f1 - f0, a.nbytes // os.sysconf("SC_PAGE_SIZE"))
'''


def test_populate_ahead_makes_the_heap_present():
    """The helper thread's pages are the ones the next large array gets: it faults almost none in."""
    env = {k: v for k, v in os.environ.items() if k not in ("FINPLAN_HEAP_POPULATE", "FINPLAN_SIM_THREADS")}
    out = subprocess.run([sys.executable, "-c", POPULATE], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    words = out.stdout.split()
    if words == ["none"]:
        pytest.skip("no helper thread or no glibc here")
    done, faults, pages = words[0] == "True", int(words[1]), int(words[2])
    if not done:
        pytest.skip("MADV_POPULATE_WRITE is not supported by this kernel")
    assert faults < pages // 10, (faults, pages)
    off = subprocess.run([sys.executable, "-c", POPULATE], capture_output=True, text=True, timeout=120,
                         env={**env, "FINPLAN_HEAP_POPULATE": "0"})
    assert off.returncode == 0 and off.stdout.split() == ["none"], off.stdout + off.stderr


def test_six_decimals_fast_path_equals_python_formatting():
    """The d = 6 digits (put_scaled6: the integer part below 10^4 written in place, the six decimals in
    32-bit pairs) against Python's '%.6f' around every digit-count boundary and at random."""
    from finplan.program.fixedfmt import HAVE_COMPILED, compiled_rows

    if not HAVE_COMPILED:
        pytest.skip("finplan._fastfmt was not built")
    rng = np.random.default_rng(6)
    edges = np.array([0, 1, 9, 10, 99, 100, 999, 1000, 9999, 10000, 99999, 100000, 10 ** 6, 10 ** 9, 4503599627],
                     dtype=float)
    x = np.concatenate([
        edges, -edges, edges - 5e-7, edges + 5e-7, edges - 4.999e-7, edges - 1e-6, edges + 1e-6,
        np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf),
        rng.uniform(-20000, 20000, 20000), rng.uniform(-1, 1, 5000) * 10.0 ** rng.integers(0, 9, 5000),
        np.round(rng.uniform(-12000, 12000, 5000), 6), np.arange(-10001, 10002) + 0.9999995,
    ])
    want = "".join(f"{v:.6f}\n" if v == v else "\n" for v in x.tolist()).encode("ascii")
    for threads in (1, 2):
        assert b"".join(compiled_rows([(x, 6)], threads=threads)) == want


def test_robots_load_the_arms_on_first_use():
    code = ("import sys, finplan.recipe, finplan.robots as r; before = 'finplan.robots.ur' in sys.modules; "
            "arm = r.ARMS['ur5e'](); from finplan.robots import ur10, UrArm; "
            "print(before, arm.name, ur10().name, isinstance(arm, UrArm), sorted(r.ARMS))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "ur5e", "ur10", "True", "['ur10',", "'ur5e']"]


PLAN_HASH = r'''
import hashlib, sys
from finplan.trajectory import heap
heap.keep_freed_memory()
started = []
init = heap.HeapPopulate.__init__
def counted(self, *a):
    started.append(a[2] - a[1])
    init(self, *a)
heap.HeapPopulate.__init__ = counted
from finplan.planning import plan
from finplan.recipe import load_recipe
p = plan(load_recipe(sys.argv[1], ["path.order=" + sys.argv[2]]))
tr, tp = p.trajectory, p.toolpath
h = hashlib.sha256()
for a in (tr.t_s, tr.points_mm, tr.quats_wxyz, tr.feed_mm_s, tr.normals, tr.s_mm, tr.accel_mm_s2, tr.segment,
          tp.points_mm, tp.normals):
    h.update(a.tobytes())
print(tr.n, h.hexdigest(), len(started))
'''


@pytest.mark.parametrize("recipe, order, helpers", [
    ("die-hilbert5.yaml", 6, 1),      # resampled at 100 Hz: 92,843 samples, 36 MB for the trajectory
    ("die-stl-hilbert.yaml", 9, 2),   # at its own points: 39 MB for the toolpath, 58 MB for the trajectory
])
def test_the_plan_is_the_same_with_the_heap_populated(recipe, order, helpers):
    """Planned in fresh processes with the helper thread (it started ``helpers`` times) and without it
    (``FINPLAN_HEAP_POPULATE=0``: none): the same bytes of every array."""
    env = {k: v for k, v in os.environ.items() if k not in ("FINPLAN_HEAP_POPULATE", "FINPLAN_SIM_THREADS")}
    args = [sys.executable, "-c", PLAN_HASH, str(ROOT / "recipes" / recipe), str(order)]
    on = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    off = subprocess.run(args, capture_output=True, text=True, timeout=300, env={**env, "FINPLAN_HEAP_POPULATE": "0"})
    assert on.returncode == 0 and off.returncode == 0, on.stderr + off.stderr
    n_on, hash_on, started_on = on.stdout.split()
    n_off, hash_off, started_off = off.stdout.split()
    assert (n_on, hash_on) == (n_off, hash_off) and int(n_on) > 80_000
    assert int(started_off) == 0
    if len(os.sched_getaffinity(0)) >= 2:  # the helper runs only where a second CPU may be used
        assert int(started_on) == helpers


def test_toolpath_heap_estimate():
    from finplan.planning import HEAP_BYTES_PER_CELL, _toolpath_heap_bytes
    from finplan.recipe import load_recipe

    assert _toolpath_heap_bytes(load_recipe(ROOT / "recipes" / "die-stl-hilbert.yaml", ["path.order=9"])) == \
        4 ** 9 * HEAP_BYTES_PER_CELL
    assert _toolpath_heap_bytes(load_recipe(ROOT / "recipes" / "die-zigzag.yaml")) == 0.0
    # an order the guard refuses gets no helper thread before the refusal
    assert _toolpath_heap_bytes(load_recipe(ROOT / "recipes" / "die-stl-hilbert.yaml", ["path.order=11"])) == 0.0
