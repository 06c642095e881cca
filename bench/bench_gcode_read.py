"""G-code reading speed: a 100,000-line program against Python's csv module reading the same file.

    python bench/bench_gcode_read.py            # a few seconds

The program is finplan's own kind (comments, a modal header, G1 X Y Z lines with F, G61.1/G64 path
modes) plus arcs in the three planes and incremental stretches, 100,000 lines.  Prints the best of
five wall times of

* ``csv.reader`` over the file line by line (splitting on spaces: the floor of any reader that looks
  at every line in Python);
* :func:`finplan.program.gcode_read.parse_gcode` (the whole interpretation: tokens, modal state,
  positions, arc centres, feeds and durations);
* its polyline (arcs divided within 0.01 mm),

and the ratios against the csv floor, measured in the same run.  The issue's bar: the read under 1 s.

Then the limits gate's reader (:func:`finplan.program.gcode_read.move_arrays`, the one reader's
never-refusing view) against the separate reader it replaced (``program_move_arrays`` as it was,
kept in tests/_gcode_old_reader.py), best of five in interleaved rounds, on an 800,000-line
three-axis program of finplan's kind (G94) and a 100,000-line five-axis one (G93, A B on every
line, which the old reader read block by block): the goal is a ratio <= 1 within the noise.
"""

from __future__ import annotations

import csv
import io
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

sys.path.insert(0, str(ROOT / "tests"))

from _gcode_old_reader import program_move_arrays as old_move_arrays  # noqa: E402

from finplan.program.gcode_read import move_arrays, parse_gcode  # noqa: E402

N_LINES = 100_000


def make_program(n_lines: int = N_LINES) -> str:
    rng = np.random.default_rng(15)
    head = ["%", "(bench program)", "G21 G90 G94 G17", "G64 P0.0100", "G0 Z10.0000", "G0 X0.0000 Y0.0000",
            "M3 S1000", "G1 Z0.0000 F300.0"]
    body: list[str] = []
    x = y = 0.0
    i = 0
    while len(body) < n_lines - len(head) - 3:
        i += 1
        if i % 50 == 0:  # an arc pair in a plane, returning to the same point
            plane = ("G17", "G18", "G19")[(i // 50) % 3]
            off = {"G17": "I1.0000 J0", "G18": "I1.0000 K0", "G19": "J1.0000 K0"}[plane]
            first = {"G17": f"X{x + 2:.4f} Y{y:.4f}", "G18": f"X{x + 2:.4f} Z0", "G19": f"Y{y + 2:.4f} Z0"}[plane]
            back = {"G17": f"X{x:.4f} Y{y:.4f}", "G18": f"X{x:.4f} Z0", "G19": f"Y{y:.4f} Z0"}[plane]
            boff = {"G17": "I-1.0000 J0", "G18": "I-1.0000 K0", "G19": "J-1.0000 K0"}[plane]
            body += [f"{plane} G2 {first} {off}", f"G3 {back} {boff}", "G17"]
            continue
        if i % 200 == 0:
            body += ["G91 G1 X0.0100 Y0.0100 (incremental)", "G90"]
            x += 0.01
            y += 0.01
            continue
        x += float(rng.uniform(0.01, 0.1))
        y = float(np.sin(x))
        z = float(0.1 * np.cos(x))
        mode = "G61.1 " if i % 97 == 0 else ("G64 P0.0100 " if i % 97 == 1 else "")
        body.append(f"{mode}G1 X{x:.4f} Y{y:.4f} Z{z:.4f}")
    tail = ["G0 Z10.0000", "M5", "M2", "%"]
    return "\n".join(head + body[: n_lines - len(head) - len(tail)] + tail) + "\n"


def finplan_program(n_lines: int, five_axis: bool) -> str:
    """A program as finplan writes it: header, plunge, one G1 per sample, G61.1 / G64 P at some stops."""
    rng = np.random.default_rng(12)
    head = ["%", "(finplan program: bench)", "G21 G90 G94 G17", "G64 P0.0100", "G0 Z20.0000"]
    head += ["G0 X0.0000 Y0.0000 A0.000 B0.000", "M3 S20000", "G93", "G61.1 G1 Z0.0000 F120.000"] if five_axis \
        else ["G0 X0.0000 Y0.0000", "M3 S20000", "G61.1 G1 Z0.0000 F300.0"]
    m = n_lines - len(head) - 5
    xyz = np.cumsum(rng.uniform(-0.05, 0.1, (m, 3)), axis=0)
    if five_axis:
        ab = rng.uniform(-30, 30, (m, 2))
        f = rng.uniform(100, 9000, m)
        body = [f"G1 X{x:.4f} Y{y:.4f} Z{z:.4f} A{a:.3f} B{b:.3f} F{ff:.3f}"
                for (x, y, z), (a, b), ff in zip(xyz.tolist(), ab.tolist(), f.tolist())]
    else:
        body = [f"G1 X{x:.4f} Y{y:.4f} Z{z:.4f}" for x, y, z in xyz.tolist()]
        body[0] = "G64 P0.0100 " + body[0] + " F750.0"
    for i in range(97, m, 997):
        body[i] = "G61.1 " + body[i]
        if i + 1 < m:
            body[i + 1] = "G64 P0.0100 " + body[i + 1]
    tail = (["G94"] if five_axis else []) + ["G0 Z20.0000", "M5", "M2", "%"]
    return "\n".join(head + body + tail) + "\n"


def interleaved(fns: dict, repeat: int = 5) -> dict:
    """Best wall time of each function [s], in interleaved rounds (the same share of the load for each)."""
    for fn in fns.values():
        fn()
    out = {k: float("inf") for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            out[k] = min(out[k], time.perf_counter() - t0)
    return out


def bench_limits_reader() -> None:
    for n_lines, five in ((800_000, False), (100_000, True)):
        text = finplan_program(n_lines, five)
        new, old = move_arrays(text), old_move_arrays(text)
        same = all(np.array_equal(a, b, equal_nan=True) for a, b in zip(new, old))
        t = interleaved({"new": lambda: move_arrays(text), "old": lambda: old_move_arrays(text)})
        kind = "five-axis G93" if five else "three-axis G94"
        print(f"limits reader, {kind} {n_lines:,} lines: one reader {t['new']:.3f} s, old reader {t['old']:.3f} s "
              f"= {t['new'] / t['old']:.2f}x (goal <= 1.0x within noise), same moves: {'yes' if same else 'NO'}")


def best(fn, repeat: int = 5) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def main() -> None:
    text = make_program()
    n = text.count("\n")

    def csv_floor() -> int:
        rows = 0
        for row in csv.reader(io.StringIO(text), delimiter=" "):
            rows += len(row)
        return rows

    prog = parse_gcode(text, "bench.ngc")
    t_csv = best(csv_floor)
    t_read = best(lambda: parse_gcode(text, "bench.ngc"))
    t_poly = best(lambda: prog.polyline(0.01))
    print(f"program: {n:,} lines, {prog.n_moves:,} moves, {int(np.sum(prog.motion >= 2)):,} arcs")
    print(f"csv.reader line by line (floor): {t_csv * 1e3:8.1f} ms")
    print(f"parse_gcode:                     {t_read * 1e3:8.1f} ms   {t_read / t_csv:5.2f} x the csv floor")
    print(f"polyline (0.01 mm chords):       {t_poly * 1e3:8.1f} ms   {t_poly / t_csv:5.2f} x the csv floor")
    print(f"read under 1 s: {'yes' if t_read < 1.0 else 'NO'}")
    bench_limits_reader()


if __name__ == "__main__":
    main()
