"""The store's CF conventions: one table of every stored variable, and :func:`conform` applied at write.

:data:`VARIABLES` holds, for each kind of group (the short names of
:data:`afmpipe.core.store.GROUPS`, and ``"impact"`` for the sweeps under ``/impact``), every variable
with its ``long_name``, ``units`` and, where the CF standard-name table has one, its ``standard_name``
(``relative_humidity``, ``air_temperature``, ``time``), and for a flag its meanings. It is the one
source of the attributes written into the store and of the store-schema page of the documentation.

:func:`conform_store` is called once by the store's writer (:func:`afmpipe.core.store.write_groups`)
on the groups it writes. It makes each group CF-1.10 clean ([CF 1.10] in ``docs/references.md``):

* ``long_name`` and ``units`` on every variable, strings and flags included (``units = "1"``); a
  producer's own, more specific ``long_name`` is kept, units and standard names come from the table;
  a time variable gets its units from its encoding (``nanoseconds since 1970-01-01``), as CF wants;
* flags carry ``flag_values`` + ``flag_meanings`` (booleans: ``0 1``) or ``flag_masks`` (bit fields);
* in ``/quasi_static/curves`` (:data:`LABELLED_GROUPS`) a ``curve`` coordinate labelled
  ``file:index_in_file``, with ``file`` and ``index_in_file`` as coordinates, so
  ``ds.sel(curve="curves/0001.txt:0")``, ``ds.where(ds.file == name, drop=True)`` and
  ``ds.set_xindex("file").sel(file=name)`` work;
* no duplicated variable: ``acquired`` (the readers' name) is dropped from a group that holds the same
  values as ``time`` (the store's name, :data:`DUPLICATES`); readers take ``time`` first;
* the root says ``Conventions = "CF-1.10"`` and appends one line per write to ``history`` (UTC ISO
  time, the software and its version, the command line or "Python API", the groups written).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["CONVENTIONS", "Var", "VARIABLES", "DUPLICATES", "group_kind", "variable", "conform",
           "conform_store", "history_line"]

#: The conventions the store follows (the root's ``Conventions``).
CONVENTIONS = "CF-1.10"


@dataclass(frozen=True)
class Var:
    """One stored variable's CF attributes.

    Attributes
    ----------
    long_name
        What it is (a producer's own ``long_name`` wins: it may say more, e.g. the fitted model).
    units
        UDUNITS/pint unit; ``"1"`` for numbers without dimension, strings and flags; ``""`` for a time
        (its units are in the netCDF encoding).
    standard_name
        The CF standard name, where the table has one.
    flags
        The ``flag_meanings`` of a boolean or 0/1 variable (``"unusable usable"``: false first).
    """

    long_name: str
    units: str = "1"
    standard_name: str | None = None
    flags: str | None = None


def _v(long_name: str, units: str = "1", standard_name: str | None = None, flags: str | None = None) -> Var:
    return Var(long_name, units, standard_name, flags)


# ------------------------------------------------------------------------------ shared by several groups
_RH = _v("relative humidity at acquisition", "percent", "relative_humidity")
_T = _v("air temperature at acquisition", "K", "air_temperature")
_ACQUIRED = _v("acquisition time (UTC)", "", "time")
_PER_CURVE = {  # the per-curve metadata of the force curves, copied to the curves table
    "file": _v("file, relative to the session folder"),
    "index_in_file": _v("index of the curve in its file (0 for single-curve files)"),
    "file_sha256": _v("sha256 of the file"),
    "format": _v("reader that read the file"),
    "length": _v("number of samples of the curve"),
    "raw_unit": _v("unit of deflection_raw"),
    "spring_constant": _v("cantilever spring constant", "N/m"),
    "spring_constant_source": _v("where the spring constant came from (file, manifest)"),
    "sensitivity": _v("deflection sensitivity (InvOLS)", "m/V"),
    "sensitivity_source": _v("where the sensitivity came from (file, manifest)"),
    "grid_i": _v("force-map row (-1: not a map)"),
    "grid_j": _v("force-map column (-1: not a map)"),
    "grid_x": _v("force-map x position", "m"),
    "grid_y": _v("force-map y position", "m"),
    "quality": _v("quality flags (bits of afmpipe.curves.QUALITY_FLAGS)"),
    "rh": _RH,
    "temperature": _T,
    "rh_spread": _v("RH max - min in the window around the curve", "percent"),
    "plateau": _v("RH plateau id (-1: transition or no RH)"),
    "curve": _v("curve label file:index_in_file"),
}

_LAW_PARAMETERS = {  # every model's parameters (afmpipe.humidity.models); "<name>_stderr" derived
    "f0": _v("force at RH 0 of the fitted law", "N"),
    "slope": _v("low-RH growth of the fitted law", "N/percent"),
    "slope_low": _v("slope below the breakpoint", "N/percent"),
    "slope_high": _v("slope above the breakpoint", "N/percent"),
    "rh_c_fit": _v("fitted critical RH", "percent", "relative_humidity"),
    "f_sat": _v("saturation force", "N"),
}

#: group kind -> variable -> :class:`Var`: every variable the store holds.
VARIABLES: Mapping[str, Mapping[str, Var]] = MappingProxyType({
    "curves": MappingProxyType({
        "f_crit": _v("pull-off force F_crit (free baseline minus the deepest attached level)", "N"),
        "f_crit_err": _v("standard uncertainty of f_crit", "N"),
        "deepest_height": _v("piezo height of the deepest attached level", "m"),
        "detach_height": _v("piezo height of the final detachment", "m"),
        "f_last": _v("adhesion just before the last rupture", "N"),
        "noise": _v("noise sigma of the free part of the retract", "N"),
        "snr": _v("signal-to-noise ratio f_crit / noise"),
        "n_events": _v("number of rupture events in the retract"),
        "baseline": _v("free baseline at the deepest level's height", "N"),
        "baseline_slope": _v("slope of the free baseline against piezo height", "N/m"),
        "contact_force": _v("repulsive contact above the baseline", "N"),
        "n_approach": _v("approach samples (0: no approach recorded)"),
        "time": _ACQUIRED,
        "usable": _v("the quality policy admits the curve to the humidity fit", flags="excluded usable"),
        "excluded_reason": _v("why the quality policy leaves the curve out (empty: usable)"),
        **_PER_CURVE,
    }),
    "force_curves": MappingProxyType({
        "piezo_height": _v("piezo height (larger = farther from the sample)", "m"),
        "deflection_raw": _v("raw deflection (unit: raw_unit)", "1"),
        "force": _v("force (positive = repulsive)", "N"),
        "segment": _v("segment of the ramp (padding approach dwell retract)"),
        "time": _v("time since the start of the curve", "s"),
        "acquired": _ACQUIRED,
        "metadata": _v("other header values (JSON)"),
        **_PER_CURVE,
    }),
    "rh_log": MappingProxyType({
        "time": _v("time of the sample (UTC)", "", "time"),
        "rh": _v("relative humidity", "percent", "relative_humidity"),
        "temperature": _v("air temperature", "K", "air_temperature"),
        "valid": _v("the sample is usable (finite, possible)", flags="invalid valid"),
        "source": _v("index of the source file (attrs files)"),
        "plateau": _v("plateau id (-1: transition, gap or invalid)"),
    }),
    "rh_law": MappingProxyType({
        **_LAW_PARAMETERS,
        "rh_c_ci_low": _v("critical RH, bootstrap interval, low", "percent", "relative_humidity"),
        "rh_c_ci_high": _v("critical RH, bootstrap interval, high", "percent", "relative_humidity"),
        "rh_c_kelvin": _v("Kelvin-predicted critical RH, r_K = -roughness (factor 2)", "percent",
                          "relative_humidity"),
        "rh_c_kelvin_no_factor2": _v("Kelvin critical RH without the factor 2", "percent",
                                     "relative_humidity"),
        "roughness": _v("RMS roughness (manifest)", "m"),
        "roughness_effective": _v("roughness whose Kelvin critical RH is rh_c_fit", "m"),
        "f_sat_pi_gamma_d": _v("pi gamma d", "N"),
        "f_sat_geometry": _v("saturation force of the chosen geometry", "N"),
        "aic": _v("Akaike information criterion"),
        "bic": _v("Bayesian information criterion"),
        "eligible": _v("the data support the model", flags="unsupported supported"),
        "model_reason": _v("why the model is or is not supported"),
        "model": _v("chosen model"),
        "model_tried": _v("model fitted"),
        "f_fit": _v("fitted law", "N"),
        "f_fit_ci_low": _v("fitted law, band, low", "N"),
        "f_fit_ci_high": _v("fitted law, band, high", "N"),
        "rh_grid": _v("relative humidity of the law's grid", "percent", "relative_humidity"),
        "used": _v("curve used in the fit", flags="unused used"),
        "sigma": _v("combined uncertainty weighting the curve", "N"),
        "residual": _v("F_crit minus the fitted law", "N"),
        "exclusion": _v("why the curve was left out of the fit (empty: used)"),
        "chisqr": _v("chi-square of the weighted residuals"),
        "redchi": _v("reduced chi-square"),
        "correlation": _v("correlation of the chosen model's parameters"),
        "parameter": _v("parameter of the chosen model"),
        "parameter_2": _v("parameter of the chosen model"),
        "plateau": _v("RH plateau id"),
        "plateau_rh": _v("mean RH of the plateau's curves", "percent", "relative_humidity"),
        "plateau_n": _v("curves on the plateau"),
        "plateau_n_used": _v("curves on the plateau used in the fit"),
        "plateau_f_mean": _v("mean F_crit of the used curves", "N"),
        "plateau_f_sd": _v("standard deviation of F_crit of the used curves", "N"),
        "plateau_f_sem": _v("standard error of the mean F_crit of the used curves", "N"),
    }),
    "rejected": MappingProxyType({
        "file": _v("file that could not be read, relative to the session folder"),
        "kind": _v("kind of error (format, metadata...)"),
        "reason": _v("what is wrong, and what to do"),
    }),
    "warnings": MappingProxyType({
        "message": _v("what is unusual (the input was used as given)"),
        "file": _v("file concerned, relative to the session folder ('' for the run)"),
        "detail": _v("the value concerned ('' for none)"),
    }),
    "sessions": MappingProxyType({  # the study's index (/quasi_static/sessions)
        "session": _v("session name (its group under /quasi_static)"),
        "probe_material": _v("probe material"),
        "probe_diameter": _v("probe (particle) diameter", "m"),
        "sample_material": _v("sample material"),
        "roughness_rms": _v("sample RMS roughness R_q (manifest)", "m"),
        "temperature": _v("session temperature (manifest)", "K", "air_temperature"),
        "liquid": _v("condensing liquid"),
        "n_curves": _v("curves of the session"),
        "n_usable": _v("curves the quality policy admits to the fit"),
        "rh_c_fit": _v("fitted critical RH", "percent", "relative_humidity"),
        "rh_c_ci_low": _v("fitted critical RH, bootstrap interval, low", "percent", "relative_humidity"),
        "rh_c_ci_high": _v("fitted critical RH, bootstrap interval, high", "percent", "relative_humidity"),
        "rh_c_kelvin": _v("Kelvin-predicted critical RH (factor 2)", "percent", "relative_humidity"),
        "model": _v("chosen model of the session's fit"),
        "written_utc": _v("when the session was written (UTC, ISO 8601)"),
    }),
    "study": MappingProxyType({  # the Kelvin test across sessions (/quasi_static/study)
        "session": _v("session name (its group under /quasi_static)"),
        "liquid": _v("condensing liquid"),
        "model": _v("chosen model of the session's fit"),
        "roughness_rms": _v("sample RMS roughness R_q (manifest)", "m"),
        "roughness_rms_low": _v("R_q minus its assumed relative uncertainty", "m"),
        "roughness_rms_high": _v("R_q plus its assumed relative uncertainty", "m"),
        "temperature": _v("temperature of the session's fit", "K", "air_temperature"),
        "temperature_low": _v("measured temperature, 5th percentile (usable curves)", "K", "air_temperature"),
        "temperature_high": _v("measured temperature, 95th percentile (usable curves)", "K",
                               "air_temperature"),
        "rh_c_fit": _v("fitted critical RH (NaN: no second regime in the data)", "percent",
                       "relative_humidity"),
        "rh_c_ci_low": _v("fitted critical RH, interval low", "percent", "relative_humidity"),
        "rh_c_ci_high": _v("fitted critical RH, interval high", "percent", "relative_humidity"),
        "rh_max_used": _v("highest RH among the curves the fit used", "percent", "relative_humidity"),
        "rh_c_kelvin_factor2": _v("Kelvin critical RH, spherical meniscus (factor 2, paper Eq. 5)",
                                  "percent", "relative_humidity"),
        "rh_c_kelvin_factor2_low": _v("Kelvin critical RH (factor 2) at R_q low, T low", "percent",
                                      "relative_humidity"),
        "rh_c_kelvin_factor2_high": _v("Kelvin critical RH (factor 2) at R_q high, T high", "percent",
                                       "relative_humidity"),
        "rh_c_kelvin_no_factor2": _v("Kelvin critical RH, cylindrical meniscus (no factor 2)", "percent",
                                     "relative_humidity"),
        "rh_c_kelvin_no_factor2_low": _v("Kelvin critical RH (no factor 2) at R_q low, T low", "percent",
                                         "relative_humidity"),
        "rh_c_kelvin_no_factor2_high": _v("Kelvin critical RH (no factor 2) at R_q high, T high", "percent",
                                          "relative_humidity"),
        "verdict_factor2": _v("the fit against the factor-2 prediction (consistent, fit below/above...)"),
        "verdict_no_factor2": _v("the fit against the no-factor-2 prediction"),
        "probe_diameter": _v("probe (particle) diameter d", "m"),
        "surface_tension": _v("surface tension gamma of the fit", "N/m"),
        "f_sat": _v("fitted saturation force (NaN: not in the chosen model)", "N"),
        "f_sat_pi_gamma_d": _v("pi gamma d (the paper's equal-sphere form)", "N"),
        "f_sat_4_pi_gamma_r": _v("4 pi gamma R (sphere-plate, complete wetting)", "N"),
    }),
    "impact": MappingProxyType({
        "v1": _v("velocity at the wall, end of stage I (up positive)", "m/s"),
        "v2": _v("velocity after the dry bounce, stage II", "m/s"),
        "v3": _v("velocity at bridge rupture, end of stage III", "m/s"),
        "de_wet": _v("wet energy loss, total minus dry", "J"),
        "de_wet_paper": _v("the paper's printed wet energy loss", "J"),
        "de_dissipated": _v("work taken by the non-conservative forces", "J"),
        "de_budget": _v("energy-budget model, paper Eqs. 6-8", "J"),
        "e_wet": _v("wet coefficient of restitution |v3|/|v0|"),
        "stokes": _v("Stokes number rho_s d |v0| / (9 mu)"),
        "outcome": _v("outcome of the impact"),
        "e0": _v("initial kinetic energy m v0^2 / 2", "J"),
        "closure": _v("energy closure residual", "J"),
        "nfev": _v("right-hand-side evaluations"),
        "h3": _v("gap at the end of stage III", "m"),
        "ca3": _v("capillary number at the start of stage III"),
        # the swept parameters most sweeps use (others keep the sweep's own attributes)
        "v0": _v("impact speed at first touch of the film", "m/s"),
        "delta": _v("film thickness", "m"),
        "liquid": _v("liquid of the film"),
        "d": _v("particle diameter", "m"),
        "h_r": _v("roughness regularising lubrication", "m"),
        "e_dry": _v("dry coefficient of restitution"),
        "mu": _v("viscosity of the liquid", "Pa*s"),
        "gamma": _v("surface tension of the liquid", "N/m"),
        "rho_f": _v("density of the liquid", "kg/m^3"),
        "rho_s": _v("particle density", "kg/m^3"),
    }),
})  # fmt: skip

#: (kept, dropped): in a group holding both with equal values, the second is not stored.
DUPLICATES = (("time", "acquired"),)


def group_kind(path: str) -> str | None:
    """The kind of a group (a key of :data:`VARIABLES`) from its path: its last part for the
    quasi-static groups (``/quasi_static/curves`` or ``/quasi_static/<session>/curves``), ``"impact"``
    under ``/impact``; None for another group.

    >>> group_kind("/quasi_static/curves"), group_kind("/impact/paper"), group_kind("/other")
    ('curves', 'impact', None)
    """
    parts = [p for p in path.split("/") if p]
    if parts and parts[0] == "impact" and len(parts) > 1:
        return "impact"
    if parts and parts[-1] in VARIABLES and parts[-1] != "impact":
        return parts[-1]
    return None


def variable(kind: str, name: str) -> Var | None:
    """The table's entry of variable ``name`` in a group of ``kind`` (a key of :data:`VARIABLES`).

    >>> variable("study", "f_sat_stderr").units
    'N'
    """
    return _table_entry(VARIABLES.get(kind, {}), name)


def _table_entry(table: Mapping[str, Var], name: str) -> Var | None:
    """The table's entry of ``name``; ``X_stderr`` is the standard error of ``X`` (same units)."""
    if name in table:
        return table[name]
    if name.endswith("_stderr") and name[: -len("_stderr")] in table:
        base = table[name[: -len("_stderr")]]
        return Var(f"standard error of {base.long_name}", base.units)
    return None


def _drop_duplicates(ds: xr.Dataset) -> xr.Dataset:
    for keep, drop in DUPLICATES:
        if keep in ds.variables and drop in ds.variables and ds[keep].dims == ds[drop].dims \
                and ds[keep].equals(ds[drop]):
            ds = ds.drop_vars(drop)
    return ds


#: The groups whose ``curve`` is labelled ``file:index_in_file``, with ``file`` and ``index_in_file``
#: as coordinates: the per-curve results users select from. The raw ``force_curves`` keep a plain
#: ``curve`` dimension (the same order): the ingest step reads them back and combines them with newly
#: read files as a ragged array, and the pull-off step takes their per-curve variables as data.
LABELLED_GROUPS = ("curves",)


def _curve_coordinate(ds: xr.Dataset, kind: str | None) -> xr.Dataset:
    """``curve`` labelled ``file:index_in_file``, with ``file`` and ``index_in_file`` as coordinates,
    in the :data:`LABELLED_GROUPS`."""
    import numpy as np

    if kind not in LABELLED_GROUPS or not {"file", "index_in_file"} <= set(ds.variables):
        return ds
    if ds["file"].dims != ("curve",) or ds["index_in_file"].dims != ("curve",):
        return ds
    labels = np.array([f"{f}:{int(i)}" for f, i in zip(ds["file"].values, ds["index_in_file"].values,
                                                         strict=True)], dtype=object)
    ds = ds.set_coords(["file", "index_in_file"])
    return ds.assign_coords(curve=("curve", labels.astype(str)))


def _flag_attrs(var, entry: Var | None) -> None:
    """``flag_values``/``flag_meanings`` on a boolean (or 0/1) flag of the table."""
    import numpy as np

    if entry is not None and entry.flags and "flag_values" not in var.attrs and "flag_masks" not in var.attrs:
        var.attrs["flag_values"] = np.array([0, 1], dtype=np.int8)
        var.attrs["flag_meanings"] = entry.flags


def _raw_units(ds: xr.Dataset) -> str | None:
    """The unit of ``deflection_raw``: the curves' one ``raw_unit`` (None when they differ)."""
    import numpy as np

    if "raw_unit" not in ds.variables:
        return None
    units = {str(u) for u in np.unique(ds["raw_unit"].values)} - {""}
    return units.pop() if len(units) == 1 else ("1" if not units else None)


def _variable_attrs(ds: xr.Dataset, table: Mapping[str, Var]) -> None:
    """long_name, units, standard_name and flag attributes on every variable, in place."""
    for name, var in ds.variables.items():
        entry = _table_entry(table, name)
        attrs = var.attrs
        if entry is not None:
            attrs.setdefault("long_name", entry.long_name)
            if entry.standard_name:
                attrs["standard_name"] = entry.standard_name
        attrs.setdefault("long_name", name.replace("_", " "))
        if var.dtype.kind in "Mm":  # CF: a time's units are its encoding's
            attrs.pop("units", None)
            continue
        if name == "deflection_raw" and "units_variable" in attrs:
            unit = _raw_units(ds)
            if unit is not None:
                attrs["units"] = unit
            continue
        if entry is not None and entry.units:
            attrs.setdefault("units", entry.units)
        elif var.dtype.kind in "OUSb":  # strings and booleans have no dimension
            attrs.setdefault("units", "1")
        _flag_attrs(var, entry)


def conform(ds: xr.Dataset, group: str) -> xr.Dataset:
    """``ds`` (the Dataset of group ``group``) made CF-1.10 clean (see the module's docstring).

    A group whose kind :func:`group_kind` does not know is returned with only the fallbacks applied
    (a ``long_name`` from the name, ``units = "1"`` on strings and booleans).

    Parameters
    ----------
    ds
        The group's Dataset (not changed).
    group
        Its path in the store.

    Returns
    -------
    xr.Dataset
    """
    kind = group_kind(group)
    table = VARIABLES.get(kind, {}) if kind else {}
    ds = _drop_duplicates(ds.copy())
    ds = _curve_coordinate(ds, kind)
    _variable_attrs(ds, table)
    return ds


def history_line(groups: Iterable[str], *, now: datetime | None = None) -> str:
    """One line of the root's ``history``: UTC ISO time, software and version, the step, the groups.

    The step is the command line when the program is ``afmpipe`` or ``impact``, else "Python API".
    """
    from .store import software_version

    now = now or datetime.now(UTC)
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    step = " ".join([prog, *sys.argv[1:]]) if prog in ("afmpipe", "impact") else "Python API"
    return (f"{now.strftime('%Y-%m-%dT%H:%M:%SZ')} afmpipe {software_version()}: {step}: wrote "
            f"{', '.join(sorted(groups))}")


def conform_store(root: xr.Dataset, nodes: dict[str, xr.Dataset], written: Iterable[str]
                  ) -> tuple[xr.Dataset, dict[str, xr.Dataset]]:
    """The store's writer's hook: the ``written`` groups of ``nodes`` conformed (:func:`conform`; the
    groups carried over are left as stored) and the root marked ``Conventions = "CF-1.10"`` with one
    more ``history`` line (:func:`history_line`).

    Parameters
    ----------
    root
        The root Dataset to write (its old ``history`` kept).
    nodes
        Group path -> Dataset of every group to write.
    written
        The paths of the groups this write replaces.

    Returns
    -------
    (root, nodes)
        New objects; the arguments are not changed.
    """
    written = [g for g in written if g in nodes]
    nodes = {g: (conform(ds, g) if g in written else ds) for g, ds in nodes.items()}
    root = root.copy()
    root.attrs["Conventions"] = CONVENTIONS
    old = str(root.attrs.get("history", "")).rstrip("\n")
    root.attrs["history"] = (old + "\n" if old else "") + history_line(written)
    return root, nodes
