"""Camera calibration from the four real ChArUco photos, the calibrate/detect commands and their errors."""

import json
import math

import cv2
import numpy as np
import pytest

from ekfslam_edu.vision import calibration, detect
from ekfslam_edu.__main__ import main
from ekfslam_edu.vision.edge_refinement import offset_edges
from ekfslam_edu.vision.camera import Camera
from ekfslam_edu.vision.twin import PHOTO_DIR

BOARD = "charuco:5x7:0.04:0.02:DICT_6X6_250"
PHOTOS = [str(PHOTO_DIR / f"img_0{i}.jpg") for i in range(4)]
YML = PHOTO_DIR / "tutorial_camera_charuco.yml"


@pytest.fixture(scope="module")
def result():
    return calibration.calibrate_charuco(PHOTOS, BOARD)


@pytest.fixture(scope="module")
def yml():
    return calibration.read_opencv_yml(YML)


def test_reprojection_rms_matches_opencv(result, yml):
    assert abs(result.rms - yml[4]) < 0.05
    assert all(v.usable and v.n_corners == 24 for v in result.views)


def test_fy_within_one_percent(result, yml):
    assert abs(result.K[1, 1] / yml[0][1, 1] - 1) < 0.01


def test_fx_agrees_with_the_yml_within_its_own_sigma(result, yml):
    """Four views leave fx uncertain by more than 1 % (its σ from the calibration itself), so "within 1 %"
    is not a fair target for fx: what holds is agreement within that σ."""
    fx, fx_yml, sigma = result.K[0, 0], yml[0][0, 0], result.std[0]
    assert sigma / fx > 0.01
    assert abs(fx - fx_yml) < sigma


def test_yml_focal_lengths_inside_the_estimated_uncertainty(result, yml):
    # the yml's fx, fy are within one standard deviation of this calibration's estimate
    assert abs(result.K[0, 0] - yml[0][0, 0]) < result.std[0]
    assert abs(result.K[1, 1] - yml[0][1, 1]) < result.std[1]
    assert 5.0 < result.std[0] < 40.0


def test_too_few_usable_views_says_how_many_and_why(tmp_path):
    bad = tmp_path / "notes.jpg"
    bad.write_text("not an image")
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    with pytest.raises(ValueError) as e:
        calibration.calibrate_charuco(PHOTOS[:2] + [str(bad), str(blank)], BOARD)
    msg = str(e.value)
    assert "got 2 of 4" in msg and "notes.jpg: not a readable image" in msg and "blank.png: board not found" in msg


def test_board_spec_parse_and_errors():
    spec = calibration.BoardSpec.parse(BOARD)
    assert (spec.squares_x, spec.squares_y, spec.square_length, spec.marker_length) == (5, 7, 0.04, 0.02)
    assert str(spec) == BOARD
    for text in ("charuco:5x7:0.04:0.02", "charuco:5x7:0.02:0.04:DICT_6X6_250", "aruco:5x7:0.04:0.02:DICT_6X6_250"):
        with pytest.raises(ValueError, match="board"):
            calibration.BoardSpec.parse(text)
    with pytest.raises(ValueError, match="accepted: .*DICT_4X4_50"):
        calibration.BoardSpec.parse("charuco:5x7:0.04:0.02:DICT_6X6_251")


def test_offset_edges_moves_every_side_out():
    sq = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]])
    out = offset_edges(sq, 0.5)
    np.testing.assert_allclose(out, [[-0.5, -0.5], [20.5, -0.5], [20.5, 20.5], [-0.5, 20.5]], atol=1e-12)
    np.testing.assert_allclose(offset_edges(out, -0.5), sq, atol=1e-12)


def test_edge_offset_of_the_photos_is_positive(result):
    # the photos' black squares look ~0.15 px smaller on every side than the X-corners say
    off = calibration.edge_offset_px([cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in PHOTOS], BOARD,
                                     result.K, result.dist)
    assert 0.05 < off < 0.3


@pytest.mark.slow
def test_calibrate_command_writes_camera_json(tmp_path, capsys):
    out = tmp_path / "camera.json"
    assert main(["calibrate", *PHOTOS, "--board", BOARD, "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    cam = Camera.from_dict(d)
    assert (cam.width, cam.height) == (640, 480)
    assert abs(d["calibration_rms_px"] - 0.18) < 0.05 and d["calibration_views"] == 4
    assert "wrote" in capsys.readouterr().out


def test_calibrate_command_fails_in_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "camera.json"
    assert main(["calibrate", PHOTOS[0], "--board", BOARD, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "got 1 of 1" in err[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def _camera_json(tmp_path, yml):
    K, dist, w, h, _ = yml
    p = tmp_path / "camera.json"
    p.write_text(json.dumps(Camera(K=K, dist=dist, width=w, height=h, T_rc=np.eye(4)).to_dict()))
    return p


def test_detect_command_finds_every_marker_with_its_pose(tmp_path, yml):
    cam = _camera_json(tmp_path, yml)
    out = tmp_path / "markers.json"
    assert main(["detect", PHOTOS[0], "--camera", str(cam), "--dictionary", "DICT_6X6_250",
                 "--marker-length", "0.02", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert sorted(m["id"] for m in d["markers"]) == list(range(17))
    K, dist = yml[0], yml[1]
    obj = np.array([[-0.01, 0.01, 0], [0.01, 0.01, 0], [0.01, -0.01, 0], [-0.01, -0.01, 0]])
    for m in d["markers"]:
        assert 0.2 < m["tvec"][2] < 0.7           # in front of the camera, 0.3-0.6 m away
        uv, _ = cv2.projectPoints(obj, np.array(m["rvec"]), np.array(m["tvec"]), K, dist)
        assert np.max(np.abs(uv.reshape(4, 2) - np.array(m["corners"]))) < 1.0


@pytest.mark.parametrize("args, expect", [
    (["--dictionary", "DICT_6X6_999"], "unknown ArUco dictionary 'DICT_6X6_999'; accepted: "),
    (["--marker-length", "-1"], "marker-length"),
])
def test_detect_bad_arguments(tmp_path, yml, capsys, args, expect):
    cam = _camera_json(tmp_path, yml)
    base = {"--dictionary": "DICT_6X6_250", "--marker-length": "0.02"}
    base.update(dict(zip(args[::2], args[1::2], strict=True)))
    argv = ["detect", PHOTOS[0], "--camera", str(cam), "--json", str(tmp_path / "m.json")]
    for k, v in base.items():
        argv += [k, v]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and expect in err[0]
    assert not (tmp_path / "m.json").exists()


def test_detect_unreadable_image(tmp_path, yml, capsys):
    cam = _camera_json(tmp_path, yml)
    bad = tmp_path / "x.jpg"
    bad.write_bytes(b"\x00" * 10)
    assert detect.cli([str(bad), "--camera", str(cam), "--dictionary", "DICT_6X6_250", "--marker-length", "0.02",
                       "--json", str(tmp_path / "m.json")]) == 2
    assert "x.jpg: not a readable image" in capsys.readouterr().err


def test_detect_markers_uses_the_edge_offset(yml):
    K, dist, w, h, _ = yml
    cam = Camera(K=K, dist=dist, width=w, height=h, T_rc=np.eye(4))
    img = cv2.imread(PHOTOS[1], cv2.IMREAD_GRAYSCALE)
    a = {m["id"]: m for m in detect.detect_markers(img, cam, "DICT_6X6_250", 0.02)}
    b = {m["id"]: m for m in detect.detect_markers(img, cam, "DICT_6X6_250", 0.02, edge_offset_px=0.15)}
    # markers look bigger, hence nearer: every range shrinks
    assert all(math.dist(b[i]["tvec"], [0, 0, 0]) < math.dist(a[i]["tvec"], [0, 0, 0]) for i in a)


def test_chapter12_checks_accept_the_answers_and_explain_wrong_ones():
    from ekfslam_edu.exercises import ExerciseFailed, ch13_calibration
    assert ch13_calibration.check_range_ratio(lambda s, d: s / (s + 2 * d))
    assert ch13_calibration.check_offset_edges(lambda c, d: offset_edges(c, d))
    with pytest.raises(ExerciseFailed, match="2δ, not δ"):
        ch13_calibration.check_range_ratio(lambda s, d: s / (s + d))
    with pytest.raises(ExerciseFailed, match="normals point inwards"):
        ch13_calibration.check_offset_edges(lambda c, d: offset_edges(c, -d))
    assert len(ch13_calibration.HINTS["offset_edges"]) >= 3


@pytest.mark.parametrize("image", [np.full((6, 5), 0.8), np.full((6, 5, 3), 0.8, np.float32),
                                   np.full((6, 5), 204, np.uint8), np.full((6, 5, 4), 52428, np.uint16)])
def test_every_image_type_has_one_grey_conversion(image):
    """calibration.as_gray is aruco.to_gray_uint8: a float image in [0, 1] at 0.8 is grey 204, not 0."""
    from ekfslam_edu.vision.aruco import to_gray_uint8
    grey = calibration.as_gray(image, "image")
    assert grey.dtype == np.uint8 and grey.shape == (6, 5) and np.all(grey == 204)
    np.testing.assert_array_equal(grey, to_gray_uint8(image))
