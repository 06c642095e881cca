"""Campaign speed: the seed 000 L18 on the sim backend, and what the store and the executors cost per run.

    python bench/bench_campaign.py            # about a minute on 2 cores

Prints
* runs per second of ``taguchi run recipes/grinding-l18.yaml`` for ``--jobs 1`` and ``--jobs 2``
  (and the speed-up of 2 against 1, measured in the same run): in this process (``run_campaign``, both
  forked from a fork server started before either), and from the command line (the user's wait: start-up,
  checks, the pool's start and all);
* the mean wall time of one run itself (plan + sim + run files), measured inside the worker;
* the overhead per run of the store (SQLite WAL, two durable commits per run) and of the executors
  (inline, local process pool, Dask LocalCluster), measured with a null backend so that nothing
  else is in the way; as a ratio to the run itself.
"""

from __future__ import annotations

import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from finplan.backends.base import Capabilities, RunOptions, RunResult  # noqa: E402
from finplan.planning import Plan  # noqa: E402


class NullBackend:
    """Answers at once: what is left of a campaign's time is overhead."""

    name = "null"
    version = "0"
    capabilities = Capabilities(simulate=True)

    def run(self, plan: Plan, options: RunOptions) -> RunResult:
        return RunResult(summary={"ra_um": 1.0 + plan.recipe.tool.diameter_mm * 1e-3, "duration_s": 0.0})


def null_plan(recipe) -> Plan:
    import numpy as np

    from finplan.trajectory.model import Trajectory

    n = 8
    t = np.linspace(0, 1, n)
    traj = Trajectory.from_arrays(t, np.column_stack([t, t * 0, t * 0]), np.tile([1.0, 0, 0, 0], (n, 1)),
                                  np.full(n, 1.0), np.tile([0, 0, 1.0], (n, 1)), accel_mm_s2=np.zeros(n))
    return Plan(recipe, None, None, traj)


def campaign(recipe, folder: Path, backend, **kw):
    from finplan.campaign.runner import run_campaign

    t0 = time.perf_counter()
    res = run_campaign(recipe, folder, backend, restart=True, **kw)
    wall = time.perf_counter() - t0
    assert res.counts == {"done": len(res.runs)}, res.counts
    walls = [r.wall_s for r in res.runs]
    return wall, walls, res


def main() -> None:
    from finplan.recipe import load_recipe

    recipe = load_recipe(ROOT / "recipes" / "grinding-l18.yaml")
    tmp = Path(tempfile.mkdtemp(prefix="finplan-bench-"))
    import os

    print(f"L18 of recipes/grinding-l18.yaml on the sim backend (18 runs); load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} cores (goal: >= 3 runs/s with --jobs 2 on an idle machine, 2x from 1 to 2 jobs)")
    # warm-up: numba's cached kernels loaded, surface parsed once in this process, and the local pool's fork
    # server started (it outlives a campaign: without this the first local campaign alone would pay its start)
    campaign(recipe, tmp / "warm", "sim", jobs=1, executor="inline", keep_run_files=False)
    campaign(recipe, tmp / "warm2", "sim", jobs=2, keep_run_files=False)
    rates = {}
    run_means = {}
    best: dict[int, tuple[float, list[float]]] = {}
    for round_ in range(2):  # interleaved, best of two each
        for jobs in (1, 2):
            wall, walls, res = campaign(recipe, tmp / f"sim{jobs}", "sim", jobs=jobs)
            if jobs not in best or wall < best[jobs][0]:
                best[jobs] = (wall, walls)
    for jobs, (wall, walls) in best.items():
        rates[jobs] = len(walls) / wall
        run_means[jobs] = statistics.mean(walls)
        print(f"  in this process, --jobs {jobs}: {wall:6.2f} s, {rates[jobs]:5.2f} runs/s "
              f"(one run: mean {statistics.mean(walls):.3f} s, max {max(walls):.3f} s)")
    print(f"  speed-up of --jobs 2 over --jobs 1: {rates[2] / rates[1]:.2f}x (both forked from a running fork server)")
    cli = cli_rates(tmp)
    print(f"  from the command line (finplan taguchi run ... --restart, start-up, checks, pool and all; best of 2, "
          f"interleaved): --jobs 1 {cli[1]:.2f} s = {18 / cli[1]:.2f} runs/s, --jobs 2 {cli[2]:.2f} s = "
          f"{18 / cli[2]:.2f} runs/s: {cli[1] / cli[2]:.2f}x")
    one, two = machine_scaling()
    print(f"  the machine's own: a compiled loop in two processes at once runs at {one / two * 2:.2f}x the "
          f"throughput of one ({one:.2f} s alone, {two:.2f} s each side by side; 2.00x = two free cores)")
    run_s = run_means[1]
    references(recipe, run_s)

    print("\nOverhead per run (null backend, 18 runs, best of 3), against the sim run itself "
          f"({run_s * 1e3:.0f} ms):")
    results = {}
    configs = [("inline (store only)", dict(executor="inline")),
               ("local pool --jobs 1", dict(executor="local", jobs=1)),
               ("local pool --jobs 2", dict(executor="local", jobs=2))]
    try:
        import distributed  # noqa: F401

        configs.append(("dask LocalCluster 2 workers", dict(executor="dask", jobs=2)))
    except ImportError:  # pragma: no cover
        pass
    for label, kw in configs:
        best = math.inf
        inner = 0.0
        for i in range(3):
            wall, walls, _ = campaign(recipe, tmp / f"null-{label.split()[0]}-{i}", NullBackend, planner=null_plan,
                                      keep_run_files=False, **kw)
            if wall < best:
                best, inner = wall, sum(walls)
        per_run = best / 18
        results[label] = per_run
        print(f"  {label:30s} {per_run * 1e3:7.2f} ms/run  ({per_run / run_s * 100:5.1f} % of a sim run; "
              f"the null run itself {inner / 18 * 1e3:.2f} ms)")
    store = results["inline (store only)"]
    print(f"\n  store (SQLite WAL, synchronous=FULL): {store * 1e3:.2f} ms/run = {store / run_s * 100:.1f} % of a run")
    print(f"  local pool --jobs 1 over inline: {(results['local pool --jobs 1'] - store) * 1e3:.2f} ms/run "
          f"(worker start-up and pickling included)")


def cli_rates(tmp: Path, rounds: int = 2) -> dict[int, float]:
    """Best wall time [s] of the README's L18 command from the command line for --jobs 1 and 2, interleaved."""
    import os
    import shutil
    import subprocess

    exe = shutil.which("finplan", path=str(Path(sys.executable).parent)) or shutil.which("finplan")
    cmd0 = [exe] if exe else [sys.executable, "-m", "finplan"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}  # as a user's: bytecode cached
    best = {1: math.inf, 2: math.inf}
    for _ in range(rounds):
        for jobs in (1, 2):
            cmd = cmd0 + ["taguchi", "run", str(ROOT / "recipes" / "grinding-l18.yaml"), "--backend", "sim",
                          "-o", str(tmp / f"cli{jobs}"), "--jobs", str(jobs), "--restart"]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, env=env)
            best[jobs] = min(best[jobs], time.perf_counter() - t0)
    return best


_SPIN = """
import time
import numba
@numba.njit(cache=False)
def f(n):
    s = 0.0
    x = 1.0
    for i in range(n):
        x = x * 1.0000001 + 0.5
        s += x * 0.5
    return s
f(10)
t0 = time.perf_counter()
f(200_000_000)
print(time.perf_counter() - t0)
"""


def machine_scaling() -> tuple[float, float]:
    """Wall time [s] of a compiled loop in one process, and (the mean) in each of two run side by side:
    what the machine's two cores give compiled work right now, the reference for the --jobs speed-up."""
    import subprocess

    def run(k: int) -> float:
        procs = [subprocess.Popen([sys.executable, "-c", _SPIN], stdout=subprocess.PIPE, text=True)
                 for _ in range(k)]
        return statistics.mean(float(p.communicate()[0]) for p in procs)

    return min(run(1) for _ in range(2)), min(run(2) for _ in range(2))


def references(recipe, run_s: float) -> None:
    """One run against references measured here: the control loop alone (its inputs as arrays, the base
    recipe's process over its trajectory's duration), simulate(), and the run folder's recipe.resolved.yaml
    through libyaml's emitter against PyYAML's pure-Python one (the same bytes)."""
    import yaml

    from finplan.planning import plan
    from finplan.sim.engine import simulate

    sys.path.insert(0, str(ROOT / "bench"))
    from bench_sim import time_loop

    p = plan(recipe)
    dur = float(p.trajectory.duration_s)
    loop_s = time_loop(recipe.process, dur, repeat=5)
    sim_s = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        simulate(p.trajectory, recipe.process, recipe.tool, recipe.seed, bounds_mm=p.surface.bounds_mm)
        sim_s = min(sim_s, time.perf_counter() - t0)

    def best(fn, n=20):
        b = math.inf
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            b = min(b, time.perf_counter() - t0)
        return b

    y_c = best(recipe.to_yaml)
    y_py = best(lambda: yaml.safe_dump(recipe.to_dict(), sort_keys=False, allow_unicode=True))
    print(f"\nOne run ({run_s * 1e3:.0f} ms in the worker: plan, simulate, run files) against references measured "
          f"here, the base recipe ({dur:.2f} s simulated):")
    print(f"  the control loop alone {loop_s * 1e3:.2f} ms ({dur / loop_s:,.0f}x real time): a run costs "
          f"{run_s / loop_s:,.0f}x it; simulate() {sim_s * 1e3:.1f} ms = {sim_s / loop_s:.1f}x it")
    print(f"  recipe.resolved.yaml: {y_c * 1e3:.2f} ms through libyaml, {y_py * 1e3:.2f} ms through PyYAML's "
          f"Python emitter ({y_py / y_c:.1f}x; {y_c / run_s * 100:.1f} % of a run, was {y_py / run_s * 100:.1f} %)")


if __name__ == "__main__":
    main()
