"""The main job: a recorded run → ArUco → EKF-SLAM, time-synchronised, with a summary and a figure.

``python -m ekfslam_edu run [PATH] [--observations] [--out DIR] [--no-progress]``

Synchronisation: the encoder samples drive :meth:`EKFSLAM.predict` one by one; a camera frame taken at
time ``t_f`` is used right after the last encoder sample with ``t ≤ t_f`` (every prediction up to the
frame's timestamp, then the update with that frame's observations). The filter starts at the
ground-truth start pose with zero covariance (the map frame *is* the start pose) and uses the run's
recommended noise (``run.noise``).

For notebooks: :func:`run_slam` returns a :class:`SlamResult`, :func:`summarize` the numbers and
:func:`plot_result` the figure.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ekfslam_edu import metrics
from ekfslam_edu.datasets import load_run
from ekfslam_edu.motion import odometry_step
from ekfslam_edu.slam import EKFSLAM, UpdateResult


@dataclass
class SlamResult:
    """Everything one run of the filter produced (arrays indexed like ``run.encoder_t``)."""

    t: np.ndarray                  # (N,) encoder timestamps
    poses: np.ndarray              # (N, 3) filtered pose after each encoder sample (and any frame at it)
    pose_covs: np.ndarray          # (N, 3, 3)
    dead_reckoning: np.ndarray     # (N, 3) the same odometry integrated without updates
    truth: np.ndarray              # (N, 3)
    frame_t: np.ndarray            # (M,)
    frame_means: list = field(default_factory=list)          # state mean after each frame
    frame_landmark_ids: list = field(default_factory=list)   # ids in state order after each frame
    frame_covs: list = field(default_factory=list)           # state covariance after each frame, if recorded
    updates: list = field(default_factory=list)              # [(t, UpdateResult)]
    slam: EKFSLAM | None = None
    wall_time: float = 0.0
    source: str = "frames"

    @property
    def nis(self) -> np.ndarray:
        """NIS of every re-observation (gated ones included)."""
        return np.array([u.nis for _, u in self.updates if u.nis is not None], dtype=float)


class _Bar:
    """A plain text progress bar on stderr."""

    def __init__(self, total: int, label: str, enabled: bool):
        self.total, self.label, self.enabled = max(int(total), 1), label, enabled
        self.t0 = time.perf_counter()
        self.last = -1

    def __call__(self, done: int):
        if not self.enabled:
            return
        pct = int(100 * done / self.total)
        if pct == self.last and done < self.total:
            return
        self.last = pct
        bar = "#" * (pct * 30 // 100)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {pct:3d}% {time.perf_counter() - self.t0:5.1f} s")
        if done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_slam(run, use_frames: bool = True, progress: bool = False, filter_kwargs=None,
             front_end=None, record_covariances: bool = False) -> SlamResult:
    """EKF-SLAM over a whole run.

    Parameters
    ----------
    run : :class:`ekfslam_edu.datasets.Run`
    use_frames : bool
        True: decode every frame and run the vision front end (:class:`aruco.MarkerFrontEnd`);
        False: use the precomputed ``run.observations``.
    progress : bool
        Draw a text progress bar on stderr.
    filter_kwargs : dict, optional
        Overrides/additions for :class:`EKFSLAM` (e.g. ``{"gate_probability": 0.999}``, ``{"k": 0.05}``).
    front_end : aruco.MarkerFrontEnd, optional
        A configured front end (default ``MarkerFrontEnd.from_run(run)``).
    record_covariances : bool
        Keep a copy of the whole state covariance after every frame in ``frame_covs`` (for replaying the
        run, e.g. :func:`ekfslam_edu.widgets.slam_time_slider`). Off by default: it costs
        ``frames × n²`` memory that the summary does not need.
    """
    t_start = time.perf_counter()
    kwargs = dict(run.noise)
    kwargs.update(filter_kwargs or {})
    start = np.array(run.truth_poses[0], dtype=float)
    slam = EKFSLAM(pose=start, wheelbase=run.wheelbase, **kwargs)
    if use_frames:
        from ekfslam_edu.aruco import MarkerFrontEnd
        fe = front_end or MarkerFrontEnd.from_run(run)
        get_obs = lambda k: fe.process(run.frame(k))  # noqa: E731
    else:
        get_obs = run.observations.for_frame

    ds_l, ds_r = run.wheel_displacements()
    n = run.encoder_t.size
    poses = np.empty((n, 3))
    covs = np.empty((n, 3, 3))
    dr = np.empty((n, 3))
    dr[0] = start
    frame_t = np.asarray(run.frame_t, dtype=float)
    res = SlamResult(t=np.asarray(run.encoder_t, dtype=float), poses=poses, pose_covs=covs, dead_reckoning=dr,
                     truth=np.asarray(run.truth_poses, dtype=float), frame_t=frame_t, slam=slam,
                     source="frames" if use_frames else "observations")
    bar = _Bar(n, "ekf-slam" + (" (frames)" if use_frames else ""), progress)
    k = 0                                     # next frame to use
    enc_t = res.t
    for i in range(n):
        if i > 0:
            slam.predict(ds_l[i - 1], ds_r[i - 1])
            dr[i] = odometry_step(dr[i - 1], ds_l[i - 1], ds_r[i - 1], run.wheelbase)[0]
        t_next = enc_t[i + 1] if i + 1 < n else math.inf
        # frames taken before the next encoder sample: the prediction has reached their time
        while k < frame_t.size and frame_t[k] < t_next - 1e-9:
            for obs in get_obs(k):
                u: UpdateResult = slam.update(obs.marker_id, obs.r, obs.phi)
                res.updates.append((float(frame_t[k]), u))
            res.frame_means.append(slam.mean)
            res.frame_landmark_ids.append(slam.landmark_ids)
            if record_covariances:
                res.frame_covs.append(slam.cov)
            k += 1
        poses[i] = slam.pose
        covs[i] = slam.pose_cov
        if i % 200 == 0 or i == n - 1:
            bar(i + 1)
    res.wall_time = time.perf_counter() - t_start
    return res


def summarize(result: SlamResult, run) -> dict:
    """Accuracy and consistency of a :class:`SlamResult` against the run's ground truth.

    Landmark RMSE compares the map with the true markers directly (no alignment: the map frame is the
    start pose, which equals the true start pose). Landmark consistency: the NEES ``eᵀ Σ_m⁻¹ e`` (2 dof)
    of each mapped true marker at the end of the run, its mean (2 for a consistent filter), and the
    fraction of markers inside their 3σ ellipse (NEES ≤ 9; 98.9 % for a consistent filter). NIS
    statistics use every re-observation the filter accepted; the 95 % bounds are the two-sided χ²(2)
    quantiles. Pose consistency: the NEES (3 dof) of the filtered pose at every encoder sample whose
    covariance is well conditioned (the start, known exactly, and the first steps, whose covariance
    has rank 2, are skipped), its mean (3 for a consistent
    filter) and the fraction inside the two-sided 95 % χ²(3) bounds.
    """
    slam = result.slam
    lms = slam.landmarks
    mapped = [i for i in lms if i in run.markers]
    lm_err = np.array([lms[i] - run.markers[i] for i in mapped]).reshape(-1, 2)
    lm_nees = np.array([metrics.nees(e, slam.landmark_cov(i)) for i, e in zip(mapped, lm_err, strict=True)], dtype=float)
    nis = np.array([u.nis for _, u in result.updates if u.nis is not None and u.accepted], dtype=float)
    lo, hi = metrics.chi2_bounds(2, 1, 0.95)
    truth = result.truth
    pose_err = metrics.pose_error(result.poses, truth)
    eig = np.linalg.eigvalsh(result.pose_covs)
    usable = eig[:, 0] > 1e-9 * eig[:, -1]          # skip the exactly known start and its rank-deficient first steps
    pose_nees = np.array([metrics.nees(e, c) for e, c in zip(pose_err[usable], result.pose_covs[usable], strict=True)])
    plo, phi_ = metrics.chi2_bounds(3, 1, 0.95)
    return {
        "source": result.source,
        "markers_mapped": len(mapped),
        "markers_total": len(run.markers),
        "unknown_ids": sorted(set(lms) - set(run.markers)),
        "slam_position_rmse": metrics.position_rmse(result.poses, truth),
        "dr_position_rmse": metrics.position_rmse(result.dead_reckoning, truth),
        "slam_heading_rmse": metrics.heading_rmse(result.poses, truth),
        "dr_heading_rmse": metrics.heading_rmse(result.dead_reckoning, truth),
        "slam_final_position_error": float(np.hypot(*(result.poses[-1, :2] - truth[-1, :2]))),
        "dr_final_position_error": float(np.hypot(*(result.dead_reckoning[-1, :2] - truth[-1, :2]))),
        "landmark_rmse": float(np.sqrt(np.mean(np.sum(lm_err ** 2, axis=1)))) if mapped else float("nan"),
        "landmark_max_error": float(np.max(np.hypot(lm_err[:, 0], lm_err[:, 1]))) if mapped else float("nan"),
        "landmark_nees": lm_nees,
        "landmark_nees_mean": float(np.mean(lm_nees)) if mapped else float("nan"),
        "landmark_fraction_in_3sigma": float(np.mean(lm_nees <= 9.0)) if mapped else float("nan"),
        "pose_nees_mean": float(np.mean(pose_nees)) if pose_nees.size else float("nan"),
        "pose_nees_fraction_in_95": metrics.fraction_inside(pose_nees, plo, phi_) if pose_nees.size else float("nan"),
        "n_observations": len(result.updates),
        "n_rejected_by_gate": sum(1 for _, u in result.updates if not u.accepted),
        "nis_mean": float(np.mean(nis)) if nis.size else float("nan"),
        "nis_fraction_in_95": metrics.fraction_inside(nis, lo, hi) if nis.size else float("nan"),
        "nis_bounds_95": (lo, hi),
        "wall_time": float(result.wall_time),
    }


def format_summary(s: dict) -> str:
    lines = [
        f"source:            {s['source']}",
        f"markers mapped:    {s['markers_mapped']} / {s['markers_total']}"
        + (f"  (unknown ids {s['unknown_ids']})" if s["unknown_ids"] else ""),
        f"position RMSE:     SLAM {100 * s['slam_position_rmse']:.1f} cm   dead reckoning {100 * s['dr_position_rmse']:.1f} cm"
        f"   (ratio {s['slam_position_rmse'] / s['dr_position_rmse']:.2f})",
        f"heading RMSE:      SLAM {math.degrees(s['slam_heading_rmse']):.2f} deg   dead reckoning {math.degrees(s['dr_heading_rmse']):.2f} deg",
        f"final position:    SLAM {100 * s['slam_final_position_error']:.1f} cm   dead reckoning {100 * s['dr_final_position_error']:.1f} cm",
        f"landmark RMSE:     {100 * s['landmark_rmse']:.2f} cm (max {100 * s['landmark_max_error']:.2f} cm)",
        f"landmark NEES:     mean {s['landmark_nees_mean']:.2f} (2 for a consistent filter), "
        f"{100 * s['landmark_fraction_in_3sigma']:.0f}% of the true markers inside their 3σ ellipse (98.9% expected)",
        f"pose NEES:         mean {s['pose_nees_mean']:.2f} (3 for a consistent filter), "
        f"{100 * s['pose_nees_fraction_in_95']:.1f}% of the samples inside the 95% chi2(3) bounds",
        f"observations:      {s['n_observations']} ({s['n_rejected_by_gate']} rejected by the gate)",
        f"NIS:               mean {s['nis_mean']:.2f} (2 for a consistent filter), "
        f"{100 * s['nis_fraction_in_95']:.1f}% inside the 95% chi2(2) bounds "
        f"[{s['nis_bounds_95'][0]:.3f}, {s['nis_bounds_95'][1]:.2f}]",
        f"time:              {s['wall_time']:.1f} s elapsed",
    ]
    return "\n".join(lines)


def _ellipse(ax, mean, cov, n_sigma=3.0, **kw):
    try:
        from ekfslam_edu.plotting import covariance_ellipse
    except ImportError:   # plotting is written separately; keep the figure working without it
        from matplotlib.patches import Ellipse
        vals, vecs = np.linalg.eigh(np.asarray(cov, dtype=float))
        vals = np.clip(vals, 0, None)
        angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        e = Ellipse(mean, 2 * n_sigma * math.sqrt(vals[1]), 2 * n_sigma * math.sqrt(vals[0]), angle=angle,
                    fill=False, **kw)
        ax.add_patch(e)
        return e
    return covariance_ellipse(ax, mean, cov, n_sigma=n_sigma, **kw)


def plot_result(result: SlamResult, run, ax=None):
    """Ground truth, dead reckoning, SLAM trajectory, mapped markers with 3σ ellipses, true markers."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(8, 7))
    tr, dr, sl = result.truth, result.dead_reckoning, result.poses
    ax.plot(tr[:, 0], tr[:, 1], color="0.2", lw=1.2, label="ground truth")
    ax.plot(dr[:, 0], dr[:, 1], color="tab:red", lw=1.0, ls="--", label="dead reckoning")
    ax.plot(sl[:, 0], sl[:, 1], color="tab:blue", lw=1.0, label="EKF-SLAM")
    true = np.array([run.markers[i] for i in sorted(run.markers)])
    ax.scatter(true[:, 0], true[:, 1], marker="s", s=30, facecolors="none", edgecolors="0.3", label="true markers")
    slam = result.slam
    lms = slam.landmarks
    if lms:
        est = np.array(list(lms.values()))
        ax.scatter(est[:, 0], est[:, 1], marker="+", s=40, color="tab:blue", label="mapped markers (3σ)")
        for mid, m in lms.items():
            _ellipse(ax, m, slam.landmark_cov(mid), n_sigma=3, color="tab:blue", lw=0.8)
    ax.plot(*tr[0, :2], "o", color="k", ms=5, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{run.name}: EKF-SLAM from {result.source}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return ax


def cli(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m ekfslam_edu run",
                                description="EKF-SLAM on a recorded run: frames → ArUco → filter; prints a summary "
                                            "and saves a figure.")
    p.add_argument("path", nargs="?", default=None, help="run directory (default: the bundled data/room)")
    p.add_argument("--observations", action="store_true",
                   help="use the precomputed observations.csv instead of running the vision front end")
    p.add_argument("--out", default="artifacts", help="directory for the figure (default ./artifacts)")
    p.add_argument("--gate", type=float, default=None, metavar="P",
                   help="reject re-observations beyond the χ²(2) quantile P (e.g. 0.999); default no gate")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        run = load_run(a.path)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    kw = {} if a.gate is None else {"gate_probability": a.gate}
    result = run_slam(run, use_frames=not a.observations, progress=not a.no_progress, filter_kwargs=kw)
    summary = summarize(result, run)
    print(format_summary(summary))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 7))
    plot_result(result, run, ax=ax)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fig_path = out / f"run_{run.name}.png"
    fig.savefig(fig_path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    print(f"figure:            {fig_path}")
    return 0
