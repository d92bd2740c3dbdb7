"""Joint compatibility branch and bound (Neira & Tardós, IEEE T-RA 17(6), 2001) over one frame.

The largest set of pairings of one frame's observations that is *jointly* compatible: their stacked
innovation passes a χ²(2k) test with the full joint covariance of
:class:`~ekfslam_edu.association.compatibility.MapPrediction` (cross terms through the shared robot pose
included); individual compatibility (the χ²(2) gate) pre-selects the candidates. :func:`jcbb` is the
search (iterative: a frame of any size costs no recursion depth; ``max_nodes`` bounds its work);
:class:`JCBB` is the association rule built on it, with Table 10.2's new-landmark rule and the
likelihood-ratio test against rival hypotheses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ekfslam_edu.association.compatibility import MapPrediction, chi2_threshold, observation_arrays
from ekfslam_edu.association.interface import NEW, REJECT, Decision, GeometricAssociation
from ekfslam_edu.association.landmark_quality import LandmarkQuality
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.util.validate import open_probability

#: JCBB's default likelihood ratio a pairing must beat every jointly compatible rival by: 100:1, the
#: "decisive" step of Jeffreys' evidence scale (not tuned; what it does on the room and MR.CLAM runs is
#: in ``docs/data_association.md``).
DEFAULT_AMBIGUITY_RATIO = 100.0


def jcbb(pred: MapPrediction, z: np.ndarray, Q: np.ndarray, gate: float, joint_probability: float,
         max_nodes: int = 100_000) -> tuple[list[int | None], float, np.ndarray, int]:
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
    limits = [0.0] + [chi2_threshold(joint_probability, 2 * k) for k in range(1, min(M, len(pred.ids)) + 1)]
    best_pairs, best_k, best_nis = [], 0, 0.0
    nodes = 0
    # the depth-first search on an explicit stack (a recursion would be one level per observation):
    # each entry is [observation i, its pairings so far, the landmark slots they use, their joint NIS,
    # the next of observation i's candidates to try]
    stack = []

    def enter(i, pairs, used, nis):
        nonlocal nodes, best_pairs, best_k, best_nis
        nodes += 1
        if i == M:
            k = len(pairs)
            if k > best_k or (k == best_k and k > 0 and nis < best_nis):
                best_pairs, best_k, best_nis = list(pairs), k, nis
        elif nodes <= max_nodes:
            stack.append([i, pairs, used, nis, 0])

    enter(0, [], frozenset(), 0.0)
    while stack:
        node = stack[-1]
        i, pairs, used, nis, c = node
        child = None
        while child is None and c < len(cand[i]):
            j = cand[i][c]
            c += 1
            if j not in used:
                trial = pairs + [(i, j)]
                d = pred.joint_nis(trial, z, Q)
                if d <= limits[len(trial)]:
                    child = trial, used | {j}, d
        node[4] = c
        if child is not None:
            enter(i + 1, *child)         # its whole subtree is searched before observation i's next candidate
            continue
        stack.pop()
        # the star branch (observation i unpaired): only if it can still beat or equal-and-improve the best
        k_max = len(pairs) + (M - i - 1)
        if k_max > best_k or (k_max == best_k and nis < best_nis):
            enter(i + 1, pairs, used, nis)
    pairing = [None] * M
    for i, j in best_pairs:
        pairing[i] = j
    return pairing, best_nis, d2, nodes


class JCBB(GeometricAssociation):
    """Joint compatibility branch and bound (Neira & Tardós 2001) with Table 10.2's new-landmark rule.

    Parameters
    ----------
    gate_probability : float
        In (0, 1): individual compatibility, the χ²(2) pre-gate (default 0.99).
    joint_probability : float
        In (0, 1): the joint χ²(2k) test (default: ``gate_probability``).
    alpha, quality
        As for :class:`~ekfslam_edu.association.rules.NearestNeighbour` (``quality`` may also be a
        :class:`~ekfslam_edu.association.landmark_quality.TentativeLandmarks`).
    ambiguity_ratio : float or None
        ≥ 1: a paired observation is rejected when a rival hypothesis that changes only its landmark is
        jointly compatible too and less than this many times less likely (:meth:`_ambiguous_in_hypothesis`;
        default :data:`DEFAULT_AMBIGUITY_RATIO`; ``inf``: any jointly compatible rival; ``None``: off).
    crowd_rule : bool
        Mutual exclusion (:meth:`_crowded`): an unpaired observation whose gated landmarks are all taken
        in its frame founds a new landmark (default off: on MR.CLAM it bought precision with more
        spurious landmarks and a worse pose; measured in ``docs/data_association.md``).
    """

    name = "jcbb"

    def __init__(self, gate_probability: float = 0.99, joint_probability: float | None = None,
                 alpha: float | None = None, quality: LandmarkQuality | str | None = "default", first_new_id: int = 0,
                 ambiguity_ratio: float | None = DEFAULT_AMBIGUITY_RATIO, crowd_rule: bool = False):
        super().__init__(gate_probability, alpha, quality, first_new_id, ambiguity_ratio)
        if not isinstance(crowd_rule, (bool, np.bool_)):
            raise TypeError(f"crowd_rule must be a bool, got {type(crowd_rule).__name__}")
        self.crowd_rule = bool(crowd_rule)
        self.joint_probability = self.gate_probability if joint_probability is None else open_probability(
            joint_probability, "joint_probability")
        self.last_nodes = 0

    def associate(self, slam: EKFSLAM, observations: Sequence[tuple]) -> list[Decision]:
        z, Q = observation_arrays(slam, observations)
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
                target = pred.ids[j] if j is not None else self.unpaired(d2[i])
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
        likelihood-ratio test of :meth:`is_ambiguous`, applied to the joint hypothesis)."""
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
