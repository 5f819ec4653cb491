"""The options the subcommands share, each defined once, and the subcommand parser that builds itself
on first use.

Defaults and choices come from the library: the verbs' signatures (:mod:`afmpipe.pipeline`,
:func:`afmpipe.humidity.fit_rh_law`) and the registries (:data:`afmpipe.pulloff.METHODS`,
:data:`afmpipe.humidity.MODELS` and ``LOSSES``, :data:`afmpipe.core.capillary.GEOMETRIES`,
:data:`afmpipe.core.store.DEFAULT_STORE`). A subcommand's options are added when its parser is
first used (:class:`LazyParser`), so ``afmpipe --help`` imports none of the scientific stack.

Quantities take units (``"2.98 nm"``, ``"20 degC"``; a bare number is SI); angles take units and a
bare number is degrees. Both are converted after parsing (:func:`quantity`, :func:`angle`), so a bad
value is one error line naming the option, as for any data error.
"""

from __future__ import annotations

import argparse
import inspect
import math
from collections.abc import Callable
from typing import Any

from ..core.store import DEFAULT_STORE

__all__ = [
    "LazyParser",
    "defaults",
    "add_global_options",
    "with_global_options",
    "add_session",
    "add_store",
    "add_store_session",
    "add_replace",
    "add_overwrite",
    "add_strict",
    "add_scheduler",
    "add_pulloff_options",
    "pulloff_options",
    "add_law_options",
    "law_options",
    "add_quality_options",
    "quality_options",
    "quantity",
    "angle",
]


class LazyParser(argparse.ArgumentParser):
    """An argument parser whose arguments are added on first use (parsing, usage or help).

    Parameters
    ----------
    populate
        ``populate(parser)`` adds the arguments. A subcommand's options may then take their defaults
        and choices from modules that are slow to import, and listing the subcommands imports none.
    """

    def __init__(self, *args: Any, populate: Callable[[argparse.ArgumentParser], None] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._populate = populate

    def populate(self) -> LazyParser:
        """Add the arguments now (once); returns the parser."""
        if self._populate is not None:
            add, self._populate = self._populate, None
            add(self)
        return self

    def parse_known_args(self, args=None, namespace=None):  # noqa: D102 -- argparse's
        self.populate()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:  # noqa: D102
        self.populate()
        return super().format_usage()

    def format_help(self) -> str:  # noqa: D102
        self.populate()
        return super().format_help()


def defaults(func: Callable[..., Any]) -> dict[str, Any]:
    """A function's keyword defaults: parameter name -> default (the CLI's defaults, so they cannot drift)."""
    return {
        name: p.default
        for name, p in inspect.signature(func).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


# -------------------------------------------------------------------------------- every subcommand
def add_global_options(parser: argparse.ArgumentParser, *, after_command: bool = False) -> None:
    """``--debug`` and ``--quiet``/``--no-progress``, accepted before and after the subcommand.

    On a subcommand's parser (``after_command``) their default is ``SUPPRESS``: given before the
    subcommand, they are not reset by it.
    """
    group = parser.add_argument_group("common options")
    group.add_argument("--debug", action="store_true", default=argparse.SUPPRESS if after_command else False,
                       help="show the traceback of an error")
    group.add_argument("--quiet", "--no-progress", dest="progress", action="store_const", const=False,
                       default=argparse.SUPPRESS if after_command else None,
                       help="no progress bars (default: shown when stderr is a terminal)")


_Populate = Callable[[argparse.ArgumentParser], None]


def with_global_options(add: _Populate) -> _Populate:
    """A subcommand's ``populate``: its own arguments, then the common options (listed last in its help)."""

    def populate(parser: argparse.ArgumentParser) -> None:
        add(parser)
        add_global_options(parser, after_command=True)

    return populate


# ---------------------------------------------------------------------------------- shared options
def add_session(parser: argparse.ArgumentParser) -> None:
    """The positional ``SESSION``."""
    parser.add_argument("session", metavar="SESSION",
                        help="session folder (holding session.toml) or the manifest itself")


def add_store(parser: argparse.ArgumentParser, *, positional: bool = False) -> None:
    """``--store PATH`` (or, ``positional``, an optional first ``STORE``), with the one default store."""
    if positional:
        parser.add_argument("store", metavar="STORE", nargs="?", default=str(DEFAULT_STORE),
                            help="the study store (default: %(default)s)")
        return
    parser.add_argument("--store", default=str(DEFAULT_STORE), metavar="PATH",
                        help="the study store (default: %(default)s)")


def add_store_session(parser: argparse.ArgumentParser, *, flag: str = "--session") -> None:
    """``--session NAME``: which of the store's sessions (default: its only one)."""
    parser.add_argument(flag, dest="session_name", metavar="NAME", default=None,
                        help="the store's session to work on (default: the only one the store holds)")


def add_replace(parser: argparse.ArgumentParser) -> None:
    """``--replace``: replace a stored session of the same name from other inputs."""
    parser.add_argument("--replace", action="store_true",
                        help="replace the store's session of this name when it was read from other inputs "
                             "(without it such a run is refused; other sessions are never touched)")


def add_overwrite(parser: argparse.ArgumentParser) -> None:
    """``--overwrite``."""
    parser.add_argument("--overwrite", action="store_true",
                        help="write over a --store file that is not an afmpipe store (another program's "
                             "netCDF file...); a backup of it is kept beside it (default: refuse, exit 2)")


def add_strict(parser: argparse.ArgumentParser) -> None:
    """``--strict``."""
    parser.add_argument("--strict", action="store_true",
                        help="stop at the first rejected file (exit 2, the store is left as it was)")


def add_scheduler(parser: argparse.ArgumentParser) -> None:
    """``--scheduler S``."""
    parser.add_argument("--scheduler", metavar="S",
                        help='run the pull-off extraction on Dask: "local:N" (N worker processes) or a '
                             "scheduler address (default: serial, in this process)")


def add_pulloff_options(parser: argparse.ArgumentParser) -> None:
    """The pull-off options of :func:`afmpipe.pipeline.extract` (and ``run``), its defaults."""
    from ..pipeline import extract
    from ..pulloff import METHODS

    d = defaults(extract)
    group = parser.add_argument_group("pull-off force")
    methods = "; ".join(f"{k}: {v}" for k, v in METHODS.items())
    group.add_argument("--method", default=d["method"], choices=sorted(METHODS),
                       help=f"pull-off method (default: %(default)s). {methods}")
    group.add_argument("--min-snr", type=float, default=d["min_snr"], metavar="X",
                       help="set the low_snr quality bit below this S/N (default: %(default)s)")
    group.add_argument("--event-fraction", type=float, default=d["event_fraction"], metavar="X",
                       help="smallest rupture event counted, as a fraction of F_crit (default: %(default)s)")
    group.add_argument("--event-sigma", type=float, default=d["event_sigma"], metavar="X",
                       help="smallest rupture event counted, in units of the noise (default: %(default)s)")


def pulloff_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments of :func:`afmpipe.pipeline.extract` from :func:`add_pulloff_options`."""
    return {"method": args.method, "min_snr": args.min_snr, "event_fraction": args.event_fraction,
            "event_sigma": args.event_sigma}


def _flag_list(value: str) -> tuple[str, ...]:
    """``--exclude-flags``: comma-separated quality-bit names, or "none"."""
    from ..quality import parse_flags

    try:
        return parse_flags(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_quality_options(parser: argparse.ArgumentParser) -> None:
    """``--exclude-flags``: the quality bits that keep a curve out of the humidity fit."""
    from ..quality import DEFAULT_EXCLUDE_FLAGS

    group = parser.add_argument_group("quality policy")
    group.add_argument("--exclude-flags", type=_flag_list, metavar="FLAGS",
                       help="comma-separated quality bits that keep a curve out of the humidity fit, or "
                            "'none' (default: the manifest's [quality] exclude_flags, else "
                            f"{','.join(DEFAULT_EXCLUDE_FLAGS)})")


def quality_options(args: argparse.Namespace) -> dict[str, Any]:
    """The ``exclude_flags`` keyword of the verbs from :func:`add_quality_options` (None: not given)."""
    return {"exclude_flags": args.exclude_flags}


#: Session-value options of the fit: option -> (keyword of fit_rh_law, SI unit, help).
SESSION_QUANTITIES: dict[str, tuple[str, str, str]] = {
    "--roughness": ("roughness", "m", 'sample RMS roughness R_q, e.g. "2.98 nm"'),
    "--temperature": ("temperature", "K", 'temperature, e.g. "20 degC"'),
    "--diameter": ("diameter", "m", 'particle diameter, e.g. "15.52 um"'),
}


def add_law_options(parser: argparse.ArgumentParser) -> None:
    """The options of :func:`afmpipe.humidity.fit_rh_law` (its defaults, its registries)."""
    from ..core.capillary import GEOMETRIES
    from ..core.materials import LIQUIDS, WATER_PROPERTIES
    from ..humidity import LOSSES, MODELS, fit_rh_law

    d = defaults(fit_rh_law)
    group = parser.add_argument_group(
        "humidity law", "session values override the session's; quantities take units (a bare number is SI)")
    for option, (_key, unit, text) in SESSION_QUANTITIES.items():
        group.add_argument(option, metavar="Q", help=f"{text} [{unit}] (default: the session's)")
    group.add_argument("--liquid", help=f"condensing liquid: {', '.join(LIQUIDS)} (default: the session's, "
                                        f"else {d['liquid']})")
    group.add_argument("--liquid-properties", default=d["liquid_properties"], choices=list(WATER_PROPERTIES),
                       help="water's gamma and V_m (default: %(default)s). "
                            + "; ".join(f"{k}: {v}" for k, v in WATER_PROPERTIES.items()))
    group.add_argument("--model", default=d["model"], choices=["auto", *MODELS],
                       help="law model (default: %(default)s: every model fitted, the best by BIC kept)")
    group.add_argument("--loss", default=d["loss"], choices=list(LOSSES),
                       help="fit loss (default: %(default)s); soft_l1, huber and cauchy resist outliers")
    group.add_argument("--f-scale", type=float, default=d["f_scale"], metavar="X",
                       help="scale of a robust loss, in weighting uncertainties (default: %(default)s)")
    group.add_argument("--f-sat", default=d["f_sat"], metavar="F",
                       help='saturation force: "fit", "fixed" (the geometry\'s value) or a force to fix it '
                            'to, e.g. "3.5 uN" (default: %(default)s)')
    group.add_argument("--geometry", default=d["geometry"], choices=list(GEOMETRIES),
                       help="bridge geometry of the saturation force (default: %(default)s)")
    group.add_argument("--contact-angle", metavar="ANGLE",
                       help='contact angle theta for the saturation force, e.g. "20 deg" (a bare number is '
                            "degrees, 0 to 180; default: the probe material's, else "
                            f"{math.degrees(d['contact_angle']):g})")
    group.add_argument("--n-boot", type=int, default=d["n_boot"], metavar="N",
                       help="bootstrap replicates of the critical RH's interval (default: %(default)s)")
    group.add_argument("--seed", type=int, default=d["seed"], help="bootstrap seed (default: %(default)s)")
    group.add_argument("--ci", type=float, default=d["ci"], metavar="P",
                       help="confidence level of the critical RH's interval (default: %(default)s)")
    group.add_argument("--include-transitions", action="store_true", default=d["include_transitions"],
                       help="also fit the curves taken while the RH was moving")


def law_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments of :func:`afmpipe.humidity.fit_rh_law` from :func:`add_law_options`,
    quantities in SI; None for a session value not given."""
    out: dict[str, Any] = {
        key: quantity(getattr(args, option[2:]), unit, option)
        for option, (key, unit, _) in SESSION_QUANTITIES.items()
    }
    f_sat = args.f_sat if args.f_sat in ("fit", "fixed") else quantity(args.f_sat, "N", "--f-sat")
    out.update(
        liquid=args.liquid, liquid_properties=args.liquid_properties, model=args.model, loss=args.loss,
        f_scale=args.f_scale, f_sat=f_sat,
        geometry=args.geometry, contact_angle=angle(args.contact_angle, "--contact-angle", 0.0, 180.0),
        n_boot=args.n_boot, seed=args.seed, ci=args.ci, include_transitions=args.include_transitions,
    )
    return out


# ------------------------------------------------------------------------------------- conversion
def quantity(value: str | None, unit: str, option: str) -> float | None:
    """An option's quantity in the SI unit ``unit`` (a bare number is taken as SI); None stays None.

    Raises
    ------
    MetadataError
        Naming the option, for a value that is not a quantity of that dimension.
    """
    if value is None:
        return None
    from ..core.errors import MetadataError
    from ..core.units import to_si

    return to_si(value, unit, key=option, require_unit=False, error=MetadataError)


def angle(value: str | None, option: str, low: float, high: float) -> float | None:
    """An angle option in radians (:func:`afmpipe.core.units.to_angle`: a bare number is degrees),
    between ``low`` and ``high`` degrees; None stays None.

    Raises
    ------
    MetadataError
        Naming the option, for a value that is not an angle or lies outside the range.
    """
    if value is None:
        return None
    from ..core.errors import MetadataError
    from ..core.units import to_angle

    return to_angle(value, key=option, low_deg=low, high_deg=high, error=MetadataError)
