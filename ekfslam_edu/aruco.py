"""The ArUco front end: image → ``[(id, r, φ)]``, with its edge-line corner refinement.

Detection (``cv2.aruco.ArucoDetector``), corners refined by :func:`refine_corners_edges`, the marker pose
``T_cm`` from ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)``, ``T_rm = T_rc T_cm`` and its range and
bearing (the frames are described in :mod:`ekfslam_edu.camera`).

Images: grey ``(H, W)``, ``(H, W, 1)``, BGR ``(H, W, 3)`` or BGRA ``(H, W, 4)``, of dtype ``uint8``,
``uint16`` (full range, divided by 257 to uint8) or float in ``[0, 1]`` (times 255, rounded); any other
shape or dtype raises a ``ValueError`` naming it (see :func:`to_gray_uint8`).

Rejection rule (:meth:`MarkerFrontEnd.process`)
-----------------------------------------------
IPPE returns the two poses a square can have (the planar "flip" ambiguity). A pose is *plausible* if

1. its RMS reprojection error is at most ``max_reprojection_px`` (default 1.5 px),
2. the marker centre lies within ``max_height`` (default 0.06 m) of the floor, ``|z_r| ≤ 0.06``,
3. the marker normal is within ``max_tilt_deg`` (default 20°) of the floor normal (markers lie flat),
4. the range lies in ``[min_range, max_range]`` (default [0.2, 2.0] m),

and the marker's shortest side in the image is at least ``min_side_px`` (default 8 px). The plausible
pose with the lower reprojection error is used; a detection with no plausible pose is dropped.
Using the floor prior to pick between the two IPPE solutions is what a real floor-marker robot does.
Beyond 2 m the range error grows like r³–r⁴ (RMS 1.4 cm at 2.0–2.25 m, 5 cm at 2.25–2.5 m, 14 cm
beyond): eq. 10's straight line ``σ_r = k_r r`` cannot cover those without inflating the near ranges
tenfold, so they are not used.

Corner refinement (``corner_refinement``, default ``"edges"``)
-------------------------------------------------------------
ArUco finds the square from its thresholded contour; the corners are then refined. OpenCV's
``CORNER_REFINE_SUBPIX`` (``cv2.cornerSubPix``) is made for X-shaped (chessboard) corners; at the
L-shaped corner of a blurred black square it settles ~0.25–0.45 px *inside* the square (measured
against the true projected corners), so every marker looks small, hence far: a range bias growing with
distance. ``"edges"`` (:func:`refine_corners_edges`) instead fits straight lines to the four outer edges
(the centroid of the intensity derivative across each edge, undistorted, total least squares) and
intersects them: a symmetric blur moves no edge, so the corners are unbiased (0.04–0.06 px RMS within
1.5 m). Signed range error, median per 0.25 m bin of the true range, every 6th bundled frame:

============  ======  ======  ======  ======  ======  ======  ======  ======
r [m]         0.50    0.75    1.00    1.25    1.50    1.75    2.00    2.25
============  ======  ======  ======  ======  ======  ======  ======  ======
subpix (old)  +0.21   +0.42   +0.83   +1.52   +2.35   +3.59   +7.2    +9.7  cm
contour       +0.60   +0.96   +1.45   +2.37   +3.55   +5.76   +7.3    +8.0  cm
apriltag      −0.02   −0.02   −0.03   −0.01   −0.03   +0.14   +0.45   +0.24 cm
edges         +0.00   −0.00   −0.01   −0.03   +0.01   +0.03   +0.25   +0.02 cm
============  ======  ======  ======  ======  ======  ======  ======  ======

``subpix`` with other windows (2–6 px, ``relativeCornerRefinmentWinSize`` 0.1–1.0) keeps a bias of
+0.4 to +1.5 cm at 1.25–1.5 m; ``none`` is worse (+2.2 cm at 1.25 m). ``apriltag`` is unbiased too
(it also fits lines to the edges) but takes 46 ms a frame (over a minute for the run) and detects
fewer far markers; with ``aprilTagQuadDecimate`` 1.5–2 it is fast but loses more. ``edges`` costs
~0.9 ms a marker, ~2 ms a frame on top of the detector (about 3 s of the whole ``run`` from frames, which
takes ~8 s on 2 cores; it was ~3 ms a marker and ~15 s before the per-side numpy calls were batched).

Measured on the bundled run ``data/room`` with the defaults (:func:`ekfslam_edu.accuracy.detection_report`; table in
``data/README.md``): the detection rate of markers wholly inside the frame is unchanged by the corner
refinement (98 % within 1.5 m); the range error is now noise, not bias: RMS 0.1 mm at 0.5–0.75 m,
0.5 mm at 1.0–1.25 m, 2.8 mm at 1.5–1.75 m, 14 mm at 2.0–2.25 m; the bearing error 0.002°–0.01° RMS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np

from ekfslam_edu.camera import Camera, Observation, marker_object_points

__all__ = ["CORNER_REFINEMENTS", "Candidates", "MarkerFrontEnd", "MarkerPose", "offset_edges", "refine_corners_edges",
           "to_gray_uint8"]


@dataclass(frozen=True)
class MarkerPose:
    """Everything :meth:`MarkerFrontEnd.process_detailed` knows about one detection."""

    marker_id: int
    corners: np.ndarray           # (4, 2) pixels
    T_rm: np.ndarray | None       # chosen pose, None if rejected
    reprojection_px: float
    accepted: bool
    reason: str                   # "" if accepted, else why not




class Candidates(NamedTuple):
    """What :meth:`MarkerFrontEnd.find` returns: the grey uint8 image, and ArUco's raw ids and corners."""

    image: np.ndarray
    ids: np.ndarray | None
    corners: tuple


def _dictionary(name: str):
    if not isinstance(name, str) or not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown ArUco dictionary {name!r} (expected e.g. 'DICT_4X4_50')")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


# ------------------------------------------------------------------ edge-line corner refinement
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


def _median_of_sorted(a) -> float:
    """The median of a sorted 1-D array: the value ``np.median`` gives, without its per-call overhead."""
    k = a.size // 2
    return float(a[k]) if a.size % 2 else 0.5 * (float(a[k - 1]) + float(a[k]))


def _tls_line(x, y):
    """Total-least-squares line through the points ``(x, y)``: ``(mean x, mean y, unit normal x, y)``
    and the centred coordinates. The normal is the minor eigenvector of the 2x2 scatter matrix
    ``[[Sxx, Sxy], [Sxy, Syy]]`` in closed form: the major axis lies at ``½ atan2(2 Sxy, Sxx − Syy)``
    (the same line as the SVD of the centred points, to rounding)."""
    n = x.size
    mx, my = float(x.sum()) / n, float(y.sum()) / n
    dx, dy = x - mx, y - my
    t = 0.5 * math.atan2(2.0 * float(dx @ dy), float(dx @ dx) - float(dy @ dy))
    return mx, my, -math.sin(t), math.cos(t), dx, dy


def refine_corners_edges(image, corners, K, dist, iterations: int = 3, step: float = 0.5) -> np.ndarray:
    """Sub-pixel corners of a detected black square from straight lines fitted to its four outer edges.

    ``corners`` ``(4, 2)`` are the detector's (distorted) pixel corners, in order around the square.
    For every side, intensity profiles are sampled (bilinearly, every ``step`` px) across the side at
    about 1 px intervals along it, keeping clear of the corners; on each profile the edge is the centroid
    of the positive derivative (dark inside → light paper outside) within ``±h`` of the current side,
    ``h`` = 0.6 of a marker cell across that side, clipped to [1, 3] px. The edge points are undistorted
    (``cv2.undistortPoints``), a straight line is fitted to each side (total least squares, residuals
    beyond 3 MAD dropped), adjacent lines are intersected and the corners distorted back. This is
    repeated ``iterations`` times so the windows end up centred on the edges.

    Why: a blurred straight edge's derivative is symmetric about the true edge, so its centroid — and the
    fitted line — is unbiased under symmetric blur, whereas ``cv2.cornerSubPix`` (made for X-shaped
    corners) puts the L-shaped corner of a blurred square ~0.2 px inside it. The corners come back
    unchanged if a side has too few edge points or a corner would move more than max(3 px, 15 % of
    the mean side).

    Cost: about 1 ms per marker (3 iterations). The side geometry is scalar Python, the four sides'
    profiles are sampled by one ``cv2.remap`` and their edge points undistorted by one
    ``cv2.undistortPoints`` per iteration, each line's normal is the closed-form minor eigenvector of its
    2x2 scatter matrix (:func:`_tls_line`), medians come from one sort, and the lines are intersected
    with explicit cross products — per-call overhead of small numpy routines was most of the time.
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype.kind not in "uif":
        raise ValueError(f"image must be a 2-D grey numeric array, got shape {img.shape}, dtype {img.dtype}")
    c0 = np.asarray(corners, dtype=float)
    if c0.size != 8 or not np.all(np.isfinite(c0)):
        raise ValueError(f"corners must be 4 finite (x, y) pixel points, got shape {c0.shape}")
    if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 0:
        raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")
    step = _threshold(step, "step")
    return _refine_edges(img.astype(np.float32, copy=False), c0.reshape(4, 2), np.asarray(K, dtype=float),
                         np.asarray(dist, dtype=float), int(iterations), step)


def _refine_edges(img, corners, K, dist, iterations, step):
    """:func:`refine_corners_edges` without argument checks: ``img`` float32 grey, ``c0`` (4, 2) float."""
    c0 = corners
    cx, cy = c0[:, 0].tolist(), c0[:, 1].tolist()
    # a corner between an oblique long side and a short side slides along the long side by
    # 1/sin(angle) times the short side's correction: allow moves up to 3 px or 15 % of a side
    max_move = max(3.0, 0.15 * sum(math.hypot(cx[i] - cx[i - 1], cy[i] - cy[i - 1]) for i in range(4)) / 4.0)
    c = c0
    for _ in range(iterations):
        ctrx, ctry = (cx[0] + cx[1] + cx[2] + cx[3]) / 4.0, (cy[0] + cy[1] + cy[2] + cy[3]) / 4.0
        area = 0.5 * abs((cx[2] - cx[0]) * (cy[3] - cy[1]) - (cy[2] - cy[0]) * (cx[3] - cx[1]))
        sides, rows, width = [], 0, 0
        for i in range(4):
            j = (i + 1) % 4
            px, py = cx[i], cy[i]
            L = math.hypot(cx[j] - px, cy[j] - py)
            if not L > 3.0:
                return c0
            dx, dy = (cx[j] - px) / L, (cy[j] - py) / L
            nx, ny = dy, -dx                                          # outward normal
            if (0.5 * (px + cx[j]) - ctrx) * nx + (0.5 * (py + cy[j]) - ctry) * ny < 0:
                nx, ny = -nx, -ny
            h = min(max(0.6 * area / L / 6.0, 1.0), 3.0)
            m = h + 1.0
            if L > 2 * m + 4:
                num, u0, u1 = max(4, int(L - 2 * m)), m, L - m
            else:
                num, u0, u1 = 4, 0.3 * L, 0.7 * L
            u = np.arange(num, dtype=float)                           # np.linspace(a, b, num)
            u *= (u1 - u0) / (num - 1)
            u += u0
            u[-1] = u1
            s = np.arange(-h - step, h + step + 1e-9, step)
            sides.append((px, py, dx, dy, nx, ny, u, s, rows))
            rows += num
            width = max(width, s.size)
        # one remap for the four sides: side i fills len(u) rows from r0 and its first len(s) columns
        # (the rest of a row samples pixel (0, 0) and is ignored)
        mapx = np.zeros((rows, width), np.float32)
        mapy = np.zeros((rows, width), np.float32)
        for px, py, dx, dy, nx, ny, u, s, r0 in sides:
            mapx[r0:r0 + u.size, :s.size] = (px + u * dx)[:, None] + s * nx
            mapy[r0:r0 + u.size, :s.size] = (py + u * dy)[:, None] + s * ny
        prof_all = cv2.remap(img, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        pts, counts = [], []
        for px, py, dx, dy, nx, ny, u, s, r0 in sides:
            prof = prof_all[r0:r0 + u.size, :s.size]
            w = np.maximum(prof[:, 2:] - prof[:, :-2], 0.0)
            ws = w.sum(axis=1)
            ok = ws > 1e-3
            n_ok = int(np.count_nonzero(ok))
            if n_ok < 3:
                return c0
            if n_ok < ws.size:
                w, ws, u = w[ok], ws[ok], u[ok]
            off = (w @ s[1:-1]) / ws
            p = np.empty((n_ok, 2))
            p[:, 0] = px + u * dx + off * nx
            p[:, 1] = py + u * dy + off * ny
            pts.append(p)
            counts.append(n_ok)
        und = cv2.undistortPoints(np.concatenate(pts).reshape(-1, 1, 2), K, dist).reshape(-1, 2).T.copy()
        lines, a = [], 0
        for n_ok in counts:
            x, y = und[0, a:a + n_ok], und[1, a:a + n_ok]
            a += n_ok
            mx, my, nnx, nny, dx, dy = _tls_line(x, y)
            res = dx * nnx + dy * nny
            dev = np.abs(res - _median_of_sorted(np.sort(res)))
            mad = 1.4826 * _median_of_sorted(np.sort(dev))
            keep = dev <= 3.0 * mad + 1e-12
            if 3 <= int(np.count_nonzero(keep)) < n_ok:
                mx, my, nnx, nny, _, _ = _tls_line(x[keep], y[keep])
            lines.append((nnx, nny, -(nnx * mx + nny * my)))
        xyz = np.ones((4, 3))
        for i in range(4):                       # corner i = lines[i-1] x lines[i] (homogeneous)
            a0, a1, a2 = lines[i - 1]
            b0, b1, b2 = lines[i]
            w3 = a0 * b1 - a1 * b0
            if abs(w3) < 1e-12:
                return c0
            xyz[i, 0] = (a1 * b2 - a2 * b1) / w3
            xyz[i, 1] = (a2 * b0 - a0 * b2) / w3
        uv, _ = cv2.projectPoints(xyz.reshape(-1, 1, 3), _ZERO3, _ZERO3, K, dist)
        new = uv.reshape(4, 2)
        if not np.all(np.isfinite(new)) or np.max(np.hypot(*(new - c0).T)) > max_move:
            return c0
        c = new
        cx, cy = c[:, 0].tolist(), c[:, 1].tolist()
    return c


def offset_edges(corners, offset_px: float) -> np.ndarray:
    """The quadrilateral ``corners`` (4, 2) with each side moved ``offset_px`` outwards (negative: inwards).

    Each side's line is shifted along its outward normal and adjacent lines re-intersected (in pixels;
    the distortion is locally linear over a fraction of a pixel). The correction for a camera whose
    dark-on-light edges appear shifted toward the dark side: a concave tone curve (gamma-encoded
    values), a thin print or glare make every black square look ``|shift|`` px smaller on every side —
    a marker of side ``s`` px then looks ``2·shift/s`` too small, hence that much too far. The shift is
    measured on the black squares of the ChArUco calibration views
    (:func:`ekfslam_edu.calibration.edge_offset_px`, written to ``camera.json`` as ``edge_offset_px``).
    """
    c = np.asarray(corners, dtype=float).reshape(4, 2)
    if offset_px == 0:
        return c
    centre = c.mean(axis=0)
    pts, dirs = [], []
    for i in range(4):
        p, q = c[i], c[(i + 1) % 4]
        t = (q - p) / max(float(np.hypot(*(q - p))), 1e-12)
        n = np.array([t[1], -t[0]])
        if (0.5 * (p + q) - centre) @ n < 0:
            n = -n
        pts.append(p + offset_px * n)
        dirs.append(t)
    out = np.empty((4, 2))
    for i in range(4):                  # corner i lies on side i-1 (into it) and side i (out of it)
        p1, t1, p2, t2 = pts[i - 1], dirs[i - 1], pts[i], dirs[i]
        den = t1[0] * t2[1] - t1[1] * t2[0]
        if abs(den) < 1e-9:
            return c
        s1 = ((p2[0] - p1[0]) * t2[1] - (p2[1] - p1[1]) * t2[0]) / den
        out[i] = p1 + s1 * t1
    return out


# ------------------------------------------------------------------ front end
#: ``MarkerFrontEnd.corner_refinement`` → the ArUco detector's ``cornerRefinementMethod``; "edges" detects
#: with no OpenCV refinement and then runs :func:`refine_corners_edges`.
CORNER_REFINEMENTS = {
    "edges": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
    "none": cv2.aruco.CORNER_REFINE_NONE,
}


def to_gray_uint8(image, name: str = "image") -> np.ndarray:
    """The 8-bit grey image the detector needs, from any of the accepted image layouts.

    Shapes: ``(H, W)`` or ``(H, W, 1)`` grey, ``(H, W, 3)`` BGR, ``(H, W, 4)`` BGRA (OpenCV's channel
    order; the alpha channel is ignored). Dtypes: ``uint8`` as is; ``uint16`` full range, divided by 257
    (65535 → 255); float in ``[0, 1]``, times 255 and rounded. Anything else raises a ``ValueError``
    naming the shape or dtype (e.g. channel-first ``(3, H, W)``, float images scaled to 0-255).
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (3, 4))) or min(img.shape[:2], default=0) == 0:
        raise ValueError(f"{name} must be (H, W) grey, (H, W, 3) BGR or (H, W, 4) BGRA, got shape {img.shape}")
    if img.dtype == np.uint8:
        pass
    elif img.dtype == np.uint16:
        img = ((img.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif img.dtype.kind == "f":
        if not np.all(np.isfinite(img)):
            raise ValueError(f"{name}: a float image must hold finite values in [0, 1], got NaN or infinity")
        if img.min() < 0.0 or img.max() > 1.0:
            raise ValueError(f"{name}: a float image must hold values in [0, 1], got range [{img.min()}, {img.max()}]")
        img = np.rint(img * 255.0).astype(np.uint8)
    else:
        raise ValueError(f"{name} must be uint8, uint16 or float in [0, 1], got dtype {img.dtype}")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return img


def _threshold(value, name: str, low=0.0, strict=True) -> float:
    """A finite real threshold above ``low`` (``strict``) or at least ``low``, else a ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or (v <= low if strict else v < low):
        raise ValueError(f"{name} must be finite and {'>' if strict else '>='} {low}, got {value!r}")
    return v


@dataclass
class MarkerFrontEnd:
    """ArUco detection + IPPE pose + plausibility rule → :class:`Observation` list (see module docstring).

    One :class:`cv2.aruco.ArucoDetector` is built once and reused for every frame. The thresholds are
    checked here, once; :meth:`process` then does no per-frame argument checks beyond the image layout.
    """

    camera: Camera
    marker_length: float
    dictionary: str = "DICT_4X4_50"
    max_reprojection_px: float = 1.5
    max_height: float = 0.06
    max_tilt_deg: float = 20.0
    min_range: float = 0.2
    max_range: float = 2.0
    min_side_px: float = 8.0
    corner_refinement: str = "edges"
    edge_offset_px: float = 0.0       # every refined side moved this far outwards (see offset_edges)
    _detector: object = field(init=False, repr=False)

    def __post_init__(self):
        if not isinstance(self.camera, Camera):
            raise TypeError(f"camera must be a camera.Camera, got {type(self.camera).__name__}")
        self.marker_length = _threshold(self.marker_length, "marker_length")
        self.max_reprojection_px = _threshold(self.max_reprojection_px, "max_reprojection_px")
        self.max_height = _threshold(self.max_height, "max_height")
        self.max_tilt_deg = _threshold(self.max_tilt_deg, "max_tilt_deg")
        if self.max_tilt_deg > 90:
            raise ValueError(f"max_tilt_deg must be at most 90, got {self.max_tilt_deg}")
        self.min_range = _threshold(self.min_range, "min_range")   # > 0: the bearing needs a range
        self.max_range = _threshold(self.max_range, "max_range")
        if self.max_range <= self.min_range:
            raise ValueError(f"max_range ({self.max_range}) must exceed min_range ({self.min_range})")
        self.min_side_px = _threshold(self.min_side_px, "min_side_px", strict=False)
        if isinstance(self.edge_offset_px, bool) or not math.isfinite(float(self.edge_offset_px)) \
                or abs(float(self.edge_offset_px)) > 2.0:
            raise ValueError(f"edge_offset_px must be a finite number of pixels within ±2, got {self.edge_offset_px!r}")
        self.edge_offset_px = float(self.edge_offset_px)
        if self.corner_refinement not in CORNER_REFINEMENTS:
            raise ValueError(f"corner_refinement must be one of {sorted(CORNER_REFINEMENTS)}, "
                             f"got {self.corner_refinement!r}")
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = CORNER_REFINEMENTS[self.corner_refinement]
        params.cornerRefinementWinSize = 4
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.01
        params.minMarkerPerimeterRate = 0.03     # ≈ 19 px perimeter at 640 px
        self._detector = cv2.aruco.ArucoDetector(_dictionary(self.dictionary), params)
        self._object_points = marker_object_points(self.marker_length)
        self._cos_tilt = math.cos(math.radians(self.max_tilt_deg))

    @classmethod
    def from_run(cls, run, **kwargs) -> MarkerFrontEnd:
        """A front end for a :class:`ekfslam_edu.datasets.Run` (its camera, marker length, dictionary and
        the camera's measured ``edge_offset_px``)."""
        kwargs.setdefault("edge_offset_px", getattr(run, "edge_offset_px", 0.0))
        return cls(run.camera, run.marker_length, run.aruco_dictionary, **kwargs)

    def find(self, image) -> Candidates:
        """The detector's part alone (OpenCV, no Python work): the grey image and the ArUco candidates.

        ``detect`` = ``refine(find(image))``. The split lets a caller run ``find`` — image decoding and
        ``detectMarkers`` release Python's GIL — on another thread while this one refines the previous
        frame (what :func:`ekfslam_edu.pipeline.run_slam` does).
        """
        img = to_gray_uint8(image)
        corners, ids, _ = self._detector.detectMarkers(img)
        return Candidates(img, ids, corners)

    def refine(self, found: Candidates):
        """Sub-pixel corners of :meth:`find`'s candidates: ``(ids (K,) int, corners (K, 4, 2) float)``."""
        img, ids, corners = found
        if ids is None or len(ids) == 0:
            return np.zeros(0, dtype=int), np.zeros((0, 4, 2))
        corners = np.array(corners, dtype=float).reshape(-1, 4, 2)
        if self.corner_refinement == "edges":
            f = img.astype(np.float32)
            cam = self.camera
            corners = np.array([_refine_edges(f, c, cam.K, cam.dist, 3, 0.5) for c in corners])
            if self.edge_offset_px:
                corners = np.array([offset_edges(c, self.edge_offset_px) for c in corners])
        return ids.reshape(-1).astype(int), corners

    def detect(self, image):
        """ArUco detection with sub-pixel corners: ``(ids (K,) int, corners (K, 4, 2) float)``."""
        return self.refine(self.find(image))

    def pose(self, marker_id: int, corners) -> MarkerPose:
        """Pose of one detected marker with the rejection rule applied."""
        c = np.asarray(corners, dtype=float).reshape(4, 2)
        d = c - np.roll(c, -1, axis=0)
        if math.sqrt(float(np.min(np.einsum("ij,ij->i", d, d)))) < self.min_side_px:
            return MarkerPose(int(marker_id), c, None, float("nan"), False, "too small")
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            self._object_points, c.reshape(4, 1, 2), self.camera.K, self.camera.dist,
            flags=cv2.SOLVEPNP_IPPE_SQUARE)
        errs = np.asarray(errs, dtype=float).reshape(-1) if errs is not None else np.full(n, np.nan)
        best, reasons = None, []
        T_rc = self.camera.T_rc
        for i in np.argsort(errs):
            R_cm, _ = cv2.Rodrigues(rvecs[i])
            R_rm = T_rc[:3, :3] @ R_cm
            x, y, z = T_rc[:3, :3] @ np.asarray(tvecs[i], dtype=float).reshape(3) + T_rc[:3, 3]
            r = math.hypot(x, y)
            if not errs[i] <= self.max_reprojection_px:
                reasons.append(f"reprojection {errs[i]:.2f} px")
            elif abs(z) > self.max_height:
                reasons.append(f"height {z:+.3f} m")
            elif R_rm[2, 2] < self._cos_tilt:
                reasons.append(f"tilt {math.degrees(math.acos(min(1.0, max(-1.0, R_rm[2, 2])))):.0f} deg")
            elif not self.min_range <= r <= self.max_range:
                reasons.append(f"range {r:.2f} m")
            else:
                T_rm = np.eye(4)
                T_rm[:3, :3] = R_rm
                T_rm[:3, 3] = (x, y, z)
                best = (T_rm, float(errs[i]))
                break
        if best is None:
            # the reason reported is the better-fitting solution's; the other's follows after ';'
            return MarkerPose(int(marker_id), c, None, float(errs.min()) if errs.size else float("nan"),
                              False, "; ".join(reasons) or "no pose")
        return MarkerPose(int(marker_id), c, best[0], best[1], True, "")

    def process_detailed(self, image) -> list[MarkerPose]:
        ids, corners = self.detect(image)
        return [self.pose(i, c) for i, c in zip(ids, corners, strict=True)]

    def process(self, image) -> list[Observation]:
        """Frame → accepted observations ``[(id, r, φ)]``; duplicates of an id are all dropped."""
        return self.process_found(self.find(image))

    def process_found(self, found: Candidates) -> list[Observation]:
        """:meth:`process` from :meth:`find`'s candidates (refinement, pose, rejection rule, duplicates)."""
        ids, corners = self.refine(found)
        out, seen, dup = [], set(), set()
        for mp in (self.pose(i, c) for i, c in zip(ids, corners, strict=True)):
            if mp.marker_id in seen:
                dup.add(mp.marker_id)
            seen.add(mp.marker_id)
            if mp.accepted:
                # measurement.range_bearing without its argument checks: r ≥ min_range > 0 here
                x, y = float(mp.T_rm[0, 3]), float(mp.T_rm[1, 3])
                out.append(Observation(mp.marker_id, math.hypot(x, y), math.atan2(y, x)))
        return [o for o in out if o.marker_id not in dup]
