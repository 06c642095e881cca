"""What the user waits for: ``finplan`` commands timed end to end, beside the kernels, in one run.

    python bench/bench_commands.py [--repeat N] [--quick]

Every command runs as the user runs it (a subprocess of the ``finplan``
console script, interpreter start-up and imports included), best of N in
interleaved rounds; the references are measured in the same run and every
figure is printed as a ratio, with the machine's load (``os.getloadavg()``)
before and after.

1. ``finplan path generate recipes/die-hilbert5.yaml --set path.order=8 -o X.<csv|parquet|json|ngc>``
   against the plan alone and against a bare ``numpy.savetxt`` /
   ``pyarrow.parquet.write_table`` of the same arrays.  Goals: CSV within 1.5x
   of the plan alone, Parquet within 1.2x.  "The plan alone" is the plan the
   command does, in the command's conditions: the first ``plan(recipe)`` of a
   fresh process that has set its heap as the command does
   (:func:`finplan.trajectory.heap.keep_freed_memory`), timed inside that
   process (start-up, imports and the recipe's loading left out: they are the
   command's fixed costs), with one BLAS thread as the console script sets.
   The first plan of a process pays the page faults of its arrays' first use
   (a helper thread takes most of them on a resampled path:
   :func:`finplan.trajectory.heap.populate_ahead`), which a second ``plan()``
   in a warm process does not;
   the warm in-process plan is printed beside it, with the ratios to it.
2. The marginal cost per path point of the command (order 8 less order 5,
   over the points added) against geomdl's evaluation of one point and normal
   (goal: at least 60x geomdl's speed), and on the STL recipe
   (``recipes/die-stl-hilbert.yaml``, order 9 less order 6: its order-8
   command takes about 1.5 s, of which the 63,000 added points are only 0.2 s,
   within the noise of a loaded machine) against the raw embree ray cast of the
   same points (goal: within 3x).  The difference of two sizes removes every
   fixed cost (start-up, imports, the mesh load) from the marginal.
3. Start-up: ``finplan --version`` against ``python -c "import typer"``
   (goal: within 1.5x), best of N.
4. The G-code limits check's reader on the order-8 program the command wrote:
   ``program_move_arrays`` (the one reader, ``gcode_read.move_arrays``) against
   the separate array reader it replaced and the block-by-block reader before
   that (both kept in tests/_gcode_old_reader.py, the same results).
5. ``finplan path stats o8.csv`` against reading the file in-process (and pandas' ``read_csv`` of it)
   and the statistics alone.
6. ``finplan path generate recipes/step-die-holed-hilbert.yaml`` with the STEP face read from the face cache
   against read from the part by OCCT (``FINPLAN_NO_CACHE=1``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# the references in the commands' conditions: the console script sets one BLAS thread unless the user set
# it (OpenBLAS's idle threads spin on the CPU the plan's helper threads need); so do the plan alone here
# and in its subprocess, before numpy is imported
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from _timing import best_of_each, geomdl_point_normal_s, hilbert8_uv, load  # noqa: E402

NURBS_RECIPE = ROOT / "recipes" / "die-hilbert5.yaml"
STL_RECIPE = ROOT / "recipes" / "die-stl-hilbert.yaml"
FORMATS = (".csv", ".parquet", ".json", ".ngc")
#: Hilbert orders of the STL marginal (the larger less the smaller)
STL_ORDERS = (9, 6)


def finplan_exe() -> list[str]:
    exe = shutil.which("finplan", path=str(Path(sys.executable).parent)) or shutil.which("finplan")
    return [exe] if exe else [sys.executable, "-m", "finplan"]


#: the commands' environment: as a user's, with Python's bytecode cache on (PYTHONDONTWRITEBYTECODE, set
#: in some sandboxes, would recompile all of finplan's modules at every start: 0.1-0.2 s of each command)
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def run(cmd: list[str]) -> float:
    """Wall time of one subprocess run [s]; a failure stops the benchmark with its stderr."""
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=ENV)
    dt = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}")
    return dt


def cpu_time(fn, children: bool = False) -> float:
    """User + system CPU time of ``fn()`` [s]: of this process, or of the subprocesses it waits for."""
    import resource

    who = resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF
    a = resource.getrusage(who)
    fn()
    b = resource.getrusage(who)
    return (b.ru_utime - a.ru_utime) + (b.ru_stime - a.ru_stime)




def verdict(ok: bool) -> str:
    return "ok" if ok else "MISSED"


#: the plan alone as the command does it: a fresh process, the command's heap setting, the first plan
PLAN_ALONE = r'''
import sys, time, warnings
from finplan.trajectory.heap import keep_freed_memory
keep_freed_memory()
warnings.simplefilter("ignore")
from finplan.planning import plan
from finplan.recipe import load_recipe
r = load_recipe(sys.argv[1], ["path.order=" + sys.argv[2]])
t, c = time.perf_counter(), time.process_time()
plan(r)
print(time.perf_counter() - t, time.process_time() - c)
'''


#: what ``finplan path generate`` imports before its plan: the start-up every command pays
STARTUP_IMPORTS = ("import finplan.cli._apps, finplan.cli.path, finplan.recipe, finplan.planning, "
                   "finplan.program, finplan.trajectory.heap, finplan.fileio")


def plan_alone(recipe: Path, order: int) -> tuple[float, float]:
    """Wall and CPU time [s] of the first ``plan()`` of a fresh process (see :data:`PLAN_ALONE`)."""
    proc = subprocess.run([sys.executable, "-c", PLAN_ALONE, str(recipe), str(order)], capture_output=True,
                          text=True, cwd=ROOT, env=ENV)
    if proc.returncode != 0:
        raise SystemExit(f"the plan alone failed ({proc.returncode}):\n{proc.stderr}")
    wall, cpu = proc.stdout.split()
    return float(wall), float(cpu)


def generate_cmd(recipe: Path, order: int, out: Path) -> list[str]:
    return finplan_exe() + ["path", "generate", str(recipe), "--set", f"path.order={order}", "-o", str(out)]


def bench_writers(tmp: Path, repeat: int) -> dict:
    import warnings

    import pyarrow.parquet as pq

    from finplan.planning import plan
    from finplan.program.poses import parquet_table
    from finplan.recipe import load_recipe

    warnings.simplefilter("ignore")
    r8 = load_recipe(NURBS_RECIPE, ["path.order=8"])
    p8 = plan(r8)
    tr = p8.trajectory
    table = np.column_stack([tr.t_s, tr.points_mm, tr.quats_wxyz, tr.feed_mm_s, tr.normals, tr.s_mm,
                             tr.accel_mm_s2, tr.segment])
    cmds = {ext: generate_cmd(NURBS_RECIPE, 8, tmp / f"o8{ext}") for ext in FORMATS}
    fresh: dict[str, list[float]] = {"wall": [], "cpu": []}

    def fresh_plan() -> None:
        wall, cpu = plan_alone(NURBS_RECIPE, 8)
        fresh["wall"].append(wall)
        fresh["cpu"].append(cpu)

    fns = {"warm": lambda: plan(r8), "plan": fresh_plan}
    fns.update({ext: (lambda c=c: run(c)) for ext, c in cmds.items()})
    fns["o5.csv"] = lambda: run(generate_cmd(NURBS_RECIPE, 5, tmp / "o5.csv"))
    fns["o5.parquet"] = lambda: run(generate_cmd(NURBS_RECIPE, 5, tmp / "o5.parquet"))
    fns["imports"] = lambda: run([sys.executable, "-c", STARTUP_IMPORTS])
    fns["pyarrow"] = lambda: pq.write_table(parquet_table(tr), tmp / "bare.parquet", compression="snappy",
                                            use_dictionary=False)
    t = best_of_each(fns, repeat)
    t["plan"] = min(fresh["wall"])  # the time inside the process, not the subprocess's
    t0 = time.perf_counter()
    np.savetxt(tmp / "bare.csv", table, fmt="%.6f", delimiter=",")
    t["savetxt"] = time.perf_counter() - t0
    print(f"[1] path generate, Hilbert order 8 on the NURBS die: {p8.toolpath.n:,} path points, {tr.n:,} samples "
          f"(best of {repeat}, interleaved)")
    print(f"    the plan alone: the first plan(recipe) of a fresh process {t['plan']:.3f} s; a second plan in a "
          f"warm process {t['warm']:.3f} s")
    for ext in FORMATS:
        size = (tmp / f"o8{ext}").stat().st_size / 1e6
        print(f"    finplan path generate -o o8{ext:8s} {t[ext]:7.3f} s = {t[ext] / t['plan']:5.2f}x the plan  "
              f"({t[ext] / t['warm']:5.2f}x the warm one; {size:,.0f} MB)")
    print(f"    goals: CSV <= 1.5x the plan: {verdict(t['.csv'] / t['plan'] <= 1.5)};  Parquet <= 1.2x: "
          f"{verdict(t['.parquet'] / t['plan'] <= 1.2)}")
    print(f"    bare numpy.savetxt of the same {table.shape[0]:,} x {table.shape[1]} array: {t['savetxt']:.3f} s "
          f"(the CSV command less the plan: {t['.csv'] - t['plan']:.3f} s, start-up and imports included)")
    print(f"    bare pyarrow write_table of the same arrays: {t['pyarrow']:.3f} s "
          f"(the Parquet command less the plan: {t['.parquet'] - t['plan']:.3f} s)")
    print(f"    the command's start-up alone (a python process importing what path generate imports before "
          f"its plan): {t['imports']:.3f} s; so the Parquet command less the plan and the start-up: "
          f"{t['.parquet'] - t['plan'] - t['imports']:.3f} s (the recipe's loading, the write beside the limits "
          f"gate, the fsync, the replacement of the previous file, the exit); CSV: "
          f"{t['.csv'] - t['plan'] - t['imports']:.3f} s")
    cpu_warm = min(cpu_time(lambda: plan(r8)) for _ in range(2))
    cpu_plan = min(fresh["cpu"])
    cpu = {ext: min(cpu_time(lambda c=c: run(c), children=True) for _ in range(2)) for ext, c in cmds.items()}
    print("    in CPU time (user + system, best of 2; less sensitive to the machine's load): the plan "
          f"{cpu_plan:.3f} s (fresh process; warm {cpu_warm:.3f} s); "
          + ", ".join(f"{ext[1:]} {cpu[ext]:.3f} s = {cpu[ext] / cpu_plan:.2f}x ({cpu[ext] / cpu_warm:.2f}x warm)"
                      for ext in FORMATS))
    p5 = plan(load_recipe(NURBS_RECIPE, ["path.order=5"]))
    return {"t": t, "points8": p8.toolpath.n, "points5": p5.toolpath.n, "samples8": tr.n,
            "samples5": p5.trajectory.n, "plan8": p8}


def bench_marginal_nurbs(res: dict, subset: int, repeat: int) -> None:
    per_geomdl = geomdl_point_normal_s(res["plan8"].surface, hilbert8_uv(), subset, max(1, repeat // 2))
    t = res["t"]
    dn = res["points8"] - res["points5"]
    print(f"[2] marginal cost per path point (order 8 less order 5, {dn:,} points) on the NURBS die:")
    print(f"    geomdl point + normal: {per_geomdl * 1e6:.1f} us per point (from {subset:,} points)")
    for ext in (".csv", ".parquet"):
        per = (t[ext] - t[f"o5{ext}"]) / dn
        per_s = (t[ext] - t[f"o5{ext}"]) / (res["samples8"] - res["samples5"])
        print(f"    path generate -o {ext:8s}: {per * 1e6:6.2f} us per path point = {per_geomdl / per:6.1f}x geomdl's "
              f"speed; {per_s * 1e6:5.2f} us per written sample = {per_geomdl / per_s:6.1f}x  "
              f"(goal >= 60x: {verdict(per_geomdl / per_s >= 60)})")


def bench_marginal_stl(tmp: Path, repeat: int) -> None:
    import warnings

    from finplan.planning import plan
    from finplan.recipe import load_recipe

    warnings.simplefilter("ignore")
    hi_order, lo_order = STL_ORDERS
    r8 = load_recipe(STL_RECIPE, [f"path.order={hi_order}"])
    p8 = plan(r8)
    n5 = plan(load_recipe(STL_RECIPE, [f"path.order={lo_order}"])).toolpath.n
    surf = p8.surface
    xy = p8.toolpath.points_mm[:, :2]
    lo, hi = surf.bounds_mm
    origins = np.column_stack([xy, np.full(len(xy), hi[2] + 1.0)])
    dirs = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    ray = surf.mesh.ray
    r5 = load_recipe(STL_RECIPE, [f"path.order={lo_order}"])
    fns = {"ray": lambda: ray.intersects_id(origins, dirs, multiple_hits=False, return_locations=False),
           "plan": lambda: plan(r8), "plan5": lambda: plan(r5)}
    for ext in (".csv", ".parquet"):
        fns[ext] = lambda ext=ext: run(generate_cmd(STL_RECIPE, hi_order, tmp / f"stl8{ext}"))
        fns[f"o5{ext}"] = lambda ext=ext: run(generate_cmd(STL_RECIPE, lo_order, tmp / f"stl5{ext}"))
    t = best_of_each(fns, repeat)
    dn = p8.toolpath.n - n5
    per_ray = t["ray"] / len(xy)
    engine = type(ray).__module__.rsplit(".", 1)[-1]
    print(f"[2b] the same on the {len(surf.mesh.faces):,}-face die STL ({engine}), order {hi_order} less order "
          f"{lo_order} ({dn:,} points added; order {hi_order}: {p8.toolpath.n:,} path points, "
          f"{p8.trajectory.n:,} samples):")
    plan_per = (t["plan"] - t["plan5"]) / dn
    print(f"    raw ray cast of the same points (intersects_id): {per_ray * 1e6:.2f} us per point; "
          f"the plan alone {t['plan']:.3f} s, its own marginal (warm, in this process) {plan_per * 1e6:.2f} us "
          f"per point = {plan_per / per_ray:.1f}x the raw cast")
    for ext in (".csv", ".parquet"):
        per = (t[ext] - t[f"o5{ext}"]) / dn
        print(f"    path generate -o {ext:8s}: {t[ext]:.3f} s, marginal {per * 1e6:6.2f} us per point = "
              f"{per / per_ray:5.1f}x the raw cast  (goal <= 3x: {verdict(per / per_ray <= 3)})")


def bench_gcode_reader(tmp: Path, repeat: int) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from _gcode_old_reader import _program_moves_blocks
    from _gcode_old_reader import program_move_arrays as old_move_arrays

    from finplan.program.gcode import program_move_arrays

    text = (tmp / "o8.ngc").read_text()
    lines = text.splitlines()
    t = best_of_each({"arrays": lambda: program_move_arrays(text), "old": lambda: old_move_arrays(text)}, repeat)
    t.update(best_of_each({"blocks": lambda: _program_moves_blocks(lines)}, 1, warm=False))
    print(f"[4] the G-code check's reader on o8.ngc ({len(lines):,} lines): the one reader (gcode_read.move_arrays) "
          f"{t['arrays']:.3f} s = {t['arrays'] / t['old']:.2f}x the separate reader it replaced "
          f"({t['old']:.3f} s, tests/_gcode_old_reader.py; goal <= 1.0x within noise), block by block "
          f"{t['blocks']:.3f} s = {t['blocks'] / t['arrays']:.1f}x slower")


def bench_stats_of_a_file(tmp: Path, repeat: int) -> None:
    """``finplan path stats o8.csv``: the command against reading the file in this process (the compiled
    reader, and pandas' ``read_csv`` of the same text) and the statistics alone."""
    import io
    import warnings

    import pandas as pd

    from finplan.fileio import read_text
    from finplan.metrics import path_stats
    from finplan.program import read_trajectory

    warnings.simplefilter("ignore")
    csv = tmp / "o8.csv"
    tr = read_trajectory(csv)
    fns = {"cmd": lambda: run(finplan_exe() + ["path", "stats", str(csv)]),
           "read": lambda: read_trajectory(csv),
           "pandas": lambda: pd.read_csv(io.StringIO(read_text(csv))),
           "stats": lambda: path_stats(tr, None, None, None)}
    t = best_of_each(fns, repeat)
    print(f"[5] finplan path stats o8.csv ({csv.stat().st_size / 1e6:.0f} MB): {t['cmd']:.3f} s; in this process "
          f"read_trajectory {t['read']:.3f} s (pandas' read_csv of the same text alone {t['pandas']:.3f} s = "
          f"{t['pandas'] / t['read']:.1f}x), the statistics {t['stats']:.3f} s; the command less both "
          f"{t['cmd'] - t['read'] - t['stats']:.3f} s (start-up and imports)")


STEP_RECIPE = ROOT / "recipes" / "step-die-holed-hilbert.yaml"


def bench_step_face(tmp: Path, repeat: int) -> None:
    """``finplan path generate`` on the shipped STEP face with its face read from the cache against read from
    the part by OCCT (``FINPLAN_NO_CACHE=1``: the import of the bindings and the reading), in one run; the
    cache is the run's own (``XDG_CACHE_HOME`` in the temporary folder), filled by the warm-up run."""
    try:
        import OCP  # noqa: F401
    except ImportError:
        print("[6] STEP face: OCCT's bindings not installed, left out")
        return
    env_cache = dict(ENV, XDG_CACHE_HOME=str(tmp / "xdg"))
    env_none = dict(env_cache, FINPLAN_NO_CACHE="1")
    cmd = finplan_exe() + ["path", "generate", str(STEP_RECIPE), "-o", str(tmp / "step.csv")]

    def go(env: dict) -> None:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}")

    t = best_of_each({"cached": lambda: go(env_cache), "occt": lambda: go(env_none)}, repeat)
    print(f"[6] path generate on the STEP face ({STEP_RECIPE.name}): face from the cache {t['cached']:.3f} s, "
          f"read by OCCT {t['occt']:.3f} s = {t['occt'] / t['cached']:.2f}x")


def bench_startup(repeat: int) -> None:
    reps = max(10, 3 * repeat)
    t = best_of_each({"typer": lambda: run([sys.executable, "-c", "import typer"]),
                      "finplan": lambda: run(finplan_exe() + ["--version"])}, reps)
    print(f"[3] start-up (best of {reps}): python -c 'import typer' {t['typer'] * 1e3:.0f} ms, finplan --version "
          f"{t['finplan'] * 1e3:.0f} ms = {t['finplan'] / t['typer']:.2f}x  (goal <= 1.5x: "
          f"{verdict(t['finplan'] / t['typer'] <= 1.5)})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per measurement (default 3)")
    ap.add_argument("--quick", action="store_true", help="a smaller geomdl subset")
    args = ap.parse_args()
    repeat = max(1, args.repeat)
    print(f"machine: {load()} (before)")
    with tempfile.TemporaryDirectory() as tmp:
        res = bench_writers(Path(tmp), repeat)
        bench_marginal_nurbs(res, 512 if args.quick else 2048, repeat)
        bench_marginal_stl(Path(tmp), repeat)
        bench_gcode_reader(Path(tmp), repeat)
        bench_stats_of_a_file(Path(tmp), repeat)
        bench_step_face(Path(tmp), repeat)
    bench_startup(repeat)
    print(f"machine: {load()} (after)")


if __name__ == "__main__":
    main()
