"""The simulation backend: runs a plan in the virtual finishing cell (:mod:`finplan.sim`).

Registered under the entry-point group ``finplan.backends`` as ``sim``.
``run(plan, options)`` returns the SPEC.md summary and a trace; with
``options.out_dir`` it writes ``summary.json`` and ``trace.csv``, atomically
and only after the whole simulation succeeded.  The result keeps the removal
map and the roughness patch for the run's picture
(:func:`finplan.plots.run.run_figure`, drawn by ``run --plot FILE``).

Determinism: the same recipe and seed give the same bytes of ``trace.csv`` and
of ``summary.json`` except ``wall_s`` (the measured wall time); pass
``options.extra = {"wall_time": False}`` to write ``wall_s`` as 0.0 and get
identical bytes.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import __version__
from ..errors import LimitError
from .base import Capabilities, RunOptions, RunResult

if TYPE_CHECKING:  # pragma: no cover
    from ..planning import Plan

TRACE_FLOAT_FORMAT = "%.9g"
TRACE_PRECISION = 9  # significant digits of TRACE_FLOAT_FORMAT


class SimBackend:
    """The built-in simulation backend (name ``sim``)."""

    name = "sim"
    version = __version__
    capabilities = Capabilities(simulate=True)

    def warm_up(self) -> None:
        """Import the simulation and load its compiled kernels from numba's on-disk cache (about 0.3 s for
        the force loop) by simulating 0.05 s of a 1 mm pass: campaign workers call it before a run's clock
        starts, so that the first run of each worker costs what the others do."""
        from ..sim.engine import simulate
        from ..sim.paths import straight_pass
        from ..sim.spec import ProcessSpec, RemovalSpec

        simulate(straight_pass(length_mm=1.0, feed_mm_s=20.0),
                 ProcessSpec(duration_s=0.05, removal=RemovalSpec(patch_mm=0.2, resolution_um=20)), None, 0)
        trace_csv({"t_s": [0.0, 0.5], "force_n": [1.0, 2.0]})

    def check_recipe(self, recipe: Any) -> None:
        """Refuse, before planning, a recipe this backend cannot run: the process checked with the
        actuator's force limits and every gain known (LimitError / RecipeError, exit 2)."""
        from ..errors import InputError
        from ..sim.checks import check_process

        try:
            check_process(recipe.process)
        except InputError as exc:
            raise type(exc)(f"{recipe.source}: {exc}") from None

    def run(self, plan: "Plan", options: RunOptions | None = None) -> RunResult:
        """Simulate ``plan`` (recipe process/tool/seed, trajectory, surface bounds).

        Raises the InputError family for bad input (exit 2) and
        SimulationDivergedError when the loop goes unstable (exit 1).
        """
        from ..sim.engine import simulate

        options = options or RunOptions()
        recipe = plan.recipe
        process = recipe.process
        machine = getattr(recipe, "machine", None)
        max_f = getattr(machine, "max_force_n", None) if machine is not None else None
        if max_f is not None and max(process.force_n, process.force_start_n) > max_f:
            raise LimitError(f"{recipe.source}: process.force_n {process.force_n:g} N exceeds "
                             f"machine.max_force_n {max_f:g} N")
        bounds = None
        surface = getattr(plan, "surface", None)
        if surface is not None:
            try:
                bounds = surface.bounds_mm
            except (AttributeError, NotImplementedError):  # pragma: no cover - surfaces without bounds
                bounds = None
        if options.progress:
            options.progress(0.0, "simulating")
        res = simulate(plan.trajectory, process, recipe.tool, recipe.seed, bounds_mm=bounds)
        if not options.extra.get("wall_time", True):
            res.summary["wall_s"] = 0.0
        result = RunResult(summary=res.summary, trace=res.trace, backend=self.name,
                           log=[f"sim: {int(res.summary['steps'])} steps at {process.rate_hz:g} Hz, "
                                f"controller {process.controller}, estimator {process.estimator}, "
                                f"filters {list(process.filter) or 'none'}"])
        from ..sim.kernel import HAVE_NUMBA

        if not HAVE_NUMBA:
            result.log.append("sim: numba is not installed, the loops ran as plain Python (about 300x slower); "
                              "install it with: pip install 'finplan[sim]'")
        result._sim = res  # type: ignore[attr-defined]  # maps for the run's picture (finplan.plots.run)
        if options.out_dir is not None:
            result.files = write_run_files(result, options.out_dir)
        if options.progress:
            options.progress(1.0, "done")
        return result


def summary_json(summary: dict[str, float]) -> str:
    """``summary.json`` text: keys in SPEC.md order then sorted extras; NaN as null."""
    from ..sim.engine import SUMMARY_KEYS

    keys = [k for k in SUMMARY_KEYS if k in summary] + sorted(k for k in summary if k not in SUMMARY_KEYS)

    from ..jsonio import json_text

    return json_text({k: float(summary[k]) for k in keys}, indent=2, newline=True)


def trace_csv(trace: dict[str, Any]) -> str:
    """``trace.csv`` text (``t_s`` first, every value as ``%.9g``: the bytes ``numpy.savetxt`` wrote,
    formatted in one compiled pass by :func:`finplan.sim.tracefmt.format_rows`)."""
    import numpy as np

    from ..sim.tracefmt import format_rows

    cols = list(trace)
    data = np.column_stack([np.asarray(trace[c], float) for c in cols]) if cols else np.zeros((0, 0))
    return ",".join(cols) + "\n" + format_rows(data, TRACE_PRECISION)


def write_run_files(result: RunResult, out_dir: str | Path) -> dict[str, Path]:
    """Write ``summary.json`` and ``trace.csv`` into ``out_dir`` atomically.

    Everything is rendered in memory first; files are then renamed into place,
    so a failure leaves no half-written file behind.
    """
    from ..fileio import write_text_atomic

    out = Path(out_dir)
    texts = {"summary.json": summary_json(result.summary), "trace.csv": trace_csv(result.trace)}
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    for name, text in texts.items():
        write_text_atomic(out / name, text)
        files[name] = out / name
    return files
