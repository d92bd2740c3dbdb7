"""The one interface every association rule serves: per frame, decide; then update the filter.

``assoc.associate(slam, observations)`` returns one :class:`Decision` per observation ``(id, r, φ)``: a
landmark id, :data:`NEW` or :data:`REJECT`, without changing the state. ``assoc.process(slam, observations)``
applies the decisions (``EKFSLAM.update``, new landmarks under fresh ids) and then the landmark-quality
rule of :mod:`ekfslam_edu.association.landmark_quality`. :class:`GeometricAssociation` holds what the
id-free rules share: the χ²(2) gate, Table 10.2's new-landmark threshold α and the likelihood-ratio test.
The rules themselves are in :mod:`ekfslam_edu.association.rules` and :mod:`ekfslam_edu.association.jcbb`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.association.compatibility import chi2_threshold
from ekfslam_edu.association.landmark_quality import LandmarkQuality, TentativeLandmarks
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.util.validate import nonnegative_scalar, open_probability

#: Decision: the observation starts a new landmark.
NEW = "new"
#: Decision: the observation is not used (gated out, or ambiguous).
REJECT = "reject"


class Decision(NamedTuple):
    """What to do with one observation: ``target`` is a landmark id, :data:`NEW` or :data:`REJECT`."""

    target: object
    r: float
    phi: float


@dataclass(frozen=True)
class Outcome:
    """One observation after :meth:`Association.process`: the decision and what the filter did."""

    observation_index: int
    target: object              # landmark id, NEW or REJECT (as decided)
    landmark_id: int | None     # the landmark updated or created (None if rejected)
    result: object = None       # the filter's UpdateResult (None if rejected)


def _ratio(v, name: str):
    """``None`` (test off) or a likelihood ratio ≥ 1 (``inf``: any second compatible landmark refuses)."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) or math.isnan(v) or v < 1.0:
        raise ValueError(f"{name} must be None or a number >= 1, got {v!r}")
    return float(v)


def decide(d2_row: ArrayLike, match_gate: float, alpha: float) -> int | str:
    """Table 10.2's rule for one observation, given its ``d²`` to every landmark (a 1-D array).

    The nearest landmark's index when its ``d² ≤ match_gate``; else :data:`NEW` when the nearest
    ``d² > α`` (or there is no landmark at all); else :data:`REJECT`.
    """
    d2_row = np.asarray(d2_row, dtype=float).reshape(-1)
    if d2_row.size == 0:
        return NEW
    j = int(np.argmin(d2_row))
    if d2_row[j] <= match_gate:
        return j
    return NEW if d2_row[j] > alpha else REJECT


class Association:
    """Base: per-frame association, then the filter updates, then the landmark-quality rule.

    Subclasses implement :meth:`associate`. :meth:`process` applies the decisions to the filter in
    the observations' order: a landmark id → ``slam.update(id, r, φ)``; :data:`NEW` → a new landmark
    under a fresh id (``first_new_id``, ``first_new_id + 1``, …, never reused); :data:`REJECT` → nothing.
    """

    name = "base"

    def __init__(self, quality: LandmarkQuality | None = None, first_new_id: int = 0):
        if quality is not None and not isinstance(quality, LandmarkQuality):
            raise TypeError(f"quality must be a LandmarkQuality or None, got {type(quality).__name__}")
        self.quality = quality
        self.first_new_id = int(first_new_id)
        self.reset()

    def reset(self) -> None:
        """Forget everything about a previous run (new-landmark ids, provisional landmarks, frame count)."""
        self._next_id = self.first_new_id
        self.frame = 0
        if self.quality is not None:
            self.quality.reset()

    def associate(self, slam: EKFSLAM, observations: Sequence[tuple]) -> list[Decision]:   # pragma: no cover
        """Decide for each observation ``(marker_id, r, φ)``; the state is not changed."""
        raise NotImplementedError

    def new_landmark_id(self, slam: EKFSLAM) -> int:
        while self._next_id in slam.landmark_ids:
            self._next_id += 1
        lid = self._next_id
        self._next_id += 1
        return lid

    def after_frame(self, slam: EKFSLAM) -> list[int]:
        """The landmark-quality rule after a frame's updates; returns the landmark ids removed."""
        gone = [] if self.quality is None else self.quality.after_frame(slam, self.frame)
        self.frame += 1
        return gone

    def finish(self, slam: EKFSLAM) -> list[int]:
        """End of the run: landmarks still provisional were never confirmed, so they leave the map.

        (The textbook keeps them on a provisional list, not in the map; see :class:`LandmarkQuality`.)
        """
        return [] if self.quality is None else self.quality.finish(slam)

    def process(self, slam: EKFSLAM, observations: Iterable[tuple]) -> list[Outcome]:
        """Associate one frame's observations, update the filter, apply the quality rule."""
        observations = list(observations)
        decisions = self.associate(slam, observations) if observations else []
        out = []
        for k, d in enumerate(decisions):
            if d.target is REJECT:
                out.append(Outcome(k, REJECT, None, None))
                continue
            if d.target is NEW and isinstance(self.quality, TentativeLandmarks):
                if self.quality.propose(slam, d.r, d.phi, self.frame) != "confirm":
                    out.append(Outcome(k, REJECT, None, None))      # waits on the tentative list (or ambiguous)
                    continue
                lid = self.new_landmark_id(slam)
                res = slam.update(lid, d.r, d.phi)
            elif d.target is NEW:
                lid = self.new_landmark_id(slam)
                res = slam.update(lid, d.r, d.phi)
                if self.quality is not None:
                    self.quality.created(lid, self.frame)
            else:
                lid = d.target
                new = lid not in slam.landmark_ids
                res = slam.update(lid, d.r, d.phi)
                if self.quality is not None:
                    if new:
                        self.quality.created(lid, self.frame)
                    elif res.accepted:
                        self.quality.observed(lid)
            out.append(Outcome(k, d.target, lid, res))
        self.after_frame(slam)
        return out


class GeometricAssociation(Association):
    """Shared parameters of the id-free rules: the χ²(2) gate, the new-landmark threshold α and the
    likelihood-ratio (ambiguity) test."""

    def __init__(self, gate_probability: float = 0.99, alpha: float | None = None,
                 quality: LandmarkQuality | str | None = "default", first_new_id: int = 0,
                 ambiguity_ratio: float | None = None):
        self.gate_probability = open_probability(gate_probability, "gate_probability")
        # the likelihood-ratio test against a second compatible landmark (None or inf: off)
        self.ambiguity_ratio = _ratio(ambiguity_ratio, "ambiguity_ratio")
        self.log_ratio = math.inf if self.ambiguity_ratio is None else math.log(self.ambiguity_ratio)
        self.gate = chi2_threshold(self.gate_probability, 2)
        # default α: well beyond the gate, so an observation just outside it is rejected, not mapped twice
        self.alpha = chi2_threshold(1 - 1e-6, 2) if alpha is None else nonnegative_scalar(alpha, "alpha")
        # a pairing needs d² within the gate and within α: with α below the gate, Table 10.2's rule
        # (new whenever the best d² exceeds α) takes precedence
        self.match_gate = min(self.gate, self.alpha)
        if isinstance(quality, str) and quality == "default":
            quality = LandmarkQuality()
        super().__init__(quality, first_new_id)

    def is_ambiguous(self, ll_row: Sequence[float], d2_row: Sequence[float], j: int) -> bool:
        """Is pairing with slot ``j`` ambiguous? True when another landmark is inside the gate too and
        the likelihood ratio of the two is below ``ambiguity_ratio`` (an *unique-compatibility* /
        sequential likelihood-ratio test: Bar-Shalom & Fortmann 1988, ch. 6; Neira & Tardós 2001, II;
        Bailey 2002, 4.2: refuse a pairing another landmark explains nearly as well)."""
        if self.ambiguity_ratio is None:
            return False
        others = [k for k in range(len(d2_row)) if k != j and d2_row[k] <= self.match_gate]
        return bool(others) and ll_row[j] - max(ll_row[k] for k in others) < self.log_ratio

    def unpaired(self, d2_row: ArrayLike) -> str:
        """Thrun's Table 10.2 rule for an observation left unpaired: new if the best d² exceeds α."""
        return NEW if decide(d2_row, -math.inf, self.alpha) is NEW else REJECT
