"""The vision front end on frames rendered by the simulator, the rejection rule, and the noise fit."""

import math

import numpy as np
import pytest

from ekfslam_edu import simulate, vision
from ekfslam_edu.geometry import se3_inverse


@pytest.fixture(scope="module")
def scene():
    """A small floor with three markers ahead of a robot at the origin, rendered with noise and blur."""
    cfg = simulate.SimConfig()
    cam = simulate.make_camera(cfg)
    markers = {7: np.array([0.9, 0.15]), 12: np.array([1.35, -0.35]), 30: np.array([0.7, -0.3])}
    yaws = {7: 0.4, 12: -1.1, 30: 2.5}
    rng = np.random.default_rng(42)
    floor = simulate.make_floor(cfg, markers, yaws, rng, bounds=(-0.5, -1.5, 3.5, 1.5))
    renderer = simulate.Renderer(cfg, cam, floor)
    pose = (0.0, 0.0, 0.0)
    img = renderer.render(pose, v=0.25, omega=0.2, rng=rng)
    return cfg, cam, markers, renderer, img


def test_camera_round_trip_and_projection(scene):
    _, cam, *_ = scene
    again = vision.Camera.from_dict(cam.to_dict())
    assert np.array_equal(again.K, cam.K) and np.array_equal(again.T_rc, cam.T_rc)
    # the optical axis point 1 m ahead of the camera projects to the principal point
    p_cam = np.array([0.0, 0.0, 1.0, 1.0])
    p_robot = (cam.T_rc @ p_cam)[:3]
    uv = cam.project(p_robot[None])[0]
    assert np.allclose(uv, cam.K[:2, 2], atol=1e-6)
    # the camera looks down and forward: T_rc's optical axis has negative z, positive x
    assert cam.T_rc[2, 2] < -0.3 and cam.T_rc[0, 2] > 0.5
    assert np.allclose(se3_inverse(cam.T_rc) @ cam.T_rc, np.eye(4))
    behind = cam.project(np.array([[-1.0, 0.0, 0.5]]))
    assert np.all(np.isnan(behind))
    with pytest.raises(ValueError, match="T_rc"):
        vision.Camera(K=cam.K, dist=cam.dist, width=640, height=480, T_rc=np.ones((4, 4)))


def test_rendered_markers_are_measured_within_tolerance(scene):
    cfg, cam, markers, _, img = scene
    fe = vision.MarkerFrontEnd(cam, cfg.marker_length, cfg.dictionary)
    obs = {o.marker_id: o for o in fe.process(img)}
    assert set(obs) == set(markers)
    for mid, xy in markers.items():
        r_true, phi_true = vision.true_observation((0.0, 0.0, 0.0), xy)
        assert abs(obs[mid].r - r_true) < 0.02, (mid, obs[mid].r, r_true)
        assert abs(obs[mid].phi - phi_true) < math.radians(0.5), (mid, obs[mid].phi, phi_true)


def test_detect_returns_subpixel_corners_in_ippe_order(scene):
    cfg, cam, markers, _, img = scene
    fe = vision.MarkerFrontEnd(cam, cfg.marker_length, cfg.dictionary)
    ids, corners = fe.detect(img)
    assert corners.shape == (len(ids), 4, 2)
    assert np.any(np.abs(corners - np.round(corners)) > 1e-3)       # refined, not integer contour points
    yaws = {7: 0.4, 12: -1.1, 30: 2.5}
    for mid, c in zip(ids, corners):
        world = vision.marker_corners_world(markers[mid], yaws[mid], cfg.marker_length)
        uv = cam.project(world)                                       # robot at the origin: world = robot
        assert np.max(np.linalg.norm(c - uv, axis=1)) < 1.0


def test_edge_line_corners_are_unbiased_where_subpix_sits_inside(scene):
    """cornerSubPix puts a blurred square's L-corners inside it; the edge-line fit does not."""
    cfg, cam, markers, _, img = scene
    yaws = {7: 0.4, 12: -1.1, 30: 2.5}

    def radial_offsets(mode):
        fe = vision.MarkerFrontEnd(cam, cfg.marker_length, cfg.dictionary, corner_refinement=mode)
        ids, corners = fe.detect(img)
        out = []
        for mid, c in zip(ids, corners):
            uv = cam.project(vision.marker_corners_world(markers[mid], yaws[mid], cfg.marker_length))
            d = (uv - uv.mean(axis=0)) / np.linalg.norm(uv - uv.mean(axis=0), axis=1, keepdims=True)
            out.append(np.sum((c - uv) * d, axis=1))                 # > 0: outside the true square
        return np.concatenate(out)

    edges, subpix = radial_offsets("edges"), radial_offsets("subpix")
    assert abs(np.mean(edges)) < 0.05 and np.sqrt(np.mean(edges ** 2)) < 0.15
    assert np.mean(subpix) < -0.1                                     # the bias the default avoids
    with pytest.raises(ValueError, match="corner_refinement"):
        vision.MarkerFrontEnd(cam, cfg.marker_length, cfg.dictionary, corner_refinement="magic")


def test_rule_rejects_a_pose_off_the_floor(scene):
    cfg, cam, markers, _, img = scene
    # the same image read by a front end that believes the camera is 25 cm higher than it is: every
    # marker then appears 25 cm below the floor and must be rejected by the height rule
    wrong = vision.Camera(K=cam.K, dist=cam.dist, width=cam.width, height=cam.height,
                          T_rc=vision.mount_transform(cfg.cam_height + 0.25, math.radians(cfg.cam_pitch_deg),
                                                      cfg.cam_forward))
    fe = vision.MarkerFrontEnd(wrong, cfg.marker_length, cfg.dictionary)
    detailed = fe.process_detailed(img)
    assert len(detailed) == len(markers)
    assert all(not d.accepted and d.reason.startswith("height") for d in detailed), [d.reason for d in detailed]
    assert fe.process(img) == []


def test_rule_rejects_distorted_corners_and_tiny_markers(scene):
    cfg, cam, *_ , img = scene
    fe = vision.MarkerFrontEnd(cam, cfg.marker_length, cfg.dictionary)
    ids, corners = fe.detect(img)
    bad = corners[0].copy()
    bad[2] += (18.0, -12.0)                                           # one corner 22 px off: not a square
    mp = fe.pose(ids[0], bad)
    assert not mp.accepted and mp.reason
    tiny = corners[0].mean(axis=0) + 0.05 * (corners[0] - corners[0].mean(axis=0))
    mp = fe.pose(ids[0], tiny)
    assert not mp.accepted and mp.reason == "too small"
    assert fe.pose(ids[0], corners[0]).accepted


def test_fit_noise_model_recovers_known_parameters():
    rng = np.random.default_rng(7)
    n = 6000
    r = rng.uniform(0.3, 2.5, n)
    phi = rng.uniform(-0.6, 0.6, n)
    k_r, s_r, k_phi, s_phi = 0.02, 0.012, 0.03, 0.006
    er = rng.standard_normal(n) * np.maximum(k_r * r, s_r)
    ep = rng.standard_normal(n) * np.maximum(k_phi * np.abs(phi), s_phi)
    er[:20] = 0.5                                                     # a few gross outliers
    fit = vision.fit_noise_model(r, phi, er, ep)
    assert fit["k_r"] == pytest.approx(k_r, rel=0.1)
    assert fit["sigma_r_min"] == pytest.approx(s_r, rel=0.15)
    assert fit["k_phi"] == pytest.approx(k_phi, rel=0.1)
    assert fit["sigma_phi_min"] == pytest.approx(s_phi, rel=0.15)
    with pytest.raises(ValueError):
        vision.fit_noise_model(r[:5], phi[:4], er[:5], ep[:5])


def test_fit_noise_model_is_fast_and_floors_and_covering_fit_work():
    import time
    rng = np.random.default_rng(8)
    n = 20000
    r = rng.uniform(0.3, 2.5, n)
    phi = rng.uniform(-0.6, 0.6, n)
    er = rng.standard_normal(n) * np.maximum(0.01 * r, 0.004)
    ep = rng.standard_normal(n) * np.maximum(0.02 * np.abs(phi), 0.003)
    t0 = time.perf_counter()
    fit = vision.fit_noise_model(r, phi, er, ep)
    assert time.perf_counter() - t0 < 3.0
    assert fit["k_r"] == pytest.approx(0.01, rel=0.1) and fit["sigma_r_min"] == pytest.approx(0.004, rel=0.15)
    # a floor the data cannot see is raised to the given lower limit, a visible one is kept
    fit2 = vision.fit_noise_model(r, phi, er, ep, floors=(0.001, 0.05))
    assert fit2["sigma_r_min"] == pytest.approx(fit["sigma_r_min"]) and fit2["sigma_phi_min"] == 0.05
    # the covering fit: at least the RMS (bias included) of every bin, and close to it where the model fits
    edges_r, edges_phi = np.arange(0.0, 2.51, 0.25), np.arange(0.0, 0.61, 0.1)
    biased = er + 0.003 * r
    cov = vision.fit_noise_model(r, phi, biased, ep, bins=(edges_r, edges_phi))
    for lo, hi, cnt, _, rms in vision.binned_rms(r, biased, edges_r):
        if cnt >= 20:
            xm = np.mean(r[(r >= lo) & (r < hi)])
            assert max(cov["k_r"] * xm, cov["sigma_r_min"]) >= rms * (1 - 1e-9)
    assert 0.01 < cov["k_r"] < 0.0125
    assert cov["k_phi"] == pytest.approx(0.02, rel=0.15)
    assert cov["sigma_phi_min"] == pytest.approx(0.003, rel=0.15)
    # the range error of eq. 10 and the pixel-noise floors
    sr, sp = vision.pixel_noise_floors(simulate.make_camera(simulate.SimConfig()), 0.15, sigma_px=0.05)
    assert sp == pytest.approx(0.05 / 560.0, rel=0.01) and 1e-4 < sr < 5e-4


def test_detection_report_on_part_of_the_bundled_run():
    from ekfslam_edu.datasets import load_run
    run = load_run()
    rep = vision.detection_report(run, frames=range(0, run.n_frames, 10))
    assert rep["rate_within"] >= 0.95
    assert rep["near"]["range_median"] <= 0.02
    # no range bias: the median signed error within 1.5 m is well under a millimetre
    err = rep["errors"]
    near = err.r_true <= 1.5
    assert abs(np.median(err.range_error[near])) < 0.001
    assert rep["false_positives"] == 0
    assert sum(rep["in_view"]) > 100
