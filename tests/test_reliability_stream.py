"""Issue 16, D2 and D6: a stream stopped by its timeout, SIGTERM or Ctrl-C ends with a feed hold; 127 bytes in flight.

Against the grbl emulator (tests/grbl_emulator.py) and the fake UR controller
(tests/ur_fake_controller.py) on loopback; SIGTERM and SIGINT go to a
``finplan run`` subprocess.  Every wait is an upper bound that returns as soon
as its condition holds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import RECIPES, ROOT, SURFACES
from finplan.errors import BackendError
from finplan.planning import Plan
from finplan.recipe import recipe_from_dict
from finplan.trajectory.model import Trajectory
from grbl_emulator import GrblEmulator

FAST = {"wake_s": 0.3, "hold_wait_s": 2.0, "answer_timeout_s": 20.0}
BOUND_S = 60.0  # upper bound of every wait: generous for a loaded 2-core machine


def _wait_for(cond, timeout_s: float = BOUND_S) -> bool:
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return bool(cond())


def _line_plan(recipe, n: int = 600) -> Plan:
    """A zigzag of ``n`` points at the recipe's feed: one G1 line each."""
    feed = recipe.motion.feed_mm_s
    x = np.linspace(0.0, 40.0, n)
    y = 2.0 * (np.arange(n) % 2)
    pts = np.column_stack([x, y, np.zeros(n)])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    traj = Trajectory.from_arrays(s / feed, pts, q, np.full(n, feed), np.tile([0.0, 0.0, 1.0], (n, 1)),
                                  accel_mm_s2=np.zeros(n))
    return Plan(recipe, None, None, traj)


def _gcode_recipe():
    return recipe_from_dict({"name": "stream", "surface": str(SURFACES / "die.json"),
                             "machine": {"max_feed_mm_s": 50}})


def _run_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.name.startswith("finplan-run-") and t.is_alive()}


def _no_run_thread_alive(before: set[threading.Thread]) -> bool:
    """No run thread started by this test is alive (an earlier test's abandoned sim thread may still be)."""
    return not (_run_threads() - before)


def _after_hold(log: str) -> list[str]:
    """The stream.log lines after the first feed hold."""
    lines = log.splitlines()
    at = next(i for i, ln in enumerate(lines) if "! feed hold" in ln)
    return lines[at + 1:]


def _assert_hold_then_reset(emu: GrblEmulator, log: str) -> None:
    assert _wait_for(lambda: "\x18" in emu.realtime), emu.realtime
    rt = emu.realtime
    assert "!" in rt and rt.index("!") < rt.index("\x18"), rt
    assert "! feed hold" in log and "! soft reset" in log
    assert not [ln for ln in _after_hold(log) if " > " in ln]  # no line sent after the feed hold


# --- D2: the library's timeout ------------------------------------------------------------------------------


def test_gcode_timeout_stops_the_stream_with_feed_hold_and_reset_before_returning(tmp_path):
    from finplan.campaign.single import run_recipe

    out = tmp_path / "run"
    before = _run_threads()
    with GrblEmulator(line_time_s=0.02) as emu:
        with pytest.raises(BackendError) as err:
            run_recipe(_gcode_recipe(), "gcode", out, execute=True, port=emu.url, timeout_s=1.5, extra=FAST,
                       planner=_line_plan)
        # when run_recipe returns, the streaming thread has ended: nothing more can be sent
        assert _no_run_thread_alive(before)
        log = (out / "stream.log").read_text()
        _assert_hold_then_reset(emu, log)
        total = len([ln for ln in (out / "program.ngc").read_text().splitlines() if ln.startswith("G1")])
        assert 0 < len(emu.received) < total
    message = str(err.value)
    assert message.startswith("backend 'gcode' timed out after 1.5 s; streaming stopped with ")
    assert "feed hold and soft reset sent" in message
    assert "! feed hold (timed out after 1.5 s)" in log


def test_a_backend_deaf_to_the_stop_request_is_waited_for_a_bounded_time(monkeypatch):
    import finplan.campaign.single as single
    from finplan.backends.base import Capabilities, RunResult

    release = threading.Event()

    class Deaf:
        name = "deaf"
        version = "1"
        capabilities = Capabilities(stream=True, moves_hardware=True)

        def run(self, plan, options):
            release.wait(BOUND_S)
            return RunResult(summary={})

    monkeypatch.setattr(single, "STOP_WAIT_S", 0.5, raising=False)
    r = recipe_from_dict({"name": "deaf", "surface": str(SURFACES / "die.json"), "machine": {"max_feed_mm_s": 50}})
    try:
        with pytest.raises(BackendError, match=r"backend 'deaf' timed out after 0.2 s; backend 'deaf' did not "
                                               r"stop within 0.5 s of being told to"):
            single.run_recipe(r, Deaf(), None, execute=True, timeout_s=0.2, planner=_line_plan)
    finally:
        release.set()


# --- D2: SIGTERM and Ctrl-C of `finplan run` ------------------------------------------------------------------


def _finplan_run(emu: GrblEmulator, out, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    return subprocess.Popen([sys.executable, "-m", "finplan", "run", str(RECIPES / "grinding-l18.yaml"),
                             "--backend", "gcode", "-o", str(out), "--port", emu.url, "--execute",
                             "--set", "path.order=4", *extra], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE,
                            # a runner started in the background ignores SIGINT, and a child inherits that
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _signal_mid_stream(sig: int, tmp_path):
    out = tmp_path / "run"
    with GrblEmulator(line_time_s=0.02) as emu:
        proc = _finplan_run(emu, out)
        try:
            assert _wait_for(lambda: len(emu.received) >= 20 or proc.poll() is not None), "the stream never began"
            assert proc.poll() is None, proc.communicate()[1].decode()
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=BOUND_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        log = (out / "stream.log").read_text()
        _assert_hold_then_reset(emu, log)
        assert len(emu.received) < 469
    return proc.returncode, err.decode(), log


def test_sigterm_mid_stream_holds_resets_and_exits_143(tmp_path):
    code, err, log = _signal_mid_stream(signal.SIGTERM, tmp_path)
    assert code == 143, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: terminated (SIGTERM); streaming stopped with "), err
    assert "feed hold and soft reset sent" in lines[0] and "Traceback" not in err
    assert "! feed hold (terminated (SIGTERM))" in log


def test_ctrl_c_mid_stream_holds_resets_and_exits_130(tmp_path):
    code, err, log = _signal_mid_stream(signal.SIGINT, tmp_path)
    assert code == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: interrupted; streaming stopped with "), err
    assert "! feed hold (interrupted)" in log


def test_cli_timeout_mid_stream_holds_resets_and_exits_1(tmp_path):
    out = tmp_path / "run"
    with GrblEmulator(line_time_s=0.02) as emu:
        proc = _finplan_run(emu, out, "--timeout-s", "3")
        try:
            _, err = proc.communicate(timeout=BOUND_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        log = (out / "stream.log").read_text()
        _assert_hold_then_reset(emu, log)
        assert 0 < len(emu.received) < 469
    err = err.decode()
    assert proc.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: backend 'gcode' timed out after 3 s; streaming "
                                                   "stopped with "), err
    assert "! feed hold (timed out after 3 s)" in log


# --- D2: the ur backend ---------------------------------------------------------------------------------------


def _ur_setup(monkeypatch):
    import finplan.campaign.single as single
    from test_backends_ur import plan as ur_plan
    from test_backends_ur import recipe as ur_recipe

    monkeypatch.setattr(single, "default_planner", lambda r: ur_plan(r))
    return ur_recipe()


def test_ur_timeout_stops_the_program_before_returning(tmp_path, monkeypatch):
    from finplan.campaign.single import run_recipe
    from ur_fake_controller import URFakeController

    r = _ur_setup(monkeypatch)
    out = tmp_path / "run"
    before = _run_threads()
    with URFakeController(step_s=0.05) as fake:
        with pytest.raises(BackendError) as err:
            run_recipe(r, "ur", out, execute=True, port=fake.host, timeout_s=1.5, extra={"state": "primary"})
        assert fake.dashboard == ["stop"]  # sent and answered before run_recipe returned
        assert _no_run_thread_alive(before)
        assert fake.wait_for(lambda: not fake.mode["running"])
        assert 0 < fake.moves_done < 242
    message, log = str(err.value), (out / "stream.log").read_text()
    # two clocks may run out: the library's (it asks the backend to stop) or, on a loaded machine a moment
    # before it, the backend's own from the program's start; either way the program is stopped, said once
    if message.startswith("backend 'ur' timed out after 1.5 s; run stopped on request"):
        assert message.startswith("backend 'ur' timed out after 1.5 s; run stopped on request (timed out after "
                                  "1.5 s), near trajectory point ")
        assert "! stopping the program (stop requested: timed out after 1.5 s" in log
    else:
        assert message == "backend 'ur' timed out after 1.5 s: the program was stopped"
        assert "! stopping the program (failure: backend 'ur' timed out after 1.5 s" in log
    assert message.count("timed out") == 1 + message.count("(timed out")
    assert "! dashboard: stop" in log


UR_DRIVER = """
import sys
sys.path.insert(0, {tests!r})
import finplan.campaign.single as single
from finplan.backends.ur import URBackend
from test_backends_ur import plan
single.default_planner = lambda r: plan(r)
URBackend._state_kind = staticmethod(lambda o: "primary")
sys.argv = ["finplan", "run", {recipe!r}, "--backend", "ur", "--host", {host!r}, "--execute", "-o", {out!r}]
from finplan.cli import main
main()
"""


def test_ur_sigterm_stops_the_program_and_exits_143(tmp_path):
    from test_backends_ur import ROBOT_YAML
    from ur_fake_controller import URFakeController

    rec = tmp_path / "r.yaml"
    rec.write_text(f"name: ur\nsurface: {SURFACES / 'die.json'}\nprocess: {{force_n: 20}}\n"
                   f"machine: {{max_feed_mm_s: 50}}\n" + ROBOT_YAML)
    out = tmp_path / "run"
    with URFakeController(step_s=0.05) as fake:
        code = UR_DRIVER.format(tests=str(ROOT / "tests"), recipe=str(rec), host=fake.host, out=str(out))
        env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
        proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        try:
            assert fake.wait_for(lambda: fake.moves_done >= 10 or proc.poll() is not None, BOUND_S)
            assert proc.poll() is None, proc.communicate()[1].decode()
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=BOUND_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert fake.dashboard == ["stop"] and fake.stopped_by_client
        assert fake.wait_for(lambda: not fake.mode["running"])
    err = err.decode()
    assert proc.returncode == 143, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: terminated (SIGTERM); run stopped on request"), err
    log = (out / "stream.log").read_text()
    assert "! stopping the program (stop requested: terminated (SIGTERM)" in log and "! dashboard: stop" in log


# --- D6: 127 bytes in flight at most -------------------------------------------------------------------------


def _program_of_lengths(lengths: list[int], repeat: int) -> str:
    """G1 lines whose lengths (newline included) follow ``lengths`` over and over."""
    lines = ["G21G90G94", "G0X0Y0"]
    i = 0
    for _ in range(repeat):
        for n in lengths:
            i += 1
            head = f"G1X{i * 0.1:.4f}Y{(i % 7) * 0.35:.4f}F1500"
            pad = n - 1 - len(head)
            assert pad >= 0
            x, rest = head[3:].split("Y", 1)
            line = f"G1X{x}{'0' * pad}Y{rest}"  # trailing zeros: the same number, the length wanted
            assert len(line) + 1 == n
            lines.append(line)
    return "\n".join(lines + ["M2"]) + "\n"


def test_at_most_127_bytes_in_flight_so_a_grbl_0_9_ring_never_overflows():
    from finplan.backends.grbl import stream_text

    # four 32-byte lines make 128: grbl 1.1 holds them, grbl 0.9's 128-slot ring only 127 (a byte lost)
    text = _program_of_lengths([32], 60)
    with GrblEmulator(rx_bytes=127, line_time_s=0.01) as emu:
        res = stream_text(text, emu.url, **FAST)
    assert not emu.overflowed and emu.max_fill <= 127 and res.max_fill_bytes <= 127
    assert res.lines_ok == res.lines_sent == len(emu.received)


def test_the_bound_is_127_and_is_reached():
    from finplan.backends.grbl import INFLIGHT_MAX_BYTES, RX_BUFFER_BYTES, stream_text

    assert (RX_BUFFER_BYTES, INFLIGHT_MAX_BYTES) == (128, 127)
    # 32 + 32 + 32 + 31 = 127: four lines fit, so the buffer is used to the last byte allowed
    text = _program_of_lengths([32, 32, 32, 31], 25)
    with GrblEmulator(line_time_s=0.01) as emu:  # grbl 1.1: 128 bytes
        res = stream_text(text, emu.url, **FAST)
    assert res.max_fill_bytes == 127 and emu.max_fill <= 127 and not emu.overflowed


# --- D2: a campaign's timeout stops a hardware run the same way ----------------------------------------------


class StopAwareHardware:
    """A hardware backend whose ``fake_hang`` runs go on until told to stop (``options.stop``).

    Told to stop, it notes why in ``stopped.txt`` beside its run folder (as a real backend would send its feed
    hold) and fails; killed instead, it notes nothing.
    """

    name = "stop-aware"
    version = "1"

    @property
    def capabilities(self):
        from finplan.backends.base import Capabilities

        return Capabilities(stream=True, moves_hardware=True)

    def run(self, plan, options):
        from pathlib import Path

        from campaign_fakes import FakeBackend

        hang_s = plan.recipe.process.gains.get("fake_hang")
        if hang_s:
            with open(Path(options.out_dir).parent / "started.txt", "a") as fh:
                fh.write(f"{os.getpid()}\n")
            end = time.monotonic() + hang_s
            while time.monotonic() < end:
                stop = getattr(options, "stop", None)
                if stop is not None and stop.is_set():
                    with open(Path(options.out_dir).parent / "stopped.txt", "a") as fh:
                        fh.write(f"{stop.reason}\n")
                    raise BackendError("stopped on request")
                time.sleep(0.02)
        return FakeBackend().run(plan, options)


def hang_recipe(ok: str = "ok"):
    """An L4 campaign on a fake hardware backend whose runs at mode level 'hang' (2 of 4) hang for 120 s."""
    gains = {"ok": {}, "hang": {"fake_hang": 120}}
    factors = {"feed": {"key": "motion.feed_mm_s", "levels": [12.5, 25]},
               "mode": {"ok": {"process.gains": gains[ok]}, "hang": {"process.gains": gains["hang"]}}}
    return recipe_from_dict({"name": "camp", "surface": str(SURFACES / "die.json"),
                             "machine": {"max_feed_mm_s": 50},
                             "experiment": {"array": "L4", "response": "ra_um", "goal": "smaller",
                                            "factors": factors}})


def test_a_campaign_timeout_stops_a_hardware_run_instead_of_killing_it(tmp_path):
    from campaign_fakes import fake_plan
    from finplan.campaign.runner import run_campaign

    res = run_campaign(hang_recipe(), tmp_path / "c", StopAwareHardware, planner=fake_plan, executor="local",
                       jobs=1, execute=True, timeout_s=3.0)
    assert res.counts == {"done": 2, "timeout": 2}, [x.error for x in res.failed]
    notes = [p.read_text() for p in (tmp_path / "c").rglob("stopped.txt")]
    assert "".join(notes).splitlines() == ["terminated (SIGTERM)"] * 2, notes


CAMPAIGN_DRIVER = """
import sys
sys.path.insert(0, {tests!r})
from campaign_fakes import fake_plan
from finplan.campaign.runner import run_campaign
from test_reliability_stream import StopAwareHardware, hang_recipe
if __name__ == "__main__":
    run_campaign(hang_recipe("hang"), {out!r}, StopAwareHardware, planner=fake_plan, executor="local", jobs=1,
                 execute=True)
"""


def test_sigterm_to_a_campaign_stops_its_hardware_run_before_the_worker_exits(tmp_path):
    out = tmp_path / "c"
    script = tmp_path / "campaign.py"
    script.write_text(CAMPAIGN_DRIVER.format(tests=str(ROOT / "tests"), out=str(out)))
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    err = tmp_path / "stderr.txt"
    with open(err, "wb") as fh:  # not a pipe: the orphaned worker holds it
        proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.DEVNULL, stderr=fh)
    pids: list[int] = []
    try:
        assert _wait_for(lambda: any(out.rglob("started.txt")) or proc.poll() is not None), "no run began"
        assert proc.poll() is None, err.read_text()
        pids = [int(x) for p in out.rglob("started.txt") for x in p.read_text().split()]
        proc.send_signal(signal.SIGTERM)  # the campaign dies at once; its worker is orphaned mid-run
        proc.wait(timeout=BOUND_S)
        assert _wait_for(lambda: any(out.rglob("stopped.txt")))
        notes = "".join(p.read_text() for p in out.rglob("stopped.txt"))
        assert notes.splitlines() == ["terminated (SIGTERM)"], notes

        def gone(pid: int) -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return True
            return False

        assert _wait_for(lambda: all(gone(pid) for pid in pids))  # and the worker ended after it
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_a_backend_whose_own_clock_ran_out_too_is_reported_once():
    """The library's timeout and the backend's own (from its program's start) may run out together: one message."""
    from finplan.campaign.single import _guarded

    def backend(stop):
        assert stop.wait(30.0)  # told to stop by the library's clock; says its own timeout, as ur does
        raise BackendError("backend 'fake' timed out after 0.5 s: the program was stopped")

    with pytest.raises(BackendError) as err:
        _guarded(backend, "fake", 0.5, moves_hardware=True)
    assert str(err.value) == "backend 'fake' timed out after 0.5 s: the program was stopped"

    def deaf_then_fails(stop):
        assert stop.wait(30.0)
        raise BackendError("serial port closed")

    with pytest.raises(BackendError) as err:
        _guarded(deaf_then_fails, "fake", 0.5, moves_hardware=True)
    assert str(err.value) == "backend 'fake' timed out after 0.5 s; serial port closed"
