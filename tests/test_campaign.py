"""Campaigns: design rows -> recipe variants -> backend -> crash-safe store -> results.csv."""

from __future__ import annotations

import sqlite3

import pytest

from campaign_fakes import FakeBackend, HardwareBackend, fake_plan
from finplan.campaign.runner import design_campaign, run_campaign
from finplan.campaign.store import CampaignStore, StoreMismatchError, read_store
from finplan.errors import DesignError, InputError, LimitError, RecipeError
from finplan.recipe import recipe_from_dict

from conftest import SURFACES


def make_recipe(factors=None, **experiment):
    exp = {"array": "L9", "response": "ra_um", "goal": "smaller",
           "factors": factors or {
               "diameter": {"key": "tool.diameter_mm", "levels": [3, 4, 5]},
               "pattern": {"h5": {"path.pattern": "hilbert", "path.order": 5},
                           "h4": {"path.pattern": "hilbert", "path.order": 4},
                           "zz": {"path.pattern": "zigzag", "path.stepover_mm": 0.2}},
               "feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25, 37.5]},
               "force": {"key": "process.force_n", "levels": [0.556, 1.111, 1.667]},
           }}
    exp.update(experiment)
    return recipe_from_dict({"name": "camp", "surface": str(SURFACES / "die.json"), "experiment": exp})


def test_design_maps_levels_to_several_keys_and_replicates_to_seeds():
    d = design_campaign(make_recipe(replicates=2))
    assert d.n_rows == 9 and d.per_row == 2 and len(d.runs) == 18
    assert d.columns == {"diameter": 1, "pattern": 2, "feed": 3, "force": 4}
    first, second = d.runs[0], d.runs[1]
    assert (first.key, second.key) == ("1.1", "1.2")
    assert first.overrides["path.pattern"] == "hilbert" and first.overrides["path.order"] == 5
    assert (first.seed, second.seed) == (0, 1)
    assert first.levels == second.levels
    assert d.response_columns == ["ra_um_1", "ra_um_2"]


def test_design_l18_two_level_factor_gets_column_1():
    factors = {"diameter": {"key": "tool.diameter_mm", "levels": [3, 4]},
               "feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25, 37.5]}}
    d = design_campaign(make_recipe(factors, array="L18"))
    assert len(d.runs) == 18 and d.columns == {"diameter": 1, "feed": 2}


def test_design_noise_outer_runs():
    r = make_recipe(noise={"offset": {"key": "process.errors.offset_mm", "levels": [0.0, 0.05]}})
    d = design_campaign(r)
    assert d.per_row == 2 and len(d.runs) == 18 and d.response_columns == ["ra_um_N1", "ra_um_N2"]
    assert {run.overrides["process.errors.offset_mm"] for run in d.runs if run.row == 1} == {0.0, 0.05}
    assert d.runs[0].levels["offset"] == "0"


def test_design_refuses_what_does_not_fit():
    factors = {f"f{i}": {"key": "tool.diameter_mm", "levels": [3, 4, 5]} for i in range(5)}
    with pytest.raises((DesignError, RecipeError)):
        design_campaign(make_recipe(factors))
    bad = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, -1, 30]}}
    with pytest.raises(RecipeError, match="feed_mm_s.*must be > 0.*run"):
        design_campaign(make_recipe(bad))


def test_every_runs_recipe_is_checked_before_the_first_run(tmp_path):
    """A force level beyond the torque motor's largest force (1.95 N): exit 2 before anything runs, naming
    the run, its levels and the key (the sim backend's check, the same as ``finplan run``'s)."""
    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
               "force": {"key": "process.force_n", "levels": [1.0, 5.0]}}
    r = make_recipe(factors, array="L4").with_overrides({"process.controller": "pidff", "process.force_n": 1.0,
                                                         "process.actuator.kind": "torque-motor"})
    with pytest.raises(InputError) as err:
        run_campaign(r, tmp_path / "c", "sim", planner=fake_plan, executor="inline")
    msg = str(err.value)
    assert "process.force_n: 5 N exceeds the torque-motor actuator's largest force 1.95 N" in msg
    assert "(run 2: feed=12.5, force=5; run 4 is invalid too); no run was started" in msg
    assert err.value.exit_code == 2 and not (tmp_path / "c").exists()


def test_a_backend_check_that_loading_does_not_make_is_applied_to_every_run(tmp_path):
    """An unknown gain passes recipe loading (other backends read their own) but not the sim backend."""
    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
               "mode": {"ok": {"process.gains": {}}, "typo": {"process.gains": {"kp_typo": 1.0}}}}
    r = make_recipe(factors, array="L4")
    assert len(design_campaign(r).runs) == 4  # valid as a recipe
    with pytest.raises(RecipeError, match=r"unknown gain 'kp_typo'.*\(run 2: feed=12.5, mode=typo; run 4 is "
                                          r"invalid too\); no run was started"):
        run_campaign(r, tmp_path / "c", "sim", planner=fake_plan, executor="inline")
    assert not (tmp_path / "c").exists()


def test_limits_known_without_a_plan_are_checked_before_the_first_run(tmp_path):
    """machine.max_force_n against every run's force: the 1.667 N runs (L9 column 4 = 1 2 3 3 1 2 2 3 1:
    runs 3, 4, 8) are refused."""
    r = make_recipe().with_overrides({"machine.max_force_n": 1.5})
    with pytest.raises(LimitError, match=r"force 1.667 N exceeds machine.max_force_n 1.5 \(run 3: diameter=3, "
                                         r"pattern=zz, feed=37.5, force=1.667; runs 4, 8 are invalid too\)"):
        _run(tmp_path, r)
    assert not (tmp_path / "c").exists()


def _run(tmp_path, recipe=None, name="c", **kw):
    kw.setdefault("planner", fake_plan)
    kw.setdefault("executor", "inline")
    return run_campaign(recipe or make_recipe(), tmp_path / name, FakeBackend, **kw)


def test_campaign_writes_results_store_and_run_folders(tmp_path):
    res = _run(tmp_path)
    assert res.counts == {"done": 9} and res.executed == 9
    df = res.results_frame()
    assert list(df.columns) == ["run", "diameter", "pattern", "feed", "force", "ra_um"]
    assert list(df["run"]) == list(range(1, 10)) and df["ra_um"].notna().all()
    assert list(df["pattern"][:3]) == ["h5", "h4", "zz"]
    run1 = res.folder / "runs" / "1"
    for name in ("recipe.resolved.yaml", "summary.json", "trace.csv", "backend.log"):
        assert (run1 / name).is_file()
    assert "null" in (run1 / "summary.json").read_text()  # NaN written as null
    conn = sqlite3.connect(res.folder / "campaign.sqlite")
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    conn.close()


def test_resume_skips_done_runs(tmp_path):
    first = _run(tmp_path)
    again = _run(tmp_path)
    assert again.executed == 0 and again.skipped == 9
    assert first.results_csv.read_text() == again.results_csv.read_text()
    assert all(r.attempts == 1 for r in read_store(again.folder))


def test_local_pool_gives_the_same_results_as_inline(tmp_path):
    inline = _run(tmp_path, name="inline")
    pool = _run(tmp_path, name="pool", executor="local", jobs=2)
    assert pool.counts == {"done": 9}
    assert inline.results_csv.read_text() == pool.results_csv.read_text()


def test_a_raising_run_is_recorded_as_failed_and_the_campaign_goes_on(tmp_path):
    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25, 37.5]},
               "mode": {"ok": {"process.gains": {}}, "boom": {"process.gains": {"fake_raise": 1}},
                        "ok2": {"process.gains": {"kp": 1}}}}
    res = _run(tmp_path, make_recipe(factors), executor="local", jobs=2)
    assert res.counts == {"done": 6, "failed": 3}
    failed = res.failed
    assert all("RuntimeError: boom in the fake backend" in r.error for r in failed)
    df = res.results_frame()
    assert df.loc[df["mode"] == "boom", "ra_um"].isna().all()
    assert df.loc[df["mode"] != "boom", "ra_um"].notna().all()


def test_a_hanging_backend_is_timed_out(tmp_path):
    # the hang (120 s) is far beyond the timeout (5 s) and a fake run far below it, also on a loaded machine:
    # had the timeout not stopped them, the hanging runs would end "done"
    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
               "mode": {"ok": {"process.gains": {}}, "hang": {"process.gains": {"fake_hang": 120}}}}
    res = _run(tmp_path, make_recipe(factors, array="L4"), executor="local", jobs=2, timeout_s=5.0)
    assert res.counts == {"done": 2, "timeout": 2}
    assert all("timed out after 5 s" in r.error for r in res.failed)
    assert {r.key for r in res.failed} == {"2", "4"}


def test_the_timeout_counts_the_run_not_the_workers_start_up(tmp_path):
    """A worker whose imports take longer than the per-run timeout still runs: the clock starts with the run."""
    from campaign_fakes_coldstart import COLD_START_S, ColdStartBackend

    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
               "mode": {"ok": {"process.gains": {}}, "slow": {"process.gains": {"fake_sleep": 0.01}}}}
    timeout_s = COLD_START_S / 2  # each fresh worker spends COLD_START_S importing the backend's module
    res = run_campaign(make_recipe(factors, array="L4"), tmp_path / "c", ColdStartBackend, planner=fake_plan,
                       executor="local", jobs=2, timeout_s=timeout_s)
    assert res.counts == {"done": 4}, [r.error for r in res.failed]


def test_a_worker_that_never_begins_its_run_is_stopped(tmp_path):
    """Start-up has its own allowance: a worker stuck importing fails its run and is replaced."""
    from campaign_fakes_coldstart import COLD_START_S, ColdStartBackend

    from finplan.campaign.executors import LocalExecutor
    from finplan.campaign.runner import RunTask

    recipe = make_recipe({"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]}}, array="L4")
    tasks = [RunTask(k, recipe, {}, ColdStartBackend, None, "ra_um", planner=fake_plan) for k in ("1", "2")]
    with LocalExecutor(1, startup_timeout_s=COLD_START_S / 8) as ex:
        out = list(ex.run(tasks, timeout_s=None))
    assert [(o.key, o.status) for o in out] == [("1", "failed"), ("2", "failed")]
    assert all("did not begin the run within 0.5 s" in o.error for o in out)


def test_a_store_of_another_recipe_is_refused_unless_restart(tmp_path):
    _run(tmp_path)
    other = make_recipe(replicates=2)
    with pytest.raises(StoreMismatchError, match="another recipe.*--restart"):
        _run(tmp_path, other)
    assert len(read_store(tmp_path / "c")) == 9  # nothing lost
    res = _run(tmp_path, other, restart=True)
    assert res.counts == {"done": 18}


def test_store_is_locked_against_a_second_campaign(tmp_path):
    with CampaignStore(tmp_path, "abc"):
        with pytest.raises(InputError, match="another campaign is running"):
            CampaignStore(tmp_path, "abc")


def test_limit_violation_of_a_plan_refuses_the_campaign_and_sends_nothing(tmp_path):
    # every variant's plan is checked against machine: before the first run (issue 16, D14): the runs at
    # 37.5 mm/s refuse the whole campaign, nothing is sent, no store is made
    r = make_recipe()
    r = r.with_overrides({"machine.max_feed_mm_s": 30.0})
    HardwareBackend.sent.clear()
    with pytest.raises(LimitError, match=r"feed 37\.5 mm/s at path point .*machine\.max_feed_mm_s 30.*\(run 3: "
                                         r".*runs 5, 7 are invalid too\); no run was started"):
        run_campaign(r, tmp_path / "c", HardwareBackend, planner=fake_plan, executor="inline", execute=True)
    assert HardwareBackend.sent == [] and not (tmp_path / "c").exists()


def test_hardware_backend_needs_execute(tmp_path):
    with pytest.raises(InputError, match="--execute"):
        run_campaign(make_recipe(), tmp_path / "c", HardwareBackend, planner=fake_plan, executor="inline")
    assert not (tmp_path / "c").exists()


def test_hardware_backend_runs_one_at_a_time(tmp_path):
    with pytest.raises(InputError, match="one at a time"):
        run_campaign(make_recipe(), tmp_path / "c", HardwareBackend, planner=fake_plan, execute=True, jobs=2)


def test_a_dying_worker_fails_its_run_only(tmp_path):
    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
               "mode": {"ok": {"process.gains": {}}, "die": {"process.gains": {"fake_exit": 3}}}}
    res = _run(tmp_path, make_recipe(factors, array="L4"), executor="local", jobs=2)
    assert res.counts == {"done": 2, "failed": 2}
    assert all("worker process died (exit code 3)" in r.error for r in res.failed)


def test_replicates_and_noise_become_response_columns_that_analyze_reads(tmp_path):
    from finplan.doe.analysis import analyze, read_results

    r = make_recipe(replicates=2, noise={"offset": {"key": "process.errors.offset_mm", "levels": [0.0, 0.05]}})
    res = _run(tmp_path, r)
    assert res.counts == {"done": 36}
    df = read_results(res.results_csv)
    cols = ["ra_um_N1r1", "ra_um_N1r2", "ra_um_N2r1", "ra_um_N2r2"]
    assert list(df.columns) == ["run", "diameter", "pattern", "feed", "force"] + cols
    by_key = {x.key: x for x in res.runs}
    assert (by_key["1.1"].seed, by_key["1.2"].seed, by_key["1.3"].seed) == (0, 1, 0)
    assert by_key["1.3"].levels["offset"] == "0.05"
    assert float(df.loc[0, "ra_um_N1r1"]) == by_key["1.1"].summary["ra_um"]
    assert float(df.loc[0, "ra_um_N2r1"]) == by_key["1.3"].summary["ra_um"]
    a = analyze(df, cols, "smaller")
    assert set(a.to_dict()["optimum"]) == {"diameter", "pattern", "feed", "force"}
    runs_csv = res.runs_csv.read_text().splitlines()
    assert len(runs_csv) == 37 and runs_csv[0].startswith("key,run,noise,replicate,seed,status,attempts,error")


def test_dask_executor_times_out_a_hanging_run(tmp_path):
    from distributed import LocalCluster

    # the timeout (3 s) is far above a fake run, also on a loaded machine; the abandoned hang (10 s) far above it
    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
               "mode": {"ok": {"process.gains": {}}, "hang": {"process.gains": {"fake_hang": 10}}}}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        res = _run(tmp_path, make_recipe(factors, array="L4"), executor="dask", scheduler=cluster.scheduler_address,
                   timeout_s=3.0)
    assert res.counts == {"done": 2, "timeout": 2}
    assert all("timed out after 3 s" in r.error for r in res.failed)


def test_grinding_l18_runs_the_rows_of_seed000_table2(root):
    """recipes/grinding-l18.yaml is the paper's experiment: run k has the levels of Table 2's row k
    (A1 = 4 mm, B1 = 5th-order fractal, C1 = 12.5 mm/s, D1 = 0.556 N; tests/data holds the table)."""
    import csv

    from finplan.recipe import load_recipe

    d = design_campaign(load_recipe(root / "recipes" / "grinding-l18.yaml"))
    with open(root / "tests" / "data" / "taguchi" / "seed000_table2.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(d.runs) == len(table) == 18
    # factor names with their units, as in tests/data/taguchi and recipes/factors-seed000-l18.yaml
    assert [f.name for f in d.factors] == ["tool_diameter_mm", "path_pattern", "feed_mm_s", "force_n"]
    assert d.columns == {"tool_diameter_mm": 1, "path_pattern": 2, "feed_mm_s": 3, "force_n": 4}
    for run, row in zip(d.runs, table):
        assert run.row == int(row["run"])
        got = (float(run.levels["tool_diameter_mm"]), run.levels["path_pattern"],
               float(run.levels["feed_mm_s"]), float(run.levels["force_n"]))
        assert got == (float(run.overrides["tool.diameter_mm"]), run.levels["path_pattern"],
                       float(run.overrides["motion.feed_mm_s"]), float(run.overrides["process.force_n"]))
        want = (float(row["tool_diameter_mm"]), row["path_pattern"], float(row["feed_mm_s"]),
                float(row["pressure_n"]))
        assert got == want, f"run {run.row}"
