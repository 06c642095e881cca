"""Issue 16, the campaign store and the run folders: D8 (store and lock errors), D15 (a failed run leaves a
partial folder), D16 (old and new files mixed).

Run folders are written whole or not at all and replace only an empty folder or an earlier run's; a campaign
folder must be new, empty or a campaign's; store failures are one ``Error:`` line (exit 1 for a failed
write, 2 for a damaged store or an unusable folder).  Resource limits are set in subprocesses
(``RLIMIT_FSIZE``); as root, permissions are enforced by dropping CAP_DAC_OVERRIDE from the child.
"""

from __future__ import annotations

import ctypes
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from campaign_fakes import FakeBackend, fake_plan
from conftest import SURFACES
from finplan.backends.base import Capabilities, RunResult
from finplan.campaign.runner import run_campaign
from finplan.campaign.single import run_recipe
from finplan.campaign.store import CampaignStore
from finplan.errors import FinplanError, InputError
from finplan.recipe import recipe_from_dict

SMALL_YAML = f"""\
recipe: 1
name: small-l4
seed: 0
surface: {SURFACES / 'die.json'}
tool: {{diameter_mm: 4, contact_angle_deg: 10}}
path: {{pattern: hilbert, order: 3, region: {{box_mm: [[-1, -1], [1, 1]]}}}}
motion: {{feed_mm_s: 12.5, accel_mm_s2: 500, jerk_mm_s3: 5000, profile: trapezoid}}
process:
  force_n: 1.111
  controller: pidff
  actuator: {{kind: torque-motor}}
  rate_hz: 1000
  removal: {{patch_mm: 0.4, resolution_um: 20}}
machine: {{max_feed_mm_s: 50, max_accel_mm_s2: 1000, max_force_n: 1.95,
          workspace_mm: [[-70, -60, -20], [70, 60, 40]]}}
experiment:
  array: L4
  response: ra_um
  goal: smaller
  factors:
    feed_mm_s: {{key: motion.feed_mm_s, levels: [12.5, 25]}}
    force_n: {{key: process.force_n, levels: [0.556, 1.111]}}
"""


def small_recipe(**machine):
    return recipe_from_dict({
        "name": "camp", "surface": str(SURFACES / "die.json"), "machine": machine or {"max_feed_mm_s": 100},
        "experiment": {"array": "L4", "response": "ra_um", "goal": "smaller",
                       "factors": {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
                                   "force": {"key": "process.force_n", "levels": [0.556, 1.111]}}}})


def campaign(folder, backend=FakeBackend, **kw):
    return run_campaign(small_recipe(), folder, backend, planner=fake_plan, executor="inline", **kw)


def finplan(*args, cwd, fsize=None, no_dac=False, timeout=120):
    """``python -m finplan ARGS`` in a subprocess; ``fsize``: RLIMIT_FSIZE [bytes]; ``no_dac``: without the
    capability that lets root ignore permissions.  Returns (code, stdout, stderr)."""
    def pre():
        if fsize is not None:
            import resource

            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
        if no_dac:
            libc = ctypes.CDLL(None, use_errno=True)
            for cap in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH: dropped from the bounding set
                libc.prctl(24, cap, 0, 0, 0)  # PR_CAPBSET_DROP

    env = dict(os.environ, FINPLAN_TEST="1")
    proc = subprocess.run([sys.executable, "-m", "finplan", *map(str, args)], cwd=cwd, env=env, preexec_fn=pre,
                          capture_output=True, text=True, timeout=timeout)
    return proc.returncode, proc.stdout, proc.stderr


def one_error_line(stderr: str) -> str:
    lines = [l for l in stderr.splitlines() if l.strip()]
    assert "Traceback" not in stderr and len(lines) == 1 and lines[0].startswith("Error: "), stderr
    return lines[0]


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def permissions_bind() -> bool:
    """True when a read-only folder stops this test's subprocesses (not root, or root without CAP_DAC_OVERRIDE)."""
    if os.geteuid() != 0:
        return True
    probe = subprocess.run(["sh", "-c", "grep CapBnd /proc/self/status"], capture_output=True, text=True,
                           preexec_fn=lambda: ctypes.CDLL(None).prctl(24, 1, 0, 0, 0))
    return probe.returncode == 0 and not (int(probe.stdout.split()[1], 16) >> 1) & 1


# --- D8: the campaign store --------------------------------------------------------------------------------


def test_store_write_beyond_the_file_size_limit_is_a_write_error_not_a_rollback_error(tmp_path):
    """The report's ``cannot rollback - no transaction is active``: SQLite ends the transaction itself on an
    I/O error; the store's own rollback must not mask it, and the error is one WriteError (exit 1)."""
    code = (f"import resource, sys\n"
            f"from finplan.campaign.store import CampaignStore\n"
            f"resource.setrlimit(resource.RLIMIT_FSIZE, (40000, resource.RLIM_INFINITY))\n"
            f"try:\n"
            f"    CampaignStore({str(tmp_path / 'c')!r}, 'fp', meta={{'recipe_yaml': 'x' * 200000}})\n"
            f"except Exception as exc:\n"
            f"    print(type(exc).__name__, getattr(exc, 'exit_code', None), exc)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stderr == "" and out.stdout.startswith("WriteError 1 "), out.stdout + out.stderr
    assert "disk I/O error" in out.stdout and "ulimit -f" in out.stdout


@pytest.mark.parametrize("fsize", [30_000, 64_000])
def test_taguchi_run_under_a_file_size_limit_is_one_error_line_exit_1(tmp_path, fsize):
    (tmp_path / "r.yaml").write_text(SMALL_YAML)
    code, _, stderr = finplan("taguchi", "run", "r.yaml", "-o", "c", cwd=tmp_path, fsize=fsize)
    line = one_error_line(stderr)
    assert code == 1 and "campaign.sqlite: cannot" in line and "ulimit -f" in line


def test_lock_that_is_a_directory_is_exit_2_before_anything(tmp_path):
    (tmp_path / "c" / ".campaign.lock").mkdir(parents=True)
    with pytest.raises(InputError, match=r"\.campaign\.lock: cannot lock the campaign folder \(Is a directory\)"):
        campaign(tmp_path / "c")
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [".campaign.lock"]


@pytest.mark.skipif(not permissions_bind(), reason="permissions do not bind this process")
@pytest.mark.parametrize("finished", [False, True])
def test_read_only_campaign_folder_is_one_error_line(tmp_path, finished):
    folder = tmp_path / "c"
    (tmp_path / "r.yaml").write_text(SMALL_YAML)
    folder.mkdir()
    if finished:
        campaign(folder)
    before = tree(folder)
    os.chmod(folder, 0o555)
    try:
        code, _, stderr = finplan("taguchi", "run", "r.yaml", "-o", "c", cwd=tmp_path, no_dac=True)
    finally:
        os.chmod(folder, 0o755)
    line = one_error_line(stderr)
    assert code == 2 and ("Permission denied" in line or "not writable" in line)
    assert tree(folder) == before


def _damage_text(folder: Path) -> None:
    """Bytes that are not UTF-8 in a stored JSON column (the pages stay valid: SQLite's check passes)."""
    p = folder / "campaign.sqlite"
    data = bytearray(p.read_bytes())
    at = data.find(b'"seed"')
    assert at > 0
    data[at:at + 6] = b"\xff\xfe\xff\xfe\xff\xfe"
    p.write_bytes(bytes(data))
    with sqlite3.connect(p) as conn:
        assert conn.execute("PRAGMA quick_check").fetchall() == [("ok",)]


def _damage_page(folder: Path) -> None:
    p = folder / "campaign.sqlite"
    size = p.stat().st_size
    with open(p, "r+b") as fh:
        fh.seek(size // 2)
        fh.write(bytes((i * 37 + 11) % 256 for i in range(512)))


@pytest.mark.parametrize("damage", [_damage_text, _damage_page])
def test_damaged_store_is_exit_2_before_any_run(tmp_path, monkeypatch, damage):
    folder = tmp_path / "c"
    campaign(folder)
    damage(folder)
    log = tmp_path / "runs.log"
    monkeypatch.setenv("FINPLAN_FAKE_LOG", str(log))
    with pytest.raises(FinplanError) as err:
        campaign(folder)
    assert err.value.exit_code == 2
    assert "campaign.sqlite: campaign store is damaged" in str(err.value)
    assert f"use another -o folder, or move {folder} away" in str(err.value)
    assert "\ufffd" not in str(err.value) and len(str(err.value)) < 400
    assert not log.exists()  # nothing ran


def test_damaged_store_through_the_cli_one_line(tmp_path, cli):
    folder = tmp_path / "c"
    campaign(folder)
    _damage_text(folder)
    code, _, stderr = cli("taguchi", "status", folder)
    assert code == 2 and "campaign store is damaged" in one_error_line(stderr)


def test_results_csv_that_is_a_directory_is_refused_before_any_run(tmp_path, monkeypatch):
    folder = tmp_path / "c"
    campaign(folder)
    (folder / "results.csv").unlink()
    (folder / "results.csv").mkdir()
    with CampaignStore(folder, None) as store:  # make the runs pending again: the campaign has work to do
        for r in store.runs():
            store.rerun(r.key)
    log = tmp_path / "runs.log"
    monkeypatch.setenv("FINPLAN_FAKE_LOG", str(log))
    with pytest.raises(InputError, match=r"results\.csv: is a folder"):
        campaign(folder)
    assert not log.exists()


# --- D15: a run folder is written whole or not at all ------------------------------------------------------


def test_run_under_a_file_size_limit_leaves_no_partial_folder(tmp_path):
    (tmp_path / "r.yaml").write_text(SMALL_YAML)
    code, _, stderr = finplan("run", "r.yaml", "-o", "r", cwd=tmp_path, fsize=64_000)
    assert code == 1 and "File too large" in one_error_line(stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.yaml"]  # no r/, no temporary folder


def test_failed_run_keeps_the_earlier_complete_run(tmp_path, monkeypatch):
    from finplan.campaign import single
    from finplan.errors import WriteError

    r = small_recipe()
    out = tmp_path / "r"
    res = run_recipe(r, FakeBackend, out, planner=fake_plan)
    assert res.files and all(p.parent == out and p.is_file() for p in res.files.values())
    before = tree(out)
    assert {"summary.json", "trace.csv", "recipe.resolved.yaml"} <= set(before)

    def full(*a, **k):
        raise WriteError(f"{out}/trace.csv: cannot write (No space left on device)")

    monkeypatch.setattr(single, "_trace_csv", full)
    with pytest.raises(WriteError):
        run_recipe(r.with_overrides({"seed": 5}), FakeBackend, out, planner=fake_plan)
    assert tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


class SentThenFailed(FakeBackend):
    """A backend that reaches a machine: it logs what it sent, then fails."""

    name = "fake-sent"
    capabilities = Capabilities(stream=True, moves_hardware=True)

    def run(self, plan, options):
        if options.out_dir is not None:
            (Path(options.out_dir) / "stream.log").write_text("> G1 X1\n< error:2\n")
        raise RuntimeError("controller said error:2")


def test_a_failed_hardware_run_keeps_its_stream_log_beside_the_earlier_run(tmp_path):
    r = small_recipe()
    out = tmp_path / "r"
    run_recipe(r, FakeBackend, out, planner=fake_plan)
    before = tree(out)
    with pytest.raises(FinplanError, match=r"error:2.*r keeps the earlier run, the log of what was sent is .*"
                                           r"r\.failed/stream\.log"):
        run_recipe(r, SentThenFailed, out, planner=fake_plan, execute=True)
    assert tree(out) == before
    assert (tmp_path / "r.failed" / "stream.log").read_text() == "> G1 X1\n< error:2\n"
    assert not (tmp_path / "r.failed" / "summary.json").exists()


# --- D16: no mixing of old and new files --------------------------------------------------------------------


def test_run_into_an_earlier_gcode_run_folder_replaces_it_whole(tmp_path, cli):
    out = tmp_path / "r"
    out.mkdir()
    for name in ("program.ngc", "stream.log", "summary.json", "trace.csv", "recipe.resolved.yaml"):
        (out / name).write_text("old\n")  # a gcode run of an earlier finplan (no manifest)
    (tmp_path / "r.yaml").write_text(SMALL_YAML)
    code, _, stderr = cli("run", tmp_path / "r.yaml", "-o", out)
    assert code == 0, stderr
    assert "(the earlier run there replaced whole)" in stderr  # said, not silent
    names = {p.name for p in out.iterdir()}
    assert "program.ngc" not in names and "stream.log" not in names
    assert {"summary.json", "trace.csv", "recipe.resolved.yaml"} <= names
    assert (out / "summary.json").read_text() != "old\n"


@pytest.mark.parametrize("foreign", ["notes.txt", "sub/"])
def test_run_into_a_folder_with_other_files_is_refused_before_the_work(tmp_path, monkeypatch, foreign):
    out = tmp_path / "r"
    out.mkdir()
    (out / "summary.json").write_text("{}\n")
    if foreign.endswith("/"):
        (out / foreign).mkdir()
    else:
        (out / foreign).write_text("mine\n")
    before = tree(out)
    log = tmp_path / "runs.log"
    monkeypatch.setenv("FINPLAN_FAKE_LOG", str(log))
    with pytest.raises(InputError, match=rf"holds {foreign.rstrip('/')}, not the files of a finplan run"):
        run_recipe(small_recipe(), FakeBackend, out, planner=fake_plan)
    assert tree(out) == before and not log.exists()


def test_cli_run_into_a_foreign_folder_one_line_exit_2(tmp_path, cli):
    out = tmp_path / "r"
    out.mkdir()
    (out / "thesis.tex").write_text("mine\n")
    (tmp_path / "r.yaml").write_text(SMALL_YAML)
    code, _, stderr = cli("run", tmp_path / "r.yaml", "-o", out)
    assert code == 2 and "thesis.tex" in one_error_line(stderr)
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]


def test_run_into_a_campaign_folder_is_refused(tmp_path):
    campaign(tmp_path / "c")
    with pytest.raises(InputError, match="is a campaign folder"):
        run_recipe(small_recipe(), FakeBackend, tmp_path / "c", planner=fake_plan)


def test_a_run_folder_of_a_plugin_backend_is_replaced_by_the_next_run(tmp_path):
    class Plugin(FakeBackend):
        def run(self, plan, options):
            res = super().run(plan, options)
            (Path(options.out_dir) / "robot.h5").write_bytes(b"data")
            return RunResult(summary=res.summary, trace=res.trace, log=res.log,
                             files={"robot.h5": Path(options.out_dir) / "robot.h5"})

    out = tmp_path / "r"
    run_recipe(small_recipe(), Plugin, out, planner=fake_plan)
    assert (out / "robot.h5").is_file()
    run_recipe(small_recipe(), FakeBackend, out, planner=fake_plan)  # the folder's manifest names robot.h5
    assert not (out / "robot.h5").exists()


def test_taguchi_run_into_a_folder_with_someone_elses_results_is_refused(tmp_path, cli):
    folder = tmp_path / "c"
    folder.mkdir()
    (folder / "results.csv").write_text("run,a,ra_um\n1,x,0.3\n")
    (tmp_path / "r.yaml").write_text(SMALL_YAML)
    code, _, stderr = cli("taguchi", "run", tmp_path / "r.yaml", "-o", folder)
    assert code == 2 and "results.csv and no campaign store" in one_error_line(stderr)
    assert tree(folder) == {"results.csv": b"run,a,ra_um\n1,x,0.3\n"}


def test_a_campaign_killed_mid_run_is_resumed_without_its_temporary_run_folders(tmp_path, monkeypatch):
    folder = tmp_path / "c"
    first = campaign(folder)
    (folder / "runs" / ".2.x1y2z3.part").mkdir()  # what a kill -9 during run 2 leaves
    (folder / "runs" / ".2.x1y2z3.part" / "summary.json").write_text("{}")
    with CampaignStore(folder, None) as store:
        store.rerun("2")
    log = tmp_path / "runs.log"
    monkeypatch.setenv("FINPLAN_FAKE_LOG", str(log))
    again = campaign(folder)
    assert first.counts == again.counts == {"done": 4} and again.skipped == 3 and len(log.read_text().splitlines()) == 1
    assert sorted(p.name for p in (folder / "runs").iterdir()) == ["1", "2", "3", "4"]


def test_restart_removes_what_the_discarded_runs_left(tmp_path):
    import shutil

    folder = tmp_path / "c"
    campaign(folder)
    shutil.copytree(folder / "runs" / "1", folder / "runs" / "9")  # a run of a larger design, restarted since
    (folder / "confirmation.json").write_text("{}\n")
    (folder / "runs" / "notes.txt").write_text("mine\n")
    res = campaign(folder, restart=True)
    assert res.executed == 4
    assert sorted(p.name for p in (folder / "runs").iterdir()) == ["1", "2", "3", "4", "notes.txt"]
    assert not (folder / "confirmation.json").exists() and (folder / "results.csv").is_file()
