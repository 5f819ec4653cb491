"""The one pass over the data: fine-block means of force and height, and the coarse blocks made of them
(compiled: :func:`afmpipe.pulloff._kernels._block_row`, run per curve by
:func:`~afmpipe.pulloff._kernels.pulloff_rows`).

A coarse block is ``b`` ~ retract/32 samples (``4 <= b <= 64``), a fine block ``b / 4``. Everything
coarse (the free baseline, the noise) works on the N x ~32 coarse block means; the search for the
deepest level and the events on the N x ~128 fine-block means; only small windows go back to full
resolution.
"""

from __future__ import annotations

import numpy as np

from .settings import FINE, MAX_BLOCK, N_BLOCKS

__all__ = ["block_size"]


def block_size(n_retract: np.ndarray) -> int:
    """Samples per coarse block for a group of curves: about 1/32 of the typical retract, a multiple
    of :data:`~afmpipe.pulloff.settings.FINE` in 4..64."""
    n = n_retract[n_retract > 0]
    if n.size == 0:
        return FINE
    b = int(np.clip(int(np.median(n)) // N_BLOCKS, FINE, MAX_BLOCK))
    return FINE * max(1, b // FINE)
