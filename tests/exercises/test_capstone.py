"""The capstone's check (chapter 14): the learner's own EKF-SLAM against the package's, step by step.

The learner's pieces and class below are the notebook's solution; the wrong filters put one usual slip into
it each, and the check must name the step where it first matters, the function and the piece.
"""

import copy

import numpy as np
import pytest

from checking import fails
from ekfslam_edu.course import capstone
from ekfslam_edu.exercises import (ExerciseFailed, ReferenceGiven, ch01_motion, ch02_prediction, ch03_aruco,
                                   ch04_update, ch05_initialization, ch14_capstone)
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.filter.textbook import projection_F_i
from ekfslam_edu.models import measurement
from ekfslam_edu.models.geometry import wrap_angle


# ------------------------------------------------------------------ the learner's pieces (chapters 01-05) and filter
def my_odometry_step(pose, ds_l, ds_r, b):
    x, y, theta = pose
    ds = 0.5 * (ds_r + ds_l)
    dtheta = (ds_r - ds_l) / b
    a = theta + 0.5 * dtheta
    new_pose = np.array([x + ds * np.cos(a), y + ds * np.sin(a), wrap_angle(theta + dtheta)])
    G_xi = np.array([[1.0, 0.0, -ds * np.sin(a)], [0.0, 1.0, ds * np.cos(a)], [0.0, 0.0, 1.0]])
    c, s, h = np.cos(a), np.sin(a), ds / (2 * b)
    G_u = np.array([[0.5 * c + h * s, 0.5 * c - h * s], [0.5 * s - h * c, 0.5 * s + h * c], [-1.0 / b, 1.0 / b]])
    return new_pose, G_xi, G_u

def my_predict_covariance(cov, G_xi, G_u_prime, sigma_u):
    out = cov.copy()
    out[:3, :3] = G_xi @ cov[:3, :3] @ G_xi.T + G_u_prime @ sigma_u @ G_u_prime.T
    out[:3, 3:] = G_xi @ cov[:3, 3:]
    out[3:, :3] = out[:3, 3:].T
    return out

def my_measurement_noise(r, phi, k_r, k_phi, sigma_r_min, sigma_phi_min):
    s_r = max(k_r * r, sigma_r_min)
    s_phi = max(k_phi * abs(phi), sigma_phi_min)
    return np.diag([s_r ** 2, s_phi ** 2])

def my_observe(pose, landmark):
    x, y, theta = pose
    dx, dy = landmark[0] - x, landmark[1] - y
    q = dx * dx + dy * dy
    sq = np.sqrt(q)
    z_hat = np.array([sq, wrap_angle(np.arctan2(dy, dx) - theta)])
    H_nu = np.array([[-sq * dx, -sq * dy, 0.0, sq * dx, sq * dy], [dy, -dx, -q, -dy, dx]]) / q
    return z_hat, H_nu

def my_update(mean, cov, index, z, Q):
    z_hat, H_nu = my_observe(mean[:3], mean[index:index + 2])
    H_t = H_nu @ projection_F_i(mean.size, index)
    S = H_t @ cov @ H_t.T + Q
    K = cov @ H_t.T @ np.linalg.inv(S)
    nu = z - z_hat
    nu[1] = wrap_angle(nu[1])
    new_mean = mean + K @ nu
    new_mean[2] = wrap_angle(new_mean[2])
    return new_mean, (np.eye(mean.size) - K @ H_t) @ cov

def my_inverse_observe(pose, r, phi):
    x, y, theta = pose
    a = theta + phi
    c, s = np.cos(a), np.sin(a)
    m = np.array([x + r * c, y + r * s])
    G_p = np.array([[1.0, 0.0, -r * s], [0.0, 1.0, r * c]])
    G_z = np.array([[c, -r * s], [s, r * c]])
    return m, G_p, G_z

def my_augment(mean, cov, r, phi, Q):
    m, G_p, G_z = my_inverse_observe(mean[:3], r, phi)
    n = mean.size
    out = np.zeros((n + 2, n + 2))
    out[:n, :n] = cov
    cross = G_p @ cov[:3, :]
    out[n:, :n], out[:n, n:] = cross, cross.T
    out[n:, n:] = G_p @ cov[:3, :3] @ G_p.T + G_z @ Q @ G_z.T
    return np.concatenate([mean, m]), out

class MyEKFSLAM:
    def __init__(self, pose, wheelbase, k, k_r, k_phi, sigma_r_min=0.0, sigma_phi_min=0.0):
        self.mu = np.array(pose, dtype=float)
        self.P = np.zeros((3, 3))
        self.ids = []
        self.b, self.k = wheelbase, k
        self.noise = (k_r, k_phi, sigma_r_min, sigma_phi_min)

    def predict(self, ds_l, ds_r):
        self.mu[:3], G_xi, G_u = my_odometry_step(self.mu[:3], ds_l, ds_r, self.b)
        sigma_u = np.diag([(self.k * ds_l) ** 2, (self.k * ds_r) ** 2])
        self.P = my_predict_covariance(self.P, G_xi, G_u, sigma_u)

    def update(self, marker_id, r, phi):
        z = np.array([r, wrap_angle(phi)])
        Q = my_measurement_noise(r, z[1], *self.noise)
        if marker_id in self.ids:
            index = 3 + 2 * self.ids.index(marker_id)
            self.mu, self.P = my_update(self.mu, self.P, index, z, Q)
        else:
            self.mu, self.P = my_augment(self.mu, self.P, z[0], z[1], Q)
            self.ids.append(marker_id)

    mean = property(lambda self: self.mu.copy())
    cov = property(lambda self: self.P.copy())
    pose = property(lambda self: self.mu[:3].copy())
    pose_cov = property(lambda self: self.P[:3, :3].copy())
    landmark_ids = property(lambda self: list(self.ids))
    landmarks = property(lambda self: {m: self.mu[3 + 2 * j: 5 + 2 * j].copy() for j, m in enumerate(self.ids)})

    def landmark_cov(self, marker_id):
        i = 3 + 2 * self.ids.index(marker_id)
        return self.P[i:i + 2, i:i + 2].copy()


CHECKS = [(ch01_motion.check_odometry_step, my_odometry_step),
          (ch02_prediction.check_predict_covariance, my_predict_covariance),
          (ch03_aruco.check_measurement_noise, my_measurement_noise), (ch04_update.check_observe, my_observe),
          (ch04_update.check_update, my_update), (ch05_initialization.check_inverse_observe, my_inverse_observe),
          (ch05_initialization.check_augment, my_augment)]


@pytest.fixture(autouse=True, scope="module")
def seeded_stream_once():
    """``capstone.seeded_events`` is deterministic (a seeded drive) and the check builds it on every call: here
    each seed's stream is built once and every call gets a deep copy of it, the very stream the check would
    build. The tests of the stream itself build theirs through the same wrapper, once per seed."""
    real, built = capstone.seeded_events, {}

    def once(*args, **kwargs):
        key = (args, tuple(sorted(kwargs.items())))
        if key not in built:
            built[key] = real(*args, **kwargs)
        return copy.deepcopy(built[key])

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(capstone, "seeded_events", once)
        yield


@pytest.fixture(autouse=True, scope="module")
def pieces_checked():
    """Every piece passes its chapter's check first, as in the notebook."""
    for check, piece in CHECKS:
        assert check(piece)


# ------------------------------------------------------------------ the seeded stream and where each slip first matters
def seeded_steps():
    """``[(step, kind, args)]`` of the check's stream, with the package's filter's state before each step."""
    stream = capstone.seeded_events()
    slam, steps, seen = capstone.package_filter(stream), [], set()
    for ev in stream.events:
        if ev[0] == "predict":
            steps.append(("predict", ev[1:], slam.pose, slam.pose_cov, dict(slam.landmarks)))
            slam.predict(*ev[1:])
        elif ev[0] == "frame":
            for mid, r, phi in ev[1]:
                steps.append(("update" if mid in seen else "augment", (mid, r, phi), slam.pose, slam.pose_cov,
                              dict(slam.landmarks)))
                seen.add(mid)
                slam.update(mid, r, phi)
    return steps


STEPS = seeded_steps()                # once, at import: the four step numbers below are read off it


def first_step(condition) -> int:
    return next(k + 1 for k, s in enumerate(STEPS) if condition(*s))


FIRST_UPDATE = first_step(lambda kind, *_: kind == "update")
FIRST_CORRELATED_AUGMENT = first_step(lambda kind, args, pose, pose_cov, lms: kind == "augment" and pose_cov.any())
FIRST_MOVE = first_step(lambda kind, args, *_: kind == "predict" and any(args))
WRAP = first_step(lambda kind, args, pose, pose_cov, lms: kind == "update"
                  and abs(args[2] - measurement.observe(pose, lms[args[0]])[0][1]) > np.pi)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_every_seed_gives_a_bearing_innovation_across_pi(seed):
    stream = capstone.seeded_events(seed)
    slam, crossings = capstone.package_filter(stream), 0
    for ev in stream.events:
        if ev[0] == "predict":
            slam.predict(*ev[1:])
        elif ev[0] == "frame":
            for mid, r, phi in ev[1]:
                if mid in slam.landmark_ids:
                    crossings += abs(phi - measurement.observe(slam.pose, slam.landmarks[mid])[0][1]) > np.pi
                slam.update(mid, r, phi)
    assert crossings >= 1


def test_the_seeded_stream_crosses_pi_and_has_a_step_that_does_not_move():
    steps = seeded_steps()
    headings = [s[2][2] for s in steps if s[0] == "predict"]
    assert sum(abs(b - a) > np.pi for a, b in zip(headings[:-1], headings[1:], strict=True)) >= 2
    assert WRAP > FIRST_UPDATE
    assert any(s[0] == "predict" and not any(s[1]) for s in steps)
    assert FIRST_CORRELATED_AUGMENT > FIRST_MOVE


# ------------------------------------------------------------------ the package-equivalent filter passes
def test_the_learners_filter_assembled_from_their_pieces_passes(capsys):
    assert ch14_capstone.check_capstone(MyEKFSLAM)
    out = capsys.readouterr().out
    assert out.startswith("✓ MyEKFSLAM matches the package's EKFSLAM at all") and "across ±π" in out


def test_the_joseph_form_passes_too(capsys):
    class Joseph(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if marker_id not in self.ids:
                return super().update(marker_id, r, phi)
            z = np.array([r, wrap_angle(phi)])
            Q = my_measurement_noise(r, z[1], *self.noise)
            i = 3 + 2 * self.ids.index(marker_id)
            z_hat, H_nu = my_observe(self.mu[:3], self.mu[i:i + 2])
            H = H_nu @ projection_F_i(self.mu.size, i)
            K = self.P @ H.T @ np.linalg.inv(H @ self.P @ H.T + Q)
            nu = z - z_hat
            nu[1] = wrap_angle(nu[1])
            A = np.eye(self.mu.size) - K @ H
            self.mu = self.mu + K @ nu
            self.mu[2] = wrap_angle(self.mu[2])
            self.P = A @ self.P @ A.T + K @ Q @ K.T
    assert ch14_capstone.check_capstone(Joseph)


def test_the_learners_filter_agrees_with_the_package_on_the_room_run_start(bundled_room):
    run = capstone.room_stream(bundled_room)
    run.events = run.events[:3000]
    sb = ch14_capstone.side_by_side(MyEKFSLAM, run)
    assert sb.steps > 1000 and sb.largest_gap <= 1 and len(sb.package.landmark_ids) >= 5
    t, mine, pkg = sb.poses()
    assert mine.shape == pkg.shape and np.abs(mine - pkg).max() < 1e-6


def test_the_package_filter_is_refused_in_one_line():
    with pytest.raises(ReferenceGiven, match="EKFSLAM is the package's own filter"):
        ch14_capstone.check_capstone(EKFSLAM)


# ------------------------------------------------------------------ the usual slips, named with their step and function
def test_a_transposed_H_crashes_at_the_first_update_and_the_message_says_shapes():
    class TransposedH(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if marker_id not in self.ids:
                return super().update(marker_id, r, phi)
            i = 3 + 2 * self.ids.index(marker_id)
            z_hat, H_nu = my_observe(self.mu[:3], self.mu[i:i + 2])
            H = H_nu.T @ projection_F_i(self.mu.size, i)
            self.P = self.P - self.P @ H.T @ H @ self.P
    fails(ch14_capstone.check_capstone, TransposedH, f"step {FIRST_UPDATE} ", "already mapped: TransposedH.update(",
          "raised ValueError", "H_ν is 2×5")


def test_a_transposed_H_nu_from_the_observation_piece_is_named_before_the_run(capsys):
    def my_observe_transposed(pose, landmark):
        z_hat, H_nu = my_observe(pose, landmark)
        return z_hat, H_nu.T
    assert not _checked(ch04_update.check_observe, my_observe_transposed)

    class UsesIt(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            my_observe_transposed(self.mu[:3], self.mu[3:5])
            return super().update(marker_id, r, phi)
    capsys.readouterr()
    fails(ch14_capstone.check_capstone, UsesIt, "UsesIt calls my_observe_transposed (ch04_update.check_observe): it "
          "fails that check", "H_ν is transposed", "fix that piece first")


def test_a_piece_never_checked_but_right_is_checked_again_and_accepted(capsys):
    def my_observe_pasted(pose, landmark):              # pasted into the capstone, its check never run there
        return my_observe(pose, landmark)

    class Pasted(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if self.ids:
                my_observe_pasted(self.mu[:3], self.mu[3:5])
            return super().update(marker_id, r, phi)
    assert ch14_capstone.check_capstone(Pasted)
    assert "✓ Pasted matches" in capsys.readouterr().out


def test_the_seeded_drive_maps_at_least_twelve_markers_and_catches_a_slip_from_the_seventh_on():
    stream = capstone.seeded_events()
    slam = capstone.package_filter(stream)
    for ev in stream.events:
        if ev[0] == "predict":
            slam.predict(*ev[1:])
        elif ev[0] == "frame":
            for obs in ev[1]:
                slam.update(*obs)
    assert len(slam.landmark_ids) >= 12

    class SixSlots(MyEKFSLAM):                          # the rows of landmark j ≥ 6 computed modulo six: the old
        def update(self, marker_id, r, phi):            # five-marker drive never reached them
            if marker_id in self.ids and self.ids.index(marker_id) >= 6:
                z = np.array([r, wrap_angle(phi)])
                index = 3 + 2 * (self.ids.index(marker_id) % 6)
                self.mu, self.P = my_update(self.mu, self.P, index, z, my_measurement_noise(r, z[1], *self.noise))
                return None
            return super().update(marker_id, r, phi)
    fails(ch14_capstone.check_capstone, SixSlots, "already mapped")


def _checked(check, func) -> bool:
    try:
        return bool(check(func))
    except ExerciseFailed:
        return False


def test_sigma_times_I_minus_KH_is_named_at_the_first_update():
    class GainOnTheRight(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if marker_id not in self.ids:
                return super().update(marker_id, r, phi)
            z = np.array([r, wrap_angle(phi)])
            Q = my_measurement_noise(r, z[1], *self.noise)
            i = 3 + 2 * self.ids.index(marker_id)
            z_hat, H_nu = my_observe(self.mu[:3], self.mu[i:i + 2])
            H = H_nu @ projection_F_i(self.mu.size, i)
            K = self.P @ H.T @ np.linalg.inv(H @ self.P @ H.T + Q)
            nu = z - z_hat
            nu[1] = wrap_angle(nu[1])
            self.mu = self.mu + K @ nu
            self.mu[2] = wrap_angle(self.mu[2])
            self.P = self.P @ (np.eye(self.mu.size) - K @ H)
    fails(ch14_capstone.check_capstone, GainOnTheRight, f"step {FIRST_UPDATE} ", "in update, in the EKF update",
          "you computed Σ (I − K H)", "differ by up to")


def test_a_missing_cross_covariance_is_named_at_the_first_landmark_seen_from_an_uncertain_pose():
    class NoCross(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            new = marker_id not in self.ids
            super().update(marker_id, r, phi)
            if new:
                n = self.mu.size - 2
                self.P[n:, :n] = 0.0
                self.P[:n, n:] = 0.0
    fails(ch14_capstone.check_capstone, NoCross, f"step {FIRST_CORRELATED_AUGMENT} ", "in update, in the augmentation",
          "the cross-covariance Σ_mx is missing")


def test_an_unwrapped_bearing_innovation_is_named_where_an_innovation_crosses_pi():
    class Unwrapped(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if marker_id not in self.ids:
                return super().update(marker_id, r, phi)
            z = np.array([r, wrap_angle(phi)])
            Q = my_measurement_noise(r, z[1], *self.noise)
            i = 3 + 2 * self.ids.index(marker_id)
            z_hat, H_nu = my_observe(self.mu[:3], self.mu[i:i + 2])
            H = H_nu @ projection_F_i(self.mu.size, i)
            K = self.P @ H.T @ np.linalg.inv(H @ self.P @ H.T + Q)
            self.mu = self.mu + K @ (z - z_hat)
            self.mu[2] = wrap_angle(self.mu[2])
            self.P = (np.eye(self.mu.size) - K @ H) @ self.P
    fails(ch14_capstone.check_capstone, Unwrapped, f"step {WRAP} ", "in update, in the EKF update",
          "the bearing innovation φ − φ̂ was not wrapped")


@pytest.mark.parametrize("name, predict, fragments", [
    ("swapped wheels", lambda self, l, r: MyEKFSLAM.predict(self, r, l), ["predict(", "the wheels are swapped"]),
    ("standard deviations", "std", ["Σ_u holds standard deviations"]),
    ("cross not updated", "cross", ["Σ_ξm was not updated"]),
    ("no motion noise", "noise", ["the motion noise G_u′ Σ_u G_u′ᵀ is missing"]),
])
def test_prediction_slips_are_named_in_predict(name, predict, fragments):
    def wrong(self, ds_l, ds_r):
        pose, G_xi, G_u = my_odometry_step(self.mu[:3], ds_l, ds_r, self.b)
        s = np.diag([(self.k * ds_l) ** 2, (self.k * ds_r) ** 2])
        P = my_predict_covariance(self.P, G_xi, G_u, np.sqrt(s) if predict == "std" else 0 * s if predict == "noise" else s)
        if predict == "cross":
            P[:3, 3:], P[3:, :3] = self.P[:3, 3:], self.P[3:, :3]
        self.mu[:3], self.P = pose, P
    cls = type("Slip", (MyEKFSLAM,), {"predict": predict if callable(predict) else wrong})
    msg = fails(ch14_capstone.check_capstone, cls, "in predict (eq. 5-8)", *fragments)
    assert msg.startswith("on the seeded circle, step ")


def test_a_marker_added_twice_and_Q_at_the_prediction_are_named():
    class Twice(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            z = np.array([r, wrap_angle(phi)])
            self.mu, self.P = my_augment(self.mu, self.P, z[0], z[1], my_measurement_noise(r, z[1], *self.noise))
            self.ids.append(marker_id)
    fails(ch14_capstone.check_capstone, Twice, f"step {FIRST_UPDATE} ", "is already mapped", "added it again")

    class QAtPrediction(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if marker_id not in self.ids:
                return super().update(marker_id, r, phi)
            i = 3 + 2 * self.ids.index(marker_id)
            z_hat, _ = my_observe(self.mu[:3], self.mu[i:i + 2])
            Q = my_measurement_noise(z_hat[0], z_hat[1], *self.noise)
            self.mu, self.P = my_update(self.mu, self.P, i, np.array([r, wrap_angle(phi)]), Q)
    fails(ch14_capstone.check_capstone, QAtPrediction, f"step {FIRST_UPDATE} ", "Q was evaluated at the predicted ẑ")


# ------------------------------------------------------------------ stubs: which piece is missing
def test_a_stub_method_says_so_and_names_the_pieces_not_passed(capsys):
    class Stub(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            raise NotImplementedError("your code here")
    assert not ch14_capstone.check_capstone(Stub)
    out = capsys.readouterr().out
    assert out.startswith("not solved yet — Stub.update still raises NotImplementedError"), out


def test_the_student_edition_stub_names_the_pieces_not_passed_yet(capsys):
    namespace = {"np": np, "MyEKFSLAM": MyEKFSLAM}
    exec("def my_observe(pose, landmark):\n    raise NotImplementedError('your code here')\n\n"
         "class Student(MyEKFSLAM):\n    def __init__(self, *args, **kwargs):\n        super().__init__(*args, **kwargs)\n\n"
         "    def update(self, marker_id, r, phi):\n        raise NotImplementedError('your code here')\n", namespace)
    assert not ch04_update.check_observe(namespace["my_observe"])
    capsys.readouterr()
    assert not ch14_capstone.check_capstone(namespace["Student"])
    out = capsys.readouterr().out
    assert out.startswith("not solved yet — Student.update still raises NotImplementedError; and my_observe "
                          "(ch04_update.check_observe): it has not passed that check"), out


def test_a_piece_that_is_still_a_stub_is_named(capsys):
    def my_augment_stub(mean, cov, r, phi, Q):
        raise NotImplementedError("your code here")
    assert not ch05_initialization.check_augment(my_augment_stub)

    class CallsStub(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if marker_id not in self.ids:
                return my_augment_stub(self.mu, self.P, r, phi, None)
            return super().update(marker_id, r, phi)
    capsys.readouterr()
    assert not ch14_capstone.check_capstone(CallsStub)
    out = capsys.readouterr().out
    assert "not solved yet — CallsStub calls my_augment_stub (ch05_initialization.check_augment): it has not passed" in out, out


def test_show_mistakes_names_each_slip(capsys):
    ch14_capstone.show_mistakes()
    out = capsys.readouterr().out
    for what in ch14_capstone.MISTAKES:
        assert f"{what}:\n  step " in out or f"{what}:\n  on the seeded circle, step " in out, out


def _after_update(change):
    """A filter whose update is right, then ``change(self, new)`` spoils the state (new: the marker was new)."""
    def update(self, marker_id, r, phi):
        new = marker_id not in self.ids
        MyEKFSLAM.update(self, marker_id, r, phi)
        change(self, new, r, wrap_angle(phi))
    return type("Slip", (MyEKFSLAM,), {"update": update})


def _no_G_z(self, new, r, phi):
    if new:
        _, _, G_z = my_inverse_observe(self.mu[:3], r, phi)
        self.P[-2:, -2:] -= G_z @ my_measurement_noise(r, phi, *self.noise) @ G_z.T


def _one_side(self, new, r, phi):
    if new:
        self.P[:-2, -2:] = 0.0


def _along_phi(self, new, r, phi):
    if new:
        self.mu[-2:] = self.mu[:2] + r * np.array([np.cos(phi), np.sin(phi)])


def _nan(self, new, r, phi):
    self.P[0, 0] = np.nan


@pytest.mark.parametrize("change, fragments", [
    (_no_G_z, ["in update, in the augmentation", "Σ_m misses G_z Q G_zᵀ"]),
    (_one_side, ["in update, in the augmentation", "Σ_mx is on one side only"]),
    (_along_phi, ["in update, in the augmentation", "m lies along θ + φ, not φ"]),
    (_nan, ["your state holds NaN or inf"]),
])
def test_augmentation_slips_are_named(change, fragments):
    fails(ch14_capstone.check_capstone, _after_update(change), *fragments)


def test_more_prediction_and_update_slips_are_named():
    class GxiTransposed(MyEKFSLAM):
        def predict(self, ds_l, ds_r):
            pose, G_xi, G_u = my_odometry_step(self.mu[:3], ds_l, ds_r, self.b)
            self.P = my_predict_covariance(self.P, G_xi.T, G_u, np.diag([(self.k * ds_l) ** 2, (self.k * ds_r) ** 2]))
            self.mu[:3] = pose
    fails(ch14_capstone.check_capstone, GxiTransposed, "in predict", "the robot block used G_ξᵀ Σ_ξξ G_ξ")

    class Unwrapped(MyEKFSLAM):
        def predict(self, ds_l, ds_r):
            theta = self.mu[2]
            super().predict(ds_l, ds_r)
            self.mu[2] = theta + (ds_r - ds_l) / self.b
    fails(ch14_capstone.check_capstone, Unwrapped, "in predict", "the new heading is not wrapped", "differ by up to 6.28")

    class FirstRows(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if marker_id in self.ids and len(self.ids) > 1:
                z = np.array([r, wrap_angle(phi)])
                self.mu, self.P = my_update(self.mu, self.P, 3, z, my_measurement_noise(r, z[1], *self.noise))
            else:
                super().update(marker_id, r, phi)
    fails(ch14_capstone.check_capstone, FirstRows, "in update, in the EKF update", "you updated the rows of marker")


def test_the_quick_comparison_of_a_long_run_still_names_the_step_where_they_part():
    stream = capstone.seeded_events()
    assert ch14_capstone.side_by_side(MyEKFSLAM, stream, every_step=False).largest_gap <= 1

    class Inflated(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            super().update(marker_id, r, phi)
            if len(self.ids) > 1:
                self.P = 0.5 * (self.P + self.P.T) * (1 + 1e-3)
    quick = fails(lambda cls: ch14_capstone.side_by_side(cls, stream, every_step=False), Inflated, "step ")
    assert quick == str(pytest.raises(ExerciseFailed, ch14_capstone.side_by_side, Inflated, stream).value)


def test_when_the_pieces_are_right_the_message_points_at_the_assembly():
    class SigmaAsStd(MyEKFSLAM):
        def predict(self, ds_l, ds_r):
            self.mu[:3], G_xi, G_u = my_odometry_step(self.mu[:3], ds_l, ds_r, self.b)
            self.P = my_predict_covariance(self.P, G_xi, G_u, np.diag([abs(self.k * ds_l), abs(self.k * ds_r)]))
    fails(ch14_capstone.check_capstone, SigmaAsStd, "Σ_u holds standard deviations",
          "Your my_odometry_step and my_predict_covariance", "give the package's result: the slip is in how "
          "SigmaAsStd.predict calls them")

    class Degrees(MyEKFSLAM):
        def update(self, marker_id, r, phi):
            if marker_id in self.ids:
                return super().update(marker_id, r, phi)
            Q = my_measurement_noise(r, phi, *self.noise)
            self.mu, self.P = my_augment(self.mu, self.P, r, np.degrees(phi), Q)
            self.ids.append(marker_id)
    msg = fails(ch14_capstone.check_capstone, Degrees, "step 1 ", "in the augmentation", "m = g(ξ, z) (eq. 17)",
                "Your my_augment, given r, φ and Q", "gives the package's result: the slip is in how Degrees.update")
    assert "at (m_" in msg                       # the entry is named in the whole state, not in the block
