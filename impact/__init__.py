"""impact: the dynamic model of a sphere striking a wet wall (paper sections 3 and 4).

Depends on :mod:`afmpipe` only for materials (:mod:`afmpipe.materials`) and the store
(:mod:`afmpipe.store`).
"""

from __future__ import annotations

from afmpipe import __version__

__all__ = ["__version__"]
