"""The numerical kernels behind :meth:`EKFSLAM.update`, kept apart so the filter reads like eq. 14-15.

An update with a 2-D measurement needs three things that numpy does poorly at this size:

- ``S = L Lᵀ`` for a 2x2 ``S`` and the triangular solves with ``L`` — in closed form, because
  ``np.linalg``'s per-call overhead is larger than the arithmetic of a 2x2 matrix.
- ``Σ ← Σ − W Wᵀ`` (``W`` is n x 2) in one in-place pass over Σ that keeps it exactly symmetric and gives
  the same bits whatever the BLAS threads — ``W @ W.T`` would write and re-read an n x n temporary.
  It needs Σ's rows contiguous: :func:`row_length` and :func:`lay_out` give the filter that layout.
- the Joseph form ``(I−KH) Σ (I−KH)ᵀ + K Q Kᵀ`` in O(n²) for an ``H`` with five nonzero columns.

``L`` is passed around as the tuple ``(l00, l10, l11)`` of ``[[l00, 0], [l10, l11]]``.
"""

from __future__ import annotations

import math

import numpy as np


def cholesky_2x2(S: np.ndarray, name: str = "S") -> tuple[float, float, float]:
    """``S = L Lᵀ`` for a symmetric 2x2 ``S``; raises ``ValueError`` naming ``name`` if it is not positive definite."""
    s00, s10, s11 = float(S[0, 0]), float(S[1, 0]), float(S[1, 1])
    if s00 > 0 and math.isfinite(s00):
        l00 = math.sqrt(s00)
        l10 = s10 / l00
        d11 = s11 - l10 * l10
        if d11 > 0 and math.isfinite(d11):
            return l00, l10, math.sqrt(d11)
    raise ValueError(f"{name} is not positive definite: {np.asarray(S).tolist()}; check Q and the noise floors")


def whiten(L: tuple[float, float, float], B: np.ndarray) -> np.ndarray:
    """``L⁻¹ b`` for every ``b`` along the last axis of ``B`` (a ``(2,)`` vector or ``(n, 2)`` rows).

    Forward substitution. For rows of ``Σ Hᵀ`` this is ``W = Σ Hᵀ L⁻ᵀ``; for the innovation ``ν`` it gives
    ``w`` with ``wᵀw = νᵀ S⁻¹ ν``.
    """
    l00, l10, l11 = L
    if B.ndim == 1:                                  # one vector: plain floats are 10x cheaper
        w0 = float(B[0]) / l00
        return np.array([w0, (float(B[1]) - l10 * w0) / l11])
    out = np.empty_like(B, dtype=float)
    out[..., 0] = B[..., 0] / l00
    out[..., 1] = (B[..., 1] - l10 * out[..., 0]) / l11
    return out


def unwhiten_gain(L: tuple[float, float, float], W: np.ndarray) -> np.ndarray:
    """``K = W L⁻¹`` (back substitution on each row of ``W``): with ``W = Σ Hᵀ L⁻ᵀ`` this is ``Σ Hᵀ S⁻¹``."""
    l00, l10, l11 = L
    K = np.empty_like(W)
    K[:, 1] = W[:, 1] / l11
    K[:, 0] = (W[:, 0] - l10 * K[:, 1]) / l00
    return K


#: Up to this many states :func:`symmetric_downdate` is plain numpy (an n x n temporary is small), beyond it BLAS.
SMALL_DOWNDATE = 256
#: Rows of Σ per block of :func:`symmetric_downdate`: about 512 kB, so the second rank-1 update finds them in cache.
DOWNDATE_BLOCK_ENTRIES = 1 << 16


def symmetric_downdate(P: np.ndarray, W: np.ndarray, n: int) -> None:
    """``P[:n, :n] -= W Wᵀ`` in place, as two rank-1 updates, ``P -= w₀w₀ᵀ`` then ``P -= w₁w₁ᵀ``.

    ``P`` is C-contiguous and square with zeros outside ``P[:n, :n]`` (the rows may be longer than ``n``).
    Blocks of rows are read and written once, the second update finding them in cache. Both updates are
    ``dgemm`` with an inner dimension of 1, so every entry becomes ``(p − w₀ᵢw₀ⱼ) − w₁ᵢw₁ⱼ`` with each
    product rounded before it is subtracted: plain numpy's bits, hence exactly symmetric
    (``w₀ᵢw₀ⱼ == w₀ⱼw₀ᵢ``) and the same for any number of BLAS threads — tests/filter/test_downdate.py
    checks all three. Two in-place ``dger`` are symmetric too, but OpenBLAS fuses their multiply-add, so
    their bits depend on the CPU having FMA; rows of ``W Wᵀ`` computed in blocks (inner dimension 2) get
    ``Σᵢⱼ ≠ Σⱼᵢ`` where a one-row block takes another kernel. The transpose of a C-contiguous block of rows
    is the Fortran array that SciPy's wrapper updates in place (any other layout it updates in a copy).
    Up to :data:`SMALL_DOWNDATE` states it is the same arithmetic in numpy (so a small run never imports SciPy).
    """
    if not (P.flags.c_contiguous and P.dtype == np.float64 and P.ndim == 2 and P.shape[0] == P.shape[1] >= n):
        raise ValueError("symmetric_downdate needs a square, C-contiguous float64 P with at least n rows")
    if n <= SMALL_DOWNDATE:
        block, ww = P[:n, :n], np.empty((n, n))      # plain numpy: the same bits, without SciPy's import
        for k in (0, 1):
            np.multiply(W[:, k, None], W[None, :, k], out=ww)
            block -= ww
        return
    from scipy.linalg import blas                    # a big Σ: BLAS in place (imported only then, ~0.25 s)
    ld = P.shape[1]
    cols = np.zeros((ld, 2), order="F")              # w₀, w₁ with zeros on the rows beyond n
    cols[:n] = W
    w0, w1 = cols[:, :1], cols[:, 1:]
    rows = max(1, DOWNDATE_BLOCK_ENTRIES // ld)
    for s in range(0, n, rows):
        e = min(n, s + rows)
        block = P[s:e].T                             # Fortran-ordered view of rows s:e, updated in place
        blas.dgemm(-1.0, w0, w0[s:e].T, beta=1.0, c=block, overwrite_c=True)
        blas.dgemm(-1.0, w1, w1[s:e].T, beta=1.0, c=block, overwrite_c=True)


def row_length(n: int) -> int:
    """Length of Σ's rows when they must hold ``n`` states: a little longer than ``n`` and an odd number of
    64-byte cache lines.

    The slack (1/16, at least 8) makes the filter re-lay Σ once per ``n/32`` new landmarks (amortised
    O(n) each) while an update streams at most ~1/16 more than Σ. The odd number of lines keeps a block of
    rows from falling into the same cache sets: rows of 1024 doubles (8 kB apart) make the Σ pass 2x slower.
    """
    lines = -(-(n + max(8, n // 16)) // 8)
    return 8 * (lines + 1 - lines % 2)


def lay_out(store: np.ndarray, P: np.ndarray, n: int, ld: int) -> np.ndarray:
    """``P[:n, :n]`` copied to the start of the flat ``store`` as a C-contiguous ``(ld, ld)`` array, zero
    elsewhere, which is returned. O(n²); ``store`` may be the buffer ``P`` already lives in."""
    active = P[:n, :n].copy()
    out = store[: ld * ld].reshape(ld, ld)
    out[:n, :n] = active
    out[:n, n:] = 0.0
    out[n:] = 0.0
    return out


def joseph_update(P: np.ndarray, K: np.ndarray, H_nu: np.ndarray, cols: list, Q: np.ndarray,
                  out: np.ndarray) -> None:
    """``out ← (I−KH) P (I−KH)ᵀ + K Q Kᵀ``, exactly symmetric, with ``H`` nonzero in ``cols`` only — O(n²).

    ``P`` is not modified, so the caller can check ``out`` before committing it.
    """
    HP = H_nu @ P[cols, :]                           # 2 x n  = H P
    np.matmul(K, HP, out=out)
    np.subtract(P, out, out=out)                     # A = (I - KH) P
    AHt = out[:, cols] @ H_nu.T                      # n x 2  = A Hᵀ
    out -= (AHt - K @ Q) @ K.T                       # A - A Hᵀ Kᵀ + K Q Kᵀ
    out += out.T.copy()                              # restore the exact symmetry lost to rounding
    out *= 0.5


def all_finite(*arrays: np.ndarray) -> bool:
    """Every entry of every array finite."""
    # logical_and.reduce is what ndarray.all() calls, without its Python-level wrapper (run on every step)
    for a in arrays:
        if not np.logical_and.reduce(np.isfinite(a), axis=None):
            return False
    return True
