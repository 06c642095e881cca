"""Force-trace metrics of a run: contact-phase statistics and step-response figures.

Step figures follow seed 004 (Tables 2-3): the *delay* runs from the command
change until the force has changed (by 2 % of the step); the *rise* is the
10-90 % time of the step; the *response time* is delay + rise; *overshoot* is
the largest excursion beyond the target in percent of the step; the *offset*
is the mean error over the last 20 % of the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._types import FloatArray
from ..tolerances import TOL


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures (seed 004 Tables 2-3); NaN where not reached.

    delay_time_s, rise_time_s, response_time_s [s]; overshoot_pct [%];
    offset_n : mean force minus command over the last 20 % [N];
    t_contact_s : start of the contact phase (90 % of the step first reached) [s].
    """

    delay_time_s: float
    rise_time_s: float
    response_time_s: float
    overshoot_pct: float
    offset_n: float
    t_contact_s: float


def step_metrics(t_s: FloatArray, force_n: FloatArray, cmd_n: FloatArray, step_s: float = 0.0) -> StepMetrics:
    """Figures of the response of ``force_n`` to the command change at ``step_s``.

    t_s, force_n, cmd_n : (n,) float - time [s], force [N], command [N].
    """
    nan = math.nan
    i0 = int(np.searchsorted(t_s, step_s - TOL.time_s))
    if i0 >= len(t_s) - 1:
        return StepMetrics(nan, nan, nan, nan, nan, nan)
    f0 = float(force_n[max(i0 - 1, 0)]) if i0 > 0 else 0.0
    target = float(cmd_n[-1])
    step = target - f0
    tail = force_n[int(0.8 * len(force_n)):]
    offset = float(np.mean(tail) - target) if len(tail) else nan
    if abs(step) < TOL.force_n:
        return StepMetrics(nan, nan, nan, 0.0, offset, float(t_s[i0]))
    y = force_n[i0:] - f0
    y /= step  # in place: the same values as (force_n[i0:] - f0) / step with one array fewer

    def first(level: float) -> float:
        hit = y >= level
        i = int(np.argmax(hit))  # the first True (argmax stops at it); no index array
        return float(t_s[i0 + i] - t_s[i0]) if hit[i] else nan

    delay = first(0.02)
    t10, t90 = first(0.1), first(0.9)
    rise = t90 - t10
    over = max(0.0, float(np.max(y)) - 1.0) * 100.0
    return StepMetrics(delay, rise, delay + rise, over, offset, float(t_s[i0]) + t90 if not math.isnan(t90) else nan)


def force_stats(force_n: FloatArray, cmd_n: FloatArray, mask: "FloatArray | slice | None" = None) -> dict[str, float]:
    """Mean, standard deviation, peak-to-peak and largest |error| of the force over ``mask`` (a boolean
    array or a slice: a slice takes views, the same values without copies)."""
    f = force_n if mask is None else force_n[mask]
    c = cmd_n if mask is None else cmd_n[mask]
    if f.size == 0:
        return {"force_mean_n": math.nan, "force_std_n": math.nan, "force_pp_n": math.nan,
                "force_max_abs_error_n": math.nan}
    mean = np.mean(f)
    d = f - mean  # one scratch array for both figures (in place: the same values, no fresh pages)
    np.square(d, out=d)
    std = np.sqrt(np.mean(d))
    np.subtract(f, c, out=d)
    np.abs(d, out=d)
    return {"force_mean_n": float(mean), "force_std_n": float(std),
            "force_pp_n": float(np.max(f) - np.min(f)), "force_max_abs_error_n": float(np.max(d))}


def count_crossings(t_s: FloatArray, force_n: FloatArray, target_n: float, after_s: float) -> int:
    """Times the force crosses ``target_n`` after ``after_s`` (oscillation count)."""
    m = t_s >= after_s
    d = np.sign(force_n[m] - target_n)
    d = d[d != 0]
    return int(np.count_nonzero(np.diff(d)))


def lowpass_offline(x: FloatArray, rate_hz: float, cutoff_hz: float) -> FloatArray:
    """Ideal zero-phase low-pass (FFT), as seed 001 does offline to its sensor signal (30 Hz)."""
    n = len(x)
    spec = np.fft.rfft(x - x.mean())
    freqs = np.fft.rfftfreq(n, 1.0 / rate_hz)
    spec[freqs > cutoff_hz] = 0.0
    return np.fft.irfft(spec, n) + x.mean()
