"""The tests behind the quality bits that need more than a threshold: contact and saturation.

* **Contact.** A curve touched the sample when its approach ends above the approach's far baseline,
  or its retract starts above its free baseline (and above the approach's baseline, where there is
  an approach), by ``CONTACT_SIGMA`` sigmas of the end of a line through the first (last) 1/64 of
  the segment's samples (2..16) and by ``CONTACT_FRACTION`` of the adhesion; or its retract starts
  above the baseline and falls along a contact line to the deepest level, by more than that
  level's depth. A ramp that stopped
  short of the sample shows neither (only the lever's ringing on the retract): ``no_contact``.
  A retract that starts in contact with no approach recorded is a valid curve.
* **Saturation.** A detector rail is a run of equal samples at the extreme (the retract's minimum
  at the bottom, or its maximum at the start of contact) of at least ``RAIL_RUN`` samples and
  ``RAIL_QUANTISATION`` times the longest run of equal samples in the free part: an export printed
  with few decimals repeats values everywhere, a rail only at the extreme.

The code is in :mod:`._kernels`: :func:`~._kernels._contact` (with :func:`~._kernels._contact_line`)
and :func:`~._kernels._saturated` (with :func:`~._kernels._rail_run`,
:func:`~._kernels._equal_run`), run per curve by :func:`~._kernels.pulloff_rows`; the flags are
combined in :func:`afmpipe.pulloff.core._core`.

References
----------
[Butt 2005] (contact, the contact line and the detector's linear range); see ``docs/references.md``.
"""

from __future__ import annotations

__all__: list[str] = []
