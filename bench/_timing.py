"""What the benchmarks share: interleaved best-of timing, the machine's load, geomdl's cost per point.

The scripts are run as ``python bench/NAME.py``, so this folder is on ``sys.path`` and they import it
as ``_timing``.
"""

from __future__ import annotations

import os
import time

import numpy as np


def best_of_each(fns: dict, repeat: int, warm: bool = True) -> dict:
    """Best wall time of each function [s], timed in interleaved rounds (after one warm-up run each).

    Interleaving gives every measurement the same share of the machine's load, so that ratios
    between them are fair on a busy machine.
    """
    if warm:
        for fn in fns.values():
            fn()
    best = {k: float("inf") for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t)
    return best


def load() -> str:
    """The load averages and the core count, for every printed figure."""
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} cores"


def hilbert8_uv() -> np.ndarray:
    """(65,536, 2) the cell centres of a Hilbert order-8 path over the unit square."""
    from finplan.toolpaths.hilbert import hilbert_cells

    return (hilbert_cells(8) + 0.5) / 256.0


def geomdl_point_normal_s(die, uv: np.ndarray, subset: int, repeat: int, warm: bool = False) -> float:
    """geomdl's time per point [s] for a point and its normal on ``die`` (a NURBS surface), best of
    ``repeat`` over an evenly spread ``subset`` of the (u, v) in ``uv`` (all of them take ~10 s)."""
    from geomdl import operations

    g = die.to_geomdl()
    pick = np.linspace(0, len(uv) - 1, subset).astype(int)
    gu, gv = die.to_geomdl_params(uv[pick, 0], uv[pick, 1])

    def geomdl_subset():
        for a, b in zip(gu.tolist(), gv.tolist()):
            g.evaluate_single((a, b))
            operations.normal(g, (float(a), float(b)))

    return best_of_each({"g": geomdl_subset}, repeat, warm=warm)["g"] / subset
