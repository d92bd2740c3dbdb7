"""The filter's state storage: preallocated buffers, the index of every block, and read-only views.

``X = [ξ, b, m_1, (e_1), …, m_N, (e_N)]``: the pose ``ξ`` (3 rows), the bias block ``b`` (0, 4 or 6 rows, its
own index: rows ``3 … head − 1``) and the landmarks in the order first seen (2 rows each, from row ``head``).
A landmark may carry a block of its own measurement error ``e_i`` (2 rows right after it, the coloured noise of
:mod:`~ekfslam_edu.filter.coloured`), with its own index too (:meth:`StateStore.error_index`): the landmarks'
index (``_slots``) holds landmarks only, so no view has anything to hide. Both index 2-row *slots* of the map
region (row ``head + 2 · slot``). The mean and covariance live in buffers that grow geometrically
(:func:`ekfslam_edu.filter.numerics.lay_out`); every view is a copy. :class:`~ekfslam_edu.filter.slam.EKFSLAM`
is the filter on top.
"""

from __future__ import annotations

import math

import numpy as np

from ekfslam_edu.filter import numerics
from ekfslam_edu.filter.bias import BIAS_NAMES
from ekfslam_edu.util.validate import marker_id as check_marker_id

POSE_DIM = 3
LANDMARK_DIM = 2


def _add_pending(P: np.ndarray, pending: tuple[float, float, int]) -> None:
    g0, g1, n = pending
    heading = P[2, 3:n]
    P[0, 3:n] += g0 * heading
    P[1, 3:n] += g1 * heading
    P[3:n, 0] = P[0, 3:n]
    P[3:n, 1] = P[1, 3:n]


class StateStore:
    """The buffers and views of a filter's state (``_mu``, ``_cov``, ``_n``, ``_slots``, ``_error_slots``, ``_head``)."""

    def _allocate(self, pose: np.ndarray, pose_cov: np.ndarray, bias, capacity: int) -> None:
        """Buffers for ``capacity`` landmarks after the pose and the bias block ``bias`` (or ``None``)."""
        self._head = POSE_DIM + (0 if bias is None else bias.dim)   # rows before the first landmark
        size = self._head + LANDMARK_DIM * capacity
        self._pending, self._cross_bound = None, None   # the predictions' deferred G_ξ product (see _cov)
        self._mu = np.zeros(size)
        self._store = np.zeros(numerics.row_length(size) ** 2)   # Σ: a C-contiguous (ld, ld) array at its start
        ld = numerics.row_length(self._head)
        self._cov = self._store[: ld * ld].reshape(ld, ld)
        self._mu[:3] = pose
        self._cov[:3, :3] = pose_cov
        if bias is not None:
            self._mu[3:self._head] = bias.prior_mean
            self._cov[3:self._head, 3:self._head] = np.diag(np.square(bias.prior_std))
        self._n = self._head        # active state dimension
        self._slots: dict[int, int] = {}   # marker id -> landmark slot (0, 1, …) in order first seen
        self._error_slots: dict[int, int] = {}   # marker id -> slot of that landmark's error block, if it has one
        self._scratch = None                    # n x n work space, only for the Joseph form
        self._cross_buffer = np.empty((2, size))   # the prediction's new x, y rows of Σ_ξm
        self._g, self._cross_views = np.zeros((2, 1)), None   # G_ξ's heading column; the views (_cross_now)

    # ------------------------------------------------------------ Σ, with the robot-map block brought up to date
    # A run of predictions multiplies Σ_ξm by G_ξ = I + g e_θᵀ each step (eq. 6). g has no heading entry and the
    # heading row Σ_θm is left as it is, so k steps are one product, Σ_ξm + (g_1 + … + g_k) Σ_θm: the prediction
    # (EKFSLAM._predict_blocks) only adds up g in ``_pending``, and every access to ``_cov`` applies the sum
    # first — the O(n) pass is paid once per observation instead of once per encoder step. ``_P`` is the buffer
    # itself, for the prediction and the pose block (never deferred).
    @property
    def _cov(self) -> np.ndarray:
        if self._pending is not None:
            self._apply_pending()
        self._cross_bound = None                # whoever reads Σ may write it
        return self._P

    @_cov.setter
    def _cov(self, value: np.ndarray) -> None:
        if self._pending is not None:
            self._apply_pending()
        self._P, self._cross_bound = value, None

    def _apply_pending(self) -> None:
        """``Σ_ξm ← Σ_ξm + g Σ_θm`` with the predictions' summed ``g`` (and ``Σ_mξ`` its mirror)."""
        pending = self._pending
        self._pending, self._cross_bound = None, None
        _add_pending(self._P, pending)

    def _current_cov(self) -> np.ndarray:
        """A copy of Σ with the pending sum applied to the copy: a view that leaves the filter exactly as it was
        (reading the covariance, as a recorder does, does not change the run's round-off)."""
        C = self._P[: self._n, : self._n].copy()
        if self._pending is not None:
            _add_pending(C, self._pending)
        return C

    def _defer_cross(self, g0: float, g1: float, n: int) -> bool:
        """Add the prediction's ``g`` to the pending sum if ``|Σ_ξm| + |Σ g| |Σ_θm|`` (entry by entry, bounded by
        the maxima at the last application) is finite, so applying it later cannot overflow; else ``False``."""
        bound = self._cross_maxima(n)
        pending = self._pending
        a0, a1 = (g0, g1) if pending is None else (pending[0] + g0, pending[1] + g1)
        if not math.isfinite(bound[0] + max(abs(a0), abs(a1)) * bound[1]):
            return False
        self._pending = (a0, a1, n)
        return True

    def _cross_maxima(self, n: int) -> tuple[float, float]:
        """The maxima of ``|Σ_ξm|`` and ``|Σ_θm|`` that bound the pending sum (re-read, after applying the sum, when
        Σ was read, maybe written, since)."""
        if self._cross_bound is None:
            if self._pending is not None:
                self._apply_pending()
            self._cross_bound = (float(np.abs(self._P[:2, 3:n]).max()), float(np.abs(self._P[2, 3:n]).max()))
        return self._cross_bound

    def _cross_now(self, g0: float, g1: float, n: int) -> bool:
        """``Σ_ξm ← G_ξ Σ_ξm`` applied now (after the pending sum) through a buffer; ``False``, with Σ_ξm left as
        it was and the new rows in ``_cross_buffer``, if any entry overflows."""
        if self._pending is not None:
            self._apply_pending()
        P, views = self._P, self._cross_views
        if views is None or views[0] != n or views[1] is not P:  # the views change only as the state grows
            buf = self._cross_buffer[:, :n - 3]
            views = self._cross_views = (n, P, buf, buf.T, P[2, 3:n], P[:2, 3:n], P[3:n, :2])
        _, _, buf, buf_t, heading_row, top, left = views
        g = self._g
        g[0, 0], g[1, 0] = g0, g1
        with np.errstate(over="ignore", invalid="ignore"):
            np.multiply(g, heading_row, out=buf)
            buf += top
            total = np.add.reduce(buf, axis=None)
        if not math.isfinite(total):                        # a finite sum: all finite (else look at each)
            return False
        top[...] = buf
        left[...] = buf_t
        self._cross_bound = None
        return True

    def __getstate__(self) -> dict:
        # a copy (copy.deepcopy, pickle) rebuilds the prediction's views of its own Σ (numpy copies views apart)
        return {**self.__dict__, "_cross_views": None}

    # ------------------------------------------------------------ read-only views (copies)
    @property
    def n_landmarks(self) -> int:
        return len(self._slots)

    @property
    def state_dim(self) -> int:
        return self._n

    @property
    def mean(self) -> np.ndarray:
        """A copy of the state mean ``X`` (length ``3 + 2N``, plus the bias block's rows after the pose and any
        landmark's error block)."""
        return self._mu[: self._n].copy()

    @property
    def cov(self) -> np.ndarray:
        """A copy of the state covariance ``Σ`` (``(3+2N) x (3+2N)``, plus the bias and error blocks)."""
        return self._current_cov()

    @property
    def pose(self) -> np.ndarray:
        return self._mu[:3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        return self._P[:3, :3].copy()           # the pose block is never deferred

    @property
    def bias(self) -> dict[str, float]:
        """The bias estimates ``{name: value}`` (:data:`~ekfslam_edu.filter.bias.BIAS_NAMES`; empty without a block)."""
        return dict(zip(BIAS_NAMES, self._mu[3:self._head].tolist(), strict=False))

    @property
    def bias_cov(self) -> np.ndarray:
        return self._P[3:self._head, 3:self._head].copy()     # not in the deferred block

    @property
    def landmark_ids(self) -> list[int]:
        """Marker ids in state order (the order first seen)."""
        return list(self._slots)

    @property
    def landmarks(self) -> dict[int, np.ndarray]:
        """``{marker_id: (m_x, m_y)}`` for every mapped marker."""
        return {mid: self._mu[self._index(mid): self._index(mid) + 2].copy() for mid in self._slots}

    def index(self, marker_id: int) -> int:
        """Row of ``m_x`` of ``marker_id`` in the state vector (``m_y`` is the next row)."""
        marker_id = check_marker_id(marker_id)
        if marker_id not in self._slots:
            raise KeyError(f"marker {marker_id} is not in the map (known: {sorted(self._slots)})")
        return self._index(marker_id)

    def _index(self, marker_id: int) -> int:
        return self._head + LANDMARK_DIM * self._slots[marker_id]

    def has_error_block(self, marker_id: int) -> bool:
        """Whether landmark ``marker_id`` carries a measurement-error block (coloured noise)."""
        return int(marker_id) in self._error_slots

    def error_index(self, marker_id: int) -> int:
        """Row of ``e_r`` of landmark ``marker_id``'s error block (``e_φ`` is the next row); ``KeyError`` if it has none."""
        marker_id = check_marker_id(marker_id)
        if marker_id not in self._error_slots:
            raise KeyError(f"marker {marker_id} has no error block (known: {sorted(self._error_slots)})")
        return self._error_index(marker_id)

    def _error_index(self, marker_id: int) -> int:
        return self._head + LANDMARK_DIM * self._error_slots[marker_id]

    def _append_error_block(self, marker_id: int) -> int:
        """Index the two rows at ``n`` (already filled by the caller, ``_n`` not yet moved) as ``marker_id``'s
        error block; returns their first row."""
        n = self._n
        self._error_slots[int(marker_id)] = (n - self._head) // LANDMARK_DIM
        self._n = n + LANDMARK_DIM
        return n

    def landmark_cov(self, marker_id: int) -> np.ndarray:
        i = self.index(marker_id)
        return self._P[i:i + 2, i:i + 2].copy()                # not in the deferred block

    def remove_landmark(self, marker_id: int) -> None:
        """Delete a landmark from the state (its rows and columns of ``X`` and ``Σ``, and its error block's if
        it has one), O(n²).

        Marginalising a Gaussian is just dropping its rows and columns; data association uses it to
        discard provisional landmarks that were never confirmed (Probabilistic Robotics, 10.3.3).
        """
        self.index(marker_id)
        marker_id = int(marker_id)
        self._drop_slot(self._slots.pop(marker_id))
        if marker_id in self._error_slots:
            self._drop_slot(self._error_slots.pop(marker_id))
        self._removed(marker_id)

    def _drop_slot(self, removed: int) -> None:
        """Drop the two rows of map slot ``removed`` (already out of the indexes); later slots move up one."""
        i, n = self._head + LANDMARK_DIM * removed, self._n
        keep = np.r_[0:i, i + 2:n]
        self._mu[:n - 2] = self._mu[keep]
        self._cov[:n - 2, :n - 2] = self._cov[np.ix_(keep, keep)]
        self._mu[n - 2:n] = 0.0
        self._cov[n - 2:n, :] = 0.0
        self._cov[:, n - 2:n] = 0.0
        for index in (self._slots, self._error_slots):
            for mid, slot in index.items():
                if slot > removed:
                    index[mid] = slot - 1
        self._n = n - 2

    def _joseph_scratch(self, n) -> np.ndarray:
        if self._scratch is None or self._scratch.shape[0] < n:
            self._scratch = np.empty((self._cov.shape[0], self._cov.shape[0]))
        return self._scratch[:n, :n]

    def _grow(self) -> None:
        """Room for one more landmark: Σ re-laid with longer rows, in a store of double the capacity once
        the store is full (both amortised O(n) per landmark; no per-landmark vstack)."""
        n, size, store = self._n, self._mu.size, self._store
        if n + LANDMARK_DIM > size:
            size = self._head + 2 * (size - self._head)
            mu, store = np.zeros(size), np.zeros(numerics.row_length(size) ** 2)
            mu[:n] = self._mu[:n]
            self._mu, self._cross_buffer, self._cross_views = mu, np.empty((2, size)), None
        self._cov = numerics.lay_out(store, self._cov, n, numerics.row_length(n + LANDMARK_DIM))
        self._store, self._scratch = store, None

    def _removed(self, marker_id: int) -> None:
        """A landmark left the state (the filter's hook)."""
