"""Issue 16, what the first pass left: SIGTERM to ``taguchi run`` itself, the stored recipe of a measured
campaign, trajectory JSON read strictly, temporary run folders of timed-out runs.

* SIGTERM to the campaign's own process stops its workers (a hardware run feed-holds first, see
  test_reliability_stream.py), records the stopped runs, prints one ``Error:`` line and exits 143; the store
  stays consistent and the same command resumes it.
* ``taguchi sheet DIR`` reads the recipe kept in the store through finplan.yamlio's bounded loader.
* A trajectory JSON nested too deeply, with a number beyond the float range or a non-finite value is one
  ``Error:`` line, exit 2.
* The temporary folders (``runs/.KEY.*.part``) of runs that timed out are gone when the campaign ends.

Every wait is an upper bound that returns as soon as its condition holds.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from campaign_fakes import FakeBackend, fake_plan
from conftest import RECIPES, ROOT, SURFACES
from finplan.recipe import recipe_from_dict

BOUND_S = 120.0  # upper bound of every wait: generous for a loaded 2-core machine


def _wait_for(cond, timeout_s: float = BOUND_S) -> bool:
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.02)
    return bool(cond())


def one_error_line(stderr: str) -> str:
    lines = [x for x in stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), stderr
    assert "Traceback" not in stderr and "RuntimeWarning" not in stderr, stderr
    return lines[0]


def _stages(folder: Path) -> list[str]:
    runs = folder / "runs"
    return sorted(p.name for p in runs.iterdir() if p.name.endswith(".part")) if runs.is_dir() else []


# --- SIGTERM to taguchi run --------------------------------------------------------------------------------


@pytest.mark.parametrize("sig, code, why", [(signal.SIGTERM, 143, "terminated (SIGTERM)"),
                                           (signal.SIGINT, 130, "interrupted (Ctrl-C)")])
def test_sigterm_or_ctrl_c_to_taguchi_run_stops_its_workers_and_exits_with_one_line(tmp_path, sig, code, why):
    out = tmp_path / "c"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    err = tmp_path / "stderr.txt"
    with open(err, "wb") as fh:  # a file, not a pipe: nothing blocks on a full pipe
        proc = subprocess.Popen([sys.executable, "-m", "finplan", "taguchi", "run", str(RECIPES / "grinding-l18.yaml"),
                                 "--backend", "sim", "-o", str(out), "--jobs", "2"], env=env,
                                stdout=subprocess.DEVNULL, stderr=fh,
                                # a runner started in the background ignores SIGINT, and a child inherits that
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        # one run recorded: the others are under way in the two workers (or about to be)
        assert _wait_for(lambda: proc.poll() is not None or (out / "runs").is_dir() and any(
            not p.name.startswith(".") for p in (out / "runs").iterdir())), "no run finished"
        assert proc.poll() is None, err.read_text()
        proc.send_signal(sig)
        proc.wait(timeout=BOUND_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = err.read_text()
    assert proc.returncode == code, stderr
    line = one_error_line(stderr)
    assert line.startswith(f"Error: {why}: the campaign stopped with "), line
    assert "run the same command again to resume it" in line
    assert _stages(out) == []  # the stopped runs' temporary folders are gone
    con = sqlite3.connect(out / "campaign.sqlite")
    try:
        rows = con.execute("SELECT key, status, summary, error FROM runs WHERE row > 0").fetchall()
    finally:
        con.close()
    assert len(rows) == 18
    statuses = {status for _, status, _, _ in rows}
    assert "running" not in statuses and statuses <= {"pending", "done", "failed"}, rows
    assert all(summary is not None for _, status, summary, _ in rows if status == "done")
    assert all(why in error for _, status, _, error in rows if status == "failed")
    done = sorted(k for k, status, _, _ in rows if status == "done")
    # every done run has its folder (a run that finished as the signal came may have one too: it runs again)
    assert set(done) <= {p.name for p in (out / "runs").iterdir()}
    assert f"with {len(done)} of 18 runs done" in line
    assert (out / "results.csv").is_file()


def test_a_terminated_campaign_is_resumed_where_it_stopped(tmp_path, monkeypatch):
    """In-process: SIGTERM during the third run; the next call runs only what was not done."""
    from finplan.campaign.runner import STOPPED_ERROR, run_campaign
    from finplan.campaign.store import CampaignStore
    from finplan.errors import Terminated

    r = _l4()
    seen: list[str] = []

    def progress(ev) -> None:
        seen.append(ev.key)
        if len(seen) == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # raised in this (main) thread, before the third run ends

    out = tmp_path / "c"
    with pytest.raises(Terminated) as info:
        run_campaign(r, out, FakeBackend, planner=fake_plan, executor="inline", progress=progress)
    assert info.value.exit_code == 143 and "stopped with 2 of 4 runs done" in str(info.value)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # put back
    with CampaignStore(out, None) as store:
        counts = store.counts()
        errors = {x.error for x in store.runs() if x.status == "failed"}
    assert counts.get("done") == 2 and "running" not in counts, counts
    assert errors <= {STOPPED_ERROR}
    log = tmp_path / "runs.log"
    monkeypatch.setenv("FINPLAN_FAKE_LOG", str(log))
    again = run_campaign(r, out, FakeBackend, planner=fake_plan, executor="inline")
    assert again.counts == {"done": 4} and again.skipped == 2 and len(log.read_text().splitlines()) == 2


def _l4(hang: dict | None = None):
    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
               "mode": {"ok": {"process.gains": {}}, "slow": {"process.gains": hang or {}}}}
    return recipe_from_dict({"name": "camp", "surface": str(SURFACES / "die.json"),
                             "machine": {"max_feed_mm_s": 50},
                             "experiment": {"array": "L4", "response": "ra_um", "goal": "smaller",
                                            "factors": factors}})


# --- temporary run folders of timed-out runs ---------------------------------------------------------------


def test_timed_out_runs_leave_no_temporary_folder_when_the_campaign_ends(tmp_path):
    from finplan.campaign.runner import run_campaign

    out = tmp_path / "c"
    res = run_campaign(_l4({"fake_hang": 120}), out, FakeBackend, planner=fake_plan, executor="local", jobs=1,
                       timeout_s=2.0)
    assert res.counts == {"done": 2, "timeout": 2}, [x.error for x in res.failed]
    assert _stages(out) == []
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(x.key for x in res.runs if x.status == "done")


# --- the recipe kept in a measured campaign's store ----------------------------------------------------------


def _measured_folder(tmp_path) -> Path:
    from finplan.campaign.measured import run_measured
    from test_campaign_measured import measured_recipe

    out = tmp_path / "camp"
    res = run_measured(measured_recipe(), out, "gcode", ask=lambda req: None)
    assert res.waiting
    return out


def _set_stored_recipe(folder: Path, text: str) -> None:
    con = sqlite3.connect(folder / "campaign.sqlite")
    try:
        con.execute("UPDATE meta SET value = ? WHERE key = 'recipe_yaml'", (text,))
        con.commit()
    finally:
        con.close()


@pytest.mark.parametrize("damage", ["deep", "duplicate", "recursive"])
def test_the_stored_recipe_is_read_through_the_bounded_loader(tmp_path, cli, damage):
    out = _measured_folder(tmp_path)
    con = sqlite3.connect(out / "campaign.sqlite")
    text = con.execute("SELECT value FROM meta WHERE key = 'recipe_yaml'").fetchone()[0]
    con.close()
    bad = {"deep": "bogus: " + "[" * 20000 + "]" * 20000 + "\n" + text,
           "duplicate": text + "name: other\n",
           "recursive": "bogus: &a [*a]\n" + text}[damage]
    _set_stored_recipe(out, bad)
    code, _, stderr = cli("taguchi", "sheet", out, "-o", tmp_path / "sheet.html")
    assert code == 2, stderr
    line = one_error_line(stderr)
    assert "campaign.sqlite: recipe_yaml" in line, line
    assert not (tmp_path / "sheet.html").exists()


# --- trajectory JSON --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trajectory_doc(tmp_path_factory) -> dict:
    from typer.testing import CliRunner

    from finplan.cli import app

    p = tmp_path_factory.mktemp("traj") / "p.json"
    res = CliRunner().invoke(app, ["path", "generate", str(RECIPES / "die-hilbert4.yaml"), "-o", str(p)])
    assert res.exit_code == 0, res.stderr
    return json.loads(p.read_text())


def _bad_trajectory(doc: dict, case: str) -> str:
    cols = doc["columns"]
    if case == "deep":
        return "[" * 100000 + "]" * 100000
    if case == "deep-in-meta":
        text = json.dumps({**doc, "meta": {"x": 0}})
        assert '{"x": 0}' in text
        return text.replace('{"x": 0}', '{"x": ' + "[" * 100000 + "]" * 100000 + "}")
    rows = [list(r) for r in doc["rows"]]
    if case == "huge-int":
        rows[0][cols.index("x_mm")] = 10 ** 400
    elif case == "nan-extra-column":
        rows[3][cols.index("s_mm")] = float("nan")
    elif case == "overflow-float":
        text = json.dumps({**doc, "rows": rows})
        assert f"[{json.dumps(rows[2][0])}," in text
        return text.replace(f"[{json.dumps(rows[2][0])},", "[1e400,", 1)
    elif case == "overflow-in-meta":
        return json.dumps({**doc, "meta": {**doc["meta"], "spacing_spread": 7.25}}).replace("7.25", "-1e400")
    elif case == "infinity-in-meta":
        return json.dumps({**doc, "meta": {**doc["meta"], "spacing_spread": float("inf")}})
    return json.dumps({**doc, "rows": rows})


@pytest.mark.parametrize("case", ["deep", "deep-in-meta", "huge-int", "nan-extra-column", "overflow-float",
                                  "overflow-in-meta", "infinity-in-meta"])
def test_a_trajectory_json_that_is_not_strict_finite_json_is_one_line_exit_2(tmp_path, cli, trajectory_doc, case):
    p = tmp_path / "t.json"
    p.write_text(_bad_trajectory(trajectory_doc, case))
    code, _, stderr = cli("path", "stats", p)
    assert code == 2, stderr
    assert str(p) in one_error_line(stderr)


def test_a_good_trajectory_json_still_reads(tmp_path, cli, trajectory_doc):
    p = tmp_path / "t.json"
    p.write_text(json.dumps(trajectory_doc))
    code, _, stderr = cli("path", "stats", p)
    assert code == 0, stderr


# --- SIGTERM to a measured campaign waiting at its prompt ------------------------------------------------------


def test_sigterm_at_the_prompt_of_a_measured_campaign_is_one_line_exit_143_and_loses_nothing(tmp_path):
    import pty

    from finplan.campaign.measured import status
    from test_campaign_measured import Controller, programs_streamed, write_recipe

    recipe_file = write_recipe(tmp_path)
    out = tmp_path / "camp"
    with Controller() as emu:
        master, slave = pty.openpty()
        env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200", PYTHONPATH=str(ROOT / "src"),
                   PYTHONFAULTHANDLER="1")  # a hang is reported with the child's stacks (SIGABRT below)
        proc = subprocess.Popen([sys.executable, "-m", "finplan", "taguchi", "run", str(recipe_file), "-b", "gcode",
                                 "--port", emu.url, "--execute", "-o", str(out)],
                                stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=ROOT,
                                preexec_fn=lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL))
        os.close(slave)
        try:
            seen = b""

            def prompted(what: bytes) -> bool:
                nonlocal seen
                while what not in seen:
                    chunk = os.read(proc.stdout.fileno(), 4096)
                    if not chunk:
                        return False
                    seen += chunk
                return True

            assert prompted(b"ra_um in"), seen
            proc.send_signal(signal.SIGTERM)  # waiting for run 1's measurement
            try:
                _, err = proc.communicate(timeout=BOUND_S)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGABRT)
                _, err = proc.communicate(timeout=BOUND_S)
                pytest.fail("no exit after SIGTERM at the prompt; the child's stacks:\n" + err.decode()[-8000:])
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            os.close(master)
        stderr = err.decode()
        assert proc.returncode == 143, stderr
        assert one_error_line(stderr).startswith("Error: terminated (SIGTERM)")
        assert programs_streamed(emu) == 1
        st = status(out)
        assert (st["done"], st["measured"]) == (1, 0), st
