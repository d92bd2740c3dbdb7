"""Checks for notebook 11 (data association: gating, nearest neighbour, JCBB).

Exercises:

- ``mahalanobis(z, z_hat, S) -> float``: ``d² = νᵀ S⁻¹ ν`` with ``ν = z − ẑ`` and its bearing wrapped,
  compared with :func:`ekfslam_edu.association.compatibility.mahalanobis2`;
- ``nn_decision(d2_row, gate, alpha)``: Table 10.2's rule for one observation — the nearest landmark's
  index if its ``d² ≤ min(gate, α)``, ``"new"`` if the nearest ``d² > α``, else ``"reject"`` —
  compared with :func:`ekfslam_edu.association.interface.decide`;
- ``joint_test(nu, S, probability) -> (D2, threshold)``: the joint compatibility test of a stacked
  innovation of ``k`` pairings, ``D² = νᵀ S⁻¹ ν`` with the full joint ``S`` and the ``χ²(2k)`` quantile;
- ``jcbb(d2, gate, joint_nis, limits) -> pairing``: the branch-and-bound search of JCBB over one frame,
  compared with :func:`ekfslam_edu.association.jcbb.jcbb` on seeded frames (the mistakes it names: a
  greedy search, no "unpaired" branch, a landmark used twice, no joint test, ties not broken by ``D²``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ekfslam_edu.association import compatibility, interface
from ekfslam_edu.association.jcbb import jcbb as package_jcbb
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.models import measurement
from ekfslam_edu.exercises import ExerciseFailed, call, compare, exercise, hint_ladder, passed, unpack


def mahalanobis_cases():
    rng = np.random.default_rng(909)
    cases = []
    for k in range(6):
        A = rng.normal(size=(2, 2))
        S = A @ A.T + np.diag([0.01, 0.001])
        z_hat = np.array([rng.uniform(0.5, 3.0), rng.uniform(-np.pi, np.pi)])
        z = z_hat + rng.normal(0, [0.05, 0.05])
        if k == 0:                                    # a bearing across ±π: wrapping matters
            z_hat[1], z[1] = np.pi - 0.02, -np.pi + 0.03
        cases.append((z, z_hat, S))
    return cases


@exercise("mahalanobis")
def check_mahalanobis(func) -> None:
    """Check ``func(z, z_hat, S) -> d²`` on six seeded innovations, one across the ±π bearing seam."""
    for k, (z, z_hat, S) in enumerate(mahalanobis_cases()):
        got = call(func, z.copy(), z_hat.copy(), S.copy(), name="mahalanobis")
        expected = compatibility.mahalanobis2(z, z_hat, S)
        raw = z - z_hat
        wrapped = raw.copy()
        wrapped[1] = (wrapped[1] + np.pi) % (2 * np.pi) - np.pi
        compare(got, expected, "d²", f"case {k} (z = {np.round(z, 3).tolist()})", hints=[
            (float(raw @ np.linalg.solve(S, raw)), "wrap the bearing innovation to (−π, π]: 179° and −179° are 2° apart"),
            (float(wrapped @ S @ wrapped), "use S⁻¹, not S: distance is measured in units of the innovation's spread"),
            (float(np.sqrt(wrapped @ np.linalg.solve(S, wrapped))), "the χ² test uses d², not its square root"),
            (float(np.sum(wrapped ** 2 / np.diag(S))), "keep S's off-diagonal terms: range and bearing errors are correlated"),
        ], atol=1e-9)
    passed("mahalanobis: d² = νᵀ S⁻¹ ν with the bearing wrapped")


def decision_cases():
    gate = compatibility.chi2_threshold(0.99, 2)
    return [
        (np.array([3.0, 0.4, 12.0]), gate, 20.0),       # clearly the second landmark
        (np.array([15.0, 11.0, 40.0]), gate, 20.0),     # outside the gate, inside α: reject
        (np.array([25.0, 31.0]), gate, 20.0),           # beyond α: new
        (np.array([5.0, 7.0]), gate, 4.0),              # α below the gate: new wins
        (np.array([]), gate, 20.0),                     # no landmark yet: new
        (np.array([9.3, 9.9]), gate, 9.5),              # just outside the gate, inside α: reject
    ]


@exercise("nn_decision")
def check_nn_decision(func) -> None:
    """Check ``func(d2_row, gate, alpha)`` on six rows: match, reject, new, α < gate, empty map, boundary."""
    for row, gate, alpha in decision_cases():
        got = call(func, row.copy(), gate, alpha, name="nn_decision")
        expected = interface.decide(row, min(gate, alpha), alpha)
        if isinstance(got, (np.integer,)):
            got = int(got)
        if got == expected and type(got) is type(expected):
            continue
        inputs = f"d² = {row.tolist()}, gate = {gate:.2f}, α = {alpha}"
        best = int(np.argmin(row)) if row.size else None
        if expected == "reject" and got == "new":
            raise ExerciseFailed(f"{inputs}: you made a new landmark, expected 'reject': between the gate and α "
                                 "the observation is neither clearly this landmark nor clearly a new one")
        if expected == "reject" and got == best:
            raise ExerciseFailed(f"{inputs}: you paired it with landmark {best}, expected 'reject': its d² is "
                                 "outside the gate")
        if expected == "new" and got == best:
            raise ExerciseFailed(f"{inputs}: you paired it with landmark {best}, expected 'new': a pairing needs "
                                 "d² within the gate *and* within α (Table 10.2: new whenever the best d² > α)")
        if isinstance(expected, int) and isinstance(got, int) and row.size and got == int(np.argmax(row)):
            raise ExerciseFailed(f"{inputs}: you chose landmark {got}, the farthest; the nearest is {expected} "
                                 "(np.argmin, not np.argmax)")
        raise ExerciseFailed(f"{inputs}: got {got!r}, expected {expected!r}")
    passed("nn_decision: nearest within the gate, new beyond α, rejected in between")


def joint_cases():
    rng = np.random.default_rng(910)
    out = []
    for k in (1, 2, 3):
        J = rng.normal(size=(2 * k, 3))
        S = J @ np.diag([0.02, 0.02, 0.01]) @ J.T + 0.004 * np.eye(2 * k)   # correlated through a shared pose
        nu = rng.multivariate_normal(np.zeros(2 * k), S)
        out.append((nu, S, 0.95))
    return out


@exercise("joint_test")
def check_joint_test(func) -> None:
    """Check ``func(nu, S, probability) -> (D2, threshold)`` for 1, 2 and 3 stacked pairings."""
    for nu, S, p in joint_cases():
        got = call(func, nu.copy(), S.copy(), p, name="joint_test")
        unpack(got, 2, "D2, threshold", "joint_test")
        k = nu.size // 2
        inputs = f"{k} pairing(s), ν of length {nu.size}"
        block = np.zeros_like(S)
        for a in range(k):
            block[2 * a:2 * a + 2, 2 * a:2 * a + 2] = S[2 * a:2 * a + 2, 2 * a:2 * a + 2]
        compare(got[0], float(nu @ np.linalg.solve(S, nu)), "D2", inputs, hints=[
            (float(nu @ np.linalg.solve(block, nu)) if k > 1 else np.nan,
             "use the full joint S: the off-diagonal blocks (the shared robot pose) are what makes the test joint"),
            (float(nu @ S @ nu), "use S⁻¹, not S"),
        ], atol=1e-9)
        compare(got[1], compatibility.chi2_threshold(p, 2 * k), "threshold", inputs, hints=[
            (compatibility.chi2_threshold(p, 2), "the stacked innovation has 2k degrees of freedom, not 2"),
            (compatibility.chi2_threshold(p, k), "each pairing contributes two numbers (r and φ): 2k degrees of freedom"),
            (k * compatibility.chi2_threshold(p, 2), "the χ²(2k) quantile is not k times the χ²(2) one: use scipy.stats.chi2.ppf"),
        ], atol=1e-9)
    passed("joint_test: D² with the full joint S against χ²(2k)")


# ------------------------------------------------------------------ the JCBB search
def _frame(marks, true_pose, seen, spurious=(), pose_cov=None, seed=0, noise=(0.01, 0.002)):
    """A filter that mapped ``marks`` accurately from the origin, then turned so its heading is uncertain;
    the frame observes ``seen`` (landmark ids) from ``true_pose`` plus ``spurious`` (r, φ) readings."""
    rng = np.random.default_rng(seed)
    f = EKFSLAM(pose=(0.0, 0.0, 0.0), pose_cov=None if pose_cov is None else np.diag(pose_cov), wheelbase=0.3,
                k=0.25, k_r=0.0, k_phi=0.0,
                sigma_r_min=0.03, sigma_phi_min=0.005)
    for i, m in marks.items():
        f.update(i, *measurement.observe(np.zeros(3), m)[0])
    f.predict(-0.03, 0.03)
    f.predict(0.03, -0.03)
    obs = [(0, *(measurement.observe(np.asarray(true_pose), marks[i])[0] + rng.normal(0, noise)))
           for i in seen] + [(0, r, phi) for r, phi in spurious]
    return f, obs


def _ring_frame():
    """Ten well-separated landmarks, all seen with noisy readings: the right hypothesis pairs all ten with a
    joint D² (20.8) far above χ²(2) = 9.2 yet below χ²(20) = 37.6, and an exhaustive search visits 2¹⁰ leaves
    where branch and bound, pairing all ten first, prunes every unpaired branch."""
    rng = np.random.default_rng(0)
    bearings, ranges = np.linspace(-2.6, 2.6, 10), rng.uniform(1.2, 2.8, 10)
    ring = {i + 1: np.array([r * np.cos(a), r * np.sin(a)]) for i, (r, a) in enumerate(zip(ranges, bearings,
                                                                                           strict=True))}
    return _frame(ring, [0.0, 0.0, 0.03], tuple(ring), seed=0, noise=(0.05, 0.008))


class _Limits(list):
    """The χ²(2k) limits handed to the learner's search, remembering which sizes k it looked up."""

    def __init__(self, values):
        super().__init__(values)
        self.read = set()

    def __getitem__(self, k):
        if isinstance(k, (int, np.integer)):
            self.read.add(int(k) % len(self))
        return super().__getitem__(k)


#: joint tests a search may make per observation of a frame before it counts as exhaustive (branch and bound
#: needs one per candidate it tries; the unbounded search on the ten-landmark frame makes about 2¹⁰)
JOINT_TESTS_PER_OBSERVATION = 20


def jcbb_cases():
    """Seeded frames ``(name, MapPrediction, z, Q)``: the shared-heading pair (nearest neighbour fails), more
    readings than landmarks, a spurious reading that must stay unpaired, a row, an empty map."""
    pair = {1: np.array([3.0, 0.15]), 2: np.array([3.0, -0.15])}
    row = {1: np.array([2.0, 0.6]), 2: np.array([2.0, 0.3]), 3: np.array([2.0, 0.0]), 4: np.array([2.0, -0.3]),
           5: np.array([2.5, 0.9]), 6: np.array([1.5, -0.8])}
    tri = {1: np.array([2.0, 0.2]), 2: np.array([2.0, -0.2]), 3: np.array([2.6, 0.0])}
    frames = [("two landmarks 30 cm apart, both seen, heading 0.07 rad off", _frame(pair, [0.0, 0.0, 0.07], (1, 2))),
              ("three readings of a close pair", _frame(pair, [0.0, 0.0, 0.05], (1, 2), spurious=[(3.0, 0.0)])),
              ("two of three landmarks and a reading between", _frame(tri, [0.0, 0.0, 0.05], (1, 3),
                                                                     spurious=[(2.0, 0.0)], seed=5)),
              ("three of six landmarks in a row, one spurious reading", _frame(row, [0.0, 0.0, 0.09], (2, 3, 4),
                                                                                spurious=[(1.2, 0.5)], seed=1)),
              ("one reading between two landmarks", _frame(pair, [0.0, 0.0, 0.0], (), spurious=[(3.0, 0.0)])),
              ("ten landmarks around the robot, all seen, noisy readings", _ring_frame())]
    out = []
    for name, (f, obs) in frames:
        z, Q = compatibility.observation_arrays(f, obs)
        out.append((name, compatibility.MapPrediction.of(f), z, Q))
    z = np.array([[1.0, 0.2], [2.0, -0.3]])                     # no landmark mapped yet
    empty = EKFSLAM(pose=(0.0, 0.0, 0.0), wheelbase=0.3, k=0.05, k_r=0.0, k_phi=0.0, sigma_r_min=0.03,
                    sigma_phi_min=0.005)
    out.append(("an empty map", compatibility.MapPrediction.of(empty), z, np.array([np.diag([9e-4, 2.5e-5])] * 2)))
    return out


#: the pairing each usual slip (a key of :data:`SEARCH_SLIPS`) returns on each frame of :func:`jcbb_cases`,
#: precomputed: the slips are the search a flag away, so they are not shipped
#: (tests/instructor/mistake_variants.py writes this file)
SLIPS_FILE = Path(__file__).parent / "mistakes" / "ch11_association.json"


def jcbb_slips() -> list[dict]:
    """``[{"name": frame, "d2": d², slip: pairing}]``, one per frame of :func:`jcbb_cases`, from :data:`SLIPS_FILE`."""
    return json.loads(SLIPS_FILE.read_text(encoding="utf-8"))["cases"]


def _slips_of(name, d2, known) -> dict:
    """The slips' pairings recorded for frame ``name`` with this ``d2``, or ``{}`` for a frame the file was not
    made on (the hidden frames of ``grade``): a slip is named only where its pairing is known."""
    for case in known:
        if case["name"] == name and np.shape(case["d2"]) == d2.shape and np.allclose(case["d2"], d2, rtol=0, atol=1e-9):
            return case
    return {}


SEARCH_SLIPS = {
    "greedy": "your search keeps the first jointly compatible landmark of each observation and never comes back: "
              "that is nearest neighbour with a joint test. Branch and bound tries every candidate of every "
              "observation (and leaving it unpaired), keeping the best hypothesis",
    "star": "every observation was paired whenever it could be: the search must also try leaving an observation "
            "unpaired (the '*' branch) — a spurious reading, or one whose pairing breaks the joint test for the others",
    "distinct": "one landmark was paired with two observations of the same frame: a landmark is seen at most once "
                "per frame, skip the ones already used in the hypothesis",
    "joint": "the pairings pass their individual gates but not the joint test: check D² of the whole hypothesis "
             "against limits[k] each time a pairing is added",
    "ties": "among hypotheses with the same number of pairings keep the one with the smallest joint D²",
}


@exercise("jcbb")
def check_jcbb(func) -> None:
    """Check ``func(d2, gate, joint_nis, limits) -> pairing`` against the package's JCBB on seven seeded frames."""
    cases = jcbb_cases()
    gate = compatibility.chi2_threshold(0.99, 2)
    known = jcbb_slips()
    for name, pred, z, Q in cases:
        d2 = pred.mahalanobis(z, Q)
        slips = _slips_of(name, d2, known)
        M, N = d2.shape
        limits = [0.0] + [compatibility.chi2_threshold(0.99, 2 * k) for k in range(1, M + 1)]
        calls = []
        inputs = f"frame '{name}' ({M} observations, {N} landmarks)"
        budget = JOINT_TESTS_PER_OBSERVATION * M
        unbounded = ExerciseFailed(
            f"jcbb for {inputs}: your search made more than {budget} joint tests, as an exhaustive search does — "
            "the bound is missing. Branch and bound abandons a branch that cannot beat the best hypothesis found "
            "so far: an observation is left unpaired only while the pairings so far plus the observations still "
            "to decide could reach the best's number of pairings")

        def joint_nis(pairs, pred=pred, z=z, Q=Q, calls=calls, cap=100 * budget, unbounded=unbounded):
            calls.append(len(pairs))
            if len(calls) > cap:                       # a runaway search: stop it rather than wait
                raise unbounded
            return float(pred.joint_nis([(int(i), int(j)) for i, j in pairs], z, Q))

        given = _Limits(limits)
        got = call(func, d2.copy(), gate, joint_nis, given, name="jcbb")
        expected = package_jcbb(pred, z, Q, gate, 0.99)[0]
        if not isinstance(got, (list, tuple, np.ndarray)) or len(got) != M:
            raise ExerciseFailed(f"jcbb for {inputs}: return a list with one entry per observation (a landmark "
                                 f"index or None), got {type(got).__name__}"
                                 + (f" of length {len(got)}" if hasattr(got, '__len__') else ""))
        got = [None if g is None else int(g) for g in got]
        if got == expected:
            if len(calls) > budget:
                raise unbounded
            continue
        if any(k >= 2 for k in calls) and given.read == {1}:
            raise ExerciseFailed(f"jcbb for {inputs}: you returned {got}, expected {expected} — every joint test "
                                 "was compared with limits[1] = χ²(2): the joint D² "
                                 "of a k-pairing hypothesis sums 2k squared innovations, so it is tested against "
                                 "χ²(2k), limits[k]")
        whys = [why for slip, why in SEARCH_SLIPS.items() if slip in slips and got == slips[slip]]
        if whys:                                     # one slip, or several that give this same hypothesis here
            raise ExerciseFailed(f"jcbb for {inputs}: you returned {got}, expected {expected} — "
                                 + ("; or: ".join(whys) if len(whys) < 3 else whys[0]))
        raise ExerciseFailed(f"jcbb for {inputs}: you returned {got}, expected {expected} (the hypothesis with the "
                             "most jointly compatible pairings, ties to the smallest joint D²)")
    passed(f"jcbb: the branch-and-bound search matches the package's JCBB on {len(cases)} seeded frames")


HINTS = {
    "mahalanobis": [
        "The innovation is ν = z − ẑ: the observation minus the prediction, a 2-vector (range, bearing).",
        "Bearings live on a circle: wrap ν's second entry to (−π, π], e.g. (a + π) % (2π) − π.",
        "d² = νᵀ S⁻¹ ν; solve the linear system instead of inverting: np.linalg.solve(S, nu).",
        "Test by hand before the check: ν = (0.1, 0) with S = diag(0.01, 1) gives d² = 1, and a bearing "
         "innovation of 2π − 0.01 must count as −0.01.",
    ],
    "nn_decision": [
        "Find the nearest landmark first: j = np.argmin(d2_row) (an empty row means no landmark: new).",
        "Pair only when d2_row[j] ≤ gate and d2_row[j] ≤ α; Table 10.2 creates a new landmark when the best "
         "d² > α.",
        "Between the two thresholds the observation is ambiguous: return 'reject' and let later frames "
         "decide.",
        "Three outcomes, three questions: decide the order in which to ask 'is there any landmark at all?', "
         "'is the nearest close enough to pair?' and 'is it far enough to be new?'.",
    ],
    "joint_test": [
        "Stack the k innovations into one vector of length 2k and use the joint S as given (2k x 2k).",
        "D² = νᵀ S⁻¹ ν exactly as for one pairing; the cross blocks of S must stay in.",
        "The threshold is the χ² quantile with 2k degrees of freedom; scipy.stats.chi2.ppf takes the "
         "probability and the degrees of freedom.",
        "Check by hand: at probability 0.99 the threshold is about 9.21 for one pairing and about 13.28 for "
         "two; return both numbers as plain floats.",
    ],
    "jcbb": [
        "Search depth first over the observations in order: at observation i, try each of its individually "
         "compatible landmarks (d2[i, j] ≤ gate) that the hypothesis does not use yet, then try leaving it "
         "unpaired.",
        "Adding the pairing (i, j) is allowed only if the whole hypothesis stays jointly compatible: "
         "joint_nis(pairs + [(i, j)]) ≤ limits[len(pairs) + 1].",
        "When all observations are decided, compare with the best so far: more pairings wins; equal "
         "pairings, the smaller joint D² wins. Keep the best in a variable the recursion can update (a dict "
         "or nonlocal).",
        "The bound concerns the 'unpaired' branch only: before exploring it, compare the most pairings it "
         "could still reach with the best hypothesis found so far.",
    ],
}
hint = hint_ladder(HINTS)
