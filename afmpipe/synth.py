"""Synthetic sessions with known truth: a forward model of the experiment.

Not a curve painter: the generator runs the experiment.

* **Humidity controller.** The set point steps between about 2 % and 85 % RH; the cell follows each
  step with a first-order lag (time constant ``tau_rh``) plus a small AR(1) fluctuation.
* **RH/T logger.** A Vaisala probe polled by a PC every ``log_interval`` seconds writes serial lines
  ``2026-03-02 10:15:07 RH= 43.0 %RH T= 20.1 'C`` stamped by the PC's clock -- in its own time zone
  and with its own clock offset (clock minus true time). The sensor adds noise and 0.1 % resolution;
  the log has one duplicated line and one gap, as real logs do.
* **AFM.** Curves are taken on each plateau once the cell has settled (and a few while RH moves).
  Each curve is a piezo ramp (:func:`forward_curve`, the one model of a curve, shared with
  :func:`synth_retract_curves`): approach from ``ramp_height`` above the contact point, snap-in,
  contact line to the trigger force, retract along the contact line (slope k_eff = k k_c / (k +
  k_c), the lever and the contact in series) to the pull-off force F_crit, jump-off (with a short
  ringing), free part. F_crit is drawn from the truth law :func:`afmpipe.humidity.physical_law` at
  the cell's true RH, times a log-normal curve-to-curve scatter. The baseline carries a tilt
  (linear in z: optical interference / stray light) and a drift (linear in time over the whole
  ramp, so approach and retract baselines differ), white and low-frequency (random-walk) noise.
  The photodiode signal is in volts (force / (k s)) with an offset, digitised by a 16-bit ADC over
  +-10 V (it saturates at the rails).
* **Defects** (a few per session): several rupture events, a retract that stops before the probe
  detaches, a detector driven into saturation (laser off centre), a file with no retract.

Why k = 40 N/m and s = 50 nm/V: the paper's pull-off forces reach ~2 uN; with a 40 N/m lever (the
stiff end of commercial levers, as a colloidal probe for uN forces needs) that is 50 nm of
deflection, well inside the linear range of the optical lever, and with an inverse optical lever
sensitivity of 50 nm/V (typical of a short stiff lever) 1 V on a +-10 V detector. A soft lever
(0.1-1 N/m) would need microns of deflection and would snap.

The pipeline never reads the truth: it is written beside the session (``truth.json``: the law's
parameters, the Kelvin critical RH and F_sat; ``truth_curves.csv``: one row per curve), never into
the curve files or the manifest.

Everything is deterministic for a seed (one :class:`numpy.random.Generator`, consumed in a fixed
order; files written with fixed formatting). The session's parameters are one
:class:`SessionSpec`; its defaults regenerate ``raw_data/demo_session``.

References
----------
[paper] (the experiment: a 15.52 um SiO2 grain on glass, RH steps, a Vaisala probe, a CSPM5500);
[Butt 2005] (the parts of a force curve, springs in series); [Butt & Kappl 2009] (the law, through
:func:`afmpipe.humidity.physical_law`); see ``docs/references.md``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from datetime import datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple
from zoneinfo import ZoneInfo

import numpy as np

from .core import materials
from .core.capillary import DEFAULT_GEOMETRY
from .core.constants import ZERO_CELSIUS
from .core.units import as_si
from .curves import SEGMENTS
from .humidity import kelvin_critical_rh, physical_law, saturation_force

if TYPE_CHECKING:
    import xarray as xr

__all__ = [
    "Truth",
    "SessionSpec",
    "generate_session",
    "generate_study",
    "STUDY_SESSIONS",
    "CurveTruth",
    "CurveArrays",
    "forward_curve",
    "synth_retract_curves",
    "SynthCurves",
    "retract_dataset",
    "KINDS",
    "DEFAULT_SETPOINTS",
    "DEFAULT_DEFECTS",
    "SESSION_DEFECTS",
    "NARROW_DIP_SAMPLES",
    "QUANTUM_PER_SIGMA",
]

#: RH set points of the demo session [percent]: dense around the Kelvin critical RH (69.6 %).
DEFAULT_SETPOINTS = (2.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 65.0, 70.0, 75.0, 80.0, 85.0)

#: Curve shapes of :func:`synth_retract_curves` (and of :func:`forward_curve`): the demo's shapes,
#: then those seen on other labs' instruments (a tether's sawtooth whose deepest level is not its last,
#: a dip narrower than a block, a well that recovers slowly, a ramp that never reaches the sample with
#: only the lever's ringing on the retract, and an export that prints few decimals).
KINDS = ("clean", "multi", "not_detached", "saturated", "no_free", "smooth",
         "tether", "narrow_dip", "slow_recovery", "no_contact", "quantised")

#: Defective curves of a session, by kind (a session's ``no_retract`` files lose their retract).
DEFAULT_DEFECTS = {"multi": 6, "not_detached": 3, "saturated": 3, "no_retract": 2}
#: The kinds a session may hold besides ``clean`` (the defaults', then the others seen on real
#: instruments; ``SessionSpec(defects={"no_contact": 2})`` adds them).
SESSION_DEFECTS = (*DEFAULT_DEFECTS, "no_contact", "tether", "slow_recovery")

_ADC_BITS = 16
_ADC_RANGE = 10.0  # V, +-

# ---- the shape constants of the forward model (fractions of F_crit or of the contact stiffness)
_RINGING = 0.08  # jump-off ringing amplitude / F_crit
_SNAP_FORCE = 0.1  # snap-in attraction on the approach / F_crit
_SNAP_GAP = (0.5e-9, 1.5e-9)  # m: gap at which the probe snaps in
_SNAP_DECAY = 2e-9  # m: indentation over which the snap-in attraction fades
_NECK_LEVEL = (0.35, 0.6)  # each further rupture step holds this fraction of the previous level
_NECK_STIFFNESS = 0.05  # slope of a stretched neck / the contact stiffness
_SMOOTH_WIDTH = 0.04  # width of a smooth adhesion well / the retract's length
#: m: length of each further rupture step of a session's multi-event curves
_SESSION_NECK_LENGTH = (18e-9, 26e-9)
_TETHER_TEETH = (3, 5)  # rupture events of a tether's sawtooth (numpy's integers: 3 or 4)
_TETHER_DEPTH = (0.5, 0.85)  # depth of the teeth that are neither the deepest nor the last / F_crit
_TETHER_LAST = (0.65, 0.8)  # depth of the last tooth / F_crit: 20-35 % shallower than the deepest
_TETHER_RELEASE = (0.3, 0.6)  # each rupture leaves this fraction of the tooth's depth to the next
_SLOW_TAIL = (0.25, 0.4)  # share of the depth in the slow exponential recovery of a slow_recovery well
_SLOW_DECAY = (0.03, 0.06)  # its decay length / the retract's length
_NO_CONTACT_GAP = 0.05  # a no_contact ramp turns this fraction of ramp_top above the sample (>= 3 nm)
_NO_CONTACT_RINGING = 0.3  # amplitude of the lever's ringing on a no_contact retract / F_crit scale
_NO_CONTACT_PERIOD = 8.0  # its period [samples]
_NO_CONTACT_DECAY = 12.0  # its decay [samples]
#: The adhesive part (zero crossing to jump) of a narrow_dip curve spans this many samples.
NARROW_DIP_SAMPLES = 25
#: The quantum of a quantised export / the white-noise sigma (forces printed to few decimals).
QUANTUM_PER_SIGMA = 1.5


# ------------------------------------------------------------------------ the forward model of a curve
@dataclass(frozen=True)
class CurveTruth:
    """The truth of one force curve: what :func:`forward_curve` runs on (SI units).

    The contact line is ``F = stiffness (z_contact - z)`` (positive = repulsive, z = piezo height,
    larger = farther from the sample); the probe detaches where it reaches ``-f_crit``.
    """

    #: Pull-off force F_crit [N] (the force at the instability, between two samples).
    f_crit: float
    #: Slope of the contact line [N/m] (a session's k_eff = k k_c / (k + k_c)).
    stiffness: float
    #: Trigger force at the turning point of the ramp [N].
    push: float
    #: Ramp top above the contact point [m]: the approach starts there and the retract ends there.
    ramp_top: float
    #: Samples per segment.
    n_samples: int
    #: White-noise sigma [N].
    noise: float
    #: Piezo height of the contact point [m].
    z_contact: float = 0.0
    #: Random-walk (low-frequency) noise std as a fraction of ``noise``.
    lf_fraction: float = 0.3
    #: Baseline change over the ramp (bottom to top), linear in z [N].
    tilt: float = 0.0
    #: Baseline change over the recorded curve, linear in time [N].
    drift: float = 0.0
    #: Shape (:data:`KINDS`, or ``no_retract``: a clean shape whose file loses its retract).
    kind: str = "clean"
    #: Shift of the retract's sample grid [sample steps, -0.5..0.5] (where between two samples the
    #: instability falls).
    shift: float = 0.0
    #: Lower rail of the detector [N] (samples clipped there), None for none.
    rail: float | None = None
    #: Length range of each further rupture step of a ``multi`` curve [m].
    event_length: tuple[float, float] = _SESSION_NECK_LENGTH
    #: Duration of each segment [s].
    ramp_time: float = 0.5
    #: Step the exported force is rounded to [N] (an export with few decimals), None for none.
    quantum: float | None = None

    def __post_init__(self):
        if self.kind not in (*KINDS, "no_retract"):
            raise ValueError(f"unknown curve kind {self.kind!r}; use one of {(*KINDS, 'no_retract')}")


@dataclass(frozen=True)
class CurveArrays:
    """One recorded curve: its samples in time order (approach, then retract) and its truth."""

    #: Piezo height [m].
    z: np.ndarray
    #: Force [N], baseline and noise included.
    force: np.ndarray
    #: Time since the start of the curve [s].
    time: np.ndarray
    #: Segment code per sample (:data:`afmpipe.curves.SEGMENTS`).
    segment: np.ndarray
    #: True number of rupture events (0: never detached, or never in contact).
    n_events: int
    #: Piezo height of the final detachment (the last rupture) [m]; NaN without one.
    z_detach: float
    #: Piezo height of the deepest attached level (where F_crit is) [m]; NaN without one.
    z_deepest: float = float("nan")
    #: Adhesion at the last rupture [N] (= F_crit for one event); NaN without one.
    f_last: float = float("nan")


def _lf_noise(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    """Random-walk noise, each row mean 0 and std 1 (the low-frequency part)."""
    w = np.cumsum(rng.standard_normal((n, m)), axis=1)
    w -= w.mean(1, keepdims=True)
    w /= w.std(1, keepdims=True) + 1e-300
    return w


def _ringing(u: np.ndarray) -> np.ndarray:
    """Jump-off ringing of the released lever: u = samples since the jump (>= 0)."""
    return np.exp(-u / 3.0) * np.cos(0.5 * np.pi * u)


def _approach_force(truth: CurveTruth, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Zero far from the sample; at a small gap the probe snaps in (an attraction that fades over
    the first nanometres of indentation), then the contact line."""
    zc = truth.z_contact
    snap_gap = rng.uniform(*_SNAP_GAP)
    f_snap = _SNAP_FORCE * truth.f_crit
    pen = (zc - z).clip(0)
    contact = truth.stiffness * (zc - z) - f_snap * np.exp(-pen / _SNAP_DECAY)
    return np.where(z <= zc + snap_gap, contact, 0.0)


class _Retract(NamedTuple):
    """The noise-free retract force and where its truth lies."""

    force: np.ndarray
    n_events: int
    z_deepest: float  # m
    z_detach: float  # m
    f_last: float  # N


def _rupture_steps(truth: CurveTruth, zz: np.ndarray, fr: np.ndarray, rng: np.random.Generator):
    """Further rupture events after the main one (``fr`` changed in place): the neck holds a
    shallower level, stretching, over 1-2 steps of ``event_length`` each.

    Returns (their number, the length of all of them [m], the adhesion just before the last [N]).
    """
    level, z_at = rng.uniform(*_NECK_LEVEL) * truth.f_crit, 0.0
    n_extra = int(rng.integers(1, 3))
    last = level
    for e in range(n_extra):
        length = rng.uniform(*truth.event_length)
        sel = (zz > z_at) & (zz <= z_at + length)
        fr[sel] = -level - _NECK_STIFFNESS * truth.stiffness * (zz[sel] - z_at)
        last = level + _NECK_STIFFNESS * truth.stiffness * length
        z_at += length
        if e + 1 < n_extra:
            level *= rng.uniform(*_NECK_LEVEL)
    return n_extra, z_at, last


def _tether_teeth(truth: CurveTruth, z: np.ndarray, dz: float, rng: np.random.Generator) -> _Retract:
    """A tether's sawtooth: the contact line ends in a first rupture at part of F_crit, then each
    tooth stretches (force falling linearly over ``event_length``) from what the last rupture left to
    its own depth and ruptures. The deepest tooth (F_crit) is neither the contact line nor the last
    one, which is 20-35 % shallower; ringing after the last rupture."""
    f, k, zc = truth.f_crit, truth.stiffness, truth.z_contact
    n = int(rng.integers(*_TETHER_TEETH))
    deep = int(rng.integers(1, n - 1))
    depth = rng.uniform(*_TETHER_DEPTH, n)
    depth[deep], depth[-1] = 1.0, rng.uniform(*_TETHER_LAST)
    z_end = zc + depth[0] * f / k
    fr = np.where(z <= z_end, k * (zc - z), 0.0)
    z_deep = z_end
    for i in range(1, n):
        length = rng.uniform(*truth.event_length)
        start = -rng.uniform(*_TETHER_RELEASE) * depth[i - 1] * f
        sel = (z > z_end) & (z <= z_end + length)
        fr[sel] = start + (-depth[i] * f - start) * (z[sel] - z_end) / length
        z_end += length
        if i == deep:
            z_deep = z_end
    free = z > z_end
    fr = fr - np.where(free, _RINGING * f * _ringing(np.where(free, (z - z_end) / dz, 0.0)), 0.0)
    return _Retract(fr, n, z_deep, z_end, float(depth[-1] * f))


def _no_contact_ringing(truth: CurveTruth, m: int, rng: np.random.Generator) -> _Retract:
    """A retract that never touched the sample: the baseline and a burst of the lever's ringing
    (the piezo's turn-around excites it) early in the ramp, with no pull-off to find."""
    i0 = int(rng.integers(int(0.02 * m), max(int(0.1 * m), int(0.02 * m) + 1)))
    u = np.arange(m, dtype=float) - i0
    amp = _NO_CONTACT_RINGING * truth.f_crit
    burst = np.where(u >= 0, -amp * np.exp(-u.clip(0) / _NO_CONTACT_DECAY)
                     * np.sin(2 * np.pi * u / _NO_CONTACT_PERIOD), 0.0)
    return _Retract(burst, 0, np.nan, np.nan, np.nan)


def _well(truth: CurveTruth, zz: np.ndarray, length: float, rng: np.random.Generator) -> np.ndarray:
    """The force past the end of the contact line in a smooth adhesion well (zz > 0): a Gaussian
    recovery, or for ``slow_recovery`` part of the depth in a slow exponential tail."""
    f = truth.f_crit
    w = _SMOOTH_WIDTH * length
    gauss = np.exp(-0.5 * (zz / w) ** 2)
    if truth.kind != "slow_recovery":
        return -f * gauss
    share, decay = rng.uniform(*_SLOW_TAIL), rng.uniform(*_SLOW_DECAY) * length
    return -f * ((1 - share) * gauss + share * np.exp(-zz.clip(0) / decay))


def _retract_force(truth: CurveTruth, z: np.ndarray, dz: float, rng: np.random.Generator) -> _Retract:
    """The contact line down to -F_crit, then the jump-off and ringing (or a smooth well, further
    rupture steps, a tether's sawtooth, or no contact at all)."""
    f, k, zc = truth.f_crit, truth.stiffness, truth.z_contact
    if truth.kind == "no_contact":
        return _no_contact_ringing(truth, z.size, rng)
    if truth.kind == "tether":
        return _tether_teeth(truth, z, dz, rng)
    z_pull = zc + f / k
    zz = z - z_pull  # > 0 after detachment
    att = (zz <= 0) | (truth.kind == "not_detached")
    fr = np.where(att, k * (zc - z), 0.0)
    if truth.kind in ("smooth", "slow_recovery", "quantised"):  # an adhesion well, no sharp jump
        return _Retract(np.where(att, fr, _well(truth, zz, (z.size - 1) * dz, rng)), 1, z_pull, z_pull, f)
    fr = fr + np.where(att, 0.0, -_RINGING * f * _ringing(np.where(att, 0, zz / dz)))
    if truth.kind == "not_detached":
        return _Retract(fr, 0, np.nan, np.nan, np.nan)
    if truth.kind == "multi":
        n_extra, length, last = _rupture_steps(truth, zz, fr, rng)
        return _Retract(fr, 1 + n_extra, z_pull, z_pull + length, last)
    return _Retract(fr, 1, z_pull, z_pull, f)


def forward_curve(truth: CurveTruth, rng: np.random.Generator, *, approach: bool = True) -> CurveArrays:
    """One force curve from its truth: the piezo ramp, the force on it, baseline and noise.

    The approach runs from ``ramp_top`` above the contact point down to the trigger force (for
    ``no_contact`` it turns a few nanometres above the sample); the retract back up (to
    ``0.8 F_crit`` past contact for ``not_detached``: the ramp stopped before the probe let go),
    detaching at ``-f_crit``. Baseline: ``tilt`` linear in z over the ramp and ``drift`` linear in
    time over the recorded curve; noise: white (``noise``) plus a random walk (``lf_fraction`` of
    it) over the recorded curve; then the detector's ``rail`` and the export's ``quantum``.

    Parameters
    ----------
    truth
        The curve's parameters.
    rng
        The random generator (snap-in gap, rupture steps, noise).
    approach
        Record the approach too; False gives the retract alone (its own time and noise).

    Returns
    -------
    CurveArrays

    References
    ----------
    [Butt 2005] (the parts of a force curve: snap-in, contact line, pull-off, jump-off).
    """
    m = int(truth.n_samples)
    k, zc = truth.stiffness, truth.z_contact
    z_bottom = zc - truth.push / k
    if truth.kind == "no_contact":
        z_bottom = zc + max(3e-9, _NO_CONTACT_GAP * truth.ramp_top)
    z_top = zc + truth.ramp_top
    top_r = zc + 0.8 * truth.f_crit / k if truth.kind == "not_detached" else z_top
    dz = (top_r - z_bottom) / (m - 1)
    z_ret = np.linspace(z_bottom, top_r, m) + truth.shift * dz
    segs = [np.full(m, SEGMENTS["retract"], np.int8)]
    if approach:
        z_app = np.linspace(z_top, z_bottom, m)
        f_app = _approach_force(truth, z_app, rng)
    ret = _retract_force(truth, z_ret, dz, rng)
    f_ret = ret.force
    t_seg = np.linspace(0, truth.ramp_time, m)
    if approach:
        z, force = np.concatenate([z_app, z_ret]), np.concatenate([f_app, f_ret])
        t = np.concatenate([t_seg, truth.ramp_time + t_seg])
        segs.insert(0, np.zeros(m, np.int8))
    else:
        z, force, t = z_ret, f_ret, t_seg
    base = truth.tilt * (z - z_bottom) / (z_top - z_bottom) + truth.drift * t / t[-1]
    noise = truth.noise * rng.standard_normal(z.size)
    noise += truth.lf_fraction * truth.noise * _lf_noise(rng, 1, z.size)[0]
    force = force + base + noise
    if truth.rail is not None:
        force = np.maximum(force, truth.rail)
    if truth.quantum:
        force = np.round(force / truth.quantum) * truth.quantum
    return CurveArrays(z=z, force=force, time=t, segment=np.concatenate(segs), n_events=ret.n_events,
                       z_detach=ret.z_detach, z_deepest=ret.z_deepest, f_last=ret.f_last)


# ---------------------------------------------------------------------------------- retract curves
@dataclass
class SynthCurves:
    """Synthetic retract curves (arrays N x n_samples) and their truth.

    Attributes
    ----------
    piezo_height
        z [m], increasing (contact -> free).
    force
        Force [N], positive = repulsive.
    f_crit
        True pull-off force [N]: the deepest attached level below the baseline (the force at the
        instability, between two samples); NaN for ``no_contact`` (there is none).
    detach_height
        z of the final detachment (the last rupture) [m]; NaN where there is none.
    n_events
        True number of rupture events.
    kind
        Shape of each curve (:data:`KINDS`).
    noise
        White-noise sigma [N].
    deepest_height
        z of the deepest attached level [m] (= ``detach_height`` for one event); NaN where none.
    f_last
        True adhesion at the last rupture [N] (= ``f_crit`` for one event); NaN where none.
    """

    piezo_height: np.ndarray
    force: np.ndarray
    f_crit: np.ndarray
    detach_height: np.ndarray
    n_events: np.ndarray
    kind: np.ndarray
    noise: np.ndarray
    deepest_height: np.ndarray | None = None
    f_last: np.ndarray | None = None


def _per_curve(value, n: int, dtype=float) -> np.ndarray:
    return np.broadcast_to(np.asarray(value, dtype=dtype), (n,)).copy()


def synth_retract_curves(
    f_crit,
    n_samples: int,
    snr,
    tilt=0.0,
    drift=0.0,
    kind="clean",
    rng: np.random.Generator | int | None = None,
    *,
    spring_constant: float = 40.0,
    lf_fraction: float = 0.3,
) -> SynthCurves:
    """Retract curves with a known pull-off force (for tests and benchmarks), one
    :func:`forward_curve` each.

    The retract runs from the trigger force (0.5 F_crit of push) along the contact line of slope
    ``spring_constant`` to -F_crit at the detachment (placed at 30-50 % of the ramp, at a random
    position between two samples; at 96.5-98.5 % for ``no_free``; for ``narrow_dip`` so that the
    adhesive part spans :data:`NARROW_DIP_SAMPLES` samples; at 15-25 % for ``tether``), then jumps
    off to the baseline. Further rupture steps of ``multi`` curves are 10-16 % of the ramp long, a
    tether's teeth 6-10 %; ``saturated`` curves are clipped at -0.75 F_crit (a detector rail);
    ``quantised`` curves (a smooth well) are rounded to :data:`QUANTUM_PER_SIGMA` x the noise;
    ``no_contact`` ramps turn above the sample (F_crit NaN in the truth; ``f_crit`` sets the scale of
    the noise and of the lever's ringing).

    Parameters
    ----------
    f_crit
        True pull-off force [N], scalar or one per curve (its length sets N; else N = 1).
    n_samples
        Samples per retract.
    snr
        F_crit / white-noise sigma, scalar or per curve.
    tilt, drift
        Baseline change over the retract as a fraction of F_crit: tilt linear in z, drift linear in
        time (the same within one constant-speed retract) -- scalars or per curve, signed.
    kind
        One of :data:`KINDS` or one per curve.
    rng
        Generator or seed.
    spring_constant
        Slope of the contact line [N/m].
    lf_fraction
        Low-frequency (random-walk) noise std as a fraction of the white sigma.
    """
    rng = np.random.default_rng(rng)
    f = np.atleast_1d(np.asarray(f_crit, dtype=float))
    kinds = np.atleast_1d(np.asarray(kind, dtype=object))
    n = max(f.size, kinds.size, np.size(snr), np.size(tilt), np.size(drift))
    f, kinds = _per_curve(f, n), _per_curve(kinds, n, dtype=object)
    snr, tilt, drift = _per_curve(snr, n), _per_curve(tilt, n), _per_curve(drift, n)
    bad = set(kinds) - set(KINDS)
    if bad:
        raise ValueError(f"unknown kinds {sorted(bad)}; use {KINDS}")
    k, m = float(spring_constant), int(n_samples)
    # geometry: push 0.5 F; detachment at a fraction of the ramp, anywhere between two samples
    push = 0.5 * f
    frac = rng.uniform(0.3, 0.5, n)
    frac = np.where(kinds == "no_free", rng.uniform(0.965, 0.985, n), frac)
    frac = np.where(kinds == "narrow_dip", 1.5 * NARROW_DIP_SAMPLES / (m - 1), frac)
    frac = np.where(kinds == "tether", 0.5 * frac, frac)
    shift = rng.uniform(-0.5, 0.5, n)
    span = (f + push) / k / frac
    sigma = f / snr
    z, force = np.empty((n, m)), np.empty((n, m))
    n_events = np.empty(n, dtype=np.int64)
    where = np.empty((3, n))  # z of the final detachment and of the deepest level, the last adhesion
    for i in range(n):
        teeth = (0.06, 0.1) if kinds[i] == "tether" else (0.1, 0.16)
        truth = CurveTruth(
            f_crit=f[i], stiffness=k, push=push[i], ramp_top=span[i] - push[i] / k, n_samples=m,
            noise=sigma[i], lf_fraction=lf_fraction, tilt=tilt[i] * f[i], drift=drift[i] * f[i],
            kind=kinds[i], shift=shift[i], rail=-0.75 * f[i] if kinds[i] == "saturated" else None,
            event_length=(teeth[0] * span[i], teeth[1] * span[i]),
            quantum=QUANTUM_PER_SIGMA * sigma[i] if kinds[i] == "quantised" else None,
        )
        curve = forward_curve(truth, rng, approach=False)
        z[i], force[i], n_events[i] = curve.z, curve.force, curve.n_events
        where[:, i] = curve.z_detach, curve.z_deepest, curve.f_last
    return SynthCurves(piezo_height=z, force=force, f_crit=np.where(kinds == "no_contact", np.nan, f),
                       detach_height=where[0], n_events=n_events, kind=kinds, noise=sigma,
                       deepest_height=where[1], f_last=where[2])


def retract_dataset(sc: SynthCurves, *, no_retract: np.ndarray | None = None) -> xr.Dataset:
    """A force-curve Dataset (raw unit N) of synthetic retract curves, for tests and benchmarks."""
    import xarray as xr

    n, m = sc.force.shape
    seg = np.full((n, m), SEGMENTS["retract"], dtype=np.int8)
    if no_retract is not None:
        seg[np.asarray(no_retract)] = SEGMENTS["approach"]
    return xr.Dataset(
        {
            "piezo_height": (("curve", "sample"), sc.piezo_height, {"units": "m"}),
            "deflection_raw": (("curve", "sample"), sc.force),
            "force": (("curve", "sample"), sc.force, {"units": "N"}),
            "segment": (("curve", "sample"), seg),
            "length": ("curve", np.full(n, m)),
            "raw_unit": ("curve", np.full(n, "N", dtype=object)),
            "spring_constant": ("curve", np.full(n, 40.0), {"units": "N/m"}),
            "sensitivity": ("curve", np.full(n, np.nan), {"units": "m/V"}),
        }
    )


# ----------------------------------------------------------------------------------------- session
#: The SI unit of each quantity field of :class:`SessionSpec` (:func:`afmpipe.core.units.as_si`).
SESSION_UNITS = {
    "f0": "N", "slope": "N/percent", "f_sat": "N", "roughness": "m", "diameter": "m", "temperature": "K",
    "spring_constant": "N/m", "sensitivity": "m/V", "contact_stiffness": "N/m", "trigger_force": "N",
    "ramp_height": "m", "ramp_time": "s", "afm_clock_offset": "s", "rh_clock_offset": "s",
    "plateau_duration": "s", "tau_rh": "s", "log_interval": "s",
}  # fmt: skip


@dataclass(frozen=True)
class SessionSpec:
    """Every parameter of a synthetic session (SI units; RH in percent).

    Every quantity (:data:`SESSION_UNITS`) accepts a number in SI, a string with units or a pint
    Quantity (:func:`afmpipe.core.units.as_si`: ``roughness="2.98 nm"``); it is stored in SI.

    The defaults regenerate ``raw_data/demo_session``; change fields with
    ``generate_session(out, spec, name=value, ...)`` or :func:`dataclasses.replace`.
    """

    #: Seed of the one random generator: same seed, same bytes.
    seed: int = 0
    #: Curves in total (two in each transition between set points, the rest shared among the plateaus).
    n_curves: int = 240
    #: S/N of the weakest pull-off: white-noise sigma = f0 / snr.
    snr: float = 40.0
    #: RH set points [percent], one plateau each.
    setpoints: tuple[float, ...] = DEFAULT_SETPOINTS
    #: Truth law: force at RH 0 [N].
    f0: float = 0.2e-6
    #: Truth law: low-RH growth [N per percent].
    slope: float = 1.0e-9
    #: Truth law: capillary saturation force [N]; None = the geometry's k pi gamma d.
    f_sat: float | None = None
    #: Truth law: the sample's RMS roughness R_q [m].
    roughness: float = 2.98e-9
    #: Probe (particle) diameter d [m].
    diameter: float = 15.52e-6
    #: Capillary-bridge geometry for the default f_sat (:data:`afmpipe.core.capillary.GEOMETRIES`).
    geometry: str = DEFAULT_GEOMETRY
    #: Session temperature [K] (default: where water's tabulated values hold).
    temperature: float = materials.LIQUIDS["water"].temperature
    #: Condensing liquid (:mod:`afmpipe.core.materials`).
    liquid: str = "water"
    #: Log-normal curve-to-curve scatter of F_crit (sigma of ln F).
    scatter: float = 0.05
    #: Cantilever spring constant k [N/m], written into every curve file.
    spring_constant: float = 40.0
    #: Deflection sensitivity (InvOLS) [m/V], written into every curve file.
    sensitivity: float = 50e-9
    #: Contact stiffness k_c [N/m], in series with the lever: k_eff = k k_c / (k + k_c).
    contact_stiffness: float = 4000.0
    #: Trigger force at the turning point of each ramp [N].
    trigger_force: float = 0.5e-6
    #: Ramp top above the contact point [m].
    ramp_height: float = 130e-9
    #: Duration of each segment (approach, retract) [s].
    ramp_time: float = 0.5
    #: Samples per segment (approach, retract).
    n_samples: int = 360
    #: The AFM clock's IANA time zone.
    afm_timezone: str = "Asia/Shanghai"
    #: The AFM clock minus true time [s].
    afm_clock_offset: float = -7.5
    #: The RH logger PC's IANA time zone.
    rh_timezone: str = "UTC"
    #: The RH logger PC's clock minus true time [s].
    rh_clock_offset: float = 42.0
    #: Session start on the AFM's wall clock (ISO 8601, naive).
    start: str = "2026-03-02T09:00:00"
    #: Time on each set point [s].
    plateau_duration: float = 600.0
    #: The cell's first-order lag time constant [s].
    tau_rh: float = 60.0
    #: The logger's period [s].
    log_interval: float = 5.0
    #: Defective curves by kind (``multi``, ``not_detached``, ``saturated``, ``no_retract``, and
    #: the optional kinds of :data:`SESSION_DEFECTS`); a partial mapping is completed from
    #: :data:`DEFAULT_DEFECTS`.
    defects: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_DEFECTS))
    #: Session name.
    name: str = "synthetic-sio2-glass"

    def __post_init__(self):
        for name, unit in SESSION_UNITS.items():  # "2.98 nm", a pint Quantity or SI (as_si)
            object.__setattr__(self, name, as_si(getattr(self, name), unit, name))
        defects = {**DEFAULT_DEFECTS, **dict(self.defects or {})}
        unknown = set(defects) - set(SESSION_DEFECTS)
        if unknown:
            raise ValueError(f"unknown defect kinds {sorted(unknown)}; use {sorted(SESSION_DEFECTS)}")
        object.__setattr__(self, "defects", defects)
        object.__setattr__(self, "setpoints", tuple(float(s) for s in self.setpoints))
        n_transition = 2 * (len(self.setpoints) - 1)
        if not self.setpoints or self.n_curves < n_transition:
            raise ValueError(f"n_curves = {self.n_curves} is fewer than the {n_transition} curves taken "
                             f"in the transitions between {len(self.setpoints)} set points")

    @property
    def stiffness(self) -> float:
        """Slope of the contact line k_eff = k k_c / (k + k_c) [N/m] (lever and contact in series)."""
        k, kc = self.spring_constant, self.contact_stiffness
        return k * kc / (k + kc)

    @property
    def noise(self) -> float:
        """White-noise sigma f0 / snr [N]."""
        return self.f0 / self.snr


def _resolve_spec(spec: SessionSpec | None, overrides: dict[str, Any]) -> SessionSpec:
    """``spec`` (default :class:`SessionSpec`) with ``overrides`` (field names) replaced."""
    spec = SessionSpec() if spec is None else spec
    names = {f.name for f in dataclasses.fields(SessionSpec)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(f"generate_session() got unknown parameters {unknown}; the fields of SessionSpec "
                        f"are {sorted(names)}")
    return dataclasses.replace(spec, **overrides) if overrides else spec


@dataclass
class Truth:
    """What the generator knows and the pipeline must find.

    Attributes
    ----------
    parameters
        The law's parameters and the session's settings (SI), as written to ``truth.json``.
    rh_c_kelvin
        Kelvin-predicted critical RH [percent] of the truth law.
    f_sat
        Saturation force of the capillary term [N] (pi gamma d by default).
    curves
        One record per curve (as in ``truth_curves.csv``).
    out_dir
        The session folder.
    """

    parameters: dict[str, Any]
    rh_c_kelvin: float
    f_sat: float
    curves: list[dict[str, Any]] = field(default_factory=list)
    out_dir: str = ""

    @property
    def n_curves(self) -> int:
        """Number of curve files written."""
        return len(self.curves)

    def f_law(self, rh) -> np.ndarray:
        """The truth law F_crit(RH) [N] at RH [percent]."""
        p = self.parameters
        return physical_law(
            rh, p["f0"], p["slope"], p["f_sat"], p["roughness"], p["surface_tension"],
            p["molar_volume"], p["temperature"],
        )


# ---- the RH program: set points, the cell's RH and temperature, when curves are taken
def _curve_schedule(spec: SessionSpec, rng: np.random.Generator):
    """Set-point start times [s] and, per curve, its true time [s] and plateau (-1 in a transition).

    Two curves while RH still moves after each step; the rest evenly on the plateaus once the cell
    has settled (4.5 tau), with +-2 s jitter.
    """
    sp = np.asarray(spec.setpoints, dtype=float)
    n_pl = sp.size
    t_steps = np.arange(n_pl) * spec.plateau_duration
    n_trans = 2 * (n_pl - 1)
    per = np.full(n_pl, (spec.n_curves - n_trans) // n_pl)
    per[: (spec.n_curves - n_trans) - per.sum()] += 1
    times, plateau = [], []
    for i in range(n_pl):
        if i > 0:  # two curves while RH still moves
            times += [t_steps[i] + 20.0, t_steps[i] + 70.0]
            plateau += [-1, -1]
        t_a, t_b = t_steps[i] + 4.5 * spec.tau_rh, t_steps[i] + spec.plateau_duration - 75.0
        tt = np.linspace(t_a, t_b, per[i]) + rng.uniform(-2.0, 2.0, per[i])
        times += list(tt)
        plateau += [i] * per[i]
    order = np.argsort(times, kind="stable")
    return t_steps, np.asarray(times)[order], np.asarray(plateau)[order]


def _cell_rh(t: np.ndarray, t_steps: np.ndarray, setpoints: np.ndarray, tau: float, rh_start: float):
    """True cell RH at times t [s]: first-order lag toward the set point of each step."""
    out = np.empty_like(t, dtype=float)
    level = rh_start
    starts = []
    for i, ts in enumerate(t_steps):
        starts.append(level)
        t_end = t_steps[i + 1] if i + 1 < len(t_steps) else np.inf
        if np.isfinite(t_end):
            level = setpoints[i] + (level - setpoints[i]) * np.exp(-(t_end - ts) / tau)
    i_step = np.clip(np.searchsorted(t_steps, t, side="right") - 1, 0, len(t_steps) - 1)
    s0 = np.asarray(starts)[i_step]
    sp = setpoints[i_step]
    out[:] = sp + (s0 - sp) * np.exp(-(t - t_steps[i_step]) / tau)
    return out


def _ar1(rng: np.random.Generator, t: np.ndarray, sigma: float, tau: float) -> np.ndarray:
    """An AR(1) (Ornstein-Uhlenbeck) fluctuation sampled at sorted times t."""
    out = np.empty(t.size)
    x = rng.normal(0.0, sigma)
    prev = t[0] if t.size else 0.0
    for i, ti in enumerate(t):
        a = np.exp(-(ti - prev) / tau)
        x = a * x + np.sqrt(max(1 - a * a, 0.0)) * rng.normal(0.0, sigma)
        out[i] = x
        prev = ti
    return out


def _cell(spec: SessionSpec, rng: np.random.Generator, t_steps, t_log, t_curve):
    """The cell's true RH [percent] and temperature [K] at the logger's and the curves' times (lag
    + AR(1) fluctuation; T with a slow 0.08 K swing). Returns (rh_log, rh_curve, t_log, t_curve)."""
    t_all = np.concatenate([t_log, t_curve])
    o = np.argsort(t_all, kind="stable")
    fluct = np.empty(t_all.size)
    fluct[o] = _ar1(rng, t_all[o], 0.15, 30.0)
    sp = np.asarray(spec.setpoints, dtype=float)
    rh_all = _cell_rh(t_all, t_steps, sp, spec.tau_rh, sp[0]) + fluct
    temp_all = spec.temperature + 0.08 * np.sin(2 * np.pi * t_all / 3000.0 + 0.7)
    return rh_all[: t_log.size], rh_all[t_log.size :], temp_all[: t_log.size], temp_all[t_log.size :]


# ---- the RH/T logger
def _fmt_clock(t_true_utc: datetime, tz: str, offset: float) -> datetime:
    """The instrument's naive wall-clock reading of a true UTC instant (clock = true + offset)."""
    return (t_true_utc + timedelta(seconds=offset)).astimezone(ZoneInfo(tz)).replace(tzinfo=None)


def _logger_lines(spec: SessionSpec, rng: np.random.Generator, t0: datetime, t_log, t_steps, rh_true,
                  temp) -> list[str]:
    """The Vaisala serial lines on the PC's clock: sensor noise, 0.1 % resolution, one gap of ~100 s
    after the 4th step and one duplicated record after the 7th (or the last)."""
    rh_read = np.round(np.clip(rh_true + rng.normal(0, 0.1, t_log.size), 0, 100), 1)
    t_read = np.round(temp - ZERO_CELSIUS + rng.normal(0, 0.03, t_log.size), 1)
    t_gap, t_dup = t_steps[min(3, t_steps.size - 1)], t_steps[min(6, t_steps.size - 1)]
    gap = (t_log > t_gap + 100) & (t_log < t_gap + 200)
    dup = int(np.searchsorted(t_log, t_dup + 300))
    lines = []
    for i, ts in enumerate(t_log):
        if gap[i]:
            continue
        stamp = _fmt_clock(t0 + timedelta(seconds=float(ts)), spec.rh_timezone, spec.rh_clock_offset)
        line = f"{stamp:%Y-%m-%d %H:%M:%S} RH= {rh_read[i]:4.1f} %RH T= {t_read[i]:4.1f} 'C"
        lines.append(line)
        if i == dup:
            lines.append(line)  # a duplicated record
    return lines


# ---- the curves' truth
def _defect_kinds(spec: SessionSpec, rng: np.random.Generator, plateau: np.ndarray) -> np.ndarray:
    """Each curve's kind: the defects drawn among the plateau curves, the rest ``clean``."""
    kinds = np.full(plateau.size, "clean", dtype=object)
    candidates = rng.permutation(np.flatnonzero(plateau >= 0))
    pos = 0
    for kind in SESSION_DEFECTS:
        cnt = int(spec.defects.get(kind, 0))
        kinds[candidates[pos : pos + cnt]] = kind
        pos += cnt
    return kinds


def _curve_truths(spec: SessionSpec, rng: np.random.Generator, f_true, kinds, t_curve):
    """Per curve: its :class:`CurveTruth` (the contact point drifting by 2 nm over ~an hour plus
    0.3 nm jitter; tilt and drift 2 % of F_crit) and its detector offset [V] (for a ``saturated``
    curve the laser is off centre: the pull-off would run 40 % of F_crit past the -10 V rail)."""
    n = f_true.size
    zc = 2e-9 * np.sin(2 * np.pi * t_curve / 4000.0) + rng.normal(0, 0.3e-9, n)
    tilt = rng.normal(0.0, 0.02, n) * f_true  # over the ramp top..bottom
    drift = rng.normal(0.0, 0.02, n) * f_true  # over the whole curve
    offset = rng.normal(0.0, 0.05, n)  # V
    factor = spec.spring_constant * spec.sensitivity  # N per V
    offset = np.where(kinds == "saturated", -_ADC_RANGE + 0.6 * f_true / factor, offset)
    truths = [
        CurveTruth(f_crit=float(f_true[i]), stiffness=spec.stiffness, push=spec.trigger_force,
                   ramp_top=spec.ramp_height, n_samples=spec.n_samples, noise=spec.noise,
                   z_contact=float(zc[i]), tilt=float(tilt[i]), drift=float(drift[i]), kind=kinds[i],
                   ramp_time=spec.ramp_time)
        for i in range(n)
    ]
    return truths, offset


# ---- the curve files
def _digitise(force: np.ndarray, offset: float, factor: float) -> np.ndarray:
    """The photodiode signal [V]: force / (k s) plus the offset, on a 16-bit ADC over +-10 V."""
    adc = 2 * _ADC_RANGE / 2**_ADC_BITS
    volts = offset + force / factor
    return np.clip(np.round(volts / adc) * adc, -_ADC_RANGE, _ADC_RANGE - adc)


def _write_curve(path: Path, spec: SessionSpec, curve: CurveArrays, volts: np.ndarray, clock: datetime,
                 no_retract: bool) -> None:
    """One curve file in afmpipe's text format (the acquisition stopped at the turning point for a
    ``no_retract`` curve)."""
    from .io.afmtext import write_afmtext

    z, seg = curve.z, curve.segment
    if no_retract:
        m = spec.n_samples
        z, volts, seg = z[:m], volts[:m], seg[:m]
    write_afmtext(
        path,
        piezo_height=z,
        deflection=volts,
        segment=seg,
        acquired=clock,
        spring_constant=spec.spring_constant,
        deflection_sensitivity=spec.sensitivity,
        deflection_unit="mV",
        height_unit="nm",
        metadata={"instrument": "CSPM5500 (synthetic)", "ramp_rate": f"{1 / (2 * spec.ramp_time):g} Hz"},
        digits=6,
    )


def _write_curves(out: Path, spec: SessionSpec, rng: np.random.Generator, t0: datetime, sched, cell,
                  f_law, f_true, kinds) -> list[dict[str, Any]]:
    """Run the forward model for every curve, write its file; returns the truth records."""
    t_steps, t_curve, plateau = sched
    rh_curve, temp_curve = cell
    truths, offsets = _curve_truths(spec, rng, f_true, kinds, t_curve)
    factor = spec.spring_constant * spec.sensitivity  # N per V
    step_of = np.clip(np.searchsorted(t_steps, t_curve, "right") - 1, 0, len(t_steps) - 1)
    records = []
    for i, truth in enumerate(truths):
        curve = forward_curve(truth, rng)
        t_true = t0 + timedelta(seconds=float(t_curve[i]))
        clock = _fmt_clock(t_true, spec.afm_timezone, spec.afm_clock_offset)
        fname = f"curve_{i + 1:04d}.txt"
        _write_curve(out / "curves" / fname, spec, curve, _digitise(curve.force, offsets[i], factor), clock,
                     no_retract=truth.kind == "no_retract")
        records.append({
            "file": f"curves/{fname}",
            "kind": truth.kind,
            "acquired_utc": t_true.astimezone(ZoneInfo("UTC")).strftime("%Y-%m-%dT%H:%M:%S.%f"),
            "acquired_clock": clock.strftime("%Y-%m-%dT%H:%M:%S.%f"),
            "plateau": int(plateau[i]),
            "setpoint": float(spec.setpoints[step_of[i]]),
            "rh": round(float(rh_curve[i]), 4),
            "temperature": round(float(temp_curve[i]), 4),
            "f_law": float(f_law[i]),
            "f_crit": np.nan if truth.kind == "no_contact" else truth.f_crit,
            "noise": truth.noise,
            "snr": np.nan if truth.kind == "no_contact" else truth.f_crit / truth.noise,
            "n_events": int(curve.n_events),
            "tilt": truth.tilt,
            "drift": truth.drift,
        })
    return records


# ---- the manifest and the truth files
def _manifest_text(p: dict[str, Any]) -> str:
    return f"""# Synthetic session written by afmpipe.synth (seed {p['seed']}); the truth is in truth.json.
[session]
name = "{p['name']}"
temperature = "{p['temperature'] - ZERO_CELSIUS:g} degC"

[probe]
diameter = "{p['diameter'] * 1e6:g} um"
material = "SiO2"

[sample]
material = "soda-lime glass"
roughness_rms = "{p['roughness'] * 1e9:g} nm"

[liquid]
name = "{p['liquid']}"

[[curves]]
glob = "curves/*.txt"
format = "auto"
timezone = "{p['afm_timezone']}"
clock_offset = "{p['afm_clock_offset']:g} s"

[[rh_logs]]
glob = "rh/*.log"
format = "auto"
timezone = "{p['rh_timezone']}"
clock_offset = "{p['rh_clock_offset']:g} s"
"""


def _truth_parameters(spec: SessionSpec, law: dict[str, float], rh_c: float, t0: datetime,
                      n: int) -> dict[str, Any]:
    """``truth.json``'s parameters: the law and the session's settings (SI)."""
    return {
        "seed": int(spec.seed),
        "name": spec.name,
        "law": "afmpipe.humidity.physical_law",
        **{k: float(v) for k, v in law.items()},
        "geometry": spec.geometry,
        "diameter": spec.diameter,
        "liquid": spec.liquid,
        "rh_c_kelvin": rh_c,
        "scatter_ln": spec.scatter,
        "spring_constant": spec.spring_constant,
        "sensitivity": spec.sensitivity,
        "contact_stiffness": spec.contact_stiffness,
        "trigger_force": spec.trigger_force,
        "ramp_height": spec.ramp_height,
        "ramp_time": spec.ramp_time,
        "noise_white": spec.noise,
        "snr_at_f0": spec.snr,
        "setpoints": list(spec.setpoints),
        "plateau_duration": spec.plateau_duration,
        "tau_rh": spec.tau_rh,
        "afm_timezone": spec.afm_timezone,
        "afm_clock_offset": spec.afm_clock_offset,
        "rh_timezone": spec.rh_timezone,
        "rh_clock_offset": spec.rh_clock_offset,
        "start_utc": t0.astimezone(ZoneInfo("UTC")).strftime("%Y-%m-%dT%H:%M:%S"),
        "n_curves": n,
        "defects": dict(spec.defects),
        "units": "SI (N, m, K, s, N/m, m/V); RH in percent",
    }


def _write_text(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8", newline="\n")


def _write_truth(out: Path, truth: Truth) -> None:
    """``truth.json`` (everything but the curves) and ``truth_curves.csv`` (one row per curve)."""
    head = {k: v for k, v in asdict(truth).items() if k not in ("curves", "out_dir")}
    _write_text(out / "truth.json", json.dumps(head, indent=2, sort_keys=True) + "\n")
    cols = list(truth.curves[0])
    rows = [",".join(cols)]
    for r in truth.curves:
        rows.append(",".join(f"{r[c]:.6g}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    _write_text(out / "truth_curves.csv", "\n".join(rows) + "\n")


def _prepare(out_dir: str | Path) -> Path:
    """The session folder with ``curves/`` (emptied of generated curves) and ``rh/``."""
    out = Path(out_dir)
    (out / "curves").mkdir(parents=True, exist_ok=True)
    (out / "rh").mkdir(parents=True, exist_ok=True)
    for old in (out / "curves").glob("curve_*.txt"):
        old.unlink()
    return out


def generate_session(out_dir: str | Path, spec: SessionSpec | None = None, **overrides: Any) -> Truth:
    """Run the synthetic experiment and write a complete session folder.

    Writes ``OUT_DIR/session.toml``, ``OUT_DIR/curves/curve_NNNN.txt`` (afmpipe's text format via
    :func:`afmpipe.io.afmtext.write_afmtext`), ``OUT_DIR/rh/vaisala.log`` and the truth,
    ``OUT_DIR/truth.json`` + ``OUT_DIR/truth_curves.csv``.

    Parameters
    ----------
    out_dir
        Session folder (created; existing generated files are overwritten).
    spec
        The session's parameters; None for :class:`SessionSpec`'s defaults (the demo session).
    **overrides
        Fields of :class:`SessionSpec` to change (``seed=3, n_curves=90``...); a quantity accepts a
        number in SI, a string with units or a pint Quantity (``roughness="2.98 nm"``).

    Returns
    -------
    Truth

    Raises
    ------
    TypeError
        For an override that is not a field of :class:`SessionSpec` (named).

    References
    ----------
    [paper] (the experiment), [Butt & Kappl 2009] (the truth law).
    """
    spec = _resolve_spec(spec, overrides)
    rng = np.random.default_rng(spec.seed)
    out = _prepare(out_dir)
    liq = materials.liquid(spec.liquid)
    f_sat = spec.f_sat
    if f_sat is None:
        f_sat = saturation_force(spec.diameter, liq.surface_tension, spec.geometry)
    law = dict(
        f0=spec.f0, slope=spec.slope, f_sat=f_sat, roughness=spec.roughness,
        surface_tension=liq.surface_tension, molar_volume=liq.molar_volume, temperature=spec.temperature,
    )
    rh_c = kelvin_critical_rh(spec.roughness, liq.surface_tension, liq.molar_volume, spec.temperature)
    # the RH program and the cell (true time in seconds since the start; UTC instants for writing)
    start_local = datetime.fromisoformat(spec.start).replace(tzinfo=ZoneInfo(spec.afm_timezone))
    t0 = start_local - timedelta(seconds=spec.afm_clock_offset)  # true instant of the AFM clock's start
    t_steps, t_curve, plateau = _curve_schedule(spec, rng)
    t_log = np.arange(0.0, len(t_steps) * spec.plateau_duration, spec.log_interval)
    rh_log, rh_curve, temp_log, temp_curve = _cell(spec, rng, t_steps, t_log, t_curve)
    # the logger
    lines = _logger_lines(spec, rng, t0, t_log, t_steps, rh_log, temp_log)
    _write_text(out / "rh" / "vaisala.log", "\n".join(lines) + "\n")
    # the curves' truth and the curves
    f_law = physical_law(rh_curve, **law)
    f_true = f_law * np.exp(rng.normal(0.0, spec.scatter, t_curve.size))
    kinds = _defect_kinds(spec, rng, plateau)
    records = _write_curves(out, spec, rng, t0, (t_steps, t_curve, plateau), (rh_curve, temp_curve),
                            f_law, f_true, kinds)
    # the manifest and the truth files
    params = _truth_parameters(spec, law, rh_c, t0, len(records))
    _write_text(out / "session.toml", _manifest_text(params))
    truth = Truth(parameters=params, rh_c_kelvin=rh_c, f_sat=f_sat, curves=records, out_dir=str(out))
    _write_truth(out, truth)
    return truth


#: A small synthetic study with known truth: session name -> :class:`SessionSpec` fields. Three
#: roughnesses, two temperatures, three probe diameters, and one session whose RH program stops below
#: its Kelvin critical RH (no data above it), each small enough for a test.
STUDY_SESSIONS: dict[str, dict[str, Any]] = {
    "glass-2nm-20C": {"seed": 21, "roughness": 2.0e-9, "diameter": 15.52e-6},
    "glass-3nm-30C": {"seed": 22, "roughness": 3.0e-9, "diameter": 10.0e-6, "temperature": 303.15},
    "glass-4.5nm-20C": {"seed": 23, "roughness": 4.5e-9, "diameter": 20.0e-6},
    "glass-3nm-dry": {"seed": 24, "roughness": 2.98e-9, "diameter": 15.52e-6,
                      "setpoints": (2.0, 10.0, 20.0, 30.0, 40.0, 50.0, 55.0, 60.0)},
}


def generate_study(out_dir: str | Path, sessions: Mapping[str, Mapping[str, Any]] | None = None,
                   **common: Any) -> dict[str, Truth]:
    """Write one session folder per name, ``OUT_DIR/<name>/`` (:func:`generate_session`).

    Parameters
    ----------
    out_dir
        The study folder (created).
    sessions
        Session name -> :class:`SessionSpec` fields of that session (default :data:`STUDY_SESSIONS`).
    **common
        Fields given to every session (a session's own override them), e.g. ``n_curves=60``.

    Returns
    -------
    dict
        Session name -> its :class:`Truth`.
    """
    out = Path(out_dir)
    specs = STUDY_SESSIONS if sessions is None else sessions
    return {name: generate_session(out / name, **{**common, **dict(spec), "name": name})
            for name, spec in specs.items()}
