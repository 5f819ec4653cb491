"""A study: the sessions of one store side by side, and the Kelvin test across them.

Reading (:func:`open_study`, :func:`curves`, :func:`session_names`) never writes; a store of the old
one-session layout is read as one session (:func:`afmpipe.core.store.legacy_session` says so once).

The Kelvin test (:func:`kelvin_test`, :func:`study`): the critical RH fitted per session (as
``afmpipe fit`` does, the ``rh_law`` group) against the Kelvin prediction from each session's RMS
roughness R_q and temperature T, ``RH_c = 100 exp(-k gamma V_m / (R T R_q))`` with ``k = 2`` (a
spherical meniscus, [paper] Eq. 5) and ``k = 1`` (a cylindrical one, the same equation without the
factor 2), each with its interval from the session's temperature range and the roughness's stated
uncertainty; and the fitted saturation force against ``pi gamma d`` (the paper's equal-sphere form)
and ``4 pi gamma R`` (sphere-plate) per probe diameter.

References
----------
See ``docs/references.md``: [paper] Eq. 5 and section 4; [Butt & Kappl 2009].
"""

from __future__ import annotations

import os
import sys
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .core.cf import variable
from .core.errors import StoreError
from .core.store import (
    GROUPS,
    SESSION_PARTS,
    SESSIONS_GROUP,
    _session_prefixes,
    group_paths,
    read_group,
    read_groups,
)

__all__ = ["Study", "StudyResult", "open_study", "curves", "session_names", "kelvin_rh_c", "kelvin_test",
           "study", "DEFAULT_ROUGHNESS_REL_ERR"]


def session_names(store: str | os.PathLike[str]) -> list[str]:
    """The sessions a store holds, sorted (one, named from its curves, for the old layout)."""
    return list(_session_prefixes(store)[1])


@dataclass
class Study:
    """The sessions of a store.

    Attributes
    ----------
    sessions
        The study's index (dim ``session``: probe, sample, roughness, temperature, n curves, rh_c,
        written_utc; :func:`afmpipe.pipeline.session_index_row`). Rebuilt from the sessions' groups for
        a store of the old layout, which has none.
    groups
        Session name -> part (:data:`~afmpipe.core.store.SESSION_PARTS`) -> Dataset, or None where absent.
    study
        The stored Kelvin test across sessions (``/quasi_static/study``), or None.
    """

    sessions: xr.Dataset
    groups: dict[str, dict[str, xr.Dataset | None]] = field(default_factory=dict)
    study: xr.Dataset | None = None

    def __getitem__(self, name: str) -> dict[str, xr.Dataset | None]:
        return self.groups[name]

    @property
    def names(self) -> list[str]:
        """The session names."""
        return list(self.groups)


def _index_from_groups(groups: Mapping[str, Mapping[str, xr.Dataset | None]]) -> xr.Dataset:
    """The sessions index rebuilt from each session's curves and law (a store without the index)."""
    from .core.store import parse_provenance
    from .pipeline import _index_dataset, session_index_row

    rows = []
    for name, g in groups.items():
        attrs = g["curves"].attrs if g.get("curves") is not None else {}
        rows.append(session_index_row(name, parse_provenance(attrs)["parameters"], g.get("curves"),
                                      g.get("rh_law"), str(attrs.get("written_utc", ""))))
    return _index_dataset(rows)


def open_study(store: str | os.PathLike[str], parts: Iterable[str] = SESSION_PARTS) -> Study:
    """The store's sessions index and each session's groups, loaded into memory.

    Parameters
    ----------
    store
        The store.
    parts
        Which parts of each session to load (default: all; the raw ``force_curves`` are the large one).

    Returns
    -------
    Study

    Raises
    ------
    StoreError
        If there is no store at ``store`` or it cannot be read.
    """
    parts = tuple(parts)
    groups = {name: {p: g for p, g in zip(parts, read_groups(store, [GROUPS[p] for p in parts],
                                                             session=name).values(), strict=True)}
              for name in session_names(store)}
    paths = group_paths(store)
    if SESSIONS_GROUP in paths:
        index = read_group(store, SESSIONS_GROUP)
    else:
        need = {n: read_groups(store, [GROUPS["curves"], GROUPS["rh_law"]], session=n) for n in groups}
        index = _index_from_groups({n: {"curves": v[GROUPS["curves"]], "rh_law": v[GROUPS["rh_law"]]}
                                    for n, v in need.items()})
    from .core.store import STUDY_GROUP

    study = read_group(store, STUDY_GROUP) if STUDY_GROUP in paths else None
    return Study(sessions=index, groups=groups, study=study)


def curves(store: str | os.PathLike[str], sessions: Iterable[str] | None = None) -> xr.Dataset:
    """Every session's ``curves`` concatenated along ``curve``, with a ``session`` coordinate.

    Parameters
    ----------
    store
        The store.
    sessions
        The sessions to take (default: all).

    Returns
    -------
    xr.Dataset
        Dim ``curve`` (numbered 0..n-1 across the study); coordinates ``session`` (the session of each
        curve) and ``curve_in_session``; the variables of the sessions' curves (a variable that one
        session lacks is NaN/empty for its curves). The attributes of each session's group are in
        the study's ``sessions`` index and the groups themselves, not here.

    Raises
    ------
    StoreError
        If the store holds no session with curves, or not one of those named.
    """
    names = list(sessions) if sessions is not None else session_names(store)
    parts = []
    for name in names:
        ds = read_groups(store, [GROUPS["curves"]], session=name)[GROUPS["curves"]]
        if ds is None:
            continue
        n = ds.sizes.get("curve", 0)
        ds = ds.drop_vars("curve", errors="ignore").assign_coords(
            session=("curve", np.full(n, name, dtype=object)), curve_in_session=("curve", np.arange(n)))
        ds.attrs = {}
        parts.append(ds)
    if not parts:
        raise StoreError("the store holds no session with curves", path=store,
                         hint="run `afmpipe run SESSION --store PATH` first")
    out = xr.concat(parts, dim="curve", data_vars="all", coords="different", compat="equals", join="outer",
                    combine_attrs="drop_conflicts")  # the variables' CF attributes (units, flags) kept
    return out.assign_coords(curve=np.arange(out.sizes["curve"]))


def _scalar(ds: xr.Dataset | None, name: str) -> float:
    """A scalar variable of a group as a float (NaN when absent)."""
    if ds is None or name not in ds:
        return float("nan")
    return float(np.asarray(ds[name].values).reshape(-1)[0])


def _attr(ds: xr.Dataset | None, name: str, default: Any = None) -> Any:
    return default if ds is None else ds.attrs.get(name, default)


# ------------------------------------------------------------------------- the Kelvin test
#: The relative 1-sigma-like uncertainty of a manifest's RMS roughness taken for the Kelvin interval
#: when none is given: AFM R_q of one sample varies by about 10 % with scan size and tip (an
#: assumption, recorded with the result and changeable with ``roughness_rel_err``).
DEFAULT_ROUGHNESS_REL_ERR = 0.10
#: Percentiles of the session's measured temperatures (usable curves) that bound its Kelvin interval.
TEMPERATURE_PERCENTILES = (5.0, 95.0)
#: The meniscus shapes compared: name -> the factor k of RH_c = 100 exp(-k gamma V_m / (R T R_q)).
MENISCI = {"factor2": 2.0, "no_factor2": 1.0}


def kelvin_rh_c(roughness, temperature, *, factor: float = 2.0, liquid: str = "water",
                properties: str = "iapws"):
    """Kelvin critical RH [percent] of a roughness at a temperature, the liquid's values at that T.

    ``RH_c = 100 exp(-k gamma(T) V_m(T) / (R T R_q))`` ([paper] Eq. 5 with ``r_K = -R_q``): ``k = 2`` for
    a spherical meniscus (the paper's), ``k = 1`` for a cylindrical one. It is
    :func:`~afmpipe.humidity.kelvin.kelvin_critical_rh` at the roughness ``2 R_q / k``.

    Parameters
    ----------
    roughness, temperature
        R_q [m] and T [K], scalars or arrays (broadcast).
    factor
        k.
    liquid, properties
        The liquid (:mod:`afmpipe.core.materials`) and, for water, whose values at T
        (:data:`afmpipe.core.materials.WATER_PROPERTIES`).

    Returns
    -------
    ndarray
        RH_c [percent] (NaN where R_q or T is not finite).

    Examples
    --------
    >>> round(float(kelvin_rh_c(2.98e-9, 293.15, properties="paper")), 1)
    69.6
    >>> round(float(kelvin_rh_c(2.98e-9, 293.15, factor=1.0, properties="paper")), 1)
    83.4
    """
    from .core import materials
    from .humidity.diagnostics import liquid_at
    from .humidity.kelvin import kelvin_critical_rh

    rq, t = np.broadcast_arrays(np.asarray(roughness, float), np.asarray(temperature, float))
    out = np.full(rq.shape, np.nan)
    base = materials.liquid(liquid)
    for i in np.ndindex(rq.shape):
        if np.isfinite(rq[i]) and np.isfinite(t[i]) and rq[i] > 0 and t[i] > 0:
            liq, _ = liquid_at(base, float(t[i]), properties)
            if liq.molar_volume is not None:
                out[i] = kelvin_critical_rh(2.0 * rq[i] / factor, liq.surface_tension, liq.molar_volume,
                                            float(t[i]))
    return out


def _temperature_band(curves: xr.Dataset | None, t_fit: float) -> tuple[float, float]:
    """The session's measured temperature range (percentiles of its usable curves), else the fit's T."""
    if curves is not None and "temperature" in curves:
        t = np.asarray(curves["temperature"].values, float)
        if "usable" in curves:
            t = t[np.asarray(curves["usable"].values, bool)]
        t = t[np.isfinite(t)]
        if t.size:
            lo, hi = np.percentile(t, TEMPERATURE_PERCENTILES)
            return float(min(lo, t_fit)), float(max(hi, t_fit))
    return t_fit, t_fit


def _properties_key(law: xr.Dataset | None) -> str:
    """Whose water values the session's fit took (a key of ``WATER_PROPERTIES``): its recorded setting,
    else the one its ``liquid_properties`` sentence names, else IAPWS."""
    import json

    from .core import materials

    if law is None:
        return "iapws"
    try:
        key = json.loads(law.attrs.get("parameters", "{}")).get("liquid_properties")
    except (TypeError, ValueError):
        key = None
    if key in materials.WATER_PROPERTIES:
        return key
    text = str(law.attrs.get("liquid_properties", ""))
    return next((k for k in materials.WATER_PROPERTIES if f", {k}:" in text), "iapws")


def _overlap(a_lo: float, a_hi: float, b_lo: float, b_hi: float) -> bool:
    return bool(a_lo <= b_hi and b_lo <= a_hi)


def _verdict(row: Mapping[str, float], menisc: str) -> str:
    """Whether the session's fitted critical RH agrees with the Kelvin prediction of a meniscus."""
    lo, hi = row[f"rh_c_kelvin_{menisc}_low"], row[f"rh_c_kelvin_{menisc}_high"]
    if not np.isfinite(lo):
        return "no prediction (no roughness or liquid molar volume)"
    if np.isfinite(row["rh_c_fit"]):
        ok = _overlap(row["rh_c_ci_low"], row["rh_c_ci_high"], lo, hi)
        return "consistent" if ok else ("fit below the prediction" if row["rh_c_ci_high"] < lo
                                        else "fit above the prediction")
    top = row["rh_max_used"]
    if np.isfinite(top) and hi > top:
        return f"no critical RH in the data (up to {top:.1f} %RH): consistent with a prediction above it"
    return "no critical RH fitted although the data reach the prediction"


def _session_row(name: str, index_row: Mapping[str, Any], curves: xr.Dataset | None, law: xr.Dataset | None,
                 rq_err: float) -> dict[str, Any]:
    """The Kelvin test of one session: its fitted critical RH, the two predictions with intervals,
    its saturation force against pi gamma d and 4 pi gamma R."""
    la = {} if law is None else law.attrs
    t_fit = float(la.get("temperature_K", index_row.get("temperature", np.nan)))
    rq = float(_scalar(law, "roughness")) if law is not None and "roughness" in law else \
        float(index_row.get("roughness_rms", np.nan))
    liquid = str(la.get("liquid", index_row.get("liquid") or "water"))
    props = _properties_key(law)
    t_lo, t_hi = _temperature_band(curves, t_fit)
    row: dict[str, Any] = {"session": name, "roughness_rms": rq, "roughness_rms_low": rq * (1 - rq_err),
                           "roughness_rms_high": rq * (1 + rq_err), "temperature": t_fit,
                           "temperature_low": t_lo, "temperature_high": t_hi, "liquid": liquid,
                           "model": str(la.get("model", ""))}
    for key in ("rh_c_fit", "rh_c_ci_low", "rh_c_ci_high"):
        row[key] = _scalar(law, key)
    used = np.asarray(law["used"].values, bool) if law is not None and "used" in law else None
    rh = np.asarray(curves["rh"].values, float) if curves is not None and "rh" in curves else np.array([])
    rh_used = rh[used] if used is not None and used.size == rh.size else rh
    row["rh_max_used"] = float(np.nanmax(rh_used)) if np.isfinite(rh_used).any() else np.nan
    for menisc, k in MENISCI.items():
        kw = {"factor": k, "liquid": liquid, "properties": props}
        row[f"rh_c_kelvin_{menisc}"] = float(kelvin_rh_c(rq, t_fit, **kw))
        # RH_c grows with R_q and with T: the interval's ends are the ends of both ranges
        row[f"rh_c_kelvin_{menisc}_low"] = float(kelvin_rh_c(row["roughness_rms_low"], t_lo, **kw))
        row[f"rh_c_kelvin_{menisc}_high"] = float(kelvin_rh_c(row["roughness_rms_high"], t_hi, **kw))
    for menisc in MENISCI:
        row[f"verdict_{menisc}"] = _verdict(row, menisc)
    d = float(la.get("diameter_m", index_row.get("probe_diameter", np.nan)))
    gamma = float(la.get("surface_tension_N_per_m", np.nan))
    row.update(probe_diameter=d, surface_tension=gamma, f_sat=_scalar(law, "f_sat"),
               f_sat_stderr=_scalar(law, "f_sat_stderr"), f_sat_pi_gamma_d=np.pi * gamma * d,
               f_sat_4_pi_gamma_r=4.0 * np.pi * gamma * (d / 2.0))
    return row


def kelvin_test(study_: Study, *, roughness_rel_err: float = DEFAULT_ROUGHNESS_REL_ERR) -> xr.Dataset:
    """The Kelvin test across the study's sessions (the ``/quasi_static/study`` group).

    Per session: the fitted critical RH and its interval (the session's ``rh_law``, as
    ``afmpipe fit`` wrote it), the Kelvin prediction from its R_q and T for a spherical meniscus
    (factor 2, [paper] Eq. 5) and a cylindrical one (without the factor), each with an interval
    spanning R_q (1 -+ ``roughness_rel_err``) and the session's measured temperature range
    (:data:`TEMPERATURE_PERCENTILES` of its usable curves), a verdict for each (the fit's interval
    overlaps the prediction's, or, without a second regime in the data, whether the prediction lies
    above the highest RH measured); and the fitted F_sat beside ``pi gamma d`` and ``4 pi gamma R``.

    Parameters
    ----------
    study_
        :func:`open_study` (with the ``curves`` and ``rh_law`` parts).
    roughness_rel_err
        The relative uncertainty of each manifest's R_q used for the interval (>= 0, < 1).

    Returns
    -------
    xr.Dataset
        Dim ``session``; units in attrs.

    Raises
    ------
    ValueError
        For a ``roughness_rel_err`` outside [0, 1).
    """
    if not 0.0 <= roughness_rel_err < 1.0:
        raise ValueError(f"roughness_rel_err = {roughness_rel_err} must lie in [0, 1)")
    index = study_.sessions
    names = index["session"].values.astype(str).tolist() if "session" in index else []
    rows = []
    for name in study_.names:
        i = names.index(name) if name in names else None
        irow = {k: _item(index[k].values[i]) for k in index.data_vars} if i is not None else {}
        g = study_[name]
        rows.append(_session_row(name, irow, g.get("curves"), g.get("rh_law"), roughness_rel_err))
    ds = xr.Dataset(coords={"session": ("session", np.array([r["session"] for r in rows], dtype=object))})
    for key in (rows[0] if rows else {}):
        if key == "session":
            continue
        values = [r[key] for r in rows]
        ds[key] = ("session", np.array(values, dtype=object if isinstance(values[0], str) else float))
        var = variable("study", key)  # the store's one table of variables (core/cf.py)
        ds[key].attrs.update({"long_name": var.long_name, "units": var.units} if var else {})
    ds.attrs.update({
        "title": "the Kelvin test across the sessions of the study",
        "kelvin_equation": "RH_c = 100 exp(-k gamma V_m / (R T R_q)); k = 2 spherical meniscus "
                           "(paper Eq. 5), k = 1 cylindrical",
        "roughness_rel_err": float(roughness_rel_err),
        "temperature_percentiles": list(TEMPERATURE_PERCENTILES),
        "interval_rule": "consistent when the fit's interval overlaps the prediction's interval",
    })
    return ds


@dataclass
class StudyResult:
    """What :func:`study` computed and wrote.

    Attributes
    ----------
    table
        The Kelvin test (the ``/quasi_static/study`` group).
    store
        The store.
    html
        The study report (None when not asked for).
    figures
        The PNGs written beside it.
    """

    table: xr.Dataset
    store: Path
    html: Path | None = None
    figures: list[Path] = field(default_factory=list)

    def __str__(self) -> str:
        from .reporting.study import study_text

        return study_text(self.table)


def default_study_dir(store: str | os.PathLike[str]) -> Path:
    """Where a store's study report goes unless told: ``report/study/`` beside the store."""
    return Path(store).resolve().parent / "report" / "study"


def study(
    store: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None = None,
    *,
    roughness_rel_err: float = DEFAULT_ROUGHNESS_REL_ERR,
    write: bool = True,
    report: bool = True,
) -> StudyResult:
    """The Kelvin test across the store's sessions: ``/quasi_static/study`` and the study report.

    Each session's critical RH is the one its ``rh_law`` holds (fitted by ``afmpipe run``/``fit``, as
    for one session); nothing is refitted, so the study agrees with each session's own report.

    Parameters
    ----------
    store
        The store.
    out_dir
        Folder of the study report (default: :func:`default_study_dir`).
    roughness_rel_err
        Relative uncertainty of each session's R_q for the Kelvin interval.
    write
        Write ``/quasi_static/study`` into the store (atomically, other groups untouched).
    report
        Write the study report (``study.html``, ``rhc_vs_roughness.png``, ``fsat_vs_diameter.png``,
        ``study.json``).

    Returns
    -------
    StudyResult

    Raises
    ------
    StoreError
        If the store holds no session.
    """
    from .core.store import STUDY_GROUP, check_writable, provenance, store_lock, write_groups

    store = Path(store)
    st = open_study(store, parts=("curves", "rh_law"))
    if not st.names:
        raise StoreError("the store holds no quasi-static session", path=store,
                         hint="run `afmpipe run SESSION --store PATH` for each session first")
    table = kelvin_test(st, roughness_rel_err=roughness_rel_err)
    if write:
        with store_lock(store):
            check_writable(store)
            written = {n: str(_attr(st[n].get("rh_law"), "written_utc", "")) for n in st.names}
            table.attrs["parameters"] = provenance({"roughness_rel_err": roughness_rel_err,
                                                    "rh_law_written_utc": written})["parameters"]
            write_groups(store, {STUDY_GROUP: table})
    result = StudyResult(table=table, store=store)
    if report:
        from .reporting.study import render_study_report

        out = Path(out_dir) if out_dir is not None else default_study_dir(store)
        result.html, result.figures = render_study_report(table, out, source=str(store))
    return result


class _StudyModule(types.ModuleType):
    """This module, callable: ``afmpipe.study(store, ...)`` is :func:`study`."""

    def __call__(self, *args: Any, **kwargs: Any) -> StudyResult:
        return study(*args, **kwargs)


sys.modules[__name__].__class__ = _StudyModule


def _item(v: Any) -> Any:
    """A numpy scalar as a Python one (strings as they are)."""
    return v.item() if hasattr(v, "item") else v
