"""Data association: which mapped landmark did each observation come from? (Probabilistic Robotics 10.3).

The filter (:class:`ekfslam_edu.slam.EKFSLAM`) assumes known association: every observation carries
the id of its marker. When ids are missing (reflectors, poles, lidar corners) or wrong (a misread
ArUco or MR.CLAM barcode), something must decide per frame, from the geometry alone, which landmark
each observation ``z_i = (r_i, φ_i)`` belongs to, whether it is a new landmark, or whether it should
be dropped. One small interface serves the pipeline for every such rule::

    assoc = make_association("jcbb")                 # or KnownAssociation(), NearestNeighbour(...)
    for each frame:
        decisions = assoc.associate(slam, observations)   # [(landmark_id | NEW | REJECT, r, φ)], no state change
        ...or, doing the updates too:
        outcomes = assoc.process(slam, observations)      # associate → EKFSLAM.update → after_frame

The rules:

- :class:`KnownAssociation` — the ids as given (today's filter, bit for bit), optionally with the
  Mahalanobis χ² gate that catches misread ids.
- :class:`NearestNeighbour` — maximum likelihood (Thrun, Burgard, Fox, *Probabilistic Robotics*,
  Table 10.2): the landmark with the smallest Mahalanobis distance ``d² = νᵀ S⁻¹ ν``, accepted when
  ``d²`` passes the χ²(2) gate; a new landmark when the best ``d²`` exceeds the new-landmark threshold α
  (Table 10.2's α); in between the observation is rejected (too far to match, too close to be sure it
  is new).
- :class:`JCBB` — joint compatibility branch and bound (Neira & Tardós, IEEE T-RA 17(6), 2001): the
  largest set of pairings of one frame's observations that is *jointly* compatible, i.e. whose stacked
  innovation passes a χ²(2k) test with the full joint covariance (cross terms through the shared
  robot pose included); individual compatibility (the χ²(2) gate) pre-selects the candidates.
- :class:`LandmarkQuality` — the textbook's landmark existence test (10.3.3, "provisional landmark
  list"): a new landmark is provisional until it has been seen in ``min_observations`` frames; one not
  confirmed within ``window`` frames of its creation is removed from the state
  (:meth:`EKFSLAM.remove_landmark`), so one bad observation does not leave a spurious landmark.
- :class:`TentativeLandmarks` — the same counter rule with the provisional landmarks kept *out* of the
  state (a tentative list in world coordinates): a tentative landmark corrects neither the pose nor the
  map until it is confirmed.

Robustness where the sensor is ambiguous (close landmarks, e.g. MR.CLAM's tube clusters):

- the likelihood-ratio (unique-compatibility) test: a pairing that a second landmark explains nearly
  as well is rejected instead of guessed (``ambiguity_ratio``; for JCBB against jointly compatible
  rival hypotheses);
- Table 10.2's α: no new landmark inside the gate of an existing one (rejected instead);
- optionally, mutual exclusion in a frame (``JCBB(crowd_rule=True)``).

Limits (measured, see the chapter): these rules turn a wrong pairing into a rejection only when the
rival landmark is in the map and inside the gate. When the filter's pose has drifted by more than the
gap between two landmarks and is overconfident about it (MR.CLAM: heading RMSE 7-28° with known
ids on robots 1-5, pose NEES 15-580 instead of 3), the right landmark falls outside the gate and its neighbour inside, with
no rival; no test within a frame sees that, and on MR.CLAM the id-free rules stay far from known ids.

:class:`AssociationLog` scores an associator against ground-truth ids (precision, recall, spurious
and missed landmarks, map error); :func:`inject_misread_ids` makes wrong ids for the gate experiment.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ekfslam_edu import metrics
from ekfslam_edu._validate import finite_scalar, nonnegative_scalar
from ekfslam_edu.geometry import wrap_angle
from ekfslam_edu.slam import EKFSLAM

#: Decision: the observation starts a new landmark.
NEW = "new"
#: Decision: the observation is not used (gated out, or ambiguous).
REJECT = "reject"

CHOICES = ("known", "nn", "jcbb")

#: JCBB's default likelihood ratio a pairing must beat every jointly compatible rival by: 100:1, the
#: "decisive" step of Jeffreys' evidence scale (not tuned: the room run and MR.CLAM Dataset 6 robot 3,
#: the only runs it was checked on, served to verify it). Room: unchanged, 99.93 % precision, 24/24.
#: Robot 3 (noise.json with the fitted biases and command latency): precision 56 → 73 %, spurious
#: landmarks 25 → 11; ``inf`` (strict unique compatibility) gave 81 % and 12, λ = 10 80 % and 13. The
#: MR.CLAM map stays ≈ 11× known's aligned RMSE either way: see the module docstring's limits.
DEFAULT_AMBIGUITY_RATIO = 100.0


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


# ------------------------------------------------------------------ parameter checks
def _probability(p, name: str) -> float:
    p = finite_scalar(p, name)
    if not 0.0 < p < 1.0:
        raise ValueError(f"{name} must lie in (0, 1), got {p}")
    return p


def _ratio(v, name: str):
    """``None`` (test off) or a likelihood ratio ≥ 1 (``inf``: any second compatible landmark refuses)."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) or math.isnan(v) or v < 1.0:
        raise ValueError(f"{name} must be None or a number >= 1, got {v!r}")
    return float(v)


def _positive_int(v, name: str) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral) or v < 1:
        raise ValueError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


def chi2_threshold(probability: float, dof: int) -> float:
    """The χ²(``dof``) quantile at ``probability``: a correct innovation stays below it that often."""
    return metrics.chi2_ppf(probability, dof)      # scipy's χ² quantile, without importing scipy.stats


def mahalanobis2(z, z_hat, S) -> float:
    """``d² = νᵀ S⁻¹ ν`` with ``ν = z − ẑ``, its bearing wrapped to (−π, π] (eq. 15's innovation).

    χ²(2)-distributed when ``z`` really is an observation of the landmark predicted as ``(ẑ, S)``.
    """
    nu = np.asarray(z, dtype=float) - np.asarray(z_hat, dtype=float)
    nu[1] = wrap_angle(nu[1])
    return float(nu @ np.linalg.solve(np.asarray(S, dtype=float), nu))


def decide(d2_row, match_gate: float, alpha: float):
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


# ------------------------------------------------------------------ predicted observations of the whole map
@dataclass(frozen=True)
class MapPrediction:
    """Every mapped landmark's predicted observation and the joint covariance of all of them.

    ``z_hat[j]`` = ``h(ξ, m_j)`` (eq. 12, 16); ``HPH`` = ``H Σ Hᵀ`` for the stacked Jacobian
    ``H = [H_1; …; H_N]`` with ``H_j = H_ν,j F_j`` (eq. 13-14), a ``2N x 2N`` matrix whose off-diagonal
    blocks are the correlations between predictions through the shared robot pose and map. The joint
    innovation covariance of a hypothesis pairing observations ``i`` with landmarks ``j_i`` is the
    sub-block of ``HPH`` for ``j_1 … j_k`` plus ``blockdiag(Q_i)``.
    """

    ids: list
    z_hat: np.ndarray     # (N, 2)
    HPH: np.ndarray       # (2N, 2N)

    @classmethod
    def of(cls, slam) -> MapPrediction:
        ids = slam.landmark_ids
        mu, P = slam.mean, slam.cov
        n, N = mu.size, len(ids)
        H = np.zeros((2 * N, n))
        z_hat = np.empty((N, 2))
        x, y, th = mu[:3]
        for j, mid in enumerate(ids):
            i = slam.index(mid)
            dx, dy = mu[i] - x, mu[i + 1] - y
            q = dx * dx + dy * dy
            r = math.sqrt(q)
            z_hat[j] = r, wrap_angle(math.atan2(dy, dx) - th)
            rows = H[2 * j:2 * j + 2]
            rows[:, :3] = [[-dx / r, -dy / r, 0.0], [dy / q, -dx / q, -1.0]]       # eq. 13, robot block
            rows[:, i:i + 2] = [[dx / r, dy / r], [-dy / q, dx / q]]              # eq. 13, landmark block
        HPH = H @ P @ H.T
        return cls(ids, z_hat, 0.5 * (HPH + HPH.T))

    def innovations(self, z: np.ndarray) -> np.ndarray:
        """``ν_ij = z_i - ẑ_j`` for observations ``z`` (M, 2): shape (M, N, 2), bearings wrapped."""
        nu = z[:, None, :] - self.z_hat[None, :, :]
        nu[..., 1] = wrap_angle(nu[..., 1])
        return nu

    def mahalanobis(self, z: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """Individual ``d²_ij = ν_ijᵀ S_ij⁻¹ ν_ij`` with ``S_ij = H_j Σ H_jᵀ + Q_i``: shape (M, N)."""
        N = len(self.ids)
        if N == 0:
            return np.empty((z.shape[0], 0))
        blocks = np.stack([self.HPH[2 * j:2 * j + 2, 2 * j:2 * j + 2] for j in range(N)])   # (N, 2, 2)
        S = blocks[None, :, :, :] + Q[:, None, :, :]                                       # (M, N, 2, 2)
        nu = self.innovations(z)
        return np.einsum("mni,mnij,mnj->mn", nu, np.linalg.inv(S), nu)

    def log_likelihoods(self, z: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """``ℓ_ij = −½ (d²_ij + ln det S_ij)`` (the Gaussian log-likelihood up to a shared constant): (M, N).

        What the likelihood-ratio ambiguity test compares; ``d²`` alone would ignore that a landmark
        with a wide ``S`` explains any observation poorly (Blackman & Popoli 1999, 6.2).
        """
        N = len(self.ids)
        if N == 0:
            return np.empty((z.shape[0], 0))
        blocks = np.stack([self.HPH[2 * j:2 * j + 2, 2 * j:2 * j + 2] for j in range(N)])
        S = blocks[None, :, :, :] + Q[:, None, :, :]
        nu = self.innovations(z)
        d2 = np.einsum("mni,mnij,mnj->mn", nu, np.linalg.inv(S), nu)
        return -0.5 * (d2 + np.log(np.linalg.det(S)))

    def joint_log_likelihood(self, pairs, z: np.ndarray, Q: np.ndarray):
        """``(D², ℓ)`` of a hypothesis: its joint NIS and ``ℓ = −½ (D² + ln det S)`` with the joint ``S``."""
        k = len(pairs)
        if k == 0:
            return 0.0, 0.0
        idx = np.array([[2 * j, 2 * j + 1] for _, j in pairs]).reshape(-1)
        S = self.HPH[np.ix_(idx, idx)].copy()
        nu = np.empty(2 * k)
        for a, (i, j) in enumerate(pairs):
            S[2 * a:2 * a + 2, 2 * a:2 * a + 2] += Q[i]
            d = z[i] - self.z_hat[j]
            nu[2 * a:2 * a + 2] = d[0], wrap_angle(d[1])
        L = np.linalg.cholesky(S)
        w = np.linalg.solve(L, nu)
        D2 = float(w @ w)
        return D2, -0.5 * (D2 + 2.0 * float(np.sum(np.log(np.diag(L)))))

    def joint_nis(self, pairs, z: np.ndarray, Q: np.ndarray) -> float:
        """Joint ``D² = νᵀ S⁻¹ ν`` of the stacked innovation of ``pairs`` [(obs i, landmark slot j)].

        ``S`` is the full joint covariance (cross terms included), so D² follows χ²(2k) when every
        pairing is right (Neira & Tardós 2001, eq. 9-10).
        """
        k = len(pairs)
        if k == 0:
            return 0.0
        idx = np.array([[2 * j, 2 * j + 1] for _, j in pairs]).reshape(-1)
        S = self.HPH[np.ix_(idx, idx)].copy()
        nu = np.empty(2 * k)
        for a, (i, j) in enumerate(pairs):
            S[2 * a:2 * a + 2, 2 * a:2 * a + 2] += Q[i]
            d = z[i] - self.z_hat[j]
            nu[2 * a:2 * a + 2] = d[0], wrap_angle(d[1])
        L = np.linalg.cholesky(S)
        w = np.linalg.solve(L, nu)
        return float(w @ w)


def _observation_arrays(slam, observations):
    """``z`` (M, 2) and the filter's noise ``Q_i`` at each observation (M, 2, 2) — what ``update`` uses."""
    z = np.array([[float(o[1]), wrap_angle(float(o[2]))] for o in observations], dtype=float).reshape(-1, 2)
    Q = np.array([slam.noise(r, phi) for r, phi in z]).reshape(-1, 2, 2)
    return z, Q


# ------------------------------------------------------------------ the landmark-quality rule
class LandmarkQuality:
    """Provisional landmarks (Probabilistic Robotics 10.3.3): confirm by re-observation or remove.

    A landmark created by the associator is provisional. It is confirmed once it has been observed
    in ``min_observations`` frames (its creation counts as one); if ``window`` frames pass since its
    creation without that, :meth:`after_frame` removes it from the filter's state. Frames are the
    calls of :meth:`Association.process` (every camera frame of the room run, every measurement time
    of MR.CLAM).

    Parameters
    ----------
    window : int
        Frames a provisional landmark has to be confirmed (≥ 1).
    min_observations : int
        Frames with an observation of the landmark needed to confirm it (≥ 1; 1 confirms at once).
    """

    def __init__(self, window: int = 20, min_observations: int = 3):
        self.window = _positive_int(window, "window")
        self.min_observations = _positive_int(min_observations, "min_observations")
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

    def after_frame(self, slam, frame: int) -> list[int]:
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


class TentativeLandmarks(LandmarkQuality):
    """Conservative initialisation: a new landmark waits on a tentative list, outside the filter's state.

    The textbook's provisional list (Probabilistic Robotics 10.3.3) with its counter rule, kept out of
    the EKF (as in Dissanayake et al., IEEE T-RA 17(3), 2001, VI.B, and Leonard & Durrant-Whyte's
    track initiation): an observation that the associator calls :data:`NEW` becomes a tentative point
    ``m = g(ξ, z)`` with ``Σ_m = G_p Σ_ξ G_pᵀ + G_z Q G_zᵀ`` (eq. 17-20). A later :data:`NEW`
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
        self.gate = chi2_threshold(_probability(gate_probability, "gate_probability"), 2)
        super().__init__(window, min_observations)

    def reset(self) -> None:
        super().reset()
        self.candidates: list[dict] = []      # {"m", "P", "created", "seen", "last"}
        self.dropped = 0                      # tentative points never confirmed

    def world_point(self, slam, r: float, phi: float):
        """``(m, Σ_m)`` of an observation from the current pose (eq. 17-20; the pose's own uncertainty included)."""
        from ekfslam_edu.measurement import inverse_observe
        m, G_p, G_z = inverse_observe(slam.pose, r, phi)
        P = G_p @ slam.pose_cov @ G_p.T + G_z @ slam.noise(r, phi) @ G_z.T
        return np.asarray(m, dtype=float), 0.5 * (P + P.T)

    def propose(self, slam, r: float, phi: float, frame: int) -> str:
        """A :data:`NEW` observation: ``"confirm"`` (create the landmark now), ``"tentative"`` (kept on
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

    def after_frame(self, slam, frame: int) -> list[int]:
        """The counter rule: tentative points not confirmed within ``window`` frames are dropped."""
        keep = [c for c in self.candidates if frame - c["created"] < self.window]
        self.dropped += len(self.candidates) - len(keep)
        self.candidates = keep
        return []


# ------------------------------------------------------------------ the interface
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

    def associate(self, slam, observations) -> list[Decision]:   # pragma: no cover - abstract
        """Decide for each observation ``(marker_id, r, φ)``; the state is not changed."""
        raise NotImplementedError

    def new_landmark_id(self, slam) -> int:
        while self._next_id in slam.landmark_ids:
            self._next_id += 1
        lid = self._next_id
        self._next_id += 1
        return lid

    def after_frame(self, slam) -> list[int]:
        """The landmark-quality rule after a frame's updates; returns the landmark ids removed."""
        gone = [] if self.quality is None else self.quality.after_frame(slam, self.frame)
        self.frame += 1
        return gone

    def finish(self, slam) -> list[int]:
        """End of the run: landmarks still provisional were never confirmed, so they leave the map.

        (The textbook keeps them on a provisional list, not in the map; see :class:`LandmarkQuality`.)
        """
        if self.quality is None:
            return []
        gone = [lid for lid in self.quality.provisional if lid in slam.landmark_ids]
        for lid in gone:
            slam.remove_landmark(lid)
        self.quality._created.clear()
        self.quality._seen.clear()
        self.quality.removed.extend(gone)
        return gone

    def process(self, slam, observations) -> list[Outcome]:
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


class KnownAssociation(Association):
    """The ids as given (the course's filter so far).

    Parameters
    ----------
    gate_probability : float, optional
        If given, a re-observation whose Mahalanobis distance to its id's landmark exceeds the χ²(2)
        quantile at this probability is rejected — the gate that catches misread ids. The whole frame
        is judged against the state before the frame (the filter's own ``gate_probability`` instead
        judges each observation after the frame's earlier updates, so the two can differ by a few
        borderline observations). ``None`` (default) uses every observation, exactly as
        ``EKFSLAM.update`` in a loop.
    quality : LandmarkQuality, optional
        Off by default (known ids need no existence test, and the results stay bit for bit).
    """

    name = "known"

    def __init__(self, gate_probability=None, quality=None):
        self.gate = None if gate_probability is None else chi2_threshold(
            _probability(gate_probability, "gate_probability"), 2)
        super().__init__(quality)

    def associate(self, slam, observations) -> list[Decision]:
        out = []
        known = set(slam.landmark_ids)
        for o in observations:
            mid, r, phi = int(o[0]), float(o[1]), float(o[2])
            if self.gate is not None and mid in known:
                z_hat, S = slam.predicted_observation(mid, Q=slam.noise(r, phi))
                if mahalanobis2((r, phi), z_hat, S) > self.gate:
                    out.append(Decision(REJECT, r, phi))
                    continue
            out.append(Decision(mid, r, phi))
        return out


class _GeometricAssociation(Association):
    """Shared parameters of the id-free rules: the χ²(2) gate and the new-landmark threshold α."""

    def __init__(self, gate_probability=0.99, alpha=None, quality="default", first_new_id=0,
                 ambiguity_ratio=None):
        self.gate_probability = _probability(gate_probability, "gate_probability")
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

    def _ambiguous(self, ll_row, d2_row, j: int) -> bool:
        """Is pairing with slot ``j`` ambiguous? True when another landmark is inside the gate too and
        the likelihood ratio of the two is below ``ambiguity_ratio`` (an *unique-compatibility* /
        sequential likelihood-ratio test: Bar-Shalom & Fortmann 1988, ch. 6; Neira & Tardós 2001, II;
        Bailey 2002, 4.2: refuse a pairing another landmark explains nearly as well)."""
        if self.ambiguity_ratio is None:
            return False
        others = [k for k in range(len(d2_row)) if k != j and d2_row[k] <= self.match_gate]
        return bool(others) and ll_row[j] - max(ll_row[k] for k in others) < self.log_ratio

    def _unpaired(self, d2_row) -> str:
        """Thrun's Table 10.2 rule for an observation left unpaired: new if the best d² exceeds α."""
        return NEW if decide(d2_row, -math.inf, self.alpha) is NEW else REJECT


class NearestNeighbour(_GeometricAssociation):
    """Maximum-likelihood association with a χ²(2) gate and a new-landmark threshold α (Table 10.2).

    For each observation the landmark with the smallest Mahalanobis distance ``d²`` wins if
    ``d² ≤ min(gate, α)``; otherwise it is a new landmark when ``d² > α`` and rejected when not. Within one
    frame a landmark is given to at most one observation (the closest pairs first), since one marker
    yields one detection per frame.

    Parameters
    ----------
    gate_probability : float
        In (0, 1): the χ²(2) quantile that individual compatibility uses (default 0.99).
    alpha : float, optional
        ≥ 0: Mahalanobis distance (squared) beyond which an observation founds a new landmark
        (default the χ²(2) quantile at 1 - 10⁻⁶, 27.6).
    quality : LandmarkQuality or None
        The landmark-quality rule (default ``LandmarkQuality()``; :class:`TentativeLandmarks` keeps new
        landmarks out of the state until confirmed).
    ambiguity_ratio : float or None
        ≥ 1: refuse a pairing when a second landmark inside the gate is less than this many times less
        likely (:meth:`_ambiguous`; ``inf``: strict unique compatibility). Default ``None`` (off): on
        MR.CLAM robot 3 the individual gates overlap so often that with λ = 100 only 13 % of the
        observations were used, the pose drifted and precision fell from 64 to 41 % (JCBB's joint
        test, which knows the pose correlation, is where it pays).
    """

    name = "nn"

    def associate(self, slam, observations) -> list[Decision]:
        z, Q = _observation_arrays(slam, observations)
        pred = MapPrediction.of(slam)
        d2 = pred.mahalanobis(z, Q)
        ll = pred.log_likelihoods(z, Q) if self.ambiguity_ratio is not None else None
        target = [None] * len(z)
        refused = [False] * len(z)
        taken = set()
        if d2.size:
            for flat in np.argsort(d2, axis=None):          # greedy: the most compatible pairs first
                i, j = divmod(int(flat), d2.shape[1])
                if d2[i, j] > self.match_gate:
                    break
                if target[i] is None and not refused[i] and j not in taken:
                    if ll is not None and self._ambiguous(ll[i], d2[i], j):
                        refused[i] = True            # ambiguity is a rejection, not a guess
                        continue
                    target[i] = pred.ids[j]
                    taken.add(j)
        return [Decision(target[i] if target[i] is not None else REJECT if refused[i] else self._unpaired(d2[i]),
                         float(z[i, 0]), float(z[i, 1])) for i in range(len(z))]


def jcbb(pred: MapPrediction, z: np.ndarray, Q: np.ndarray, gate: float, joint_probability: float,
         max_nodes: int = 100_000):
    """Joint compatibility branch and bound (Neira & Tardós 2001) over one frame.

    Finds the hypothesis — each observation paired with a distinct landmark or with none — with the
    most pairings whose joint NIS passes ``χ²(2k)`` at ``joint_probability``; ties go to the smaller
    joint NIS. Only individually compatible pairs (``d²_ij ≤ gate``) are candidates. The bound: a branch
    is abandoned when even pairing all remaining observations cannot beat the best, or equal it
    with a smaller NIS (a NIS can only grow as pairings are added).

    Returns
    -------
    pairing : list
        Landmark slot (index into ``pred.ids``) per observation, or ``None``.
    nis : float
        Joint NIS of the best hypothesis (0 for no pairings).
    d2 : (M, N) ndarray
        The individual Mahalanobis distances (for the new-landmark test).
    nodes : int
        Hypotheses examined (the cost the benchmark reports).
    """
    M = z.shape[0]
    d2 = pred.mahalanobis(z, Q)
    cand = [[int(j) for j in np.argsort(d2[i]) if d2[i, j] <= gate] for i in range(M)] if d2.size else [[]] * M
    limits = [0.0] + [chi2_threshold(joint_probability, 2 * k) for k in range(1, M + 1)]
    best = {"pairs": [], "k": 0, "nis": 0.0}
    nodes = 0

    def search(i, pairs, used, nis):
        nonlocal nodes
        nodes += 1
        if i == M:
            k = len(pairs)
            if k > best["k"] or (k == best["k"] and k > 0 and nis < best["nis"]):
                best.update(pairs=list(pairs), k=k, nis=nis)
            return
        if nodes > max_nodes:
            return
        for j in cand[i]:
            if j in used:
                continue
            trial = pairs + [(i, j)]
            d = pred.joint_nis(trial, z, Q)
            if d <= limits[len(trial)]:
                search(i + 1, trial, used | {j}, d)
        # the star branch (observation i unpaired): only if it can still beat or equal-and-improve the best
        k_max = len(pairs) + (M - i - 1)
        if k_max > best["k"] or (k_max == best["k"] and nis < best["nis"]):
            search(i + 1, pairs, used, nis)

    search(0, [], frozenset(), 0.0)
    pairing = [None] * M
    for i, j in best["pairs"]:
        pairing[i] = j
    return pairing, best["nis"], d2, nodes


class JCBB(_GeometricAssociation):
    """Joint compatibility branch and bound (Neira & Tardós 2001) with Table 10.2's new-landmark rule.

    Parameters
    ----------
    gate_probability : float
        In (0, 1): individual compatibility, the χ²(2) pre-gate (default 0.99).
    joint_probability : float
        In (0, 1): the joint χ²(2k) test (default: ``gate_probability``).
    alpha, quality
        As for :class:`NearestNeighbour` (``quality`` may also be a :class:`TentativeLandmarks`).
    ambiguity_ratio : float or None
        ≥ 1: a paired observation is rejected when a rival hypothesis that changes only its landmark is
        jointly compatible too and less than this many times less likely (:meth:`_ambiguous_in_hypothesis`;
        default :data:`DEFAULT_AMBIGUITY_RATIO`; ``inf``: any jointly compatible rival; ``None``: off).
    crowd_rule : bool
        Mutual exclusion (:meth:`_crowded`): an unpaired observation whose gated landmarks are all taken
        in its frame founds a new landmark (default off: on MR.CLAM robot 3 it raised precision from
        73 to 81 % but the spurious landmarks from 11 to 13 and the pose RMSE from 0.8 to 1.2 m).
    """

    name = "jcbb"

    def __init__(self, gate_probability=0.99, joint_probability=None, alpha=None, quality="default",
                 first_new_id=0, ambiguity_ratio=DEFAULT_AMBIGUITY_RATIO, crowd_rule=False):
        super().__init__(gate_probability, alpha, quality, first_new_id, ambiguity_ratio)
        if not isinstance(crowd_rule, (bool, np.bool_)):
            raise TypeError(f"crowd_rule must be a bool, got {type(crowd_rule).__name__}")
        self.crowd_rule = bool(crowd_rule)
        self.joint_probability = self.gate_probability if joint_probability is None else _probability(
            joint_probability, "joint_probability")
        self.last_nodes = 0

    def associate(self, slam, observations) -> list[Decision]:
        z, Q = _observation_arrays(slam, observations)
        pred = MapPrediction.of(slam)
        pairing, _, d2, self.last_nodes = jcbb(pred, z, Q, self.match_gate, self.joint_probability)
        refused = self._ambiguous_in_hypothesis(pred, z, Q, d2, pairing)
        crowded = self._crowded(d2, pairing) if self.crowd_rule else [False] * len(pairing)
        out = []
        for i, j in enumerate(pairing):
            if crowded[i]:
                target = NEW
            elif refused[i]:
                target = REJECT
            else:
                target = pred.ids[j] if j is not None else self._unpaired(d2[i])
            out.append(Decision(target, float(z[i, 0]), float(z[i, 1])))
        return out

    def _crowded(self, d2, pairing) -> list[bool]:
        """Mutual exclusion (one landmark, one detection per frame): an observation left unpaired
        whose gated landmarks are all paired with other observations of the same frame saw a landmark
        not yet in the map, even if it lies inside an existing one's gate (Table 10.2's α would reject
        it, and a cluster of close landmarks would stay one landmark)."""
        used = {j for j in pairing if j is not None}
        out = []
        for i, j in enumerate(pairing):
            gated = set(np.flatnonzero(d2[i] <= self.match_gate).tolist()) if d2.size else set()
            out.append(j is None and bool(gated) and gated <= used)
        return out

    def _ambiguous_in_hypothesis(self, pred, z, Q, d2, pairing) -> list[bool]:
        """Per observation: does JCBB's best hypothesis have a rival in which only this observation's
        landmark changes, that is jointly compatible too and whose likelihood is within ``ambiguity_ratio``
        of the best? Then the frame does not decide it, and the observation is rejected (the
        likelihood-ratio test of :meth:`_ambiguous`, applied to the joint hypothesis)."""
        M = len(pairing)
        refused = [False] * M
        if self.ambiguity_ratio is None:
            return refused
        pairs = [(i, j) for i, j in enumerate(pairing) if j is not None]
        if not pairs:
            return refused
        limit = chi2_threshold(self.joint_probability, 2 * len(pairs))
        _, ll_best = pred.joint_log_likelihood(pairs, z, Q)
        used = {j for _, j in pairs}
        for a, (i, j) in enumerate(pairs):
            for k in np.flatnonzero(d2[i] <= self.match_gate):
                if int(k) == j or int(k) in used:
                    continue
                rival = pairs[:a] + [(i, int(k))] + pairs[a + 1:]
                D2, ll = pred.joint_log_likelihood(rival, z, Q)
                if D2 <= limit and ll_best - ll < self.log_ratio:
                    refused[i] = True
                    break
        return refused


def make_association(name: str, gate_probability=None, alpha=None, window=None, min_observations=None,
                     ambiguity_ratio="default", tentative=False):
    """An associator by name (``known``, ``nn``, ``jcbb``), all parameters checked before anything runs.

    ``None`` keeps a parameter's default (``ambiguity_ratio``: ``"default"`` keeps it, ``None`` turns the
    test off). ``tentative`` uses :class:`TentativeLandmarks` instead of :class:`LandmarkQuality`. For
    ``known``, ``gate_probability`` turns on the misread-id gate and the other parameters are not used.
    """
    if name not in CHOICES:
        raise ValueError(f"association must be one of {', '.join(CHOICES)}; got {name!r}")
    if name == "known":
        if alpha is not None or window is not None or min_observations is not None:
            raise ValueError("alpha, window and min_observations apply to nn and jcbb, not to known association")
        return KnownAssociation(gate_probability)
    q = {k: v for k, v in (("window", window), ("min_observations", min_observations)) if v is not None}
    kw = {"alpha": alpha, "quality": (TentativeLandmarks if tentative else LandmarkQuality)(**q)}
    if not (isinstance(ambiguity_ratio, str) and ambiguity_ratio == "default"):
        kw["ambiguity_ratio"] = ambiguity_ratio
    if gate_probability is not None:
        kw["gate_probability"] = gate_probability
    return (NearestNeighbour if name == "nn" else JCBB)(**kw)


# ------------------------------------------------------------------ scoring against ground-truth ids
@dataclass
class AssociationLog:
    """Bookkeeping that scores an associator against the true ids, frame by frame.

    Each estimated landmark is labelled with the true id of the observation that created it. An
    observation's decision is *correct* when

    - it was paired with a landmark whose label is the observation's true id, or
    - it founded a new landmark and no landmark in the map at that moment carried its true id.

    Rejections are neither. **Precision** = correct / (paired + new), the share of the decisions that
    were used and right; **recall** = correct / all observations, the share of the observations that
    ended up where they belong. Use it as ``log.record(slam, assoc.process(slam, obs), true_ids)``.
    """

    labels: dict = field(default_factory=dict)     # landmark id -> true id of the creating observation
    n_observations: int = 0
    n_correct: int = 0
    n_used: int = 0
    n_rejected: int = 0
    n_wrong_pairings: int = 0
    n_wrong_new: int = 0
    observed_true_ids: set = field(default_factory=set)
    hits: dict = field(default_factory=dict)      # landmark id -> observations associated with it (creation included)
    wrong_pairs: list = field(default_factory=list)   # (true id of the observation, label of the landmark it went to)

    def record(self, slam, outcomes, true_ids, mapped_before) -> None:
        """Score one frame. ``mapped_before``: the map's landmark ids before the frame's updates."""
        present = {self.labels[m] for m in mapped_before if m in self.labels}
        for o, t in zip(outcomes, true_ids, strict=True):
            t = int(t)
            self.n_observations += 1
            self.observed_true_ids.add(t)
            if o.landmark_id is None:
                self.n_rejected += 1
                continue
            self.n_used += 1
            created = o.result is not None and o.result.new_landmark
            if created:
                ok = t not in present
                self.labels[o.landmark_id] = t
                present.add(t)
                self.n_wrong_new += not ok
            else:
                if o.result is not None and not o.result.accepted:        # the filter's own gate said no
                    self.n_used -= 1
                    self.n_rejected += 1
                    continue
                ok = self.labels.get(o.landmark_id) == t
                self.n_wrong_pairings += not ok
                if not ok:
                    self.wrong_pairs.append((t, self.labels.get(o.landmark_id)))
            self.hits[o.landmark_id] = self.hits.get(o.landmark_id, 0) + 1
            self.n_correct += ok

    def summary(self, slam, true_markers: dict, near: float = 0.35) -> dict:
        """Precision, recall, spurious and missed landmarks, landmark RMSE at the end of the run.

        ``wrong_pairings_near`` counts the wrong pairings whose landmark's label is a true marker within
        ``near`` metres of the observation's true marker (confusion inside a cluster of close markers).

        Each true marker is represented by the estimated landmark with its label that was observed
        most often; every other landmark in the final map (a second copy, or one whose label is not a
        true marker) is *spurious*. A *missed* landmark is a true marker that was observed during the
        run but has no representative at the end. The landmark RMSE is over the representatives.
        """
        final = slam.landmarks
        rep = {}
        for lid in final:
            t = self.labels.get(lid)
            if t in true_markers and (t not in rep or self.hits.get(lid, 0) > self.hits.get(rep[t], 0)):
                rep[t] = lid
        err = np.array([final[rep[t]] - np.asarray(true_markers[t], dtype=float) for t in sorted(rep)]).reshape(-1, 2)
        observed = self.observed_true_ids & set(true_markers)
        near_wrong = sum(1 for t, lab in self.wrong_pairs if t in true_markers and lab in true_markers
                         and np.hypot(*(np.asarray(true_markers[t], float) - np.asarray(true_markers[lab], float))) <= near)
        return {
            "association_precision": self.n_correct / self.n_used if self.n_used else float("nan"),
            "association_recall": self.n_correct / self.n_observations if self.n_observations else float("nan"),
            "n_observations": self.n_observations,
            "n_rejected": self.n_rejected,
            "n_wrong_pairings": self.n_wrong_pairings,
            "wrong_pairings_near": near_wrong,
            "n_wrong_new": self.n_wrong_new,
            "landmarks_mapped": len(rep),
            "landmarks_observed": len(observed),
            "spurious_landmarks": len(final) - len(rep),
            "missed_landmarks": len(observed - set(rep)),
            "landmark_rmse": float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))) if rep else float("nan"),
            "representatives": {int(t): int(rep[t]) for t in sorted(rep)},
        }


def inject_misread_ids(observations, fraction: float, valid_ids, seed: int = 0):
    """Copy ``observations`` with a seeded ``fraction`` of ids replaced by a random *other* valid id.

    Returns ``(misread, true_ids, flipped)``: the observations with the (possibly wrong) ids, the true
    id of each, and a boolean mask of the ones changed.
    """
    fraction = finite_scalar(fraction, "fraction")
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must lie in [0, 1], got {fraction}")
    valid = sorted(int(v) for v in valid_ids)
    if len(valid) < 2:
        raise ValueError("valid_ids must hold at least two ids (a misread needs another id to become)")
    rng = np.random.default_rng(seed)
    obs = list(observations)
    flipped = rng.random(len(obs)) < fraction
    out, true_ids = [], []
    for o, f in zip(obs, flipped, strict=True):
        mid = int(o[0])
        true_ids.append(mid)
        if f:
            others = [v for v in valid if v != mid]
            mid = others[int(rng.integers(len(others)))]
        out.append(type(o)(mid, *o[1:]) if hasattr(o, "_fields") else (mid, *o[1:]))
    return out, true_ids, flipped


# ------------------------------------------------------------------ replaying a recorded run
PREDICT, FRAME, POSE = "predict", "frame", "pose"


def room_events(run, observations_for_frame=None, true_ids_for_frame=None):
    """The events of a recorded room run (a :class:`ekfslam_edu.datasets.Run`), synchronised as
    :func:`ekfslam_edu.pipeline.run_slam` does: each encoder sample → predict, then every frame taken
    before the next sample → its observations, then the pose is recorded.

    ``observations_for_frame(k)`` replaces ``run.observations.for_frame`` (e.g. with misread ids);
    ``true_ids_for_frame(k)`` gives the ground-truth ids (default: the ids of ``run.observations``).
    """
    get_obs = observations_for_frame or run.observations.for_frame
    get_true = true_ids_for_frame or (lambda k: [o.marker_id for o in run.observations.for_frame(k)])
    ds_l, ds_r = run.wheel_displacements()
    enc_t = np.asarray(run.encoder_t, dtype=float)
    frame_t = np.asarray(run.frame_t, dtype=float)
    k = 0
    for i in range(enc_t.size):
        if i > 0:
            yield PREDICT, ds_l[i - 1], ds_r[i - 1]
        t_next = enc_t[i + 1] if i + 1 < enc_t.size else math.inf
        while k < frame_t.size and frame_t[k] < t_next - 1e-9:
            yield FRAME, get_obs(k), get_true(k)
            k += 1
        yield POSE,


@dataclass
class Replay:
    """What :func:`replay` produced: the filter at the end, the recorded poses and the scoring log."""

    slam: object
    poses: np.ndarray
    log: AssociationLog
    nodes: list = field(default_factory=list)      # JCBB hypotheses examined per frame with observations
    frame_cost: list = field(default_factory=list)  # (observations, JCBB hypotheses or 0, seconds) per frame with observations


def replay(slam, association: Association, events) -> Replay:
    """Run ``slam`` with ``association`` over ``events`` (``(PREDICT, ds_l, ds_r)``,
    ``(FRAME, observations, true_ids)``, ``(POSE,)``), scoring every frame against the true ids."""
    import time

    association.reset()
    log = AssociationLog()
    poses, nodes, cost = [], [], []
    for ev in events:
        kind = ev[0]
        if kind == PREDICT:
            slam.predict(ev[1], ev[2])
        elif kind == FRAME:
            obs, true_ids = ev[1], ev[2]
            before = slam.landmark_ids
            t0 = time.perf_counter()
            outcomes = association.process(slam, obs)
            if obs:
                seconds = time.perf_counter() - t0
                n_nodes = association.last_nodes if isinstance(association, JCBB) else 0
                cost.append((len(obs), n_nodes, seconds))
                if isinstance(association, JCBB):
                    nodes.append(n_nodes)
            log.record(slam, outcomes, true_ids, before)
        elif kind == POSE:
            poses.append(slam.pose)
        else:
            raise ValueError(f"events: unknown event kind {kind!r}")
    association.finish(slam)
    return Replay(slam, np.array(poses).reshape(-1, 3), log, nodes, cost)


def stream_events(stream, subjects=None):
    """The events of an MR.CLAM robot's :class:`ekfslam_edu.mrclam.EventStream`: step ``j`` predicts,
    the measurements at one grid time form one frame (``subjects`` replaces the ids handed to the
    associator, e.g. misread ones; the true ids are always ``stream.obs_subject``), the pose is recorded
    after every grid time (``len(stream.t)`` poses, like :func:`ekfslam_edu.mrclam_run.run_mrclam`)."""
    true = np.asarray(stream.obs_subject).tolist()
    given = true if subjects is None else [int(s) for s in subjects]
    rr, ph = np.asarray(stream.obs_r).tolist(), np.asarray(stream.obs_phi).tolist()
    obs_step = np.asarray(stream.obs_step)
    ds_l, ds_r = np.asarray(stream.ds_l).tolist(), np.asarray(stream.ds_r).tolist()
    j, n_obs = 0, obs_step.size
    for i in range(np.asarray(stream.t).size):
        if i > 0:
            yield PREDICT, ds_l[i - 1], ds_r[i - 1]
        if j < n_obs and obs_step[j] == i:
            k = j
            while j < n_obs and obs_step[j] == i:
                j += 1
            yield FRAME, [(given[m], rr[m], ph[m]) for m in range(k, j)], true[k:j]
        yield POSE,


def misread_run(run, fraction: float, seed: int = 0, gate_probability=None, quality=None) -> dict:
    """Known association on a room run whose ids are misread: what the χ² gate catches.

    A seeded ``fraction`` of all observations of ``run`` (its precomputed ``observations``) get a
    random other marker id (:func:`inject_misread_ids`); :class:`KnownAssociation` with
    ``gate_probability`` (``None``: no gate) and the landmark-quality rule ``quality`` (a
    :class:`LandmarkQuality` or ``None``) then runs the whole run. A misread is *caught* when the
    gate rejects it. One that is not caught either updates the wrong landmark or, if its wrong id is
    not mapped yet, founds a landmark at the wrong place (later re-observations of that id are then
    compared against it).

    Returns the counts (``misread``, ``caught``, ``uncaught_updates``, ``uncaught_new``,
    ``false_rejects`` — correct ids the gate rejected), ``caught_fraction``, and the final map's
    ``landmark_rmse`` over the true markers and ``max_landmark_error``.
    """
    obs = run.observations
    frames = np.asarray(obs.frame_index)
    all_obs = [(int(m), float(r), float(p)) for m, r, p in zip(obs.marker_id, obs.r, obs.phi, strict=True)]
    wrong, true_ids, flipped = inject_misread_ids(all_obs, fraction, run.markers.keys(), seed)
    by_frame: dict[int, list[int]] = {}
    for k, f in enumerate(frames):
        by_frame.setdefault(int(f), []).append(k)
    slam = EKFSLAM(pose=np.array(run.truth_poses[0], dtype=float), wheelbase=run.wheelbase, **dict(run.noise))
    assoc = KnownAssociation(gate_probability, quality=quality)
    counts = dict(misread=int(flipped.sum()), caught=0, uncaught_updates=0, uncaught_new=0, false_rejects=0)
    events = room_events(run, lambda k: [wrong[i] for i in by_frame.get(k, [])],
                         lambda k: [true_ids[i] for i in by_frame.get(k, [])])
    k = -1                                    # room_events yields the frames in order 0, 1, …
    for ev in events:
        if ev[0] == PREDICT:
            slam.predict(ev[1], ev[2])
        elif ev[0] == FRAME:
            k += 1
            idx = by_frame.get(k, [])
            for o, i in zip(assoc.process(slam, ev[1]), idx, strict=True):
                rejected = o.landmark_id is None
                if flipped[i]:
                    if rejected:
                        counts["caught"] += 1
                    elif o.result.new_landmark:
                        counts["uncaught_new"] += 1
                    else:
                        counts["uncaught_updates"] += 1
                elif rejected:
                    counts["false_rejects"] += 1
    assoc.finish(slam)
    lms = slam.landmarks
    err = np.array([np.hypot(*(lms[m] - run.markers[m])) for m in run.markers if m in lms])
    counts["markers_mapped"] = int(err.size)
    counts["caught_fraction"] = counts["caught"] / counts["misread"] if counts["misread"] else float("nan")
    counts["landmark_rmse"] = float(np.sqrt(np.mean(err ** 2)))
    counts["max_landmark_error"] = float(err.max())
    counts["slam"] = slam
    return counts


def evaluate(slam, association: Association, events, true_markers: dict, truth_poses=None, truth_valid=None,
             reference: dict | None = None) -> dict:
    """Replay ``events`` with ``association`` and score it: the numbers of issue 12's evaluation.

    :meth:`AssociationLog.summary` (precision, recall, spurious and missed landmarks, landmark RMSE as
    estimated) plus ``landmark_rmse_aligned`` (after the rigid 2-D alignment of the representatives
    onto the truth, :func:`metrics.rigid_alignment_2d`: the map frame's gauge drifts on long runs),
    ``pose_rmse`` against ``truth_poses`` (one per recorded pose; ``truth_valid`` masks samples without
    trustworthy truth), and, given the ``reference`` result of known association on the same run,
    ``landmark_rmse_ratio`` and ``landmark_rmse_aligned_ratio`` (this / known's). ``replay`` holds the
    :class:`Replay`.
    """
    rp = replay(slam, association, events)
    s = rp.log.summary(rp.slam, true_markers)
    rep = s["representatives"]
    if len(rep) >= 2:
        est = np.array([rp.slam.landmarks[rep[t]] for t in rep])
        tru = np.array([np.asarray(true_markers[t], dtype=float) for t in rep])
        R, t = metrics.rigid_alignment_2d(est, tru)
        e = metrics.apply_alignment_2d(R, t, est) - tru
        s["landmark_rmse_aligned"] = float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
    else:
        s["landmark_rmse_aligned"] = float("nan")
    s["pose_rmse"] = float("nan")
    if truth_poses is not None:
        truth_poses = np.asarray(truth_poses, dtype=float).reshape(-1, 3)
        if truth_poses.shape != rp.poses.shape:
            raise ValueError(f"truth_poses: {truth_poses.shape[0]} poses for {rp.poses.shape[0]} recorded ones")
        ok = np.ones(len(truth_poses), bool) if truth_valid is None else np.asarray(truth_valid, bool)
        s["pose_rmse"] = metrics.position_rmse(rp.poses[ok], truth_poses[ok])
    if reference is not None:
        s["landmark_rmse_ratio"] = s["landmark_rmse"] / reference["landmark_rmse"]
        s["landmark_rmse_aligned_ratio"] = s["landmark_rmse_aligned"] / reference["landmark_rmse_aligned"]
    s["jcbb_nodes_max"] = max(rp.nodes) if rp.nodes else 0
    s["replay"] = rp
    return s


def sensor_ambiguity(true_poses, observations, true_markers: dict, noise, gate_probability: float = 0.99) -> dict:
    """How well could *any* association do if the pose and the map were known exactly?

    For every observation ``(true_id, r, φ)`` taken from ``true_poses[i]``, the Mahalanobis distance
    to every true marker under the measurement noise alone (``noise(r, φ)`` → Q; no pose or map
    uncertainty). Returns ``nearest_correct`` — the fraction whose nearest marker is the true one (an
    upper bound for maximum-likelihood association on this sensor) — and ``ambiguous``, the fraction
    with two or more markers inside the χ²(2) gate.
    """
    from ekfslam_edu.measurement import observe
    gate = chi2_threshold(_probability(gate_probability, "gate_probability"), 2)
    ids = sorted(true_markers)
    marks = [np.asarray(true_markers[i], dtype=float) for i in ids]
    ok = amb = 0
    obs = list(observations)
    poses = np.asarray(true_poses, dtype=float).reshape(-1, 3)
    if len(obs) != len(poses):
        raise ValueError(f"true_poses: {len(poses)} poses for {len(obs)} observations")
    for p, (tid, r, phi) in zip(poses, obs, strict=True):
        Q = noise(r, phi)
        d2 = np.array([mahalanobis2((r, phi), observe(p, m)[0], Q) for m in marks])
        ok += ids[int(np.argmin(d2))] == int(tid)
        amb += int(np.sum(d2 <= gate) >= 2)
    n = max(len(obs), 1)
    return {"nearest_correct": ok / n, "ambiguous": amb / n, "n_observations": len(obs)}


# ------------------------------------------------------------------ for the pipeline (python -m ekfslam_edu run --association)
def step(slam, association: Association, log: AssociationLog, observations, true_ids=None) -> list:
    """One frame for a pipeline: associate, update, apply the quality rule, score against the true ids.

    ``true_ids`` default to the observations' own ids (what the front end read). Returns the filter's
    ``UpdateResult`` of every observation used (rejected ones have none).
    """
    observations = list(observations)
    true_ids = [int(o[0]) for o in observations] if true_ids is None else list(true_ids)
    before = slam.landmark_ids
    outcomes = association.process(slam, observations)
    log.record(slam, outcomes, true_ids, before)
    return [o.result for o in outcomes if o.result is not None]


def map_by_true_id(log: AssociationLog, slam, true_markers: dict):
    """The final map keyed by true id: each true marker's representative landmark (see
    :meth:`AssociationLog.summary`) with its covariance, for summaries that compare maps by id."""
    rep = log.summary(slam, true_markers)["representatives"]
    lms = slam.landmarks
    return ({t: lms[lid] for t, lid in rep.items()}, {t: slam.landmark_cov(lid) for t, lid in rep.items()})


def summary_keys(log: AssociationLog, slam, true_markers: dict, name: str) -> dict:
    """What ``run --json`` adds: ``association``, ``association_precision``, ``association_recall``,
    ``spurious_landmarks``, ``missed_landmarks``, ``association_rejected``."""
    s = log.summary(slam, true_markers)
    undefined = lambda x: None if isinstance(x, float) and math.isnan(x) else x  # noqa: E731  (JSON has no NaN)
    return {"association": name, "association_precision": undefined(s["association_precision"]),
            "association_recall": undefined(s["association_recall"]), "spurious_landmarks": s["spurious_landmarks"],
            "missed_landmarks": s["missed_landmarks"], "association_rejected": s["n_rejected"]}
