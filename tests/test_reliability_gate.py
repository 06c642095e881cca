"""Issue 16, D5, D7 (simulated steps, removal grid, campaign size) and D14: the safety gate's holes and the
bounds of the work, each refused (exit 2, one ``Error:`` line) before any work starts.

Every refusal is checked to come before the work: the simulation, the campaign's executor and its store
are replaced by tripwires, so a test that would run for minutes on a tree without the check fails at once.
"""

from __future__ import annotations

import socket

import numpy as np
import pytest
import yaml

from conftest import RECIPES, SURFACES
from finplan.errors import DesignError, LimitError, RecipeError
from finplan.recipe import load_recipe

L18 = RECIPES / "grinding-l18.yaml"
SADDLE = RECIPES / "saddle-gcode.yaml"
SEED000 = RECIPES / "sim-seed000-pidff.yaml"
FORCE_START = ["--set", "machine.max_force_n=4", "--set", "process.force_n=3", "--set", "process.force_start_n=6"]
BOX_20 = ["--set", "machine.workspace_mm=[[-100,-100,-20],[100,100,20]]"]


def one_error(code: int, stderr: str, *words: str) -> str:
    """The contract of a refusal: exit 2, exactly one ``Error:`` line, no traceback or warning."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert code == 2, stderr
    assert len(lines) == 1 and lines[0].startswith("Error: "), stderr
    assert "Traceback" not in stderr and "RuntimeWarning" not in stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture
def no_simulation(monkeypatch):
    """The simulation as a tripwire: a refusal must come before it."""
    import finplan.sim.engine as engine

    def simulate(*_a, **_k):
        raise AssertionError("the simulation started")

    monkeypatch.setattr(engine, "simulate", simulate)


@pytest.fixture
def no_campaign_runs(monkeypatch):
    """The campaign's executors as a tripwire: nothing may run before every check passed (the local pool may
    start and warm up its workers during the checks, LocalExecutor.prestart, but is given no run)."""
    import finplan.campaign.executors as executors

    def run(*_a, **_k):
        raise AssertionError("the campaign started its runs")

    for cls in (executors.LocalExecutor, executors.InlineExecutor, executors.DaskExecutor):
        monkeypatch.setattr(cls, "run", run)


# --- D5: force_start_n, programs written by path generate ---------------------------------------------


def test_force_start_n_is_checked_against_max_force_n():
    from finplan.limits import check_constants

    r = load_recipe(SADDLE, ["machine.max_force_n=4", "process.force_n=3", "process.force_start_n=6"])
    msgs = [v.message for v in check_constants(r)]
    assert msgs == ["process.force_start_n 6 N exceeds machine.max_force_n 4"]
    # the current is that of the larger command
    r = load_recipe(SADDLE, ["process.force_n=3", "process.force_start_n=6", "machine.force_constant_n_a=2",
                             "machine.max_current_a=2"])
    assert [v.message for v in check_constants(r)] == ["current 3 A exceeds machine.max_current_a 2"]
    assert check_constants(load_recipe(SADDLE, ["machine.max_force_n=6", "process.force_n=3",
                                                  "process.force_start_n=6"])) == []


def test_path_generate_refuses_a_force_start_n_over_the_limit(cli, tmp_path):
    out = tmp_path / "p.ngc"
    code, _, stderr = cli("path", "generate", SADDLE, "-o", out, *FORCE_START)
    one_error(code, stderr, "process.force_start_n 6 N exceeds machine.max_force_n 4", "nothing was written")
    assert not out.exists()


def test_gcode_stream_sends_nothing_for_a_force_start_n_over_the_limit(cli, tmp_path):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    try:
        code, _, stderr = cli("run", SADDLE, "--backend", "gcode", "--port", f"tcp://127.0.0.1:{port}", "--execute",
                              "-o", tmp_path / "r", *FORCE_START)
        one_error(code, stderr, "process.force_start_n 6 N exceeds machine.max_force_n 4", "nothing was sent")
        srv.setblocking(False)
        with pytest.raises(BlockingIOError):  # no controller connection was ever made
            srv.accept()
    finally:
        srv.close()
    assert not (tmp_path / "r").exists()


def test_sim_backend_names_the_force_it_refuses():
    from finplan.backends.sim import SimBackend
    from finplan.planning import plan

    r = load_recipe(SEED000, ["machine.max_force_n=1.5", "process.force_n=1", "process.force_start_n=1.8",
                              "process.step_s=0.1"])
    with pytest.raises(LimitError, match=r"process\.force_start_n 1\.8 N exceeds machine\.max_force_n 1\.5"):
        SimBackend().run(plan(r))


@pytest.mark.parametrize("five_axis", [False, True])
def test_path_generate_refuses_the_program_the_gcode_backend_refuses(cli, tmp_path, five_axis):
    """Approach and retract moves (not in the trajectory) against the workspace: already fixed on today's tree."""
    out = tmp_path / "p.ngc"
    extra = ["--set", "output.five_axis=true"] if five_axis else []
    code, _, stderr = cli("path", "generate", SADDLE, "-o", out, *BOX_20, *extra)
    one_error(code, stderr, "program line", "exceeds machine.workspace_mm max z 20", "nothing was written")
    assert not out.exists()


def test_non_finite_positions_and_orientations_never_pass_the_gate():
    import dataclasses

    from finplan.jsonio import json_text
    from finplan.limits import check_limits, enforce_trajectory
    from finplan.planning import Plan, plan

    r = load_recipe(SEED000)
    p = plan(r)
    tr = p.trajectory
    q = tr.quats_wxyz.copy()
    q[5:9] = np.nan
    bad = dataclasses.replace(tr, quats_wxyz=q)
    rep = check_limits(Plan(r, p.surface, p.toolpath, bad))
    assert not rep.ok
    assert [v.quantity for v in rep.violations] == ["orientation"]
    assert "orientation: not finite (NaN or infinite) at path point 5" in rep.violations[0].message
    assert "and 3 more points" in rep.violations[0].message
    json_text(rep.to_dict())  # strict JSON still
    pts = tr.points_mm.copy()
    pts[0, 2] = np.inf
    r_free = load_recipe(SEED000, ["machine.max_force_n=null"])  # no machine limit at all: still refused
    with pytest.raises(LimitError, match=r"position: not finite .* at path point 0"):
        enforce_trajectory(dataclasses.replace(tr, points_mm=pts), r_free)


# --- D7: the simulation's steps and roughness patch, the campaign's size -------------------------------


@pytest.mark.parametrize("override, words", [
    ("process.duration_s=1e9", ("process.duration_s 1e+09 s x process.rate_hz 4000 Hz",
                                "4,000,000,000,000 simulated steps", "more than the sim backend's 4,000,000")),
    ("process.duration_s=1e6", ("4,000,000,000 simulated steps",)),
    ("process.removal.resolution_um=1e-6", ("process.removal.resolution_um 1e-06 um", "600,000,000 x 600,000,000 "
                                            "cells", "more than the sim backend's 4,000,000")),
    ("process.removal.patch_mm=1e6", ("process.removal.patch_mm 1e+06 mm", "100,000,000 x 100,000,000 cells")),
])
def test_run_refuses_a_simulation_too_large_before_it_starts(cli, tmp_path, no_simulation, override, words):
    out = tmp_path / "r"
    code, _, stderr = cli("run", SEED000, "--set", override, "-o", out)
    one_error(code, stderr, *words)
    assert not out.exists()


def test_the_trajectory_duration_is_bounded_too(cli, tmp_path, no_simulation):
    """Without process.duration_s the trajectory's duration is simulated: die-zigzag's 506 s at 20 kHz."""
    from finplan.backends.sim import MAX_STEPS, SimBackend
    from finplan.planning import plan

    r = load_recipe(RECIPES / "die-zigzag.yaml", ["process.rate_hz=20000"])
    with pytest.raises(RecipeError, match=r"the trajectory's duration \(process.duration_s not set\) 506\.3\d* s x "
                                          r"process\.rate_hz 20000 Hz = 10,126,\d{3} simulated steps"):
        SimBackend().check_plan(plan(r))
    SimBackend().check_recipe(r)  # the recipe alone cannot tell
    code, _, stderr = cli("run", RECIPES / "die-zigzag.yaml", "--set", "process.rate_hz=20000", "-o", tmp_path / "r")
    one_error(code, stderr, f"more than the sim backend's {MAX_STEPS:,}")
    # every recipe of recipes/ stays well inside (the longest, die-zigzag, is 506,305 steps)
    SimBackend().check_plan(plan(load_recipe(RECIPES / "die-zigzag.yaml")))


def test_sim_summary_keys_are_the_summary_it_returns():
    from finplan.backends.sim import SUMMARY_KEYS
    from finplan.sim.engine import simulate
    from finplan.sim.paths import straight_pass
    from finplan.sim.spec import ProcessSpec, RemovalSpec

    res = simulate(straight_pass(length_mm=1.0, feed_mm_s=20.0),
                   ProcessSpec(duration_s=0.05, removal=RemovalSpec(patch_mm=0.2, resolution_um=20)), None, 0)
    assert tuple(res.summary) == SUMMARY_KEYS


def _noise_recipe(tmp_path, replicates: int = 100) -> str:
    d = yaml.safe_load(L18.read_text())
    d["surface"] = str(SURFACES / "die.json")
    keys = {"process.sensor.noise_n": [0.0, 0.1, 0.2], "process.errors.offset_mm": [0.0, 0.01, 0.02],
            "process.errors.tilt_deg": [0.0, 0.1, 0.2], "process.removal.sa_um": [8, 10, 12]}
    d["experiment"]["noise"] = {f"n{i}": {"key": k, "levels": v} for i, (k, v) in enumerate(keys.items())}
    d["experiment"].update(noise_array="full", replicates=replicates)
    path = tmp_path / "noise.yaml"
    path.write_text(yaml.safe_dump(d))
    return str(path)


def test_a_campaign_too_large_is_refused_before_any_run(cli, tmp_path, no_campaign_runs):
    out = tmp_path / "c"
    code, _, stderr = cli("taguchi", "run", _noise_recipe(tmp_path), "-o", out)
    one_error(code, stderr, "145,800 runs (18 rows x 81 noise conditions x 100 replicates)",
              "more than a campaign's 10,000", "--max-runs 145800")
    assert not (out / "campaign.sqlite").exists()


def test_the_campaign_size_bound_has_an_override(tmp_path):
    from finplan.campaign.runner import MAX_RUNS, check_size

    r = load_recipe(_noise_recipe(tmp_path, replicates=2))
    design = r.experiment.design(default_seed=r.seed)
    assert design.n_runs * design.n_outer * design.replicates == 2916 <= MAX_RUNS
    check_size(r, design)
    with pytest.raises(DesignError, match=r"2,916 runs .* more than a campaign's 1,000"):
        check_size(r, design, 1000)
    check_size(r, design, None)


def test_max_runs_sets_the_bound(cli, tmp_path, no_campaign_runs):
    code, _, stderr = cli("taguchi", "run", L18, "--max-runs", "10", "-o", tmp_path / "c")
    one_error(code, stderr, "18 runs (18 rows x 1 noise condition x 1 replicate), more than a campaign's 10",
              "--max-runs 18")
    assert not (tmp_path / "c").exists()


def test_a_campaign_of_oversized_runs_is_refused_before_any_run(cli, tmp_path, no_campaign_runs):
    out = tmp_path / "c"
    code, _, stderr = cli("taguchi", "run", L18, "--set", "experiment.replicates=100", "--set",
                          "process.duration_s=1e9", "-o", out)
    one_error(code, stderr, "1,000,000,000,000 simulated steps", "(run 1.1: ", "1791 more are invalid too",
              "no run was started")
    assert not (out / "campaign.sqlite").exists()


# --- D14: the response and every variant's plan, checked before the first run --------------------------


def test_a_response_the_backend_does_not_report_is_refused_before_any_run(cli, tmp_path, no_campaign_runs):
    out = tmp_path / "c"
    code, _, stderr = cli("taguchi", "run", L18, "--set", "experiment.response=ra_mu", "-o", out)
    one_error(code, stderr, "experiment.response: 'ra_mu' is not in the summary of backend 'sim'",
              "did you mean 'ra_um'?", "no run was started")
    assert not (out / "campaign.sqlite").exists()


def test_a_level_whose_plan_breaks_a_machine_limit_is_refused_before_any_run(cli, tmp_path, no_campaign_runs):
    out = tmp_path / "c"
    code, _, stderr = cli("taguchi", "run", L18, "--set", "machine.max_feed_mm_s=30", "-o", out)
    one_error(code, stderr, "feed 37.5 mm/s", "exceeds machine.max_feed_mm_s 30",
              "(run 9: tool_diameter_mm=4, path_pattern=zigzag, feed_mm_s=37.5", "run 18 is invalid too",
              "no run was started")
    assert not (out / "campaign.sqlite").exists()


def test_a_level_over_the_force_limit_is_refused_before_any_path_is_planned(tmp_path, monkeypatch):
    """The cheap checks of every variant come first: no plan is made for a campaign refused by a level
    (a regression test of the order of the checks: the plans checked before the first run are new)."""
    import finplan.campaign.plans as plans
    from finplan.campaign.runner import run_campaign

    def shared_plan(_r):
        raise AssertionError("a plan was made")

    monkeypatch.setattr(plans, "shared_plan", shared_plan)
    r = load_recipe(L18, ["machine.max_force_n=1.5", "experiment.factors.force_n.levels=[0.5,1,1.7]"])
    with pytest.raises(LimitError, match=r"force 1\.7 N exceeds machine\.max_force_n 1\.5 \(run 3: "
                                         r".*no run was started"):
        run_campaign(r, tmp_path / "c", "sim", executor="inline")
    assert not (tmp_path / "c" / "campaign.sqlite").exists()


def test_a_valid_campaign_still_runs(tmp_path):
    """The checks before the first run leave a valid campaign alone (a cheap L18: 18 short runs, inline)."""
    from finplan.campaign.runner import run_campaign

    r = load_recipe(L18, ["path.order=3", "path.region.box_mm=[[-1,-1],[1,1]]", "process.removal.patch_mm=0.4",
                          "process.removal.resolution_um=40",
                          "process.duration_s=0.3"])
    res = run_campaign(r, tmp_path / "c", "sim", executor="inline", keep_run_files=False)
    assert res.counts == {"done": 18}


def test_a_measured_campaign_checks_every_plan_before_the_first_part(tmp_path, monkeypatch):
    """A measured campaign runs one part at a time and waits for its measurement: a level whose plan breaks
    a machine: limit is refused before the first part is set up, not at its turn."""
    import finplan.campaign.single as single
    from finplan.campaign.measured import run_measured
    from finplan.recipe import recipe_from_dict

    def run_recipe(*_a, **_k):
        raise AssertionError("a run started")

    monkeypatch.setattr(single, "run_recipe", run_recipe)
    exp = {"array": "L4", "source": "measured", "response": "ra_um", "goal": "smaller", "randomize": False,
           "measure": {"ra_um": {"min": 0, "max": 50}},
           "factors": {"feed_mm_s": {"key": "motion.feed_mm_s", "levels": [10, 80]},
                       "stepover_mm": {"key": "path.stepover_mm", "levels": [1.0, 1.5]}}}
    r = recipe_from_dict({
        "name": "measured", "surface": str(SURFACES / "die.json"), "tool": {"diameter_mm": 4},
        "path": {"pattern": "zigzag", "stepover_mm": 1.0, "region": {"box_mm": [[-3, -3], [3, 3]]}},
        "motion": {"feed_mm_s": 20, "accel_mm_s2": 500}, "machine": {"max_feed_mm_s": 50},
        "experiment": exp})
    with pytest.raises(LimitError, match=r"exceeds machine\.max_feed_mm_s 50.*\(run 3: feed_mm_s=80.*run 4 is "
                                         r"invalid too\); no run was started"):
        run_measured(r, tmp_path / "c", "sim")
    assert not (tmp_path / "c" / "campaign.sqlite").exists()


def test_robot_programs_check_their_approach_and_retract_against_the_workspace(cli, tmp_path):
    """A URScript program's approach and retract (safe_height_mm back along the tool axis, not in the
    trajectory) against machine.workspace_mm: the saddle's path tops at z 6.7 mm, its approach at 13.3."""
    robot = ["--set", "robot={model: ur10, base: {xyz_mm: [-660, 0, -112]}}"]
    out = tmp_path / "p.script"
    code, _, stderr = cli("path", "generate", SADDLE, "-o", out, *robot,
                          "--set", "machine.workspace_mm=[[-100,-100,-20],[100,100,10]]")
    line = one_error(code, stderr, "approach/retract z 13.2629 mm at (x 47.7308, y -58.54, z 13.2629 mm) and 1 more "
                                   "point exceeds machine.workspace_mm max z 10", "nothing was written")
    assert "path point" not in line
    assert not out.exists()


def test_lift_points_are_the_robot_programs_approach_and_retract():
    from finplan.limits import lift_points_mm
    from finplan.planning import plan
    from finplan.program.robotprog import approach_retract_T, tool_poses_T

    tr = plan(load_recipe(RECIPES / "die-hilbert4.yaml")).trajectory
    app, ret = approach_retract_T(tool_poses_T(tr), 12.5)
    np.testing.assert_allclose(lift_points_mm(tr, 12.5), [app[:3, 3], ret[:3, 3]], atol=1e-9)


def test_program_backends_declare_their_summary_keys(tmp_path):
    """A campaign on the gcode backend with a misspelt response would stream every program to the machine
    and then fail each run: its summary keys are declared, and the response is refused before any run."""
    from finplan.backends.base import RunOptions
    from finplan.backends.gcode import GcodeBackend
    from finplan.backends.ur import URBackend
    from finplan.campaign.runner import _plan_runs, check_response
    from finplan.planning import plan

    r = load_recipe(SADDLE)
    res = GcodeBackend().run(plan(r), RunOptions(out_dir=tmp_path / "g"))
    assert set(res.summary) <= set(GcodeBackend.summary_keys)
    assert {"force_mean_n", "ra_um", "program_lines", "contact_samples"} <= set(URBackend.summary_keys)
    camp = load_recipe(L18, ["experiment.response=ra_mu"])
    with pytest.raises(DesignError, match=r"'ra_mu' is not in the summary of backend 'gcode' \(did you mean 'ra_um'"):
        check_response(camp, _plan_runs(camp), GcodeBackend(), "gcode")
    check_response(load_recipe(L18), _plan_runs(load_recipe(L18)), GcodeBackend(), "gcode")
