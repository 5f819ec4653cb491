"""``afmpipe synth OUT_DIR``: a synthetic session with known truth."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from ..core.console import EXIT_OK
from . import _options

NAME = "synth"
HELP = "generate a synthetic session with known truth"
DESCRIPTION = (
    "Run the forward model of the experiment (humidity steps, an RH log on its own clock, AFM ramps with "
    "pull-off forces from the truth law) and write a complete session folder: curves/ (afmpipe text "
    "format), rh/vaisala.log, session.toml, and the truth (truth.json, truth_curves.csv) that the "
    "pipeline never reads. The defaults are the generator's and regenerate raw_data/demo_session. "
    "Quantities take units (a bare number is SI)."
)

#: option -> (generator parameter, SI unit or None for a plain value, help)
SYNTH_OPTIONS: dict[str, tuple[str, str | None, str]] = {
    "--seed": ("seed", None, "random seed"),
    "--n-curves": ("n_curves", None, "curves in total"),
    "--snr": ("snr", None, "S/N of the weakest pull-off, f0 / noise"),
    "--n-samples": ("n_samples", None, "samples per segment"),
    "--roughness": ("roughness", "m", "sample RMS roughness of the truth law"),
    "--diameter": ("diameter", "m", "particle diameter"),
    "--temperature": ("temperature", "K", "temperature"),
    "--liquid": ("liquid", None, "condensing liquid"),
    "--scatter": ("scatter", None, "relative curve-to-curve scatter of F_crit"),
    "--spring-constant": ("spring_constant", "N/m", "cantilever spring constant"),
    "--sensitivity": ("sensitivity", "m/V", "deflection sensitivity"),
    "--afm-timezone": ("afm_timezone", None, "time zone of the AFM's clock"),
    "--afm-clock-offset": ("afm_clock_offset", "s", "AFM clock minus true time"),
    "--rh-timezone": ("rh_timezone", None, "time zone of the RH logger's PC"),
    "--rh-clock-offset": ("rh_clock_offset", "s", "RH logger's PC clock minus true time"),
    "--start": ("start", None, "start of the experiment on the AFM's wall clock (ISO 8601, no zone)"),
    "--plateau-duration": ("plateau_duration", "s", "time at each RH set point"),
    "--tau-rh": ("tau_rh", "s", "time constant of the RH's first-order lag"),
    "--log-interval": ("log_interval", "s", "RH logger's sampling interval"),
    "--name": ("name", None, "session name"),
}


def _generator_defaults() -> dict[str, Any]:
    """The generator's defaults: the fields of :class:`afmpipe.synth.SessionSpec`."""
    from ..synth import SessionSpec

    fields = dataclasses.fields(SessionSpec)
    return {f.name: f.default for f in fields if f.default is not dataclasses.MISSING}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``OUT_DIR`` and one option per generator parameter of :data:`SYNTH_OPTIONS`."""
    d = _generator_defaults()
    parser.add_argument("out_dir", metavar="OUT_DIR", help="session folder to write")
    parser.add_argument("--setpoints", metavar="LIST", default=None,
                        help="RH set points in percent, comma-separated (default: "
                             f"{','.join(f'{x:g}' for x in d['setpoints'])})")
    for option, (key, unit, text) in SYNTH_OPTIONS.items():
        default = d[key]
        if unit is None:
            parser.add_argument(option, dest=key, type=type(default), metavar=type(default).__name__.upper(),
                                help=f"{text} (default: {default})")
        else:
            parser.add_argument(option, dest=key, metavar="Q",
                                help=f"{text} [{unit}] (default: {default:g} {unit})")


def main(args: argparse.Namespace) -> int:
    """Generate the session (the options given override the generator's defaults), print the truth."""
    from ..synth import generate_session

    given: dict[str, Any] = {}
    for option, (key, unit, _text) in SYNTH_OPTIONS.items():
        value = getattr(args, key)
        if value is not None:
            given[key] = value if unit is None else _options.quantity(value, unit, option)
    if args.setpoints is not None:
        given["setpoints"] = _setpoints(args.setpoints)
    truth = generate_session(args.out_dir, **given)
    print(
        f"wrote {truth.n_curves} curves, the RH log and session.toml to {args.out_dir} "
        f"(truth: Kelvin critical RH {truth.rh_c_kelvin:.1f} %, F_sat {truth.f_sat * 1e6:.2f} uN; "
        "truth.json, truth_curves.csv)"
    )
    return EXIT_OK


def _setpoints(text: str) -> tuple[float, ...]:
    """``--setpoints 2,10,20``: RH set points in percent, each in (0, 100)."""
    from ..core.errors import MetadataError

    try:
        values = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise MetadataError(f"{text!r} is not a comma-separated list of numbers", key="--setpoints",
                            hint="e.g. --setpoints 2,10,20,30,40,50") from None
    if not values or not all(0.0 < v < 100.0 for v in values):
        raise MetadataError(f"{text!r}: every set point must lie in (0, 100) %RH", key="--setpoints")
    return values
