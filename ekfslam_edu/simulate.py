"""The simulator that recorded the bundled run ``data/room`` (seed 0, default options).

A differential-drive robot drives laps of a smooth rounded-rectangle loop (a superellipse,
``|x/a|⁴ + |y/b|⁴ = 1``) through a 6 m × 5 m room whose floor carries ArUco markers. It records

- wheel encoders (cumulative integer ticks) at 50 Hz — the true wheel radii differ slightly from the
  nominal ones and the wheels slip by a slowly varying random fraction of their displacement, so dead
  reckoning with the nominal metres-per-tick drifts the way a real robot's does;
- the ground-truth pose at every encoder sample;
- camera frames at 10 Hz (every 5th encoder sample), rendered physically: every image pixel's ray
  (through the lens distortion) is intersected with the floor plane and the floor texture — albedo with
  the printed markers, lit unevenly — is sampled there with a mip-map (no aliasing far away), at 2×
  supersampling; then motion blur along the image motion during the exposure, lens blur, vignetting,
  exposure jitter, Gaussian sensor noise and JPEG compression.

All randomness comes from one ``np.random.default_rng(seed)``, consumed in a fixed order, so
``python -m ekfslam_edu simulate --seed 0 --out DIR`` rewrites the bundled run byte for byte (on the
same OpenCV/libjpeg build).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from ekfslam_edu import aruco, atomic, noise_fit
from ekfslam_edu._cli import Parser, int_range, positive_float, run_command
from ekfslam_edu.camera import Camera, markers_in_view, mount_transform


# ------------------------------------------------------------------ configuration
@dataclass
class SimConfig:
    """Every constant of the simulated world (defaults = the bundled run)."""

    duration: float = 150.0            # s
    encoder_rate: float = 50.0         # Hz
    camera_every: int = 5              # a frame every 5th encoder sample → 10 Hz
    # room and markers
    room: tuple = (6.0, 5.0)           # m, the room spans [0, 6] x [0, 5]
    n_markers: int = 24
    marker_length: float = 0.15        # m, side of the black square
    paper_margin: float = 0.025        # m of white paper around the black square
    dictionary: str = "DICT_4X4_50"
    min_marker_spacing: float = 0.55   # m between marker centres
    min_path_clearance: float = 0.30   # m from the path centre line (the robot never drives over one)
    # path: superellipse centre, half-axes, exponent; speeds
    path_center: tuple = (3.0, 2.5)
    path_half_axes: tuple = (2.2, 1.6)
    path_exponent: float = 4.0
    v_max: float = 0.28                # m/s on straights
    curvature_slowdown: float = 0.6    # v = v_max / (1 + c |κ|)
    ramp: float = 2.0                  # s of acceleration at the start and braking at the end
    # robot
    wheelbase: float = 0.30            # m (nominal = true)
    wheel_radius: float = 0.035        # m, nominal
    ticks_per_rev: int = 1024
    radius_error: tuple = (0.0022, 0.0004)   # true radius = nominal * (1 + e), (left, right)
    slip_sigma: float = 0.008          # stationary std of the slowly varying slip fraction
    slip_tau: float = 1.5              # s, correlation time of the slip
    slip_white: float = 0.01           # white slip fraction per sample
    # camera
    width: int = 640
    height: int = 480
    focal: float = 560.0
    dist: tuple = (-0.06, 0.012, 0.0004, -0.0003, 0.0)
    cam_height: float = 0.55           # m above the floor
    cam_pitch_deg: float = 32.0        # down from horizontal
    cam_forward: float = 0.10          # m ahead of the wheel axle
    exposure: float = 0.012            # s, for motion blur
    lens_blur_sigma: float = 0.55      # px
    noise_sigma: float = 2.2           # DN, Gaussian sensor noise
    vignetting: float = 0.35           # brightness loss at the image corners
    jpeg_quality: int = 60
    # floor texture
    texture_res: float = 0.002         # m per texture pixel
    texture_margin: float = 2.5        # m of floor around the room
    supersample: int = 2
    # filter noise the bundled run recommends for its odometry (see data/README.md)
    odometry_k: float = 0.04
    # the robot's top wheel speed, stated in robot.json: the loader rejects encoder increments beyond it
    max_wheel_speed: float = 1.0       # m/s (the path drives at most v_max = 0.28 m/s plus the turn)

    @property
    def metres_per_tick(self) -> float:
        return 2.0 * math.pi * self.wheel_radius / self.ticks_per_rev


#: Bins of the noise fit for robot.json (range [m], |bearing| [rad]): see noise_fit.fit_noise_model.
NOISE_FIT_BINS = (np.arange(0.0, 3.01, 0.25), np.arange(0.0, 1.01, 0.1))


def make_camera(cfg: SimConfig) -> Camera:
    f = cfg.focal
    K = np.array([[f, 0.0, (cfg.width - 1) / 2.0 + 3.2], [0.0, f * 1.002, (cfg.height - 1) / 2.0 - 2.1], [0, 0, 1.0]])
    T_rc = mount_transform(cfg.cam_height, math.radians(cfg.cam_pitch_deg), cfg.cam_forward)
    return Camera(K=K, dist=np.array(cfg.dist), width=cfg.width, height=cfg.height, T_rc=T_rc)


# ------------------------------------------------------------------ path and trajectory
def path_polyline(cfg: SimConfig, n: int = 20000):
    """One lap of the loop as a dense polyline: points (n, 2), arc length (n,), heading (n,), curvature (n,)."""
    s = np.linspace(-np.pi / 2, 3 * np.pi / 2, n, endpoint=False)
    p = 2.0 / cfg.path_exponent
    c, si = np.cos(s), np.sin(s)
    x = cfg.path_center[0] + cfg.path_half_axes[0] * np.sign(c) * np.abs(c) ** p
    y = cfg.path_center[1] + cfg.path_half_axes[1] * np.sign(si) * np.abs(si) ** p
    pts = np.column_stack([x, y])
    seg = np.diff(np.vstack([pts, pts[:1]]), axis=0)
    ds = np.hypot(seg[:, 0], seg[:, 1])
    arc = np.concatenate([[0.0], np.cumsum(ds)[:-1]])
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    # curvature from the heading change over ±25 mm (smooth, avoids the parametrisation's kinks in speed)
    length = float(ds.sum())
    dth = np.gradient(heading, arc)
    w = max(3, int(0.05 / (length / n)))
    kernel = np.ones(w) / w
    kappa = np.convolve(np.concatenate([dth[-w:], dth, dth[:w]]), kernel, mode="same")[w:-w]
    return pts, arc, heading, kappa, length


def trajectory(cfg: SimConfig):
    """Ground truth at the encoder rate: ``t (N,)``, ``poses (N, 3)``, speed ``v``, turn rate ``ω``."""
    pts, arc, heading, kappa, length = path_polyline(cfg)
    dt = 1.0 / cfg.encoder_rate
    n = int(round(cfg.duration * cfg.encoder_rate)) + 1
    t = np.arange(n) * dt
    # smooth the curvature-dependent speed profile along the path (≈ 0.4 m window)
    vpath = cfg.v_max / (1.0 + cfg.curvature_slowdown * np.abs(kappa))
    w = max(3, int(0.4 / (length / arc.size)))
    vpath = np.convolve(np.concatenate([vpath[-w:], vpath, vpath[:w]]), np.ones(w) / w, mode="same")[w:-w]
    s = np.zeros(n)
    for i in range(1, n):
        tt = t[i - 1]
        ramp = min(1.0, tt / cfg.ramp, max(0.0, (cfg.duration - tt) / cfg.ramp))
        ramp = 0.5 - 0.5 * math.cos(math.pi * ramp)
        v = np.interp(s[i - 1] % length, arc, vpath, period=length)
        s[i] = s[i - 1] + ramp * v * dt
    u = s % length
    x = np.interp(u, arc, pts[:, 0], period=length)
    y = np.interp(u, arc, pts[:, 1], period=length)
    th = np.interp(u, arc, heading) + np.floor(s / length) * (2 * np.pi)
    poses = np.column_stack([x, y, th])
    v = np.gradient(s, t)
    omega = np.gradient(th, t)
    return t, poses, v, omega, s


def wheel_ground_displacements(poses, wheelbase):
    """Per-step left/right wheel ground displacements of the true motion (chord + heading change)."""
    d = np.diff(poses, axis=0)
    mid = poses[:-1, 2] + 0.5 * d[:, 2]
    ds = d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid)
    dth = d[:, 2]
    return ds - 0.5 * wheelbase * dth, ds + 0.5 * wheelbase * dth


def encoder_ticks(cfg: SimConfig, poses, rng):
    """Cumulative integer ticks of both wheels: true radii off nominal and random slip."""
    gl, gr = wheel_ground_displacements(poses, cfg.wheelbase)
    dt = 1.0 / cfg.encoder_rate
    a = math.exp(-dt / cfg.slip_tau)
    out = []
    for g, e in ((gl, cfg.radius_error[0]), (gr, cfg.radius_error[1])):
        drive = rng.standard_normal(g.size)
        white = rng.standard_normal(g.size)
        slip = np.empty(g.size)
        state = cfg.slip_sigma * rng.standard_normal()
        for i in range(g.size):
            state = a * state + math.sqrt(1 - a * a) * cfg.slip_sigma * drive[i]
            slip[i] = state
        turns = g * (1.0 + slip + cfg.slip_white * white) / (2 * math.pi * cfg.wheel_radius * (1.0 + e))
        cum = np.concatenate([[0.0], np.cumsum(turns)]) * cfg.ticks_per_rev
        out.append(np.floor(cum + rng.uniform()).astype(np.int64))   # random initial encoder phase
    out[0] -= out[0][0]
    out[1] -= out[1][0]
    return out[0], out[1]


# ------------------------------------------------------------------ markers
def place_markers(cfg: SimConfig, camera: Camera, rng):
    """Seeded marker positions and yaws: spacing, clearance from the path, and seen from the path.

    A candidate is kept if, among poses every 5 cm along one lap, at least 8 see it wholly in frame
    within 1.6 m (so every marker is observable several times per lap).
    """
    pts, arc, heading, _, length = path_polyline(cfg, 4000)
    step = max(1, int(0.05 / (length / arc.size)))
    lap = np.column_stack([pts[::step], heading[::step]])
    half = 0.5 * cfg.marker_length
    ids, xy, yaw = [], [], []
    W, H = cfg.room
    tries = 0
    while len(ids) < cfg.n_markers:
        tries += 1
        if tries > 20000:
            raise RuntimeError("could not place the markers; relax the spacing or the visibility rule")
        p = np.array([rng.uniform(0.3, W - 0.3), rng.uniform(0.3, H - 0.3)])
        a = float(rng.uniform(-np.pi, np.pi))
        if np.min(np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1])) < cfg.min_path_clearance:
            continue
        if xy and np.min(np.hypot(*(np.array(xy) - p).T)) < cfg.min_marker_spacing:
            continue
        seen = sum(1 for pose in lap
                   if any(r <= 1.6 for _, r in markers_in_view(camera, pose, {0: p}, half, margin_px=4)))
        if seen < 8:
            continue
        ids.append(len(ids))
        xy.append(p)
        yaw.append(a)
    return {i: xy[k] for k, i in enumerate(ids)}, {i: yaw[k] for k, i in enumerate(ids)}


def marker_bits(dictionary: str, marker_id: int) -> np.ndarray:
    """(6, 6) array of 0/1 cells (black border included) of a 4x4 ArUco marker."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = d.markerSize + 2
    img = cv2.aruco.generateImageMarker(d, int(marker_id), cells * 10, borderBits=1)
    return (img[5::10, 5::10] > 127).astype(np.float32)


# ------------------------------------------------------------------ floor texture
def _smooth_noise(rng, shape, cell_px, amplitude):
    """Band-limited noise: random values on a coarse grid, cubic-upsampled to ``shape``."""
    h, w = shape
    gh, gw = max(2, int(h / cell_px) + 3), max(2, int(w / cell_px) + 3)
    g = rng.standard_normal((gh, gw)).astype(np.float32)
    up = cv2.resize(g, (int(gw * cell_px), int(gh * cell_px)), interpolation=cv2.INTER_CUBIC)
    return amplitude * up[:h, :w]


@dataclass
class Floor:
    """The floor as seen by light: radiance (albedo × illumination) on a grid, with its mip-map."""

    x0: float
    y0: float
    res: float
    levels: list = field(repr=False)     # float32 images, level 0 at ``res``, each next half size

    def texture_coords(self, X, Y):
        return (X - self.x0) / self.res - 0.5, (Y - self.y0) / self.res - 0.5


def make_floor(cfg: SimConfig, markers, yaws, rng, bounds=None) -> Floor:
    """Floor radiance over ``bounds = (x0, y0, x1, y1)`` (default: the room plus a margin)."""
    if bounds is None:
        m = cfg.texture_margin
        bounds = (-m, -m, cfg.room[0] + m, cfg.room[1] + m)
    x0, y0, x1, y1 = bounds
    res = cfg.texture_res
    w, h = int(math.ceil((x1 - x0) / res)), int(math.ceil((y1 - y0) / res))
    # albedo: smooth, low-contrast concrete-like pattern at three scales plus a faint fine grain
    alb = np.full((h, w), 0.52, np.float32)
    alb += _smooth_noise(rng, (h, w), 0.8 / res, 0.05)
    alb += _smooth_noise(rng, (h, w), 0.15 / res, 0.03)
    alb += _smooth_noise(rng, (h, w), 0.02 / res, 0.015)
    # printed markers: white paper square with the black-and-white cell pattern, area-antialiased
    L, pm = cfg.marker_length, cfg.paper_margin
    ss = 4
    for mid, (mx, my) in markers.items():
        bits = marker_bits(cfg.dictionary, mid)
        n = bits.shape[0]
        c, s = math.cos(yaws[mid]), math.sin(yaws[mid])
        half_paper = 0.5 * L + pm
        ext = half_paper * math.sqrt(2) + 2 * res
        i0, i1 = int((my - ext - y0) / res), int(math.ceil((my + ext - y0) / res))
        j0, j1 = int((mx - ext - x0) / res), int(math.ceil((mx + ext - x0) / res))
        sub = (np.arange(ss) + 0.5) / ss
        Y = y0 + (np.arange(i0, i1)[:, None] + sub[None, :]).reshape(-1) * res
        X = x0 + (np.arange(j0, j1)[:, None] + sub[None, :]).reshape(-1) * res
        XX, YY = np.meshgrid(X - mx, Y - my)
        u = c * XX + s * YY          # marker x
        v = -s * XX + c * YY         # marker y (up the printed image)
        paper = (np.abs(u) <= half_paper) & (np.abs(v) <= half_paper)
        col = np.floor((u + 0.5 * L) / L * n).astype(int)
        row = np.floor((0.5 * L - v) / L * n).astype(int)
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        val = np.where(paper, 0.86, -1.0).astype(np.float32)
        val[inside] = np.where(bits[row[inside], col[inside]] > 0, 0.86, 0.05)
        block = val.reshape(i1 - i0, ss, j1 - j0, ss)
        cover = paper.reshape(i1 - i0, ss, j1 - j0, ss).mean(axis=(1, 3)).astype(np.float32)
        mean_val = np.where(block >= 0, block, 0).sum(axis=(1, 3)) / np.maximum(cover * ss * ss, 1)
        region = alb[i0:i1, j0:j1]
        region[...] = (1 - cover) * region + cover * mean_val
    # illumination: two ceiling lamps, a window-side gradient and slow variation
    ys, xs = np.mgrid[0:h:16, 0:w:16].astype(np.float32)
    X, Y = x0 + xs * res, y0 + ys * res
    light = 0.62 + 0.06 * (X / cfg.room[0])
    for lx, ly, p in ((1.6, 1.4, 0.32), (4.4, 3.6, 0.28)):
        light += p * np.exp(-((X - lx) ** 2 + (Y - ly) ** 2) / (2 * 1.6 ** 2))
    light = cv2.resize(light, (w, h), interpolation=cv2.INTER_LINEAR)
    light += _smooth_noise(rng, (h, w), 1.5 / res, 0.03)
    rad = alb * light
    levels = [rad]
    while min(levels[-1].shape) > 64 and len(levels) < 7:
        levels.append(cv2.pyrDown(levels[-1]))
    return Floor(x0, y0, res, levels)


# ------------------------------------------------------------------ renderer
class Renderer:
    """Renders the camera image at a robot pose by ray-casting every (supersampled) pixel onto the floor."""

    def __init__(self, cfg: SimConfig, camera: Camera, floor: Floor):
        self.cfg, self.camera, self.floor = cfg, camera, floor
        ss = cfg.supersample
        W, H = camera.width, camera.height
        u = (np.arange(W * ss) + 0.5) / ss - 0.5
        v = (np.arange(H * ss) + 0.5) / ss - 0.5
        uu, vv = np.meshgrid(u, v)
        pts = np.column_stack([uu.ravel(), vv.ravel()]).reshape(-1, 1, 2)
        # undistort every (distorted) pixel to its normalised ray, iterating to convergence
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        und = cv2.undistortPoints(pts, camera.K, camera.dist, None, None, None, crit)
        self._shape = (H * ss, W * ss)
        self._rays_flat = und.astype(np.float32).reshape(-1, 1, 2)
        self._coarse_step = step = 8
        self._rays_coarse = und.reshape(H * ss, W * ss, 2)[step // 2::step, step // 2::step].astype(np.float32)
        self._coarse_shape = self._rays_coarse.shape[:2]
        self._rays_coarse = self._rays_coarse.reshape(-1, 1, 2)
        und2 = und.reshape(H * ss, W * ss, 2)
        self._corner_rays = np.array([und2[0, 0], und2[0, -1], und2[-1, 0], und2[-1, -1]], dtype=float)
        rr = ((uu - camera.K[0, 2]) ** 2 + (vv - camera.K[1, 2]) ** 2) / (0.25 * (W * W + H * H))
        self._vignette = cv2.resize((1.0 - cfg.vignetting * rr).astype(np.float32), (W, H),
                                    interpolation=cv2.INTER_AREA)

    def _camera_in_world(self, pose):
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        T_wr = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        return T_wr @ self.camera.T_rc

    def _ray_to_texture(self, pose) -> np.ndarray:
        """3x3 homography from a normalised camera ray ``(x, y, 1)`` to floor texture pixel coordinates."""
        T = self._camera_in_world(pose)
        R, t = T[:3, :3], T[:3, 3]
        Rt = R.T
        H_floor_to_ray = np.column_stack([Rt[:, 0], Rt[:, 1], -Rt @ t])
        f = self.floor
        A = np.array([[1 / f.res, 0, -f.x0 / f.res - 0.5], [0, 1 / f.res, -f.y0 / f.res - 0.5], [0, 0, 1.0]])
        return A @ np.linalg.inv(H_floor_to_ray)

    def radiance(self, pose) -> np.ndarray:
        """Noise-free supersampled radiance image (float32) at ``pose``.

        The floor is a plane, so undistorted ray → floor point is a homography; the mip level of each
        pixel is the log2 of its footprint on the floor (geometric mean of the two axes, in texture
        pixels), computed on an 8x coarser grid and interpolated; levels are blended linearly.
        """
        M = self._ray_to_texture(pose)
        # rays hitting the floor behind the camera (above the horizon) would map with w < 0: the
        # mount and field of view guarantee every pixel looks down, check it once per frame
        w = M[2] @ np.stack([self._corner_rays[:, 0], self._corner_rays[:, 1], np.ones(4)])
        if not (np.all(w > 0) or np.all(w < 0)):
            raise ValueError("the camera sees the horizon: pitch it further down")
        fxy = cv2.perspectiveTransform(self._rays_flat, M).reshape(self._shape + (2,))
        fx, fy = fxy[..., 0], fxy[..., 1]
        c = cv2.perspectiveTransform(self._rays_coarse, M).reshape(self._coarse_shape + (2,))
        step = self._coarse_step
        gx = np.hypot(*np.gradient(c, axis=1).transpose(2, 0, 1)) / step
        gy = np.hypot(*np.gradient(c, axis=0).transpose(2, 0, 1)) / step
        nlev = len(self.floor.levels)
        level_c = np.clip(np.log2(np.maximum(np.sqrt(gx * gy) * 1.2, 1e-6)), 0, nlev - 1).astype(np.float32)
        level = cv2.resize(level_c, (self._shape[1], self._shape[0]), interpolation=cv2.INTER_LINEAR)
        out = np.zeros(self._shape, np.float32)
        for l in range(nlev):
            wc = np.clip(1.0 - np.abs(level_c - l), 0, 1)
            rows_c = np.nonzero(wc.max(axis=1) > 0)[0]
            if rows_c.size == 0:
                continue
            r0 = max(0, (rows_c[0] - 1) * step)
            r1 = min(self._shape[0], (rows_c[-1] + 2) * step)
            w = np.clip(1.0 - np.abs(level[r0:r1] - l), 0, 1)
            scale = np.float32(2.0 ** -l)   # cv2.pyrDown centres level-l pixel k on level-0 pixel k·2^l
            mx = fx[r0:r1] * scale
            my = fy[r0:r1] * scale
            img = cv2.remap(self.floor.levels[l], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            out[r0:r1] += w * img
        return out

    def _blur_kernel(self, pose, v, omega):
        """Line kernel of the image motion at the image centre during the exposure."""
        cam = self.camera
        centre = np.array([[cam.K[0, 2], cam.K[1, 2] + 0.15 * cam.height]])
        ray = cv2.undistortPoints(centre.reshape(1, 1, 2), cam.K, cam.dist).reshape(2)
        T0 = self._camera_in_world(pose)
        d = T0[:3, :3] @ np.array([ray[0], ray[1], 1.0])
        P = T0[:3, 3] + (-T0[2, 3] / d[2]) * d
        T = self.cfg.exposure
        x, y, th = pose
        pose1 = (x + v * T * math.cos(th), y + v * T * math.sin(th), th + omega * T)
        T1 = self._camera_in_world(pose1)
        pc = np.linalg.inv(T1) @ np.append(P, 1.0)
        uv1, _ = cv2.projectPoints(pc[:3].reshape(1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
        dx, dy = (uv1.reshape(2) - centre.reshape(2))
        length = math.hypot(dx, dy)
        if length < 0.3:
            return None
        n = int(math.ceil(length)) | 1
        size = n + 2
        k = np.zeros((size, size), np.float32)
        for a in np.linspace(-0.5, 0.5, 4 * n + 1):
            px, py = size / 2 - 0.5 + a * dx, size / 2 - 0.5 + a * dy
            i, j = int(math.floor(py)), int(math.floor(px))
            fy_, fx_ = py - i, px - j
            k[i, j] += (1 - fx_) * (1 - fy_)
            k[i, j + 1] += fx_ * (1 - fy_)
            k[i + 1, j] += (1 - fx_) * fy_
            k[i + 1, j + 1] += fx_ * fy_
        return k / k.sum()

    def render(self, pose, v=0.0, omega=0.0, rng=None, gain=1.0) -> np.ndarray:
        """The 8-bit grayscale camera image (before JPEG) at ``pose`` moving with ``v`` m/s, ``ω`` rad/s."""
        cam = self.cfg
        img = self.radiance(pose)
        img = cv2.resize(img, (self.camera.width, self.camera.height), interpolation=cv2.INTER_AREA)
        k = self._blur_kernel(pose, v, omega)
        if k is not None:
            img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT)
        if cam.lens_blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), cam.lens_blur_sigma)
        img = img * (255.0 * gain) * self._vignette
        if rng is not None and cam.noise_sigma > 0:
            img = img + rng.standard_normal(img.shape).astype(np.float32) * cam.noise_sigma
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------ writing a run
def _check_config(cfg: SimConfig) -> None:
    """The options a command line can set, checked before any work (ValueError naming the option)."""
    if not (isinstance(cfg.duration, (int, float)) and math.isfinite(cfg.duration) and cfg.duration > cfg.ramp):
        raise ValueError(f"--duration: must be finite and > {cfg.ramp:g} s (the start ramp), "
                         f"got {cfg.duration}")
    if isinstance(cfg.jpeg_quality, bool) or not isinstance(cfg.jpeg_quality, (int, np.integer)) \
            or not 1 <= cfg.jpeg_quality <= 100:
        raise ValueError(f"--jpeg-quality: must be an integer in 1..100, got {cfg.jpeg_quality}")


def _noise_fit(frame_poses, markers, obs_by_frame, camera: Camera, marker_length: float) -> dict:
    """robot.json's measurement noise: eq. 10 with floors fitted to the front end's errors against truth."""
    err = noise_fit.errors_against_truth(frame_poses, markers, obs_by_frame)
    if len(err) < 10:
        return {"k_r": 0.02, "k_phi": 0.02, "sigma_r_min": 0.01, "sigma_phi_min": 0.01}
    # eq. 10 covering the RMS error (bias included) of every 0.25 m range bin and 0.1 rad bearing bin, with
    # floors from the corners' pixel noise (see data/README.md)
    fit = noise_fit.fit_noise_model(err.r_true, err.phi_true, err.range_error, err.bearing_error,
                                    floors=noise_fit.pixel_noise_floors(camera, marker_length),
                                    bins=NOISE_FIT_BINS, min_count=min(20, max(1, len(err) // 20)))
    return {key: float(f"{val:.4g}") for key, val in fit.items()}


def simulate_run(out, seed: int = 0, cfg: SimConfig | None = None, observations: bool = True,
                 progress: bool = False, force: bool = False) -> Path:
    """Simulate a run and write it into directory ``out``; returns its path.

    Files: encoders.csv, ground_truth.csv, frames.csv, frames/NNNNNN.jpg, camera.json, markers.csv,
    robot.json, observations.csv, sim.json. With ``observations`` the front end runs on every frame as it
    is written (decoded from the JPEG bytes, exactly what :func:`ekfslam_edu.datasets.load_run` will read)
    and the measurement noise in robot.json is fitted to its errors; without, observations.csv holds only
    its header and robot.json a generic noise, so the run still loads (``run`` then needs the frames).

    The run is written into a temporary sibling folder and renamed to ``out`` only when complete: an error
    or Ctrl-C leaves any previous ``out`` as it was. An existing non-empty ``out`` is refused unless
    ``force``, and is then replaced whole.
    """
    cfg = cfg or SimConfig()
    _check_config(cfg)
    out = Path(out)
    with atomic.replace_directory(out, force=force) as tmp:
        _write_run(tmp, seed, cfg, observations, progress)
    return out


def _write_run(out: Path, seed: int, cfg: SimConfig, observations: bool, progress: bool) -> None:
    rng = np.random.default_rng(seed)
    (out / "frames").mkdir()
    camera = make_camera(cfg)
    markers, yaws = place_markers(cfg, camera, rng)
    t, poses, v, omega, _ = trajectory(cfg)
    ticks_l, ticks_r = encoder_ticks(cfg, poses, rng)
    floor = make_floor(cfg, markers, yaws, rng)
    renderer = Renderer(cfg, camera, floor)

    th = (poses[:, 2] + np.pi) % (2 * np.pi) - np.pi
    (out / "encoders.csv").write_text("t,ticks_l,ticks_r\n" + "".join(
        f"{ti:.3f},{a},{b}\n" for ti, a, b in zip(t, ticks_l, ticks_r, strict=True)))
    (out / "ground_truth.csv").write_text("t,x,y,theta\n" + "".join(
        f"{ti:.3f},{x:.6f},{y:.6f},{a:.6f}\n" for ti, (x, y), a in zip(t, poses[:, :2], th, strict=True)))
    (out / "markers.csv").write_text("id,x,y,yaw\n" + "".join(
        f"{mid},{markers[mid][0]:.6f},{markers[mid][1]:.6f},{yaws[mid]:.6f}\n" for mid in sorted(markers)))
    cam = camera.to_dict()
    cam.update({"dictionary": cfg.dictionary, "marker_length": cfg.marker_length})
    (out / "camera.json").write_text(json.dumps(cam, indent=2) + "\n")

    fe = aruco.MarkerFrontEnd(camera, cfg.marker_length, cfg.dictionary) if observations else None
    frame_idx = np.arange(0, t.size, cfg.camera_every)
    frame_rows, obs_rows, obs_by_frame = [], [], {}
    for k, i in enumerate(tqdm(frame_idx, desc="render" + (" + detect" if fe else ""), disable=not progress,
                               unit="frame")):
        gain = 1.0 + 0.03 * rng.standard_normal()
        img = renderer.render(poses[i], v[i], omega[i], rng=rng, gain=gain)
        name = f"frames/{k:06d}.jpg"
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(cfg.jpeg_quality)])
        if not ok:
            raise OSError(f"could not encode {out / name}")
        (out / name).write_bytes(buf.tobytes())
        frame_rows.append(f"{k},{t[i]:.3f},{name}\n")
        if fe is not None:
            obs = fe.process(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE))
            obs_by_frame[k] = obs
            obs_rows += [f"{k},{t[i]:.3f},{o.marker_id},{o.r:.6f},{o.phi:.6f}\n" for o in obs]
    (out / "frames.csv").write_text("index,t,file\n" + "".join(frame_rows))
    (out / "observations.csv").write_text("frame_index,t,id,r,phi\n" + "".join(obs_rows))

    noise = {"k": cfg.odometry_k}
    if fe is not None:
        # the truth as written (the files' rounding), so the fit is the one a reader of the run would get
        written = lambda a, digits: np.array([float(f"{x:.{digits}f}") for x in np.ravel(a)]).reshape(np.shape(a))  # noqa: E731
        frame_poses = np.column_stack([written(poses[frame_idx, :2], 6), written(th[frame_idx], 6)])
        true_map = {mid: written(markers[mid], 6) for mid in markers}
        noise.update(_noise_fit(frame_poses, true_map, obs_by_frame, camera, cfg.marker_length))
    else:
        noise.update({"k_r": 0.02, "k_phi": 0.02, "sigma_r_min": 0.01, "sigma_phi_min": 0.01})
    robot = {"wheelbase": cfg.wheelbase, "metres_per_tick_l": cfg.metres_per_tick,
             "metres_per_tick_r": cfg.metres_per_tick, "ticks_per_rev": cfg.ticks_per_rev,
             "wheel_radius_nominal": cfg.wheel_radius, "encoder_rate_hz": cfg.encoder_rate,
             "camera_rate_hz": cfg.encoder_rate / cfg.camera_every,
             "max_wheel_speed": cfg.max_wheel_speed, "noise": noise}
    (out / "robot.json").write_text(json.dumps(robot, indent=2) + "\n")
    sim = {"seed": int(seed), "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
           "opencv": cv2.__version__, "numpy": np.__version__}
    (out / "sim.json").write_text(json.dumps(sim, indent=2) + "\n")


def cli(argv=None) -> int:
    """``python -m ekfslam_edu simulate``: every failure is one ``error: ...`` line and exit status 2."""
    return run_command(_main, argv)


def _main(argv) -> int:
    p = Parser(prog="python -m ekfslam_edu simulate",
                                description="Simulate a run (the bundled data/room is --seed 0 with the defaults).")
    p.add_argument("--seed", type=int, default=0, help="seed of np.random.default_rng (default 0)")
    p.add_argument("--out", required=True,
                   help="output directory (written whole, atomically; an existing non-empty one needs --force)")
    p.add_argument("--force", action="store_true", help="replace an existing non-empty --out as a whole")
    p.add_argument("--duration", type=positive_float, default=SimConfig.duration,
                   help="seconds of driving, > 2 (default 150)")
    p.add_argument("--jpeg-quality", type=int_range(1, 100), default=SimConfig.jpeg_quality, help="1..100 (default 60)")
    p.add_argument("--no-observations", action="store_true",
                   help="skip running the vision front end (observations.csv holds only its header; generic noise)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    cfg = SimConfig(duration=a.duration, jpeg_quality=a.jpeg_quality)
    t0 = time.perf_counter()
    out = simulate_run(a.out, a.seed, cfg, observations=not a.no_observations, progress=not a.no_progress,
                       force=a.force)
    print(f"wrote {out} in {time.perf_counter() - t0:.1f} s")
    return 0
