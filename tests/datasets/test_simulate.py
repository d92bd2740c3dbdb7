"""The simulated world: seeded markers, wheels with biased radii, the mount error, the odometry-k fit; the
bundled run is a sane recording."""

import math

import numpy as np
import pytest

from ekfslam_edu.datasets import simulate
from ekfslam_edu.models.motion import dead_reckoning


@pytest.mark.slow
def test_different_seeds_give_different_worlds():
    cfg = simulate.SimConfig()
    cam = simulate.make_camera(cfg)
    m0, _ = simulate.place_markers(cfg, cam, np.random.default_rng(0))
    m1, _ = simulate.place_markers(cfg, cam, np.random.default_rng(1))
    assert any(np.linalg.norm(m0[i] - m1[i]) > 0.1 for i in m0)


def test_markers_keep_their_spacing_and_clear_the_path(bundled_room):
    run = bundled_room
    cfg = simulate.SimConfig()
    xy = np.array([run.markers[i] for i in sorted(run.markers)])
    assert 20 <= len(xy) <= 30
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    assert d[np.triu_indices(len(xy), 1)].min() >= cfg.min_marker_spacing - 1e-6
    path = run.truth_poses[:, :2]
    clearance = np.min(np.hypot(path[:, None, 0] - xy[None, :, 0], path[:, None, 1] - xy[None, :, 1]), axis=0)
    assert clearance.min() >= cfg.min_path_clearance - 0.01
    assert np.all((xy >= 0) & (xy <= np.array(cfg.room)))


def test_bundled_run_drives_laps_and_dead_reckoning_drifts(bundled_room):
    run = bundled_room
    assert 120 <= run.duration <= 180
    assert np.allclose(np.diff(run.encoder_t), 0.02, atol=1e-6)
    assert np.allclose(np.diff(run.frame_t), 0.1, atol=1e-6)
    heading = np.unwrap(run.truth_poses[:, 2])
    assert heading[-1] - heading[0] >= 2 * 2 * math.pi              # at least two laps, turning left
    step = np.hypot(*np.diff(run.truth_poses[:, :2], axis=0).T)
    assert step.max() / 0.02 <= 0.35                                 # m/s
    ds_l, ds_r = run.wheel_displacements()
    dr = dead_reckoning(run.truth_poses[0], ds_l, ds_r, run.wheelbase)
    err = np.hypot(*(dr[:, :2] - run.truth_poses[:, :2]).T)
    # drifts (wheel radii 0.5 % apart, wheelbase 2 % off: data/README.md), but stays a believable robot:
    # under 2 m off after 32 m
    assert 0.1 <= err.max() <= 2.0
    assert err[: 50 * 5].max() < 0.05                                 # first 5 s: close to truth


def test_encoder_ticks_follow_the_wheels_with_biased_radii():
    cfg = simulate.SimConfig(duration=20.0)
    t, poses, *_ = simulate.trajectory(cfg)
    tl, tr = simulate.encoder_ticks(cfg, poses, np.random.default_rng(0))
    assert tl.dtype.kind == "i" and tr.dtype.kind == "i"
    gl, gr = simulate.wheel_ground_displacements(poses, cfg.wheelbase)
    # believed distance / true distance = (1 + slip) / (1 + radius error): close to 1, different per wheel
    ratio_l = tl[-1] * cfg.metres_per_tick / gl.sum()
    ratio_r = tr[-1] * cfg.metres_per_tick / gr.sum()
    assert abs(ratio_l - 1) < 0.02 and abs(ratio_r - 1) < 0.02
    assert ratio_l != ratio_r


def test_true_mount_is_the_ruler_mount_off_by_the_configured_error():
    cfg = simulate.SimConfig()
    true, nominal = simulate.make_camera(cfg).T_rc, simulate.nominal_mount(cfg)
    assert np.linalg.norm(true[:3, 3] - nominal[:3, 3]) == pytest.approx(math.hypot(*cfg.mount_error_xyz))
    angle = math.degrees(math.acos((np.trace(nominal[:3, :3].T @ true[:3, :3]) - 1) / 2))
    assert 0.1 < angle < 1.0                           # a fraction of a degree


def test_fit_odometry_k_recovers_white_wheel_noise():
    rng = np.random.default_rng(3)
    n, dt, b, mpt = 3000, 0.02, 0.3, 1e-5              # fine ticks: quantisation negligible
    v, w = 0.25, 0.3
    t = np.arange(n + 1) * dt
    th = w * t
    R = v / w
    poses = np.column_stack([R * np.sin(th), R * (1 - np.cos(th)), th])
    ds_l, ds_r = (v - w * b / 2) * dt, (v + w * b / 2) * dt
    k = 0.03
    ticks = [np.concatenate([[0], np.cumsum(ds * (1 + k * rng.standard_normal(n)))]) / mpt for ds in (ds_l, ds_r)]
    got = simulate.fit_odometry_k(t, poses, np.rint(ticks[0]), np.rint(ticks[1]), mpt, b, window=0.5)
    assert got == pytest.approx(k, rel=0.1)
