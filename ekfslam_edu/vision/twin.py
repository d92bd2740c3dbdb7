"""A digital twin of the four real ChArUco photos, and the measurement that calibrates the image model.

The real photos (``data/opencv_charuco/``, OpenCV's, Apache-2.0) show one printed ChArUco board with a
known calibration (the ``.yml``). Each photo's *reference pose* comes from its chessboard corners alone
(X-shaped, located without bias, independently of the markers). The front end is judged on its marker
corners: the **corner residual** (front-end corner minus the reference projection [px], RMS) and the
**range bias** (``|t_cm| / |reference marker centre| − 1``, IPPE pose, mean over the markers).

The twin renders the same board on paper on a wooden table through the yml's camera at each reference
pose, with the print and camera models of :mod:`ekfslam_edu.vision.imaging` (the code the room's renderer
uses), and measures it with the very same chain. :data:`TWIN_IMAGE_MODEL` and :data:`TWIN_PRINT_MODEL`
bring the twin's corner-residual RMS and range bias within ±30 % of the real photos'
(``tests/vision/test_twin.py``; :func:`compare` prints the table).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from ekfslam_edu.vision.aruco import to_gray_uint8
from ekfslam_edu.vision import calibration
from ekfslam_edu.vision.calibration import BoardSpec, detect_charuco, read_gray, read_opencv_yml
from ekfslam_edu.vision.camera import marker_object_points
from ekfslam_edu.vision.edge_refinement import offset_edges, refine_edges_unchecked
from ekfslam_edu.vision.imaging import (ImageModel, PrintModel, jpeg_roundtrip, print_reflectance, sensor_image,
                                 smooth_noise, vignette_map)

#: The bundled photos and their calibration.
PHOTO_DIR = Path(__file__).resolve().parents[2] / "data" / "opencv_charuco"
PHOTO_BOARD = BoardSpec(5, 7, 0.04, 0.02, "DICT_6X6_250")
PHOTO_NAMES = tuple(f"img_0{i}.jpg" for i in range(4))

#: The camera image model calibrated against the photos (see module docstring and data/README.md):
#: JPEG quality 95 is the photos' own (their quantisation tables), the black/white levels their DN of
#: toner and paper; blur, tone curve and noise were fitted.
TWIN_IMAGE_MODEL = ImageModel(lens_blur_sigma=0.4, vignetting=0.15, tone_gamma=2.2, black_level=0.0,
                              white_level=222.0, read_noise=1.5, shot_noise=0.02, jpeg_quality=95)
#: The print model calibrated against the photos.
TWIN_PRINT_MODEL = PrintModel(ink_reflectance=0.03, paper_reflectance=0.86, ink_spread=0.0,
                              edge_roughness=0.0001, edge_roughness_scale=0.0005, registration_sigma=0.0002,
                              banding=0.05)


@dataclass
class FrontEndMeasurement:
    """The front end against one view's reference pose: per marker found."""

    ids: np.ndarray            # (n,)
    residuals: np.ndarray      # (n, 4, 2) px, front end − reference projection
    range_ratio: np.ndarray    # (n,) |t_cm| / reference distance
    side_px: np.ndarray        # (n,) mean side of the reference-projected marker
    rvec: np.ndarray           # reference pose (board → camera)
    tvec: np.ndarray

    @property
    def corner_rms(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.residuals ** 2, axis=-1))))

    @property
    def range_bias(self) -> float:
        return float(np.mean(self.range_ratio) - 1.0)


def photo_camera():
    """``(K, dist, (width, height))`` of the photos, from the yml."""
    K, dist, w, h, _ = read_opencv_yml(PHOTO_DIR / "tutorial_camera_charuco.yml")
    return K, dist, (w, h)


def load_photos() -> list[np.ndarray]:
    """The four real photos, grayscale uint8."""
    return [read_gray(PHOTO_DIR / n) for n in PHOTO_NAMES]


def reference_pose(image, K, dist, spec: BoardSpec = PHOTO_BOARD):
    """Board → camera ``(rvec, tvec)`` from the chessboard corners only (``solvePnP``, iterative)."""
    obj, imgp, _ = detect_charuco(image, spec)
    if len(obj) < 6:
        raise ValueError(f"reference pose: only {len(obj)} chessboard corners found (need 6)")
    ok, rvec, tvec = cv2.solvePnP(obj, imgp, K, dist)
    if not ok:
        raise ValueError("reference pose: solvePnP failed")
    return rvec.reshape(3), tvec.reshape(3)


def measure_front_end(image, K, dist, spec: BoardSpec = PHOTO_BOARD, edge_offset_px: float = 0.0,
                      gamma: float = 1.0) -> FrontEndMeasurement:
    """The front end's marker corners (ArUco detection + :func:`ekfslam_edu.vision.edge_refinement.refine_corners_edges`, the
    package defaults, then :func:`ekfslam_edu.vision.edge_refinement.offset_edges` by ``edge_offset_px``) and IPPE ranges
    against the view's reference pose.

    ``gamma`` ≠ 1 linearises the image (``(DN/255)^γ``) before the edge refinement (the alternative
    tone-curve correction that was tried; it removes less of the bias, see data/README.md).
    """
    img = to_gray_uint8(image)
    rvec, tvec = reference_pose(img, K, dist, spec)
    R, _ = cv2.Rodrigues(rvec)
    board = spec.board()
    objp = [np.asarray(p, float).reshape(4, 3) for p in board.getObjPoints()]
    board_ids = [int(i) for i in np.asarray(board.getIds()).reshape(-1)]
    params = cv2.aruco.DetectorParameters()
    params.minMarkerPerimeterRate = 0.03
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary_name)), params)
    corners, ids, _ = det.detectMarkers(img)
    if ids is None:
        ids = np.zeros((0, 1), int)
    f = img.astype(np.float32) if gamma == 1.0 else (255.0 * (img / 255.0) ** gamma).astype(np.float32)
    obj_m = marker_object_points(spec.marker_length)
    out_ids, res, ratio, side = [], [], [], []
    for mid, c0 in zip(ids.reshape(-1), corners, strict=True):
        if int(mid) not in board_ids:
            continue
        c = offset_edges(refine_edges_unchecked(f, np.asarray(c0, float).reshape(4, 2), K, dist, 3, 0.5), edge_offset_px)
        P = objp[board_ids.index(int(mid))]
        uv, _ = cv2.projectPoints(P, rvec, tvec, K, dist)
        uv = uv.reshape(4, 2)
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj_m, c.reshape(4, 1, 2), K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if n == 0:
            continue
        # of IPPE's two solutions, the one whose normal is closer to the board's (the "flip" choice)
        best = max(range(n), key=lambda k: float(cv2.Rodrigues(rvecs[k])[0][:, 2] @ R[:, 2]))
        centre = R @ P.mean(axis=0) + tvec
        out_ids.append(int(mid))
        res.append(c - uv)
        ratio.append(float(np.linalg.norm(tvecs[best]) / np.linalg.norm(centre)))
        side.append(float(np.mean(np.linalg.norm(uv - np.roll(uv, 1, axis=0), axis=1))))
    return FrontEndMeasurement(np.array(out_ids, int), np.array(res).reshape(-1, 4, 2), np.array(ratio),
                               np.array(side), rvec, tvec)


# ------------------------------------------------------------------ rendering the twin
def _sheet_grid(spec: BoardSpec, res: float, margin: tuple):
    """The texel centres of the sheet: ``(xs, ys, (x0, y0), (width, height))`` in board coordinates [m]."""
    ml, mt, mr, mb = margin
    W = spec.squares_x * spec.square_length + ml + mr
    H = spec.squares_y * spec.square_length + mt + mb
    x0, y0 = -ml, -mt
    w, h = int(round(W / res)), int(round(H / res))
    return x0 + (np.arange(w) + 0.5) * res, y0 + (np.arange(h) + 0.5) * res, (x0, y0), (W, H)


@lru_cache(maxsize=4)
def _chessboard_mask(spec: BoardSpec, res: float, margin: tuple) -> np.ndarray:
    """The black chessboard squares of :func:`board_ink_mask` (no markers yet), read-only: the same for every
    render of a board at one texel size, so computed once."""
    xs, ys, _, _ = _sheet_grid(spec, res, margin)
    col = np.floor(xs / spec.square_length).astype(int)
    row = np.floor(ys / spec.square_length).astype(int)
    inside = (col[None, :] >= 0) & (col[None, :] < spec.squares_x) & (row[:, None] >= 0) & (row[:, None] < spec.squares_y)
    objp = [np.asarray(p, float).reshape(4, 3) for p in spec.board().getObjPoints()]
    marker_sq = {(int(p[:, 0].mean() // spec.square_length), int(p[:, 1].mean() // spec.square_length)) for p in objp}
    black = np.ones((spec.squares_y, spec.squares_x), bool)
    for cx, cy in marker_sq:
        black[cy, cx] = False
    mask = inside & black[np.clip(row, 0, spec.squares_y - 1)[:, None], np.clip(col, 0, spec.squares_x - 1)[None, :]]
    mask.flags.writeable = False
    return mask


def board_ink_mask(spec: BoardSpec, res: float, margin=(0.02, 0.02, 0.02, 0.06), marker_offsets=None):
    """Ideal ink mask of the board printed on a sheet: ``(mask (H, W) bool, origin (x0, y0))``.

    Board coordinates as OpenCV's (x right, y down the printed board, origin at the top-left corner of the
    chessboard); ``margin`` = paper beyond the board (left, top, right, bottom) [m]; texel ``res`` [m].
    ``marker_offsets``: ``{id: (dx, dy)}`` metres each marker is printed off its nominal place.
    """
    xs, ys, (x0, y0), sheet = _sheet_grid(spec, res, margin)
    board = spec.board()
    objp = [np.asarray(p, float).reshape(4, 3) for p in board.getObjPoints()]
    mask = _chessboard_mask(spec, float(res), tuple(float(m) for m in margin)).copy()
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary_name))
    cells = d.markerSize + 2
    for mid, P in zip(np.asarray(board.getIds()).reshape(-1), objp, strict=True):
        bits = cv2.aruco.generateImageMarker(d, int(mid), cells, borderBits=1) < 128     # True = ink
        ox, oy = (marker_offsets or {}).get(int(mid), (0.0, 0.0))
        mx0, my0 = P[:, 0].min() + ox, P[:, 1].min() + oy
        j0, j1 = int(math.floor((mx0 - x0) / res)), int(math.ceil((mx0 + spec.marker_length - x0) / res))
        i0, i1 = int(math.floor((my0 - y0) / res)), int(math.ceil((my0 + spec.marker_length - y0) / res))
        cc = np.floor((xs[j0:j1] - mx0) / spec.marker_length * cells).astype(int)
        rr = np.floor((ys[i0:i1] - my0) / spec.marker_length * cells).astype(int)
        ok = ((rr >= 0) & (rr < cells))[:, None] & ((cc >= 0) & (cc < cells))[None, :]
        patch = bits[np.clip(rr, 0, cells - 1)[:, None], np.clip(cc, 0, cells - 1)[None, :]]
        mask[i0:i1, j0:j1] = np.where(ok, patch, mask[i0:i1, j0:j1])
    return mask, (x0, y0), sheet


@lru_cache(maxsize=4)
def _rays(K_bytes, dist_bytes, width, height, ss):
    K = np.frombuffer(K_bytes).reshape(3, 3)
    dist = np.frombuffer(dist_bytes)
    u = (np.arange(width * ss) + 0.5) / ss - 0.5
    v = (np.arange(height * ss) + 0.5) / ss - 0.5
    uu, vv = np.meshgrid(u, v)
    pts = np.column_stack([uu.ravel(), vv.ravel()]).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
    und = cv2.undistortPoints(pts, K, dist, None, None, None, crit)
    return und.astype(np.float32)


def photo_rays(ss: int = 3) -> np.ndarray:
    """The normalised ray of every ``ss``×``ss``-supersampled pixel of the photos' camera (the yml's ``K`` and
    distortion, undistorted by iteration to 1e-10 px), ``(H·ss · W·ss, 1, 2)`` float32, read-only.

    Computed once per process and reused by every :func:`render_board_view` of that camera (the cached
    intermediate: the same array, so the same renders)."""
    K, dist, (w, h) = photo_camera()
    rays = _rays(np.asarray(K, float).tobytes(), np.asarray(dist, float).reshape(-1).tobytes(), int(w), int(h),
                 int(ss)).view()
    rays.flags.writeable = False
    return rays


#: The optics of the last few renders (:func:`_board_exposure`), by their inputs and the generator's state.
_EXPOSURES: OrderedDict = OrderedDict()
_EXPOSURES_KEPT = 8


def _board_exposure(K, dist, size, rvec, tvec, rng, spec: BoardSpec, print_model: PrintModel, ss: int,
                    res: float) -> np.ndarray:
    """The optics of :func:`render_board_view`: the linear exposure (float32, 1 = lit white paper) before the
    camera's image model, drawing the print's, the table's and the light's randomness from ``rng``.

    A pure function of its arguments and ``rng``'s state, so it is kept for the last few calls: called again
    with the same inputs and a generator in the same state, it returns the same (read-only) array and leaves
    the generator in the state the computation would have. That is how notebook 13's second twin set
    (another image model, the same seed) and its seeded crops reuse the first set's renders.
    """
    K = np.asarray(K, float)
    dist = np.asarray(dist, float).reshape(-1)
    width, height = size
    key = None
    if isinstance(rng, np.random.Generator):
        key = (repr(rng.bit_generator.state), K.tobytes(), dist.tobytes(), int(width), int(height),
               np.asarray(rvec, float).tobytes(), np.asarray(tvec, float).tobytes(), spec, print_model, int(ss),
               float(res))
        hit = _EXPOSURES.get(key)
        if hit is not None:
            _EXPOSURES.move_to_end(key)
            exposure, state_after = hit
            rng.bit_generator.state = state_after
            return exposure
    offsets = None
    if print_model.registration_sigma > 0:
        ids = np.asarray(spec.board().getIds()).reshape(-1)
        offs = rng.normal(0.0, print_model.registration_sigma, (ids.size, 2))
        offsets = {int(i): tuple(o) for i, o in zip(ids, offs, strict=True)}
    mask, (x0, y0), (pw, ph) = board_ink_mask(spec, res, marker_offsets=offsets)
    refl = print_reflectance(mask, res, print_model, rng)
    # table: light wood, grain along board x, 1 mm texels over ±0.8 m
    tres, text = 0.001, 0.8
    n = int(2 * text / tres)
    grain = smooth_noise(rng, (n, 1), 3.0, 0.05) @ np.ones((1, n), np.float32)
    table = (0.42 + grain + smooth_noise(rng, (n, n), 40.0, 0.03) + smooth_noise(rng, (n, n), 4.0, 0.01)).astype(np.float32)
    rays = _rays(K.tobytes(), dist.tobytes(), int(width), int(height), int(ss))
    R, _ = cv2.Rodrigues(np.asarray(rvec, float))
    Hb = np.column_stack([R[:, 0], R[:, 1], np.asarray(tvec, float).reshape(3)])   # board (x, y, 1) → ray
    xy = cv2.perspectiveTransform(rays, np.linalg.inv(Hb)).reshape(height * ss, width * ss, 2)
    bx, by = xy[..., 0], xy[..., 1]
    paper = cv2.remap(refl, (bx - x0) / res - 0.5, (by - y0) / res - 0.5, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
    wood = cv2.remap(table, (bx + text) / tres - 0.5, (by + text) / tres - 0.5, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REFLECT)
    # the sheet's edge, area-weighted on the supersampled grid
    on = ((bx >= x0) & (bx <= x0 + pw) & (by >= y0) & (by <= y0 + ph)).astype(np.float32)
    rad = np.where(on > 0, np.maximum(paper, 0.0), wood)
    rad = cv2.resize(rad, (width, height), interpolation=cv2.INTER_AREA)
    light = 1.0 + smooth_noise(rng, (height, width), 250.0, 0.03)
    exposure = rad / np.float32(print_model.paper_reflectance) * light
    if key is not None:
        exposure.flags.writeable = False
        _EXPOSURES[key] = (exposure, rng.bit_generator.state)
        while len(_EXPOSURES) > _EXPOSURES_KEPT:
            _EXPOSURES.popitem(last=False)
    return exposure


def render_board_view(K, dist, size, rvec, tvec, rng, spec: BoardSpec = PHOTO_BOARD,
                      image_model: ImageModel = TWIN_IMAGE_MODEL, print_model: PrintModel = TWIN_PRINT_MODEL,
                      ss: int = 3, res: float = 0.0001) -> np.ndarray:
    """The twin of one photo: the board on paper on a table seen at ``(rvec, tvec)`` → uint8 image (after JPEG).

    Supersampled ``ss``×``ss`` ray casting through the distortion, the print model's reflectance (texel
    ``res``), a wooden table around the sheet, smooth uneven light (:func:`_board_exposure`, which keeps its
    last few results), then :func:`ekfslam_edu.vision.imaging.sensor_image` and JPEG at the image model's quality.
    """
    K = np.asarray(K, float)
    width, height = size
    exposure = _board_exposure(K, dist, size, rvec, tvec, rng, spec, print_model, ss, res)
    vig = vignette_map(width, height, K[0, 2], K[1, 2], image_model.vignetting)
    img = sensor_image(exposure, image_model, rng, vignette=vig)
    return jpeg_roundtrip(img, image_model.jpeg_quality)


def real_measurements(edge_offset_px: float = 0.0, gamma: float = 1.0) -> list[FrontEndMeasurement]:
    """The front end on the four real photos."""
    K, dist, _ = photo_camera()
    return [measure_front_end(img, K, dist, PHOTO_BOARD, edge_offset_px, gamma) for img in load_photos()]


def real_measurements_corrected() -> list[FrontEndMeasurement]:
    """The front end on each real photo with the edge offset measured on the *other three* (leave one out,
    so no photo corrects itself)."""
    K, dist, _ = photo_camera()
    photos = load_photos()
    return [measure_front_end(img, K, dist, PHOTO_BOARD,
                              calibration.edge_offset_px([p for j, p in enumerate(photos) if j != i],
                                                         PHOTO_BOARD, K, dist))
            for i, img in enumerate(photos)]


def twin_measurements(seed: int = 0, image_model: ImageModel = TWIN_IMAGE_MODEL,
                      print_model: PrintModel = TWIN_PRINT_MODEL, edge_offset_px: float = 0.0, ss: int = 3):
    """The front end on the twins of the four photos (rendered at their real reference poses)."""
    K, dist, size = photo_camera()
    rng = np.random.default_rng(seed)
    out = []
    for img in load_photos():
        rvec, tvec = reference_pose(img, K, dist)
        twin = render_board_view(K, dist, size, rvec, tvec, rng, PHOTO_BOARD, image_model, print_model, ss)
        out.append(measure_front_end(twin, K, dist, PHOTO_BOARD, edge_offset_px))
    return out


def summary(measurements) -> dict:
    """Pooled corner-residual RMS [px], mean range bias, markers measured."""
    res = np.concatenate([m.residuals for m in measurements])
    ratio = np.concatenate([m.range_ratio for m in measurements])
    return {"corner_rms_px": float(np.sqrt(np.mean(np.sum(res ** 2, axis=-1)))),
            "range_bias": float(np.mean(ratio) - 1.0), "markers": int(ratio.size)}


def compare(seeds=(0, 1, 2), **kwargs) -> dict:
    """Real photos vs twins (one set per seed): ``{"real": summary, "twins": [summary per seed]}``."""
    return {"real": summary(real_measurements()), "twins": [summary(twin_measurements(s, **kwargs)) for s in seeds]}
