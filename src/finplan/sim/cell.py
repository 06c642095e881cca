"""The virtual cell: checks, the kernel's configuration and inputs, one force-loop run.

:func:`run_cell` validates the process against the registries and the
actuator's limits, derives the per-step inputs (force command, real-surface
error, vibration, noise, payload) from the trajectory with a seeded
``numpy.random.Generator``, and steps the compiled loop
(:mod:`finplan.sim.kernel`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._types import FloatArray
from ..control import filters as _flt
from ..errors import InputError, SimulationDivergedError
from ..tolerances import TINY, TOL
from . import actuators as _act
from . import kernel as K
from . import noise as _noise
from .pages import Prefault
from .checks import GENERIC_GAINS, check_names, check_process, resolve_gains  # noqa: F401
from .spec import ProcessSpec

@dataclass(frozen=True)
class CellRun:
    """The force loop of one run, sampled at the control rate.

    t_s : (n,) float - time [s].
    force_n : (n,) float - true contact force [N].
    force_meas_n : (n,) float - raw measured signal (force sensor or joint torque) [N].
    force_est_n : (n,) float - force used by the controller (estimate after filters) [N].
    force_cmd_n : (n,) float - force command [N].
    z_cmd_mm, z_mm : (n,) float - commanded and actual tool position along the normal [mm].
    drive : (n,) float - actuator force (force actuators) [N].
    notch_hz : (n,) float - notch centre frequency [Hz].
    surface_err_mm : (n,) float - real-surface error along the normal [mm].
    xy_mm : (n, 3) float - tool contact point (planned) [mm].
    speed_mm_s : (n,) float - path speed [mm/s].
    dir_xy : (n, 2) float - unit travel direction in xy [-].
    rate_hz : control rate [Hz].
    info : the resolved constants (gains, actuator parameters).
    """

    t_s: FloatArray
    force_n: FloatArray
    force_meas_n: FloatArray
    force_est_n: FloatArray
    force_cmd_n: FloatArray
    z_cmd_mm: FloatArray
    z_mm: FloatArray
    drive: FloatArray
    notch_hz: FloatArray
    surface_err_mm: FloatArray
    xy_mm: FloatArray
    speed_mm_s: FloatArray
    dir_xy: FloatArray
    rate_hz: float
    info: dict[str, Any] = field(default_factory=dict)

    def path_at(self, idx: np.ndarray) -> tuple[FloatArray, FloatArray]:
        """The planned point (m, 2) [mm] and travel direction (m, 2) of the steps ``idx`` (m,)."""
        return self.xy_mm[idx, :2], self.dir_xy[idx]


def _quat_axis(q: FloatArray) -> FloatArray:
    """Tool z axis in the world frame from (w, x, y, z) quaternions; (n, 4) -> (n, 3)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)


def _smooth_noise(rng: np.random.Generator, t: FloatArray, std: float, bw_hz: float) -> FloatArray:
    """A smooth random signal: sum of 16 sinusoids up to ``bw_hz``, standard deviation ``std``."""
    freqs = rng.uniform(0.05 * bw_hz, bw_hz, 16)
    phases = rng.uniform(0, 2 * np.pi, 16)
    sig = np.zeros_like(t)
    for f, ph in zip(freqs, phases):
        sig += np.sin(2 * np.pi * f * t + ph)
    return sig * (std / math.sqrt(8.0))


def cell_inputs(traj: Any, process: ProcessSpec, seed: int, duration_s: float | None = None) -> dict[str, FloatArray]:
    """Per-step inputs of the kernel, from the trajectory and the seeded generator."""
    rate = process.rate_hz
    dt = 1.0 / rate
    dur = duration_s if duration_s is not None else (process.duration_s if process.duration_s is not None
                                                   else traj.duration_s)
    n = max(int(round(dur * rate)), 2)
    t = np.arange(n) * dt
    t0 = float(traj.t_s[0]) if traj.n else 0.0
    tt = np.clip(t + t0, traj.t_s[0], traj.t_s[-1])
    pts = np.stack([np.interp(tt, traj.t_s, traj.points_mm[:, j]) for j in range(3)], axis=1)
    speed = np.interp(tt, traj.t_s, traj.feed_mm_s)
    if traj.n >= 2:
        d = np.gradient(pts[:, :2], axis=0)
    else:
        d = np.zeros((n, 2))
    norm = np.linalg.norm(d, axis=1)
    dir_xy = np.where(norm[:, None] > TOL.null_vector, d / np.maximum(norm, TINY)[:, None], np.array([1.0, 0.0]))
    # hold the direction through stops
    moving = norm > TOL.null_vector
    if moving.any() and not moving.all():
        idx = np.maximum.accumulate(np.where(moving, np.arange(n), 0))
        first = int(np.argmax(moving))
        idx[:first] = first
        dir_xy = dir_xy[idx]
    rng = np.random.default_rng(seed)
    er = process.errors
    xc = 0.5 * (traj.points_mm[:, 0].min() + traj.points_mm[:, 0].max()) if traj.n else 0.0
    ph = rng.uniform(0, 2 * np.pi, 2)
    lam = er.wave_len_mm
    err = (er.offset_mm + math.tan(math.radians(er.tilt_deg)) * (pts[:, 0] - xc)
           + er.wave_amp_mm * 0.5 * (np.sin(2 * np.pi * pts[:, 0] / lam + ph[0])
                                     + np.sin(2 * np.pi * pts[:, 1] / lam + ph[1])))
    if er.tracking_mm > 0:
        err = err + _smooth_noise(rng, t, er.tracking_mm, er.tracking_hz)
    else:
        rng.uniform(size=32)  # keep the stream aligned whatever the options
    errdot = np.gradient(err, dt) if n > 1 else np.zeros(n)
    # the step of the force command (seed 004 Tables 2-3)
    f_cmd = np.where(t >= process.step_s, process.force_n, process.force_start_n)
    vb = process.vibration
    if vb.amp_n > 0:
        f_inst = vb.freq_hz + vb.drift_hz * np.sin(2 * np.pi * t / vb.drift_period_s)
        phase = 2 * np.pi * np.cumsum(f_inst) * dt + rng.uniform(0, 2 * np.pi)
        vib = vb.amp_n * np.sin(phase)
    else:
        rng.uniform()
        vib = np.zeros(n)
    noise = rng.normal(0.0, process.sensor.noise_n, n) if process.sensor.noise_n > 0 else np.zeros(n)
    pl = process.payload
    payload = np.zeros(n)
    if pl.mass_kg > 0:
        quats = np.stack([np.interp(tt, traj.t_s, traj.quats_wxyz[:, j]) for j in range(4)], axis=1)
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)
        axis = _quat_axis(quats)
        weight = pl.mass_kg * 9.81 * (-axis[:, 2])   # weight component along the tool axis [N]
        if pl.compensate:  # seed 002 eq. 26-29: identified payload subtracted
            payload = weight * (-pl.id_error_pct / 100.0)
        else:
            payload = weight
    return {"t_s": t, "f_cmd": f_cmd, "err": err, "errdot": errdot, "vib": vib, "noise": noise,
            "payload": payload, "pts": pts, "speed": speed, "dir_xy": dir_xy}


@dataclass(frozen=True)
class LoopInputs:
    """What the compiled loop needs to make the per-step inputs itself (see :func:`loop_inputs`)."""

    n: int
    t_s: FloatArray        # (n,) [s]
    f_cmd: FloatArray      # (n,) [N]
    noise: FloatArray      # (n,) [N] (zeros without sensor noise)
    G: FloatArray          # (kernel.N_G,) constants
    gi: np.ndarray         # (kernel.N_GI,) int
    tr_t: FloatArray       # (m,) trajectory time [s]
    tr_v: FloatArray       # (4, m) x, y, z [mm], speed [mm/s]
    tr_q: FloatArray       # (4, m) quaternions w, x, y, z (or (4, 1) zeros without payload)
    sines: FloatArray      # (2, k) tracking sinusoids: 2 pi f [rad/s], phase [rad]


def loop_inputs(traj: Any, process: ProcessSpec, seed: int, duration_s: float | None = None,
                early: Any = None) -> LoopInputs:
    """The constants from which the loop makes :func:`cell_inputs`' arrays, a block of steps at a time.

    The same random draws in the same order as :func:`cell_inputs` (wave phases, tracking sinusoids,
    vibration phase, then the sensor noise: the only per-step array left).

    ``early(part, rng, noise_std)``: called with the constants (a LoopInputs without its three arrays:
    ``t_s``, ``f_cmd`` and ``noise`` None), the generator and the noise's standard deviation before those
    arrays are made; True if it started a thread that draws the noise from ``rng`` (the inputs' maker):
    the LoopInputs' ``noise`` is then None.
    """
    rate = process.rate_hz
    dt = 1.0 / rate
    dur = duration_s if duration_s is not None else (process.duration_s if process.duration_s is not None
                                                   else traj.duration_s)
    n = max(int(round(dur * rate)), 2)
    G = np.zeros(K.N_G)
    gi = np.zeros(K.N_GI, dtype=np.int64)
    gi[K.GI_OMASK] = -1  # every made input kept for the whole run (a lean run sets the ring's mask)
    gi[K.GI_PMASK] = -1
    tr_t = np.ascontiguousarray(traj.t_s, dtype=float)
    G[K.G_T0] = float(traj.t_s[0]) if traj.n else 0.0
    G[K.G_TLO], G[K.G_THI] = float(traj.t_s[0]), float(traj.t_s[-1])
    tr_v = np.ascontiguousarray(np.vstack([traj.points_mm[:, 0], traj.points_mm[:, 1], traj.points_mm[:, 2],
                                           traj.feed_mm_s]), dtype=float)
    if not (np.isfinite(tr_t).all() and np.isfinite(tr_v).all()):
        raise InputError("trajectory: times, points and feeds must be finite numbers to simulate")
    rng = np.random.default_rng(seed)
    er = process.errors
    G[K.G_XC] = 0.5 * (traj.points_mm[:, 0].min() + traj.points_mm[:, 0].max()) if traj.n else 0.0
    ph = rng.uniform(0, 2 * np.pi, 2)
    G[K.G_OFFSET] = er.offset_mm
    G[K.G_TAN_TILT] = math.tan(math.radians(er.tilt_deg))
    G[K.G_WAVE_HALF] = er.wave_amp_mm * 0.5
    G[K.G_TWO_PI] = 2 * np.pi
    G[K.G_LAM] = er.wave_len_mm
    G[K.G_PH0], G[K.G_PH1] = ph[0], ph[1]
    G[K.G_NULL] = TOL.null_vector
    G[K.G_TINY] = TINY
    if er.tracking_mm > 0:
        freqs = rng.uniform(0.05 * er.tracking_hz, er.tracking_hz, 16)
        phases = rng.uniform(0, 2 * np.pi, 16)
        sines = np.vstack([[2 * np.pi * f for f in freqs], phases])
        gi[K.GI_NTRACK] = 16
        G[K.G_TRACK_C] = er.tracking_mm / math.sqrt(8.0)
    else:
        rng.uniform(size=32)  # keep the stream aligned whatever the options
        sines = np.zeros((2, 1))
    vb = process.vibration
    if vb.amp_n > 0:
        gi[K.GI_VIB] = 1
        G[K.G_VIB_AMP], G[K.G_VIB_F], G[K.G_VIB_DRIFT] = vb.amp_n, vb.freq_hz, vb.drift_hz
        G[K.G_VIB_PERIOD] = vb.drift_period_s
        G[K.G_VIB_PH] = rng.uniform(0, 2 * np.pi)
    else:
        rng.uniform()
    pl = process.payload
    tr_q = np.zeros((4, 1))
    if pl.mass_kg > 0:
        tr_q = np.ascontiguousarray(traj.quats_wxyz.T, dtype=float)
        if not np.isfinite(tr_q).all():
            raise InputError("trajectory: orientations must be finite numbers to simulate the payload")
        G[K.G_WEIGHT] = pl.mass_kg * 9.81
        gi[K.GI_PAYLOAD] = 2 if pl.compensate else 1
        G[K.G_PAYLOAD_C] = -pl.id_error_pct / 100.0
    noise_n = process.sensor.noise_n
    if early is not None and early(LoopInputs(n, None, None, None, G, gi, tr_t, tr_v, tr_q, sines), rng,
                                   float(noise_n)):
        drawn = False  # the noise drawn by early's thread, step by step (the generator is its from here)
    else:  # the same numbers as rng.normal(0.0, noise_n, n), drawn by a compiled loop (sim.noise), the last
        # draws: on a helper thread (a long run, a second CPU) while this one makes the times and the command
        drawn = _NoiseDraw(rng, noise_n, n) if noise_n > 0 and n >= NOISE_THREAD_STEPS else None
    t = np.arange(n, dtype=float)
    t *= dt  # the same values as np.arange(n) * dt, without the integer array
    # np.where(t >= step_s, force_n, force_start_n) without its mask: t increases, so the steps from the
    # first at or after step_s on take force_n (the same values and dtype)
    f_cmd = np.full(n, process.force_n, dtype=np.result_type(process.force_n, process.force_start_n))
    f_cmd[:int(np.searchsorted(t, process.step_s, side="left"))] = process.force_start_n
    if drawn is False:
        noise = None
    elif drawn is not None:
        noise = drawn.result()
    else:
        noise = _noise.normal(rng, 0.0, noise_n, n) if noise_n > 0 else np.zeros(n)
    return LoopInputs(n, t, f_cmd, noise, G, gi, tr_t, tr_v, tr_q, sines)


#: control steps of a run from which its sensor noise is drawn on a helper thread (where a CPU is free for it)
NOISE_THREAD_STEPS = 200_000


class _NoiseDraw:
    """``sim.noise.normal(rng, 0, std, n)`` on a thread of its own where a second CPU may be used (else here):
    :meth:`result` the array (the same numbers; the generator is not touched meanwhile)."""

    def __init__(self, rng: np.random.Generator, std: float, n: int) -> None:
        from .pages import helper_cpus

        self._args = (rng, 0.0, std, n)
        self._out: Any = None
        self._exc: BaseException | None = None
        self._thread = None
        if helper_cpus() >= 2:
            import threading

            self._thread = threading.Thread(target=self._run, name="finplan-noise", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        try:
            self._out = _noise.normal(*self._args)
        except BaseException as exc:  # raised by result()
            self._exc = exc

    def result(self) -> FloatArray:
        if self._thread is None:
            return _noise.normal(*self._args)
        self._thread.join()
        if self._exc is not None:
            raise self._exc
        return self._out


def auto_substeps(process: ProcessSpec, kind: str, ap: dict[str, float], dt: float) -> int:
    """Substeps so the fastest plant mode turns at most 0.1 rad per substep (1..64)."""
    k_si = 1000.0 * process.contact.stiffness_n_mm
    if kind == "position":
        w = 2 * math.pi * process.actuator.bandwidth_hz
    elif kind == "vcm" and not process.actuator.ideal:
        # the explicit current loop needs (w_c + R/L) h <= 0.5
        w_el = 2 * math.pi * ap["current_bw_hz"] + ap["r_ohm"] / ap["l_h"]
        w = max(math.sqrt(k_si / ap["mass_kg"]), 0.2 * w_el)
    else:
        w = math.sqrt(k_si / _act.moving_mass_kg(kind, ap))
        if kind == "adrc-joint":
            # the velocity loop's pole (the ESO itself runs at the control rate)
            w = max(w, 1000.0 * ap["kpa_n_s_mm"] / _act.moving_mass_kg(kind, ap))
    return int(min(64, max(1, math.ceil(w * dt / 0.1))))


def build_config(process: ProcessSpec, resolved: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's integer and float configuration vectors."""
    rate = process.rate_hz
    dt = 1.0 / rate
    ci, ei, gains = resolved["controller"], resolved["estimator"], resolved["gains"]
    ai, ap = resolved["actuator"], resolved["actuator_params"]
    icfg = np.zeros(K.N_ICFG, dtype=np.int64)
    P = np.zeros(K.N_P)
    icfg[K.I_CTRL] = ci.code
    icfg[K.I_EST] = ei.code
    icfg[K.I_ACT] = ai.code
    icfg[K.I_IDEAL] = 1 if process.actuator.ideal else 0
    icfg[K.I_SUB] = process.substeps or auto_substeps(process, ai.name, ap, dt)
    icfg[K.I_LOOP_N] = max(1, int(round((process.force_loop_s or dt) * rate)))
    sens = process.sensor.rate_hz or rate
    icfg[K.I_SENS_N] = max(1, int(round(rate / sens)))
    icfg[K.I_DELAY_N] = 0 if process.actuator.ideal else int(round(process.actuator.delay_s * rate))
    codes = resolved["filters"]
    icfg[K.I_NF] = len(codes)
    for j, c in enumerate(codes):
        icfg[K.I_F0 + j] = c
    fl = process.filters
    icfg[K.I_FFT_N] = fl.fft_n
    icfg[K.I_FFT_DEC] = max(1, int(round(rate / fl.fft_rate_hz)))
    icfg[K.I_FFT_HOP] = max(1, int(round(fl.fft_hop_s * fl.fft_rate_hz)))
    icfg[K.I_MED_N] = fl.median_n
    icfg[K.I_FILT_INPUT] = 1 if ei.filters_on == "input" else 0
    icfg[K.I_OUT_STRIDE] = 1

    k_hat = gains.get("k_hat_n_mm", process.contact.stiffness_n_mm)
    m_act = _act.moving_mass_kg(ai.name, ap)
    m_hat = gains.get("m_hat_kg", m_act)
    P[K.P_DT] = dt
    P[K.P_K_ENV] = process.contact.stiffness_n_mm
    P[K.P_C_ENV] = process.contact.damping_n_s_mm
    P[K.P_GAP] = process.contact.gap_mm
    P[K.P_K_HAT] = k_hat
    P[K.P_M_HAT] = m_hat
    P[K.P_BIAS] = process.sensor.bias_n
    P[K.P_DIV_F] = process.diverge_force_n or (20.0 * max(process.force_n, process.force_start_n) + 50.0)
    P[K.P_DIV_MM] = process.diverge_mm
    for j, name in enumerate(ci.gains):
        P[K.P_G0 + j] = gains[name]
    if ei.name == "luenberger":
        # paper gains are rotational (J = 0.0011 kg m^2); scaled so the poles of eq. 10 stay put
        j_ref = ap["inertia_kg_m2"] if ai.name == "torque-motor" else 0.0011
        scale = m_hat / j_ref
        P[K.P_E0], P[K.P_E1], P[K.P_E2] = gains["kop"] * scale, gains["koi"] * scale, gains["kod"] * scale
    elif ei.name == "meso":
        wo = 2 * math.pi * gains["meso_bw_hz"]
        P[K.P_E0], P[K.P_E1] = 2 * wo, wo * wo
    elif ei.name == "vcm":
        P[K.P_E0] = _flt.lowpass_alpha(gains["acc_lp_hz"], dt)
    A = [0.0] * 10
    if ai.name == "position":
        A[0], A[1] = 2 * math.pi * process.actuator.bandwidth_hz, ap["damping_ratio"]
    elif ai.name == "torque-motor":
        r_m = ap["radius_mm"] / 1000.0
        A[1] = ap["kt_n_m_a"] / r_m
        A[2] = ap["i_max_a"]
        A[3] = ap["da_range_a"] / (2.0 ** ap["da_bits"] - 1.0)   # seed 000: 10 A / 4095 = 2.44 mA
        A[4] = ap["viscous_n_m_s_rad"] / (r_m * r_m) / 1000.0
    elif ai.name == "adrc-joint":
        wo = 2 * math.pi * ap["eso_bw_hz"]
        A[:10] = [ap["rotor_mass_kg"], ap["link_mass_kg"], ap["friction_n"], ap["viscous_n_s_mm"],
                  ap["tau_max_n"], 2 * wo, wo * wo, ap["kpa_n_s_mm"], ap["kpr_mm_s_n"], ap["kdr_mm_n"]]
    elif ai.name == "identified":
        mdl = resolved["model"]
        A[:7] = [ap["mass_kg"], ap["u_max"], ap["viscous_n_s_mm"], 1.0 / mdl.dc_gain(),
                 mdl.nk + mdl.nb, mdl.na, resolved["tf_hold"]]
    else:
        A[:10] = [ap["mass_kg"], ap["kf_n_a"], ap["r_ohm"], ap["l_h"], ap["kb_v_s_m"], ap["v_max"], ap["i_max_a"],
                  ap["friction_n"], 9.81 * math.cos(math.radians(ap["tilt_deg"])), 2 * math.pi * ap["current_bw_hz"]]
    for j in range(10):
        P[K.P_A0 + j] = A[j]
    P[K.P_NOTCH_K1] = fl.notch_k1
    P[K.P_NOTCH_K2] = fl.notch_k2
    P[K.P_BAND_LO], P[K.P_BAND_HI] = fl.notch_band_hz
    P[K.P_FFT_FS] = rate / icfg[K.I_FFT_DEC]
    P[K.P_FC0] = 0.5 * (fl.notch_band_hz[0] + fl.notch_band_hz[1])
    P[K.P_TD_R0] = fl.td_r0
    P[K.P_TD_H0] = fl.td_h0_s or 5.0 * dt
    P[K.P_LP_ALPHA] = _flt.lowpass_alpha(fl.lowpass_hz, dt)
    if ai.name == "identified":  # the model's coefficients after the constants (kernel act 4)
        P = np.concatenate([P, resolved["model"].b_full, resolved["model"].a[1:]])
    return icfg, P


def _diverged(process: ProcessSpec, resolved: dict[str, Any], P: np.ndarray, t_s: np.ndarray, out: np.ndarray,
              k_detect: int) -> SimulationDivergedError:
    """The error for a loop that went unstable: the first step and signal beyond their limits."""
    lim_f, lim_mm = P[K.P_DIV_F], P[K.P_DIV_MM]
    checks = (("force_n", K.O_FORCE, lim_f), ("z_mm", K.O_Z, lim_mm), ("force_est_n", K.O_EST, 10 * lim_f),
              ("drive", K.O_DRIVE, 1e12))
    first, name, val, lim = k_detect, "force_n", float(out[K.O_FORCE, k_detect]), lim_f
    for sig, col, limit in checks:
        seg = out[col, : k_detect + 1]
        bad = np.nonzero(~(np.abs(seg) <= limit))[0]
        if len(bad) and bad[0] <= first:
            if bad[0] < first or sig == "force_n":
                first, name, val, lim = int(bad[0]), sig, float(seg[bad[0]]), limit
    return SimulationDivergedError(
        f"simulation diverged at t = {t_s[first]:.4f} s: {name} = {val:.4g} beyond {lim:.4g} "
        f"(controller {process.controller}, estimator {process.estimator}, gains {resolved['gains']}); "
        f"the loop is unstable with these gains")


#: the rows of the planned x, y and direction, kept in a ring by a lean run whose inputs are made beside the
#: loop for a path work that gathers what it needs of them (``run_cell``'s ``beside`` with ``gather_plans``)
PATH_ROWS = (K.O_X, K.O_Y, K.O_SPEED, K.O_DIRX, K.O_DIRY)
#: False: those rows kept whole all the same
PATH_RING = True
#: CellRun's fields a lean run with its path rows in a ring makes again on first access (with RING_FIELDS)
PATH_FIELDS = ("dir_xy", "speed_mm_s")

#: CellRun's fields kept at the trace's rate only by a lean run (kernel.LEAN_ROWS, in that order)
LEAN_FIELDS = ("force_meas_n", "z_cmd_mm", "z_mm", "drive", "notch_hz")
#: CellRun's fields of the loop's made inputs that a lean run keeps in a ring only: the surface error (its
#: trace column kept apart at the trace's rate) and the planned point (whose z nothing needs; x and y are
#: kept whole, see :meth:`LeanCellRun.path_at`)
RING_FIELDS = ("surface_err_mm", "xy_mm")


def _lean_field(name: str) -> property:
    """A field of :class:`LeanCellRun`: the full-rate row, made by :meth:`LeanCellRun.full_rows` when first
    asked for."""

    def get(self: "LeanCellRun") -> FloatArray:
        v = self.__dict__.get("_" + name)
        if v is None:
            self.full_rows()
            v = self.__dict__["_" + name]
        return v

    def put(self: "LeanCellRun", value: Any) -> None:  # the dataclass's __init__ (object.__setattr__)
        self.__dict__["_" + name] = value

    return property(get, put, doc=f"{name} at every control step (made again on first access)")


class LeanCellRun(CellRun):
    """A :class:`CellRun` of which the loop kept only what :func:`finplan.sim.engine.simulate` needs: the
    rows of :data:`LEAN_FIELDS` and the surface error at every ``stride``-th step (``lean[name]``: those
    samples, ``row[::stride]``), the planned z not at all, every other row at every step.  Asked for, a
    full-rate row is made by running the same loop again (``rerun``: the same inputs, the same bits) and
    kept; :meth:`path_at` gives the planned point and direction of chosen steps without it (from the
    kept x and y rows ``path``)."""

    def __init__(self, *fields: Any, stride: int, lean: dict[str, FloatArray], rerun: Any,
                 path: Any = None) -> None:
        super().__init__(*fields)
        object.__setattr__(self, "stride", int(stride))
        object.__setattr__(self, "lean", dict(lean))
        object.__setattr__(self, "_rerun", rerun)
        object.__setattr__(self, "_path", path)  # (x row, y row) kept whole (None: xy_mm is whole)

    def full_rows(self) -> None:
        """Make every row of :data:`LEAN_FIELDS` and :data:`RING_FIELDS` at the control rate (the loop run
        again, in full)."""
        full = self._rerun()
        for name in LEAN_FIELDS + RING_FIELDS + PATH_FIELDS:
            self.__dict__["_" + name] = getattr(full, name)

    def trace_rows(self, stride: int) -> "dict[str, FloatArray] | None":
        """The lean rows at every ``stride``-th step, if this run kept them (else None)."""
        return self.lean if stride == self.stride else None

    def path_at(self, idx: np.ndarray) -> tuple[FloatArray, FloatArray]:
        if self._path is None or self.__dict__.get("_xy_mm") is not None:
            return super().path_at(idx)
        return _rows_path_at(self._path[0], self._path[1], self.dir_xy, idx)


def _rows_path_at(x: FloatArray, y: FloatArray, dir_xy: FloatArray, idx: np.ndarray) -> tuple[FloatArray, FloatArray]:
    """:meth:`LeanCellRun.path_at` from the planned x and y rows (n,) and the directions (n, 2)."""
    xy = np.empty((len(idx), 2))  # the layout of xy_mm[idx, :2]
    xy[:, 0] = x[idx]
    xy[:, 1] = y[idx]
    return xy, dir_xy[idx]


class PathView:
    """The path rows of a lean run as its inputs' maker leaves them, before the loop has ended: the times
    ``t_s`` (n,), the path speed ``speed_mm_s`` (n,) and :meth:`path_at` (the run's own, the same values),
    for work that needs the path only (:func:`run_cell`'s ``beside``)."""

    def __init__(self, t_s: FloatArray, speed_mm_s: FloatArray, x: FloatArray, y: FloatArray, dir_xy: FloatArray,
                 gi: np.ndarray, rows: bool = True) -> None:
        self.t_s, self.speed_mm_s = t_s, speed_mm_s
        self._x, self._y, self._dir, self._gi = x, y, dir_xy, gi
        self.rows = rows  # False: x, y, speed, direction in a ring; only the gathered samples' middle steps
        self.gathered: "list[tuple[int, int, np.ndarray, np.ndarray]]" = []  # (m, nb, x y dir (4, nb), v (nb,))
        self.vmax_mm_s: "float | None" = None  # the largest speed (without the rows: the maker's)

    def hold_direction(self) -> None:
        """The steps before the first move take its direction (what the run does after the loop)."""
        if not self.rows:
            return
        first = int(self._gi[K.GI_FIRST_MOVE])
        if first > 0:
            self._dir[:first] = self._dir[first]

    def path_at(self, idx: np.ndarray) -> tuple[FloatArray, FloatArray]:
        if self.rows:
            return _rows_path_at(self._x, self._y, self._dir, idx)
        for m, nb, g, _ in self.gathered:  # the middle steps of a gathered grouping only
            if len(idx) == nb and np.array_equal(idx, np.arange(nb) * m + m // 2):
                return np.ascontiguousarray(g[0:2].T), np.ascontiguousarray(g[2:4].T)
        raise LookupError("PathView.path_at: steps not gathered while the path was made")

    def block_speeds(self, m: int, nb: int) -> "FloatArray | None":
        """The mean path speed of each block of m steps (nb,), where the rows are whole or the maker
        gathered that grouping (else None)."""
        if self.rows:
            return None
        for gm, gnb, _, v in self.gathered:
            if gm == m and gnb == nb:
                return v
        raise LookupError("PathView.block_speeds: a grouping not gathered while the path was made")


for _name in LEAN_FIELDS + RING_FIELDS + PATH_FIELDS:
    setattr(LeanCellRun, _name, _lean_field(_name))
del _name


def run_cell(traj: Any, process: ProcessSpec, seed: int = 0, duration_s: float | None = None,
             python: bool = False, inputs: str = "loop", out_stride: int = 1, beside: Any = None) -> CellRun:
    """Run the force loop of ``process`` along ``traj`` (a :class:`~finplan.trajectory.model.Trajectory`).

    ``python=True`` runs the plain-Python loop (slow; for checks and the benchmark).
    ``inputs``: ``"loop"`` (default) lets the compiled loop make the per-step inputs itself
    (:func:`loop_inputs`); ``"numpy"`` builds them as arrays first (:func:`cell_inputs`, the reference:
    the same values within a few hundred ulp, see :mod:`finplan.sim.kernel`; several times the loop's cost).
    ``out_stride`` > 1 (with ``inputs="loop"``): a lean run (:class:`LeanCellRun`), the rows of
    :data:`LEAN_FIELDS` kept at every ``out_stride``-th step only (the trace's), the same values.
    ``beside(view)`` (a lean run): called with the run's :class:`PathView` on the thread that made the
    loop's inputs, as soon as they are made, while the loop goes on, and maybe still after this returns
    (only where they are made on a thread of their own: ``beside.claim()`` is then called first, on this
    thread; ``beside(None)`` instead if the run failed).  It must not raise.
    Raises SimulationDivergedError if the loop goes unstable.
    """
    out_stride = int(out_stride)
    if out_stride > 1 and inputs == "loop":
        return _run_lean(traj, process, seed, duration_s, python, out_stride, beside)
    resolved = check_process(process)
    icfg, P = build_config(process, resolved)
    status = np.full(2, -1, dtype=np.int64)
    if inputs == "numpy":
        inp = cell_inputs(traj, process, seed, duration_s)
        t_s, f_cmd = inp["t_s"], inp["f_cmd"]
        out = np.zeros((K.N_OUT, t_s.shape[0]))
        loop = K.step_loop_py if python else K.step_loop
        loop(icfg, P, f_cmd, inp["err"], inp["errdot"], inp["vib"], inp["noise"], inp["payload"], out, status)
        err, pts, speed, dir_xy = inp["err"], inp["pts"], inp["speed"], inp["dir_xy"]
    elif inputs == "loop":
        status = np.full(K.N_STATUS_AHEAD, -1, dtype=np.int64)
        li = loop_inputs(traj, process, seed, duration_s)
        t_s, f_cmd = li.t_s, li.f_cmd
        out = np.empty((K.N_OUT, li.n))
        with Prefault(out):  # out's pages made present by a second thread ahead of the loop (same values)
            _step_generating(icfg, P, li, out, status, python)
        err, speed = out[K.O_ERR], out[K.O_SPEED]
        pts = out[K.O_X:K.O_ZP + 1].T
        dir_xy = out[K.O_DIRX:K.O_DIRY + 1].T
        first = int(li.gi[K.GI_FIRST_MOVE])
        if first > 0:  # the steps before the first move take its direction (cell_inputs' hold)
            dir_xy[:first] = dir_xy[first]
    else:
        raise ValueError(f"run_cell: inputs must be 'loop' or 'numpy', got {inputs!r}")
    if status[0] >= 0:
        raise _diverged(process, resolved, P, t_s, out, int(status[0]))
    info = {"gains": resolved["gains"], "actuator_params": resolved["actuator_params"],
            "max_force_n": resolved["max_force_n"], "k_hat_n_mm": float(P[K.P_K_HAT]),
            "m_hat_kg": float(P[K.P_M_HAT])}
    return CellRun(t_s, out[K.O_FORCE], out[K.O_MEAS], out[K.O_EST], f_cmd, out[K.O_ZCMD],
                   out[K.O_Z], out[K.O_DRIVE], out[K.O_FC], err, pts, speed, dir_xy,
                   float(process.rate_hz), info)


#: control steps of a run from which the loop's inputs are made on a helper thread beside it (where a second
#: CPU may be used: :func:`finplan.sim.pages.helper_cpus`)
AHEAD_THREAD_STEPS = 100_000
#: the same for light inputs (no sensor noise, vibration, tracking error or payload: the maker only follows
#: the path, a few ns a step): below this the second thread saves less than its kernels cost to load in a
#: new process (seed 000's pidff run of 635,000 steps: 0.07 s faster on one thread, the same values)
AHEAD_LIGHT_STEPS = 2_000_000
#: how long the inputs' maker sleeps when it is a whole ring ahead of the loop [s]
AHEAD_SLEEP_S = 0.0002


def _step_generating(icfg: np.ndarray, P: np.ndarray, li: LoopInputs, out: np.ndarray, status: np.ndarray,
                     python: bool, beside: Any = None) -> None:
    """The force loop over ``li``'s steps making its inputs from the trajectory (``kernel.gen_loop``): the
    loop makes them itself between its steps, or, for a long run where a second CPU may be used, a helper
    thread makes them at the same time (:class:`_Ahead`, ``gen == 2``: the same calls, the same values)."""
    none = np.zeros(1)
    if not _ahead_wanted(python, li.n, status, _light_inputs(li.gi, 0.0 if li.noise is None or not li.noise.any()
                                                               else 1.0)):
        gloop = K.gen_loop_py if python else K.gen_loop
        gloop(icfg, P, 1, li.G, li.gi, li.tr_t, li.tr_v, li.tr_q, li.sines, li.f_cmd, none, none, none, li.noise,
              none, out, status)
        return
    ahead = _Ahead(float(P[K.P_DT]), li, out, status, beside)
    try:
        _loop_beside(icfg, P, li, out, status, ahead)
    finally:
        ahead.join()


def _ahead_wanted(python: bool, n: int, status: np.ndarray, light: bool = False) -> bool:
    """Whether a run of n steps has its inputs made on a thread of its own (:class:`_Ahead`); ``light``:
    inputs that only follow the path (:func:`_light_inputs`), worth a thread from :data:`AHEAD_LIGHT_STEPS`."""
    least = AHEAD_LIGHT_STEPS if light else AHEAD_THREAD_STEPS
    if python or not K.HAVE_NUMBA or n < least or status.shape[0] < K.N_STATUS_AHEAD:
        return False
    from .pages import helper_cpus

    return helper_cpus() >= 2


def _light_inputs(gi: np.ndarray, noise_std: float) -> bool:
    """Whether the loop's inputs only follow the path: no sensor noise, vibration, tracking error or payload
    (the integer constants of :func:`loop_inputs`)."""
    return (noise_std == 0.0 and int(gi[K.GI_NTRACK]) == 0 and int(gi[K.GI_VIB]) == 0
            and int(gi[K.GI_PAYLOAD]) == 0)


def _loop_beside(icfg: np.ndarray, P: np.ndarray, li: LoopInputs, out: np.ndarray, status: np.ndarray,
                 ahead: "_Ahead") -> None:
    """The force loop reading its inputs from ``ahead``'s ring (``gen == 2``)."""
    none = np.zeros(1)
    ahead.arrays_ready(li)
    K.gen_loop(icfg, P, 2, li.G, li.gi, li.tr_t, li.tr_v, li.tr_q, li.sines, li.f_cmd, ahead.ib, none, none,
               none, none, out, status)  # (the noise from the ring)


class _Pool:
    """Scratch float arrays kept for the next run (one of each length): a long run's 20 MB input ring made
    present once, not at every run.  Thread-safe; a run finding none takes a new one."""

    def __init__(self) -> None:
        import threading

        self._lock = threading.Lock()
        self._free: dict[int, np.ndarray] = {}

    def take(self, n: int) -> np.ndarray:
        with self._lock:
            a = self._free.pop(int(n), None)
        return a if a is not None else np.empty(int(n))

    def give(self, a: np.ndarray) -> None:
        with self._lock:
            self._free = {a.shape[0]: a}  # the last length only: no more than one ring kept


_RINGS = _Pool()

_USLEEP: list = []


def _usleep() -> int:
    """libc's usleep's address (0 where none), looked up once."""
    if not _USLEEP:
        from .atomics import usleep_address

        _USLEEP.append(usleep_address())
    return _USLEEP[0]


class _Ahead:
    """The loop's inputs made on a thread of its own (``kernel.gen_ahead``), a ring of ``kernel.AHEAD_STEPS``
    steps ahead of the loop at most; :meth:`join` waits for it and raises its error, if any."""

    def __init__(self, dt: float, li: LoopInputs, out: np.ndarray, status: np.ndarray, beside: Any = None,
                 rng: Any = None, noise_std: float = 0.0, trace: Any = None) -> None:
        import threading

        cap = int(K.AHEAD_STEPS)
        if cap < K.GEN_BLOCK or cap & (cap - 1):
            raise ValueError(f"kernel.AHEAD_STEPS must be a power of two of at least {K.GEN_BLOCK}, got {cap}")
        while cap > K.GEN_BLOCK and cap // 2 >= li.n:  # a short run: a ring as long as the run will do
            cap //= 2
        self.ib = _RINGS.take(K.AHEAD_VALUES * cap)
        # the noise: li.noise copied into the ring where it is made, else drawn from rng step by step
        self._noise = (rng if rng is not None else np.random.default_rng(0), float(noise_std) if rng is not None
                       else 0.0, li.noise if li.noise is not None else np.zeros(0))
        self.status = status
        self.beside = beside  # (fn, view): fn(view) once every input is made (and the view's times given)
        self.trace = trace  # (trxy (2, n_t), stride): x and y kept at the trace's steps (path rows in a ring)
        self._ready = threading.Event()
        self._made = threading.Event()  # every input made (the ring no longer used)
        self.exc: BaseException | None = None
        status[K.SY_MADE:K.N_STATUS_AHEAD] = 0
        status[K.SY_SLEEP] = _usleep()
        li.gi[K.GI_FIRST_MOVE] = -1
        self._thread = threading.Thread(target=self._run, args=(dt, li, out), name="finplan-inputs", daemon=True)
        self._thread.start()

    def _run(self, dt: float, li: LoopInputs, out: np.ndarray) -> None:
        import time

        status = self.status
        try:
            st = np.zeros(3, dtype=np.int64)
            gst = np.empty(K.N_GST)
            K.gen_init(gst)
            ring = np.zeros((3, 2 * K.GEN_BLOCK))
            gp, gath, gv, gbuf = np.zeros((0, 6), dtype=np.int64), np.zeros((0, 4, 1)), np.zeros((0, 1)), \
                np.zeros((0, 1))
            trxy, tstride, fdir = np.zeros((2, 1)), 0, np.array([0.0, 0.0, 0.0, -np.inf])
            vmax = None
            if self.trace is not None:  # the path rows in a ring: gather the samples' middle steps
                trxy, tstride = self.trace
                vmax = float(K.gen_speed_max(li.n, dt, li.G, li.tr_t, li.tr_v))
                plans = self.beside[0].gather_plans(li.n, dt, vmax) if self.beside is not None else []
                gp = np.array([[m, nb, 0, m // 2, 0, 0] for m, nb in plans], dtype=np.int64).reshape(-1, 6)
                nbs = max([nb for _, nb in plans] + [1])
                gath = np.empty((len(plans), 4, nbs))
                gv = np.empty((len(plans), nbs))
                gbuf = np.empty((len(plans), max([m for m, _ in plans] + [1])))
            while not K.gen_ahead(st, li.n, dt, li.G, li.gi, li.tr_t, li.tr_v, li.tr_q, li.sines, gst, out, ring,
                                  self.ib, status, *self._noise, gp, gath, gv, gbuf, trxy, tstride, fdir):
                if status[K.SY_STOP] != 0:
                    break
                time.sleep(AHEAD_SLEEP_S)  # a whole ring ahead: the loop reads on meanwhile
            if vmax is not None and self.beside is not None:
                self._gathered(li, vmax, gp, gath, gv, fdir)
        except BaseException as exc:  # raised by join(); the loop stops waiting
            self.exc = exc
            status[K.SY_FAIL] = 1  # the waiting loop stops (it reads the flag with acquire loads)
            self._made.set()
            if self.beside is not None:
                self.beside[0](None)
            return
        if self.beside is not None:
            self.beside[1].hold_direction()
        self._made.set()
        if self.beside is None:
            return
        fn, view = self.beside
        self._ready.wait()
        if view.t_s is None or status[K.SY_FAIL] != 0 or (status[K.SY_STOP] != 0 and status[0] >= 0):
            fn(None)  # no run to work for (it failed or diverged)
            return
        fn(view)  # (its errors are its own: see run_cell's beside)

    def _gathered(self, li: LoopInputs, vmax: float, gp: np.ndarray, gath: np.ndarray, gv: np.ndarray,
                  fdir: np.ndarray) -> None:
        """The gathered middle steps and block speeds given to the view, if the speed they were chosen by
        is the largest made (else none: the path work is then done after the run, from its full rows made
        again)."""
        view = self.beside[1]
        view.vmax_mm_s = float(fdir[3])
        if li.n == 0 or float(fdir[3]) != vmax:
            return
        first = int(li.gi[K.GI_FIRST_MOVE])
        for p in range(gp.shape[0]):
            m, nb = int(gp[p, 0]), int(gp[p, 1])
            if int(gp[p, 2]) != nb or int(gp[p, 4]) != nb:
                return
            g = gath[p, :, :nb]
            if first > 0 and fdir[0] == 1.0:  # the steps before the first move take its direction
                b = 0
                while b < nb and b * m + m // 2 < first:
                    g[2, b] = fdir[1]
                    g[3, b] = fdir[2]
                    b += 1
            view.gathered.append((m, nb, g, gv[p, :nb]))

    def arrays_ready(self, li: LoopInputs) -> None:
        """The run's arrays are made (the view's times given): the path work may start once the inputs are."""
        if self.beside is not None and self.beside[1].t_s is None:
            self.beside[1].t_s = li.t_s
        self._ready.set()

    def join(self) -> None:
        """Wait until every input is made (the path work, if any, goes on) and raise the maker's error."""
        self.status[K.SY_STOP] = 1  # (the loop has already said so, unless it failed)
        self._ready.set()
        self._made.wait()
        if self.ib is not None:
            _RINGS.give(self.ib)
            self.ib = None
        if self.exc is not None:
            raise self.exc


class _Rerun:
    """The full run of a lean one's inputs (a plain object: a LeanCellRun pickles as a CellRun does)."""

    def __init__(self, traj: Any, process: ProcessSpec, seed: int, duration_s: float | None, python: bool) -> None:
        self.args = (traj, process, seed, duration_s)
        self.python = python

    def __call__(self) -> CellRun:
        return run_cell(*self.args, python=self.python)


def _run_lean(traj: Any, process: ProcessSpec, seed: int, duration_s: float | None, python: bool,
              stride: int, beside: Any = None) -> LeanCellRun:
    """:func:`run_cell` keeping only what :func:`finplan.sim.engine.simulate` needs (:class:`LeanCellRun`)."""
    resolved = check_process(process)
    icfg, P = build_config(process, resolved)
    icfg[K.I_OUT_STRIDE] = stride
    status = np.full(K.N_STATUS_AHEAD, -1, dtype=np.int64)
    box: dict[str, Any] = {}

    def early(part: LoopInputs, rng: Any, noise_std: float) -> bool:
        # the constants made: the output, and, for a long run on two CPUs, the inputs' maker started now,
        # while this thread draws the noise and makes the times and the force command
        part.gi[K.GI_OMASK] = K.RING_MASK  # the planned z and the surface error in a ring
        n = part.n
        n_t = -(-n // stride)  # the steps 0, stride, 2 stride, ...
        ahead = _ahead_wanted(python, n, status, _light_inputs(part.gi, noise_std)) and 0.0 <= noise_std < math.inf
        # beside a path work that says which samples it needs: the planned x, y and direction in a ring too
        ring_path = ahead and beside is not None and hasattr(beside, "gather_plans") and PATH_RING
        keep = {r: n_t for r in K.LEAN_ROWS + (K.O_TERR,)}
        keep.update({r: K.RING_MASK + 1 for r in K.RING_ROWS + (PATH_ROWS if ring_path else ())})
        box["lens"] = [min(n, keep.get(r, n)) for r in range(K.N_OUT_RING)]
        out = box["out"] = np.empty((K.N_OUT_RING, n))  # the pages past what a row keeps are never touched
        if not ahead:
            return False
        if ring_path:
            part.gi[K.GI_PMASK] = K.RING_MASK
            box["trxy"] = np.empty((2, n_t))
        if not ring_path:  # (with the path rows in a ring only the loop's own rows are left: the loop, which
            # waits for its inputs now and then, faults them in itself; a third thread would take CPU from the
            # maker, the slower of the two)
            pf = box["prefault"] = Prefault(out, box["lens"])
            pf.__enter__()
        side = None
        if beside is not None:
            beside.claim()
            side = (beside, PathView(None, out[K.O_SPEED], out[K.O_X], out[K.O_Y], out[K.O_DIRX:K.O_DIRY + 1].T,
                                     part.gi, rows=not ring_path))
        box["ahead"] = _Ahead(float(P[K.P_DT]), part, out, status, side, rng, noise_std,
                              (box["trxy"], stride) if ring_path else None)
        return True

    ahead = None
    try:
        li = loop_inputs(traj, process, seed, duration_s, early=early)
        out = box["out"]
        ahead = box.get("ahead")
        if ahead is None:
            with Prefault(out, box["lens"]):
                _step_generating(icfg, P, li, out, status, python)
        else:
            _loop_beside(icfg, P, li, out, status, ahead)
    finally:
        if box.get("ahead") is not None:
            box["ahead"].join()
        if box.get("prefault") is not None:
            box["prefault"].__exit__(None, None, None)
    n = li.n
    n_t = -(-n // stride)
    if status[0] >= 0:  # the error names the first bad step of the full-rate rows: run again in full
        run_cell(traj, process, seed, duration_s, python=python)
        raise _diverged(process, resolved, P, li.t_s, out, int(status[0]))  # pragma: no cover - raised above
    info = {"gains": resolved["gains"], "actuator_params": resolved["actuator_params"],
            "max_force_n": resolved["max_force_n"], "k_hat_n_mm": float(P[K.P_K_HAT]),
            "m_hat_kg": float(P[K.P_M_HAT])}
    lean = {name: out[row, :n_t] for name, row in zip(LEAN_FIELDS, K.LEAN_ROWS)}
    lean["surface_err_mm"] = out[K.O_TERR, :n_t]
    rerun = _Rerun(traj, process, seed, duration_s, python)
    if "trxy" in box:  # the path rows were a ring: x and y at the trace's steps; the rest made again if asked
        lean.update(x_mm=box["trxy"][0], y_mm=box["trxy"][1])
        return LeanCellRun(li.t_s, out[K.O_FORCE], None, out[K.O_EST], li.f_cmd, None, None, None, None,
                           None, None, None, None, float(process.rate_hz), info,
                           stride=stride, lean=lean, rerun=rerun, path=None)
    dir_xy = out[K.O_DIRX:K.O_DIRY + 1].T
    first = int(li.gi[K.GI_FIRST_MOVE])
    if first > 0:  # the steps before the first move take its direction (cell_inputs' hold)
        dir_xy[:first] = dir_xy[first]
    lean.update(x_mm=out[K.O_X, ::stride], y_mm=out[K.O_Y, ::stride])
    return LeanCellRun(li.t_s, out[K.O_FORCE], None, out[K.O_EST], li.f_cmd, None, None, None, None,
                       None, None, out[K.O_SPEED], dir_xy, float(process.rate_hz), info,
                       stride=stride, lean=lean, rerun=rerun, path=(out[K.O_X], out[K.O_Y]))


__all__ = ["CellRun", "LeanCellRun", "LEAN_FIELDS", "RING_FIELDS", "run_cell", "check_process", "build_config", "cell_inputs", "loop_inputs", "LoopInputs",
           "resolve_gains", "InputError"]
