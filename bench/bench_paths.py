"""Toolpath planning speed, as ratios against references measured in the same run.

    python bench/bench_paths.py [--quick] [--repeat N]

1. Hilbert order 8 (65,536 cells) with frames and timing on the NURBS die:
   finplan's planning time, and geomdl evaluating the same points and normals
   (timed on an evenly spread subset and scaled per point: geomdl needs ~10 s
   for all of them).  Targets: under 1 s, at least 20x faster than geomdl.
2. The same path on a ~200,000-face STL of the die against the raw trimesh ray
   cast (``intersects_location``, embreex when installed) of the same points,
   the path's own (x, y); both warm, best of N in interleaved rounds.
   Target: within 2x.
3. Cost per 1,000 points at orders 6, 7 and 8 (linear growth).
4. The order-8 trajectory build with ``motion.corner: blend`` (junction speeds,
   forward/backward passes, per-move phases), trapezoid and jerk profiles,
   beside ``corner: stop``.  Target: the whole blended plan under 1 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import _timing  # noqa: E402
from finplan.geometry import load_surface  # noqa: E402
from finplan.recipe import recipe_from_dict  # noqa: E402
from finplan.toolpaths import generate_toolpath  # noqa: E402
from finplan.trajectory.build import build_trajectory  # noqa: E402


#: timed runs of each measurement (best of): the machine may be shared and noisy
REPEAT = 7


def best_of(fn, repeat: int | None = None) -> float:
    """Best wall time of ``repeat`` runs of ``fn`` after one untimed warm-up run [s]."""
    return best_of_each({"fn": fn}, repeat)["fn"]


def best_of_each(fns: dict, repeat: int | None = None) -> dict:
    """Best wall time of each function [s], interleaved rounds after one warm-up run each (REPEAT rounds)."""
    return _timing.best_of_each(fns, repeat or REPEAT)


def plan_once(surface, recipe):
    tp = generate_toolpath(surface, recipe.path, recipe.tool)
    return tp, build_trajectory(tp, recipe.tool, recipe.motion)


def die_recipe(order: int, surface: str = "surfaces/die.json", **path):
    return recipe_from_dict({"surface": str(ROOT / surface), "tool": {"contact_angle_deg": 10},
                             "path": {"pattern": "hilbert", "order": order, **path},
                             "motion": {"profile": "jerk"}}, ROOT)


def bench_nurbs(subset: int) -> None:
    die = load_surface(ROOT / "surfaces/die.json")
    r = die_recipe(8)
    plan_once(die, r)  # warm up (imports, caches)
    tp, tr = plan_once(die, r)
    t_plan = best_of(lambda: plan_once(die, r))
    # geomdl on the same (u, v): the cell centres of the path; best of 3 like finplan's best of N (one
    # slow run on a busy machine would flatter the ratio)
    uv = _timing.hilbert8_uv()
    t_geomdl = _timing.geomdl_point_normal_s(die, uv, subset, 3, warm=True) * len(uv)
    # same numbers?
    g = die.to_geomdl()
    pick = np.linspace(0, len(uv) - 1, subset).astype(int)
    gu, gv = die.to_geomdl_params(uv[pick, 0], uv[pick, 1])
    ref = np.array([g.evaluate_single((a, b)) for a, b in zip(gu[:50].tolist(), gv[:50].tolist())])
    mine = die.evaluate(uv[pick[:50], 0], uv[pick[:50], 1]).points_mm
    print(f"[1] Hilbert order 8 on the NURBS die: {tp.n:,} points, {tr.n:,} samples, {tp.n_moves:,} moves")
    print(f"    finplan plan (pattern + frames + timing): {t_plan:.3f} s  (target < 1 s: "
          f"{'ok' if t_plan < 1 else 'MISSED'})")
    print(f"    geomdl points+normals, same {len(uv):,} (u, v) (from {subset:,}, scaled): {t_geomdl:.2f} s")
    print(f"    ratio geomdl / finplan: {t_geomdl / t_plan:.1f}x  (target >= 20x: "
          f"{'ok' if t_geomdl / t_plan >= 20 else 'MISSED'});  max |finplan - geomdl| = "
          f"{np.abs(mine - ref).max():.2e} mm")


def die_mesh(n: int):
    import trimesh

    die = load_surface(ROOT / "surfaces/die.json")
    p = die.grid(n, n).points_mm.reshape(-1, 3)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return trimesh.Trimesh(p, faces, process=False)


def bench_mesh() -> None:
    mesh = die_mesh(317)  # 2 * 316^2 = 199,712 faces
    with tempfile.TemporaryDirectory() as tmp:
        stl = Path(tmp) / "die-200k.stl"
        mesh.export(stl)
        surf = load_surface(stl)
        r = die_recipe(8, str(stl))
        rf = die_recipe(8, str(stl), normal="face")
        tp, tr = plan_once(surf, r)
        # the raw ray cast of the same points: the path's own (x, y), from above the mesh
        lo, hi = surf.bounds_mm
        xy = tp.points_mm[:, :2]
        origins = np.column_stack([xy, np.full(len(xy), hi[2] + 1.0)])
        dirs = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
        ray = surf.mesh.ray

        def cast():
            return ray.intersects_location(origins, dirs, multiple_hits=False)

        def cast_ids():
            return ray.intersects_id(origins, dirs, multiple_hits=False, return_locations=False)

        loc, idx_ray, _ = cast()
        t = best_of_each({"ray": cast, "ids": cast_ids,
                          "path": lambda: generate_toolpath(surf, r.path, r.tool),
                          "face": lambda: generate_toolpath(surf, rf.path, rf.tool),
                          "plan": lambda: plan_once(surf, r),
                          "build": lambda: build_trajectory(tp, r.tool, r.motion)})
        t_ray, t_path, t_face, t_plan = t["ray"], t["path"], t["face"], t["plan"]
        engine = type(ray).__module__.rsplit(".", 1)[-1]
        same = np.abs(loc[np.argsort(idx_ray)] - tp.points_mm).max() if len(idx_ray) == tp.n else float("nan")
        print(f"[2] Hilbert order 8 on a {len(surf.mesh.faces):,}-face STL ({engine}): {tp.n:,} points "
              f"(best of {REPEAT}, interleaved)")
        print(f"    raw trimesh ray cast of the same {len(xy):,} points (intersects_location): {t_ray:.3f} s  "
              f"(its hits vs the path's points: max |diff| = {same:.1e} mm)")
        print(f"    finplan path on the mesh (pattern, ray hits, vertex normals): {t_path:.3f} s = "
              f"{t_path / t_ray:.2f}x the raw cast  (target <= 2x: {'ok' if t_path / t_ray <= 2 else 'MISSED'})")
        print(f"    the same with face normals (path.normal: face): {t_face:.3f} s = {t_face / t_ray:.2f}x")
        print(f"    finplan whole plan (+ timing and frames): {t_plan:.3f} s = {t_plan / t_ray:.2f}x the raw cast  "
              f"(target <= 2x: {'ok' if t_plan / t_ray <= 2 else 'MISSED'})")
        print(f"    of which the trajectory (time law of {tp.n_moves:,} moves, {tr.n:,} samples timed and oriented; "
              f"build_trajectory alone): {t['build']:.3f} s = {t['build'] / t_ray:.2f}x the raw cast")
        print(f"    (the triangle query alone, intersects_id without locations: {t['ids']:.3f} s; "
              f"the path is {t_path / t['ids']:.2f}x that)")


def bench_scaling() -> None:
    die = load_surface(ROOT / "surfaces/die.json")
    print("[3] cost per 1,000 points on the NURBS die (pattern + frames + timing):")
    for order in (6, 7, 8):
        r = die_recipe(order)
        tp, tr = plan_once(die, r)
        t = best_of(lambda: plan_once(die, r))
        print(f"    order {order}: {tr.n:>7,} samples  {t * 1e3:8.1f} ms  {t / tr.n * 1e6:6.2f} ms per 1,000 points")


def bench_blend() -> None:
    import dataclasses

    die = load_surface(ROOT / "surfaces/die.json")
    r = die_recipe(8)
    tp = generate_toolpath(die, r.path, r.tool)
    print(f"[4] Hilbert order 8, corner: blend ({tp.n_moves:,} moves; build_trajectory alone, best of {REPEAT}):")
    for profile in ("trapezoid", "jerk"):
        blend = dataclasses.replace(r.motion, profile=profile, corner="blend")
        stop = dataclasses.replace(blend, corner="stop")
        t = best_of_each({"blend": lambda: build_trajectory(tp, r.tool, blend),
                          "stop": lambda: build_trajectory(tp, r.tool, stop),
                          "plan": lambda: build_trajectory(generate_toolpath(die, r.path, r.tool), r.tool, blend)})
        print(f"    {profile:9s}: blend {t['blend']:.3f} s  (stop {t['stop']:.3f} s);  whole plan with blend "
              f"{t['plan']:.3f} s  (target < 1 s: {'ok' if t['plan'] < 1 else 'MISSED'})")


def main() -> None:
    global REPEAT
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller geomdl subset")
    ap.add_argument("--repeat", type=int, default=REPEAT, help=f"timed runs per measurement (default {REPEAT})")
    args = ap.parse_args()
    REPEAT = max(1, args.repeat)
    bench_nurbs(1024 if args.quick else 4096)
    bench_mesh()
    bench_scaling()
    bench_blend()


if __name__ == "__main__":
    main()
