"""Data association: JCBB against brute force, the NN gate, the quality rule, validation, the room run."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ekfslam_edu.association import jcbb as J
from ekfslam_edu.association.interface import NEW
from ekfslam_edu.association import rules as A
from ekfslam_edu.course import association_studies as AS
from ekfslam_edu.evaluation import association_eval as AE
from ekfslam_edu.runs import events as EV
from ekfslam_edu.runs import replay as RP
from ekfslam_edu.association import compatibility as C
from ekfslam_edu.association import landmark_quality as LQ
from ekfslam_edu.models import measurement
from ekfslam_edu.filter.slam import EKFSLAM

NOISE = dict(wheelbase=0.3, k=0.05, k_r=0.02, k_phi=0.02, sigma_r_min=0.02, sigma_phi_min=0.01)


def small_map(rng, n_landmarks, pose_sigma=(0.05, 0.05, 0.03)):
    """A filter with ``n_landmarks`` mapped in a tight cluster ahead and an uncertain, correlated pose."""
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), pose_cov=np.diag(np.square(pose_sigma)), **NOISE)
    for mid in range(n_landmarks):
        x, y = np.array([2.0, 0.0]) + rng.normal(0.0, 0.25, 2)
        slam.update(mid, float(np.hypot(x, y)), float(np.arctan2(y, x)))
    slam.predict(0.05, 0.07)                        # correlate pose and map a little more
    return slam


def frame_near(rng, slam, n_obs, spread=0.15):
    """Observations near random landmarks (some far off): ambiguous on purpose."""
    pose = slam.pose
    lms = list(slam.landmarks.values())
    out = []
    for _ in range(n_obs):
        m = lms[int(rng.integers(len(lms)))] + rng.normal(0.0, spread, 2)
        z, _ = measurement.observe(pose, m)
        out.append((0, float(z[0]), float(z[1])))
    return out


def brute_force(pred, z, Q, gate, joint_probability):
    """Every hypothesis (each observation → a distinct landmark or none) checked directly."""
    M, N = z.shape[0], len(pred.ids)
    d2 = pred.mahalanobis(z, Q)
    best_k, best_nis, best = 0, 0.0, [None] * M
    for hyp in itertools.product(*[[None, *range(N)] for _ in range(M)]):
        used = [j for j in hyp if j is not None]
        if len(used) != len(set(used)):
            continue
        pairs = [(i, j) for i, j in enumerate(hyp) if j is not None]
        if any(d2[i, j] > gate for i, j in pairs):
            continue
        k = len(pairs)
        nis = pred.joint_nis(pairs, z, Q)
        if k and nis > C.chi2_threshold(joint_probability, 2 * k):
            continue
        if k > best_k or (k == best_k and k and nis < best_nis):
            best_k, best_nis, best = k, nis, list(hyp)
    return best, best_k, best_nis


@pytest.mark.parametrize("seed", range(12))
def test_jcbb_finds_the_brute_force_optimum(seed):
    rng = np.random.default_rng(seed)
    slam = small_map(rng, int(rng.integers(3, 6)))
    obs = frame_near(rng, slam, int(rng.integers(2, 5)))
    z, Q = C.observation_arrays(slam, obs)
    pred = C.MapPrediction.of(slam)
    gate = C.chi2_threshold(0.99, 2)
    pairing, nis, _, nodes = J.jcbb(pred, z, Q, gate, 0.95)
    expected, k, expected_nis = brute_force(pred, z, Q, gate, 0.95)
    assert sum(j is not None for j in pairing) == k
    assert nis == pytest.approx(expected_nis, rel=1e-9, abs=1e-12)
    assert pairing == expected
    assert nodes >= 1


def test_some_random_problems_are_ambiguous():
    """The brute-force comparison is only worth something if JCBB ever has a choice to make."""
    hard = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        slam = small_map(rng, int(rng.integers(3, 6)))
        obs = frame_near(rng, slam, int(rng.integers(2, 5)))
        z, Q = C.observation_arrays(slam, obs)
        d2 = C.MapPrediction.of(slam).mahalanobis(z, Q)
        hard += int(np.any(np.sum(d2 <= C.chi2_threshold(0.99, 2), axis=1) >= 2))
    assert hard >= 4


def test_joint_covariance_matches_the_filter_and_a_dense_jacobian():
    rng = np.random.default_rng(3)
    slam = small_map(rng, 4)
    pred = C.MapPrediction.of(slam)
    mu, P = slam.mean, slam.cov
    H = np.zeros((8, mu.size))
    for a, mid in enumerate(slam.landmark_ids):
        i = slam.index(mid)
        z_hat, H_nu = measurement.observe(mu[:3], mu[i:i + 2])
        H[2 * a:2 * a + 2, [0, 1, 2, i, i + 1]] = H_nu
        Q = slam.noise(*z_hat)
        z_f, S_f = slam.predicted_observation(mid)
        np.testing.assert_allclose(pred.z_hat[a], z_f, atol=1e-12)
        np.testing.assert_allclose(pred.HPH[2 * a:2 * a + 2, 2 * a:2 * a + 2] + Q, S_f, atol=1e-12)
    np.testing.assert_allclose(pred.HPH, H @ P @ H.T, atol=1e-12)
    # the joint NIS of two pairings uses the cross block: differs from the sum of the individual ones
    z = pred.z_hat[[0, 2]] + np.array([[0.05, 0.02], [0.04, 0.03]])
    Q = np.stack([slam.noise(*zi) for zi in z])
    joint = pred.joint_nis([(0, 0), (1, 2)], z, Q)
    S = H[[0, 1, 4, 5]] @ P @ H[[0, 1, 4, 5]].T + np.block([[Q[0], np.zeros((2, 2))], [np.zeros((2, 2)), Q[1]]])
    nu = (z - pred.z_hat[[0, 2]]).reshape(-1)
    assert joint == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-10)
    assert joint != pytest.approx(float(pred.mahalanobis(z, Q)[0, 0] + pred.mahalanobis(z, Q)[1, 2]), rel=1e-3)


def _one_landmark():
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), pose_cov=np.diag([1e-4, 1e-4, 1e-5]), **NOISE)
    slam.update(7, 2.0, 0.3)
    return slam


def _obs_at_distance(slam, d2_wanted):
    """An observation of landmark 7 whose Mahalanobis distance is ``d2_wanted`` (along the range)."""
    z_hat, S = slam.predicted_observation(7)
    Q = slam.noise(*z_hat)
    # S depends on the observed range only through Q; solve for the range offset by fixed point
    dr = np.sqrt(d2_wanted * S[0, 0])
    for _ in range(50):
        Q = slam.noise(z_hat[0] + dr, z_hat[1])
        S = slam.predicted_observation(7, Q=Q)[1]
        nu = np.array([dr, 0.0])
        dr *= np.sqrt(d2_wanted / float(nu @ np.linalg.solve(S, nu)))
    return (99, float(z_hat[0] + dr), float(z_hat[1]))


def test_nearest_neighbour_gate_and_new_landmark_threshold():
    nn = A.NearestNeighbour(gate_probability=0.99, alpha=20.0, quality=None)
    gate = C.chi2_threshold(0.99, 2)
    slam = _one_landmark()
    assert nn.associate(slam, [_obs_at_distance(slam, 0.5 * gate)])[0].target == 7
    assert nn.associate(slam, [_obs_at_distance(slam, 0.5 * (gate + 20.0))])[0].target is A.REJECT
    assert nn.associate(slam, [_obs_at_distance(slam, 25.0)])[0].target is NEW
    # α below the gate: the new-landmark test wins
    low = A.NearestNeighbour(gate_probability=0.99, alpha=2.0, quality=None)
    assert low.associate(slam, [_obs_at_distance(slam, 4.0)])[0].target is NEW
    # with no map at all every observation is new
    empty = EKFSLAM(pose=(0.0, 0.0, 0.0), **NOISE)
    assert [d.target for d in nn.associate(empty, [(0, 1.0, 0.0), (0, 2.0, 1.0)])] == [NEW, NEW]


def test_nearest_neighbour_gives_a_landmark_to_one_observation_per_frame():
    slam = _one_landmark()
    close, closer = _obs_at_distance(slam, 3.0), _obs_at_distance(slam, 1.0)
    targets = [d.target for d in A.NearestNeighbour(0.99, alpha=50.0, quality=None).associate(slam, [close, closer])]
    assert targets == [A.REJECT, 7]


def test_quality_rule_removes_an_unconfirmed_landmark_and_keeps_a_confirmed_one():
    assoc = A.NearestNeighbour(0.99, quality=LQ.LandmarkQuality(window=5, min_observations=2))
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), **NOISE)
    assoc.process(slam, [(0, 2.0, 0.0), (0, 1.5, 1.0)])      # two new landmarks
    real, spurious = slam.landmark_ids
    kept_before = slam.landmarks[real].copy()
    for _ in range(6):
        out = assoc.process(slam, [(0, 2.0, 0.0)])             # only the first is seen again
        assert out[0].landmark_id == real
    assert slam.landmark_ids == [real]
    assert assoc.quality.removed == [spurious]
    np.testing.assert_allclose(slam.landmarks[real], kept_before, atol=0.05)
    # a new landmark after a removal gets a fresh id, never the removed one
    assoc.process(slam, [(0, 3.0, -1.0)])
    assert slam.landmark_ids[-1] not in (real, spurious)


def test_finish_drops_still_provisional_landmarks():
    assoc = A.JCBB(0.99, quality=LQ.LandmarkQuality(window=50, min_observations=3))
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), **NOISE)
    for _ in range(3):
        assoc.process(slam, [(0, 2.0, 0.0)])
    assoc.process(slam, [(0, 2.0, 0.0), (0, 1.0, 1.2)])
    assert len(slam.landmark_ids) == 2
    assert len(assoc.finish(slam)) == 1
    assert len(slam.landmark_ids) == 1


@pytest.mark.parametrize("kwargs, word", [
    (dict(gate_probability=0.0), "gate_probability"), (dict(gate_probability=1.0), "gate_probability"),
    (dict(gate_probability=1.5), "gate_probability"), (dict(gate_probability=float("nan")), "gate_probability"),
    (dict(alpha=-1.0), "alpha"), (dict(alpha=float("inf")), "alpha"),
])
def test_geometric_rules_check_their_parameters(kwargs, word):
    for cls in (A.NearestNeighbour, A.JCBB):
        with pytest.raises(ValueError, match=word):
            cls(**kwargs)


def test_chi2_threshold_is_scipys_quantile():
    from scipy.stats import chi2
    for p in (0.5, 0.9, 0.99, 1 - 1e-6):
        for dof in (1, 2, 4, 10):
            assert C.chi2_threshold(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-12)


def test_other_parameter_checks():
    with pytest.raises(ValueError, match="joint_probability"):
        A.JCBB(joint_probability=1.0)
    with pytest.raises(ValueError, match="window"):
        LQ.LandmarkQuality(window=0)
    with pytest.raises(ValueError, match="min_observations"):
        LQ.LandmarkQuality(min_observations=1.5)
    with pytest.raises(ValueError, match="gate_probability"):
        A.KnownAssociation(gate_probability=-0.1)
    with pytest.raises(TypeError, match="quality"):
        A.NearestNeighbour(quality=3)
    with pytest.raises(ValueError, match="known, nn, jcbb"):
        A.make_association("nearest")
    with pytest.raises(ValueError, match="alpha"):
        A.make_association("known", alpha=3.0)
    with pytest.raises(ValueError, match="alpha"):
        A.make_association("nn", alpha=-3.0)
    assert isinstance(A.make_association("jcbb", window=4).quality, LQ.LandmarkQuality)


def test_known_gate_rejects_a_misread_id_and_keeps_the_right_one():
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), pose_cov=np.diag([1e-4, 1e-4, 1e-5]), **NOISE)
    slam.update(1, 2.0, 0.5)
    slam.update(2, 2.0, -0.5)
    known = A.KnownAssociation(gate_probability=0.999)
    z1 = slam.predicted_observation(1)[0]
    d = known.associate(slam, [(2, float(z1[0]), float(z1[1])), (1, float(z1[0]), float(z1[1]))])
    assert [x.target for x in d] == [A.REJECT, 1]


def test_log_counts_precision_and_recall_as_defined():
    """Two frames by hand: a correct creation, a wrong pairing, a rejection, a duplicate creation."""
    log = AE.AssociationLog()
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), pose_cov=np.diag([1e-4, 1e-4, 1e-5]), **NOISE)
    assoc = A.NearestNeighbour(0.99, alpha=30.0, quality=None)
    before = slam.landmark_ids
    log.record(slam, assoc.process(slam, [(0, 2.0, 0.0)]), [5], before)               # new, correct
    z = slam.predicted_observation(slam.landmark_ids[0])[0]
    before = slam.landmark_ids
    out = assoc.process(slam, [(0, float(z[0]), float(z[1])), (0, 1.0, 2.5)])          # paired; new
    log.record(slam, out, [6, 5], before)            # the pairing is wrong (true 6), the creation duplicates 5
    s = log.summary(slam, {5: (2.0, 0.0), 6: (9.0, 9.0)})
    assert (log.n_used, log.n_correct, log.n_wrong_pairings, log.n_wrong_new) == (3, 1, 1, 1)
    assert s["association_precision"] == pytest.approx(1 / 3)
    assert s["association_recall"] == pytest.approx(1 / 3)
    assert s["spurious_landmarks"] == 1 and s["landmarks_mapped"] == 1 and s["missed_landmarks"] == 1


def test_inject_misread_ids_is_seeded_and_changes_the_id():
    obs = [(i % 4, 1.0 + i, 0.1) for i in range(400)]
    a, true_a, fa = AE.inject_misread_ids(obs, 0.1, range(4), seed=3)
    b, _, fb = AE.inject_misread_ids(obs, 0.1, range(4), seed=3)
    assert a == b and np.array_equal(fa, fb)
    assert 20 <= fa.sum() <= 60
    assert all((o[0] != t) == f for o, t, f in zip(a, true_a, fa, strict=True))
    assert true_a == [o[0] for o in obs]
    with pytest.raises(ValueError, match="fraction"):
        AE.inject_misread_ids(obs, 1.5, range(4))


# ------------------------------------------------------------------ the bundled room run
@pytest.fixture(scope="module")
def room():
    from ekfslam_edu.datasets.room import load_run
    return load_run()


@pytest.fixture(scope="module")
def short_room(tmp_path_factory):
    """The room run's first 10 s (4 markers, 148 observations): enough to show that two paths through the loop
    give the same bits."""
    from room_prefix import room_prefix

    from ekfslam_edu.datasets.room import load_run
    return load_run(room_prefix(tmp_path_factory.mktemp("room") / "room", 10.0))


def _filter(run):
    return EKFSLAM(pose=np.array(run.truth_poses[0], dtype=float), wheelbase=run.wheelbase, **run.noise)


def test_known_association_reproduces_the_pipeline_bit_for_bit(short_room):
    from ekfslam_edu.runs.pipeline import run_slam
    room = short_room
    ref = run_slam(room, use_frames=False)
    rp = RP.replay(_filter(room), A.KnownAssociation(), EV.room_events(room))
    assert np.array_equal(rp.slam.mean, ref.slam.mean)
    assert np.array_equal(rp.slam.cov, ref.slam.cov)
    assert np.array_equal(rp.poses, ref.poses)
    assert rp.association_log.summary(rp.slam, room.markers)["association_precision"] == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nn", "jcbb"])
def test_room_without_ids_meets_the_target(room, name):
    known = RP.replay(_filter(room), A.KnownAssociation(), EV.room_events(room)).association_log
    ref = RP.replay(_filter(room), A.KnownAssociation(), EV.room_events(room))
    ref_rmse = ref.association_log.summary(ref.slam, room.markers)["landmark_rmse"]
    rp = RP.replay(_filter(room), A.make_association(name), EV.room_events(room))
    s = rp.association_log.summary(rp.slam, room.markers)
    assert known.n_observations == s["n_observations"]
    assert s["association_precision"] >= 0.99
    assert s["landmarks_mapped"] == 24 and s["missed_landmarks"] == 0
    assert s["spurious_landmarks"] == 0
    assert s["landmark_rmse"] <= 1.2 * ref_rmse


# ------------------------------------------------------------------ the chapter's exercise checks
def test_exercise_checks_accept_the_solutions_and_name_the_mistakes():
    from scipy.stats import chi2

    from checking import fails
    from ekfslam_edu.exercises import ch11_association as ex

    def mahalanobis(z, z_hat, S):
        nu = z - z_hat
        nu[1] = (nu[1] + np.pi) % (2 * np.pi) - np.pi
        return float(nu @ np.linalg.solve(S, nu))

    def no_wrap(z, z_hat, S):
        nu = z - z_hat
        return float(nu @ np.linalg.solve(S, nu))

    def times_s(z, z_hat, S):
        nu = z - z_hat
        nu[1] = (nu[1] + np.pi) % (2 * np.pi) - np.pi
        return float(nu @ S @ nu)

    assert ex.check_mahalanobis(mahalanobis)
    fails(ex.check_mahalanobis, no_wrap, "wrap the bearing")
    fails(ex.check_mahalanobis, times_s, "S⁻¹")

    def decision(row, gate, alpha):
        if row.size == 0:
            return "new"
        j = int(np.argmin(row))
        if row[j] <= min(gate, alpha):
            return j
        return "new" if row[j] > alpha else "reject"

    def gate_only(row, gate, alpha):
        if row.size == 0:
            return "new"
        j = int(np.argmin(row))
        return j if row[j] <= gate else "new"

    def no_alpha_precedence(row, gate, alpha):
        if row.size == 0:
            return "new"
        j = int(np.argmin(row))
        if row[j] <= gate:
            return j
        return "new" if row[j] > alpha else "reject"

    assert ex.check_nn_decision(decision)
    fails(ex.check_nn_decision, gate_only, "neither clearly")
    fails(ex.check_nn_decision, no_alpha_precedence, "within α")

    def joint(nu, S, p):
        return float(nu @ np.linalg.solve(S, nu)), float(chi2.ppf(p, nu.size))

    def two_dof(nu, S, p):
        return float(nu @ np.linalg.solve(S, nu)), float(chi2.ppf(p, 2))

    def block_diagonal(nu, S, p):
        B = np.zeros_like(S)
        for a in range(0, nu.size, 2):
            B[a:a + 2, a:a + 2] = S[a:a + 2, a:a + 2]
        return float(nu @ np.linalg.solve(B, nu)), float(chi2.ppf(p, nu.size))

    assert ex.check_joint_test(joint)
    fails(ex.check_joint_test, two_dof, "2k degrees of freedom")
    fails(ex.check_joint_test, block_diagonal, "full joint S")
    assert all(len(v) >= 3 for v in ex.HINTS.values())


# ------------------------------------------------------------------ run --association
def test_run_association_option_checks_before_running(tmp_path, capsys):
    from ekfslam_edu.__main__ import main
    assert main(["run", "--observations", "--association", "nearest", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --association") and "'known', 'nn', 'jcbb'" in err and "\n" not in err
    assert main(["run", "--observations", "--association", "nn", "--alpha", "-1", "--out", str(tmp_path)]) == 2
    assert "alpha must be >= 0" in capsys.readouterr().err
    assert main(["run", "--observations", "--association", "jcbb", "--gate", "1.0", "--out", str(tmp_path)]) == 2
    assert "--gate" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())                 # nothing written


@pytest.mark.slow
def test_run_association_json_summary(tmp_path):
    import json

    from ekfslam_edu.__main__ import main
    out = {}
    for name in ("known", "jcbb"):
        js = tmp_path / f"{name}.json"
        assert main(["run", "--observations", "--association", name, "--no-progress", "--out", str(tmp_path),
                     "--json", str(js)]) == 0
        out[name] = json.loads(js.read_text())
    for s in out.values():
        assert {"association_precision", "association_recall", "spurious_landmarks"} <= set(s)
    assert out["known"]["association_precision"] == 1.0
    assert out["jcbb"]["association_precision"] >= 0.99 and out["jcbb"]["spurious_landmarks"] == 0
    assert out["jcbb"]["markers_mapped"] == out["known"]["markers_mapped"]


def test_pipeline_with_known_association_is_the_plain_pipeline(short_room):
    from ekfslam_edu.runs import pipeline
    room = short_room
    plain = pipeline.run_slam(room, use_frames=False)
    known = pipeline.run_slam(room, use_frames=False, association=A.KnownAssociation())
    assert np.array_equal(plain.poses, known.poses) and np.array_equal(plain.slam.cov, known.slam.cov)
    assert len(plain.updates) == len(known.updates)
    for (t1, u1), (t2, u2) in zip(plain.updates, known.updates, strict=True):
        assert t1 == t2 and u1.marker_id == u2.marker_id and u1.nis == u2.nis and np.array_equal(u1.z, u2.z)


@pytest.mark.slow
def test_misread_ids_gate_and_quality_rule(room):
    clean = AS.misread_run(room, 0.0, seed=0)
    free = AS.misread_run(room, 0.01, seed=0)                       # no gate: every misread is used
    assert free["misread"] >= 10 and free["caught"] == 0
    assert free["landmark_rmse"] > 10 * clean["landmark_rmse"]
    for seed in range(3):
        c = AS.misread_run(room, 0.01, seed=seed, gate_probability=0.999, quality=LQ.LandmarkQuality())
        # markers are far apart: a misread to a mapped id is always far outside the gate
        assert c["uncaught_updates"] == 0
        assert c["caught"] + c["uncaught_new"] == c["misread"]
        assert c["markers_mapped"] == len(room.markers)
        assert c["landmark_rmse"] <= 1.2 * clean["landmark_rmse"]


@pytest.mark.slow
def test_mrclam_run_with_association(tmp_path):
    import json

    from ekfslam_edu.datasets import mrclam
    from ekfslam_edu.runs import mrclam_run
    from ekfslam_edu.__main__ import main
    robot = mrclam.load_robot(robot=1)
    stream = robot.events().subsample(4)
    plain = mrclam_run.run_mrclam(robot, stream=stream)
    known = mrclam_run.run_mrclam(robot, stream=stream, association=A.KnownAssociation())
    assert np.array_equal(plain.poses, known.poses) and np.array_equal(plain.slam.cov, known.slam.cov)
    js = tmp_path / "s.json"
    assert main(["run", str(mrclam.DEFAULT_DATASET), "--robot", "1", "--association", "nn", "--no-progress",
                 "--out", str(tmp_path), "--json", str(js)]) == 0
    s = json.loads(js.read_text())
    assert s["association"] == "nn"
    assert 0.0 < s["association_recall"] <= s["association_precision"] <= 1.0
    assert s["spurious_landmarks"] >= 0 and s["markers_mapped"] + s["missed_landmarks"] == 15


def test_sensor_ambiguity_separates_far_and_close_markers():
    noise = lambda r, phi: np.diag([0.05 ** 2, 0.01 ** 2])  # noqa: E731
    pose = np.zeros((2, 3))
    far = {1: (2.0, 0.0), 2: (2.0, 1.0)}
    close = {1: (2.0, 0.0), 2: (2.05, 0.0)}                # 5 cm apart along the range: one σ
    obs = [(1, 2.0, 0.0), (2, 2.0, 0.4636476)]             # exact observations of the two far markers
    a = AE.sensor_ambiguity(pose, obs, far, noise)
    assert a["nearest_correct"] == 1.0 and a["ambiguous"] == 0.0
    b = AE.sensor_ambiguity(pose, [(1, 2.03, 0.0), (2, 2.03, 0.0)], close, noise)
    assert b["ambiguous"] == 1.0 and b["nearest_correct"] == 0.5    # the same reading can only be right once
    with pytest.raises(ValueError, match="true_poses"):
        AE.sensor_ambiguity(np.zeros((3, 3)), obs, far, noise)


def test_evaluate_scores_a_replay_against_a_reference(short_room):
    room = short_room
    ref = RP.evaluate(_filter(room), A.KnownAssociation(), EV.room_events(room), room.markers, room.truth_poses)
    again = RP.evaluate(_filter(room), A.KnownAssociation(), EV.room_events(room), room.markers, room.truth_poses,
                       reference=ref)
    assert again["landmark_rmse_ratio"] == 1.0 and again["landmark_rmse_aligned_ratio"] == 1.0
    assert again["landmark_rmse_aligned"] <= again["landmark_rmse"] + 1e-12
    assert 0 < again["pose_rmse"] < 0.1
    with pytest.raises(ValueError, match="truth_poses"):
        RP.evaluate(_filter(room), A.KnownAssociation(), EV.room_events(room), room.markers, room.truth_poses[:-1])


# ------------------------------------------------------------------ robustness where the sensor is ambiguous
def _cluster(step=True, separation=0.15):
    """Landmarks 0 and 1 ``separation`` apart at 3 m, landmark 2 far from both; after one odometry
    ``step`` the heading is uncertain enough (σ ≈ 4°) that 0 and 1 are both inside the gate of an
    observation of 1."""
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), pose_cov=np.diag([1e-4, 1e-4, 1e-6]), **NOISE)
    for mid, (x, y) in enumerate([(3.0, 0.0), (3.0, separation), (2.0, -1.5)]):
        slam.update(mid, *measurement.range_bearing(x, y))
    if step:
        slam.predict(0.3, 0.32)
    return slam


def _frames_of_1_and_2(slam, n, seed):
    """``n`` seeded frames: landmark 1 and landmark 2 observed from the filter's pose with the noise Q."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        frame = []
        for lm in (1, 2):
            z, _ = measurement.observe(slam.pose, slam.landmarks[lm])
            z = z + rng.multivariate_normal([0.0, 0.0], slam.noise(*z))
            frame.append((0, float(z[0]), float(z[1])))
        frames.append(frame)
    return frames


def _count(assoc, slam, frames):
    targets = [assoc.associate(slam, f) for f in frames]
    first = [d[0].target for d in targets]
    return (sum(t == 0 for t in first), sum(t is A.REJECT for t in first), sum(t == 1 for t in first),
            sum(d[1].target == 2 for d in targets))


def test_jcbb_takes_a_frame_of_thousands_of_observations():
    """The search is iterative: 1500 observations in one frame (one search level each) are no
    RecursionError, and the pairings found are the ones a small frame of the same landmarks gets."""
    rng = np.random.default_rng(3)
    slam = small_map(rng, 4)
    near = frame_near(rng, slam, 3, spread=0.01)
    far = [(0, 30.0 + 0.01 * k, 0.5) for k in range(1497)]        # far beyond every gate: unpaired
    frame = near + far
    z, Q = C.observation_arrays(slam, frame)
    pred = C.MapPrediction.of(slam)
    gate = C.chi2_threshold(0.99, 2)
    pairing, nis, _, nodes = J.jcbb(pred, z, Q, gate, 0.95)
    small, small_nis, _, _ = J.jcbb(pred, *C.observation_arrays(slam, near), gate, 0.95)
    assert pairing[:3] == small and pairing[3:] == [None] * len(far)
    assert nis == small_nis and nodes >= len(frame)
    decisions = A.JCBB(quality=None).associate(slam, frame)
    assert len(decisions) == len(frame) and all(d.target is NEW for d in decisions[3:])


def test_jcbb_ambiguity_test_turns_wrong_pairings_into_rejections():
    slam = _cluster()
    frames = _frames_of_1_and_2(slam, 100, seed=1)         # plain JCBB pairs 3-8 of 100 wrongly on seeds 1-10
    wrong0, rejected0, right0, far0 = _count(A.JCBB(quality=None, ambiguity_ratio=None), slam, frames)
    assert wrong0 > 0 and rejected0 == 0                   # plain JCBB pairs some observations of 1 with 0
    wrong, rejected, right, far = _count(A.JCBB(quality=None), slam, frames)    # default ratio 100:1
    assert wrong == 0 and rejected >= wrong0
    assert far == far0 == len(frames)                      # the unambiguous landmark 2 is always paired
    # a pose certain enough and landmarks far enough apart to tell 0 from 1: the test refuses nothing
    sharp = _cluster(step=False, separation=0.5)
    w, rej, ok, _ = _count(A.JCBB(quality=None), sharp, _frames_of_1_and_2(sharp, 50, seed=2))
    assert (w, rej, ok) == (0, 0, 50)


def test_nearest_neighbour_ambiguity_test_refuses_a_second_compatible_landmark():
    slam = _cluster()
    frame = _frames_of_1_and_2(slam, 1, seed=1)[0][:1]     # landmark 1 alone: 0 and 1 both in the gate
    d2 = C.MapPrediction.of(slam).mahalanobis(*C.observation_arrays(slam, frame))[0]
    assert np.sum(d2 <= C.chi2_threshold(0.99, 2)) >= 2
    assert A.NearestNeighbour(quality=None).associate(slam, frame)[0].target in (0, 1)
    assert A.NearestNeighbour(quality=None, ambiguity_ratio=100.0).associate(slam, frame)[0].target is A.REJECT
    sharp = _cluster(step=False, separation=0.5)
    frame = _frames_of_1_and_2(sharp, 1, seed=1)[0][:1]
    assert A.NearestNeighbour(quality=None, ambiguity_ratio=100.0).associate(sharp, frame)[0].target == 1


def test_joint_log_likelihood_of_one_pairing_is_the_individual_one():
    slam = _cluster()
    pred = C.MapPrediction.of(slam)
    z, Q = C.observation_arrays(slam, _frames_of_1_and_2(slam, 1, seed=3)[0])
    ll, d2 = pred.log_likelihoods(z, Q), pred.mahalanobis(z, Q)
    for i, j in [(0, 0), (0, 1), (1, 2)]:
        D2, lj = pred.joint_log_likelihood([(i, j)], z, Q)
        assert D2 == pytest.approx(d2[i, j]) and lj == pytest.approx(ll[i, j])


def test_tentative_landmark_does_not_move_the_pose_and_is_confirmed_by_reobservation():
    assoc = A.NearestNeighbour(quality=LQ.TentativeLandmarks(window=5, min_observations=3))
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), pose_cov=np.diag([1e-3, 1e-3, 1e-3]), **NOISE)
    slam.update(50, 2.0, 0.5)                               # one mapped landmark, correlated with the pose
    mean, cov = slam.mean, slam.cov
    for frame in range(2):                                  # frames 1 and 2 of a new landmark at (3, 0)
        out = assoc.process(slam, [(0, 3.0 + 0.01 * frame, 0.0)])
        assert out[0].target is A.REJECT and out[0].landmark_id is None
        assert np.array_equal(slam.mean, mean) and np.array_equal(slam.cov, cov)   # no state change at all
        assert slam.landmark_ids == [50]
    out = assoc.process(slam, [(0, 3.0, 0.005)])            # the third consistent frame confirms it
    assert out[0].result is not None and out[0].result.new_landmark
    assert len(slam.landmark_ids) == 2 and assoc.quality.candidates == []


def test_tentative_landmark_expires_and_refuses_ambiguity():
    q = LQ.TentativeLandmarks(window=3, min_observations=3)
    assoc = A.NearestNeighbour(quality=q)
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), **NOISE)
    assoc.process(slam, [(0, 3.0, 0.0)])
    for _ in range(3):
        assoc.process(slam, [])                             # not re-observed: the counter rule drops it
    assert q.candidates == [] and q.dropped == 1 and slam.landmark_ids == []
    # two tentative points 18 cm apart (4σ): an observation between them is refused, not counted
    assert q.propose(slam, 3.0, 0.0, 10) == "tentative"
    assert q.propose(slam, 3.0, 0.06, 10) == "tentative"
    assert len(q.candidates) == 2
    assert q.propose(slam, 3.0, 0.03, 11) == "ambiguous"
    assert [c["seen"] for c in q.candidates] == [1, 1]


def test_crowd_rule_maps_a_second_landmark_inside_the_gate():
    slam = EKFSLAM(pose=(0.0, 0.0, 0.0), pose_cov=np.diag([1e-4, 1e-4, 1e-4]), **NOISE)
    slam.update(0, 3.0, 0.0)
    slam.predict(0.3, 0.32)
    z0 = measurement.observe(slam.pose, slam.landmarks[0])[0]
    frame = [(0, *z0), (0, z0[0] - 0.03, z0[1] + 0.03)]     # a second tube 10 cm beside the first
    d2 = C.MapPrediction.of(slam).mahalanobis(*C.observation_arrays(slam, frame))
    assert np.all(d2 <= C.chi2_threshold(0.99, 2))          # both observations fit landmark 0 alone
    plain = [d.target for d in A.JCBB(quality=None).associate(slam, frame)]
    crowd = [d.target for d in A.JCBB(quality=None, crowd_rule=True).associate(slam, frame)]
    assert plain == [0, A.REJECT] and crowd == [0, NEW]


@pytest.mark.parametrize("value", [0.5, -1.0, float("nan"), "high", True])
def test_ambiguity_ratio_is_checked(value):
    for cls in (A.NearestNeighbour, A.JCBB):
        with pytest.raises(ValueError, match="ambiguity_ratio"):
            cls(ambiguity_ratio=value)
    with pytest.raises(ValueError, match="ambiguity_ratio"):
        A.make_association("jcbb", ambiguity_ratio=value)


def test_tentative_and_crowd_parameters_are_checked():
    with pytest.raises(ValueError, match="gate_probability"):
        LQ.TentativeLandmarks(gate_probability=1.0)
    with pytest.raises(ValueError, match="min_observations"):
        LQ.TentativeLandmarks(min_observations=0)
    with pytest.raises(TypeError, match="crowd_rule"):
        A.JCBB(crowd_rule="yes")
    assert isinstance(A.make_association("nn", tentative=True).quality, LQ.TentativeLandmarks)
    assert A.make_association("jcbb").ambiguity_ratio == J.DEFAULT_AMBIGUITY_RATIO
    assert A.make_association("jcbb", ambiguity_ratio=None).ambiguity_ratio is None


def test_refuse_exercise_accepts_the_solution_and_names_the_mistakes():
    from checking import fails
    from ekfslam_edu.exercises import ch12_association_real as ex

    def refuse(ll_row, d2_row, j, gate, ratio):
        rivals = [k for k in range(len(d2_row)) if k != j and d2_row[k] <= gate]
        return bool(rivals) and ll_row[j] - max(ll_row[k] for k in rivals) < np.log(ratio)

    def every_rival(ll_row, d2_row, j, gate, ratio):         # forgets the gate
        rivals = [k for k in range(len(d2_row)) if k != j]
        return bool(rivals) and ll_row[j] - max(ll_row[k] for k in rivals) < np.log(ratio)

    def on_d2(ll_row, d2_row, j, gate, ratio):               # compares d² instead of log-likelihoods
        rivals = [k for k in range(len(d2_row)) if k != j and d2_row[k] <= gate]
        return bool(rivals) and min(d2_row[k] for k in rivals) - d2_row[j] < np.log(ratio)

    assert ex.check_refuse(refuse)
    fails(ex.check_refuse, every_rival, "inside the gate")
    fails(ex.check_refuse, on_d2, "log-likelihoods")
    assert len(ex.HINTS["refuse"]) >= 3 and "np.log(ratio)" in ex.HINTS["refuse"][-1]
