"""Camera calibration from ChArUco views, and the two commands a user runs first on their own camera.

A ChArUco board is a chessboard whose white squares hold ArUco markers: the markers say *which*
chessboard corner is which (so a partly hidden board still works), and the chessboard's X-shaped
corners are located far more precisely than marker corners. Per view, ``cv2.aruco.CharucoDetector``
finds the markers and interpolates the chessboard corners; ``CharucoBoard.matchImagePoints`` pairs
them with their board coordinates; ``cv2.calibrateCamera`` then fits ``K`` and the five distortion
coefficients ``(k1, k2, p1, p2, k3)`` (and one board pose per view) by minimising the reprojection
error over all views — OpenCV 4.7+/5's recommended route (the old ``cv2.aruco.calibrateCameraCharuco``
is gone).

Commands::

    python -m ekfslam_edu calibrate IMAGES... --board charuco:5x7:0.04:0.02:DICT_6X6_250 --out camera.json

and ``python -m ekfslam_edu detect ...`` (:mod:`ekfslam_edu.vision.detect`) to try a camera.json on one image.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from ekfslam_edu.util import atomic
from ekfslam_edu.util.cli import Parser, int_range, run_command
from ekfslam_edu.util.validate import finite_scalar, parse_int, parse_real
from ekfslam_edu.vision.aruco import to_gray_uint8
from ekfslam_edu.vision.camera import Camera
from ekfslam_edu.vision.image_files import quiet_opencv, read_image, same_file
from ekfslam_edu.vision.edge_refinement import refine_corners_edges

MAX_SQUARES = 100                 # squares along one side of a ChArUco board
LENGTH_RANGE = (1e-4, 10.0)       # [m] a plausible square or marker side: 0.1 mm .. 10 m
SAME_VIEW_PX = 0.5                # two views whose corners all lie this close are one view, twice
#: Every dictionary name OpenCV's ArUco module accepts (``cv2.aruco.DICT_*``).
DICTIONARY_NAMES = tuple(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")))


def dictionary(name: str):
    """The predefined ArUco dictionary ``name``; an unknown name raises ``ValueError`` listing the accepted ones."""
    if not isinstance(name, str) or name not in DICTIONARY_NAMES:
        raise ValueError(f"unknown ArUco dictionary {name!r}; accepted: {', '.join(DICTIONARY_NAMES)}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: ``squares_x`` × ``squares_y`` squares of side ``square_length`` [m], markers of
    side ``marker_length`` [m] from ``dictionary_name``. Text form: ``charuco:5x7:0.04:0.02:DICT_6X6_250``."""

    squares_x: int
    squares_y: int
    square_length: float
    marker_length: float
    dictionary_name: str

    def __post_init__(self):
        for name in ("squares_x", "squares_y"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 2 <= v <= MAX_SQUARES:
                raise ValueError(f"board: {name} must be an integer in 2..{MAX_SQUARES}, got {v!r}")
        for name in ("square_length", "marker_length"):
            v = finite_scalar(getattr(self, name), f"board: {name}")
            if not LENGTH_RANGE[0] <= v <= LENGTH_RANGE[1]:
                raise ValueError(f"board: {name} {v:g} m is not a plausible length ({LENGTH_RANGE[0]:g}.."
                                 f"{LENGTH_RANGE[1]:g} m)")
        if not self.marker_length < self.square_length:
            raise ValueError(f"board: need marker_length < square_length, got {self.marker_length:g}, "
                             f"{self.square_length:g}")
        have = dictionary(self.dictionary_name).bytesList.shape[0]
        need = self.squares_x * self.squares_y // 2
        if need > have:
            raise ValueError(f"board: {self.squares_x}x{self.squares_y} squares hold {need} markers, but "
                             f"{self.dictionary_name} has only {have}")

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        parts = str(text).split(":")
        if len(parts) != 5 or parts[0] != "charuco" or parts[1].count("x") != 1:
            raise ValueError(f"board {text!r}: expected charuco:NXxNY:SQUARE:MARKER:DICT, "
                             "e.g. charuco:5x7:0.04:0.02:DICT_6X6_250")
        where = f"board {text!r}"
        nx, ny = (parse_int(v, f"{where}: squares", 2, MAX_SQUARES) for v in parts[1].split("x"))
        square, marker = (parse_real(v, f"{where}: {n}", *LENGTH_RANGE, "m")
                          for v, n in ((parts[2], "square length"), (parts[3], "marker length")))
        return cls(nx, ny, square, marker, parts[4])

    def board(self):
        """The ``cv2.aruco.CharucoBoard``."""
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_length,
                                      self.marker_length, dictionary(self.dictionary_name))

    def __str__(self) -> str:
        return (f"charuco:{self.squares_x}x{self.squares_y}:{self.square_length:g}:{self.marker_length:g}:"
                f"{self.dictionary_name}")


class ViewInfo(NamedTuple):
    """One view of a calibration: whether it was used, and if not why; its board pose and error."""

    name: str
    usable: bool
    reason: str                 # "" if usable
    n_corners: int              # chessboard corners found
    rvec: np.ndarray | None     # board → camera (after calibration), None if unusable
    tvec: np.ndarray | None
    rms_px: float               # this view's reprojection RMS (NaN if unusable)


class CalibrationResult(NamedTuple):
    """``K (3, 3)``, ``dist (5,)``, overall reprojection ``rms`` [px], per-view :class:`ViewInfo`, image size
    and the standard deviations OpenCV estimates for ``(fx, fy, cx, cy, k1, k2, p1, p2, k3)``."""

    K: np.ndarray
    dist: np.ndarray
    rms: float
    views: list
    image_size: tuple = (0, 0)   # (width, height)
    std: np.ndarray | None = None


def read_gray(path) -> np.ndarray:
    """A grayscale uint8 image from ``path``; ``ValueError`` naming the file if it cannot be read whole
    (:func:`ekfslam_edu.vision.image_files.read_image`: missing, cut short, corrupt, not an image, …)."""
    return read_image(path, cv2.IMREAD_GRAYSCALE)


def as_gray(image, name: str) -> np.ndarray:
    """An image file's path (read as grey) or an array, as the 8-bit grey image the detectors need: the one
    conversion of :func:`ekfslam_edu.vision.aruco.to_gray_uint8` (float in [0, 1] times 255, uint16 / 257, BGR(A))."""
    if isinstance(image, (str, os.PathLike)):
        return read_gray(image)
    return to_gray_uint8(image, name)


def detect_charuco(image, board_spec: BoardSpec, detector=None):
    """Chessboard corners of a ChArUco view: ``(object_points (N, 3), image_points (N, 2), ids (N,))``.

    ``N = 0`` if the board is not seen.
    """
    board = board_spec.board()
    detector = detector or cv2.aruco.CharucoDetector(board)
    cc, cid, _, _ = detector.detectBoard(as_gray(image, "image"))
    if cid is None or len(cid) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, int)
    obj, imgp = board.matchImagePoints(cc, cid)
    return obj.reshape(-1, 3).astype(float), imgp.reshape(-1, 2).astype(float), cid.reshape(-1).astype(int)


def calibrate_charuco(images, board_spec, min_corners: int = 6, min_views: int = 3, names=None,
                      flags: int = 0) -> CalibrationResult:
    """Calibrate a camera (``K``, 5 distortion coefficients) from ChArUco views.

    Parameters
    ----------
    images : sequence of image paths or arrays (grayscale or BGR), all the same size.
    board_spec : :class:`BoardSpec` or its text form ``charuco:5x7:0.04:0.02:DICT_6X6_250``.
    min_corners : a view is usable if it shows at least this many chessboard corners, not all collinear
        (a view's pose needs ≥ 4 non-collinear points; 6 leaves some redundancy).
    min_views : views needed; fewer raises ``ValueError`` saying how many were usable and why the
        rest were not.
    flags : ``cv2.calibrateCamera`` flags (0: fx, fy, cx, cy, k1, k2, p1, p2, k3 all free).

    Returns
    -------
    CalibrationResult ``(K, dist, rms, views, image_size)``; ``rms`` is OpenCV's overall RMS
    reprojection error over all corners [px], ``views`` one :class:`ViewInfo` per input image.
    """
    spec = board_spec if isinstance(board_spec, BoardSpec) else BoardSpec.parse(board_spec)
    images = list(images)
    names = list(names) if names is not None else [
        str(im) if isinstance(im, (str, os.PathLike)) else f"image[{i}]" for i, im in enumerate(images)]
    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    size, obj_all, img_all, views, used = None, [], [], [], []
    for name, im in zip(names, images, strict=True):
        try:
            gray = as_gray(im, name)
        except ValueError as e:
            views.append(ViewInfo(name, False, str(e).removeprefix(f"{name}: "), 0, None, None, math.nan))
            continue
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        if (gray.shape[1], gray.shape[0]) != size:
            views.append(ViewInfo(name, False, f"size {gray.shape[1]}x{gray.shape[0]}, not {size[0]}x{size[1]}",
                                  0, None, None, math.nan))
            continue
        obj, imgp, _ = detect_charuco(gray, spec, detector)
        reason = ""
        if len(obj) == 0:
            reason = "board not found (no chessboard corner)"
        elif len(obj) < min_corners:
            reason = f"only {len(obj)} chessboard corners (need {min_corners})"
        elif np.linalg.matrix_rank(obj[:, :2] - obj[:, :2].mean(axis=0), tol=1e-9) < 2:
            reason = f"its {len(obj)} corners are collinear"
        twin = next((views[k].name for k, imgs in zip(used, img_all, strict=True) if len(imgs) == len(imgp)
                     and np.max(np.abs(imgs.reshape(-1, 2) - imgp)) < SAME_VIEW_PX), None) if not reason else None
        if twin is not None:
            reason = f"the same view as {twin} (every corner within {SAME_VIEW_PX} px: the board did not move)"
        views.append(ViewInfo(name, not reason, reason, len(obj), None, None, math.nan))
        if not reason:
            obj_all.append(obj.astype(np.float32).reshape(-1, 1, 3))
            img_all.append(imgp.astype(np.float32).reshape(-1, 1, 2))
            used.append(len(views) - 1)
    if len(used) < min_views:
        why = "; ".join(f"{v.name}: {v.reason}" for v in views if not v.usable) or "no views given"
        raise ValueError(f"calibration needs {min_views} usable views of board {spec}, got {len(used)} of "
                         f"{len(views)} ({why})")
    rms, K, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(obj_all, img_all, size, None, None,
                                                                         flags=flags)
    dist = np.asarray(dist, float).reshape(-1)[:5]
    for k, vi in enumerate(used):
        uv, _ = cv2.projectPoints(obj_all[k], rvecs[k], tvecs[k], K, dist)
        e = float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - img_all[k].reshape(-1, 2)) ** 2, axis=1))))
        views[vi] = views[vi]._replace(rvec=np.asarray(rvecs[k]).reshape(3), tvec=np.asarray(tvecs[k]).reshape(3),
                                       rms_px=e)
    return CalibrationResult(np.asarray(K, float), dist, float(rms), views, size,
                             np.asarray(std, float).reshape(-1)[:9])


def read_opencv_yml(path):
    """``(K, dist, width, height, avg_reprojection_error)`` from an OpenCV calibration ``.yml``."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise ValueError(f"{path}: cannot open as an OpenCV FileStorage file")
    try:
        K = fs.getNode("camera_matrix").mat()
        dist = fs.getNode("distortion_coefficients").mat()
        if K is None or dist is None:
            raise ValueError(f"{path}: lacks camera_matrix or distortion_coefficients")
        return (np.asarray(K, float), np.asarray(dist, float).reshape(-1), int(fs.getNode("image_width").real()),
                int(fs.getNode("image_height").real()), float(fs.getNode("avg_reprojection_error").real()))
    finally:
        fs.release()


def write_json_atomic(path, obj) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically (:func:`ekfslam_edu.util.atomic.write_text`)."""
    return atomic.write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def camera_json(result: CalibrationResult, T_rc=None, **extra) -> dict:
    """The ``camera.json`` dict the runs use (``K``, ``dist``, ``width``, ``height``, ``T_rc``) plus the
    calibration's RMS and ``extra`` keys; ``T_rc`` defaults to the identity (camera frame = robot frame)."""
    cam = Camera(K=result.K, dist=result.dist, width=result.image_size[0], height=result.image_size[1],
                 T_rc=np.eye(4) if T_rc is None else T_rc)
    d = cam.to_dict()
    d.update({"calibration_rms_px": result.rms,
              "calibration_views": sum(1 for v in result.views if v.usable)}, **extra)
    return d


def read_views(paths) -> list[np.ndarray]:
    """Every image of ``paths`` read whole (or refused naming it), one size, no file or pixels given twice."""
    grays, seen_files, seen_pixels = [], {}, {}
    for path in paths:
        try:
            key = (os.stat(path).st_dev, os.stat(path).st_ino)
        except OSError:
            key = None
        if key in seen_files:
            raise ValueError(f"{path}: the same file as {seen_files[key]} (a view given twice)")
        gray = read_gray(path)
        digest = hashlib.sha256(gray.tobytes() + str(gray.shape).encode()).hexdigest()
        if digest in seen_pixels:
            raise ValueError(f"{path}: the same pixels as {seen_pixels[digest]} (a duplicate view)")
        if grays and gray.shape != grays[0].shape:
            raise ValueError(f"{path}: {gray.shape[1]}x{gray.shape[0]} pixels, but {paths[0]} is "
                             f"{grays[0].shape[1]}x{grays[0].shape[0]}: every view must have the camera's size")
        seen_files[key], seen_pixels[digest] = path, path
        grays.append(gray)
    return grays


def _calibrate(argv) -> int:
    p = Parser(prog="python -m ekfslam_edu calibrate",
               description="Calibrate a camera from ChArUco photos; writes camera.json (atomically).")
    p.add_argument("images", nargs="+", help="photos of the board (same size, distinct views)")
    p.add_argument("--board", required=True, help="charuco:NXxNY:SQUARE_M:MARKER_M:DICT, "
                   "e.g. charuco:5x7:0.04:0.02:DICT_6X6_250")
    p.add_argument("--out", required=True, help="camera.json to write")
    p.add_argument("--min-views", type=int_range(3, 10_000), default=3,
                   help="usable distinct views required (default and least 3)")
    a = p.parse_args(argv)
    out = atomic.writable_file(a.out, "--out")                       # before any work
    if any(same_file(a.out, im) for im in a.images):
        raise ValueError(f"--out: {a.out} is one of the images")
    try:
        spec = BoardSpec.parse(a.board)
    except ValueError as e:
        raise ValueError(f"--board: {str(e).removeprefix('board: ').removeprefix('board ')}") from None
    if len(a.images) < a.min_views:
        raise ValueError(f"images: calibration needs {a.min_views} distinct views of board {spec}, got "
                         f"{len(a.images)} of {len(a.images)} (at least {a.min_views} photos are needed)")
    with quiet_opencv():
        grays = read_views(a.images)
        try:
            res = calibrate_charuco(grays, spec, min_views=a.min_views, names=a.images)
        except ValueError as e:
            raise ValueError(f"images: {e}") from None
        except cv2.error as e:
            raise ValueError(f"images: OpenCV could not calibrate from these views ({e.err})") from None
        usable = [g for g, v in zip(grays, res.views, strict=True) if v.usable]
        offset = edge_offset_px(usable, spec, res.K, res.dist)
    values = np.concatenate([res.K.ravel(), res.dist, [res.rms, offset], res.std])
    if not np.all(np.isfinite(values)):
        raise ValueError(f"images: the calibration did not converge (non-finite K, distortion or error) "
                         f"from {len(usable)} views")
    write_json_atomic(out, camera_json(res, board=str(spec), edge_offset_px=offset))
    skipped = [f"{v.name} ({v.reason})" for v in res.views if not v.usable]
    print(f"wrote {a.out}: fx {res.K[0, 0]:.2f} fy {res.K[1, 1]:.2f} cx {res.K[0, 2]:.2f} cy {res.K[1, 2]:.2f} px "
          f"(sigma fx {res.std[0]:.1f} px), RMS {res.rms:.3f} px over {len(usable)} views, "
          f"edge offset {offset:+.3f} px" + (f"; not used: {'; '.join(skipped)}" if skipped else ""))
    return 0


def cli(argv=None) -> int:
    """``python -m ekfslam_edu calibrate IMAGES... --board SPEC --out camera.json``."""
    return run_command(_calibrate, argv)


# ------------------------------------------------------------------ edge bias of the black squares
def edge_shifts(image, board_spec, K, dist, rvec=None, tvec=None) -> np.ndarray:
    """How far the front end's edge lines of the board's black squares sit outside their true place [px].

    For every black square not on the board's rim, the true corners are projected with the view's pose
    (``rvec, tvec``, board → camera; default: from this view's chessboard corners with ``K, dist``), the
    package's edge-line refinement (:func:`ekfslam_edu.vision.edge_refinement.refine_corners_edges`) is run from there,
    and the mean outward corner displacement, divided by √2 (a corner moves √2 × the shift of its two
    perpendicular edges), is that square's edge shift. Negative: the black squares look smaller than
    they are — what a concave camera tone curve, a thin print or glare do to every dark-on-light edge,
    the markers' included. Returns one value per square.
    """
    spec = board_spec if isinstance(board_spec, BoardSpec) else BoardSpec.parse(board_spec)
    img = as_gray(image, "image")
    K = np.asarray(K, float)
    dist = np.asarray(dist, float).reshape(-1)
    if rvec is None or tvec is None:
        obj, imgp, _ = detect_charuco(img, spec)
        if len(obj) < 6:
            raise ValueError(f"edge_shifts: only {len(obj)} chessboard corners found (need 6)")
        _, rvec, tvec = cv2.solvePnP(obj, imgp, K, dist)
    objp = np.array(spec.board().getObjPoints(), float)
    s = spec.square_length
    marker_sq = {(int(p[:, 0].mean() // s), int(p[:, 1].mean() // s)) for p in objp}
    f = img.astype(np.float32)
    out = []
    for i in range(1, spec.squares_x - 1):
        for j in range(1, spec.squares_y - 1):
            if (i, j) in marker_sq:
                continue
            P = np.array([[i, j, 0], [i + 1, j, 0], [i + 1, j + 1, 0], [i, j + 1, 0]], float) * s
            uv, _ = cv2.projectPoints(P, np.asarray(rvec, float), np.asarray(tvec, float), K, dist)
            uv = uv.reshape(4, 2)
            if np.any(uv < 3) or np.any(uv[:, 0] > img.shape[1] - 4) or np.any(uv[:, 1] > img.shape[0] - 4):
                continue
            c = refine_corners_edges(f, uv, K, dist)
            if np.allclose(c, uv):
                continue          # the refinement gave up
            d = uv - uv.mean(axis=0)
            out.append(float(np.mean(np.sum((c - uv) * d, axis=1) / np.linalg.norm(d, axis=1))) / math.sqrt(2))
    return np.array(out)


def edge_offset_px(images, board_spec, K, dist) -> float:
    """The correction the front end's ``edge_offset_px`` wants: minus the median edge shift of the black
    squares over ``images`` (see :func:`edge_shifts`) — measured on the same ChArUco views a calibration uses."""
    shifts = np.concatenate([edge_shifts(im, board_spec, K, dist) for im in images])
    if shifts.size == 0:
        raise ValueError("edge_offset_px: no black square measurable in the views")
    return float(-np.median(shifts))
