"""The camera and the ArUco front end: image → ``[(id, r, φ)]`` (eq. 9).

Frames
------
- **robot frame** ``r``: origin at the middle of the wheel axle on the floor, x forward, y left, z up.
- **camera frame** ``c``: OpenCV's optical frame, x right, y down, z along the optical axis.
  ``T_rc`` (4x4) maps camera-frame points into the robot frame.
- **marker frame** ``m``: OpenCV's ArUco convention, origin at the marker centre, x to the right of the
  printed marker, y up the printed marker, z out of the printed face (for a floor marker: up).
  ``T_cm`` (from ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)``) maps marker points into the camera
  frame, and ``T_rm = T_rc T_cm``; its translation ``(x, y)`` gives ``r = √(x²+y²)``, ``φ = atan2(y, x)``.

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

Measured on the bundled run ``data/room`` with the defaults (:func:`detection_report`; table in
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

from ekfslam_edu.geometry import se3_compose, se3_from_rvec_tvec, se3_inverse, wrap_angle
from ekfslam_edu.measurement import range_bearing


# ------------------------------------------------------------------ camera model
@dataclass(frozen=True, eq=False)
class Camera:
    """Pinhole camera with OpenCV's 5-coefficient distortion, mounted on the robot at ``T_rc``.

    Attributes
    ----------
    K : (3, 3) intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    dist : (5,) ``(k1, k2, p1, p2, k3)``.
    width, height : image size in pixels.
    T_rc : (4, 4) camera frame → robot frame.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    T_rc: np.ndarray

    def __post_init__(self):
        K = np.array(self.K, dtype=float)
        dist = np.array(self.dist, dtype=float).reshape(-1)
        T = np.array(self.T_rc, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(f"camera K must be a finite 3x3 matrix, got shape {K.shape}")
        if dist.shape != (5,) or not np.all(np.isfinite(dist)):
            raise ValueError(f"camera dist must be 5 finite coefficients (k1, k2, p1, p2, k3), got {dist.shape}")
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"camera T_rc must be a finite 4x4 matrix, got shape {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValueError("camera T_rc must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"camera width/height must be positive, got {self.width}x{self.height}")
        for name, value in (("K", K), ("dist", dist), ("T_rc", T)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def T_cr(self) -> np.ndarray:
        """Robot frame → camera frame."""
        return se3_inverse(self.T_rc)

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "dist": self.dist.tolist(), "width": self.width,
                "height": self.height, "T_rc": self.T_rc.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        missing = [k for k in ("K", "dist", "width", "height", "T_rc") if k not in d]
        if missing:
            raise ValueError(f"camera description lacks {missing}")
        return cls(K=d["K"], dist=d["dist"], width=d["width"], height=d["height"], T_rc=d["T_rc"])

    def project(self, points_robot) -> np.ndarray:
        """Pixel coordinates ``(N, 2)`` (with distortion) of ``(N, 3)`` robot-frame points.

        Points at or behind the camera's image plane (camera ``z ≤ 1 cm``) give NaN rows.
        """
        p = np.atleast_2d(np.asarray(points_robot, dtype=float))
        if p.shape[1] != 3:
            raise ValueError(f"points_robot must be (N, 3), got {p.shape}")
        T = self.T_cr
        pc = p @ T[:3, :3].T + T[:3, 3]
        out = np.full((p.shape[0], 2), np.nan)
        ok = pc[:, 2] > 1e-2
        if np.any(ok):
            uv, _ = cv2.projectPoints(pc[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist)
            out[ok] = uv.reshape(-1, 2)
        return out


def mount_transform(height: float, pitch: float, forward: float = 0.0) -> np.ndarray:
    """``T_rc`` of a camera ``forward`` m ahead of the axle, ``height`` m up, pitched ``pitch`` rad down.

    The optical axis points along robot x tilted down by ``pitch``; image x points to the robot's right.
    """
    c, s = math.cos(pitch), math.sin(pitch)
    z_c = np.array([c, 0.0, -s])          # optical axis in the robot frame
    x_c = np.array([0.0, -1.0, 0.0])      # image right
    y_c = np.cross(z_c, x_c)              # image down
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_c, y_c, z_c])
    T[:3, 3] = [forward, 0.0, height]
    return T


def marker_object_points(marker_length: float) -> np.ndarray:
    """The 4 corners in the marker frame, in the order ``SOLVEPNP_IPPE_SQUARE`` requires.

    ``(-L/2, L/2, 0), (L/2, L/2, 0), (L/2, -L/2, 0), (-L/2, -L/2, 0)``: top-left, top-right,
    bottom-right, bottom-left of the printed marker — the order ArUco returns its corners in.
    """
    h = 0.5 * float(marker_length)
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


class Observation(NamedTuple):
    """One range-bearing observation of a marker (eq. 9), robot frame."""

    marker_id: int
    r: float
    phi: float


@dataclass(frozen=True)
class MarkerPose:
    """Everything :meth:`MarkerFrontEnd.process_detailed` knows about one detection."""

    marker_id: int
    corners: np.ndarray           # (4, 2) pixels
    T_rm: np.ndarray | None       # chosen pose, None if rejected
    reprojection_px: float
    accepted: bool
    reason: str                   # "" if accepted, else why not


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
    if img.dtype != np.float32:
        img = img.astype(np.float32)
    c0 = np.asarray(corners, dtype=float).reshape(4, 2)
    cx, cy = c0[:, 0].tolist(), c0[:, 1].tolist()
    # a corner between an oblique long side and a short side slides along the long side by
    # 1/sin(angle) times the short side's correction: allow moves up to 3 px or 15 % of a side
    max_move = max(3.0, 0.15 * sum(math.hypot(cx[i] - cx[i - 1], cy[i] - cy[i - 1]) for i in range(4)) / 4.0)
    K = np.asarray(K, dtype=float)
    dist = np.asarray(dist, dtype=float)
    step = float(step)
    c = c0
    for _ in range(int(iterations)):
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


@dataclass
class MarkerFrontEnd:
    """ArUco detection + IPPE pose + plausibility rule → :class:`Observation` list (see module docstring).

    One :class:`cv2.aruco.ArucoDetector` is built once and reused for every frame.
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
    _detector: object = field(init=False, repr=False)

    def __post_init__(self):
        if not (isinstance(self.camera, Camera)):
            raise TypeError(f"camera must be a vision.Camera, got {type(self.camera).__name__}")
        if not float(self.marker_length) > 0:
            raise ValueError(f"marker_length must be > 0, got {self.marker_length}")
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

    @classmethod
    def from_run(cls, run, **kwargs) -> "MarkerFrontEnd":
        """A front end for a :class:`ekfslam_edu.datasets.Run` (its camera, marker length, dictionary)."""
        return cls(run.camera, run.marker_length, run.aruco_dictionary, **kwargs)

    def detect(self, image):
        """ArUco detection with sub-pixel corners: ``(ids (K,) int, corners (K, 4, 2) float)``."""
        img = np.asarray(image)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.ndim != 2 or img.size == 0:
            raise ValueError(f"image must be a 2-D grayscale (or BGR) array, got shape {np.shape(image)}")
        if img.dtype != np.uint8:
            img = np.clip(img, 0, 255).astype(np.uint8)
        corners, ids, _ = self._detector.detectMarkers(img)
        if ids is None or len(ids) == 0:
            return np.zeros(0, dtype=int), np.zeros((0, 4, 2))
        corners = np.array(corners, dtype=float).reshape(-1, 4, 2)
        if self.corner_refinement == "edges":
            f = img.astype(np.float32)
            corners = np.array([refine_corners_edges(f, c, self.camera.K, self.camera.dist) for c in corners])
        return ids.reshape(-1).astype(int), corners

    def pose(self, marker_id: int, corners) -> MarkerPose:
        """Pose of one detected marker with the rejection rule applied."""
        c = np.asarray(corners, dtype=float).reshape(4, 2)
        sides = np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)
        if sides.min() < self.min_side_px:
            return MarkerPose(int(marker_id), c, None, float("nan"), False, "too small")
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            self._object_points, c.reshape(4, 1, 2), self.camera.K, self.camera.dist,
            flags=cv2.SOLVEPNP_IPPE_SQUARE)
        errs = np.asarray(errs, dtype=float).reshape(-1) if errs is not None else np.full(n, np.nan)
        best, reasons = None, []
        cos_tilt = math.cos(math.radians(self.max_tilt_deg))
        for i in np.argsort(errs):
            T_rm = se3_compose(self.camera.T_rc, se3_from_rvec_tvec(rvecs[i], tvecs[i]))
            x, y, z = T_rm[:3, 3]
            r = math.hypot(x, y)
            if not errs[i] <= self.max_reprojection_px:
                reasons.append(f"reprojection {errs[i]:.2f} px")
            elif abs(z) > self.max_height:
                reasons.append(f"height {z:+.3f} m")
            elif T_rm[2, 2] < cos_tilt:
                reasons.append(f"tilt {math.degrees(math.acos(np.clip(T_rm[2, 2], -1, 1))):.0f} deg")
            elif not self.min_range <= r <= self.max_range:
                reasons.append(f"range {r:.2f} m")
            else:
                best = (T_rm, float(errs[i]))
                break
        if best is None:
            # the reason reported is the better-fitting solution's; the other's follows after ';'
            return MarkerPose(int(marker_id), c, None, float(errs.min()) if errs.size else float("nan"),
                              False, "; ".join(reasons) or "no pose")
        return MarkerPose(int(marker_id), c, best[0], best[1], True, "")

    def process_detailed(self, image) -> list[MarkerPose]:
        ids, corners = self.detect(image)
        return [self.pose(i, c) for i, c in zip(ids, corners)]

    def process(self, image) -> list[Observation]:
        """Frame → accepted observations ``[(id, r, φ)]`` (eq. 9); duplicates of an id are all dropped."""
        out, seen, dup = [], set(), set()
        for mp in self.process_detailed(image):
            if mp.marker_id in seen:
                dup.add(mp.marker_id)
            seen.add(mp.marker_id)
            if mp.accepted:
                r, phi = range_bearing(mp.T_rm[0, 3], mp.T_rm[1, 3])
                out.append(Observation(mp.marker_id, r, phi))
        return [o for o in out if o.marker_id not in dup]


# ------------------------------------------------------------------ accuracy against ground truth
def true_observation(pose, marker_xy):
    """Noise-free ``(r, φ)`` of a marker at world ``marker_xy`` from robot pose ``(x, y, θ)``."""
    x, y, th = pose
    dx, dy = marker_xy[0] - x, marker_xy[1] - y
    c, s = math.cos(th), math.sin(th)
    return range_bearing(c * dx + s * dy, -s * dx + c * dy)


def _frame_poses(run) -> np.ndarray:
    """Ground-truth pose at each frame time (interpolated; heading unwrapped first)."""
    th = np.unwrap(run.truth_poses[:, 2])
    x = np.interp(run.frame_t, run.truth_t, run.truth_poses[:, 0])
    y = np.interp(run.frame_t, run.truth_t, run.truth_poses[:, 1])
    return np.column_stack([x, y, wrap_angle(np.interp(run.frame_t, run.truth_t, th))])


@dataclass
class ObservationErrors:
    """Per accepted detection: frame, id, true and measured ``(r, φ)``, and the errors (measured − true)."""

    frame_index: np.ndarray
    marker_id: np.ndarray
    r_true: np.ndarray
    phi_true: np.ndarray
    r: np.ndarray
    phi: np.ndarray

    @property
    def range_error(self) -> np.ndarray:
        return self.r - self.r_true

    @property
    def bearing_error(self) -> np.ndarray:
        return wrap_angle(self.phi - self.phi_true) if self.phi.size else self.phi.copy()

    def __len__(self):
        return int(self.frame_index.size)


def _frame_list(run, frames):
    return list(range(run.n_frames)) if frames is None else [int(i) for i in frames]


def observation_errors(run, front_end=None, frames=None, observations=None) -> ObservationErrors:
    """Run the front end on ``frames`` (default all) and compare every accepted observation with truth.

    ``observations`` may be given as ``{frame_index: [Observation, ...]}`` to skip the image work.
    """
    fe = front_end or MarkerFrontEnd.from_run(run)
    poses = _frame_poses(run)
    rows = []
    for i in _frame_list(run, frames):
        obs = observations[i] if observations is not None else fe.process(run.frame(i))
        for o in obs:
            if o.marker_id not in run.markers:
                continue
            rt, pt = true_observation(poses[i], run.markers[o.marker_id])
            rows.append((i, o.marker_id, rt, pt, o.r, o.phi))
    a = np.array(rows, dtype=float).reshape(-1, 6)
    return ObservationErrors(a[:, 0].astype(int), a[:, 1].astype(int), a[:, 2], a[:, 3], a[:, 4], a[:, 5])


def marker_corners_world(center_xy, yaw, marker_length) -> np.ndarray:
    """World ``(4, 3)`` corners (IPPE order) of a floor marker with centre ``center_xy`` and yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    obj = marker_object_points(marker_length)
    return np.column_stack([center_xy[0] + c * obj[:, 0] - s * obj[:, 1],
                            center_xy[1] + s * obj[:, 0] + c * obj[:, 1], np.zeros(4)])


def markers_in_view(camera: Camera, pose, markers: dict, half_extent: float, margin_px: float = 2.0):
    """Ids of markers whose whole square (centre ± ``half_extent`` in x and y, any yaw: the circumscribed
    circle's 8 points) projects inside the image with ``margin_px`` to spare, with their true ranges."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    rad = half_extent * math.sqrt(2.0)
    out = []
    for mid, (mx, my) in markers.items():
        dx, dy = mx - x, my - y
        xr, yr = c * dx + s * dy, -s * dx + c * dy
        pts = np.column_stack([xr + rad * np.cos(ang), yr + rad * np.sin(ang), np.zeros(8)])
        uv = camera.project(pts)
        if np.all(np.isfinite(uv)) and np.all(uv[:, 0] >= margin_px) and np.all(uv[:, 1] >= margin_px) \
                and np.all(uv[:, 0] <= camera.width - 1 - margin_px) and np.all(uv[:, 1] <= camera.height - 1 - margin_px):
            out.append((mid, math.hypot(xr, yr)))
    return out


def detection_report(run, front_end=None, frames=None, bins=(0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0),
                     within: float = 1.5) -> dict:
    """Detection rate against true range, for markers wholly inside the frame, and the error statistics.

    A marker counts as *wholly in frame* when the circle circumscribing its black square projects inside
    the image (so the test is independent of the marker's yaw). *Detected* means the front end returned an
    accepted observation of that id in that frame.

    Returns a dict with ``bins`` (edges, m), ``in_view`` and ``detected`` counts per bin, ``rate`` per bin,
    ``rate_within`` (all in-view markers with range ≤ ``within``), and for accepted observations with true
    range ≤ ``within`` and overall: median and 95th percentile of |range error| (m) and |bearing error| (rad),
    plus ``false_positives`` (accepted ids not in the map or not in view at all) and ``errors``
    (the :class:`ObservationErrors`).
    """
    fe = front_end or MarkerFrontEnd.from_run(run)
    poses = _frame_poses(run)
    edges = np.asarray(bins, dtype=float)
    in_view = np.zeros(edges.size - 1, dtype=int)
    detected = np.zeros(edges.size - 1, dtype=int)
    n_within = hit_within = 0
    obs_by_frame = {}
    false_pos = 0
    for i in _frame_list(run, frames):
        obs = fe.process(run.frame(i))
        obs_by_frame[i] = obs
        got = {o.marker_id for o in obs}
        false_pos += len(got - set(run.markers))
        for mid, rng in markers_in_view(fe.camera, poses[i], run.markers, 0.5 * fe.marker_length):
            b = np.searchsorted(edges, rng, side="right") - 1
            if 0 <= b < in_view.size:
                in_view[b] += 1
                detected[b] += mid in got
            if rng <= within:
                n_within += 1
                hit_within += mid in got
    err = observation_errors(run, fe, list(obs_by_frame), observations=obs_by_frame)
    near = err.r_true <= within

    def stats(mask):
        if not np.any(mask):
            return {"n": 0, "range_median": float("nan"), "range_p95": float("nan"),
                    "bearing_median": float("nan"), "bearing_p95": float("nan")}
        re, be = np.abs(err.range_error[mask]), np.abs(err.bearing_error[mask])
        return {"n": int(mask.sum()), "range_median": float(np.median(re)), "range_p95": float(np.percentile(re, 95)),
                "bearing_median": float(np.median(be)), "bearing_p95": float(np.percentile(be, 95))}

    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(in_view > 0, detected / np.maximum(in_view, 1), np.nan)
    return {"bins": edges.tolist(), "in_view": in_view.tolist(), "detected": detected.tolist(),
            "rate": rate.tolist(), "rate_within": hit_within / n_within if n_within else float("nan"),
            "within": within, "near": stats(near), "all": stats(np.ones_like(near, dtype=bool)),
            "false_positives": int(false_pos), "errors": err}


def format_report(rep: dict) -> str:
    """A short text table of :func:`detection_report`'s result."""
    lines = ["range bin [m]   in view  detected  rate"]
    e = rep["bins"]
    for k in range(len(rep["in_view"])):
        rate = rep["rate"][k]
        lines.append(f"{e[k]:.1f}-{e[k + 1]:.1f}        {rep['in_view'][k]:7d}  {rep['detected'][k]:8d}  "
                     + ("  -  " if not np.isfinite(rate) else f"{100 * rate:5.1f}%"))
    lines.append(f"wholly in frame within {rep['within']} m: {100 * rep['rate_within']:.1f}% detected")
    for key, label in (("near", f"r <= {rep['within']} m"), ("all", "all ranges")):
        s = rep[key]
        lines.append(f"{label}: n={s['n']}, |range err| median {100 * s['range_median']:.2f} cm, "
                     f"p95 {100 * s['range_p95']:.2f} cm; |bearing err| median {math.degrees(s['bearing_median']):.4f} deg, "
                     f"p95 {math.degrees(s['bearing_p95']):.4f} deg")
    lines.append(f"false positives: {rep['false_positives']}")
    return "\n".join(lines)


# ------------------------------------------------------------------ noise model fit (eq. 10)
def _fit_one(x, e):
    """Maximum likelihood of ``e ~ N(0, max(k x, s)²)``, ``x ≥ 0``: returns ``(k, s)``.

    With the data sorted by ``x`` and prefix sums of ``e²``, ``log x`` and ``e²/x²``, the exact negative
    log-likelihood of any ``(k, s)`` costs O(log n): the errors with ``x < s/k`` have ``σ = s``, the rest
    ``σ = k x``. Candidates: for every split ``j`` of the sorted data the closed-form optimum
    (``s² = mean e²`` of the first ``j``, ``k² = mean e²/x²`` of the rest); the best is polished on a
    41 × 41 grid of ±10 % and then ±1 %.
    """
    order = np.argsort(x)
    x, e2 = x[order], (e * e)[order]
    n = x.size
    xs = np.maximum(x, 1e-300)
    c_e2 = np.concatenate([[0.0], np.cumsum(e2)])
    c_q = np.concatenate([[0.0], np.cumsum(e2 / xs ** 2)])
    c_lx = np.concatenate([[0.0], np.cumsum(np.log(xs))])

    def nll(k, s):
        k, s = np.maximum(k, 1e-300), np.maximum(s, 1e-300)
        j = np.searchsorted(x, s / k, side="left")          # x[:j] < s/k: on the floor
        return (j * np.log(s) + 0.5 * c_e2[j] / s ** 2
                + (n - j) * np.log(k) + (c_lx[-1] - c_lx[j]) + 0.5 * (c_q[-1] - c_q[j]) / k ** 2)

    j = np.arange(n + 1)
    rms = math.sqrt(c_e2[-1] / n) + 1e-300
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(j > 0, np.sqrt(c_e2 / np.maximum(j, 1)), 1e-6 * rms)
        k = np.where(j < n, np.sqrt((c_q[-1] - c_q) / np.maximum(n - j, 1)), 1e-6 * rms / max(float(x[-1]), 1e-300))
    b = int(np.argmin(nll(k, s)))
    kb, sb = float(k[b]), float(s[b])
    for span in (1.1, 1.01):
        g = np.geomspace(1 / span, span, 41)
        K, S = np.meshgrid(kb * g, sb * g, indexing="ij")
        v = nll(K, S)
        i0, i1 = np.unravel_index(np.argmin(v), v.shape)
        kb, sb = float(K[i0, i1]), float(S[i0, i1])
    return kb, sb


def _fit_robust(x, e):
    x, e = np.abs(np.asarray(x, float)), np.asarray(e, float)
    keep = np.isfinite(x) & np.isfinite(e)
    x, e = x[keep], e[keep]
    if x.size < 3:
        raise ValueError(f"fit_noise_model needs at least 3 finite errors, got {x.size}")
    k, s = _fit_one(x, e)
    for _ in range(2):  # drop gross outliers (> 5σ of the current fit) and refit
        ok = np.abs(e) <= 5.0 * np.maximum(k * x, s)
        k, s = _fit_one(x[ok], e[ok])
    return k, s


def _fit_cover(x, e, edges, floor, min_count):
    """The least-inflated ``max(k x, s)`` (``s ≥ floor``) that is at least the RMS error of every bin.

    Bins of ``x`` (``edges``) with at least ``min_count`` errors; for every candidate floor (``floor`` and
    each bin's RMS above it) the smallest covering ``k`` is ``max RMS_b / mean x_b`` over the bins the
    floor does not cover; the pair with the least count-weighted ``Σ n_b log σ(x̄_b)`` wins.
    """
    rows = [(n, xm, rms) for n, xm, rms in _bins(x, e, edges) if n >= min_count]
    if not rows:
        raise ValueError(f"fit_noise_model: no bin holds {min_count} errors")
    n, xm, rms = (np.array(v, dtype=float) for v in zip(*rows))
    best = None
    for s in np.unique(np.concatenate([[floor], rms[rms > floor]])):
        over = rms > s
        k = float(np.max(rms[over] / np.maximum(xm[over], 1e-12))) if np.any(over) else 0.0
        cost = float(np.sum(n * np.log(np.maximum(k * xm, s))))
        if best is None or cost < best[0]:
            best = (cost, k, float(s))
    return best[1], best[2]


def _bins(x, e, edges):
    b = np.searchsorted(edges, x, side="right") - 1
    out = []
    for i in range(len(edges) - 1):
        m = b == i
        if np.any(m):
            out.append((int(m.sum()), float(np.mean(x[m])), float(np.sqrt(np.mean(e[m] ** 2)))))
    return out


def fit_noise_model(r, phi, range_errors, bearing_errors, floors=(0.0, 0.0), bins=None,
                    min_count: int = 20) -> dict:
    """Fit eq. 10 with floors, ``σ_r = max(k_r r, σ_r,min)``, ``σ_φ = max(k_φ |φ|, σ_φ,min)``.

    Each of the two models is fitted separately by Gaussian maximum likelihood of the errors (exact,
    through the closed-form optimum of every split of the sorted data, see :func:`_fit_one`; well under
    a second on 10⁴ errors), after two rounds of dropping errors more than 5σ from the current fit
    (robustness against the odd bad detection). Errors are **not centred**: a bias is absorbed into the
    spread, so σ covers the RMS error about zero — the safe side for a filter that assumes zero mean.

    ``floors = (σ_r, σ_φ)`` are lower limits for the fitted floors (m, rad): when the proportional term
    already covers the nearest data the likelihood cannot see the floor, so it is set from what the
    sensor can do at best (e.g. the pixel noise of the corners, see :func:`pixel_noise_floors`).

    ``bins = (r_edges, phi_edges)`` switches to a *covering* fit instead (:func:`_fit_cover`): per bin of
    ``r`` (and of ``|φ|``) the RMS error about zero, and the least-inflated model that is at least that
    RMS in every bin with ``min_count`` errors. Use it when eq. 10's straight line cannot follow the data
    (the bundled run's range error grows like r³–r⁴): maximum likelihood then under-covers the far
    ranges, whose errors are the largest, and the filter turns overconfident there.

    Returns ``dict(k_r, k_phi, sigma_r_min, sigma_phi_min)``.
    """
    r, phi = np.asarray(r, float).reshape(-1), np.asarray(phi, float).reshape(-1)
    er, ep = np.asarray(range_errors, float).reshape(-1), np.asarray(bearing_errors, float).reshape(-1)
    if not (r.size == phi.size == er.size == ep.size):
        raise ValueError("r, phi, range_errors and bearing_errors must have the same length")
    if bins is not None:
        keep = np.isfinite(r) & np.isfinite(phi) & np.isfinite(er) & np.isfinite(ep)
        r, phi, er, ep = r[keep], phi[keep], er[keep], ep[keep]
        k_r, s_r = _fit_cover(np.abs(r), er, np.asarray(bins[0], float), float(floors[0]), min_count)
        k_phi, s_phi = _fit_cover(np.abs(phi), ep, np.asarray(bins[1], float), float(floors[1]), min_count)
    else:
        k_r, s_r = _fit_robust(r, er)
        k_phi, s_phi = _fit_robust(phi, ep)
    return {"k_r": k_r, "k_phi": k_phi, "sigma_r_min": max(s_r, float(floors[0])),
            "sigma_phi_min": max(s_phi, float(floors[1]))}


def pixel_noise_floors(camera: Camera, marker_length: float, sigma_px: float = 0.05, r_min: float = 0.5):
    """Noise floors ``(σ_r,min [m], σ_φ,min [rad])`` implied by a corner noise of ``sigma_px`` pixels.

    Bearing: the marker centre moves by up to ``sigma_px`` (all four corners together), ``σ_φ = σ_px / f``.
    Range: a side of ``ℓ = f L / r`` pixels measured with ``√2 σ_px`` of noise scales the range by
    ``√2 σ_px / ℓ``, ``σ_r = r² √2 σ_px / (f L)``, taken at the nearest usable range ``r_min``.
    The edge-line corners of :func:`refine_corners_edges` have 0.04–0.06 px RMS error against the true
    projected corners within 1.5 m on the bundled frames, hence the default 0.05 px.
    """
    f = float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
    return (float(r_min ** 2 * math.sqrt(2.0) * sigma_px / (f * float(marker_length))), float(sigma_px / f))


def binned_rms(x, errors, edges):
    """Per bin of ``x`` (``edges``): count, median and RMS (about zero, bias included) of ``errors``."""
    x, errors, edges = np.asarray(x, float), np.asarray(errors, float), np.asarray(edges, float)
    b = np.searchsorted(edges, x, side="right") - 1
    rows = []
    for i in range(edges.size - 1):
        e = errors[b == i]
        rows.append((float(edges[i]), float(edges[i + 1]), int(e.size),
                     float(np.median(e)) if e.size else float("nan"),
                     float(np.sqrt(np.mean(e * e))) if e.size else float("nan")))
    return rows
