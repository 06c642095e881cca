"""Robot program writing speed, as ratios against the trajectory build measured in the same run.

    python bench/bench_programs.py [--order N] [--repeat N]

A Hilbert order-8 path on the plate (65,536 cells, about 65,000 poses): the trajectory build
(``build_trajectory``: timing, frames) against writing its program text in each robot language:
URScript (``urscript_program``), KUKA KRL (``krl_program``: E6POS with S and T from a joint
solution, split into 1,400-line parts) and ABB RAPID (``rapid_program``: robtargets with confdata).
The joint solution is a given smooth array (the flags' cost does not depend on its values); the
KRL and RAPID runs use a KR 6-like standard-DH arm with a spherical wrist under KUKA / ABB model
names, for timing only.
Target: each program under 1 s for 65,000 poses.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from _timing import best_of_each  # noqa: E402
from finplan.geometry import load_surface  # noqa: E402
from finplan.program.krl import krl_program  # noqa: E402
from finplan.program.rapid import rapid_program  # noqa: E402
from finplan.program.urscript import urscript_program  # noqa: E402
from finplan.recipe import recipe_from_dict  # noqa: E402
from finplan.robots import ur10  # noqa: E402
from finplan.robots.base import DHChain  # noqa: E402
from finplan.robots.spec import FrameSpec, RobotSpec  # noqa: E402
from finplan.toolpaths import generate_toolpath  # noqa: E402
from finplan.trajectory.build import build_trajectory  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--order", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    recipe = recipe_from_dict({"name": "bench", "surface": str(ROOT / "surfaces/plate.yaml"),
                               "tool": {"diameter_mm": 2},
                               "path": {"pattern": "hilbert", "order": args.order},
                               "process": {"force_n": 10}})
    surface = load_surface(recipe.surface)
    tp = generate_toolpath(surface, recipe.path, recipe.tool)
    tr = build_trajectory(tp, recipe.tool, recipe.motion)
    n = tr.n
    arm = ur10()
    wrist_arm = DHChain(a_mm=(25.0, 455.0, 35.0, 0.0, 0.0, 0.0), d_mm=(400.0, 0.0, 0.0, 420.0, 0.0, 80.0),
                        alpha_rad=(-np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0),
                        theta_offset_rad=(0.0,) * 6)
    base = FrameSpec(xyz_mm=(-700.0, 0.0, 0.0))
    tcp = FrameSpec(xyz_mm=(0.0, 0.0, 150.0))
    specs = {d: RobotSpec(model=m, base=base, tcp=tcp) for d, m in
             (("ur", "ur10"), ("kuka", "kuka_bench.urdf"), ("abb", "abb_bench.urdf"))}
    s = np.linspace(0, 1, n)[:, None]
    q = np.radians([10, -80, 90, -100, -90, 20]) + 0.3 * np.sin(2 * np.pi * s * np.arange(1, 7))
    fns = {
        "trajectory build": lambda: build_trajectory(tp, recipe.tool, recipe.motion),
        "URScript": lambda: urscript_program(tr, recipe, robot=specs["ur"], arm=arm, joints_rad=q),
        "KRL": lambda: krl_program(tr, recipe, "BENCH", robot=specs["kuka"], arm=wrist_arm, joints_rad=q),
        "RAPID": lambda: rapid_program(tr, recipe, "bench", robot=specs["abb"], arm=wrist_arm, joints_rad=q),
    }
    best = best_of_each(fns, args.repeat)
    ref = best["trajectory build"]
    print(f"{n} poses (Hilbert order {args.order} on the plate), best of {args.repeat}")
    for k, v in best.items():
        print(f"  {k:17s} {v:7.3f} s   {v / ref:5.2f} x the trajectory build"
              + ("" if k == "trajectory build" else f"   {'ok' if v < 1.0 else 'OVER'} (target < 1 s)"))


if __name__ == "__main__":
    main()
