"""impact: the dynamic model of a sphere striking a wet wall ([paper] sections 3 and 4).

Depends on :mod:`afmpipe` only through its core (:mod:`afmpipe.core`: materials, constants, units,
errors, the capillary geometries, the store, the Dask helper and the console).

The API for notebooks::

    from impact import Scene, solve
    r = solve(Scene.make("M50", delta=0.5e-3, v0=1.0))          # the full model
    r = solve(Scene.make("M5"), tol=1e-2)                         # only what the scene needs
    r.v1, r.v3, r.de_wet, r.de_dissipated, r.works, r.outcome, r.model, r.dropped

    from impact.sweep import sweep, write_sweep                  # grids, into the store

Modules, from the physics up:

=====================  =========================================================================
:mod:`impact.forces`   the force laws, written once as compiled scalar functions (ufuncs generated)
:mod:`impact.budget`   the closed-form energy budget, Eqs. 6-8
:mod:`impact.kernels`  the stage's compiled right-hand side, events and regime rule (both paths)
:mod:`impact.model`    one stage as an ODE: state layout, the kernels' NumPy wrappers, options
:mod:`impact.events`   where in a step an event fires: the one copy every backend calls
:mod:`impact.ranges`   every impact parameter's physical range, checked vectorised
:mod:`impact.solvers`  integration backends behind one contract (scipy's methods), the registry
:mod:`impact.batch`    the compiled Dormand-Prince 5(4), parallel across impacts (``"batch"``)
:mod:`impact.chain`    the one stage chain I -> II -> III: ``simulate_batch``, :func:`simulate`, outcomes
:mod:`impact.scene`    a scene (materials, geometry, v0) and modelling only what it needs: ``solve``
:mod:`impact.sweep`    grids of scenes -> ``xarray.Dataset`` -> the store, optionally on Dask
:mod:`impact.bench`    the work-precision benchmark (its honest baseline: :mod:`impact.bench_baseline`)
:mod:`impact.cli`      the ``impact`` command (all of its argument parsing)
=====================  =========================================================================

Notes and the misprint table: ``docs/impact_model.md``; speed: ``docs/impact_speed.md``;
bibliography: ``docs/references.md``.
"""

from __future__ import annotations

from afmpipe.core import __version__

#: public name -> the module that defines it (imported on first use: ``impact --help`` and
#: ``import impact`` pay for neither numpy nor scipy)
_API = {
    "Scene": "scene",
    "Result": "scene",
    "solve": "scene",
    "plan": "scene",
    "simulate": "chain",
    "simulate_batch": "chain",
    "OUTCOMES": "chain",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    """Import the API lazily."""
    if name in _API:
        import importlib

        return getattr(importlib.import_module(f".{_API[name]}", __name__), name)
    raise AttributeError(f"module 'impact' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
