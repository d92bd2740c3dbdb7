"""The digital twin of the real ChArUco photos against the photos, and the range-bias correction."""

import dataclasses

import cv2
import numpy as np
import pytest

from ekfslam_edu.vision import twin

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def real():
    return twin.summary(twin.real_measurements())


@pytest.fixture(scope="module")
def twins():
    return [twin.summary(twin.twin_measurements(seed)) for seed in (0, 1, 2)]


def test_real_photos_show_the_small_marker_range_bias(real):
    assert real["markers"] == 68
    assert 0.008 < real["range_bias"] < 0.016          # ~1.2 % long
    assert 0.4 < real["corner_rms_px"] < 0.6


def test_twin_within_30_percent_of_the_photos_on_every_seed(real, twins):
    for s in twins:
        assert s["markers"] >= 64
        assert abs(s["corner_rms_px"] / real["corner_rms_px"] - 1) < 0.30, s
        assert abs(s["range_bias"] / real["range_bias"] - 1) < 0.30, s


def test_the_tone_curve_causes_the_twin_bias():
    linear = dataclasses.replace(twin.TWIN_IMAGE_MODEL, tone_gamma=1.0)
    s = twin.summary(twin.twin_measurements(0, image_model=linear))
    assert abs(s["range_bias"]) < 0.006


def test_edge_offset_removes_the_bias_on_the_real_photos(real):
    after = twin.summary(twin.real_measurements_corrected())   # each photo corrected from the other three
    assert abs(after["range_bias"]) < 0.3 * abs(real["range_bias"])
    assert after["corner_rms_px"] < real["corner_rms_px"]


def test_render_is_seeded():
    K, dist, size = twin.photo_camera()
    rvec, tvec = np.array([-0.4, 0.1, 0.4]), np.array([-0.02, -0.21, 0.40])
    a = twin.render_board_view(K, dist, size, rvec, tvec, np.random.default_rng(5), ss=2)
    b = twin.render_board_view(K, dist, size, rvec, tvec, np.random.default_rng(5), ss=2)
    c = twin.render_board_view(K, dist, size, rvec, tvec, np.random.default_rng(6), ss=2)
    assert a.shape == (480, 640) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_photo_rays_are_the_lens_rays_and_read_only():
    """The notebook's cached rays: each one projects back through K and the distortion to its sub-pixel
    (in the image's central part; near the corners the yml's strong k3 leaves the iteration short of it)."""
    K, dist, (w, h) = twin.photo_camera()
    rays = twin.photo_rays(ss=2)
    assert rays.shape == (h * 2 * w * 2, 1, 2) and not rays.flags.writeable
    grid = rays.reshape(2 * h, 2 * w, 2)
    for i, j in ((h, w), (200, 200), (2 * h - 201, 2 * w - 201), (300, 1000)):
        ray = np.array([[grid[i, j, 0], grid[i, j, 1], 1.0]])
        uv = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), K, dist)[0].reshape(2)
        np.testing.assert_allclose(uv, [(j + 0.5) / 2 - 0.5, (i + 0.5) / 2 - 0.5], rtol=0, atol=1e-3)
    assert twin.photo_rays(ss=2) is not rays and np.shares_memory(twin.photo_rays(ss=2), rays)   # one array, cached


def test_a_kept_render_is_the_render_and_leaves_the_generator_where_rendering_would():
    """``_board_exposure`` keeps its last results by inputs and generator state: a second set with the same seed
    and another image model gets the same images and generator states as with nothing kept."""
    K, dist, size = twin.photo_camera()
    rvec, tvec = np.array([-0.4, 0.1, 0.4]), np.array([-0.02, -0.21, 0.40])
    linear = dataclasses.replace(twin.TWIN_IMAGE_MODEL, tone_gamma=1.0)

    def two(image_model):
        rng = np.random.default_rng(5)
        imgs = [twin.render_board_view(K, dist, size, rvec, tvec, rng, image_model=image_model, ss=1) for _ in (0, 1)]
        return imgs, rng.random()

    twin._EXPOSURES.clear()
    fresh, after_fresh = two(linear)
    twin._EXPOSURES.clear()
    two(twin.TWIN_IMAGE_MODEL)                      # fills the store
    kept, after_kept = two(linear)                  # the exposures come from the store
    assert after_kept == after_fresh
    assert all(np.array_equal(a, b) for a, b in zip(fresh, kept, strict=True))
    assert not np.array_equal(fresh[0], fresh[1])   # the second render drew new randomness
    assert all(not e[0].flags.writeable for e in twin._EXPOSURES.values())
