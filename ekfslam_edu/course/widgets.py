"""Thin ipywidgets wrappers around tested drawing functions.

Every interactive figure in the course has two halves:

- a *drawing function* (``motion_banana_figure``, ``slam_frame_figure``) that takes plain numbers and
  arrays and returns a matplotlib ``Figure`` — it is tested like any other function;
- a *widget* (``motion_banana``, ``slam_time_slider``) that only wires sliders to it: an
  ``ipywidgets.VBox`` of sliders and one ``ipywidgets.Output``. Whenever a slider moves, a fresh figure
  is drawn and its PNG becomes the Output's one output (its synced ``outputs`` state), so the picture
  visibly changes in any front end, whatever the matplotlib backend.

  The PNG is set as state, not shown with ``plt.show()`` inside ``with out:``: output captured that way
  during a cell is, under nbclient (``jupyter nbconvert --execute``, the student-edition test), sent
  back by nbclient's Output-widget mimic as ``comm_msg`` on the shell channel while it awaits the
  cell's ``execute_reply``. jupyter_client sends it raw on the asyncio socket, which can swallow the
  reply's wake-up: the kernel is idle and the client waits until the cell timeout (forever without
  one). ``tests/course/test_widget_shell_traffic.py`` checks the client sends no such message.

The widget records how often it redrew in ``box.redraws`` (handy for tests and for the curious).
All randomness is seeded.
"""

from __future__ import annotations

import base64
import io
import traceback

import matplotlib.pyplot as plt
import numpy as np

from ekfslam_edu.models import motion
from ekfslam_edu.models.noise import WheelSlip
from ekfslam_edu.evaluation import plotting

__all__ = [
    "png_output",
    "interactive_figure",
    "motion_banana_data",
    "motion_banana_figure",
    "motion_banana",
    "slam_frame_figure",
    "slam_time_widget",
    "slam_time_slider",
]

DPI = 80


# ------------------------------------------------------------------ the wiring
def png_output(fig) -> dict:
    """``fig`` as one notebook output (``display_data``): its PNG, as the inline backend shows it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    return {"output_type": "display_data", "metadata": {},
            "data": {"image/png": base64.b64encode(buf.getvalue()).decode("ascii"), "text/plain": repr(fig)}}


def interactive_figure(draw, sliders: dict):
    """``VBox(sliders + [Output])`` that calls ``draw(**{name: slider.value})`` on every change.

    ``draw`` must return a pyplot figure (made with ``plt.subplots``/``plt.figure``); its PNG is set as
    the Output's one output (:func:`png_output`) and the figure closed, so figures never pile up.
    """
    import ipywidgets as widgets  # imported on use: the package itself does not need a front end

    out = widgets.Output()
    box = widgets.VBox(list(sliders.values()) + [out])
    box.out = out
    box.sliders = dict(sliders)
    box.redraws = 0

    def redraw(change=None):
        values = {name: s.value for name, s in sliders.items()}
        try:
            fig = draw(**values)
        except Exception as e:                     # shown where the picture would be, as `with out:` did
            out.outputs = ({"output_type": "error", "ename": type(e).__name__, "evalue": str(e),
                            "traceback": traceback.format_exc().splitlines()},)
            raise
        try:
            out.outputs = (png_output(fig),)       # state, not captured display output: see the module docstring
        finally:
            plt.close(fig)
        box.redraws += 1

    for slider in sliders.values():
        slider.observe(redraw, names="value")
    box.redraw = redraw
    redraw()
    return box


# ------------------------------------------------------------------ notebook 01: the banana
def motion_banana_data(k=0.1, b=0.3, steps=30, ds_l=0.09, ds_r=0.11, n_samples=400, seed=0):
    """Sampled and linearised pose uncertainty after ``steps`` odometry steps (eq. 1-4).

    The robot starts at the origin with a perfectly known pose and every step commands the wheel
    displacements ``ds_l``, ``ds_r``. Samples draw each wheel's displacement error from the filter's own
    odometry model, :class:`~ekfslam_edu.models.noise.WheelSlip` (``N(0, (k Δs)²)`` per wheel, its seeded
    ``.sample``) and integrate eq. 1 exactly; the linearised filter propagates
    ``Σ ← G_ξ Σ G_ξᵀ + G_u Σ_u G_uᵀ`` (``Σ_u``: the same model's ``.cov``) along the noise-free path. The
    draws are the same seeded standard normals scaled by ``k``, so changing ``k`` stretches the same cloud.

    Returns
    -------
    dict with ``samples`` (n_samples, 3) final poses, ``path`` (steps+1, 3) noise-free poses,
    ``cov`` (3, 3) linearised final covariance.
    """
    steps = int(steps)
    n_samples = int(n_samples)
    if steps < 1 or n_samples < 1:
        raise ValueError(f"steps and n_samples must be >= 1, got {steps}, {n_samples}")
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    wheels = WheelSlip(k)
    errors = wheels.sample(np.random.default_rng(seed), ds_l, ds_r, size=(n_samples, steps))   # [e_l, e_r] per step

    path = np.zeros((steps + 1, 3))
    cov = np.zeros((3, 3))
    sigma_u = wheels.cov(ds_l, ds_r)                                # Σ_u, eq. 2
    for i in range(steps):
        path[i + 1], G_xi, G_u = motion.odometry_step(path[i], ds_l, ds_r, b)
        cov = G_xi @ cov @ G_xi.T + G_u @ sigma_u @ G_u.T              # eq. 3, 4 (the robot block of eq. 6)

    samples = np.zeros((n_samples, 3))
    for i in range(steps):                                          # every sample at once, one step at a time
        samples = motion.odometry_step_batch(samples, ds_l + errors[:, i, 0], ds_r + errors[:, i, 1], b)
    return {"samples": samples, "path": path, "cov": 0.5 * (cov + cov.T)}


def _inside_fraction(samples_xy, mean, cov, n_sigma):
    d = samples_xy - mean
    try:
        m2 = np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov), d)
    except np.linalg.LinAlgError:
        return float("nan")
    return float(np.mean(m2 <= n_sigma ** 2))


def motion_banana_figure(k=0.1, b=0.3, steps=30, ds_l=0.09, ds_r=0.11, n_samples=400, seed=0, n_sigma=3.0,
                         figsize=(5.5, 4.5)):
    """Figure: sampled final positions (the "banana") against the linearised ``n_sigma`` ellipse.

    Parameters as :func:`motion_banana_data`. The title reports which share of the samples falls
    inside the ellipse (for a Gaussian, 98.9 % inside 3σ): the smaller it is, the worse the
    linearisation.
    """
    data = motion_banana_data(k, b, steps, ds_l, ds_r, n_samples, seed)
    samples, path, cov = data["samples"], data["path"], data["cov"]
    fig, ax = plt.subplots(figsize=figsize, dpi=DPI)
    ax.scatter(samples[:, 0], samples[:, 1], s=4, alpha=0.35, color="tab:blue", label="sampled poses")
    plotting.plot_trajectory(ax, path, color="black", linewidth=1, label="noise-free path")
    plotting.draw_robot(ax, path[0], size=0.08, facecolor="0.7")
    plotting.draw_robot(ax, path[-1], size=0.08)
    if k > 0:
        plotting.covariance_ellipse(ax, path[-1, :2], cov[:2, :2], n_sigma, edgecolor="tab:red", linewidth=2,
                                    label=f"linearised {n_sigma:g}σ")
        inside = _inside_fraction(samples[:, :2], path[-1, :2], cov[:2, :2], n_sigma)
        share = f", {100 * inside:.0f} % of samples inside"
    else:
        share = ""
    plotting.map_axes(ax, f"k = {k:.2f}, b = {b:.2f} m, {int(steps)} steps{share}", adjustable="datalim")
    fig.tight_layout()
    return fig


def motion_banana(k=0.1, b=0.3, steps=30, **kwargs):
    """Sliders for ``k``, wheelbase ``b`` and ``steps`` driving :func:`motion_banana_figure`."""
    import ipywidgets as widgets

    style = {"description_width": "initial"}
    sliders = {
        "k": widgets.FloatSlider(value=k, min=0.0, max=0.4, step=0.01, description="k (noise growth)",
                                 continuous_update=False, style=style),
        "b": widgets.FloatSlider(value=b, min=0.1, max=0.8, step=0.05, description="b (wheelbase, m)",
                                 continuous_update=False, style=style),
        "steps": widgets.IntSlider(value=steps, min=1, max=60, step=1, description="steps",
                                   continuous_update=False, style=style),
    }
    return interactive_figure(lambda **v: motion_banana_figure(**v, **kwargs), sliders)


# ------------------------------------------------------------------ notebook 06: stepping through a run
def _limits(*arrays, pad=0.3):
    pts = np.vstack([np.asarray(a, dtype=float).reshape(-1, 2) for a in arrays if a is not None and np.size(a)])
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    return (lo[0], hi[0]), (lo[1], hi[1])


def slam_frame_figure(index, times, poses, frame_times, frame_means, frame_landmark_ids, truth=None,
                      markers=None, frame_covs=None, pose_covs=None, n_sigma=3.0, figsize=None):
    """The state of a SLAM run just after camera frame ``index``.

    Draws the estimated trajectory up to that frame, the robot and (when covariances are given) its
    ``n_sigma`` ellipse, every landmark estimate of that frame with its ellipse, the ground-truth path
    up to that time and the true markers. With ``frame_covs`` a second panel shows the correlation
    matrix of that frame: watch it fill in as the map grows and the robot closes the loop.

    Parameters
    ----------
    index : int
        Frame number, ``0 ≤ index < len(frame_times)``.
    times, poses : (N,), (N, 3)
        Filter time stamps and pose estimates (per encoder sample).
    frame_times : (F,)
        Time of each frame; ``frame_means[i]`` is the state mean just after frame ``i`` (landmarks in
        state order, ids ``frame_landmark_ids[i]``).
    truth : (N, ≥2), optional
        Ground-truth poses at ``times``.
    markers : dict, optional
        True marker positions ``{id: (x, y)}``.
    frame_covs : sequence of (n_i, n_i), optional
        State covariance after each frame.
    pose_covs : (N, 3, 3), optional
        Pose covariance per encoder sample (used for the robot ellipse when ``frame_covs`` is absent).
    """
    times = np.asarray(times, dtype=float).reshape(-1)
    poses = np.asarray(poses, dtype=float)
    frame_times = np.asarray(frame_times, dtype=float).reshape(-1)
    n_frames = frame_times.size
    if poses.shape != (times.size, 3):
        raise ValueError(f"poses must have shape ({times.size}, 3) to match times, got {poses.shape}")
    if len(frame_means) != n_frames or len(frame_landmark_ids) != n_frames:
        raise ValueError(f"frame_means ({len(frame_means)}) and frame_landmark_ids ({len(frame_landmark_ids)}) "
                         f"must have one entry per frame ({n_frames})")
    index = int(index)
    if not 0 <= index < n_frames:
        raise ValueError(f"index must lie in [0, {n_frames - 1}], got {index}")
    if truth is not None:
        truth = np.asarray(truth, dtype=float)
        if truth.ndim != 2 or truth.shape[0] != times.size or truth.shape[1] < 2:
            raise ValueError(f"truth must have shape ({times.size}, 2 or 3) to match times, got {truth.shape}")

    t_now = frame_times[index]
    upto = max(1, int(np.searchsorted(times, t_now, side="right")))
    mean = np.asarray(frame_means[index], dtype=float)
    ids = list(frame_landmark_ids[index])
    if mean.size != 3 + 2 * len(ids):
        raise ValueError(f"frame_means[{index}] has {mean.size} entries but frame {index} lists {len(ids)} landmarks")
    cov = None if frame_covs is None else np.asarray(frame_covs[index], dtype=float)
    landmarks = {mid: mean[3 + 2 * j: 5 + 2 * j] for j, mid in enumerate(ids)}
    lm_covs = None
    if cov is not None:
        lm_covs = {mid: cov[3 + 2 * j: 5 + 2 * j, 3 + 2 * j: 5 + 2 * j] for j, mid in enumerate(ids)}
        robot_cov = cov[:2, :2]
    elif pose_covs is not None:
        robot_cov = np.asarray(pose_covs, dtype=float)[upto - 1, :2, :2]
    else:
        robot_cov = None

    with_matrix = cov is not None and cov.shape[0] > 3
    if figsize is None:
        figsize = (10, 4.5) if with_matrix else (6, 5)
    if with_matrix:
        fig, (ax, ax_m) = plt.subplots(1, 2, figsize=figsize, dpi=DPI, gridspec_kw={"width_ratios": [1.25, 1]})
    else:
        fig, ax = plt.subplots(figsize=figsize, dpi=DPI)

    extra = [np.asarray(m, dtype=float)[3:] for m in frame_means if len(m) > 3]   # fixed limits over the run
    xlim, ylim = _limits(poses[:, :2], None if truth is None else truth[:, :2],
                         None if not markers else np.array(list(markers.values())), *extra)
    if markers:
        plotting.plot_true_markers(ax, markers)
    if truth is not None:
        plotting.plot_trajectory(ax, truth[:upto], color="0.3", linestyle="--", linewidth=1, label="ground truth")
    plotting.plot_trajectory(ax, poses[:upto], color="tab:green", linewidth=1.5, label="EKF-SLAM")
    plotting.plot_map(ax, landmarks, lm_covs, n_sigma, label="landmark estimates")
    robot = mean[:3]
    plotting.draw_robot(ax, robot, size=0.12)
    if robot_cov is not None and np.all(np.isfinite(robot_cov)):
        plotting.covariance_ellipse(ax, robot[:2], robot_cov, n_sigma, edgecolor="tab:orange", linewidth=1.5)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    plotting.map_axes(ax, f"frame {index} of {n_frames - 1}, t = {t_now:.1f} s, {len(ids)} landmarks", fontsize=7)
    if with_matrix:
        plotting.plot_covariance_matrix(ax_m, cov, correlation=True)
        ax_m.set_title(f"correlation matrix ({cov.shape[0]}×{cov.shape[0]})", fontsize=10)
    fig.tight_layout()
    return fig


def slam_time_widget(times, poses, frame_times, frame_means, frame_landmark_ids, truth=None, markers=None,
                     frame_covs=None, pose_covs=None, start=None, n_sigma=3.0):
    """A frame slider over a SLAM run, drawing :func:`slam_frame_figure`; plain arrays in."""
    import ipywidgets as widgets

    n_frames = len(frame_times)
    if n_frames == 0:
        raise ValueError("the run has no camera frames to step through")
    start = n_frames - 1 if start is None else int(np.clip(start, 0, n_frames - 1))
    sliders = {"index": widgets.IntSlider(value=start, min=0, max=n_frames - 1, step=1, description="frame",
                                          continuous_update=False,
                                          layout=widgets.Layout(width="90%"))}

    def draw(index):
        return slam_frame_figure(index, times, poses, frame_times, frame_means, frame_landmark_ids, truth=truth,
                                 markers=markers, frame_covs=frame_covs, pose_covs=pose_covs, n_sigma=n_sigma)

    return interactive_figure(draw, sliders)


def _truth_poses(truth):
    """Accept ground truth as an array or as an object with a ``poses`` array."""
    if truth is None:
        return None
    return getattr(truth, "poses", truth)


def slam_time_slider(result, run=None, start=None, n_sigma=3.0):
    """A frame slider over ``result = pipeline.run_slam(run)`` (duck-typed; nothing is imported).

    Reads ``result.t``, ``poses``, ``frame_t``, ``frame_means``, ``frame_landmark_ids`` and, when
    present, ``truth``, ``frame_covs`` and ``pose_covs``; the true markers come from ``run.markers``.
    """
    return slam_time_widget(
        result.t, result.poses, result.frame_t, result.frame_means, result.frame_landmark_ids,
        truth=_truth_poses(getattr(result, "truth", None)),
        markers=None if run is None else getattr(run, "markers", None),
        frame_covs=getattr(result, "frame_covs", None) or None, pose_covs=getattr(result, "pose_covs", None),
        start=start, n_sigma=n_sigma)
