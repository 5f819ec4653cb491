"""afmpipe: AFM pull-off forces against relative humidity, and the humidity law they follow.

The public API for notebooks: the store verbs ``ingest``, ``extract``, ``fit``, ``report`` and ``run``
(:mod:`afmpipe.pipeline`, the same names as the CLI's subcommands) and the Dataset-level steps they
call, which take and return :class:`xarray.Dataset` objects and never open the store. Names are
imported on first use, so ``import afmpipe`` (and ``afmpipe --help``) stays cheap.
"""

from __future__ import annotations

from importlib import import_module

from .core import __version__

#: public name -> the module that defines it
_API = {
    # the store verbs, named as the CLI's subcommands
    "ingest": "afmpipe.pipeline",
    "extract": "afmpipe.pipeline",
    "fit": "afmpipe.pipeline",
    "report": "afmpipe.pipeline",
    "run": "afmpipe.pipeline",
    # the study: its sessions side by side, the Kelvin test across them
    "open_study": "afmpipe.study",
    # the Dataset-level steps (they never open the store)
    "read_manifest": "afmpipe.manifest",
    "read_session": "afmpipe.session",
    "extract_pulloff": "afmpipe.pulloff",
    "fit_rh_law": "afmpipe.humidity",
    "render_report": "afmpipe.reporting",
    "plot_curve": "afmpipe.plotting",
    "generate_session": "afmpipe.synth",
    # the store
    "open_store": "afmpipe.core.store",
    "read_group": "afmpipe.core.store",
    "read_groups": "afmpipe.core.store",
    "read_provenance": "afmpipe.core.store",
    "write_group": "afmpipe.core.store",
    "write_groups": "afmpipe.core.store",
    "GROUPS": "afmpipe.core.store",
    "AfmpipeError": "afmpipe.core.errors",
}

#: Modules that are also verbs: ``afmpipe.curves(store)`` (every session's curves, the module holds the
#: curve schema) and ``afmpipe.study(store)`` (the Kelvin test across sessions).
_CALLABLE_MODULES = ("curves", "study")

__all__ = ["__version__", *_CALLABLE_MODULES, *_API]


def __getattr__(name: str):
    """Import a public name from its module on first use."""
    if name in _CALLABLE_MODULES:
        return import_module(f"afmpipe.{name}")
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'afmpipe' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
