"""Data association: which mapped landmark did each observation come from? (Probabilistic Robotics 10.3).

The filter (:class:`ekfslam_edu.filter.slam.EKFSLAM`) assumes known ids. When ids are missing or wrong
(a misread ArUco or MR.CLAM barcode), a rule decides per frame, from the geometry alone, which landmark
each observation ``z_i = (r_i, φ_i)`` belongs to, whether it is new, or whether it is dropped; all rules
serve :class:`~ekfslam_edu.association.interface.Association`, chosen by name with :func:`make_association`:

- :class:`KnownAssociation`: the ids as given, optionally with the χ² gate that catches misread ids;
- :class:`NearestNeighbour`: maximum likelihood with a χ²(2) gate and Table 10.2's new-landmark α;
- :class:`~ekfslam_edu.association.jcbb.JCBB`: joint compatibility branch and bound (Neira & Tardós 2001).

Ambiguity (a second landmark explains a pairing nearly as well) is a rejection, not a guess. What these
rules cannot see, and how they fare on the room and MR.CLAM runs, is in ``docs/data_association.md``;
scoring them against true ids is :mod:`ekfslam_edu.evaluation.association_eval`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ekfslam_edu.association.compatibility import MapPrediction, chi2_threshold, mahalanobis2, observation_arrays
from ekfslam_edu.association.interface import REJECT, Association, Decision, GeometricAssociation
from ekfslam_edu.association.jcbb import JCBB
from ekfslam_edu.association.landmark_quality import LandmarkQuality, TentativeLandmarks
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.util.validate import open_probability

#: The rules :func:`make_association` knows by name (the commands' ``--association`` choices).
CHOICES = ("known", "nn", "jcbb")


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

    def __init__(self, gate_probability: float | None = None, quality: LandmarkQuality | None = None):
        self.gate = None if gate_probability is None else chi2_threshold(
            open_probability(gate_probability, "gate_probability"), 2)
        super().__init__(quality)

    def associate(self, slam: EKFSLAM, observations: Sequence[tuple]) -> list[Decision]:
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


class NearestNeighbour(GeometricAssociation):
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
        likely (:meth:`is_ambiguous`; ``inf``: strict unique compatibility). Default ``None`` (off):
        where individual gates overlap often (MR.CLAM's tube clusters) it refuses most observations and
        the pose drifts; JCBB's joint test, which knows the pose correlation, is where it pays
        (measured in ``docs/data_association.md``).
    """

    name = "nn"

    def associate(self, slam: EKFSLAM, observations: Sequence[tuple]) -> list[Decision]:
        z, Q = observation_arrays(slam, observations)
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
                    if ll is not None and self.is_ambiguous(ll[i], d2[i], j):
                        refused[i] = True            # ambiguity is a rejection, not a guess
                        continue
                    target[i] = pred.ids[j]
                    taken.add(j)
        return [Decision(target[i] if target[i] is not None else REJECT if refused[i] else self.unpaired(d2[i]),
                         float(z[i, 0]), float(z[i, 1])) for i in range(len(z))]


def make_association(name: str, gate_probability: float | None = None, alpha: float | None = None,
                     window: int | None = None, min_observations: int | None = None,
                     ambiguity_ratio: float | str | None = "default", tentative: bool = False) -> Association:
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
