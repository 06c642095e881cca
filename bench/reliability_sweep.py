"""Issue 16's done-when, checked against the installed ``finplan``: every reproduction of
/work/shared/RELIABILITY.md (D1-D17) that runs on this machine without hardware, plus the residues.

    python bench/reliability_sweep.py [-k SUBSTRING] [--timeout-s 120]

Each case builds its inputs in a temporary folder ``T`` and runs ``finplan`` as a subprocess (with
a timeout).  The contract checked for a bad input: the documented exit code (2, or 1 for a failed
write, 143/130 for SIGTERM/Ctrl-C), exactly one ``Error:`` line on stderr, no traceback, no
RuntimeWarning; no output file (or the old one intact); device nodes and symlinks unchanged.  grbl
cases stream to the project's emulator (tests/grbl_emulator.py) on loopback.  Cases that need an
unprivileged user run the command under ``setpriv`` as nobody (skipped when that is not possible).
One line per case: ``PASS``/``FAIL``/``SKIP``, the case, the defect, what was observed; then the total.
Exit status 1 when any case fails.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
SURFACES = ROOT / "surfaces"
sys.path.insert(0, str(ROOT / "tests"))

FINPLAN = shutil.which("finplan") or str(Path(sys.executable).with_name("finplan"))
TIMEOUT_S = 120.0


@dataclass
class Case:
    name: str
    defect: str
    argv: list[str] | Callable[[Path, dict], list[str]]
    codes: tuple[int, ...] = (2,)
    setup: Callable[[Path, dict], None] | None = None
    check: Callable[[Path, dict, "Result"], str | None] | None = None
    stdout: Any = None  # a path (str, relative to T) to send stdout to, "closed", or None (a pipe)
    fsize: int | None = None  # RLIMIT_FSIZE in bytes
    nobody: bool = False  # run as an unprivileged user
    driver: Callable[["Case", Path, dict], "Result"] | None = None  # runs the command itself (signals, grbl)
    error_line: bool = True  # a refusal: exactly one Error: line
    ctx: dict = field(default_factory=dict)


@dataclass
class Result:
    code: int | None
    stdout: str
    stderr: str
    wall_s: float


# --- inputs ---------------------------------------------------------------------------------------------


def recipe_text(name: str) -> str:
    return (RECIPES / name).read_text()


def write_recipe(T: Path, name: str, text: str, surface: str | None = None) -> Path:
    """A recipe in T whose surface path still points at the project's surfaces/ (or ``surface``)."""
    lines = []
    for line in text.splitlines():
        if line.startswith("surface:"):
            ref = line.split(":", 1)[1].strip()
            line = f"surface: {surface or (RECIPES / ref).resolve()}"
        lines.append(line)
    p = T / name
    p.write_text("\n".join(lines) + "\n")
    return p


LOL = "".join([f"a0: &a0 [{', '.join(['lol'] * 10)}]\n"] +
              [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 10)])


def lol_recipe(where: str) -> Callable[[Path, dict], None]:
    """T/lol.yaml: the billion-laughs anchors at the top of die-zigzag (unknown keys a0..a9), ``name: *a9``
    for ``where == "name"``, else ``where`` appended as a line."""
    def setup(T: Path, ctx: dict) -> None:
        base = write_recipe(T, "base.yaml", recipe_text("die-zigzag.yaml")).read_text()
        if where == "unknown":
            text = LOL + base
        elif where == "name":
            text = LOL + "\n".join(ln if not ln.startswith("name:") else "name: *a9" for ln in base.splitlines())
        else:
            text = LOL + base + f"\n{where}\n"
        (T / "lol.yaml").write_text(text)
    return setup


def geomdl_json(points, size=(4, 4), degree=3, weights=None) -> str:
    nu, nv = size
    ku = [0.0] * (degree + 1) + [1.0] * (degree + 1)
    data: dict[str, Any] = {"type": "spline", "degree_u": degree, "degree_v": degree, "knotvector_u": ku,
                            "knotvector_v": ku, "size_u": nu, "size_v": nv, "control_points": {"points": points}}
    if weights is not None:
        data["control_points"]["weights"] = weights
    return json.dumps({"shape": {"type": "surface", "count": 1, "data": [data]}})


def net(fn) -> list[list[float]]:
    return [list(map(float, fn(i, j))) for i in range(4) for j in range(4)]


def surface_case_setup(kind: str, text: str) -> Callable[[Path, dict], None]:
    """T/s.<kind> holding ``text``, and T/r.yaml: a Hilbert order 3 recipe on it."""
    def setup(T: Path, ctx: dict) -> None:
        (T / f"s.{kind}").write_text(text)
        (T / "r.yaml").write_text(f"recipe: 1\nname: r\nsurface: {T / f's.{kind}'}\ntool: {{diameter_mm: 4}}\n"
                                  f"path: {{pattern: hilbert, order: 3}}\n"
                                  f"motion: {{feed_mm_s: 12.5, accel_mm_s2: 500}}\n"
                                  f"machine: {{max_feed_mm_s: 50, max_accel_mm_s2: 1000}}\n")
    return setup


def stl_grid(scale: float = 1.0, offset: float = 0.0, bad: str | None = None) -> str:
    """The 100 x 100 mm grid of 10 x 10 cells, 200 faces, ASCII STL; ``bad`` replaces one coordinate."""
    out = ["solid grid"]
    first = True
    for i in range(10):
        for j in range(10):
            a = (i * 10, j * 10, 0)
            b = ((i + 1) * 10, j * 10, 0)
            c = ((i + 1) * 10, (j + 1) * 10, 0)
            d = (i * 10, (j + 1) * 10, 0)
            for tri in ((a, b, c), (a, c, d)):
                out.append("facet normal 0 0 1\nouter loop")
                for v in tri:
                    xs = [repr(x * scale + offset) for x in v]
                    if bad and first:
                        xs[0], first = bad, False
                    out.append("vertex " + " ".join(xs))
                out.append("endloop\nendfacet")
    out.append("endsolid grid")
    return "\n".join(out) + "\n"


def stl_binary_nan() -> bytes:
    import struct

    import numpy as np

    faces = []
    for i in range(10):
        for j in range(10):
            a, b, c, d = [(i * 10, j * 10, 0), ((i + 1) * 10, j * 10, 0), ((i + 1) * 10, (j + 1) * 10, 0),
                          (i * 10, (j + 1) * 10, 0)]
            faces += [(a, b, c), (a, c, d)]
    buf = bytearray(b"\0" * 80 + struct.pack("<I", len(faces)))
    for k, tri in enumerate(faces):
        v = np.array(tri, dtype="<f4")
        if k == 0:
            v[0, 0] = np.nan
        buf += struct.pack("<3f", 0, 0, 1) + v.tobytes() + b"\0\0"
    return bytes(buf)


# --- checks ---------------------------------------------------------------------------------------------


def lmode(p: Path) -> tuple[int, int] | None:
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        return None
    return (st.st_mode, st.st_rdev)


def unchanged(*names: str) -> Callable[[Path, dict, Result], str | None]:
    """The paths (device nodes, symlinks, files) are what setup left (recorded in ctx['before'])."""
    def check(T: Path, ctx: dict, res: Result) -> str | None:
        for n in names:
            before = ctx["before"][n]
            after = lmode(T / n)
            if after != before:
                return f"{n} changed: {before} -> {after}"
            if before is not None and stat.S_ISREG(before[0]) and (T / n).read_bytes() != ctx["bytes"][n]:
                return f"{n}: contents changed"
            if before is not None and stat.S_ISLNK(before[0]) and os.readlink(T / n) != ctx["link"][n]:
                return f"{n}: link target changed"
        return None
    return check


def absent(*names: str) -> Callable[[Path, dict, Result], str | None]:
    def check(T: Path, ctx: dict, res: Result) -> str | None:
        for n in names:
            if os.path.lexists(T / n):
                return f"{n} was written"
        return None
    return check


def no_stages(folder: str) -> Callable[[Path, dict, Result], str | None]:
    def check(T: Path, ctx: dict, res: Result) -> str | None:
        left = [str(p.relative_to(T)) for p in (T / folder).rglob("*.part")] if (T / folder).exists() else []
        return f"temporary folders left: {left}" if left else None
    return check


def all_of(*checks) -> Callable[[Path, dict, Result], str | None]:
    def check(T: Path, ctx: dict, res: Result) -> str | None:
        for c in checks:
            if (msg := c(T, ctx, res)) is not None:
                return msg
        return None
    return check


def says(text: str) -> Callable[[Path, dict, Result], str | None]:
    def check(T: Path, ctx: dict, res: Result) -> str | None:
        return None if text in res.stderr else f"stderr does not say {text!r}"
    return check


def snapshot(T: Path, ctx: dict, names: list[str]) -> None:
    ctx["before"] = {n: lmode(T / n) for n in names}
    ctx["bytes"] = {n: (T / n).read_bytes() for n in names
                    if ctx["before"][n] and stat.S_ISREG(ctx["before"][n][0])}
    ctx["link"] = {n: os.readlink(T / n) for n in names if ctx["before"][n] and stat.S_ISLNK(ctx["before"][n][0])}


def mknod_full(T: Path, name: str) -> None:
    os.mknod(T / name, 0o666 | stat.S_IFCHR, os.makedev(1, 7))


# --- running --------------------------------------------------------------------------------------------


def _preexec(case: Case):
    def fn() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if case.fsize is not None:
            import resource

            resource.setrlimit(resource.RLIMIT_FSIZE, (case.fsize, case.fsize))
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    return fn


def command(case: Case, T: Path, ctx: dict) -> list[str]:
    argv = case.argv(T, ctx) if callable(case.argv) else case.argv
    cmd = [FINPLAN, *[str(a) for a in argv]]
    if case.nobody:
        cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *cmd]
    return cmd


def run_plain(case: Case, T: Path, ctx: dict, timeout_s: float) -> Result:
    out: Any = subprocess.PIPE
    fh = None
    if case.stdout == "closed":
        out = None
    elif case.stdout is not None:
        fh = open(case.stdout if str(case.stdout).startswith("/") else T / case.stdout, "wb")
        out = fh
    t0 = time.perf_counter()
    try:
        kwargs: dict[str, Any] = {}
        if case.stdout == "closed":
            # the child's stdout closed: a shell's `>&-`
            cmd = ["sh", "-c", 'exec "$@" >&-', "sh", *command(case, T, ctx)]
        else:
            cmd = command(case, T, ctx)
        proc = subprocess.Popen(cmd, cwd=T, stdout=out, stderr=subprocess.PIPE, preexec_fn=_preexec(case),
                                start_new_session=True, **kwargs)
        try:
            so, se = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            so, se = proc.communicate()
            return Result(None, (so or b"").decode(errors="replace"), (se or b"").decode(errors="replace"),
                          time.perf_counter() - t0)
    finally:
        if fh:
            fh.close()
    return Result(proc.returncode, (so or b"").decode(errors="replace"), se.decode(errors="replace"),
                  time.perf_counter() - t0)


def _wait_for(cond, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.02)
    return bool(cond())


def grbl_driver(sig: int | None = None, after_lines: int = 20, expect_hold: bool = True, max_fill: int | None = None,
                line_time_s: float = 0.02, sent_nothing: bool = False):
    """Stream to the grbl emulator; with ``sig``, send it once ``after_lines`` lines arrived."""
    def drive(case: Case, T: Path, ctx: dict, timeout_s: float) -> Result:
        from grbl_emulator import GrblEmulator

        with GrblEmulator(line_time_s=line_time_s) as emu:
            ctx["url"] = emu.url
            t0 = time.perf_counter()
            proc = subprocess.Popen(command(case, T, ctx), cwd=T, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    preexec_fn=_preexec(case), start_new_session=True)
            try:
                if sig is not None:
                    _wait_for(lambda: len(emu.received) >= after_lines or proc.poll() is not None, timeout_s)
                    if proc.poll() is None:
                        proc.send_signal(sig)
                so, se = proc.communicate(timeout=timeout_s)
                code = proc.returncode
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                so, se = proc.communicate()
                code = None
            if expect_hold:
                _wait_for(lambda: "\x18" in emu.realtime, 10.0)
            ctx["emu"] = {"realtime": list(emu.realtime), "received": len(emu.received), "max_fill": emu.max_fill,
                          "overflowed": emu.overflowed}
        res = Result(code, so.decode(errors="replace"), se.decode(errors="replace"), time.perf_counter() - t0)
        e = ctx["emu"]
        problems = []
        if expect_hold:
            rt = e["realtime"]
            if not ("!" in rt and "\x18" in rt and rt.index("!") < rt.index("\x18")):
                problems.append(f"no feed hold then reset (real-time bytes {''.join(rt)!r})")
        if max_fill is not None and (e["max_fill"] > max_fill or e["overflowed"]):
            problems.append(f"max_fill {e['max_fill']} > {max_fill}")
        if sent_nothing and e["received"]:
            problems.append(f"{e['received']} lines reached the controller")
        ctx["grbl_problem"] = "; ".join(problems) or None
        ctx["observed_extra"] = f"lines={e['received']} max_fill={e['max_fill']}"
        return res
    return drive


def campaign_sigterm_driver(case: Case, T: Path, ctx: dict, timeout_s: float, sig: int = signal.SIGTERM) -> Result:
    out = T / "c"
    t0 = time.perf_counter()
    err = T / "stderr.txt"
    with open(err, "wb") as fh:
        proc = subprocess.Popen(command(case, T, ctx), cwd=T, stdout=subprocess.DEVNULL, stderr=fh,
                                preexec_fn=_preexec(case), start_new_session=True)
    try:
        _wait_for(lambda: proc.poll() is not None or (out / "runs").is_dir() and any(
            not p.name.startswith(".") for p in (out / "runs").iterdir()), timeout_s)
        if proc.poll() is None:
            proc.send_signal(sig)
        proc.wait(timeout=timeout_s)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        code = None
    # the workers must be gone too: nothing of the session may still hold the store's lock
    return Result(code, "", err.read_text(errors="replace"), time.perf_counter() - t0)


def store_consistent(T: Path, ctx: dict, res: Result) -> str | None:
    import sqlite3

    con = sqlite3.connect(T / "c" / "campaign.sqlite")
    try:
        rows = con.execute("SELECT status FROM runs WHERE row > 0").fetchall()
    finally:
        con.close()
    if any(s == "running" for (s,) in rows):
        return "runs still marked running"
    return None


def judge(case: Case, T: Path, ctx: dict, res: Result) -> tuple[bool, str]:
    err_lines = [x for x in res.stderr.splitlines() if x.strip()]
    first = next((x for x in err_lines if x.startswith("Error:")), err_lines[0] if err_lines else "")
    observed = f"exit {res.code}, {len(err_lines)} stderr line(s), {res.wall_s:.1f} s"
    if first:
        observed += f": {first[:110]}"
    if ctx.get("observed_extra"):
        observed += f" [{ctx['observed_extra']}]"
    problems = []
    if res.code is None:
        problems.append("timed out")
    elif res.code not in case.codes:
        problems.append(f"exit {res.code} not in {case.codes}")
    if "Traceback" in res.stderr:
        problems.append("traceback")
    if "RuntimeWarning" in res.stderr:
        problems.append("RuntimeWarning")
    if case.error_line and res.code not in (0, None):
        n_err = sum(x.startswith("Error:") for x in err_lines)
        if n_err != 1 or len(err_lines) != 1:
            problems.append(f"{n_err} Error: line(s) in {len(err_lines)} stderr line(s)")
    if ctx.get("grbl_problem"):
        problems.append(ctx["grbl_problem"])
    if case.check is not None:
        try:
            msg = case.check(T, ctx, res)
        except Exception as exc:  # noqa: BLE001 - a check that cannot run is a failure of the case
            msg = f"check failed: {type(exc).__name__}: {exc}"
        if msg:
            problems.append(msg)
    return (not problems), (observed if not problems else f"{'; '.join(problems)} -- {observed}")


# --- the cases ------------------------------------------------------------------------------------------

DIE_H4 = str(RECIPES / "die-hilbert4.yaml")
FACTORS = str(RECIPES / "factors-seed000-l18.yaml")
SADDLE = str(RECIPES / "saddle-gcode.yaml")
SIM0 = str(RECIPES / "sim-seed000-pidff.yaml")
L18 = str(RECIPES / "grinding-l18.yaml")
ZIGZAG = str(RECIPES / "die-zigzag.yaml")


def cases() -> list[Case]:
    c: list[Case] = []
    add = c.append

    # D1 -- device nodes and symlinks at the output path
    def node(name):
        def setup(T, ctx):
            mknod_full(T, name)
            snapshot(T, ctx, [name])
        return setup

    def link(name, target):
        def setup(T, ctx):
            os.symlink(target, T / name)
            snapshot(T, ctx, [name])
        return setup

    add(Case("design-o-device-node", "D1", ["taguchi", "design", FACTORS, "--array", "L18", "-o", "fulldev"],
             (1, 2), node("fulldev"), unchanged("fulldev")))
    add(Case("o-device-node-csv", "D1", ["path", "generate", DIE_H4, "-o", "fullnode.csv"], (1, 2),
             node("fullnode.csv"), unchanged("fullnode.csv")))
    add(Case("design-o-symlink-to-stdout", "D1", ["taguchi", "design", FACTORS, "--array", "L18", "-o", "stdout.csv"],
             (0, 1, 2), link("stdout.csv", "/proc/self/fd/1"), unchanged("stdout.csv"), error_line=True))
    add(Case("o-symlink-to-dev-full", "D1", ["path", "generate", DIE_H4, "-o", "full.csv"], (1, 2),
             link("full.csv", "/dev/full"), unchanged("full.csv")))
    add(Case("run-o-device-node", "D1/D8", ["run", SIM0, "-o", "fulldev"], (1, 2), node("fulldev"),
             unchanged("fulldev")))

    # D2 -- timeout, SIGTERM, Ctrl-C mid-stream; D6 -- bytes in flight
    gc = lambda *extra: (lambda T, ctx: ["run", SADDLE, "--backend", "gcode", "--port", ctx["url"], "-o", "r",
                                         "--execute", *extra])
    add(Case("timeout-mid-stream", "D2", gc("--timeout-s", "3"), (1,), driver=grbl_driver()))
    add(Case("sigterm-mid-stream", "D2", gc(), (143,), driver=grbl_driver(signal.SIGTERM)))
    add(Case("ctrl-c-mid-stream", "D2", gc(), (130,), driver=grbl_driver(signal.SIGINT)))
    for lt in ("0.0", "0.001", "0.004"):
        add(Case(f"ok-controller-line-time-{lt}", "D6", gc(), (0,), error_line=False,
                 driver=grbl_driver(expect_hold=False, max_fill=127, line_time_s=float(lt))))

    # D3 -- alias bombs
    for where, tail in (("unknown", None), ("name", None), ("points", "bogus_points: {points_mm: *a9}"),
                        ("gains", "process: {gains: {x: *a9}}")):
        add(Case(f"lol-{where}", "D3", ["recipe", "check", "lol.yaml"], (2,), lol_recipe(tail or where)))
    add(Case("alias-recursive", "D3", ["recipe", "check", "rec.yaml"], (2,),
             lambda T, ctx: (T / "rec.yaml").write_text("a: &a [*a]\n" + recipe_text("die-zigzag.yaml"))))
    add(Case("yaml-lol/info", "D3", ["surface", "info", "s.yaml"], (2,),
             surface_case_setup("yaml", LOL + "kind: plane\nsize_mm: *a9\n")))
    add(Case("yaml-lol/path", "D3", ["path", "generate", "r.yaml", "-o", "p.csv"], (2,),
             surface_case_setup("yaml", LOL + "kind: plane\nsize_mm: *a9\n"), absent("p.csv")))

    # D4 -- degenerate surfaces
    collinear = geomdl_json(net(lambda i, j: (4 * i + j, 0, 0)))
    same = geomdl_json(net(lambda i, j: (1, 1, 1)))
    for tag, text in (("collinear", collinear), ("all-points-same", same)):
        add(Case(f"json-points-{tag}/info", "D4", ["surface", "info", "s.json"], (2,),
                 surface_case_setup("json", text)))
        add(Case(f"json-points-{tag}/path", "D4", ["path", "generate", "r.yaml", "-o", "p.ngc", "--set",
                                                    "output.five_axis=true"], (2,), surface_case_setup("json", text),
                 absent("p.ngc")))

    # D5 -- the gate
    force = ["--set", "machine.max_force_n=4", "--set", "process.force_n=3", "--set", "process.force_start_n=6"]
    # the sim recipe's torque motor is rated below 3 N: the same hole at forces it can make
    sim_force = ["--set", "machine.max_force_n=1.5", "--set", "process.force_n=1", "--set",
                 "process.force_start_n=1.8"]
    add(Case("force-start/gcode-stream", "D5", gc(*force), (2,), check=says("force_start_n"),
             driver=grbl_driver(expect_hold=False, sent_nothing=True)))
    add(Case("force-start/sim", "D5", ["run", SIM0, "-o", "r", *sim_force], (2,), check=all_of(says("force_start_n"),
                                                                                               absent("r"))))
    add(Case("force-start/path-generate", "D5", ["path", "generate", SADDLE, "-o", "p.ngc", *force], (2,),
             check=absent("p.ngc")))
    ws = ["--set", "machine.workspace_mm=[[-100,-100,-20],[100,100,20]]"]
    add(Case("workspace-retract-only/path-generate", "D5", ["path", "generate", SADDLE, "-o", "p.ngc", *ws], (2,),
             check=absent("p.ngc")))
    add(Case("workspace-five-axis/path-generate", "D5", ["path", "generate", SADDLE, "-o", "p.ngc", *ws, "--set",
                                                          "output.five_axis=true"], (2,), check=absent("p.ngc")))

    # D7 -- unbounded work
    for tag, sets in (("zigzag-stepover-1e-3", ["path.stepover_mm=1e-3"]),
                      ("zigzag-stepover-6e-4", ["path.stepover_mm=6e-4"]),
                      ("chord-tol-tiny", ["path.chord_tol_mm=1e-12"]),
                      ("max-spacing-tiny", ["path.max_spacing_mm=1e-6"])):
        add(Case(tag, "D7", ["path", "generate", ZIGZAG, "-o", "p.csv", *sum([["--set", s] for s in sets], [])],
                 (2,), check=absent("p.csv")))
    for tag, size, order in (("plane-10km-hilbert3", "1e7", 3), ("plane-1e12-hilbert2", "1e12", 2)):
        add(Case(tag, "D7", ["path", "generate", "r.yaml", "-o", "p.csv", "--set", f"path.order={order}"], (2,),
                 surface_case_setup("yaml", f"kind: plane\nsize_mm: [{size}, {size}]\n"), absent("p.csv")))
    for tag, s in (("sim-duration-1e9", "process.duration_s=1e9"), ("sim-duration-1e6", "process.duration_s=1e6"),
                   ("sim-removal-res-tiny", "process.removal.resolution_um=1e-6"),
                   ("sim-removal-patch-huge", "process.removal.patch_mm=1e6")):
        add(Case(tag, "D7", ["run", SIM0, "-o", "r", "--set", s], (2,), check=absent("r")))
    add(Case("sim-seed004-duration-1e5", "D7", ["run", str(RECIPES / "sim-seed004-hfi.yaml"), "-o", "r", "--set",
                                                 "process.duration_s=1e5"], (2,), check=absent("r")))
    add(Case("taguchi-replicates-100", "D7", ["taguchi", "run", L18, "-o", "c", "--set", "experiment.replicates=100",
                                              "--set", "process.duration_s=1e9"], (2,), check=absent("c/runs")))

    # D8 -- OS errors
    for tag, argv in (("schema", ["recipe", "schema"]), ("check", ["recipe", "check", DIE_H4]),
                      ("path-json", ["path", "generate", DIE_H4, "--format", "json"]),
                      ("design", ["taguchi", "design", FACTORS, "--array", "L18"]),
                      ("backends", ["backends", "list"])):
        add(Case(f"stdout-dev-full-{tag}", "D8", argv, (1,), stdout="/dev/full"))
    add(Case("o-file-too-large", "D8", ["path", "generate", DIE_H4, "-o", "p.csv"], (1,), fsize=64 * 1024,
             check=absent("p.csv")))
    add(Case("o-file-too-large-ngc", "D8", ["path", "generate", SADDLE, "-o", "p.ngc"], (1,), fsize=16 * 1024,
             check=absent("p.ngc")))
    add(Case("taguchi-run-file-too-large", "D8", ["taguchi", "run", L18, "-o", "c"], (1,), fsize=40 * 1024))
    add(Case("o-directory-named-csv", "D8", ["path", "generate", DIE_H4, "-o", "adir.csv"], (1, 2),
             lambda T, ctx: (T / "adir.csv").mkdir()))
    add(Case("taguchi-design-o-directory", "D8", ["taguchi", "design", FACTORS, "--array", "L18", "-o", "adir.csv"],
             (1, 2), lambda T, ctx: (T / "adir.csv").mkdir()))
    add(Case("o-under-a-file", "D8", ["path", "generate", DIE_H4, "-o", "existing.csv/p.csv"], (1, 2),
             lambda T, ctx: (T / "existing.csv").write_text("x\n")))
    add(Case("run-o-under-a-file", "D8", ["run", SIM0, "-o", "existing.csv/r"], (1, 2),
             lambda T, ctx: (T / "existing.csv").write_text("x\n")))

    def a_file(T, ctx):
        (T / "a-file").write_text("mine\n")
        snapshot(T, ctx, ["a-file"])
    add(Case("run-o-existing-file", "D8", ["run", SIM0, "-o", "a-file"], (1, 2), a_file, unchanged("a-file")))

    def ro_setup(T, ctx):
        (T / "ro").mkdir()
        os.chmod(T / "ro", 0o555)
    add(Case("o-unwritable-dir", "D8", ["path", "generate", DIE_H4, "-o", "ro/p.csv"], (1, 2), ro_setup,
             absent("ro/p.csv"), nobody=True))
    add(Case("run-o-unwritable-dir", "D8", ["run", SIM0, "-o", "ro/run"], (1, 2), ro_setup, absent("ro/run"),
             nobody=True))
    add(Case("read-only-empty-dir", "D8", ["taguchi", "run", L18, "-o", "ro"], (1, 2), ro_setup, nobody=True))

    def ro_finished(T, ctx):
        small = write_recipe(T, "small.yaml", recipe_text("grinding-l18.yaml"))
        subprocess.run([FINPLAN, "taguchi", "run", str(small), "-o", str(T / "ro"), "--set", "path.order=3",
                        "--set", "process.removal.patch_mm=0.4", "--jobs", "2"], cwd=T, capture_output=True,
                       timeout=TIMEOUT_S * 3)
        for q in [T / "ro", *(T / "ro").rglob("*")]:
            os.chmod(q, 0o555 if q.is_dir() else 0o444)
    add(Case("read-only-finished-campaign", "D8", ["taguchi", "run", "small.yaml", "-o", "ro", "--set",
                                                   "path.order=3", "--set", "process.removal.patch_mm=0.4"],
             (0, 1, 2), ro_finished, nobody=True))

    def lock_dir(T, ctx):
        (T / "c").mkdir()
        (T / "c" / ".campaign.lock").mkdir()
    add(Case("lock-is-directory", "D8", ["taguchi", "run", L18, "-o", "c"], (1, 2), lock_dir, absent("c/runs")))

    def results_dir(T, ctx):
        (T / "c").mkdir()
        (T / "c" / "results.csv").mkdir()
    add(Case("results-csv-is-directory", "D8", ["taguchi", "run", L18, "-o", "c"], (1, 2), results_dir,
             absent("c/runs")))

    def damaged_store(how):
        def setup(T, ctx):
            import sqlite3

            small = write_recipe(T, "small.yaml", recipe_text("grinding-l18.yaml"))
            subprocess.run([FINPLAN, "taguchi", "run", str(small), "-o", str(T / "c"), "--set", "path.order=3",
                            "--set", "process.removal.patch_mm=0.4", "--jobs", "2"], cwd=T, capture_output=True,
                           timeout=TIMEOUT_S * 3)
            db = T / "c" / "campaign.sqlite"
            with sqlite3.connect(db) as con:  # everything into the main file: the damage is to the store itself
                con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            data = bytearray(db.read_bytes())
            if how == "text":  # bytes that are not UTF-8 in a stored JSON column (SQLite's own check passes)
                at = data.find(b'"seed"')
                data[at:at + 6] = b"\xff\xfe\xff\xfe\xff\xfe"
            else:  # the report's case: 512 bytes of garbage at half the file
                data[len(data) // 2:len(data) // 2 + 512] = os.urandom(512)
            db.write_bytes(bytes(data))
        return setup
    def sound_if_accepted(T, ctx, res):
        """Random bytes may land where SQLite does not look (a free page): then the store must be sound."""
        import sqlite3

        if res.code != 0:
            return None
        with sqlite3.connect(T / "c" / "campaign.sqlite") as con:
            check = con.execute("PRAGMA integrity_check").fetchall()
            done = con.execute("SELECT COUNT(*) FROM runs WHERE row > 0 AND status = 'done'").fetchone()[0]
        return None if check == [("ok",)] and done == 18 else f"accepted a damaged store ({check[:2]}, {done} done)"
    add(Case("store-garbage-text", "D8", ["taguchi", "run", "small.yaml", "-o", "c", "--set", "path.order=3",
                                          "--set", "process.removal.patch_mm=0.4"], (2,), damaged_store("text")))
    add(Case("store-garbage-middle", "D8", ["taguchi", "run", "small.yaml", "-o", "c", "--set", "path.order=3",
                                            "--set", "process.removal.patch_mm=0.4"], (0, 1, 2),
             damaged_store("middle"), sound_if_accepted))

    # D9 -- parser limits
    def recipe_with(prefix: str = "", suffix: str = "", name: str = "deep.yaml"):
        def setup(T, ctx):
            base = write_recipe(T, "base.yaml", recipe_text("die-zigzag.yaml")).read_text()
            (T / name).write_text(prefix + base + suffix)
        return setup
    for n in (1000, 10000, 100000):
        add(Case(f"deep-list-{n}", "D9", ["recipe", "check", "deep.yaml"], (2,),
                 recipe_with(f"bogus: {'[' * n}{']' * n}\n")))
    for n in (1000, 20000):
        add(Case(f"deep-map-{n}", "D9", ["recipe", "check", "deep.yaml"], (2,),
                 recipe_with(f"bogus: {'{a: ' * n}1{'}' * n}\n")))
    add(Case("deep-block-map-5000", "D9", ["recipe", "check", "deep.yaml"], (2,),
             recipe_with("bogus:\n" + "".join(f"{' ' * (i + 1)}k{i}:\n" for i in range(5000)) + " " * 5001 + "x: 1\n")))
    add(Case("deep-in-points", "D9", ["recipe", "check", ZIGZAG, "--set", "path.points_mm=" + "[" * 5000 + "]" * 5000]))
    add(Case("set-lol", "D9", ["recipe", "check", ZIGZAG, "--set", "name=" + "[" * 3000 + "]" * 3000]))
    add(Case("float-tag-str", "D9", ["recipe", "check", "deep.yaml"], (2,), recipe_with("", "bogus: !!float abc\n"),
             says("not a valid float")))
    add(Case("int-tag-huge", "D9", ["recipe", "check", "deep.yaml"], (2,),
             lambda T, ctx: (T / "deep.yaml").write_text(
                 write_recipe(T, "b.yaml", recipe_text("die-zigzag.yaml")).read_text().replace(
                     "seed: 0", "seed: 1" + "0" * 5000, 1))))
    add(Case("recipe-dev-zero", "D9", ["recipe", "check", "/dev/zero"]))
    for ext in ("json", "yaml"):
        add(Case(f"dev-zero-as-{ext}/info", "D9", ["surface", "info", f"zero.{ext}"], (2,),
                 lambda T, ctx, ext=ext: os.symlink("/dev/zero", T / f"zero.{ext}")))
    add(Case("json-deep-nesting/info", "D9", ["surface", "info", "s.json"], (2,),
             surface_case_setup("json", "[" * 100000 + "]" * 100000)))
    neg = json.loads(geomdl_json(net(lambda i, j: (i, j, 0))))
    neg["shape"]["data"][0]["size_u"] = neg["shape"]["data"][0]["size_v"] = -4
    add(Case("json-size-negative/info", "D9", ["surface", "info", "s.json"], (2,),
             surface_case_setup("json", json.dumps(neg))))

    # D10 / D12 -- overflow and huge geometry
    for tag, text in (("stl-huge-1e30", stl_grid(1e30)), ("stl-huge-1e200", stl_grid(1e200)),
                      ("stl-huge-offset", stl_grid(1.0, 1e15))):
        add(Case(f"{tag}/path", "D10", ["path", "generate", "r.yaml", "-o", "p.csv"], (0, 2),
                 surface_case_setup("stl", text), error_line=True))
        add(Case(f"{tag}/info", "D10/D12", ["surface", "info", "s.stl", "--format", "json"], (0, 2),
                 surface_case_setup("stl", text), lambda T, ctx, res: _strict_json_or_refused(res)))
    add(Case("json-weights-huge-ratio/path", "D10", ["path", "generate", "r.yaml", "-o", "p.csv"], (0, 2),
             surface_case_setup("json", geomdl_json(net(lambda i, j: (10 * i, 10 * j, 0)),
                                                    weights=[1e-300 if (i + j) % 2 else 1e300 for i in range(4)
                                                             for j in range(4)]))))
    add(Case("json-points-huge/info", "D10", ["surface", "info", "s.json", "--format", "json"], (0, 2),
             surface_case_setup("json", geomdl_json(net(lambda i, j: (1e300 * i, 1e300 * j, 0)))),
             lambda T, ctx, res: _strict_json_or_refused(res)))
    for tag, text, what in (("yaml-plane-huge", "kind: plane\nsize_mm: [1e300, 1e300]\n", "info"),
                            ("yaml-plane-tiny", "kind: plane\nsize_mm: [1e-300, 1e-300]\n", "path"),
                            ("yaml-saddle-huge-height", "kind: saddle\nsize_mm: [120, 120]\nheight_mm: 1e308\n",
                             "info"),
                            ("yaml-sphere-tiny", "kind: sphere_cap\nradius_mm: 1e-300\nhalf_angle_deg: 20\n", "path")):
        argv = (["surface", "info", "s.yaml", "--format", "json"] if what == "info"
                else ["path", "generate", "r.yaml", "-o", "p.csv"])
        add(Case(f"{tag}/{what}", "D10", argv, (0, 2), surface_case_setup("yaml", text),
                 (lambda T, ctx, res: _strict_json_or_refused(res)) if what == "info" else None))

    # D11 -- NaN/inf mesh vertices
    add(Case("stl-nan-vertex/info", "D11", ["surface", "info", "s.stl", "--format", "json"], (2,),
             surface_case_setup("stl", stl_grid(bad="nan"))))
    add(Case("stl-inf-vertex/info", "D11", ["surface", "info", "s.stl", "--format", "json"], (2,),
             surface_case_setup("stl", stl_grid(bad="inf"))))
    add(Case("stl-binary-nan/info", "D11", ["surface", "info", "s.stl", "--format", "json"], (2,),
             lambda T, ctx: (T / "s.stl").write_bytes(stl_binary_nan())))

    # D13 -- -o over the command's own input
    def own(T, ctx):
        (T / "own" / "recipes").mkdir(parents=True)
        (T / "own" / "surfaces").mkdir()
        shutil.copy(DIE_H4, T / "own" / "recipes")
        shutil.copy(SURFACES / "die.json", T / "own" / "surfaces")
        snapshot(T, ctx, ["own/surfaces/die.json"])
    add(Case("o-overwrites-own-surface", "D13", ["path", "generate", "own/recipes/die-hilbert4.yaml", "-o",
                                                 "own/surfaces/die.json"], (2,), own,
             unchanged("own/surfaces/die.json")))

    # D14 -- campaign checks before the first run
    add(Case("exp-response-unknown", "D14", ["taguchi", "run", L18, "--backend", "sim", "-o", "c", "--set",
                                             "experiment.response=not_a_summary_key"], (2,), check=absent("c/runs")))
    add(Case("campaign-level-over-limit", "D14", ["taguchi", "run", L18, "--backend", "sim", "-o", "c", "--set",
                                                  "machine.max_feed_mm_s=30"], (2,), check=absent("c/runs")))
    add(Case("exp-level-over-limit", "D14", ["taguchi", "run", L18, "--backend", "sim", "-o", "c", "--set",
                                             "experiment.factors.force_n.levels=[0.556, 1.111, 99]"], (2,),
             check=absent("c/runs")))

    # D15, D16 -- run folders
    add(Case("run-file-too-large", "D15", ["run", SIM0, "-o", "r"], (1,), fsize=64 * 1024,
             check=all_of(absent("r"), no_stages("."))))

    def earlier_gcode_run(T, ctx):
        from grbl_emulator import GrblEmulator

        with GrblEmulator(line_time_s=0.0) as emu:
            subprocess.run([FINPLAN, "run", SADDLE, "--backend", "gcode", "--port", emu.url, "-o", str(T / "r"),
                            "--execute"], capture_output=True, timeout=TIMEOUT_S * 3)
    add(Case("run-o-existing-run-folder", "D16", ["run", SIM0, "-o", "r"], (0,), earlier_gcode_run,
             lambda T, ctx, res: (f"old files left: {sorted(p.name for p in (T / 'r').iterdir())}"
                                  if (T / "r" / "program.ngc").exists() or (T / "r" / "stream.log").exists()
                                  else None), error_line=False))

    def foreign_results(T, ctx):
        (T / "c").mkdir()
        (T / "c" / "results.csv").write_text("run,a,ra_um\n1,x,0.3\n")
        snapshot(T, ctx, ["c/results.csv"])
    add(Case("taguchi-run-o-dir-with-foreign-results", "D16", ["taguchi", "run", L18, "-o", "c"], (2,),
             foreign_results, unchanged("c/results.csv")))
    add(Case("stdout-closed-schema", "D16", ["recipe", "schema"], (2,), stdout="closed"))

    # D17 -- strictness
    add(Case("dup-key-top", "D17", ["recipe", "check", "dup.yaml"], (2,),
             lambda T, ctx: (T / "dup.yaml").write_text(
                 write_recipe(T, "b.yaml", recipe_text("die-zigzag.yaml")).read_text() + "name: again\n")))
    add(Case("name-lone-surrogate-file", "D17", ["path", "generate", "sur.yaml", "-o", "p.csv"], (2,),
             lambda T, ctx: (T / "sur.yaml").write_text(
                 write_recipe(T, "b.yaml", recipe_text("die-hilbert4.yaml")).read_text().replace(
                     "name: die-hilbert4", 'name: "\\ud83d x"')), absent("p.csv")))
    add(Case("name-lone-surrogate-set", "D17", ["path", "generate", DIE_H4, "-o", "p.csv", "--set",
                                                'name="\\ud83d x"'], (2,), check=absent("p.csv")))

    # residues of the first pass
    add(Case("taguchi-run-sigterm", "residue", ["taguchi", "run", L18, "--backend", "sim", "-o", "c", "--jobs", "2"],
             (143,), driver=lambda case, T, ctx, t: campaign_sigterm_driver(case, T, ctx, t),
             check=all_of(no_stages("c"), store_consistent, says("terminated (SIGTERM)"))))

    add(Case("taguchi-run-ctrl-c", "residue", ["taguchi", "run", L18, "--backend", "sim", "-o", "c", "--jobs", "2"],
             (130,), driver=lambda case, T, ctx, t: campaign_sigterm_driver(case, T, ctx, t, signal.SIGINT),
             check=all_of(no_stages("c"), store_consistent, says("interrupted (Ctrl-C)"))))
    add(Case("taguchi-run-gcode-sigterm-mid-stream", "D2/residue",
             lambda T, ctx: ["taguchi", "run", L18, "--backend", "gcode", "--port", ctx["url"], "--execute", "-o", "c",
                             "--set", "experiment.response=streamed_lines"], (143,),
             driver=grbl_driver(signal.SIGTERM, after_lines=40),
             check=all_of(no_stages("c"), store_consistent, says("terminated (SIGTERM)"))))
    add(Case("taguchi-run-timeouts-leave-no-stage", "residue", ["taguchi", "run", L18, "--backend", "sim", "-o", "c",
                                                                "--jobs", "2", "--timeout-s", "0.3"], (1,),
             check=all_of(no_stages("c"), says("did not finish"))))

    def traj(kind):
        def setup(T, ctx):
            subprocess.run([FINPLAN, "path", "generate", DIE_H4, "-o", str(T / "p.json")], capture_output=True,
                           timeout=TIMEOUT_S)
            doc = json.loads((T / "p.json").read_text())
            if kind == "deep":
                text = "[" * 100000 + "]" * 100000
            elif kind == "huge-int":
                doc["rows"][0][1] = 10 ** 400
                text = json.dumps(doc)
            else:
                doc["rows"][3][doc["columns"].index("s_mm")] = float("nan")
                text = json.dumps(doc)
            (T / "t.json").write_text(text)
        return setup
    for kind in ("deep", "huge-int", "nan-extra-column"):
        add(Case(f"trajectory-json-{kind}", "residue", ["path", "stats", "t.json"], (2,), traj(kind)))
    return c


def _strict_json_or_refused(res: Result) -> str | None:
    if res.code != 0:
        return None
    try:
        json.loads(res.stdout, parse_constant=lambda s: (_ for _ in ()).throw(ValueError(s)))
    except ValueError as exc:
        return f"stdout is not strict JSON ({str(exc)[:40]})"
    return None


def can_drop_privileges(T: Path) -> bool:
    if shutil.which("setpriv") is None:
        return False
    try:
        r = subprocess.run(["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", FINPLAN, "--version"],
                           cwd=T, capture_output=True, timeout=TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def main(argv: list[str] | None = None) -> int:
    global TIMEOUT_S
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-k", default="", help="run only cases whose name contains this")
    ap.add_argument("--timeout-s", type=float, default=TIMEOUT_S, help="per command (default %(default)s s)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    args = ap.parse_args(argv)
    TIMEOUT_S = args.timeout_s
    base = Path(tempfile.mkdtemp(prefix="finplan-sweep-"))
    os.chmod(base, 0o755)
    nobody_ok = can_drop_privileges(base)
    counts = {"PASS": 0, "FAIL": 0, "SKIP": 0}
    selected = [x for x in cases() if args.k in x.name]
    try:
        for i, case in enumerate(selected):
            T = base / f"{i:03d}"
            T.mkdir()
            os.chmod(T, 0o777 if case.nobody else 0o755)
            ctx: dict = {}
            if case.nobody and (not nobody_ok or os.geteuid() != 0):
                verdict, observed = "SKIP", "needs an unprivileged user (setpriv as nobody not possible here)"
            else:
                try:
                    if case.setup:
                        case.setup(T, ctx)
                    if case.driver:
                        res = case.driver(case, T, ctx, TIMEOUT_S)
                    else:
                        res = run_plain(case, T, ctx, TIMEOUT_S)
                    ok, observed = judge(case, T, ctx, res)
                    verdict = "PASS" if ok else "FAIL"
                except Exception as exc:  # noqa: BLE001 - a case whose setup broke is a failure, the sweep goes on
                    verdict, observed = "FAIL", f"sweep error: {type(exc).__name__}: {exc}"
            counts[verdict] += 1
            print(f"{verdict} {case.name:40s} {case.defect:8s} {observed}", flush=True)
    finally:
        if args.keep:
            print(f"kept {base}")
        else:
            for p in base.rglob("*"):  # read-only folders of the nobody cases
                if p.is_dir() and not p.is_symlink():
                    os.chmod(p, 0o755)
            shutil.rmtree(base, ignore_errors=True)
    print(f"total: {len(selected)} cases, {counts['PASS']} pass, {counts['FAIL']} fail, {counts['SKIP']} skip")
    return 1 if counts["FAIL"] else 0


if __name__ == "__main__":
    sys.exit(main())
