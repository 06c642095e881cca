"""The program backend ``gcode``: writes ``program.ngc`` and, with ``--port``, streams it to a grbl.

>>> from finplan.backends import get_backend, RunOptions          # doctest: +SKIP
>>> get_backend("gcode").run(plan, RunOptions(out_dir=Path("out"))).files   # doctest: +SKIP
{'program.ngc': PosixPath('out/program.ngc')}

The program is the G-code of :func:`finplan.program.gcode.gcode_program` in
the recipe's ``output.dialect``.
Before anything is written or sent, the program itself is checked: every
line must be G-code words or a comment (a recipe text cannot smuggle a line
in), and every position and feed it commands is checked against the
``machine:`` limits (:func:`finplan.limits.check_program`, the approach and
retract moves included, which the trajectory does not hold).  Streaming moves
real hardware, so it needs ``execute`` (and a ``machine:`` section, which
:func:`finplan.backends.dispatch` requires); the stream log (every line sent,
every answer) is ``stream.log`` in the run folder.  An operator's feed hold
is waited out, with a message through ``options.progress`` and the log.
``options.stop`` set (a timeout, SIGTERM, Ctrl-C: see
:func:`finplan.campaign.single.run_recipe`) stops the stream with a feed
hold and a soft reset (:class:`~finplan.backends.grbl.StreamStopped`).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

from .. import __version__
from ..errors import InputError, LimitError
from ..program.gcode import program_moves
from .base import Capabilities, RunOptions, RunResult

if TYPE_CHECKING:  # pragma: no cover
    from ..campaign.spec import MachineSpec
    from ..planning import Plan

__all__ = ["GcodeBackend", "program_moves", "check_program"]

_SUMMARY_KEYS = ("force_mean_n", "force_std_n", "force_pp_n", "force_max_abs_error_n", "overshoot_pct",
                 "delay_time_s", "rise_time_s", "response_time_s", "removal_mean_um", "removal_cv",
                 "sa_before_um", "sa_after_um", "ra_um", "duration_s", "wall_s")


def check_program(text: str, machine: "MachineSpec", source: str = "program.ngc") -> None:
    """Refuse a program whose lines are not G-code, or whose moves leave the machine's limits (LimitError)."""
    from ..limits import LimitReport, check_program as program_violations
    from .grbl import prepare_program

    prepare_program(text, line_max=10**6)  # every line G-code words or a comment: nothing smuggled in
    found = program_violations(text, machine)
    if found:
        raise LimitError(LimitReport((), tuple(found)).message(source))


class GcodeBackend:
    """Writes the G-code program; streams it to a grbl-compatible controller given ``options.port``."""

    name = "gcode"
    version = __version__
    capabilities = Capabilities(write_program=True, stream=True)
    #: the keys of every summary it returns (a campaign's response is checked against them before any run)
    summary_keys = _SUMMARY_KEYS + ("program_lines", "streamed_lines")

    def capabilities_for(self, options: RunOptions) -> Capabilities:
        return Capabilities(write_program=True, stream=True, moves_hardware=bool(options.port))

    def program(self, plan: "Plan", options: RunOptions | None = None) -> str:
        """The checked program text (its moves and feeds against the machine limits).

        Streamed (``options.port``), the program is in the grbl dialect whatever
        ``output.dialect`` says: the streamer speaks grbl's protocol.
        """
        import dataclasses

        from ..program.gcode import gcode_program

        recipe = plan.recipe
        if options is not None and options.port and recipe.output.dialect != "grbl":
            recipe = dataclasses.replace(recipe, output=dataclasses.replace(recipe.output, dialect="grbl"))
        text = gcode_program(plan.trajectory, recipe)
        check_program(text, plan.recipe.machine, getattr(plan.recipe, "source", "") or "program.ngc")
        return text

    def comment(self, text: str) -> str:
        """``text`` as one comment line of the program (``run --dry-run`` puts its notes in the program).

        A ``;`` comment: LinuxCNC and grbl both end the line's code there, and
        finplan's streamer drops it; a ``%`` could not start a line anyway.
        """
        return "; " + " ".join(str(text).replace("%", " percent").split())

    def preview(self, plan: "Plan", options: RunOptions) -> str:
        from ..limits import warn_unchecked

        text = self.program(plan, options)
        warn_unchecked(plan.recipe.machine, getattr(plan.recipe, "source", ""), "what backend 'gcode' writes")
        if options.port:
            from .grbl import prepare_program

            n = len(prepare_program(text))
            return text.rstrip("\n") + f"\n; dry run: would stream {n} lines to {options.port}\n"
        return text

    def run(self, plan: "Plan", options: RunOptions) -> RunResult:
        t0 = time.perf_counter()
        text = self.program(plan, options)
        files: dict[str, Path] = {}
        log: list[str] = [f"gcode: program of {len(text.splitlines())} lines"]
        if options.out_dir is not None:
            from ..fileio import write_text_atomic

            path = Path(options.out_dir) / "program.ngc"
            write_text_atomic(path, text)
            files["program.ngc"] = path
            log.append(f"gcode: wrote {path}")
        streamed = 0
        if options.port:
            if not options.execute:
                raise InputError(f"backend 'gcode' with --port {options.port} moves real hardware: add --execute")
            streamed = self._stream(text, options, files, log)
        summary = {k: math.nan for k in _SUMMARY_KEYS}
        summary.update(duration_s=plan.trajectory.duration_s, program_lines=float(len(text.splitlines())),
                       streamed_lines=float(streamed), wall_s=time.perf_counter() - t0)
        return RunResult(summary=summary, files=files, log=log, backend=self.name)

    def _stream(self, text: str, options: RunOptions, files: dict[str, Path], log: list[str]) -> int:
        from .grbl import check_grbl, open_transport, prepare_program, stream_program

        lines = prepare_program(text)
        check_grbl(lines)
        fh = None
        if options.out_dir is not None:
            # appended and flushed line by line: after a crash it still tells what was sent
            path = Path(options.out_dir) / "stream.log"
            fh = open(path, "w", encoding="utf-8")
            files["stream.log"] = path

        def write(entry: str) -> None:
            if fh is not None:
                fh.write(entry + "\n")
                fh.flush()
            else:
                log.append(entry)

        state = {"done": 0}

        def progress(done: int, total: int) -> None:
            state["done"] = done
            if options.progress:
                options.progress(done / max(total, 1), f"{done}/{total} lines")

        def message(text: str) -> None:
            # an operator's hold, its end: in the log and through the progress callback, to be seen
            log.append(f"gcode: {text}")
            if options.progress:
                options.progress(state["done"] / max(len(lines), 1), text)

        extra = dict(options.extra)
        kw = {k: float(extra[k]) for k in ("answer_timeout_s", "wake_s", "hold_wait_s") if k in extra}
        transport = open_transport(options.port, int(extra.get("baud", 115200)))
        try:
            write(f"# streaming {len(lines)} lines to {options.port}")
            res = stream_program(lines, transport, write, on_line=progress, on_message=message, stop=options.stop,
                                 **kw)
            write(f"# done: {res.lines_ok} lines acknowledged in {res.duration_s:.3f} s, "
                  f"largest buffer fill {res.max_fill_bytes} bytes")
            log.append(f"gcode: streamed {res.lines_ok} lines to {options.port}")
            return res.lines_ok
        finally:
            transport.close()
            if fh is not None:
                fh.close()
