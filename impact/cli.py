"""The ``impact`` command: ``simulate`` (one impact), ``sweep`` (a grid into the store), ``bench``.

All of impact's argument parsing is here; the library modules have none. Every option has a help
text, and its default and choices come from the library (the fields of :class:`impact.scene.Scene`,
:func:`impact.solvers.method_names`, :data:`impact.scene.OPTIONS` (the bridge geometries of
:data:`afmpipe.core.capillary.GEOMETRIES` among them), the materials
tables, the signatures of :func:`impact.sweep.sweep` and :func:`impact.bench.run_bench`), so that the
help cannot drift from what runs.

Quantities are SI numbers or strings with units (``--delta "0.5 mm"``, ``--mu "48 mPa*s"``). Angles
are the exception: a bare number is in **degrees** (``--beta1 120`` = ``"120 deg"`` =
``"2.094 rad"``), and an angle outside [0, 180] deg is an error. ``--debug``, ``--quiet`` and
``--progress/--no-progress`` are accepted before or after the subcommand.

``impact --help`` imports neither numpy nor scipy: a subcommand's options (and the library modules
their defaults come from) are built only when that subcommand is on the command line.

Exit codes: 0 a physical outcome (rebound, captured, stalled) or a finished sweep or benchmark;
1 ``simulate`` stopped at its step or time bound or failed; 2 an error in the input.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

from afmpipe.core.console import run_cli
from afmpipe.core.errors import AfmpipeError
from afmpipe.core.materials import LIQUIDS, SOLIDS

from . import __version__

__all__ = ["main", "build_parser", "SCENE_HELP", "OPTION_HELP", "JSON_KEYS", "ANGLE_RANGE_DEG"]

#: Scene parameter -> help of its ``impact simulate`` option ``--NAME`` (``_`` written ``-``); the
#: unit comes from :data:`impact.scene.UNITS`, the default from :class:`impact.scene.Scene`.
SCENE_HELP: dict[str, str] = {
    "v0": "impact speed at first touch of the film",
    "delta": "film thickness, 0 = dry wall",
    "d": "particle diameter",
    "rho_s": "particle density (default: the particle material's)",
    "rho_f": "liquid density (default: the liquid's)",
    "gamma": "surface tension (default: the liquid's)",
    "mu": "dynamic viscosity (default: the liquid's)",
    "e_dry": "dry coefficient of restitution",
    "h_r": "roughness regularising contact",
    "beta1": "stage I immersion angle",
    "theta1": "stage I contact angle",
    "beta3": "stage III immersion angle",
    "theta3": "stage III contact angle",
    "V_b": "liquid bridge volume (default d^3/16)",
    "d_rup": "rupture distance of the energy-budget model, Eq. 7 (default 2 d)",
    "g": "gravity",
    "ca_max": "largest capillary number of the rupture correlation's range (see --ca-range)",
}

#: Scene option -> help of its ``impact simulate`` option (choices and default from the Scene).
OPTION_HELP: dict[str, str] = {
    "bridge_geometry": "liquid-bridge geometry of stage III",
    "buoyancy": "buoyancy off with the drag where Re_f < 1 (paper), or in every regime (always)",
    "ca_range": "the rupture correlation beyond Ca = ca-max: used as printed with a warning (warn), or "
    "Ca clipped (clip)",
    "V_b_model": "bridge volume: d^3/16 (paper) or the film volume the sphere captures, at most d^3/16 "
    "(film)",
}

#: The keys ``impact simulate --json`` prints first, in this order.
JSON_KEYS = (
    "v1", "v2", "v3", "de_wet", "de_wet_paper", "de_dissipated", "de_budget", "e_wet", "stokes",
    "outcome", "terms", "nfev",
)  # fmt: skip

#: The range an angle option must lie in [deg].
ANGLE_RANGE_DEG = (0.0, 180.0)


# --- values with units --------------------------------------------------------------------------


def _is_angle(name: str) -> bool:
    from .scene import UNITS

    return UNITS.get(name) == "rad"


def _quantity(name: str, text: str, option: str) -> float:
    """One value of scene parameter ``name`` in SI (angles: bare numbers in degrees, then rad)."""
    from afmpipe.core.units import to_angle, to_si

    from .scene import UNITS

    if _is_angle(name):
        lo, hi = ANGLE_RANGE_DEG
        return to_angle(text, key=option, low_deg=lo, high_deg=hi, error=AfmpipeError)
    return to_si(text, UNITS[name], key=option, require_unit=False, error=AfmpipeError)


def _values(name: str, text: str, option: str) -> list[Any]:
    """Axis values of ``name`` (:func:`impact.sweep.parse_values`; angles in degrees when bare)."""
    from .scene import UNITS
    from .sweep import parse_values

    if name not in UNITS:
        raise AfmpipeError(f"cannot sweep or set {name!r}", key=option,
                           hint=f"use one of {', '.join(UNITS)}")  # fmt: skip
    if _is_angle(name):
        from afmpipe.core.units import to_angle

        lo, hi = ANGLE_RANGE_DEG
        return [to_angle(float(v), key=option, low_deg=lo, high_deg=hi, error=AfmpipeError)
                for v in parse_values(text, "deg")]
    return parse_values(text, UNITS[name])


def _name_value(spec: str, option: str, example: str) -> tuple[str, str]:
    name, eq, text = spec.partition("=")
    if not eq:
        raise AfmpipeError(f"cannot read {option} {spec!r}", key=option, hint=f"write {option} {example}")
    return name.strip(), text.strip()


# --- options shared by the subcommands ----------------------------------------------------------


def _add_console_options(p: argparse.ArgumentParser, *, sub: bool) -> None:
    """``--debug``, ``--quiet``, ``--progress/--no-progress``: on the main parser with their defaults,
    on a subcommand without (so that a value given before the subcommand is kept)."""
    keep = {"default": argparse.SUPPRESS} if sub else {}
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors", **keep)
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bars and no running log on stderr (results and errors still print)",
                   **keep)  # fmt: skip
    p.add_argument("--progress", action=argparse.BooleanOptionalAction,
                   help="progress bars on stderr (default: only when stderr is a terminal)",
                   **(keep or {"default": None}))  # fmt: skip


def _progress(args: argparse.Namespace) -> bool | None:
    return False if args.quiet else args.progress


def _add_solver_options(p: argparse.ArgumentParser, *, method: str, rtol_help: str, rtol=None) -> None:
    from .model import MAX_STEPS
    from .solvers import method_names

    p.add_argument("--method", default=method, choices=method_names(),
                   help=f"integrator: scipy's, or batch (the vectorised Dormand-Prince) (default {method})")
    p.add_argument("--rtol", type=float, default=rtol, help=rtol_help)
    p.add_argument("--max-steps", type=int, default=MAX_STEPS,
                   help=f"bound on integrator steps per impact (default {MAX_STEPS})")  # fmt: skip


def _add_json(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--json", action="store_true", help=f"print {what} as JSON (SI units)")


# --- impact simulate ----------------------------------------------------------------------------


def _scene_default(name: str, unit: str) -> str:
    """`` (default X unit)`` from :class:`impact.scene.Scene` where the default is a number (angles in
    degrees), else ``""``."""
    from .scene import Scene

    default = getattr(Scene, name, None)
    if not isinstance(default, float):
        return ""
    if unit == "rad":
        return f" (default {math.degrees(default):g} deg)"
    return f" (default {default:g} {unit})" if unit != "1" else f" (default {default:g})"


def _add_simulate_options(p: argparse.ArgumentParser) -> None:
    from .scene import DEFAULT_METHOD, OPTIONS, UNITS, Scene

    defaults = Scene()
    p.add_argument("--liquid", default=defaults.liquid.name,
                   help=f"liquid: {', '.join(LIQUIDS)} (default {defaults.liquid.name})")
    p.add_argument("--particle", default=defaults.particle.name,
                   help=f"particle material: {', '.join(SOLIDS)} (default {defaults.particle.name!r})")
    for name, text in SCENE_HELP.items():
        unit = UNITS[name]
        shown = "deg; a bare number is in degrees" if unit == "rad" else unit
        p.add_argument("--" + name.replace("_", "-"), metavar="Q", dest=name,
                       help=f"{text}{_scene_default(name, unit)} [{shown}]")
    for name, text in OPTION_HELP.items():
        default = getattr(defaults, name)
        p.add_argument("--" + name.replace("_", "-"), dest=name, default=default, choices=OPTIONS[name],
                       help=f"{text} (default {default})")
    p.add_argument("--tol", type=float, default=None,
                   help="accepted error as a fraction of E0: model only what the scene needs (default: the "
                   "full model)")
    _add_solver_options(p, method=DEFAULT_METHOD, rtol_help="integrator rtol (default from --tol, else 1e-8)")
    _add_json(p, "the result")
    p.set_defaults(func=_cmd_simulate)  # fmt: skip


def _scene_from_args(args: argparse.Namespace):
    from .scene import Scene

    kwargs = {}
    for name in SCENE_HELP:
        raw = getattr(args, name)
        if raw is not None:
            kwargs[name] = _quantity(name, raw, "--" + name.replace("_", "-"))
    if "v0" in kwargs:
        kwargs["v0"] = abs(kwargs["v0"])
    options = {name: getattr(args, name) for name in OPTION_HELP}
    return Scene.make(args.liquid, args.particle, **options, **kwargs)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .scene import solve

    scene = _scene_from_args(args)
    res = solve(scene, args.tol, method=args.method, rtol=args.rtol, max_steps=args.max_steps)
    out = res.to_dict()
    if args.json:
        ordered = {k: out[k] for k in JSON_KEYS}
        ordered.update({k: v for k, v in out.items() if k not in ordered})
        print(json.dumps(ordered, indent=2))
        return _exit(res)
    e0 = res.e0
    print(f"scene    : {scene.liquid.name}, d = {scene.d * 1e3:g} mm, delta = {scene.delta * 1e3:g} mm, "
          f"v0 = {scene.v0:g} m/s, St = {res.stokes:.4g}")  # fmt: skip
    print(f"model    : {res.model} ({res.reason})")
    print(f"outcome  : {res.outcome}")
    print(f"v1 v2 v3 : {res.v1:+.6g}  {res.v2:+.6g}  {res.v3:+.6g} m/s   e_wet = {res.e_wet:.6g}")
    for name in ("de_wet", "de_wet_paper", "de_dissipated", "de_budget"):
        val = out[name]
        print(f"{name:13s}: {val * 1e6:10.5g} uJ  ({val / e0:.4g} E0)" if val is not None else f"{name}: -")
    if res.model != "budget":
        print("works    : " + ", ".join(f"{k} {v * 1e6:.4g} uJ" for k, v in res.works.items() if v))
        closure = res.closure / e0
        print(f"closure  : {closure:.2g} E0, nfev = {res.nfev}, method = {res.method}, rtol = {res.rtol:g}")
    print("options  : " + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                                     for k, v in res.options.items()))  # fmt: skip
    if res.message:
        print(f"note     : {res.message}")
    for text in res.warnings:
        print(f"warning: {text}", file=sys.stderr)
    return _exit(res)


def _exit(res) -> int:
    """0 for a physical outcome; 1 when the solve stopped at one of its bounds, or failed."""
    from .chain import PHYSICAL

    return 0 if res.outcome in PHYSICAL else 1


# --- impact sweep -------------------------------------------------------------------------------


def _add_sweep_options(p: argparse.ArgumentParser) -> None:
    from .sweep import sweep

    sig = inspect.signature(sweep).parameters
    p.add_argument("--store", required=True, help="the study store (.nc)")
    p.add_argument("--name", required=True, help="group name under /impact")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a --store file that is not an afmpipe store (it is kept as a backup first)")
    p.add_argument("--v0", metavar="VALUES", help="impact speeds [m/s]")
    p.add_argument("--delta", metavar="VALUES", help="film thicknesses [m]")
    p.add_argument("--liquid", metavar="NAMES", help=f"liquids, e.g. M5,M50 (of {', '.join(LIQUIDS)})")
    p.add_argument("--axis", action="append", metavar="NAME=VALUES",
                   help="another swept scene parameter, e.g. e_dry=0.5,0.9 or beta1=100,120 (angles in "
                   "degrees when bare; repeatable)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a base-scene parameter, e.g. h_r=5um (repeatable)")
    _add_solver_options(p, method=sig["method"].default, rtol=sig["rtol"].default,
                        rtol_help=f"relative tolerance (default {sig['rtol'].default:g})")
    p.add_argument("--chunk", type=int, default=sig["chunk"].default,
                   help=f"impacts per block and per Dask task (default {sig['chunk'].default})")
    p.add_argument("--scheduler", help="Dask: local:N (a LocalCluster of N workers) or a scheduler address "
                   "(default: serial, in process)")
    _add_json(p, "the summary")
    p.set_defaults(func=_cmd_sweep)  # fmt: skip


def _sweep_inputs(args: argparse.Namespace) -> tuple[dict[str, list[Any]], dict[str, Any]]:
    """The axes and the base-scene values of ``impact sweep``."""
    axes: dict[str, list[Any]] = {}
    for name in ("v0", "delta", "liquid"):
        text = getattr(args, name)
        if text:
            axes[name] = _values(name, text, "--" + name)
    for spec in args.axis or []:
        name, text = _name_value(spec, "--axis", "NAME=VALUES, e.g. e_dry=0.5,0.9")
        axes[name] = _values(name, text, "--axis")
    base: dict[str, Any] = {}
    for spec in args.set or []:
        name, text = _name_value(spec, "--set", "NAME=VALUE, e.g. h_r=5um")
        values = _values(name, text, "--set")
        if len(values) != 1:
            raise AfmpipeError(f"--set {spec!r} needs one value", key="--set", hint="e.g. --set h_r=5um")
        base[name] = text if isinstance(values[0], str) else values[0]
    return axes, base


def _cmd_sweep(args: argparse.Namespace) -> int:
    """``impact sweep``: parse the axes, run :func:`impact.sweep.sweep`, write the store, print a summary."""
    from afmpipe.core.store import impact_group

    from .scene import Scene
    from .sweep import scene_with, sweep_to_store

    axes, base = _sweep_inputs(args)
    scene = scene_with(Scene(), base) if base else Scene()
    ds = sweep_to_store(args.store, args.name, scene, parameters={"set": base, "chunk": args.chunk},
                        overwrite=args.overwrite, method=args.method, rtol=args.rtol, chunk=args.chunk,
                        scheduler=args.scheduler, progress=_progress(args), max_steps=args.max_steps,
                        **axes)  # fmt: skip
    group = impact_group(args.name)
    counts = ds.attrs["outcome_counts"]
    summary = {
        "store": str(args.store), "group": group, "n_impacts": int(ds.attrs["n_impacts"]),
        "seconds": float(ds.attrs["seconds"]), "solver": args.method, "rtol": args.rtol, "outcomes": counts,
        "dims": {k: int(v) for k, v in ds.sizes.items()}, "failures": json.loads(ds.attrs["failures"]),
        "ca_beyond_range": ds.attrs["ca_beyond_range"], "model_options": ds.attrs["model_options"],
    }  # fmt: skip
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        dims = " x ".join(f"{k}={v}" for k, v in summary["dims"].items())
        print(
            f"wrote {group} to {args.store}: {summary['n_impacts']} impacts ({dims}) "
            f"in {summary['seconds']:.3g} s"
        )
        print("outcomes: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    _warn_sweep(summary, scene)
    return 0


def _warn_sweep(summary: dict[str, Any], scene) -> None:
    """On stderr: the impacts of a sweep that are not physical (the first ones, with their reason),
    and those beyond the rupture correlation's range."""
    for f in summary["failures"]:
        at = ", ".join(f"{k} = {v}" for k, v in f["at"].items())
        print(f"impact at {at}: {f['outcome']}: {f['message']}", file=sys.stderr)
    from .chain import PHYSICAL

    n_bad = sum(n for k, n in summary["outcomes"].items() if k not in PHYSICAL)
    if n_bad > len(summary["failures"]):
        print(f"... {n_bad} impacts in all are not physical (the store lists the first)", file=sys.stderr)
    n_ca = summary["ca_beyond_range"]
    if n_ca and scene.ca_range == "warn":
        print(f"warning: {n_ca} impacts start stage III beyond the rupture correlation's range "
              f"(Ca > {scene.ca_max:g}): used as printed; ca_range=clip clips it", file=sys.stderr)


# --- impact bench -------------------------------------------------------------------------------


def _add_bench_options(p: argparse.ArgumentParser) -> None:
    from .bench import run_bench

    sig = {k: v.default for k, v in inspect.signature(run_bench).parameters.items()}
    _add_json(p, "the result (speedup, baseline_error, fast_error, ...)")
    p.add_argument("--out", default=str(sig["out_dir"]), help=f"output folder (default {sig['out_dir']}/)")
    p.add_argument("--scenes", type=int, default=sig["n_scenes"],
                   help=f"impacts of the sweep in the work-precision table (default {sig['n_scenes']})")
    p.add_argument("--repeats", type=int, default=sig["repeats"],
                   help=f"timing repeats, median taken (default {sig['repeats']})")
    p.add_argument("--impacts", type=int, default=sig["n_impacts"],
                   help=f"impacts of the headline sweep (default {sig['n_impacts']})")
    p.add_argument("--tolerances", default=",".join(f"{t:g}" for t in sig["tolerances"]),
                   help=f"comma list of rtol (default {','.join(f'{t:g}' for t in sig['tolerances'])})")
    p.add_argument("--baseline-sample", type=int, default=sig["baseline_sample"],
                   help="time the baseline loop on this many random impacts and EXTRAPOLATE (default: all)")
    _add_sweep_memory_options(p)
    p.set_defaults(func=_cmd_bench)  # fmt: skip


def _add_sweep_memory_options(p: argparse.ArgumentParser) -> None:
    """``impact bench --sweep-memory``: the streamed sweeps' time and peak RSS (:mod:`impact.bench_sweep`)."""
    from .bench_sweep import GRIDS

    p.add_argument("--sweep-memory", action="store_true",
                   help="instead: time and peak RSS of `impact sweep` streaming into a new store, each size "
                        "in a fresh process (impact.bench_sweep); prints the table (--json: the rows)")
    p.add_argument("--sweep-sizes", default=",".join(map(str, GRIDS)),
                   help=f"with --sweep-memory: impacts per case, of {', '.join(map(str, GRIDS))} "
                        "(default all)")
    p.add_argument("--sweep-schedulers", default="serial,local:2",
                   help="with --sweep-memory: serial and/or local:N (default serial,local:2)")  # fmt: skip


def _cmd_bench_sweep(args: argparse.Namespace) -> int:
    """``impact bench --sweep-memory``: the table of :func:`impact.bench_sweep.run_sweep_bench`."""
    from .bench_sweep import GRIDS, format_table, run_sweep_bench

    try:
        sizes = [int(float(x)) for x in args.sweep_sizes.split(",")]
    except ValueError:
        sizes = []
    if not sizes or any(n not in GRIDS for n in sizes):
        raise AfmpipeError(f"cannot read --sweep-sizes {args.sweep_sizes!r}", key="--sweep-sizes",
                           hint=f"a comma list of {', '.join(map(str, GRIDS))}")  # fmt: skip
    rows = run_sweep_bench(sizes, [x.strip() for x in args.sweep_schedulers.split(",") if x.strip()])
    print(json.dumps(rows, indent=2) if args.json else format_table(rows), end="\n" if args.json else "")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .bench import run_bench

    if getattr(args, "sweep_memory", False):
        return _cmd_bench_sweep(args)

    try:
        tolerances = [float(x) for x in args.tolerances.split(",")]
    except ValueError:
        raise AfmpipeError(f"cannot read {args.tolerances!r}", key="--tolerances",
                           hint="a comma list of numbers, e.g. 1e-6,1e-8") from None  # fmt: skip
    res = run_bench(
        args.out, n_scenes=args.scenes, repeats=args.repeats, n_impacts=args.impacts,
        baseline_sample=args.baseline_sample, quiet=args.json or args.quiet, tolerances=tolerances,
    )  # fmt: skip
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print((Path(args.out) / "impact_bench.txt").read_text(encoding="utf-8"), end="")
        print(f"wrote {Path(args.out) / 'impact_bench.txt'}, .json, .png")
    return 0


# --- the parser ---------------------------------------------------------------------------------

#: Subcommand -> (one-line help, description, the function adding its options), in the order of use.
SUBCOMMANDS: dict[str, tuple[str, str, Callable[[argparse.ArgumentParser], None]]] = {
    "simulate": (
        "one impact: velocities, wet losses, works, outcome",
        "Simulate one impact (stages I-III). Quantities: SI numbers or strings with units; angles in degrees "
        "when bare.",
        _add_simulate_options,
    ),
    "sweep": (
        "solve a grid of impacts and write it to the store as /impact/NAME",
        "Solve the full grid of the given axes (v0 x delta x liquid x ...) with the fast batch integrator "
        "and write /impact/NAME to the store. VALUES: a comma list with optional units ('0.5,1,2' or "
        "'10 um,100 um'), lin:START:STOP:NUM or log:START:STOP:NUM (SI numbers; degrees for angles).",
        _add_sweep_options,
    ),
    "bench": (
        "work-precision table and the 10,000-impact headline (fast batch vs a solve_ivp loop)",
        "Work-precision of scipy's RK45, DOP853, Radau, LSODA and the fast batch integrator, then a "
        "10,000-impact sweep timed both ways in the same run. Writes impact_bench.{txt,json,png} to --out.",
        _add_bench_options,
    ),
}  # fmt: skip


class _LazySubcommands(argparse._SubParsersAction):
    """Subcommands whose options are added when the subcommand is parsed (not when ``impact --help``
    lists the subcommands), so that the top-level help imports no numerical library."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.pending: dict[str, tuple[argparse.ArgumentParser, Callable]] = {}

    def add_lazy(self, name: str, add_options: Callable[[argparse.ArgumentParser], None], **kwargs: Any):
        sub = self.add_parser(name, **kwargs)
        self.pending[name] = (sub, add_options)
        return sub

    def populate(self, name: str) -> None:
        """Add the options of subcommand ``name`` (once)."""
        if name in self.pending:
            sub, add_options = self.pending.pop(name)
            add_options(sub)
            _add_console_options(sub, sub=True)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        self.populate(values[0])
        super().__call__(parser, namespace, values, option_string)


def build_parser(*, lazy: bool = True) -> argparse.ArgumentParser:
    """The argument parser; each subcommand sets ``func``. ``lazy=False`` builds every subcommand's
    options now (for documentation and tests) instead of when it is parsed."""
    parser = argparse.ArgumentParser(
        prog="impact",
        description="Dynamic model of a particle striking a wet wall: simulate, sweep, benchmark.",
    )
    parser.add_argument("--version", action="version", version=f"impact {__version__}")
    _add_console_options(parser, sub=False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", action=_LazySubcommands,
                                help="what to do; impact COMMAND --help lists its options")
    for name, (short, description, add_options) in SUBCOMMANDS.items():
        sub.add_lazy(name, add_options, help=short, description=description)
    if not lazy:
        for name in SUBCOMMANDS:
            sub.populate(name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``impact``."""
    return run_cli(build_parser(), argv, "impact")


if __name__ == "__main__":
    sys.exit(main())
