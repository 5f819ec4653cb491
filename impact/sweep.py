"""Parameter sweeps of the impact model -> ``xarray.Dataset``, optionally on Dask.

:func:`sweep` takes a base :class:`impact.scene.Scene` and one or more axes (``v0=[...]``,
``delta=[...]``, ``liquid=["M5", "M50"]``, or any other Scene field or liquid property), forms their
full grid, and solves it in blocks of a few thousand impacts with :func:`impact.chain.simulate_batch`
(or, with ``method="RK45"`` etc., the per-impact reference path). Parameters of a block are made from
its flat indices only when the block runs, so memory stays bounded by the block size plus the
outputs (about 100 bytes per impact). With ``scheduler`` the blocks are tasks on a
:class:`dask.distributed` cluster (``"local:N"``: a LocalCluster of N single-threaded workers, or a
scheduler address); the calling process gathers the blocks in order and is the only writer.

The Dataset has the swept parameters as coordinates (in the order given), the variables ``v1, v2, v3,
de_wet, de_wet_paper, de_dissipated, de_budget, e_wet, stokes, outcome`` (plus ``e0``, ``closure``,
``nfev``, ``h3``, ``ca3``), units in ``attrs``, and ``solver``, ``rtol``, ``atol``, the base scene and its
model options in the Dataset's attributes. ``outcome`` is an int8 code with CF
``flag_values``/``flag_meanings`` (:data:`impact.chain.OUTCOMES`). :func:`write_sweep` stores it as
``/impact/<name>`` (:func:`afmpipe.core.store.write_group`, with provenance). :func:`sweep_to_store`
(what ``impact sweep`` runs) writes each block into the store as it finishes
(:func:`afmpipe.core.store.stream_group`), atomically: the memory of a sweep is that of one block,
whatever the grid's size.

A grid point whose scene is invalid (a parameter out of its range, :mod:`impact.ranges`) or whose
solve fails or hits a bound is reported, not raised: its outcome says which, and the attribute
``failures`` lists the first :data:`MAX_REPORTED` of them with their coordinates and reason (and
``outcome_counts`` counts every outcome); the other points are solved. ``ca_beyond_range`` counts the
impacts whose stage III starts beyond the rupture correlation's range (``ca3 > ca_max``).

:func:`collapse_fit` fits the paper's Fig. 5 collapse ``dE_wet/E0 = a St^-2 + b St^-1 + c``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import xarray as xr

from afmpipe.core.cluster import dask_client
from afmpipe.core.console import progress_counter
from afmpipe.core.errors import AfmpipeError
from afmpipe.core.materials import Liquid

from . import budget
from . import forces as fl
from .chain import OUTCOMES, simulate_batch
from .model import IMPACT_KEYS, MAX_STEPS
from .scene import LIQUID_OVERRIDES, UNITS, Scene

__all__ = [
    "sweep",
    "write_sweep",
    "sweep_to_store",
    "collapse_fit",
    "solve_block",
    "grid_parameters",
    "scene_with",
    "parse_values",
    "DEFAULT_CHUNK",
    "MAX_REPORTED",
    "OUTPUT_UNITS",
    "AXIS_UNITS",
]

#: Output variables and their units.
OUTPUT_UNITS: dict[str, str] = {
    "v1": "m/s",
    "v2": "m/s",
    "v3": "m/s",
    "de_wet": "J",
    "de_wet_paper": "J",
    "de_dissipated": "J",
    "de_budget": "J",
    "e_wet": "1",
    "stokes": "1",
    "outcome": "1",
    "e0": "J",
    "closure": "J",
    "nfev": "1",
    "h3": "m",
    "ca3": "1",
}
_LONG_NAMES = {
    "v1": "velocity at the wall, end of stage I (up positive)",
    "v2": "velocity after the dry bounce, stage II",
    "v3": "velocity at bridge rupture, end of stage III",
    "de_wet": "wet energy loss, total minus dry: m/2 (v0^2 - v3^2 - v1^2 + v2^2)",
    "de_wet_paper": "the paper's printed formula m/2 (v0^2 - v3^2 - v2^2 + v1^2)",
    "de_dissipated": "work taken by the non-conservative forces",
    "de_budget": "energy-budget model, paper Eqs. 6-8",
    "e_wet": "wet coefficient of restitution |v3|/|v0|",
    "stokes": "Stokes number rho_s d |v0| / (9 mu)",
    "outcome": "outcome code",
    "e0": "initial kinetic energy m v0^2 / 2",
    "closure": "energy closure residual |dKE - sum of works|, summed over stages",
    "nfev": "right-hand-side evaluations",
    "h3": "gap at the end of stage III: where the bridge ruptured, or the apex of a capture",
    "ca3": "capillary number mu v2 / gamma at the start of stage III (the largest of the stage)",
}
#: Units of the axes a sweep knows: every parameter of a scene (:data:`impact.scene.UNITS`).
AXIS_UNITS: dict[str, str] = dict(UNITS)
_SCENE_FIELDS = {f.name for f in dataclasses.fields(Scene)}
DEFAULT_CHUNK = 4096
#: The netCDF chunk cache per variable [bytes] while a streaming sweep writes, at most (netCDF-C's
#: default: 64 MB, which keeps what is written).
STREAM_CHUNK_CACHE = 1 << 20
#: Slabs of the store's chunks that the cache of a streamed variable holds (:func:`_chunk_cache`).
CACHED_SLABS = 16
#: How many impacts that are not physical (invalid, failed, at a bound) a sweep lists by name.
MAX_REPORTED = 20


def _base_scene(base: Scene | Mapping[str, Any] | None) -> Scene:
    if base is None:
        return Scene()
    if isinstance(base, Scene):
        return base
    return Scene.make(**dict(base))


def scene_with(base: Scene, values: Mapping[str, Any]) -> Scene:
    """``base`` with some Scene fields, the liquid (name or :class:`Liquid`) or liquid properties changed."""
    changes = {k: v for k, v in values.items() if k in _SCENE_FIELDS and k != "liquid"}
    liq = base.liquid
    if "liquid" in values:
        liq = Scene.make(values["liquid"]).liquid if isinstance(values["liquid"], str) else values["liquid"]
    over = {LIQUID_OVERRIDES[k]: float(v) for k, v in values.items() if k in LIQUID_OVERRIDES}
    if over:
        liq = liq.with_values(source="sweep", **over)
    if "particle" in changes and isinstance(changes["particle"], str):
        changes["particle"] = Scene.make(particle=changes["particle"]).particle
    return dataclasses.replace(base, liquid=liq, **changes)


# axes that map one-to-one onto an impact parameter of a scene (everything else rebuilds the scene)
_DIRECT = {"v0", "delta", "e_dry", "h_r", "beta1", "theta1", "beta3", "theta3", "g"}


def _check_axes(axes: Mapping[str, Sequence[Any]]) -> dict[str, np.ndarray]:
    known = _SCENE_FIELDS | set(LIQUID_OVERRIDES)
    out = {}
    for name, vals in axes.items():
        if name not in known:
            raise AfmpipeError(f"cannot sweep {name!r}", hint=f"sweep one of {', '.join(sorted(known))}")
        arr = np.asarray(list(vals) if not isinstance(vals, np.ndarray) else vals)
        if arr.ndim != 1 or arr.size == 0:
            raise AfmpipeError(f"axis {name!r} needs a non-empty list of values")
        if isinstance(arr.flat[0], Liquid):
            arr = np.asarray([v.name for v in arr])
        out[name] = arr
    if not out:
        raise AfmpipeError("a sweep needs at least one axis", hint="e.g. sweep(scene, v0=[0.5, 1, 2])")
    return out


class _Grid:
    """The full grid of a sweep: block parameters made on demand from flat indices."""

    def __init__(self, base: Scene, axes: Mapping[str, np.ndarray]) -> None:
        self.base = base
        self.axes = dict(axes)
        self.names = list(self.axes)
        self.shape = tuple(len(v) for v in self.axes.values())
        self.size = int(np.prod(self.shape))
        self.structural = [k for k in self.names if k not in _DIRECT]
        # one scene per combination of the structural axes (liquids, diameters...): usually few; a
        # combination that makes no valid scene is kept with the reason (its impacts fail with it)
        self.scenes: dict[tuple[int, ...], Scene | str] = {}
        for combo in itertools.product(*(range(len(self.axes[k])) for k in self.structural)):
            vals = {k: _py(self.axes[k][i]) for k, i in zip(self.structural, combo, strict=True)}
            try:
                self.scenes[combo] = scene_with(base, vals)
            except AfmpipeError as exc:
                self.scenes[combo] = exc.one_line()

    def block(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """Impact parameters (:data:`IMPACT_KEYS`), ``d_rup`` and ``invalid`` (the reason a point's
        scene is invalid, ``""`` for the others) of flat indices ``[start, stop)``."""
        flat = np.arange(start, stop)
        sub = np.unravel_index(flat, self.shape)
        pos = dict(zip(self.names, sub, strict=True))
        n = flat.size
        out = {k: np.full(n, np.nan) for k in (*IMPACT_KEYS, "d_rup")}
        out["invalid"] = np.full(n, "", dtype=object)
        film = np.zeros(n, dtype=bool)
        if self.structural:
            codes = np.ravel_multi_index([pos[k] for k in self.structural], [self.shape[self.names.index(k)]
                                         for k in self.structural])  # fmt: skip
        else:
            codes = np.zeros(n, dtype=int)
        for combo, scene in self.scenes.items():
            code = (
                np.ravel_multi_index(combo, [self.shape[self.names.index(k)] for k in self.structural])
                if self.structural
                else 0
            )
            sel = codes == code
            if not sel.any():
                continue
            if isinstance(scene, str):
                out["invalid"][sel] = scene
                continue
            p = scene.params()
            for k in IMPACT_KEYS:
                out[k][sel] = p[k]
            out["d_rup"][sel] = budget.budget_rupture_distance(scene.d, scene.d_rup)
            film[sel] = scene.V_b is None and scene.V_b_model == "film"
        for k in self.names:
            if k in _DIRECT:
                vals = self.axes[k].astype(float)[pos[k]]
                out[k] = -np.abs(vals) if k == "v0" else vals
        # a film-dependent bridge volume follows the swept film thickness
        out["V_b"][film] = fl.bridge_volume(2.0 * out["r"][film], out["delta"][film], "film")
        return out

    def coords(self) -> dict[str, xr.DataArray]:
        out = {}
        for k, v in self.axes.items():
            attrs = {"units": AXIS_UNITS.get(k, "1")} if AXIS_UNITS.get(k, "1") else {}
            if k == "v0":
                attrs["long_name"] = "impact speed at first touch of the film (magnitude)"
                v = np.abs(v.astype(float))
            out[k] = xr.DataArray(v if v.dtype.kind in "fiu" else v.astype(str), dims=k, attrs=attrs)
        return out


def grid_parameters(
    axes: Mapping[str, Sequence[Any]], base: Scene | Mapping[str, Any] | None = None
) -> dict[str, np.ndarray]:
    """The impact parameters (:data:`impact.model.IMPACT_KEYS`) and ``d_rup`` of every point of the
    full grid of ``axes`` around ``base``, flat, in the order :func:`sweep` solves them."""
    grid = _Grid(_base_scene(base), _check_axes(axes))
    return grid.block(0, grid.size)


def _py(x):
    return x.item() if isinstance(x, np.generic) else x


def solve_block(
    params: Mapping[str, np.ndarray], *, method: str = "batch", rtol: float = 1e-8, **kwargs: Any
) -> dict[str, np.ndarray]:
    """Solve one block of impacts and return the sweep's output variables (1-d arrays) and ``message``
    (the reason of each impact that is not physical, ``""`` for the others).

    ``params`` holds :data:`impact.model.IMPACT_KEYS`, ``d_rup`` and optionally ``invalid`` (the reason
    a point's scene is invalid: it fails with it). This is the task a Dask worker runs.
    """
    res = simulate_batch({k: params[k] for k in IMPACT_KEYS}, method=method, rtol=rtol, **kwargs)
    message = res.message.copy()
    invalid = np.asarray(params.get("invalid", np.full(message.size, "", dtype=object)), dtype=object)
    bad = invalid != ""
    message[bad] = ["invalid scene: " + text for text in invalid[bad]]
    d = 2.0 * params["r"]
    return {
        "v1": res.v1,
        "v2": res.v2,
        "v3": res.v3,
        "de_wet": res.de_wet,
        "de_wet_paper": res.de_wet_paper,
        "de_dissipated": res.de_dissipated,
        "de_budget": budget.budget_loss(
            params["mu"],
            params["rho_f"],
            params["rho_s"],
            d,
            params["v0"],
            params["delta"],
            params["h_r"],
            params["d_rup"],
        ),  # fmt: skip
        "e_wet": res.e_wet,
        "stokes": fl.stokes_number(d, params["rho_s"], params["v0"], params["mu"]),
        "outcome": res.outcome_code.astype(np.int8),
        "e0": res.e0,
        "closure": res.closure,
        "nfev": res.nfev.astype(np.int64),
        "h3": res.h3,
        "ca3": res.ca3,
        "message": message,
    }


def sweep(
    base: Scene | Mapping[str, Any] | None = None,
    *,
    method: str = "batch",
    rtol: float = 1e-8,
    chunk: int = DEFAULT_CHUNK,
    scheduler: str | Any | None = None,
    progress: bool | None = None,
    max_steps: int = MAX_STEPS,
    terms: Iterable[str] | None = None,
    staging: str | os.PathLike[str] | None = None,
    **axes: Sequence[Any],
) -> xr.Dataset:
    """Solve the full grid of ``axes`` around ``base`` and return it as a Dataset.

    Parameters
    ----------
    base
        The base scene (a :class:`Scene`, or keyword arguments of :meth:`Scene.make`; default: the
        paper's case).
    method
        ``"batch"`` (the fast integrator) or any backend name (per-impact reference path).
    rtol
        Relative tolerance of the integrator (``atol`` is ``1e-3 rtol`` times the state scales).
    chunk
        Impacts per block (and per Dask task).
    scheduler
        ``None`` (serial, in process), ``"local:N"``, a scheduler address, or a ``distributed.Client``.
    progress
        Progress bar (default: when stderr is a terminal).
    max_steps, terms
        As :func:`impact.chain.simulate`.
    staging
        A folder: each block is written there (one netCDF file per block) as it finishes, and the
        Dataset returned reads them lazily (dask-backed, chunked by block), so that memory stays flat
        whatever the grid's size; the caller removes the folder once the Dataset is written and
        closed (:func:`sweep_to_store` does all of it). ``None``: the outputs are held in memory.
    **axes
        Name -> values: ``v0`` [m/s] (magnitude), ``delta`` [m], ``liquid`` (names), any other field of
        :class:`Scene` (``e_dry``, ``h_r``, ``d``, ``beta1`` [rad]...) or liquid property (``rho_f``,
        ``gamma``, ``mu``).
    """
    base = _base_scene(base)
    grid = _Grid(base, _check_axes(axes))
    chunk = max(1, int(chunk))
    kw = {
        "method": method,
        "rtol": rtol,
        "max_steps": max_steps,
        "terms": None if terms is None else tuple(terms),
    }
    t0 = time.perf_counter()
    sink = None if staging is None else _Staging(staging, grid.size)
    if sink is not None:
        _OPEN_STAGING[str(staging)] = sink
    out, failures, tally = _solve_grid(grid, chunk, kw, scheduler, progress, sink, base.ca_max)
    seconds = time.perf_counter() - t0
    ds = _to_dataset(grid, out if sink is None else sink.arrays(chunk), chunk if sink is not None else None)
    ds.attrs.update(_report(grid, failures, base, tally))
    ds.attrs.update(_sweep_attrs(grid, base, method, rtol, chunk, scheduler))
    ds.attrs["seconds"] = seconds
    return ds


def _sweep_attrs(grid: _Grid, base: Scene, method: str, rtol: float, chunk: int, scheduler) -> dict[str, Any]:
    """The attributes of a sweep known before it runs: the solver, its tolerance, the blocks, the base
    scene and the axes."""
    return {
        "title": "impact sweep",
        "solver": method,
        "rtol": float(rtol),
        "atol": "1e-3 * rtol * state scales (length, speed, energy) per impact",
        "chunk": chunk,
        "n_impacts": grid.size,
        "scheduler": "serial" if scheduler is None else str(scheduler),
        "base_scene": _scene_record(base),
        "axes": list(grid.names),
    }


#: Staging folder -> its blocks, open until :func:`sweep_to_store` has written and closes them.
_OPEN_STAGING: dict[str, Any] = {}


class _Staging:
    """The blocks of a streaming sweep, written as they finish into one netCDF file in a staging folder
    (flat dim ``impact`` of the grid's size; a block from Dask may arrive out of order: it is written at
    its place), opened for each block: memory does not grow with the number of blocks."""

    def __init__(self, directory: str | os.PathLike[str], size: int = 0) -> None:
        from pathlib import Path

        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=False)
        self.path = self.dir / "blocks.nc"
        self.created = False
        self.opened = None
        self.size = int(size)

    def put(self, a: int, res: Mapping[str, np.ndarray]) -> None:
        """Write one finished block (its flat outputs from impact ``a`` on). The file is opened and
        closed for each block: netCDF/HDF5 keep what an open file was given until it is closed."""
        import netCDF4

        mode = "a" if self.created else "w"
        with netCDF4.Dataset(self.path, mode, format="NETCDF4") as nc:
            if not self.created:
                nc.set_fill_off()
                nc.createDimension("impact", self.size)
                n = max(len(next(iter(res.values()))), 1)
                for k, v in res.items():
                    nc.createVariable(k, np.asarray(v).dtype, ("impact",), chunksizes=(n,))
                self.created = True
            for k, v in res.items():
                nc.variables[k][a : a + len(v)] = np.asarray(v)

    def arrays(self, chunk: int) -> dict[str, Any]:
        """The flat outputs, read lazily: dask arrays over the staging file, ``chunk`` impacts a chunk."""
        self.opened = xr.open_dataset(self.path, engine="netcdf4", chunks={"impact": chunk},
                                      mask_and_scale=False)  # fmt: skip
        return {k: self.opened[k].data for k in OUTPUT_UNITS}

    def close(self) -> None:
        if self.opened is not None:
            self.opened.close()


def _solve_grid(grid: _Grid, chunk: int, kw: Mapping[str, Any], scheduler, progress, sink=None,
                ca_max: float = math.inf):  # fmt: skip
    """Every block of the grid, serially or on Dask, gathered in place into flat output arrays (or, with
    ``sink``, written there block by block: ``sink.put(start, outputs)``); the first :data:`MAX_REPORTED`
    impacts that are not physical, ``(flat index, message, outcome code)``; and the tally of the outcomes
    and of ``ca3 > ca_max``."""
    bounds = [(i, min(i + chunk, grid.size)) for i in range(0, grid.size, chunk)]
    out = None
    if sink is None:
        out = {k: np.empty(grid.size, dtype=_output_dtype(k)) for k in OUTPUT_UNITS}
    failures: list[tuple[int, str, int]] = []
    tally = {"outcome": np.zeros(len(OUTCOMES), dtype=np.int64), "ca_beyond": 0}
    bar = progress_counter(progress, grid.size, unit="impact")
    if scheduler is None:
        blocks = (((a, b), solve_block(grid.block(a, b), **kw)) for a, b in bounds)
    else:
        blocks = _dask_blocks(grid, bounds, kw, scheduler)
    for (a, b), res in blocks:
        message = res.pop("message")
        for i in np.nonzero(message != "")[0][: max(MAX_REPORTED - len(failures), 0)]:
            failures.append((a + int(i), str(message[i]), int(res["outcome"][i])))
        tally["outcome"] += np.bincount(res["outcome"].astype(np.int64), minlength=len(OUTCOMES))
        tally["ca_beyond"] += int(np.sum(res["ca3"] > ca_max))
        if sink is None:
            for k, v in res.items():
                out[k][a:b] = v
        else:
            sink.put(a, res)
        bar(b - a)
    bar(None)
    failures.sort()
    return out, failures[:MAX_REPORTED], tally


def _report(grid: _Grid, failures: list[tuple[int, str, int]], base: Scene,
            tally: Mapping[str, Any]) -> dict[str, Any]:  # fmt: skip
    """The sweep's account of its impacts: the count of each outcome, the first impacts that are not
    physical (coordinates, outcome, reason; a JSON list, which a netCDF attribute can hold), the count
    beyond the rupture correlation's range, and the base scene's model options."""
    listed = []
    for i, msg, code in failures:
        at = np.unravel_index(i, grid.shape)
        coords = {k: _py(grid.axes[k][j]) for k, j in zip(grid.names, at, strict=True)}
        listed.append({"at": coords, "outcome": OUTCOMES[code], "message": msg})
    counts = tally["outcome"]
    return {
        "outcome_counts": {OUTCOMES[c]: int(n) for c, n in enumerate(counts) if n},
        "failures": json.dumps(listed),
        "ca_beyond_range": int(tally["ca_beyond"]),
        "model_options": base.options,
    }


def _solve_range(grid: _Grid, start: int, stop: int, **kw: Any) -> dict[str, np.ndarray]:
    """:func:`solve_block` of the grid's flat range ``[start, stop)`` (a Dask worker's task)."""
    return solve_block(grid.block(start, stop), **kw)


def _dask_blocks(
    grid: _Grid, bounds, kw: Mapping[str, Any], scheduler
) -> Iterator[tuple[tuple[int, int], Any]]:
    """The blocks solved as tasks on a Dask cluster, yielded as they complete.

    A bounded window of blocks is in flight (three per worker): a block's inputs are made only when it
    is submitted, so memory stays bounded by the window; the caller is the only writer.
    """
    with dask_client(scheduler) as client:
        from distributed import as_completed

        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        window = max(2, 3 * n_workers)
        todo = iter(bounds)
        futures = {}

        # the grid goes to every worker once; a task is its flat range (a block's parameters are made
        # on the worker: the client neither sends nor keeps 18 parameter arrays per block)
        grid_f = client.scatter(grid, broadcast=True)

        def submit_next() -> None:
            nxt = next(todo, None)
            if nxt is not None:
                fut = client.submit(_solve_range, grid_f, *nxt, pure=False, **kw)
                futures[fut] = nxt

        for _ in range(window):
            submit_next()
        pending = as_completed(list(futures))
        for fut in pending:
            a, b = futures.pop(fut)
            yield (a, b), fut.result()
            fut.release()
            before = set(futures)
            submit_next()
            for new in set(futures) - before:
                pending.add(new)


def _output_dtype(name: str) -> np.dtype:
    """The dtype of an output variable: ``outcome`` int8, ``nfev`` int64, the others float64."""
    return np.dtype(np.int8 if name == "outcome" else np.int64 if name == "nfev" else float)


def _placeholders(grid: _Grid) -> dict[str, np.ndarray]:
    """Read-only arrays of the outputs' full shapes and dtypes that take no memory (zero strides): the
    variables of a streamed group before its blocks arrive."""
    return {k: np.broadcast_to(np.zeros((), dtype=_output_dtype(k)), (grid.size,)) for k in OUTPUT_UNITS}


def _slab_rows(grid: _Grid, chunk: int) -> int:
    """Rows of the first axis in a slab of about ``chunk`` impacts (at least one): a streamed sweep's
    netCDF chunks."""
    return max(1, min(grid.shape[0], chunk // max(1, int(np.prod(grid.shape[1:])))))


def _to_dataset(grid: _Grid, out: Mapping[str, Any], chunk: int | None = None) -> xr.Dataset:
    """The flat outputs on the grid's dimensions, with units, long names and the outcome flags.

    With ``chunk`` (a streaming sweep's), the netCDF chunks of each variable are whole slabs of the first
    axis of about ``chunk`` impacts (:func:`_slab_rows`), and dask arrays (a staging sweep's) are
    chunked so: each chunk is written once, whole (a netCDF chunk written in pieces is read,
    decompressed and rewritten for every piece)."""
    data = {}
    rows = None if chunk is None else _slab_rows(grid, chunk)
    for k, arr in out.items():
        arr = arr.reshape(grid.shape)
        if rows is not None and hasattr(arr, "rechunk"):
            arr = arr.rechunk((rows, *grid.shape[1:]))
        attrs = {"units": OUTPUT_UNITS[k], "long_name": _LONG_NAMES[k]}
        if k == "outcome":
            attrs = {"long_name": _LONG_NAMES[k], "flag_values": np.arange(len(OUTCOMES), dtype=np.int8),
                     "flag_meanings": " ".join(OUTCOMES)}  # fmt: skip
        data[k] = xr.Variable(grid.names, arr, attrs)  # numpy, dask (staging) or placeholders (stream)
        if rows is not None:
            data[k].encoding["chunksizes"] = (rows, *grid.shape[1:])
    return xr.Dataset(data, coords=grid.coords())


def _scene_record(scene: Scene) -> dict[str, Any]:
    """A JSON-ready description of a scene: material names and the impact parameters (SI)."""
    rec: dict[str, Any] = {
        "liquid": getattr(scene.liquid, "name", str(scene.liquid)),
        "particle": getattr(scene.particle, "name", str(scene.particle)),
        "bridge_geometry": scene.bridge_geometry,
        "d": scene.d,
        "d_rup": float(budget.budget_rupture_distance(scene.d, scene.d_rup)),
        **scene.options,
    }
    rec.update(scene.params())
    return rec


def write_sweep(
    path: str | os.PathLike[str], name: str, ds: xr.Dataset, *, parameters: Mapping[str, Any] | None = None,
    overwrite: bool = False,
) -> str:
    """Write a sweep to the store as ``/impact/<name>`` (atomic, locked, with provenance). A dask-backed
    Dataset (a streaming sweep's) is written chunk by chunk. ``overwrite``: replace a file that is not
    an afmpipe store (kept as a backup first, :func:`afmpipe.core.store.write_groups`).

    Returns the group path.
    """
    from afmpipe.core.store import impact_group, write_group

    group = impact_group(name)
    write_group(path, group, ds, parameters=_store_parameters(ds, parameters), overwrite=overwrite)
    return group


def _store_parameters(ds: xr.Dataset, parameters: Mapping[str, Any] | None) -> dict[str, Any]:
    """The provenance parameters of a sweep's group: solver, tolerance, axes, base scene, options."""
    params = {
        "solver": ds.attrs.get("solver"),
        "rtol": ds.attrs.get("rtol"),
        "axes": {k: np.asarray(ds[k].values).tolist() for k in ds.attrs.get("axes", list(ds.dims))},
        "base_scene": ds.attrs.get("base_scene"),
        "model_options": ds.attrs.get("model_options"),
    }
    params.update(parameters or {})
    return params


def sweep_to_store(
    path: str | os.PathLike[str],
    name: str,
    base: Scene | Mapping[str, Any] | None = None,
    *,
    parameters: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    method: str = "batch",
    rtol: float = 1e-8,
    chunk: int = DEFAULT_CHUNK,
    scheduler: str | Any | None = None,
    progress: bool | None = None,
    max_steps: int = MAX_STEPS,
    terms: Iterable[str] | None = None,
    **axes: Sequence[Any],
) -> xr.Dataset:
    """:func:`sweep` streamed into the store as ``/impact/<name>``: flat memory for any grid size.

    On a netCDF store (:func:`afmpipe.core.store.stream_group`) the lock is taken and the store is
    checked first (a file that is not an afmpipe store is refused before any work, unless
    ``overwrite``); every block is written into the temporary copy of the store as it finishes (in
    the calling process, the only writer, blocks from Dask included), and the copy is renamed over the
    store once the last block is in. A sweep that fails or is killed leaves the previous store as it
    was. No output array of the grid's size is ever held: memory is that of one block (and of the other
    groups of the store, carried over). On a zarr store the blocks go to a staging file, then one
    store write (:func:`write_sweep`).

    Parameters
    ----------
    path, name
        The store and the sweep's name.
    base, method, rtol, chunk, scheduler, progress, max_steps, terms, axes
        As :func:`sweep`.
    parameters
        More provenance parameters (the command line's, say).
    overwrite
        Replace a file that is not an afmpipe store (kept as a backup first).

    Returns
    -------
    xr.Dataset
        The sweep's coordinates and attributes (outcome counts, failures, seconds...); its values are
        in the store only (:func:`afmpipe.core.store.read_group`).
    """
    from pathlib import Path

    from afmpipe.core import store_zarr
    from afmpipe.core.store import impact_group, stream_group

    kw = {"method": method, "rtol": rtol, "chunk": chunk, "scheduler": scheduler, "progress": progress,
          "max_steps": max_steps, "terms": terms}  # fmt: skip
    if store_zarr.is_zarr_path(Path(path)):
        return _staged_to_store(path, name, base, parameters=parameters, overwrite=overwrite, **kw, **axes)
    base = _base_scene(base)
    grid = _Grid(base, _check_axes(axes))
    chunk = max(1, int(chunk))
    solve_kw = {"method": method, "rtol": rtol, "max_steps": max_steps,
                "terms": None if terms is None else tuple(terms)}  # fmt: skip
    ds = _to_dataset(grid, _placeholders(grid), chunk)
    ds.attrs.update(_sweep_attrs(grid, base, method, rtol, chunk, scheduler))
    ds.attrs["model_options"] = base.options
    with stream_group(path, impact_group(name), ds, streamed=list(OUTPUT_UNITS), overwrite=overwrite,
                      parameters=_store_parameters(ds, parameters),
                      chunk_cache=_chunk_cache(grid, chunk)) as stream:  # fmt: skip
        t0 = time.perf_counter()
        _, failures, tally = _solve_grid(grid, chunk, solve_kw, scheduler, progress, _StreamSink(stream),
                                         base.ca_max)  # fmt: skip
        late = _report(grid, failures, base, tally)
        late["seconds"] = time.perf_counter() - t0
        stream.attrs.update(late)
    ds = ds.drop_vars(list(OUTPUT_UNITS))
    ds.attrs.update(late)
    return ds


def _chunk_cache(grid: _Grid, chunk: int) -> int:
    """The HDF5 chunk cache of each streamed variable [bytes]: :data:`CACHED_SLABS` slabs of 8-byte values
    (at least 64 kB, at most :data:`STREAM_CHUNK_CACHE`). A slab is compressed and written once, when
    it leaves the cache; blocks in flight on Dask leave a few slabs half written at a time."""
    slab = 8 * _slab_rows(grid, chunk) * int(np.prod(grid.shape[1:]))
    return int(min(max(CACHED_SLABS * slab, 1 << 16), STREAM_CHUNK_CACHE))


class _StreamSink:
    """:func:`_solve_grid`'s sink into a store group being streamed: each block's outputs at its place."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream

    def put(self, a: int, res: Mapping[str, np.ndarray]) -> None:
        for k, v in res.items():
            self.stream.write(k, a, v)


def _staged_to_store(
    path: str | os.PathLike[str],
    name: str,
    base: Scene | Mapping[str, Any] | None = None,
    *,
    parameters: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    **kwargs: Any,
) -> xr.Dataset:
    """:func:`sweep_to_store` on a zarr store: each block is written to a staging folder beside the store
    (``.<store>.<name>.staging-<pid>``) as it finishes; then one atomic store write reads them lazily,
    chunk by chunk (:func:`write_sweep`), and the staging folder is removed. A sweep killed before that
    write leaves the previous store as it was (and its staging folder, which holds nothing the store
    needs). Returns the sweep's Dataset as written (its arrays no longer readable: read the store)."""
    import shutil
    from pathlib import Path

    from afmpipe.core.store import check_writable, small_chunk_cache

    path = Path(path)
    check_writable(path, overwrite=overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.parent / f".{path.name}.{name}.staging-{os.getpid()}"
    # netCDF-C's default chunk cache (64 MB a variable) would keep what is written; chunks here are
    # written once
    try:
        with small_chunk_cache(STREAM_CHUNK_CACHE):
            ds = sweep(base, staging=staging, **kwargs)
            import dask

            try:
                # one chunk at a time, in order: with threads, chunks read ahead pile up behind the lock
                with dask.config.set(scheduler="synchronous"):
                    write_sweep(path, name, ds, parameters=parameters, overwrite=overwrite)
            finally:
                ds.close()
    finally:
        sink = _OPEN_STAGING.pop(str(staging), None)
        if sink is not None:
            sink.close()
        shutil.rmtree(staging, ignore_errors=True)
    return ds


def collapse_fit(ds: xr.Dataset, *, rebound_only: bool = True) -> dict[str, Any]:
    """Fit ``dE_wet/E0 = a St^-2 + b St^-1 + c`` over a sweep (paper Fig. 5), least squares.

    Returns ``a, b, c``, their standard errors, ``r2``, ``n`` and the ``x = 1/St``, ``y = dE_wet/E0`` used.
    ``rebound_only`` keeps the impacts that came out (captured ones have dE_wet/E0 near 1 by definition).
    """
    x = 1.0 / np.asarray(ds["stokes"].values, dtype=float).ravel()
    y = (np.asarray(ds["de_wet"].values, float) / np.asarray(ds["e0"].values, float)).ravel()
    keep = np.isfinite(x) & np.isfinite(y)
    if rebound_only:
        keep &= np.asarray(ds["outcome"].values).ravel() == OUTCOMES.index("rebound")
    x, y = x[keep], y[keep]
    A = np.stack([x**2, x, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - A @ coef
    dof = max(x.size - 3, 1)
    s2 = float(resid @ resid) / dof
    try:
        cov = s2 * np.linalg.inv(A.T @ A)
        err = np.sqrt(np.diag(cov))
    except np.linalg.LinAlgError:
        err = np.full(3, math.nan)
    ss_tot = float(((y - y.mean()) ** 2).sum()) if y.size else math.nan
    return {
        "a": float(coef[0]), "b": float(coef[1]), "c": float(coef[2]),
        "a_stderr": float(err[0]), "b_stderr": float(err[1]), "c_stderr": float(err[2]),
        "r2": 1.0 - float(resid @ resid) / ss_tot if ss_tot > 0 else math.nan,
        "n": int(x.size), "x": x, "y": y,
    }  # fmt: skip


def parse_values(text: str, unit: str = "") -> list[Any]:
    """CLI axis values: ``"0.5,1,2"`` (each with an optional unit, ``"0.1 mm,0.5 mm"``),
    ``"lin:START:STOP:NUM"``, ``"log:START:STOP:NUM"`` (SI numbers) or names (``"M5,M50"``)."""
    from afmpipe.core.units import to_si

    text = text.strip()
    kind, _, rest = text.partition(":")
    if kind in ("lin", "log") and rest:
        try:
            a, b, num = rest.split(":")
            a_f, b_f, n_i = float(a), float(b), int(num)
        except ValueError:
            raise AfmpipeError(
                f"cannot read {text!r}", hint="write lin:START:STOP:NUM or log:START:STOP:NUM"
            ) from None
        return list(np.linspace(a_f, b_f, n_i) if kind == "lin" else np.geomspace(a_f, b_f, n_i))
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not unit:
        return items
    return [to_si(s, unit, require_unit=False, error=AfmpipeError) for s in items]
