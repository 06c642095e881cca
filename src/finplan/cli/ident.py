"""``finplan ident excite`` and ``finplan ident fit`` (seed 003: identify the actuator from sweeps)."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from ..plots import PLOT_METAVAR, check_plot_path, plot_help, write_picture
from ._apps import ident_app
from ._common import Format, check_outputs, echo_json, is_stdout


class Kind(str, Enum):
    multisine = "multisine"
    stepped = "stepped"
    chirp = "chirp"


def _pair(text: str | None, option: str) -> tuple[float, float] | None:
    from ..errors import InputError

    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise InputError(f"{option}: must be LO,HI (two numbers), got {text!r}") from None
    return lo, hi


def _orders(text: str | None) -> tuple[int, int, int] | None:
    from ..errors import InputError

    if text is None:
        return None
    try:
        na, nb, nk = (int(p.strip()) for p in text.split(","))
    except ValueError:
        raise InputError(f"--orders: must be NA,NB,NK (three integers), got {text!r}") from None
    return na, nb, nk


@ident_app.command("excite")
def excite(kind: Kind = typer.Option(..., "--kind", help="multisine (tones on FFT bins, low crest factor), "
                                                          "stepped (seed 003's stepped sine) or chirp (log sweep)."),
           rate_hz: float = typer.Option(..., "--rate-hz", metavar="HZ", help="Sample rate of the signal, in Hz."),
           duration_s: float = typer.Option(..., "--duration-s", metavar="SECONDS", help="Length of the record, in seconds."),
           band_hz: Optional[str] = typer.Option(None, "--band-hz", metavar="HZ",
                                                 help="Excited band LO,HI in Hz (default: 1 / duration or 0.1 Hz up to "
                                                      "0.2 x the rate)."),
           amplitude: float = typer.Option(1.0, "--amplitude", metavar="A",
                                           help="Peak deviation from --offset, in the command's unit (default 1)."),
           offset: float = typer.Option(0.0, "--offset", metavar="U0",
                                        help="Operating point the signal is centred on (seed 003: 1.48 A; default 0)."),
           periods: Optional[int] = typer.Option(None, "--periods", metavar="N",
                                                 help="Whole repeats of a multisine or chirp (default: multisine up to "
                                                      "10 with a bin at the band's low end; chirp 4)."),
           output: Path = typer.Option(..., "--output", "-o", metavar="FILE",
                                       help="CSV to write (columns t_s,u); '-' writes it to stdout."),
           plot: Optional[Path] = typer.Option(None, "--plot", metavar=PLOT_METAVAR, help=plot_help()),
           fmt: Format = typer.Option(Format.text, "--format", help="Summary as text or json.")) -> None:
    """Design the input signal to play on the actuator: multisine, stepped sine or log chirp."""
    from ..ident import design

    check_plot_path(plot)
    check_outputs(("--output", output), ("--plot", plot))
    exc = design(kind.value, rate_hz, duration_s, _pair(band_hz, "--band-hz"), amplitude, offset, periods)
    picture = None
    if plot is not None:
        from ..plots.ident import excitation_png

        picture = excitation_png(exc)
    if is_stdout(output):
        typer.echo(exc.csv_text(), nl=False)
    else:
        exc.to_csv(output)
    if picture is not None:
        write_picture(plot, picture)
    if is_stdout(output):
        return
    s = exc.summary()
    s["out"] = str(output)
    if plot is not None:
        s["plot"] = str(plot)
    if fmt is Format.json:
        echo_json(s)
        return
    per = f", {s['periods']} periods of {s['period_s']:g} s" if s["periods"] else ""
    typer.echo(f"{s['kind']}: {s['samples']} samples at {s['rate_hz']:g} Hz ({s['duration_s']:g} s){per}, "
               f"{s['n_freqs']} frequencies {s['freq_min_hz']:.4g}-{s['freq_max_hz']:.4g} Hz, amplitude "
               f"{s['amplitude']:g} about {s['offset']:g}, crest factor {s['crest_factor']:.3f} -> {output}")


@ident_app.command("fit")
def fit(log: Path = typer.Argument(..., metavar="LOG", help="Log CSV with a header row (time, input, output)."),
        input_col: str = typer.Option(..., "--input-col", metavar="COL", help="Column of the input (the command)."),
        output_col: str = typer.Option(..., "--output-col", metavar="COL", help="Column of the measured output."),
        time_col: str = typer.Option("t_s", "--time-col", metavar="COL",
                                     help="Column of the time stamps in seconds (default t_s; not read with --rate-hz)."),
        rate_hz: Optional[float] = typer.Option(None, "--rate-hz", metavar="HZ",
                                                help="Sample rate in Hz (default: from the time column)."),
        orders: Optional[str] = typer.Option(None, "--orders", metavar="N",
                                             help="NA,NB,NK: denominator order, numerator length and input delay in samples "
                                                  "(default: searched by AIC)."),
        validate: float = typer.Option(0.3, "--validate", metavar="FRACTION",
                                       help="Fraction of the record, at its end, held out for the fit % "
                                            "(default 0.3)."),
        min_fit: float = typer.Option(50.0, "--min-fit", metavar="PCT",
                                      help="Refuse (exit 1, nothing written) a model whose validation fit is below "
                                           "this, in % (default 50)."),
        no_refine: bool = typer.Option(False, "--no-refine",
                                       help="Skip the output-error refinement after the frequency-domain fit."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE",
                                              help="Model YAML to write (process.actuator.model); written only "
                                                   "once the model validated. Default: none."),
        plot: Optional[Path] = typer.Option(None, "--plot", metavar=PLOT_METAVAR, help=plot_help()),
        fmt: Format = typer.Option(Format.text, "--format", help="text or json.")) -> None:
    """Identify a discrete transfer function from a log: FRF, SK fit, output-error refinement, validation."""
    from ..ident import identify, read_log

    check_plot_path(plot)
    if is_stdout(output):
        from ..errors import InputError

        raise InputError("--output -: the model is a file; give a path (the figures go to stdout)")
    check_outputs(("--output", output), ("--plot", plot), inputs=[("the log", log)])
    u, y, dt = read_log(log, input_col, output_col, time_col, rate_hz)
    res = identify(u, y, dt, _orders(orders), validate, not no_refine, min_fit, (input_col, output_col),
                   source=log.name)
    picture = None
    if plot is not None:
        from ..plots.ident import fit_png

        picture = fit_png(res)
    if output is not None:
        res.model.write(output)
    if picture is not None:
        write_picture(plot, picture)
    d = res.to_dict()
    if output is not None:
        d["out"] = str(output)
    if plot is not None:
        d["plot"] = str(plot)
    if fmt is Format.json:
        echo_json(d)
        return
    typer.echo(render_fit(d))


def _poly(c: list[float]) -> str:
    return " ".join(f"{x:+.6g}" for x in c)


def render_fit(d: dict) -> str:
    o = d["orders"]
    fr = d["frf"]
    lines = [f"model     H(z) = z^-{d['nk']} B(z^-1) / A(z^-1), dt {d['dt_s']:g} s  (na {o['na']}, nb {o['nb']}, "
             f"nk {o['nk']}{', searched by AIC' if d.get('orders_searched') else ''})",
             f"  b       {_poly(d['b'])}",
             f"  a       {_poly(d['a'])}",
             f"fit       {d['fit_pct']:.2f} % on validation ({d['n_val']} samples), {d['fit_est_pct']:.2f} % on "
             f"estimation ({d['n_est']})",
             f"aic       {d['aic']:.6g}",
             f"frf       {fr['method']}, {fr['n_freqs']} frequencies {fr['freq_min_hz']:.4g}-{fr['freq_max_hz']:.4g} Hz"
             + (f", {fr['periods']} periods averaged" if fr["periods"] > 1 else "")
             + (f", coherence >= {fr['coherence_min']:.3f}" if fr["coherence_min"] is not None else ""),
             f"dc gain   {d['dc_gain']:.6g}"]
    lines.append("poles     " + ("  ".join(f"{f:.4g} Hz (zeta {z:.3f})" for f, z in zip(d["poles_hz"], d["damping"]))
                                 or "none"))
    nmp = d["nmp_zeros"]
    lines.append("nmp zeros " + ("  ".join(f"{re:.4g}{im:+.4g}j" for re, im in nmp) + " (outside the unit circle)"
                                 if nmp else "none (minimum phase)"))
    if d.get("refined"):
        lines.append("refined   output error (time domain) after Sanathanan-Koerner")
    if "out" in d:
        lines.append(f"written   {d['out']}")
    return "\n".join(lines)
