"""The camera model: intrinsics ``K``, lens distortion, the mount ``T_rc`` and projection into the image.

Frames
------
- **robot frame** ``r``: origin at the middle of the wheel axle on the floor, x forward, y left, z up.
- **camera frame** ``c``: OpenCV's optical frame, x right, y down, z along the optical axis.
  ``T_rc`` (4x4) maps camera-frame points into the robot frame.
- **marker frame** ``m``: OpenCV's ArUco convention, origin at the marker centre, x to the right of the
  printed marker, y up the printed marker, z out of the printed face (for a floor marker: up).
  ``T_cm`` (from PnP, see :mod:`ekfslam_edu.vision.aruco`) maps marker points into the camera frame, and
  ``T_rm = T_rc T_cm``; its translation ``(x, y)`` gives the range-bearing observation
  ``r = √(x²+y²)``, ``φ = atan2(y, x)`` (unnumbered in the article, between eq. 8 and eq. 10).

This module also holds the :class:`Observation` type every source of observations produces (the ArUco
front end, a recorded ``observations.csv``), so that loaders need not import the front end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from ekfslam_edu.models.geometry import se3_inverse


class Observation(NamedTuple):
    """One range-bearing observation ``(id, r, φ)`` of a marker in the robot frame."""

    marker_id: int
    r: float
    phi: float


def _numbers_only(v) -> bool:
    """True for a number or (nested) lists/tuples/arrays of numbers; False for strings, booleans, None."""
    if isinstance(v, np.ndarray):
        return v.dtype.kind in "iuf"
    if isinstance(v, (list, tuple)):
        return all(_numbers_only(x) for x in v)
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _check_K(K: np.ndarray, width: int, height: int) -> None:
    """``K`` must be a proper pinhole matrix: finite, ``fx, fy > 0``, no skew, principal point in the image."""
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"'K' must be a finite 3x3 matrix, got shape {K.shape}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0):
        raise ValueError(f"'K': the focal lengths fx = K[0][0] and fy = K[1][1] must be > 0, got {fx}, {fy}")
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"'K' must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {K.tolist()}")
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise ValueError(f"'K': the principal point ({cx}, {cy}) lies outside the {width}x{height} image")


@dataclass(frozen=True, eq=False)
class Camera:
    """Pinhole camera with OpenCV's 5-coefficient distortion, mounted on the robot at ``T_rc``.

    Attributes
    ----------
    K : (3, 3) intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels (``fx, fy > 0``,
        no skew, principal point inside the image).
    dist : (5,) ``(k1, k2, p1, p2, k3)``.
    width, height : image size in pixels.
    T_rc : (4, 4) camera frame → robot frame, a rigid transform (rotation with det +1).
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    T_rc: np.ndarray

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"{name!r} must be a positive integer (pixels), got {v!r}")
        try:
            K = np.array(self.K, dtype=float)
            dist = np.array(self.dist, dtype=float).reshape(-1)
            T = np.array(self.T_rc, dtype=float)
        except (TypeError, ValueError) as e:
            raise ValueError(f"camera K, dist and T_rc must be numeric arrays: {e}") from None
        _check_K(K, int(self.width), int(self.height))
        if dist.shape != (5,) or not np.all(np.isfinite(dist)):
            raise ValueError(f"'dist' must be 5 finite coefficients (k1, k2, p1, p2, k3), got shape {dist.shape}")
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"'T_rc' must be a finite 4x4 matrix, got shape {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValueError("'T_rc' must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
        if np.linalg.det(R) < 0:
            raise ValueError("'T_rc' has a reflection (det of its rotation is -1, must be +1)")
        for name, value in (("K", K), ("dist", dist), ("T_rc", T)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        T_cr = se3_inverse(T)
        T_cr.setflags(write=False)
        object.__setattr__(self, "_T_cr", T_cr)

    @property
    def T_cr(self) -> np.ndarray:
        """Robot frame → camera frame."""
        return self._T_cr

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "dist": self.dist.tolist(), "width": self.width,
                "height": self.height, "T_rc": self.T_rc.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        missing = [k for k in ("K", "dist", "width", "height", "T_rc") if k not in d]
        if missing:
            raise ValueError(f"camera description lacks {missing}")
        for key in ("K", "dist", "T_rc"):      # JSON numbers only: numpy would quietly read "560" or true
            if not _numbers_only(d[key]):
                raise ValueError(f"{key!r} must hold numbers only (no strings, booleans or null), got {d[key]!r}")
        return cls(K=d["K"], dist=d["dist"], width=d["width"], height=d["height"], T_rc=d["T_rc"])

    def project(self, points_robot) -> np.ndarray:
        """Pixel coordinates ``(N, 2)`` (with distortion) of ``(N, 3)`` robot-frame points.

        Points at or behind the camera's image plane (camera ``z ≤ 1 cm``) give NaN rows.
        """
        p = np.atleast_2d(np.asarray(points_robot, dtype=float))
        if p.shape[1] != 3:
            raise ValueError(f"points_robot must be (N, 3), got {p.shape}")
        T = self._T_cr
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


def marker_corners_world(center_xy, yaw, marker_length) -> np.ndarray:
    """World ``(4, 3)`` corners (IPPE order) of a floor marker with centre ``center_xy`` and yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    obj = marker_object_points(marker_length)
    return np.column_stack([center_xy[0] + c * obj[:, 0] - s * obj[:, 1],
                            center_xy[1] + s * obj[:, 0] + c * obj[:, 1], np.zeros(4)])


def markers_in_view(camera: Camera, pose, markers: dict, half_extent: float, margin_px: float = 2.0):
    """Ids of markers whose whole square (centre ± ``half_extent`` in x and y, any yaw: the circumscribed
    circle's 8 points) projects inside the image with ``margin_px`` to spare, with their true ranges.

    Returns ``[(marker_id, range_m), ...]``; ``pose`` is the robot's ``(x, y, θ)`` in the world frame.
    """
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


def markers_in_view_batch(camera: Camera, poses: np.ndarray, markers: dict, half_extent: float,
                          margin_px: float = 2.0) -> list[list[tuple[int, float]]]:
    """:func:`markers_in_view` for every pose of ``poses (F, 3)`` at once.

    The same test and the same arithmetic, element by element (the robot-frame offsets and the ranges on
    floats as there), but one ``camera.project`` call for the 8 circle points of every marker in every
    frame instead of one per marker and frame. Returns one ``[(marker_id, range_m), ...]`` per pose.
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if not markers or not len(poses):
        return [[] for _ in poses]
    ids = list(markers)
    m = np.array([markers[k] for k in ids], dtype=float).reshape(-1, 2)
    cs = np.array([(math.cos(th), math.sin(th)) for th in poses[:, 2].tolist()])
    c, s = cs[:, :1], cs[:, 1:]
    dx, dy = m[:, 0] - poses[:, :1], m[:, 1] - poses[:, 1:2]                       # (F, K)
    xr, yr = c * dx + s * dy, -s * dx + c * dy
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    rad = half_extent * math.sqrt(2.0)
    pts = np.zeros(xr.shape + (8, 3))
    pts[..., 0] = xr[..., None] + rad * np.cos(ang)
    pts[..., 1] = yr[..., None] + rad * np.sin(ang)
    uv = camera.project(pts.reshape(-1, 3)).reshape(xr.shape + (8, 2))
    with np.errstate(invalid="ignore"):                                          # NaN rows: behind the camera
        inside = (np.isfinite(uv).all(axis=(-1, -2)) & (uv[..., 0] >= margin_px).all(axis=-1)
                  & (uv[..., 1] >= margin_px).all(axis=-1) & (uv[..., 0] <= camera.width - 1 - margin_px).all(axis=-1)
                  & (uv[..., 1] <= camera.height - 1 - margin_px).all(axis=-1))
    xr_l, yr_l = xr.tolist(), yr.tolist()
    return [[(ids[k], math.hypot(xr_l[f][k], yr_l[f][k])) for k in np.flatnonzero(row)]
            for f, row in enumerate(inside)]
