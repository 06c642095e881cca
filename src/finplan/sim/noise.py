"""The sensor noise of a run, drawn by a compiled loop from the run's ``numpy.random.Generator``.

``normal(rng, 0.0, std, n)`` is ``rng.normal(0.0, std, n)``, the same numbers (numba draws
``standard_normal`` from the generator's own bit generator with NumPy's algorithm, and the value is
``loc + scale * z`` as NumPy forms it), in about half the time; without numba it is NumPy's call.
"""

from __future__ import annotations

import numpy as np


def _fill(rng, loc, scale, out):
    """out[i] = loc + scale * rng.standard_normal() for every i, in order."""
    for i in range(out.shape[0]):
        out[i] = loc + scale * rng.standard_normal()
    return out


HAVE_NUMBA = False
try:  # pragma: no branch
    from numba import njit as _njit

    from ..jitload import lean_cache_loads

    lean_cache_loads()
    _fill_c = _njit(cache=True, nogil=True)(_fill)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - optional dependency (finplan[sim])
    _fill_c = None


def normal(rng: np.random.Generator, loc: float, scale: float, n: int) -> np.ndarray:
    """``rng.normal(loc, scale, n)``: the same (n,) array and the generator left in the same state."""
    if _fill_c is None or n == 0 or not scale >= 0.0:
        return rng.normal(loc, scale, n)
    return _fill_c(rng, float(loc), float(scale), np.empty(n))
