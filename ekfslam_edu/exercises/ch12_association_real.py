"""Checks for notebook 12 (association on real data: refusal, tentative landmarks, the quality rule).

Exercises:

- ``refuse(ll_row, d2_row, j, gate, ratio) -> bool``: the likelihood-ratio (unique-compatibility) test —
  refuse pairing with landmark ``j`` when another landmark is inside the gate and less than ``ratio``
  times less likely — compared with :meth:`ekfslam_edu.association.rules.NearestNeighbour.is_ambiguous`;
- ``quality_rule(provisional, created, observed, frame, window, min_observations) -> (provisional, removed)``:
  one frame of the landmark-quality rule (Probabilistic Robotics 10.3.3), compared with
  :class:`ekfslam_edu.association.landmark_quality.LandmarkQuality` on a seeded sequence of frames;
  :class:`LearnerQuality` runs the learner's rule inside an associator (the notebook's room run).
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.association import rules as association, compatibility
from ekfslam_edu.association import landmark_quality
from ekfslam_edu.exercises import ExerciseFailed, call, exercise, hint_ladder, passed


def refuse_cases():
    gate = compatibility.chi2_threshold(0.99, 2)
    return [  # (ℓ row, d² row, chosen j, gate, ratio)
        (np.array([-1.0, -1.5, -30.0]), np.array([1.0, 2.0, 50.0]), 0, gate, 100.0),    # rival 1.6x less likely: refuse
        (np.array([-1.0, -9.0, -30.0]), np.array([1.0, 8.5, 50.0]), 0, gate, 100.0),    # rival 3000x less likely: keep
        (np.array([-1.0, -2.0]), np.array([1.0, 12.0]), 0, gate, 100.0),                # the rival is outside the gate: keep
        (np.array([-2.0, -1.0]), np.array([3.0, 1.5]), 1, gate, 100.0),                 # j is not the first column
        (np.array([-1.0, -6.0]), np.array([1.0, 9.0]), 0, gate, np.inf),                # ratio ∞: any rival refuses
        (np.array([-1.0, -3.0]), np.array([1.0, 5.0]), 0, gate, 10.0),                  # e² ≈ 7.4 < 10: refuse
    ]


@exercise("refuse")
def check_refuse(func) -> None:
    """Check ``func(ll_row, d2_row, j, gate, ratio) -> bool`` on six rows (rivals close and far, in and out of the gate)."""
    cases = refuse_cases()
    got = [bool(call(func, ll.copy(), d2.copy(), j, gate, ratio, name="refuse")) for ll, d2, j, gate, ratio in cases]
    expected = []
    for ll, d2, j, gate, ratio in cases:
        nn = association.NearestNeighbour(quality=None, ambiguity_ratio=ratio)
        nn.match_gate = gate
        expected.append(bool(nn.is_ambiguous(ll, d2, j)))
    if got == expected:
        passed("refuse: a pairing another gated landmark explains nearly as well is refused")
        return
    k = next(i for i, (g, e) in enumerate(zip(got, expected, strict=True)) if g != e)
    ll, d2, j, gate, ratio = cases[k]
    inputs = f"ℓ = {ll.tolist()}, d² = {d2.tolist()}, j = {j}, ratio = {ratio}: you {'refused' if got[k] else 'kept'} it"
    for slip, why in REFUSE_SLIPS.items():
        if got == [refuse_variant(*c, slip=slip) for c in cases]:
            raise ExerciseFailed(f"{inputs} — {why}")
    if expected[k] and not got[k] and np.isinf(ratio):
        raise ExerciseFailed(f"{inputs}, expected a refusal: ratio ∞ refuses whenever a second landmark is in the gate "
                             "(log(∞) = ∞)")
    raise ExerciseFailed(f"{inputs}, expected {'a refusal' if expected[k] else 'to keep it'}: compare ℓ_j − max ℓ_rival "
                         "over the gated rivals with log(ratio)")


def refuse_variant(ll, d2, j, gate, ratio, *, slip):
    """The test with one usual slip: ``"gate"`` every landmark a rival, ``"ratio"`` ratio for ln(ratio),
    ``"d2"`` the d² compared instead of the log-likelihoods."""
    rivals = [k for k in range(len(d2)) if k != j and (slip == "gate" or d2[k] <= gate)]
    if not rivals:
        return False
    if slip == "d2":
        return bool(min(d2[k] for k in rivals) - d2[j] < np.log(ratio))
    return bool(ll[j] - max(ll[k] for k in rivals) < (ratio if slip == "ratio" else np.log(ratio)))


REFUSE_SLIPS = {
    "ratio": "the ℓ are log-likelihoods, so the ratio λ enters as ln λ: refuse when ℓ_j − max ℓ_rival < log(ratio), "
             "not < ratio (that refuses rivals up to e^100 times less likely)",
    "gate": "only landmarks inside the gate are rivals (one outside it is not compatible at all)",
    "d2": "compare the log-likelihoods ℓ, not d²: ℓ also holds ln det S, which differs between landmarks",
}


# ------------------------------------------------------------------ the landmark-quality rule
def quality_variant(provisional, created, observed, frame, window, min_observations, slip: str):
    """One frame of the rule with one usual slip (a key of :data:`QUALITY_SLIPS`): a wrong answer, never the answer."""
    if slip not in QUALITY_SLIPS:
        raise ValueError(f"slip: one of {', '.join(QUALITY_SLIPS)}, got {slip!r}")
    count_creation, inclusive, confirm_first, only_provisional = (slip != "count_creation", slip != "inclusive",
                                                                  slip != "confirm_first", slip != "only_provisional")
    prov = {k: list(v) for k, v in provisional.items()}
    for lid in created:
        prov[lid] = [frame, 1 if count_creation else 0]
    for lid in observed:
        if lid in prov:
            prov[lid][1] += 1
        elif not only_provisional:
            prov[lid] = [frame, 1]
    removed = []
    for lid in list(prov):
        first, seen = prov[lid]
        old = frame - first >= window if inclusive else frame - first > window
        if confirm_first and seen >= min_observations:
            del prov[lid]
        elif old:
            del prov[lid]
            removed.append(lid)
        elif seen >= min_observations:
            del prov[lid]
    return prov, removed


def quality_frames(seed: int = 1111):
    """A seeded sequence of frames ``(created, observed)``: landmarks founded now and then, re-observed at
    random — some confirmed on the last frame of their window, some never, confirmed ones seen again."""
    rng = np.random.default_rng(seed)
    frames, next_id, alive = [], 0, []
    for k in range(60):
        created = []
        if k % 4 == 0:
            created, next_id = [next_id], next_id + 1
        observed = [lid for lid in alive if rng.random() < (0.5 if lid % 3 else 0.08)]
        frames.append((created, observed))
        alive += created
    frames[12] = ([], [0, 1, 2])                    # ids 0-2 re-observed together
    for k in range(21, 29):                         # id 5 (founded at frame 20) seen again at 22 and at 25:
        frames[k] = (frames[k][0], [lid for lid in frames[k][1] if lid != 5] + ([5] if k in (22, 25) else []))
    return frames                                   # with window 5, min 3 it is confirmed on its window's last frame


class _NoFilter:
    landmark_ids = property(lambda self: list(range(10_000)))

    def remove_landmark(self, marker_id):
        pass


@exercise("quality_rule")
def check_quality_rule(func) -> None:
    """Check ``func(provisional, created, observed, frame, window, min_observations)`` frame by frame."""
    for window, min_obs in ((5, 3), (3, 1), (8, 2)):
        ref = landmark_quality.LandmarkQuality(window=window, min_observations=min_obs)
        mine: dict = {}
        for frame, (created, observed) in enumerate(quality_frames()):
            for lid in created:
                ref.created(lid, frame)
            for lid in observed:
                ref.observed(lid)
            expected_removed = ref.after_frame(_NoFilter(), frame)
            before = {k: list(v) for k, v in mine.items()}
            out = call(func, {k: list(v) for k, v in mine.items()}, list(created), list(observed), frame, window,
                       min_obs, name="quality_rule")
            if not isinstance(out, (tuple, list)) or len(out) != 2 or not isinstance(out[0], dict):
                raise ExerciseFailed("quality_rule must return (provisional, removed): a dict {id: [created, seen]} "
                                     f"and a list of ids, got {type(out).__name__}")
            got_prov, got_removed = out
            inputs = (f"window={window}, min_observations={min_obs}, frame {frame} (created {created}, observed "
                      f"{observed}, provisional before: {sorted(before)})")
            if sorted(got_removed) == sorted(expected_removed) and sorted(got_prov) == sorted(ref.provisional):
                mine = {k: list(v) for k, v in got_prov.items()}
                continue
            for slip, why in QUALITY_SLIPS.items():
                v_prov, v_removed = quality_variant(before, created, observed, frame, window, min_obs, slip)
                if sorted(v_removed) == sorted(got_removed) and sorted(v_prov) == sorted(got_prov):
                    raise ExerciseFailed(f"quality_rule for {inputs}: {why}")
            raise ExerciseFailed(f"quality_rule for {inputs}: removed {sorted(got_removed)}, still provisional "
                                 f"{sorted(got_prov)}; expected removed {sorted(expected_removed)}, provisional "
                                 f"{sorted(ref.provisional)}")
    passed("quality_rule: provisional landmarks confirmed after min_observations frames, removed after window")


QUALITY_SLIPS = {
    "count_creation": "the frame that founds a landmark counts as its first observation: start its count at 1",
    "inclusive": "a landmark created at frame f is removed at frame f + window (frame − created ≥ window), not one "
                 "frame later",
    "confirm_first": "a landmark that reaches min_observations on the last frame of its window is confirmed, not "
                     "removed: test the count before the age",
    "only_provisional": "observations of confirmed landmarks are not the rule's business: count only ids that are "
                        "still provisional",
}


class LearnerQuality(landmark_quality.LandmarkQuality):
    """The landmark-quality rule with the learner's ``quality_rule`` deciding, for an associator's ``quality=``."""

    def __init__(self, rule, window: int = 20, min_observations: int = 3):
        super().__init__(window, min_observations)
        self.rule, self.state, self.pending = rule, {}, ([], [])

    def created(self, landmark_id, frame):
        self.pending[0].append(landmark_id)

    def observed(self, landmark_id):
        self.pending[1].append(landmark_id)

    @property
    def provisional(self):
        return list(self.state) + list(self.pending[0])

    def after_frame(self, slam, frame):
        self.state, gone = self.rule(self.state, *self.pending, frame, self.window, self.min_observations)
        self.pending = ([], [])
        for lid in gone:
            if lid in slam.landmark_ids:
                slam.remove_landmark(lid)
        self.removed.extend(gone)
        return list(gone)

    def finish(self, slam):
        gone = [lid for lid in self.provisional if lid in slam.landmark_ids]
        for lid in gone:
            slam.remove_landmark(lid)
        self.state, self.pending = {}, ([], [])
        self.removed.extend(gone)
        return gone


HINTS = {
    "refuse": [
        "The rivals of landmark j are the other landmarks k whose d2_row[k] is within the gate.",
        "No rival: keep the pairing. Otherwise compare log-likelihoods: ll_row[j] − max over rivals of ll_row[k].",
        "Refuse when that difference is below np.log(ratio); np.log(np.inf) is inf, so ratio ∞ refuses any rival.",
        "The rivals are the other gated columns; with none, keep; otherwise compare the best rival's ℓ with ℓ_j "
        "against np.log(ratio) and return a bool.",
    ],
    "quality_rule": [
        "Three passes per frame: add the landmarks created in it, count the re-observations, then decide every "
        "provisional landmark.",
        "A created landmark starts as [frame, 1] (its founding observation counts); an observed id adds one only "
        "if it is still provisional.",
        "Deciding: a count ≥ min_observations confirms it (it leaves the dict, a normal landmark now); otherwise "
        "an age frame − created ≥ window removes it (it leaves the dict and goes in the removed list).",
        "Test the count before the age, work on a copy of the dict (or rebuild it), and return the pair "
        "(provisional, removed).",
    ],
}
hint = hint_ladder(HINTS)
