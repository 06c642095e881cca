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

#: simulated control steps a run may take (duration x process.rate_hz): 4000 s at 1 kHz, 1000 s at 4 kHz
#: (the longest recipe of recipes/, die-zigzag, takes 506,305)
MAX_STEPS = 4_000_000
#: memory a simulated step takes at most, about (the loop's outputs and inputs, removal samples, the trace;
#: measured: 540 on die-zigzag and seed 004 at 1 kHz, 950 on seed 000 at 4 kHz) [bytes]: MAX_STEPS is
#: about 4 GB
BYTES_PER_STEP = 1000
#: cells of the roughness patch, (process.removal.patch_mm / resolution_um)^2: 2000 x 2000
MAX_PATCH_CELLS = 4_000_000
#: memory a patch cell takes, about (height fields, tables, the FFT of the initial field) [bytes]
BYTES_PER_PATCH_CELL = 200

#: the keys of every summary this backend returns (SPEC.md's, then the extras), what a campaign's
#: ``experiment.response`` is checked against before the first run
SUMMARY_KEYS = ("force_mean_n", "force_std_n", "force_pp_n", "force_max_abs_error_n", "overshoot_pct",
                "delay_time_s", "rise_time_s", "response_time_s", "removal_mean_um", "removal_cv",
                "sa_before_um", "sa_after_um", "ra_um", "duration_s", "wall_s",
                "offset_n", "sq_after_um", "ra_x_um", "ra_y_um", "patch_passes", "est_mae_n",
                "est_max_abs_error_n", "contact_start_s", "force_limit_n", "rate_hz", "steps")


def _count(x: float) -> str:
    return f"{x:,.0f}" if x < 1e15 else f"{x:.3g}"


def _about(n_bytes: float) -> str:
    if not n_bytes < float("inf"):
        return "more memory than any machine has"
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n_bytes >= size:
            amount = _count(n_bytes / size) if n_bytes >= 1e3 * size else f"{n_bytes / size:.3g}"
            return f"about {amount} {unit} of memory"
    return f"about {n_bytes / 1e3:.3g} kB of memory"


def check_steps(process: Any, duration_s: float, what: str = "process.duration_s") -> None:
    """Refuse a simulation of more than :data:`MAX_STEPS` control steps (RecipeError, exit 2).

    duration_s : the simulated time [s] (``process.duration_s``, else the trajectory's); ``what`` names it.
    """
    from ..errors import RecipeError

    rate = float(process.rate_hz)
    steps = float(duration_s) * rate
    if not steps <= MAX_STEPS:  # NaN and inf included
        raise RecipeError(f"{what} {duration_s:g} s x process.rate_hz {rate:g} Hz = {_count(steps)} simulated steps "
                          f"({_about(steps * BYTES_PER_STEP)}), more than the sim backend's "
                          f"{MAX_STEPS:,} (shorten the run or lower process.rate_hz)")


def check_patch(process: Any) -> None:
    """Refuse a roughness patch of more than :data:`MAX_PATCH_CELLS` cells (RecipeError, exit 2)."""
    from ..errors import RecipeError

    rm = process.removal
    side = float(rm.patch_mm) * 1000.0 / float(rm.resolution_um)
    if side < float("inf"):
        side = float(max(round(side), 8))  # cells a side, as sim.roughness.process_patch counts them
    cells = side * side
    if not cells <= MAX_PATCH_CELLS:
        raise RecipeError(f"process.removal.patch_mm {rm.patch_mm:g} mm at process.removal.resolution_um "
                          f"{rm.resolution_um:g} um is a roughness patch of {_count(side)} x {_count(side)} "
                          f"cells "
                          f"({_about(cells * BYTES_PER_PATCH_CELL)}), more than the sim backend's "
                          f"{MAX_PATCH_CELLS:,} (a smaller patch or a coarser resolution)")


class SimBackend:
    """The built-in simulation backend (name ``sim``)."""

    name = "sim"
    version = __version__
    capabilities = Capabilities(simulate=True)
    #: what a campaign's fork server imports once for the workers it forks (their warm_up() then only loads
    #: the compiled kernels): the simulation (its removal map needs no scipy module: numpy's FFT, its own
    #: bilinear resampling; a map large enough for threaded FFTs imports scipy.fft in the run)
    warm_modules = ("finplan.sim.engine",)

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

    summary_keys = SUMMARY_KEYS

    def check_recipe(self, recipe: Any) -> None:
        """Refuse, before planning, a recipe this backend cannot run: the process checked with the
        actuator's force limits and every gain known, the simulated steps of ``process.duration_s``
        (:func:`check_steps`) and the roughness patch's cells (:func:`check_patch`) bounded
        (LimitError / RecipeError, exit 2)."""
        from ..errors import InputError
        from ..sim.checks import check_process

        try:
            check_process(recipe.process)
        except InputError as exc:
            raise type(exc)(f"{recipe.source}: {exc}") from None
        self._check_work(recipe)

    def check_plan(self, plan: "Plan") -> None:
        """Refuse, before simulating, a plan too long to simulate: :func:`check_steps` of
        ``process.duration_s`` or, without it, of the trajectory's duration, and :func:`check_patch`."""
        self._check_work(plan.recipe, plan.trajectory)

    @staticmethod
    def _check_work(recipe: Any, trajectory: Any = None) -> None:
        from ..errors import InputError

        process = recipe.process
        try:
            if process.duration_s is not None:
                check_steps(process, process.duration_s)
            elif trajectory is not None:
                check_steps(process, trajectory.duration_s, "the trajectory's duration (process.duration_s not set)")
            check_patch(process)
        except InputError as exc:
            raise type(exc)(f"{recipe.source}: {exc}") from None

    def run(self, plan: "Plan", options: RunOptions | None = None) -> RunResult:
        """Simulate ``plan`` (recipe process/tool/seed, trajectory, surface bounds).

        Raises the InputError family for bad input (exit 2) and
        SimulationDivergedError when the loop goes unstable (exit 1).
        """
        from ..sim.engine import small_pages

        options = options or RunOptions()
        recipe = plan.recipe
        process = recipe.process
        machine = getattr(recipe, "machine", None)
        max_f = getattr(machine, "max_force_n", None) if machine is not None else None
        if max_f is not None and max(process.force_n, process.force_start_n) > max_f:
            key = "force_n" if process.force_n >= process.force_start_n else "force_start_n"
            raise LimitError(f"{recipe.source}: process.{key} {getattr(process, key):g} N exceeds "
                             f"machine.max_force_n {max_f:g} N")
        self.check_plan(plan)  # the bounds of the work, before anything is allocated
        if options.progress:
            options.progress(0.0, "simulating")
        # the run's arrays, the trace's buffer and the surface's bounds (a 201 x 201 grid of a NURBS, made on
        # the first call): see finplan.sim.engine.small_pages
        with small_pages():
            bounds = None
            surface = getattr(plan, "surface", None)
            if surface is not None:
                try:
                    bounds = surface.bounds_mm
                except (AttributeError, NotImplementedError):  # pragma: no cover - surfaces without bounds
                    bounds = None
            return self._run(plan, options, bounds)

    def _run(self, plan: "Plan", options: RunOptions, bounds: Any) -> RunResult:
        """:meth:`run` from the simulation on."""
        from ..sim.engine import simulate

        recipe = plan.recipe
        process = recipe.process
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
    formatted in one compiled pass by :func:`finplan.sim.tracefmt.format_columns`)."""
    return str(trace_csv_bytes(trace), "ascii")


def trace_csv_bytes(trace: dict[str, Any]) -> "bytes | memoryview":
    """:func:`trace_csv` as ASCII bytes (a bytes-like object), formatted straight from the trace's columns
    (no table of them, no text copy): what :func:`write_run_files` writes."""
    from ..sim.tracefmt import format_columns

    cols = list(trace)
    return format_columns([trace[c] for c in cols], TRACE_PRECISION, header=",".join(cols) + "\n")


def trace_csv_chunks(trace: dict[str, Any]) -> Any:
    """:func:`trace_csv_bytes` as consecutive byte chunks (:func:`finplan.sim.tracefmt.format_column_chunks`):
    joined, the same bytes."""
    from ..sim.tracefmt import format_column_chunks

    cols = list(trace)
    return format_column_chunks([trace[c] for c in cols], TRACE_PRECISION, header=",".join(cols) + "\n")


def write_run_files(result: RunResult, out_dir: str | Path) -> dict[str, Path]:
    """Write ``summary.json`` and ``trace.csv`` into ``out_dir`` atomically.

    Each file is written to a temporary name and renamed into place once whole, so a failure leaves no
    half-written file behind (``trace.csv`` first: a failure to make it leaves neither file).  ``trace.csv`` is formatted a chunk at a time, each chunk written (and its
    disk write started) while the next is formatted (:func:`finplan.fileio.write_chunks`): the same bytes,
    and the closing fsync finds most of them on disk.
    """
    from ..fileio import atomic_write, write_bytes_atomic, write_chunks

    out = Path(out_dir)
    summary = summary_json(result.summary).encode("utf-8")
    chunks = trace_csv_chunks(result.trace)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "trace.csv", "wb") as fh:  # first: a failure of its formatting leaves nothing
        write_chunks(fh, chunks)
    write_bytes_atomic(out / "summary.json", summary)
    return {"summary.json": out / "summary.json", "trace.csv": out / "trace.csv"}
