"""Imported by a campaign pool's fork server (the sim backend's ``warm_modules``): loads the simulation's
compiled kernels from numba's on-disk cache once, in the server, so that every worker it forks starts with
them loaded instead of loading them itself (numba's first call in a process: its registries and the
kernels' code, 0.3-0.5 s a worker).

The kernels are loaded as a worker runs them: with one thread (``FINPLAN_SIM_THREADS=1`` while it runs,
as :func:`finplan.sim.pages.helper_cpus` gives a pool's worker), so that no helper thread is started in
the server before it forks.  A failure is left to the runs, which load the kernels themselves.
"""

from __future__ import annotations

import os


def warm() -> None:
    """:meth:`finplan.backends.sim.SimBackend.warm_up` with one thread; never raises."""
    before = os.environ.get("FINPLAN_SIM_THREADS")
    os.environ["FINPLAN_SIM_THREADS"] = "1"
    try:
        from ..backends.sim import SimBackend

        SimBackend().warm_up()
    except Exception:  # noqa: BLE001 - each run loads what it needs, and reports what fails
        pass
    finally:
        if before is None:
            os.environ.pop("FINPLAN_SIM_THREADS", None)
        else:
            os.environ["FINPLAN_SIM_THREADS"] = before


warm()
