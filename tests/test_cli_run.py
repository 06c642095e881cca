"""``finplan run``: one run on a backend, its folder, dry runs, --execute, bad input."""

from __future__ import annotations

import json

import pytest
import yaml

from campaign_fakes import install_gcode_writer
from conftest import RECIPES
from finplan.recipe import load_recipe
from grbl_emulator import GrblEmulator

L18 = RECIPES / "grinding-l18.yaml"
# a cheap variant of the L18 recipe: a 3rd-order Hilbert on a small region, a small roughness patch
CHEAP = ["--set", "path.order=3", "--set", "path.region.box_mm=[[-1,-1],[1,1]]",
         "--set", "process.removal.patch_mm=0.4", "--set", "process.removal.resolution_um=20"]


def test_run_on_sim_writes_the_run_folder(cli, tmp_path):
    out = tmp_path / "run"
    code, stdout, stderr = cli("run", L18, "--backend", "sim", "-o", out, *CHEAP)
    assert code == 0, stderr
    assert "ra_um" in stdout
    for name in ("recipe.resolved.yaml", "summary.json", "trace.csv", "backend.log"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    for key in ("force_mean_n", "ra_um", "duration_s", "wall_s", "sa_before_um", "removal_cv"):
        assert key in summary
    assert (out / "trace.csv").read_text().startswith("t_s,")
    # the summary's force figures are those of the written trace over the contact phase (the trace may be
    # a subsample of the control steps: its mean agrees closely, its extremes cannot exceed the summary's)
    import numpy as np
    import pandas as pd

    tr = pd.read_csv(out / "trace.csv")
    m = tr["t_s"] >= summary["contact_start_s"]
    assert m.sum() > 100
    assert tr["force_n"][m].mean() == pytest.approx(summary["force_mean_n"], rel=1e-3)
    assert np.ptp(tr["force_n"][m]) <= summary["force_pp_n"] + 1e-6
    assert (tr["force_n"] - tr["force_cmd_n"])[m].abs().max() <= summary["force_max_abs_error_n"] + 1e-6
    assert tr["t_s"].iloc[-1] == pytest.approx(summary["duration_s"], abs=0.01)
    # the exact inputs: reading recipe.resolved.yaml back gives the same recipe
    again = load_recipe(out / "recipe.resolved.yaml")
    assert again.path.order == 3 and again == load_recipe(L18, [s for s in CHEAP if s != "--set"])


def test_run_json_summary(cli):
    from finplan.campaign.single import run_recipe

    code, stdout, _ = cli("run", L18, *CHEAP, "--format", "json")
    assert code == 0
    printed = json.loads(stdout)
    # what the CLI prints is the library's run of the same recipe (deterministic: same seed, same bytes)
    lib = run_recipe(load_recipe(L18, [s for s in CHEAP if s != "--set"]), "sim").result.summary
    printed.pop("wall_s", None)
    assert {k: v for k, v in lib.items() if k != "wall_s"} == pytest.approx(printed, nan_ok=True)
    assert printed["ra_um"] > 0 and printed["sa_after_um"] < printed["sa_before_um"]


@pytest.mark.parametrize("sets, message", [
    (["path.order=abc"], "path.order: must be an integer, got 'abc'"),
    (["motion.feed_mm_s=-3"], "motion.feed_mm_s: must be > 0, got -3"),
    (["motion.fed_mm_s=3"], "unknown key 'fed_mm_s' in motion (did you mean 'feed_mm_s'?)"),
    (["path.order"], "expected dotted.key=value"),
])
def test_bad_set_is_one_line_exit_2_and_nothing_written(cli, tmp_path, sets, message):
    out = tmp_path / "run"
    code, stdout, stderr = cli("run", L18, "-o", out, *[x for s in sets for x in ("--set", s)])
    assert code == 2
    assert stderr.startswith("Error: ") and message in stderr and stderr.count("\n") == 1
    assert not out.exists()


def test_limit_violation_exit_2_keeps_what_was_there(cli, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"old": 1}\n')
    code, _, stderr = cli("run", L18, "-o", out, *CHEAP, "--set", "machine.max_force_n=1.5",
                          "--set", "process.force_n=1.7")  # within the actuator's 1.95 N, beyond the machine's
    assert code == 2
    assert "force 1.7 N exceeds machine.max_force_n 1.5" in stderr and "nothing was sent" in stderr
    assert (out / "summary.json").read_text() == '{"old": 1}\n'
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_workspace_violation_names_the_path_point(cli):
    code, _, stderr = cli("run", L18, *CHEAP, "--set", "machine.workspace_mm=[[-70,-60,-20],[70,60,1]]")
    assert code == 2
    assert "workspace z" in stderr and "at path point" in stderr and "machine.workspace_mm max z 1" in stderr


def test_dry_run_plans_checks_and_writes_nothing(cli, tmp_path):
    out = tmp_path / "run"
    code, stdout, _ = cli("run", L18, "-o", out, *CHEAP, "--dry-run")
    assert code == 0
    assert stdout.startswith("# dry run of") and "within machine limits (feed, accel, force, workspace)" in stdout
    assert not out.exists()


def test_unknown_backend(cli):
    code, _, stderr = cli("run", L18, "--backend", "simm")
    assert code == 2 and "unknown backend 'simm' (did you mean 'sim'?)" in stderr


def test_gcode_dry_run_prints_the_program(cli, monkeypatch):
    install_gcode_writer(monkeypatch)
    code, stdout, _ = cli("run", L18, *CHEAP, "--backend", "gcode", "--dry-run", "--port", "tcp://127.0.0.1:9")
    assert code == 0
    assert "G1" in stdout and "this backend moves real hardware: the real run needs --execute" in stdout
    assert "would stream" in stdout


def test_gcode_streams_only_with_execute(cli, monkeypatch, tmp_path):
    install_gcode_writer(monkeypatch)
    out = tmp_path / "run"
    fast = ["--set", "path.order=2"]
    with GrblEmulator() as emu:
        code, _, stderr = cli("run", L18, *CHEAP, *fast, "--backend", "gcode", "-o", out, "--port", emu.url)
        assert code == 2 and "moves real hardware" in stderr and "--execute" in stderr
        assert emu.received == [] and not (out / "program.ngc").exists()
        code, stdout, stderr = cli("run", L18, *CHEAP, *fast, "--backend", "gcode", "-o", out, "--port", emu.url,
                                   "--execute")
        assert code == 0, stderr
    program = (out / "program.ngc").read_text()
    from finplan.backends.grbl import prepare_program

    assert emu.received == [l.text for l in prepare_program(program)]
    assert not emu.overflowed
    for name in ("stream.log", "summary.json", "trace.csv", "recipe.resolved.yaml"):
        assert (out / name).is_file()


def test_gcode_stream_error_exit_1_log_kept(cli, monkeypatch, tmp_path):
    install_gcode_writer(monkeypatch)
    out = tmp_path / "run"
    with GrblEmulator(travel_mm=(0.5, 100, 100)) as emu:
        code, _, stderr = cli("run", L18, *CHEAP, "--backend", "gcode", "-o", out, "--port", emu.url, "--execute")
    assert code == 1 and "ALARM:2" in stderr
    assert "< ALARM:2" in (out / "stream.log").read_text()
    assert not (out / "summary.json").exists()


def test_recipe_text_cannot_inject_a_program_line(cli, tmp_path):
    """A recipe name with a newline and % must not become a G-code line."""
    recipe = yaml.safe_load(L18.read_text())
    recipe["name"] = "evil\nG0 X999 Y999 Z-50\n% (\nM2"
    recipe["surface"] = str(RECIPES.parent / "surfaces" / "die.json")
    path = tmp_path / "evil.yaml"
    path.write_text(yaml.safe_dump(recipe))
    out = tmp_path / "run"
    with GrblEmulator() as emu:
        code, _, stderr = cli("run", path, *CHEAP, "--backend", "gcode", "-o", out, "--port", emu.url, "--execute")
        assert code == 0, stderr
    program = (out / "program.ngc").read_text()
    lines = [l.strip() for l in program.splitlines()]
    assert "G0 X999 Y999 Z-50" not in lines and "M2" == [l for l in lines if l.startswith("M")][-1]
    assert lines.count("%") <= 2 and all(l == "%" or "%" not in l.split("(")[0] for l in lines)
    assert not any("X999" in l for l in emu.received)


def test_single_run_timeout(tmp_path):
    import time

    from campaign_fakes import FakeBackend, fake_plan
    from finplan.campaign.single import run_recipe
    from finplan.errors import BackendError
    from finplan.recipe import recipe_from_dict

    r = recipe_from_dict({"surface": str(RECIPES.parent / "surfaces" / "die.json"),
                          "process": {"gains": {"fake_hang": 300}}})
    t0 = time.perf_counter()
    with pytest.raises(BackendError, match="backend 'fake' timed out after 0.3 s"):
        run_recipe(r, FakeBackend, tmp_path / "run", timeout_s=0.3, planner=fake_plan)
    assert time.perf_counter() - t0 < 150  # it gave up long before the 300 s hang ended
    assert not (tmp_path / "run" / "summary.json").exists()


def test_a_failed_run_leaves_no_empty_run_folder(tmp_path):
    from finplan.campaign.single import run_recipe
    from finplan.errors import BackendError

    class Boom:
        name, version = "boom", "0"

        from finplan.backends.base import Capabilities

        capabilities = Capabilities(simulate=True)

        def run(self, plan, options):
            raise RuntimeError("backend exploded")

    out = tmp_path / "run"
    r = load_recipe(RECIPES / "sim-seed000-pidff.yaml")
    with pytest.raises(BackendError, match="backend exploded"):
        run_recipe(r, Boom(), out)
    assert not out.exists()
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    from finplan.errors import InputError

    with pytest.raises(InputError, match="holds keep.txt"):  # not a run folder: refused before the run (D16)
        run_recipe(r, Boom(), out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
