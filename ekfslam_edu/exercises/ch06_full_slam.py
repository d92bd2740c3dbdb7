"""Checks for notebook 06 (the whole EKF-SLAM loop on a recorded run), and the learner's own filter.

Two exercises:

- ``slam_loop(slam, encoder_t, ds_l, ds_r, frame_t, frame_observations) -> (frame_means, frame_covs)``:
  the time-synchronised loop — predict with every encoder sample up to a frame's timestamp, then update
  with that frame's observations — compared with :func:`ekfslam_edu.runs.pipeline.run_slam` on a small seeded
  run (frames at encoder times, between them, two in one encoder interval, frames that see nothing);
- ``landmark_rmse(estimated, truth) -> float``: the map error, landmarks matched by marker id,
  compared with :func:`ekfslam_edu.evaluation.metrics.position_rmse`.

:func:`own_filter` builds a filter class from the learner's pieces of chapters 01-05 that pass their checks
(:data:`PIECE_CHECKS`, :func:`recheck`), the package's piece for each of the others, and says whose each is.
"""

from __future__ import annotations

import contextlib
import io
from types import SimpleNamespace

import numpy as np

from ekfslam_edu.evaluation import metrics
from ekfslam_edu.models import motion
from ekfslam_edu.runs import pipeline
from ekfslam_edu.exercises import (call, compare, exercise, ExerciseFailed, hint_ladder, passed, print_mistakes, solved,
                                   unpack)
from ekfslam_edu.exercises import ch01_motion, ch02_prediction, ch03_aruco, ch04_update, ch05_initialization
from ekfslam_edu.filter import textbook
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.models import measurement
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.evaluation.accuracy import true_observation
from ekfslam_edu.vision.camera import Observation

NOISE = {"k": 0.04, "k_r": 0.02, "k_phi": 0.01, "sigma_r_min": 0.01, "sigma_phi_min": 0.005}
WHEELBASE = 0.3


class _Observations:
    """Duck-types :class:`ekfslam_edu.datasets.room.Observations` for :func:`pipeline.run_slam`."""

    def __init__(self, by_frame):
        self.by_frame = by_frame

    def for_frame(self, k):
        return list(self.by_frame[int(k)])


def small_run(seed: int = 606):
    """A seeded 6 s drive past five markers, shaped like a :class:`ekfslam_edu.datasets.room.Run`.

    Encoders at 50 Hz; 25 frames whose times hit encoder samples exactly, fall between samples, come two
    in one encoder interval, and one at t = 0 before any motion. Some frames see no marker.
    """
    rng = np.random.default_rng(seed)
    enc_t = np.round(np.arange(301) * 0.02, 3)
    ds_l = 0.005 + 0.001 * np.sin(np.arange(300) / 25.0) + rng.normal(0, 2e-4, 300)
    ds_r = 0.005 - 0.001 * np.sin(np.arange(300) / 25.0) + 0.0008 + rng.normal(0, 2e-4, 300)
    start = np.array([0.5, 0.4, 0.2])
    truth = motion.dead_reckoning(start, ds_l * 1.01, ds_r * 0.995, WHEELBASE)
    markers = {3: np.array([1.2, 0.6]), 8: np.array([1.6, 1.1]), 11: np.array([1.0, 1.3]),
               17: np.array([2.3, 1.0]), 21: np.array([2.0, 1.8])}
    frame_t = np.array([0.0, 0.2, 0.43, 0.6, 0.61, 0.615, 0.8, 1.0, 1.27, 1.4, 1.6, 1.8, 2.0, 2.35, 2.6, 2.8,
                        3.0, 3.33, 3.6, 3.85, 4.2, 4.6, 5.0, 5.5, 6.0])
    by_frame = []
    for k, tf in enumerate(frame_t):
        i = int(np.searchsorted(enc_t, tf, side="right")) - 1
        obs = []
        for mid, m in markers.items():
            r, phi = true_observation(truth[i], m)
            if r < 1.5 and abs(phi) < 0.6 and (k % 7) != 4:          # every 7th frame sees nothing
                obs.append(Observation(mid, r + rng.normal(0, 0.01), phi + rng.normal(0, 0.005)))
        by_frame.append(obs)
    return SimpleNamespace(encoder_t=enc_t, ds_l=ds_l, ds_r=ds_r, frame_t=frame_t, by_frame=by_frame,
                           truth_poses=truth, start=start, markers=markers)


def _as_run(sr):
    """The small run in the shape :func:`pipeline.run_slam` reads."""
    return SimpleNamespace(name="seeded run", noise=dict(NOISE), truth_poses=sr.truth_poses, wheelbase=WHEELBASE,
                           markers=sr.markers,
                           encoder_t=sr.encoder_t, frame_t=sr.frame_t, observations=_Observations(sr.by_frame),
                           wheel_displacements=lambda: (sr.ds_l, sr.ds_r))


def new_filter(sr) -> EKFSLAM:
    return EKFSLAM(pose=sr.start, wheelbase=WHEELBASE, **NOISE)


def reference_slam_loop(slam, encoder_t, ds_l, ds_r, frame_t, frame_observations, *, mistake=None):
    """The package's answer to the loop exercise (what :func:`pipeline.run_slam` does), for demonstrations.

    ``mistake="strict"`` predicts only while ``encoder_t[i+1] < frame_t`` (a sample exactly at a frame's
    time comes too late); ``mistake="swapped_wheels"`` passes ``(ds_r, ds_l)`` to ``slam.predict``.
    Returns ``(frame_means, frame_covs)``.
    """
    if mistake not in (None, "strict", "swapped_wheels"):
        raise ValueError(f"mistake: unknown {mistake!r}; use None, 'strict' or 'swapped_wheels'")
    means, covs, i = [], [], 0
    for k, t_k in enumerate(frame_t):
        while i + 1 < len(encoder_t) and (encoder_t[i + 1] < t_k if mistake == "strict" else encoder_t[i + 1] <= t_k):
            slam.predict(*((ds_r[i], ds_l[i]) if mistake == "swapped_wheels" else (ds_l[i], ds_r[i])))
            i += 1
        for obs in frame_observations[k]:
            slam.update(*obs)
        means.append(slam.mean)
        covs.append(slam.cov)
    return means, covs


def _variant(sr, mode):
    """A wrong loop the learner may have written (for the hints): frame means only."""
    slam = new_filter(sr)
    t, n = sr.encoder_t, sr.encoder_t.size
    means, i = [], 0
    if mode == "all_predictions_first":
        for j in range(n - 1):
            slam.predict(sr.ds_l[j], sr.ds_r[j])
    for k, tf in enumerate(sr.frame_t):
        if mode == "update_first":
            for o in sr.by_frame[k]:
                slam.update(*o)
        if mode == "swapped_wheels":
            while i + 1 < n and t[i + 1] <= tf:
                slam.predict(sr.ds_r[i], sr.ds_l[i])
                i += 1
        if mode == "strict":
            while i + 1 < n and t[i + 1] < tf:
                slam.predict(sr.ds_l[i], sr.ds_r[i])
                i += 1
        elif mode in ("update_first", "all_predictions_first"):
            while i + 1 < n and t[i + 1] <= tf:
                slam.predict(sr.ds_l[i], sr.ds_r[i])
                i += 1
        elif mode == "start_time":
            while i < n - 1 and t[i] <= tf:
                slam.predict(sr.ds_l[i], sr.ds_r[i])
                i += 1
        if mode != "update_first":
            for o in sr.by_frame[k]:
                slam.update(*o)
        means.append(slam.mean)
    return means


LOOP_MISTAKES = {
    "strict": "a frame taken exactly at an encoder sample's time must come after that sample's prediction: "
              "predict while encoder_t[i+1] <= frame_t (not <)",
    "start_time": "ds_l[i], ds_r[i] is the motion from encoder_t[i] to encoder_t[i+1]: use it only when its end "
                  "time encoder_t[i+1] <= frame_t — you predicted one step into the frame's future",
    "update_first": "you updated with a frame before predicting up to its timestamp: the observations then "
                    "correct a pose from the past",
    "all_predictions_first": "you ran every prediction first and every update afterwards: each frame must be used "
                             "at its own time, between the predictions (time synchronisation)",
    "swapped_wheels": "the wheels are swapped: slam.predict takes (ds_l, ds_r), left first — with them swapped the "
                      "filter turns right where the robot turned left",
}


@exercise("slam_loop")
def check_slam_loop(func) -> None:
    """Check ``func(slam, encoder_t, ds_l, ds_r, frame_t, frame_observations) -> (frame_means, frame_covs)``."""
    sr = small_run()
    ref = pipeline.run_slam(_as_run(sr), use_frames=False, record_covariances=True)
    slam = new_filter(sr)
    out = unpack(call(func, slam, sr.encoder_t.copy(), sr.ds_l.copy(), sr.ds_r.copy(), sr.frame_t.copy(),
                      [list(o) for o in sr.by_frame], name="slam_loop"), 2, "frame_means, frame_covs", "slam_loop")
    means, covs = out
    n_frames = sr.frame_t.size
    for what, seq in (("frame_means", means), ("frame_covs", covs)):
        if not hasattr(seq, "__len__") or len(seq) != n_frames:
            raise ExerciseFailed(f"{what} must have one entry per frame ({n_frames}), got "
                                 f"{len(seq) if hasattr(seq, '__len__') else type(seq).__name__}")
    variants = {m: _variant(sr, m) for m in LOOP_MISTAKES}
    for k in range(n_frames):
        inputs = f"frame {k} (t = {sr.frame_t[k]:.3f} s, {len(sr.by_frame[k])} observations)"
        got = np.asarray(means[k], dtype=float).reshape(-1)
        exp = ref.frame_means[k]
        if got.size != exp.size:
            raise ExerciseFailed(f"frame_means for {inputs}: state has {got.size} entries, expected {exp.size} "
                                 f"(3 + 2 × {(exp.size - 3) // 2} landmarks) — was every observation used?")
        hints = [(variants[m][k], LOOP_MISTAKES[m]) for m in LOOP_MISTAKES if variants[m][k].size == exp.size]
        compare(got, exp, "state mean after the frame", inputs, hints, atol=1e-9)
        cov = np.asarray(covs[k], dtype=float)
        if cov.shape != (exp.size, exp.size):
            raise ExerciseFailed(f"frame_covs for {inputs}: shape {cov.shape}, expected {(exp.size, exp.size)}")
        compare(cov, ref.frame_covs[k], "covariance after the frame", inputs, atol=1e-12)
    passed(f"slam_loop matches pipeline.run_slam on {n_frames} frames of a seeded run "
           "(frames at, between and within encoder samples)")


# ------------------------------------------------------------------ landmark RMSE
def rmse_cases():
    rng = np.random.default_rng(616)
    truth = {int(i): rng.uniform(0, 5, 2) for i in (2, 5, 7, 13, 19, 23)}
    cases = []
    for ids in ((13, 2, 23, 7), (5, 19, 2, 7, 13, 23)):      # state order = order first seen, not sorted
        est = {i: truth[i] + rng.normal(0, 0.03, 2) for i in ids}
        cases.append((est, truth))
    est = {i: truth[i] + rng.normal(0, 0.03, 2) for i in (7, 2)}
    est[31] = np.array([9.0, 9.0])                              # an id that is not in the true map
    cases.append((est, truth))
    return cases


def reference_landmark_rmse(estimated, truth) -> float:
    ids = [i for i in estimated if i in truth]
    return metrics.position_rmse(np.array([estimated[i] for i in ids]), np.array([truth[i] for i in ids]))


@exercise("landmark_rmse")
def check_landmark_rmse(func) -> None:
    """Check ``func(estimated, truth) -> float``: dicts ``{marker_id: (x, y)}``; ids not in truth ignored."""
    for est, truth in rmse_cases():
        inputs = f"estimated ids {list(est)}, true ids {sorted(truth)}"
        got = call(func, {k: np.array(v) for k, v in est.items()}, {k: np.array(v) for k, v in truth.items()},
                   name="landmark_rmse")
        exp = reference_landmark_rmse(est, truth)
        ids = [i for i in est if i in truth]
        e = np.array([est[i] - truth[i] for i in ids])
        d = np.hypot(e[:, 0], e[:, 1])
        sorted_ids = sorted(truth)[:len(est)]
        hints = [(np.mean(d), "that is the mean distance; the RMSE is √(mean of squared distances)"),
                 (np.sqrt(np.mean(e ** 2)), "you averaged over x and y separately (dividing by 2N): the RMSE of "
                                            "positions is √(mean over landmarks of dx² + dy²)"),
                 (np.mean(d ** 2), "take the square root of the mean squared distance")]
        if 31 not in est:
            by_order = np.array([est[i] for i in est]) - np.array([truth[i] for i in sorted_ids])
            hints.append((np.sqrt(np.mean(np.sum(by_order ** 2, axis=1))),
                          "landmarks must be matched by marker id, not by position in the list: the map is in "
                          "the order first seen"))
        try:
            got_f = float(np.squeeze(got))
        except (TypeError, ValueError) as exc:
            raise ExerciseFailed(f"landmark_rmse must return one number, got {type(got).__name__}") from exc
        if 31 in est and not np.isfinite(got_f):
            raise ExerciseFailed(f"landmark_rmse for {inputs}: returned {got_f}; skip ids that are not in the true map")
        compare(got_f, exp, "landmark RMSE [m]", inputs, hints, atol=1e-12)
    passed(f"landmark_rmse matches metrics.position_rmse on {len(rmse_cases())} maps (matched by id)")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
HINTS = {
    "slam_loop": [
        "Go through the frames in time order; before a frame is used, predict with every encoder interval "
         "that ends at or before the frame's time.",
        "ds_l[i], ds_r[i] is the motion from encoder_t[i] to encoder_t[i+1]: keep the index i of the "
         "encoder sample the filter is at, and predict while encoder_t[i+1] <= frame_t[k].",
        "slam.predict takes the wheels left first, (ds_l, ds_r). After the predictions, update with every "
         "(marker_id, r, phi) of the frame (slam.update adds a new marker itself).",
        "Record the state after each frame, one entry per frame in each of the two lists: check that both "
         "are as long as frame_t before you run the check.",
    ],
    "landmark_rmse": [
        "Match landmarks by marker id; skip estimated ids that are not in the true map.",
        "For each matched id the error is the distance ‖m̂ − m‖; the RMSE is the square root of the mean "
         "squared distance.",
        "Average over landmarks, not over x and y separately: one squared distance per landmark.",
        "Check by hand on two landmarks 3 cm and 4 cm off: the RMSE is √((9 + 16)/2) cm ≈ 3.5 cm, not 5 cm "
         "or 2.5 cm; return a plain float in metres.",
    ],
}
hint = hint_ladder(HINTS)


def _strict_loop(slam, encoder_t, ds_l, ds_r, frame_t, frame_observations):
    return reference_slam_loop(slam, encoder_t, ds_l, ds_r, frame_t, frame_observations, mistake="strict")


def _swapped_wheels_loop(slam, encoder_t, ds_l, ds_r, frame_t, frame_observations):
    return reference_slam_loop(slam, encoder_t, ds_r, ds_l, frame_t, frame_observations)


MISTAKES = {"a strict < in the synchronisation": _strict_loop,
            "the wheels swapped in slam.predict": _swapped_wheels_loop}


def show_mistakes(*names: str) -> None:
    """Print what :func:`check_slam_loop` says about the usual slips (``names``: keys of :data:`MISTAKES`)."""
    print_mistakes(MISTAKES, names, check=check_slam_loop)


# ------------------------------------------------------------------ the learner's own filter, from 01-05
#: the chapter checks of the filter's pieces, by dotted name (chapter 14 checks them again the same way)
PIECE_CHECKS = {"ch01_motion.check_odometry_step": ch01_motion.check_odometry_step,
                "ch02_prediction.check_predict_covariance": ch02_prediction.check_predict_covariance,
                "ch03_aruco.check_measurement_noise": ch03_aruco.check_measurement_noise,
                "ch04_update.check_observe": ch04_update.check_observe, "ch04_update.check_update": ch04_update.check_update,
                "ch05_initialization.check_inverse_observe": ch05_initialization.check_inverse_observe,
                "ch05_initialization.check_augment": ch05_initialization.check_augment}


def recheck(g, check: str) -> tuple[str | None, bool]:
    """Run the chapter check of a piece quietly: ``(None, False)`` if it passes, else ``(why, failed)`` — the
    check's own message when it fails, or that it is still a stub."""
    if solved(g):
        return None, False
    fn = PIECE_CHECKS.get(check)
    if fn is None:
        return "it has not passed that check in this session yet (run the cells above)", False
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            ok = fn(g)
        except ExerciseFailed as exc:
            return f"it fails that check: {exc}", True
    return (None, False) if ok else ("it has not passed that check: it is still a stub (raises NotImplementedError)",
                                     False)


def _package_update(mean, cov, index, z, Q):
    """The package's update piece (eq. 14-15): the literal filter of Table 10.1 on the given state."""
    f = textbook.TextbookEKFSLAM.from_state(mean, cov, range((mean.size - 3) // 2), wheelbase=0.3, k=0.0,
                                            k_r=0.0, k_phi=0.0)
    f.update((index - 3) // 2, float(z[0]), float(z[1]), Q=Q)
    return f.mean, f.cov


#: (the notebook's name for the piece, its check, the package's piece used while the learner's does not pass)
OWN_PIECES = (("my_odometry_step", "ch01_motion.check_odometry_step", motion.odometry_step),
              ("my_predict_covariance", "ch02_prediction.check_predict_covariance",
               ch02_prediction.full_matrix_prediction),
              ("my_measurement_noise", "ch03_aruco.check_measurement_noise", measurement.measurement_noise),
              ("my_update", "ch04_update.check_update", _package_update),
              ("my_augment", "ch05_initialization.check_augment", ch05_initialization.reference_augment))


class _Own:
    """EKF-SLAM made of five pieces (``pieces``: name → function): the face of :class:`EKFSLAM` the loop reads."""

    pieces: dict = {}

    def __init__(self, pose, wheelbase, k, k_r, k_phi, sigma_r_min=0.0, sigma_phi_min=0.0):
        self.mu, self.P, self.ids = np.array(pose, dtype=float), np.zeros((3, 3)), []
        self.b, self.k, self.noise = wheelbase, k, (k_r, k_phi, sigma_r_min, sigma_phi_min)

    def predict(self, ds_l, ds_r):
        pose, G_xi, G_u = self.pieces["my_odometry_step"](self.mu[:3].copy(), ds_l, ds_r, self.b)
        sigma_u = motion.control_covariance(ds_l, ds_r, self.k)
        self.P = np.asarray(self.pieces["my_predict_covariance"](self.P.copy(), G_xi, G_u, sigma_u), dtype=float)
        self.mu = np.concatenate([np.asarray(pose, dtype=float), self.mu[3:]])

    def update(self, marker_id, r, phi):
        z = np.array([r, wrap_angle(phi)])
        Q = np.asarray(self.pieces["my_measurement_noise"](r, z[1], *self.noise), dtype=float)
        if marker_id in self.ids:
            out = self.pieces["my_update"](self.mu.copy(), self.P.copy(), 3 + 2 * self.ids.index(marker_id), z, Q)
        else:
            out = self.pieces["my_augment"](self.mu.copy(), self.P.copy(), r, z[1], Q)
            self.ids.append(marker_id)
        self.mu, self.P = (np.asarray(a, dtype=float) for a in out)

    mean = property(lambda self: self.mu.copy())
    cov = property(lambda self: self.P.copy())
    pose = property(lambda self: self.mu[:3].copy())
    pose_cov = property(lambda self: self.P[:3, :3].copy())
    landmark_ids = property(lambda self: list(self.ids))
    landmarks = property(lambda self: {m: self.mu[3 + 2 * j:5 + 2 * j].copy() for j, m in enumerate(self.ids)})


def own_filter(namespace: dict):
    """``(cls, whose)``: a filter class made of the learner's pieces in ``namespace`` (a notebook's ``globals()``)
    that pass their chapter checks, and the package's piece for each of the others; ``whose`` says, per piece,
    ``"yours"`` or why it is still the package's."""
    chosen, whose = {}, {}
    for name, check, package_piece in OWN_PIECES:
        g = namespace.get(name)
        why = f"not defined in this notebook ({name})" if not callable(g) else recheck(g, check)[0]
        chosen[name] = package_piece if why else g
        whose[name] = "yours" if not why else f"the package's — {why}"
    return type("YourEKFSLAM", (_Own,), {"pieces": chosen}), whose
