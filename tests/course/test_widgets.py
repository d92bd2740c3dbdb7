"""Widgets: the drawing functions respond to their parameters; the sliders redraw the Output."""

import io
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from ekfslam_edu.evaluation import plotting
from ekfslam_edu.course import widgets  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

ipywidgets = pytest.importorskip("ipywidgets")


def png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def red_ellipse(fig):
    (ax,) = fig.axes
    ells = [p for p in ax.patches if isinstance(p, Ellipse)]
    assert len(ells) == 1
    return ells[0]


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


@pytest.fixture
def shown(monkeypatch):
    """Record the PNG of every figure a widget puts in its Output (``widgets.png_output``): the very bytes
    shown, base64 as in the notebook, not a second rendering."""
    images, real = [], widgets.png_output

    def record(fig):
        output = real(fig)
        images.append(output["data"]["image/png"])
        return output

    monkeypatch.setattr(widgets, "png_output", record)
    return images


# ------------------------------------------------------------------ the banana
def test_banana_data_is_seeded_and_linearisation_matches_small_noise():
    a = widgets.motion_banana_data(k=0.02, b=0.3, steps=10, n_samples=800, seed=3)
    b = widgets.motion_banana_data(k=0.02, b=0.3, steps=10, n_samples=800, seed=3)
    np.testing.assert_array_equal(a["samples"], b["samples"])
    # for small noise, the sample covariance is the linearised one (within sampling error)
    emp = np.cov(a["samples"].T)
    np.testing.assert_allclose(emp, a["cov"], rtol=0.2, atol=1e-7)
    np.testing.assert_allclose(a["samples"].mean(axis=0), a["path"][-1], atol=3e-3)


def test_banana_samples_are_the_odometry_models_draws():
    """The cloud is eq. 1 driven by WheelSlip.sample's seeded [e_l, e_r]: one step reproduces it exactly, and
    Σ_u is the same model's cov (the linearised covariance after one step is G_u Σ_u G_uᵀ)."""
    from ekfslam_edu.models import motion
    from ekfslam_edu.models.noise import WheelSlip
    d = widgets.motion_banana_data(k=0.2, b=0.3, steps=1, ds_l=0.09, ds_r=-0.11, n_samples=50, seed=4)
    e = WheelSlip(0.2).sample(np.random.default_rng(4), 0.09, -0.11, size=(50, 1))[:, 0]
    expected = [motion.odometry_step(np.zeros(3), 0.09 + el, -0.11 + er, 0.3)[0] for el, er in e]
    np.testing.assert_array_equal(d["samples"], expected)
    G_u = motion.odometry_step(np.zeros(3), 0.09, -0.11, 0.3)[2]
    np.testing.assert_allclose(d["cov"], G_u @ WheelSlip(0.2).cov(0.09, -0.11) @ G_u.T, rtol=1e-12)


def test_banana_samples_over_many_steps_are_each_samples_own_odometry():
    """All samples are stepped at once: over many steps (with the heading wrapping past ±π) each final pose is
    still eq. 1 integrated along that sample's own draws, one scalar odometry_step after the other."""
    from ekfslam_edu.models import motion
    from ekfslam_edu.models.noise import WheelSlip
    steps, n = 25, 30
    d = widgets.motion_banana_data(k=0.3, b=0.2, steps=steps, ds_l=0.02, ds_r=0.16, n_samples=n, seed=7)
    e = WheelSlip(0.3).sample(np.random.default_rng(7), 0.02, 0.16, size=(n, steps))
    expected = []
    for draws in e:
        pose = np.zeros(3)
        for el, er in draws:
            pose = motion.odometry_step(pose, 0.02 + el, 0.16 + er, 0.2)[0]
        expected.append(pose)
    assert np.ptp(d["path"][:, 2]) > 5.0                   # the noise-free heading turns through ±π
    np.testing.assert_allclose(d["samples"], expected, rtol=0, atol=1e-12)


def test_banana_ellipse_grows_with_k_and_steps():
    axes = [plotting.ellipse_axes(widgets.motion_banana_data(k=k, steps=10, n_samples=5)["cov"][:2, :2])[0]
            for k in (0.05, 0.1, 0.2)]
    assert axes[0] < axes[1] < axes[2]
    np.testing.assert_allclose(axes[1] / axes[0], 2.0, rtol=1e-9)     # Σ_u ∝ k²: semi-axes ∝ k
    short = widgets.motion_banana_data(k=0.1, steps=5, n_samples=5)["cov"]
    long = widgets.motion_banana_data(k=0.1, steps=40, n_samples=5)["cov"]
    assert np.trace(long) > np.trace(short)


def test_banana_figure_changes_with_k_and_b():
    f1 = widgets.motion_banana_figure(k=0.05, b=0.3, steps=10, n_samples=50)
    f2 = widgets.motion_banana_figure(k=0.2, b=0.3, steps=10, n_samples=50)
    f3 = widgets.motion_banana_figure(k=0.05, b=0.6, steps=10, n_samples=50)
    e1, e2, e3 = red_ellipse(f1), red_ellipse(f2), red_ellipse(f3)
    assert e2.width == pytest.approx(4 * e1.width)
    assert e3.center != pytest.approx(e1.center)          # a wider robot turns less: the end pose moves
    assert png(f1) != png(f2)
    assert "k = 0.20" in f2.axes[0].get_title()


def test_banana_figure_with_zero_noise_has_no_ellipse():
    fig = widgets.motion_banana_figure(k=0.0, steps=5, n_samples=20)
    assert not [p for p in fig.axes[0].patches if isinstance(p, Ellipse)]


def test_motion_banana_widget_redraws_on_slider_change(shown):
    box = widgets.motion_banana(k=0.1, b=0.3, steps=8, n_samples=40)
    assert isinstance(box, ipywidgets.VBox)
    sliders = [c for c in box.children if isinstance(c, (ipywidgets.FloatSlider, ipywidgets.IntSlider))]
    outputs = [c for c in box.children if isinstance(c, ipywidgets.Output)]
    assert len(outputs) == 1 and box.children[-1] is outputs[0]
    assert [s.description.split()[0] for s in sliders] == ["k", "b", "steps"]
    assert isinstance(box.sliders["steps"], ipywidgets.IntSlider)
    assert box.redraws == 1 and len(shown) == 1
    box.sliders["k"].value = 0.3
    assert box.redraws == 2 and len(shown) == 2
    assert shown[1] != shown[0]
    box.sliders["b"].value = 0.5
    box.sliders["steps"].value = 12
    assert box.redraws == 4 and len(shown) == 4
    assert len(set(shown)) == 4
    assert plt.get_fignums() == []                          # every figure was closed after showing


# ------------------------------------------------------------------ the time slider
def fake_run(n_frames=6):
    t = np.linspace(0.0, 10.0, 101)
    poses = np.column_stack([np.cos(t / 3), np.sin(t / 3), t / 3 + np.pi / 2])
    truth = poses + 0.02
    frame_t = np.linspace(0.5, 9.5, n_frames)
    means, ids, covs = [], [], []
    rng = np.random.default_rng(0)
    marks = {10: (1.5, 0.0), 11: (0.0, 1.5), 12: (-1.5, 0.0)}
    for i, tf in enumerate(frame_t):
        k = min(3, 1 + i // 2)
        j = int(np.searchsorted(t, tf))
        lid = list(marks)[:k]
        means.append(np.concatenate([poses[j], *(np.array(marks[m]) + rng.normal(0, 0.05, 2) for m in lid)]))
        ids.append(lid)
        A = rng.normal(size=(3 + 2 * k, 3 + 2 * k)) * 0.05
        covs.append(A @ A.T + 1e-3 * np.eye(3 + 2 * k))
    pose_covs = np.tile(np.eye(3) * 1e-3, (t.size, 1, 1))
    result = SimpleNamespace(t=t, poses=poses, pose_covs=pose_covs, truth=truth, frame_t=frame_t,
                             frame_means=means, frame_landmark_ids=ids)
    return result, SimpleNamespace(markers=marks), covs


def test_slam_frame_figure_draws_the_state_of_that_frame():
    r, run, covs = fake_run()
    f0 = widgets.slam_frame_figure(0, r.t, r.poses, r.frame_t, r.frame_means, r.frame_landmark_ids,
                                   truth=r.truth, markers=run.markers, pose_covs=r.pose_covs)
    f5 = widgets.slam_frame_figure(5, r.t, r.poses, r.frame_t, r.frame_means, r.frame_landmark_ids,
                                   truth=r.truth, markers=run.markers, pose_covs=r.pose_covs)
    ax0, ax5 = f0.axes[0], f5.axes[0]
    # trajectory drawn up to the frame's time only
    est0 = [ln for ln in ax0.lines if ln.get_label() == "EKF-SLAM"][0]
    est5 = [ln for ln in ax5.lines if ln.get_label() == "EKF-SLAM"][0]
    assert len(est0.get_xdata()) < len(est5.get_xdata())
    assert np.all(r.t[: len(est5.get_xdata())] <= r.frame_t[5])
    assert "1 landmarks" in ax0.get_title() and "3 landmarks" in ax5.get_title()
    assert ax0.get_xlim() == ax5.get_xlim()                # fixed limits: the picture does not jump
    assert png(f0) != png(f5)


def test_slam_frame_figure_with_covariances_adds_ellipses_and_matrix():
    r, run, covs = fake_run()
    fig = widgets.slam_frame_figure(4, r.t, r.poses, r.frame_t, r.frame_means, r.frame_landmark_ids,
                                    frame_covs=covs)
    ells = [p for p in fig.axes[0].patches if isinstance(p, Ellipse)]
    assert len(ells) == 3 + 1                                # three landmarks and the robot
    assert any("correlation" in a.get_title() for a in fig.axes)


def test_slam_frame_figure_rejects_bad_input():
    r, run, covs = fake_run()
    with pytest.raises(ValueError, match="index"):
        widgets.slam_frame_figure(6, r.t, r.poses, r.frame_t, r.frame_means, r.frame_landmark_ids)
    with pytest.raises(ValueError, match="one entry per frame"):
        widgets.slam_frame_figure(0, r.t, r.poses, r.frame_t, r.frame_means[:-1], r.frame_landmark_ids)
    with pytest.raises(ValueError, match="truth"):
        widgets.slam_frame_figure(0, r.t, r.poses, r.frame_t, r.frame_means, r.frame_landmark_ids,
                                  truth=r.truth[:5])


def test_slam_time_slider_from_result_redraws(shown):
    r, run, covs = fake_run()
    box = widgets.slam_time_slider(r, run, start=0)
    (slider,) = [c for c in box.children if isinstance(c, ipywidgets.IntSlider)]
    assert (slider.min, slider.max, slider.value) == (0, 5, 0)
    assert slider.description == "frame"
    assert box.redraws == 1
    slider.value = 5
    assert box.redraws == 2 and shown[0] != shown[1]
    assert plt.get_fignums() == []


def test_slam_time_widget_takes_plain_arrays(shown):
    r, run, covs = fake_run(n_frames=3)
    box = widgets.slam_time_widget(r.t, r.poses, r.frame_t, r.frame_means, r.frame_landmark_ids,
                                   truth=r.truth, markers=run.markers, frame_covs=covs)
    assert box.sliders["index"].value == 2
    box.sliders["index"].value = 1
    assert box.redraws == 2 and len(set(shown)) == 2
