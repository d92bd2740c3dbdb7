"""``python -m ekfslam_edu simulate``: record a run of the simulated world the way a user would.

:func:`simulate_run` writes a run folder (encoders.csv, ground_truth.csv, frames.csv, frames/NNNNNN.jpg,
camera.json, markers.csv, robot.json, observations.csv, sim.json) from the world of
:mod:`ekfslam_edu.datasets.simulate`: camera frames at 10 Hz rendered physically by
:mod:`ekfslam_edu.vision.render` and JPEG-compressed, exposed ``camera_latency`` (± ``camera_jitter``)
before the encoder sample they are stamped with, a marker now and then misread as another id. The files
hold only what a real user would know (the truth is in ``sim.json``): ``camera.json`` comes from
calibrating rendered ChArUco views of the true camera (:func:`calibrate_camera`) with the ruler-measured
mount, and robot.json's noise is fitted to the front end's errors (:mod:`ekfslam_edu.evaluation.noise_fit`).
It sits in the runs layer because recording uses the front end and the noise fits below it.

All randomness comes from one ``np.random.default_rng(seed)``, consumed in a fixed order, so
``python -m ekfslam_edu simulate --seed 0 --out DIR`` rewrites the bundled run byte for byte (on the
same OpenCV/libjpeg build).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike
from tqdm.auto import tqdm

from ekfslam_edu.datasets.simulate import (SimConfig, encoder_ticks, fit_odometry_k, make_camera, nominal_mount,
                                           place_markers, trajectory)
from ekfslam_edu.evaluation import noise_fit
from ekfslam_edu.util import atomic
from ekfslam_edu.util.cli import Parser, int_range, positive_float, run_command
from ekfslam_edu.vision import aruco, calibration, render, twin
from ekfslam_edu.vision.camera import Camera, markers_in_view

#: Bins of the noise fit for robot.json (range [m], |bearing| [rad]): see noise_fit.fit_noise_model.
NOISE_FIT_BINS = (np.arange(0.0, 3.01, 0.25), np.arange(0.0, 1.01, 0.1))


def calibrate_camera(cfg: SimConfig, camera: Camera,
                     rng: np.random.Generator) -> tuple[calibration.CalibrationResult, float]:
    """What a user does before the run: print a ChArUco board (``calibration_board``), take
    ``calibration_views`` photos of it with the (true) camera at random poses 0.3-0.6 m away, and calibrate.

    Returns ``(result, edge_offset_px)``: the :class:`ekfslam_edu.vision.calibration.CalibrationResult` of
    :func:`ekfslam_edu.vision.calibration.calibrate_charuco` and the front end's edge correction measured on the
    same views (:func:`ekfslam_edu.vision.calibration.edge_offset_px`). The views go through the same image model
    as the frames (:func:`ekfslam_edu.vision.twin.render_board_view`).
    """
    from scipy.spatial.transform import Rotation

    spec = calibration.BoardSpec.parse(cfg.calibration_board)
    centre = np.array([spec.squares_x, spec.squares_y, 0.0]) * spec.square_length / 2
    model = render.image_model(cfg)
    images = []
    for _ in range(cfg.calibration_views):
        # tilted up to ~40° about a random in-plane axis, the board somewhere in the field of view
        axis = rng.uniform(-np.pi, np.pi)
        tilt = rng.uniform(0.15, 0.7)
        R = Rotation.from_rotvec(tilt * np.array([math.cos(axis), math.sin(axis), 0.0])) \
            * Rotation.from_rotvec([0.0, 0.0, rng.uniform(-0.5, 0.5)])
        depth = rng.uniform(0.3, 0.6)
        aim = np.array([rng.uniform(-0.25, 0.25) * depth, rng.uniform(-0.18, 0.18) * depth, depth])
        tvec = aim - R.apply(centre)
        images.append(twin.render_board_view(camera.K, camera.dist, (camera.width, camera.height), R.as_rotvec(),
                                             tvec, rng, spec, model, twin.TWIN_PRINT_MODEL, ss=3))
    res = calibration.calibrate_charuco(images, spec)
    usable = [im for im, v in zip(images, res.views, strict=True) if v.usable]
    return res, calibration.edge_offset_px(usable, spec, res.K, res.dist)


def check_config(cfg: SimConfig) -> None:
    """The options a command line can set, checked before any work (ValueError naming the option)."""
    if not (isinstance(cfg.duration, (int, float)) and math.isfinite(cfg.duration) and cfg.duration > cfg.ramp):
        raise ValueError(f"--duration: must be finite and > {cfg.ramp:g} s (the start ramp), "
                         f"got {cfg.duration}")
    if isinstance(cfg.jpeg_quality, bool) or not isinstance(cfg.jpeg_quality, (int, np.integer)) \
            or not 1 <= cfg.jpeg_quality <= 100:
        raise ValueError(f"--jpeg-quality: must be an integer in 1..100, got {cfg.jpeg_quality}")


def measurement_noise_fit(frame_poses: ArrayLike, markers: dict, obs_by_frame: Sequence, camera: Camera,
                          marker_length: float) -> dict:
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


def simulate_run(out: str | Path, seed: int = 0, cfg: SimConfig | None = None, observations: bool = True,
                 progress: bool = False, force: bool = False) -> Path:
    """Simulate a run and write it into directory ``out``; returns its path.

    Files: encoders.csv, ground_truth.csv, frames.csv, frames/NNNNNN.jpg, camera.json, markers.csv,
    robot.json, observations.csv, sim.json. With ``observations`` the front end runs on every frame as it
    is written (decoded from the JPEG bytes, exactly what :func:`ekfslam_edu.datasets.room.load_run` will read)
    and the measurement noise in robot.json is fitted to its errors; without, observations.csv holds only
    its header and robot.json a generic noise, so the run still loads (``run`` then needs the frames).

    The run is written into a temporary sibling folder and renamed to ``out`` only when complete: an error
    or Ctrl-C leaves any previous ``out`` as it was. An existing non-empty ``out`` is refused unless
    ``force``, and is then replaced whole.
    """
    cfg = cfg or SimConfig()
    check_config(cfg)
    out = Path(out)
    with atomic.replace_directory(out, force=force) as tmp:
        write_run(tmp, seed, cfg, observations, progress)
    return out


def write_run(out: Path, seed: int, cfg: SimConfig, observations: bool, progress: bool) -> None:
    rng = np.random.default_rng(seed)
    (out / "frames").mkdir()
    camera = make_camera(cfg)
    markers, yaws = place_markers(cfg, camera, rng)
    t, poses, v, omega, _ = trajectory(cfg)
    ticks_l, ticks_r = encoder_ticks(cfg, poses, rng)
    floor = render.make_floor(cfg, markers, yaws, rng)
    renderer = render.Renderer(cfg, camera, floor)
    # what the user knows of the camera: a ChArUco calibration of it and the ruler-measured mount
    calib, edge_offset = calibrate_camera(cfg, camera, np.random.default_rng([seed, 1]))
    belief = Camera(K=calib.K, dist=calib.dist, width=cfg.width, height=cfg.height, T_rc=nominal_mount(cfg))
    timing_rng, misread_rng = np.random.default_rng([seed, 2]), np.random.default_rng([seed, 3])

    th = (poses[:, 2] + np.pi) % (2 * np.pi) - np.pi
    (out / "encoders.csv").write_text("t,ticks_l,ticks_r\n" + "".join(
        f"{ti:.3f},{a},{b}\n" for ti, a, b in zip(t, ticks_l, ticks_r, strict=True)))
    (out / "ground_truth.csv").write_text("t,x,y,theta\n" + "".join(
        f"{ti:.3f},{x:.6f},{y:.6f},{a:.6f}\n" for ti, (x, y), a in zip(t, poses[:, :2], th, strict=True)))
    (out / "markers.csv").write_text("id,x,y,yaw\n" + "".join(
        f"{mid},{markers[mid][0]:.6f},{markers[mid][1]:.6f},{yaws[mid]:.6f}\n" for mid in sorted(markers)))
    cam = belief.to_dict()
    cam.update({"dictionary": cfg.dictionary, "marker_length": cfg.marker_length,
                "edge_offset_px": round(edge_offset, 4), "calibration_rms_px": round(calib.rms, 4),
                "calibration_views": sum(1 for vi in calib.views if vi.usable),
                "calibration_board": cfg.calibration_board})
    (out / "camera.json").write_text(json.dumps(cam, indent=2) + "\n")

    fe = aruco.MarkerFrontEnd(belief, cfg.marker_length, cfg.dictionary,
                              edge_offset_px=round(edge_offset, 4)) if observations else None
    frame_idx = np.arange(0, t.size, cfg.camera_every)
    frame_rows, obs_rows, obs_by_frame, misreads = [], [], {}, []
    n_ids = len(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, cfg.dictionary)).bytesList)
    for k, i in enumerate(tqdm(frame_idx, desc="render" + (" + detect" if fe else ""), disable=not progress,
                               unit="frame")):
        gain = 1.0 + 0.03 * rng.standard_normal()
        # the frame was exposed before its (encoder-clock) stamp t[i]: latency and jitter
        te = min(max(t[i] - cfg.camera_latency + cfg.camera_jitter * timing_rng.standard_normal(), 0.0), t[-1])
        pose_e = np.array([np.interp(te, t, poses[:, j]) for j in range(3)])
        misread = None
        if cfg.misread_probability > 0:
            near = [mid for mid, r in markers_in_view(camera, pose_e, markers, 0.5 * cfg.marker_length) if r <= 2.0]
            hit = [mid for mid in near if misread_rng.uniform() < cfg.misread_probability]
            if hit:
                wrong = int(misread_rng.choice([j for j in range(n_ids) if j != hit[0]]))
                misread = (markers[hit[0]], yaws[hit[0]], render.marker_bits(cfg.dictionary, wrong))
                misreads.append({"frame": k, "id": int(hit[0]), "painted_as": wrong})
        img = renderer.render(pose_e, float(np.interp(te, t, v)), float(np.interp(te, t, omega)), rng=rng,
                              gain=gain, misread=misread)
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

    # the truth as written (the files' rounding), so the fits are the ones a reader of the run would get
    written = lambda a, digits: np.array([float(f"{x:.{digits}f}") for x in np.ravel(a)]).reshape(np.shape(a))  # noqa: E731
    truth_w = np.column_stack([written(poses[:, :2], 6), np.unwrap(written(th, 6))])
    k = fit_odometry_k(written(t, 3), truth_w, ticks_l, ticks_r, cfg.metres_per_tick, cfg.wheelbase,
                       cfg.odometry_k_window)
    noise = {"k": float(f"{k:.2g}")}
    if fe is not None:
        frame_poses = np.column_stack([written(poses[frame_idx, :2], 6), written(th[frame_idx], 6)])
        true_map = {mid: written(markers[mid], 6) for mid in markers}
        noise.update(measurement_noise_fit(frame_poses, true_map, obs_by_frame, belief, cfg.marker_length))
    else:
        noise.update({"k_r": 0.02, "k_phi": 0.02, "sigma_r_min": 0.01, "sigma_phi_min": 0.01})
    robot = {"wheelbase": cfg.wheelbase, "metres_per_tick_l": cfg.metres_per_tick,
             "metres_per_tick_r": cfg.metres_per_tick, "ticks_per_rev": cfg.ticks_per_rev,
             "wheel_radius_nominal": cfg.wheel_radius, "encoder_rate_hz": cfg.encoder_rate,
             "camera_rate_hz": cfg.encoder_rate / cfg.camera_every,
             "max_wheel_speed": cfg.max_wheel_speed, "noise": noise}
    (out / "robot.json").write_text(json.dumps(robot, indent=2) + "\n")
    sim = {"seed": int(seed), "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
           "opencv": cv2.__version__, "numpy": np.__version__,
           # the hidden truth the files do not tell the filter
           "true_camera": camera.to_dict(), "true_wheelbase": cfg.wheelbase * (1.0 + cfg.wheelbase_error),
           "calibration": {"K": calib.K.tolist(), "dist": calib.dist.tolist(), "rms_px": calib.rms,
                           "std_fx_fy_cx_cy": calib.std[:4].tolist(), "edge_offset_px": edge_offset,
                           "views": [{"usable": vi.usable, "reason": vi.reason, "corners": vi.n_corners}
                                     for vi in calib.views]},
           "misreads": misreads}
    (out / "sim.json").write_text(json.dumps(sim, indent=2) + "\n")


def cli(argv: Sequence[str] | None = None) -> int:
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
