"""The fingerprint of a simulation (tests/test_perf_sim4.py): a SHA-256 of every array a run gives back.

    python tests/_sim4_fingerprint.py        # re-record tests/data/perf_sim4_reference.json

Recorded on the tree before issue 12's fourth pass changed the cell's internals, so that the faster
paths can be checked against the old one bit for bit (every full-rate row of the force loop, the summary's
floats exactly, the trace's bytes, the removal map and the patch's heights).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "tests" / "data" / "perf_sim4_reference.json"

#: recipe cases: "file [--set ...]"
RECIPE_CASES = (
    "sim-seed000-pidff.yaml", "sim-seed000-pidff.yaml motion.feed_mm_s=7",
    "sim-seed001-hybrid.yaml", "sim-seed001-hybrid.yaml motion.feed_mm_s=7",
    "sim-seed002-admittance.yaml", "sim-seed002-admittance.yaml motion.feed_mm_s=7",
    "sim-seed003-identified.yaml", "sim-seed003-vcm.yaml", "sim-seed003-vcm.yaml motion.feed_mm_s=7",
    "sim-seed004-hfi.yaml", "sim-seed004-program.yaml process.duration_s=7",
    "sim-seed002-admittance.yaml process.trace_hz=null process.duration_s=1.3",
    "sim-seed001-hybrid.yaml process.trace_hz=333 process.duration_s=2.0003",
)
#: bench_sim's heavy process on straight passes: (duration [s], feed [mm/s])
HEAVY_CASES = ((20.0, 15.0), (3.0001, 0.0), (7.5, 40.0))


def _sha(a) -> str:
    a = np.ascontiguousarray(np.asarray(a))
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()


def heavy_process(duration_s: float):
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_sim import HEAVY
    from finplan.sim.spec import RemovalSpec

    return dataclasses.replace(HEAVY, duration_s=duration_s, removal=RemovalSpec(patch_mm=0.3, resolution_um=10))


def run_case(key: str):
    """(SimResult, trace bytes) of a case key: a recipe case or 'heavy DURATION FEED'."""
    from finplan.backends.sim import trace_csv_bytes
    from finplan.sim.engine import simulate

    if key.startswith("heavy "):
        from finplan.sim.paths import straight_pass

        dur, feed = (float(x) for x in key.split()[1:])
        traj = straight_pass(length_mm=max(feed * dur, 1.0), feed_mm_s=max(feed, 1.0))
        res = simulate(traj, heavy_process(dur), None, 3)
    else:
        from finplan.planning import plan
        from finplan.recipe import load_recipe

        name, *sets = key.split()
        r = load_recipe(ROOT / "recipes" / name, sets)
        p = plan(r)
        res = simulate(p.trajectory, r.process, r.tool, r.seed, bounds_mm=p.surface.bounds_mm)
    return res, bytes(trace_csv_bytes(res.trace))


RUN_FIELDS = ("t_s", "force_n", "force_meas_n", "force_est_n", "force_cmd_n", "z_cmd_mm", "z_mm", "drive",
              "notch_hz", "surface_err_mm", "xy_mm", "speed_mm_s", "dir_xy")


def fingerprint(res, trace: bytes) -> dict:
    out = {"run." + f: _sha(getattr(res.run, f)) for f in RUN_FIELDS}
    out["summary"] = {k: repr(float(v)) for k, v in res.summary.items() if k != "wall_s"}
    out["trace_sha256"] = hashlib.sha256(trace).hexdigest()
    out["trace_columns"] = list(res.trace)
    out["removal.depth_um"] = _sha(res.removal.depth_um)
    out["removal.origin_cell"] = repr((res.removal.origin_mm, res.removal.cell_mm))
    out["removal_along_um"] = _sha(res.removal_along_um)
    if res.patch is not None:
        out["patch.before_um"] = _sha(res.patch.before_um)
        out["patch.after_um"] = _sha(res.patch.after_um)
    return out


def all_keys() -> list[str]:
    return list(RECIPE_CASES) + [f"heavy {d!r} {v!r}" for d, v in HEAVY_CASES]


def main() -> None:
    ref = {key: fingerprint(*run_case(key)) for key in all_keys()}
    REFERENCE.write_text(json.dumps(ref, indent=1, sort_keys=True) + "\n")
    print(f"wrote {REFERENCE} ({len(ref)} cases)")


if __name__ == "__main__":
    main()
