"""Issue 16, output paths and OS errors (RELIABILITY.md D1, D8 except the campaign store, D13, D16's closed stdout).

* D1: an output path naming a device node, a FIFO or a symbolic link is written through, never replaced
  by a regular file; a folder, a block device or a dangling link is refused.
* D8: OS errors while writing (stdout on /dev/full, a file-size limit, an unwritable folder, ``-o`` naming a
  folder or a path under a file, ``run -o`` naming a file or a device) give one ``Error:`` line, no traceback.
* D13: ``-o`` naming one of the command's own inputs (the recipe, its surface, a ``--set`` file) is refused.

Device nodes are made with ``os.mknod`` in ``tmp_path`` (root only: skipped otherwise); the unwritable
folder is ``chmod 0555`` for a user and ``chattr +i`` for root (skipped where neither works).
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
SURFACES = ROOT / "surfaces"
FACTORS = RECIPES / "factors-seed000-l18.yaml"
HILBERT = RECIPES / "die-hilbert4.yaml"
SIM = RECIPES / "sim-seed000-pidff.yaml"
TIMEOUT_S = 300  # an upper bound for a loaded 2-core machine; each command takes a second or two


def one_error(err: str, *parts: str) -> str:
    """The single ``Error:`` line of ``err`` (no traceback, nothing else), holding every one of ``parts``."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("Error: "), err
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


def char_device(path: Path, major: int, minor: int) -> Path:
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(major, minor))
    except (PermissionError, OSError) as exc:
        pytest.skip(f"cannot make a device node here ({exc})")
    return path


def is_chr(path: Path) -> bool:
    return stat.S_ISCHR(os.lstat(path).st_mode)


def finplan(*args, cwd: Path, stdout=subprocess.PIPE, preexec=None, shell_redirect: str = ""):
    """Run the console script in a subprocess: (exit code, stdout, stderr)."""
    cmd = [sys.executable, "-m", "finplan", *[str(a) for a in args]]
    if shell_redirect:
        cmd = ["sh", "-c", 'exec "$@" ' + shell_redirect, "sh", *cmd]
    res = subprocess.run(cmd, cwd=cwd, stdout=stdout, stderr=subprocess.PIPE, preexec_fn=preexec,
                         timeout=TIMEOUT_S, stdin=subprocess.DEVNULL)
    out = res.stdout.decode("utf-8", "replace") if isinstance(res.stdout, bytes) else ""
    return res.returncode, out, res.stderr.decode("utf-8", "replace")


# --- D1: devices, FIFOs and symbolic links at the output path --------------------------------------------


def test_o_dev_null_node_is_written_through_not_replaced(cli, tmp_path):
    null = char_device(tmp_path / "nulldev", 1, 3)
    code, out, err = cli("taguchi", "design", FACTORS, "--array", "L18", "-o", null)
    assert code == 0, err
    assert is_chr(null) and os.stat(null).st_rdev == os.makedev(1, 3)


@pytest.mark.parametrize("cmd", [("taguchi", "design", FACTORS, "--array", "L18"),
                                 ("path", "generate", HILBERT)])
def test_o_dev_full_node_gives_one_error_line_and_stays_a_device(cli, tmp_path, cmd):
    full = char_device(tmp_path / "fullnode.csv", 1, 7)
    code, _, err = cli(*cmd, "-o", full)
    assert code == 1, err
    one_error(err, str(full), "No space left on device")
    assert is_chr(full) and os.stat(full).st_rdev == os.makedev(1, 7)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


def test_o_symlink_to_proc_self_stdout_prints_and_keeps_the_link(tmp_path):
    link = tmp_path / "stdout.csv"
    link.symlink_to("/proc/self/fd/1")
    code, out, err = finplan("taguchi", "design", FACTORS, "--array", "L18", "-o", link, cwd=tmp_path)
    assert code == 0, err
    assert out.startswith("run,order,tool_diameter_mm,"), out
    assert os.path.islink(link) and os.readlink(link) == "/proc/self/fd/1"


def test_o_link_to_dev_stdout_appends_to_the_shells_file_in_order(tmp_path):
    """``-o /dev/stdout >> log``: written through fd 1 (as ``-o -``), so the log keeps what it held."""
    link = tmp_path / "out.csv"
    link.symlink_to("/dev/stdout")
    log = tmp_path / "log.txt"
    log.write_text("before\n")
    with open(log, "ab") as fh:
        code, _, err = finplan("taguchi", "design", FACTORS, "--array", "L18", "-o", link, cwd=tmp_path, stdout=fh)
    assert code == 0, err
    text = log.read_text()
    assert text.startswith("before\nrun,order,tool_diameter_mm,"), text
    assert text.rstrip().endswith(f"wrote {link}")  # the summary follows the sheet
    assert os.path.islink(link) and os.readlink(link) == "/dev/stdout"


def test_o_symlink_to_a_file_rewrites_the_target_and_keeps_the_link(cli, tmp_path):
    real = tmp_path / "real.csv"
    real.write_text("old\n")
    real.chmod(0o640)
    link = tmp_path / "link.csv"
    link.symlink_to("real.csv")
    code, _, err = cli("taguchi", "design", FACTORS, "--array", "L18", "-o", link)
    assert code == 0, err
    assert os.path.islink(link) and os.readlink(link) == "real.csv"
    assert real.read_text().startswith("run,order,")
    assert stat.S_IMODE(real.stat().st_mode) == 0o640  # an existing file keeps its permission bits


def test_o_symlink_to_dev_full_gives_one_error_line_and_keeps_the_link(cli, tmp_path):
    link = tmp_path / "full.csv"
    link.symlink_to("/dev/full")
    code, _, err = cli("path", "generate", HILBERT, "-o", link)
    assert code == 1, err
    one_error(err, "No space left on device")
    assert os.path.islink(link) and os.readlink(link) == "/dev/full"


def test_o_block_device_is_refused_and_stays(cli, tmp_path):
    node = tmp_path / "disk.csv"
    try:
        os.mknod(node, 0o600 | stat.S_IFBLK, os.makedev(7, 0))  # a loop device's numbers; never opened
    except OSError as exc:
        pytest.skip(f"cannot make a device node here ({exc})")
    code, _, err = cli("taguchi", "design", FACTORS, "--array", "L18", "-o", node)
    assert code == 2, err
    one_error(err, str(node), "block device")
    assert stat.S_ISBLK(os.lstat(node).st_mode)


def test_o_dangling_symlink_is_refused_and_not_followed(cli, tmp_path):
    link = tmp_path / "p.csv"
    link.symlink_to(tmp_path / "elsewhere" / "made.csv")
    code, _, err = cli("path", "generate", HILBERT, "-o", link)
    assert code == 2, err
    one_error(err, str(link), "symbolic link to a missing file")
    assert os.path.islink(link) and not (tmp_path / "elsewhere").exists()


def test_o_fifo_is_written_to_its_reader(cli, tmp_path):
    fifo = tmp_path / "sheet.csv"
    os.mkfifo(fifo)
    got: list[bytes] = []

    def reader() -> None:
        with open(fifo, "rb") as fh:
            got.append(fh.read())

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    code, _, err = cli("taguchi", "design", FACTORS, "--array", "L18", "-o", fifo)
    th.join(30)
    assert code == 0, err
    assert got and got[0].startswith(b"run,order,")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_library_atomic_write_never_replaces_a_device(tmp_path):
    from finplan.errors import FinplanError
    from finplan.fileio import atomic_write, write_text_atomic

    null = char_device(tmp_path / "n", 1, 3)
    write_text_atomic(null, "x" * 100_000)
    assert is_chr(null)
    full = char_device(tmp_path / "f", 1, 7)
    with pytest.raises(FinplanError, match=r"f: cannot write \(No space left on device\)"):
        with atomic_write(full) as fh:
            fh.write("x" * 100_000)
    assert is_chr(full)


# --- D8: OS errors while writing -------------------------------------------------------------------------


@pytest.mark.parametrize("args", [("recipe", "schema"), ("recipe", "check", HILBERT), ("backends", "list"),
                                  ("taguchi", "design", FACTORS, "--array", "L18"),
                                  ("path", "generate", HILBERT, "--format", "json"), ("path", "generate", HILBERT,
                                                                                     "-o", "-"),
                                  ("--version",), ("path", "--help")],
                         ids=["schema", "check", "backends", "design", "generate-json", "generate-o-dash", "version",
                              "help"])
def test_stdout_on_dev_full_gives_one_error_line(tmp_path, args):
    with open("/dev/full", "wb") as full:
        code, _, err = finplan(*args, cwd=tmp_path, stdout=full)
    assert code == 1, err
    one_error(err, "standard output", "No space left on device")


def test_stdout_closed_is_refused_not_a_silent_exit_0(tmp_path):
    code, _, err = finplan("recipe", "schema", cwd=tmp_path, stdout=None, shell_redirect=">&-")
    assert code == 2, err
    one_error(err, "standard output is closed")


def _fsize_limit(nbytes: int):
    def limit() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return limit


@pytest.mark.parametrize("name", ["p.csv", "p.json"])
def test_file_too_large_gives_one_error_line_and_no_file(tmp_path, name):
    code, _, err = finplan("path", "generate", HILBERT, "-o", name, cwd=tmp_path, preexec=_fsize_limit(64 * 1024))
    assert code == 1, err
    one_error(err, name, "File too large")
    assert list(tmp_path.iterdir()) == []  # no half-written file, no temporary file


def test_file_too_large_keeps_the_old_file(tmp_path):
    (tmp_path / "p.csv").write_text("old\n")
    code, _, err = finplan("path", "generate", HILBERT, "-o", "p.csv", cwd=tmp_path, preexec=_fsize_limit(64 * 1024))
    assert code == 1, err
    one_error(err, "File too large")
    assert (tmp_path / "p.csv").read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["p.csv"]


@pytest.fixture
def unwritable(tmp_path):
    """A folder nobody can create files in: chmod 0555 for a user, chattr +i for root (moot chmod)."""
    d = tmp_path / "ro"
    d.mkdir()
    if os.geteuid() != 0:
        d.chmod(0o555)
        yield d
        d.chmod(0o755)
        return
    if not shutil.which("chattr") or subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode:
        pytest.skip("root, and no chattr +i on this file system: chmod is moot")
    try:
        yield d
    finally:
        subprocess.run(["chattr", "-i", str(d)], capture_output=True)


def test_o_in_an_unwritable_folder_gives_one_error_line(cli, unwritable):
    code, _, err = cli("path", "generate", HILBERT, "-o", unwritable / "p.csv")
    assert code == 2, err
    one_error(err, str(unwritable / "p.csv"), "Permission denied")


def test_run_o_in_an_unwritable_folder_gives_one_error_line(cli, unwritable):
    code, _, err = cli("run", SIM, "-o", unwritable / "run")
    assert code == 2, err
    one_error(err, str(unwritable / "run"), "Permission denied")


@pytest.mark.parametrize("cmd", [("path", "generate", HILBERT), ("taguchi", "design", FACTORS, "--array", "L18"),
                                 ("recipe", "schema")], ids=["generate", "design", "schema"])
def test_o_naming_a_folder_gives_one_error_line(cli, tmp_path, cmd):
    d = tmp_path / "adir.csv"
    d.mkdir()
    (d / "keep").write_text("k")
    code, _, err = cli(*cmd, "-o", d)
    assert code == 2, err
    one_error(err, str(d), "is a folder")
    assert sorted(p.name for p in d.iterdir()) == ["keep"]


def test_o_under_a_file_gives_one_error_line(cli, tmp_path):
    f = tmp_path / "existing.csv"
    f.write_text("x\n")
    code, _, err = cli("path", "generate", HILBERT, "-o", f / "p.csv")
    assert code == 2, err
    one_error(err, str(f), "is a file, not a folder")
    assert f.read_text() == "x\n"


def test_run_o_an_existing_file_is_refused_before_the_run(cli, tmp_path):
    f = tmp_path / "a-file"
    f.write_text("mine\n")
    code, _, err = cli("run", SIM, "-o", f)
    assert code == 2, err
    one_error(err, str(f), "expected a run folder")
    assert f.read_text() == "mine\n"


def test_run_o_under_a_file_and_a_device_are_refused(cli, tmp_path):
    f = tmp_path / "a-file"
    f.write_text("mine\n")
    code, _, err = cli("run", SIM, "-o", f / "run")
    assert code == 2, err
    one_error(err, "is a file, not a folder")
    code, _, err = cli("run", SIM, "-o", "/dev/full")
    assert code == 2, err
    one_error(err, "/dev/full", "character device", "expected a run folder")


def test_last_resort_maps_named_os_errors_and_stdout_only():
    from finplan.cli._apps import STDOUT_NAME, os_error_line

    assert os_error_line(PermissionError(13, "Permission denied", "/x/y")) == ("/x/y: Permission denied", 2)
    assert os_error_line(OSError(28, "No space left on device", "/x/y")) == ("/x/y: No space left on device", 1)
    line, code = os_error_line(OSError(28, "No space left on device", STDOUT_NAME))
    assert code == 1 and line == "standard output: cannot write (No space left on device)"
    assert os_error_line(OSError(22, "Invalid argument")) is None  # no file named: a bug, keeps its traceback


# --- D13: -o naming the command's own input --------------------------------------------------------------


@pytest.fixture
def own(tmp_path):
    """A copy of recipes/ and surfaces/ side by side (the recipes name ../surfaces/...)."""
    shutil.copytree(RECIPES, tmp_path / "recipes", ignore=shutil.ignore_patterns("models", "programs"))
    shutil.copytree(SURFACES, tmp_path / "surfaces")
    return tmp_path


def test_o_over_the_recipes_own_surface_is_refused(cli, own):
    surf = own / "surfaces" / "die.json"
    before = surf.read_bytes()
    code, _, err = cli("path", "generate", own / "recipes" / "die-hilbert4.yaml", "-o", surf)
    assert code == 2, err
    one_error(err, "names an input of this command", "surface")
    assert surf.read_bytes() == before


def test_o_over_the_recipe_itself_is_refused(cli, own):
    recipe = own / "recipes" / "die-hilbert4.yaml"
    before = recipe.read_bytes()
    code, _, err = cli("path", "generate", recipe, "-o", recipe, "--output-format", "csv")
    assert code == 2, err
    one_error(err, "names an input of this command", "the recipe")
    assert recipe.read_bytes() == before


def test_o_over_a_hard_link_or_a_set_surface_is_refused(cli, own):
    surf = own / "surfaces" / "die.json"
    before = surf.read_bytes()
    os.link(surf, own / "same-inode.json")
    code, _, err = cli("path", "generate", own / "recipes" / "die-hilbert4.yaml", "-o", own / "same-inode.json")
    assert code == 2, err
    one_error(err, "names an input of this command")
    other = own / "other.json"
    shutil.copy(surf, other)
    code, _, err = cli("path", "generate", own / "recipes" / "die-hilbert4.yaml", "-o", other,
                       "--set", f"surface={other}")
    assert code == 2, err
    one_error(err, "names an input of this command")
    assert surf.read_bytes() == before and other.read_bytes() == before


def test_other_commands_refuse_their_own_input(cli, own):
    factors = own / "f.yaml"
    shutil.copy(FACTORS, factors)
    link = own / "f.csv"
    link.symlink_to("f.yaml")
    code, _, err = cli("taguchi", "design", factors, "--array", "L18", "-o", link)
    assert code == 2, err
    one_error(err, "names an input of this command", "the factors file")
    assert factors.read_bytes() == FACTORS.read_bytes()
    code, sheet, err = cli("taguchi", "design", factors, "--array", "L18", "-o", "-")
    assert code == 0, err
    results = own / "results.csv"
    results.write_text(sheet.replace(",\n", ",1.0\n"))
    before = results.read_bytes()
    code, _, err = cli("taguchi", "analyze", results, "--response", "ra_um", "--goal", "smaller", "-o", results)
    assert code == 2, err
    one_error(err, "names an input of this command", "the results table")
    assert results.read_bytes() == before


def test_two_outputs_of_one_command_naming_one_file_are_refused(cli, tmp_path):
    code, sheet, err = cli("taguchi", "design", FACTORS, "--array", "L18", "-o", "-")
    assert code == 0, err
    results = tmp_path / "results.csv"
    results.write_text(sheet.replace(",\n", ",1.0\n"))
    out = tmp_path / "a.png"
    code, _, err = cli("taguchi", "analyze", results, "--response", "ra_um", "--goal", "smaller", "-o", out,
                       "--plot", out)
    assert code == 2, err
    one_error(err, "names the same file as --output")
    assert not out.exists()
