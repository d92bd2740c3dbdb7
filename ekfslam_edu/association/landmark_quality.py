"""Landmark existence: is a new landmark real? (Probabilistic Robotics 10.3.3, "provisional landmark list").

An associator (:mod:`ekfslam_edu.association.rules`, :mod:`ekfslam_edu.association.jcbb`) that founds a landmark for every observation it cannot
pair leaves one spurious landmark per bad observation. The textbook's existence test: a new landmark
is provisional until it has been re-observed; one not confirmed in time is dropped.

- :class:`LandmarkQuality` — the provisional landmark is in the filter's state from its first
  observation; confirmed after ``min_observations`` frames, removed
  (:meth:`ekfslam_edu.filter.slam.EKFSLAM.remove_landmark`) if ``window`` frames pass first.
- :class:`TentativeLandmarks` — the same counter rule with the provisional landmarks kept *out* of the
  state (a tentative list in world coordinates), so a tentative landmark corrects neither the pose nor
  the map until it is confirmed.

:meth:`ekfslam_edu.association.interface.Association.process` calls :meth:`~LandmarkQuality.created`,
:meth:`~LandmarkQuality.observed` and :meth:`~LandmarkQuality.after_frame` (or
:meth:`TentativeLandmarks.propose` for a new observation); a frame is one call of it.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.util.validate import open_probability, positive_int
from ekfslam_edu.association.compatibility import chi2_threshold
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.models.measurement import inverse_observe


class LandmarkQuality:
    """Provisional landmarks (Probabilistic Robotics 10.3.3): confirm by re-observation or remove.

    A landmark created by the associator is provisional. It is confirmed once it has been observed
    in ``min_observations`` frames (its creation counts as one); if ``window`` frames pass since its
    creation without that, :meth:`after_frame` removes it from the filter's state. Frames are the
    calls of :meth:`ekfslam_edu.association.interface.Association.process` (every camera frame of the room run, every measurement time
    of MR.CLAM).

    Parameters
    ----------
    window : int
        Frames a provisional landmark has to be confirmed (≥ 1).
    min_observations : int
        Frames with an observation of the landmark needed to confirm it (≥ 1; 1 confirms at once).
    """

    def __init__(self, window: int = 20, min_observations: int = 3):
        self.window = positive_int(window, "window")
        self.min_observations = positive_int(min_observations, "min_observations")
        self.reset()

    def reset(self) -> None:
        self._created: dict[int, int] = {}     # provisional landmark id -> frame of its creation
        self._seen: dict[int, int] = {}        # provisional landmark id -> frames it was observed in
        self.removed: list[int] = []

    def created(self, landmark_id: int, frame: int) -> None:
        self._created[landmark_id] = frame
        self._seen[landmark_id] = 1

    def observed(self, landmark_id: int) -> None:
        if landmark_id in self._seen:
            self._seen[landmark_id] += 1

    @property
    def provisional(self) -> list[int]:
        return list(self._created)

    def after_frame(self, slam: EKFSLAM, frame: int) -> list[int]:
        """Confirm or remove provisional landmarks; return the ids removed in this frame."""
        gone = []
        for lid in list(self._created):
            if self._seen[lid] >= self.min_observations:
                del self._created[lid], self._seen[lid]          # confirmed: a normal landmark from now on
            elif frame - self._created[lid] >= self.window:
                del self._created[lid], self._seen[lid]
                if lid in slam.landmark_ids:
                    slam.remove_landmark(lid)
                gone.append(lid)
        self.removed.extend(gone)
        return gone

    def finish(self, slam: EKFSLAM) -> list[int]:
        """End of the run: remove the landmarks still provisional (never confirmed); return their ids."""
        gone = [lid for lid in self.provisional if lid in slam.landmark_ids]
        for lid in gone:
            slam.remove_landmark(lid)
        self._created.clear()
        self._seen.clear()
        self.removed.extend(gone)
        return gone


class TentativeLandmarks(LandmarkQuality):
    """Conservative initialisation: a new landmark waits on a tentative list, outside the filter's state.

    The textbook's provisional list (Probabilistic Robotics 10.3.3) with its counter rule, kept out of
    the EKF (as in Dissanayake et al., IEEE T-RA 17(3), 2001, VI.B, and Leonard & Durrant-Whyte's
    track initiation): an observation that the associator calls :data:`~ekfslam_edu.association.interface.NEW` becomes a tentative point
    ``m = g(ξ, z)`` with ``Σ_m = G_p Σ_ξ G_pᵀ + G_z Q G_zᵀ`` (eq. 17-20). A later :data:`~ekfslam_edu.association.interface.NEW`
    observation whose world point is inside the χ²(2) gate of exactly one tentative point counts as a
    re-observation of it; at ``min_observations`` frames (its creation counts as one) the landmark is
    confirmed and enters the state from that observation (eq. 17-20). Until then it has no state, so it
    neither corrects the robot pose nor the map; a wrong one costs nothing. One compatible with two
    tentative points is refused (ambiguous); points not confirmed within ``window`` frames are dropped.

    Parameters
    ----------
    window, min_observations
        As for :class:`LandmarkQuality`.
    gate_probability : float
        In (0, 1): the χ²(2) gate between an observation's world point and a tentative point.
    """

    def __init__(self, window: int = 20, min_observations: int = 3, gate_probability: float = 0.99):
        self.gate = chi2_threshold(open_probability(gate_probability, "gate_probability"), 2)
        super().__init__(window, min_observations)

    def reset(self) -> None:
        super().reset()
        self.candidates: list[dict] = []      # {"m", "P", "created", "seen", "last"}
        self.dropped = 0                      # tentative points never confirmed

    def world_point(self, slam: EKFSLAM, r: float, phi: float) -> tuple[np.ndarray, np.ndarray]:
        """``(m, Σ_m)`` of an observation from the current pose (eq. 17-20; the pose's own uncertainty included)."""
        m, G_p, G_z = inverse_observe(slam.pose, r, phi)
        P = G_p @ slam.pose_cov @ G_p.T + G_z @ slam.noise(r, phi) @ G_z.T
        return np.asarray(m, dtype=float), 0.5 * (P + P.T)

    def propose(self, slam: EKFSLAM, r: float, phi: float, frame: int) -> str:
        """A :data:`~ekfslam_edu.association.interface.NEW` observation: ``"confirm"`` (create the landmark now), ``"tentative"`` (kept on
        the list) or ``"ambiguous"`` (two tentative points could have made it; not used)."""
        m, P = self.world_point(slam, r, phi)
        hits = []
        for c in self.candidates:
            d = m - c["m"]
            if float(d @ np.linalg.solve(P + c["P"], d)) <= self.gate:
                hits.append(c)
        if len(hits) >= 2:
            return "ambiguous"
        if not hits:
            self.candidates.append({"m": m, "P": P, "created": frame, "seen": 1, "last": frame, "n": 1})
            return "tentative"
        c = hits[0]
        c["n"] += 1
        c["m"] = c["m"] + (m - c["m"]) / c["n"]     # running mean of the world points; Σ: the latest one's
        c["P"] = P
        if c["last"] != frame:
            c["seen"] += 1
            c["last"] = frame
        if c["seen"] >= self.min_observations:
            self.candidates = [o for o in self.candidates if o is not c]
            return "confirm"
        return "tentative"

    @property
    def provisional(self) -> list[int]:
        return []                              # nothing provisional is ever in the state

    def after_frame(self, slam: EKFSLAM, frame: int) -> list[int]:
        """The counter rule: tentative points not confirmed within ``window`` frames are dropped."""
        keep = [c for c in self.candidates if frame - c["created"] < self.window]
        self.dropped += len(self.candidates) - len(keep)
        self.candidates = keep
        return []

