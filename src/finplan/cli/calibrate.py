"""``finplan calibrate payload|preston|stiffness``: fits from measurements, as figures and recipe fragments."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Any, Optional

import typer

from ._apps import calibrate_app
from ._common import Format, check_outputs, echo_json, is_stdout

_OUT_HELP = "Write the fitted values as a recipe fragment (YAML) here; '-' is stdout (default: none)."


class Exponents(str, Enum):
    auto = "auto"
    none = "none"
    pressure = "pressure"
    speed = "speed"
    both = "both"


class Errors(str, Enum):
    relative = "relative"
    absolute = "absolute"


def _render(fit: Any, fmt: Format, output: Optional[Path], comment: str, text: str) -> None:
    from ..calibrate.fragment import fragment_yaml, write_fragment

    if output is not None and not is_stdout(output):
        write_fragment(output, fit.fragment(), comment)
    if fmt is Format.json:
        echo_json(fit.to_dict())
    elif output is not None and is_stdout(output):
        typer.echo(fragment_yaml(fit.fragment(), comment).rstrip())
    else:
        from ..calibrate.fragment import fragment_sets

        typer.echo(text + "\n  apply with    " + " ".join(f"--set {s}" for s in fragment_sets(fit.fragment())))
    if output is not None and not is_stdout(output):
        typer.echo(f"wrote {output}", err=True)


def _vec(v: Any, fmt: str = ".4g") -> str:
    return "[" + ", ".join(format(float(x), fmt) for x in v) + "]"


@calibrate_app.command("payload")
def payload(readings: Path = typer.Argument(..., metavar="READINGS",
                                            help="CSV: qw,qx,qy,qz (sensor in the world, z up), "
                                                 "fx_n,fy_n,fz_n,tx_n_m,ty_n_m,tz_n_m."),
            output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE", help=_OUT_HELP),
            fmt: Format = typer.Option(Format.text, "--format", help="text or json.")) -> None:
    """Payload mass, centre of mass and sensor offsets from readings at rest (seed 002 eq. 26-29)."""
    from ..calibrate.payload import fit_payload_csv

    check_outputs(("--output", output), inputs=[("the readings", readings)])
    f = fit_payload_csv(readings)
    text = "\n".join([
        f"payload from {readings} ({f.n_readings} readings)",
        f"  mass_kg       {f.mass_kg:.5g} +- {f.mass_ci_kg:.2g}",
        f"  com_mm        {_vec(f.com_mm)} +- {_vec(f.com_ci_mm, '.2g')}",
        f"  force_offset  {_vec(f.force_offset_n)} N",
        f"  torque_offset {_vec(f.torque_offset_n_m)} N m",
        f"  residual      {f.residual_n:.3g} N, {f.residual_n_m:.3g} N m (RMS)",
        f"  condition     {f.condition:.3g}"])
    _render(f, fmt, output, f"finplan calibrate payload {readings}", text)


@calibrate_app.command("preston")
def preston(data: Path = typer.Argument(..., metavar="DATA",
                                        help="CSV: force_n,contact_area_mm2,speed_mm_s,dwell_s,depth_mm."),
            exponents: Exponents = typer.Option(Exponents.auto, "--exponents",
                                                help="Exponents to fit: auto (F-test and AIC decide), none, "
                                                     "pressure, speed or both."),
            alpha: float = typer.Option(0.05, "--alpha", metavar="P", help="F-test level for keeping an exponent."),
            errors: Errors = typer.Option(Errors.relative, "--errors",
                                          help="Depth scatter: relative (proportional to the depth; fitted in logs) "
                                               "or absolute."),
            output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE", help=_OUT_HELP),
            fmt: Format = typer.Option(Format.text, "--format", help="text or json.")) -> None:
    """Preston's coefficient (depth = Kp p v t) with its confidence interval from measured removal."""
    from ..calibrate.preston import fit_preston_csv

    check_outputs(("--output", output), inputs=[("the data", data)])
    f = fit_preston_csv(data, exponents.value, alpha, errors.value)
    lines = [f"preston from {data} ({f.n_points} trials), model {f.model}",
             f"  preston_mm2_n {f.preston_mm2_n:.5g}  ({100 * f.level:g} % interval {f.ci_low:.4g} .. {f.ci_high:.4g})"]
    if f.model in ("pressure", "both"):
        lines.append(f"  exponent p    {f.exponent_pressure:.4g}  ({f.exponent_pressure_ci[0]:.3g} .. "
                     f"{f.exponent_pressure_ci[1]:.3g}) at p_ref {f.pressure_ref_n_mm2:.4g} N/mm^2")
    if f.model in ("speed", "both"):
        lines.append(f"  exponent v    {f.exponent_speed:.4g}  ({f.exponent_speed_ci[0]:.3g} .. "
                     f"{f.exponent_speed_ci[1]:.3g}) at v_ref {f.speed_ref_mm_s:.4g} mm/s")
    lines.append(f"  residual_mm   {f.residual_mm:.3g} (RMS), r2 {f.r2:.3g}")
    for m, c in f.compared.items():
        lines.append(f"  model {m:<8} AIC {c['aic']:.4g}" + ("" if m == "preston" else f", F-test p {c['f_p']:.3g}"))
    _render(f, fmt, output, f"finplan calibrate preston {data} (model {f.model})", "\n".join(lines))


@calibrate_app.command("stiffness")
def stiffness(data: Path = typer.Argument(..., metavar="DATA", help="CSV: force_n,indentation_mm (points in contact)."),
              output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE", help=_OUT_HELP),
              fmt: Format = typer.Option(Format.text, "--format", help="text or json.")) -> None:
    """Contact stiffness (force against indentation) for the cell's contact and the admittance controller."""
    from ..calibrate.stiffness import fit_stiffness_csv

    check_outputs(("--output", output), inputs=[("the data", data)])
    f = fit_stiffness_csv(data)
    text = "\n".join([
        f"stiffness from {data} ({f.n_points} points)",
        f"  stiffness_n_mm {f.stiffness_n_mm:.5g}  ({100 * f.level:g} % interval {f.ci_low:.4g} .. {f.ci_high:.4g})",
        f"  contact at     {f.contact_offset_mm:.4g} mm indentation",
        f"  residual_n     {f.residual_n:.3g} (RMS), r2 {f.r2:.4g}"])
    _render(f, fmt, output, f"finplan calibrate stiffness {data}", text)
