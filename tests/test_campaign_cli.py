"""``finplan taguchi run``: the L18 on the sim backend, kill -9 and resume, Dask, refusals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from backend_install import activate, deactivate, install_example
from conftest import RECIPES, ROOT
from finplan.campaign.store import read_store

L18 = RECIPES / "grinding-l18.yaml"
# cheaper runs of the same design: a smaller region and roughness patch (the factor levels stay)
CHEAP = ["--set", "path.region.box_mm=[[-1.6,-1.6],[1.6,1.6]]", "--set", "process.removal.patch_mm=0.4",
         "--set", "process.removal.resolution_um=20"]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    site = tmp_path_factory.mktemp("site") / "site-packages"
    site.mkdir()
    install_example(site)
    activate(site)
    yield site
    deactivate(site)


def test_l18_on_sim_completes_and_feeds_analyze(cli, tmp_path):
    out = tmp_path / "l18"
    code, stdout, stderr = cli("taguchi", "run", L18, "--backend", "sim", "-o", out, "--jobs", "2", "--analyze",
                               *CHEAP)
    assert code == 0, stderr
    # piped: one line per run, then the summary and the analysis
    assert sum(1 for l in stdout.splitlines() if l.startswith("[") and " run " in l) == 18
    assert "18 runs: 18 done (18 run now, 0 done before)" in stdout
    assert "Analysis of Variance" in stdout and "path_pattern" in stdout
    assert (out / "analysis.txt").is_file() and (out / "runs" / "18" / "summary.json").is_file()
    header = (out / "results.csv").read_text().splitlines()[0]
    assert header == "run,tool_diameter_mm,path_pattern,feed_mm_s,force_n,ra_um"
    code, stdout, _ = cli("taguchi", "analyze", out / "results.csv", "--response", "ra_um", "--goal", "smaller",
                          "--format", "json")
    assert code == 0 and '"anova"' in stdout
    import json

    d = json.loads(stdout)
    # L18 with one 2-level and three 3-level factors: 7 DF for the factors, 10 for the error (seed 000 Table 3)
    dfs = {r["source"]: r["df"] for r in d["anova"]}
    assert dfs == {"tool_diameter_mm": 1, "path_pattern": 2, "feed_mm_s": 2, "force_n": 2, "Error": 10, "Total": 17}
    assert sum(r["ss"] for r in d["anova"][:-1]) == pytest.approx(d["anova"][-1]["ss"])
    assert set(d["optimum"]) == {"tool_diameter_mm", "path_pattern", "feed_mm_s", "force_n"}
    # the units in the names reach the main-effects plot's axes
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from finplan.doe.analysis import analyze, read_results
    from finplan.doe.plots import analysis_figure

    fig = analysis_figure(analyze(read_results(out / "results.csv"), ["ra_um"], "smaller"))
    try:
        xlabels = {ax.get_xlabel() for ax in fig.axes if ax.axison and ax.get_xlabel()}
        assert xlabels == {"tool_diameter [mm]", "path_pattern [level]", "feed [mm/s]", "force [N]"}
    finally:
        plt.close(fig)
    # the same command again: nothing re-run
    code, stdout, _ = cli("taguchi", "run", L18, "--backend", "sim", "-o", out, *CHEAP)
    assert code == 0 and "(0 run now, 18 done before)" in stdout


def test_kill_9_and_resume_loses_nothing_and_repeats_nothing(site, tmp_path):
    out = tmp_path / "camp"
    # 1 s per run: after the 5th run is seen done, the other 13 need >= 6.5 s on 2 workers, far more than
    # the kill takes even on a loaded machine; the waits below are upper bounds, not timings
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(ROOT / "src")]),
               FINPLAN_EXAMPLE_DELAY_S="1.0")
    cmd = [sys.executable, "-m", "finplan", "taguchi", "run", str(L18), "--backend", "example", "-o", str(out),
           "--jobs", "2"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            time.sleep(0.05)
            if (out / "campaign.sqlite").exists():
                try:
                    if sum(r.status == "done" for r in read_store(out)) >= 5:
                        break
                except Exception:  # noqa: BLE001 - being created
                    pass
            assert proc.poll() is None, proc.stderr.read().decode()
        try:
            import psutil
        except ImportError:  # pragma: no cover - psutil comes with dask.distributed
            psutil = None
        children = psutil.Process(proc.pid).children(recursive=True) if psutil else []  # forkserver, workers
        proc.send_signal(signal.SIGKILL)
        proc.wait(60)
        # the workers notice and go: no orphan keeps running a run of a dead campaign
        if psutil:
            _, alive = psutil.wait_procs(children, timeout=60)
            assert not alive, alive
    finally:
        if proc.poll() is None:
            proc.kill()
    before = {r.key: r for r in read_store(out) if r.status == "done"}
    assert 5 <= len(before) < 18
    assert not (out / "results.csv").exists()
    env["FINPLAN_EXAMPLE_DELAY_S"] = "0"
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"({18 - len(before)} run now, {len(before)} done before)" in res.stdout
    after = {r.key: r for r in read_store(out)}
    assert len(after) == 18 and all(r.status == "done" for r in after.values())
    for key, r in before.items():  # nothing lost, nothing run twice
        assert after[key].summary == r.summary and after[key].attempts == 1
    rows = (out / "results.csv").read_text().splitlines()
    assert len(rows) == 19 and all(row.split(",")[-1] for row in rows[1:])


def test_results_are_identical_on_dask_and_on_the_local_pool(cli, tmp_path):
    """The sim backend on a tiny region, a local pool of 2 against a Dask LocalCluster on 127.0.0.1."""
    from distributed import LocalCluster

    tiny = ["--set", "path.region.box_mm=[[-0.8,-0.8],[0.8,0.8]]", "--set", "process.removal.patch_mm=0.2",
            "--set", "process.rate_hz=500", "--no-run-files"]
    code, _, err = cli("taguchi", "run", L18, "--backend", "sim", "-o", tmp_path / "local", "--jobs", "2", *tiny)
    assert code == 0, err
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        code, out, err = cli("taguchi", "run", L18, "--backend", "sim", "-o", tmp_path / "dask",
                             "--executor", "dask", "--scheduler", cluster.scheduler_address, *tiny)
    assert code == 0, err
    local = (tmp_path / "local" / "results.csv").read_bytes()
    assert local == (tmp_path / "dask" / "results.csv").read_bytes()
    assert local.count(b"\n") == 19


def test_changed_recipe_is_refused_unless_restart(site, cli, tmp_path):
    out = tmp_path / "camp"
    assert cli("taguchi", "run", L18, "--backend", "example", "-o", out)[0] == 0
    code, _, stderr = cli("taguchi", "run", L18, "--backend", "example", "-o", out, "--set", "seed=7")
    assert code == 2 and "holds a campaign of another recipe" in stderr and "--restart" in stderr
    assert len(read_store(out)) == 18 and all(r.seed == 0 for r in read_store(out))
    code, stdout, _ = cli("taguchi", "run", L18, "--backend", "example", "-o", out, "--set", "seed=7", "--restart")
    assert code == 0 and "(18 run now, 0 done before)" in stdout
    assert all(r.seed == 7 for r in read_store(out))


def test_bad_input_exit_2_nothing_written(cli, tmp_path):
    out = tmp_path / "camp"
    code, _, stderr = cli("taguchi", "run", L18, "-o", out, "--set", "experiment.replicates=0")
    assert code == 2 and "experiment.replicates: must be >= 1, got 0" in stderr and stderr.count("\n") == 1
    code, _, stderr = cli("taguchi", "run", L18, "-o", out,
                          "--set", "experiment.factors.feed_mm_s.levels=[12.5, 25, -1]")
    assert code == 2 and "motion.feed_mm_s: must be > 0, got -1" in stderr and "run 3" in stderr
    code, _, stderr = cli("taguchi", "run", L18, "-o", out, "--set", "experiment.array=L4")
    assert code == 2 and "no free 3-level column" in stderr
    code, _, stderr = cli("taguchi", "run", L18, "-o", out, "--backend", "nope")
    assert code == 2 and "unknown backend 'nope'" in stderr
    assert not out.exists()


def test_failed_runs_exit_1_and_are_retried(cli, tmp_path):
    out = tmp_path / "camp"
    # a failure only the run itself finds: the 3 mm level carries an integral gain that makes the force loop
    # diverge (SimulationDivergedError, a failure of the work); those runs fail, the others complete.  (A
    # machine limit the planned path breaks is no longer found by the runs: every variant's plan is checked
    # before the first run, issue 16 D14, see test_a_level_whose_plan_breaks_a_machine_limit_exits_2.)
    unstable = ["--set", "process.duration_s=0.5", "--set", "experiment.factors.tool_diameter_mm={d4: "
                "{tool.diameter_mm: 4}, d3: {tool.diameter_mm: 3, process.gains.kfi: 1e11}}"]
    code, stdout, stderr = cli("taguchi", "run", L18, "--backend", "sim", "-o", out, *CHEAP, *unstable)
    assert code == 1, stderr
    failed = [r for r in read_store(out) if r.status == "failed"]
    n = len(failed)
    assert 1 <= n <= 9 and all(r.levels["tool_diameter_mm"] == "d3" for r in failed)
    assert f"{n} of 18 runs did not finish" in stderr and "simulation diverged" in stderr
    assert f"run {failed[0].key} failed" in stderr
    assert f"18 runs: {18 - n} done, {n} failed" in stdout
    assert (out / "results.csv").is_file()
    code, stdout, _ = cli("taguchi", "run", L18, "--backend", "sim", "-o", out, *CHEAP, *unstable)
    assert code == 1 and f"({n} run now, {18 - n} done before)" in stdout
    assert {r.attempts for r in read_store(out) if r.status == "failed"} == {2}


def test_a_level_whose_plan_breaks_a_machine_limit_exits_2(site, cli, tmp_path):
    out = tmp_path / "camp"
    # a feed limit only the planned path can break: the zigzag passes reach 37.5 mm/s (runs 9 and 18), the
    # 0.1-0.2 mm Hilbert moves (corner: stop, 500 mm/s^2) never do; every variant's plan is checked before the
    # first run, on any backend: exit 2, nothing run, no store
    code, stdout, stderr = cli("taguchi", "run", L18, "--backend", "example", "-o", out,
                               "--set", "machine.max_feed_mm_s=30")
    assert code == 2 and stderr.count("\n") == 1, stderr
    assert "feed 37.5 mm/s at path point" in stderr and "exceeds machine.max_feed_mm_s 30" in stderr
    assert "(run 9: " in stderr and "run 18 is invalid too" in stderr and "no run was started" in stderr
    assert not out.exists() and "[1/18]" not in stdout


def test_a_design_with_an_invalid_run_exits_2_before_any_run(site, cli, tmp_path):
    out = tmp_path / "camp"
    # a force level beyond the torque motor's largest force (1.95 N): runs 3, 6, 8, ... of Table 2's order
    code, stdout, stderr = cli("taguchi", "run", L18, "--backend", "sim", "-o", out,
                               "--set", "experiment.factors.force_n.levels=[0.556, 1.111, 5]")
    assert code == 2 and stderr.count("\n") == 1, stderr
    assert "process.force_n: 5 N exceeds the torque-motor actuator's largest force 1.95 N" in stderr
    assert "(run 3: tool_diameter_mm=4, path_pattern=hilbert5, feed_mm_s=37.5, force_n=5; runs " in stderr
    assert "no run was started" in stderr and not out.exists() and "[1/18]" not in stdout
    # a limit of the machine: section known without a plan, on any backend
    code, _, stderr = cli("taguchi", "run", L18, "--backend", "example", "-o", out, "--set", "machine.max_force_n=1.5")
    assert code == 2 and "force 1.667 N exceeds machine.max_force_n 1.5 (run 3: " in stderr
    assert not out.exists()
