"""The one pass over the data: fine-block means of force and height, and the coarse blocks made of them
(compiled: :func:`afmpipe.pulloff._kernels.block_means`).

A coarse block is ``b`` ~ retract/32 samples (``4 <= b <= 64``), a fine block ``b / 4``. Everything
coarse (the free baseline, the noise) works on the N x ~32 coarse block means; the search for the
deepest level and the events on the N x ~128 fine-block means; only small windows go back to full
resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .settings import FINE, MAX_BLOCK, N_BLOCKS

__all__ = ["Blocks", "block_size", "block_statistics"]


def block_size(n_retract: np.ndarray) -> int:
    """Samples per coarse block for a group of curves: about 1/32 of the typical retract, a multiple
    of :data:`~afmpipe.pulloff.settings.FINE` in 4..64."""
    n = n_retract[n_retract > 0]
    if n.size == 0:
        return FINE
    b = int(np.clip(int(np.median(n)) // N_BLOCKS, FINE, MAX_BLOCK))
    return FINE * max(1, b // FINE)


@dataclass(frozen=True)
class Blocks:
    """A chunk of retracts and its block statistics.

    ``yr`` / ``zr`` the retracts (N x Lr, contact -> free, NaN past a curve's end); ``b`` / ``nb``
    the coarse block size and count, ``bf`` / ``nf`` the fine ones (``nf = FINE nb``). Fine:
    ``fmean`` / ``fz`` (N x nf) block means of force and z, NaN where a block holds a NaN. Coarse:
    ``bmean`` / ``zmean`` (N x nb), ``bvalid``, finite copies ``bmean0`` / ``zmean0`` (0 where
    invalid), ``kend`` each curve's last valid coarse block. ``rows`` = arange(N), ``kidx`` /
    ``fidx`` = arange(nb) / arange(nf) as rows, ``lim`` = Lr per curve (the gather limit).
    """

    yr: np.ndarray
    zr: np.ndarray
    b: int
    nb: int
    bf: int
    nf: int
    rows: np.ndarray
    lim: np.ndarray
    kidx: np.ndarray
    fidx: np.ndarray
    fmean: np.ndarray
    fz: np.ndarray
    bmean: np.ndarray
    zmean: np.ndarray
    bvalid: np.ndarray
    bmean0: np.ndarray
    zmean0: np.ndarray
    kend: np.ndarray

    def coarse_of_fine(self, kf: np.ndarray) -> np.ndarray:
        """The coarse block holding fine block ``kf``."""
        return kf // FINE


def block_statistics(yr: np.ndarray, zr: np.ndarray, b: int, nb: int) -> Blocks:
    """Fine-block means of force and z (one pass over the force), the coarse means made of them
    (a NaN makes its block invalid) and the chunk's index arrays."""
    from ._kernels import block_means

    n, lr = yr.shape
    bf = b // FINE
    nf = nb * FINE
    fmean, fz, bmean, zmean, fvalid, bvalid, all_valid = block_means(yr, zr, bf, nf)
    if all_valid:  # a force map's chunk: no block to mask
        kend = np.full(n, nb - 1)
        bmean0, zmean0 = bmean, zmean
    else:
        fmean, fz = np.where(fvalid, fmean, np.nan), np.where(fvalid, fz, np.nan)
        bmean = np.where(bvalid, bmean, np.nan)
        bmean0, zmean0 = np.where(bvalid, bmean, 0.0), np.where(bvalid, zmean, 0.0)
        kend = np.where(bvalid.any(1), nb - 1 - bvalid[:, ::-1].argmax(1), 0)
    return Blocks(
        yr=yr, zr=zr, b=b, nb=nb, bf=bf, nf=nf, rows=np.arange(n), lim=np.full(n, lr),
        kidx=np.arange(nb)[None, :], fidx=np.arange(nf)[None, :],
        fmean=fmean, fz=fz, bmean=bmean, zmean=zmean, bvalid=bvalid, bmean0=bmean0, zmean0=zmean0,
        kend=kend,
    )
