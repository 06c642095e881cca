"""The plan's per-point stages on the die STL: compiled (finplan._fastgeom) against the numpy reference.

    python bench/bench_plan.py [--repeat 3] [--orders 6 9]

Prints, for the STL recipe at two Hilbert orders, the marginal cost per path point (high order less
low order) of the whole plan and of its stages - the toolpath (layout, projection), the time law, the
sampling, the tool frames - with the compiled stages and with the numpy reference (the same bits),
beside the raw ray cast of the same points measured in the same run: trimesh's ``intersects_id``
(the reference of bench_commands.py [2b]) and the bare embree scene, and the plan's own cast of them (the
compiled caster of rays along an axis, geometry.mesh._AxisCaster, with embree for the rays it hands back).
Ratios only; the load is printed.  OPENBLAS_NUM_THREADS=1 unless set, as the console script sets it.
The goal (issue 12): the command's marginal within 3x the raw cast, so the plan's near 2x or less.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
import warnings
from pathlib import Path

# as the console script sets it (finplan.cli): OpenBLAS's idle threads would spin on the CPU the compiled
# stages' helper threads use (a figure of this process, not of the command)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import load  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STL_RECIPE = ROOT / "recipes" / "die-stl-hilbert.yaml"


@contextlib.contextmanager
def numpy_reference():
    """The compiled stages switched off (each module's ``_fg``): the numpy reference runs."""
    from finplan.geometry import mesh
    from finplan.trajectory import spin, timing

    mods = [m for m in (mesh, spin, timing) if hasattr(m, "_fg")]
    saved = [m._fg for m in mods]
    try:
        for m in mods:
            m._fg = None
        yield
    finally:
        for m, s in zip(mods, saved):
            m._fg = s


def best_wall_cpu(fns: dict, repeat: int) -> tuple[dict, dict]:
    """Best wall time and best process CPU time of each function [s], in interleaved rounds after a warm-up
    (CPU time is steadier on a busy machine; with helper threads it counts both)."""
    for fn in fns.values():
        fn()
    wall = {k: float("inf") for k in fns}
    cpu = dict(wall)
    for _ in range(repeat):
        for k, fn in fns.items():
            c, t = time.process_time(), time.perf_counter()
            fn()
            wall[k] = min(wall[k], time.perf_counter() - t)
            cpu[k] = min(cpu[k], time.process_time() - c)
    return wall, cpu


def stage_fns(order: int) -> tuple[dict, int, object]:
    """The stage functions of the STL recipe's plan at ``order`` (inputs made once), and its point count."""
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.toolpaths import generate_toolpath
    from finplan.trajectory.build import _sample, motion_for, time_toolpath
    from finplan.trajectory.spin import spin_frames

    r = load_recipe(STL_RECIPE, [f"path.order={order}"])
    p = plan(r)
    motion = motion_for(r)
    tp = p.toolpath
    timing = time_toolpath(tp, motion)
    dwell = np.zeros(max(tp.n_moves - 1, 0))
    smp = _sample(tp, motion, timing, dwell)
    fns = {"plan": lambda: plan(r),
           "toolpath": lambda: generate_toolpath(p.surface, r.path, r.tool),
           "time law": lambda: time_toolpath(tp, motion),
           "sampling": lambda: _sample(tp, motion, timing, dwell),
           "frames": lambda: spin_frames(smp["pts"], smp["nrm"], smp["brk"], r.path.spin, r.path.spin_ref)}
    return fns, tp.n, p


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--orders", type=int, nargs=2, default=(6, 9))
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from finplan.trajectory.heap import keep_freed_memory
    from finplan.trajectory.spin import HAVE_COMPILED

    keep_freed_memory()
    lo, hi = args.orders
    f_lo, n_lo, _ = stage_fns(lo)
    f_hi, n_hi, p_hi = stage_fns(hi)
    surf = p_hi.surface
    xy = p_hi.toolpath.points_mm[:, :2]
    top = surf.bounds_mm[1][2]
    origins = np.column_stack([xy, np.full(len(xy), top + 1.0)])
    dirs = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    ray = surf.mesh.ray
    scene = surf._own_embree() if hasattr(surf, "_own_embree") else None
    fns = {"ray": lambda: ray.intersects_id(origins, dirs, multiple_hits=False, return_locations=False)}
    if scene is not None:
        sc = ((origins - scene.origin) * scene.scale).astype(np.float32)
        d32 = dirs.astype(np.float32)
        fns["embree"] = lambda: scene.scene.run(sc, d32)
    caster = surf._caster(scene, np.array([0.0, 0.0, -1.0])) if scene is not None else None
    if caster is not None:  # the compiled caster (mesh._AxisCaster), with embree for the rays it hands back
        fns["caster"] = lambda: surf._first_hits(origins, np.array([0.0, 0.0, -1.0]))
        fns["grid"] = lambda: type(caster)(surf._vertices, surf._faces, scene.origin, scene.scale, 2, -1.0)
    for k in f_hi:
        fns[f"{k}@hi"] = f_hi[k]
        fns[f"{k}@lo"] = f_lo[k]
    print(f"bench_plan: the die STL recipe, Hilbert order {hi} ({n_hi:,} path points) less order {lo} "
          f"({n_lo:,}); compiled stages built: {HAVE_COMPILED}; {load()}")
    c0 = time.process_time()
    fast, fast_cpu = best_wall_cpu(fns, args.repeat)
    with numpy_reference():
        ref, ref_cpu = best_wall_cpu({k: v for k, v in fns.items() if "@" in k}, args.repeat)
    cpu = time.process_time() - c0
    dn = n_hi - n_lo
    for label, f, r in (("wall", fast, ref), ("CPU", fast_cpu, ref_cpu)):
        per_ray = f["ray"] / len(xy)
        print(f"  [{label} time] raw ray cast of the {len(xy):,} points: intersects_id {per_ray * 1e6:.3f} us a point"
              + (f", the bare embree scene {f['embree'] / len(xy) * 1e6:.3f} us a point" if "embree" in f else ""))
        if "caster" in f:
            surf._first_hits(origins, np.array([0.0, 0.0, -1.0]))
            n, unsure = surf._cast_stats
            print(f"  the plan's cast (the compiled caster, {unsure / n:.2%} of the rays handed back to embree) "
                  f"{f['caster'] / len(xy) * 1e6:.3f} us a point = {f['caster'] / f['embree']:.2f}x the bare embree "
                  f"scene; its grid, built once per surface and direction, {f['grid'] * 1e3:.1f} ms")
        print(f"  {'stage':10s} {'compiled':>22s} {'numpy reference':>22s}   marginal per point, x the raw cast "
              f"(intersects_id)")
        for k in f_hi:
            mf = (f[f"{k}@hi"] - f[f"{k}@lo"]) / dn
            mr = (r[f"{k}@hi"] - r[f"{k}@lo"]) / dn
            print(f"  {k:10s} {mf * 1e6:8.3f} us = {mf / per_ray:5.2f}x {mr * 1e6:10.3f} us = {mr / per_ray:5.2f}x   "
                  f"(order {hi}: {f[f'{k}@hi']:.4f} s vs {r[f'{k}@hi']:.4f} s; "
                  f"{mr / mf if mf > 0 else float('inf'):.1f}x faster)")
        plan_per = (f["plan@hi"] - f["plan@lo"]) / dn
        print(f"  the plan's marginal: {plan_per * 1e6:.3f} us a point = {plan_per / per_ray:.2f}x the raw cast "
              f"(target about 0.35 us, so that the command can reach 3x)")
    print(f"  CPU time of the timed rounds {cpu:.2f} s; {load()}")


if __name__ == "__main__":
    main()
