"""Load (and validate) a recorded run such as the bundled ``data/room``.

>>> from ekfslam_edu.datasets.room import load_run
>>> run = load_run()                     # DEFAULT_RUN, found next to the package, never via the cwd
>>> ds_l, ds_r = run.wheel_displacements()
>>> img = run.frame(0)                   # frames are decoded lazily

Every problem raises a ``ValueError`` naming the file (and the row, counted from 1 after the header,
where one row is at fault; the key, for JSON). Each file is checked — a missing file, a missing or
extra column, a non-numeric, NaN or implausible cell (:data:`BOUNDS`), text that is not UTF-8, a cut-short last row,
timestamps that do not increase, a header with no rows — and so is **the run as a whole**:

- ground truth is sampled on the encoders' clock (the same timestamps, row for row);
- every frame and observation time lies inside the encoders' time span;
- no encoder increment is physically impossible: ``|Δticks| · metres_per_tick / Δt`` stays within
  ``robot.json``'s ``max_wheel_speed`` (m/s) for every sample;
- ``camera.json`` holds a proper camera (:class:`ekfslam_edu.vision.camera.Camera`: ``fx, fy > 0``, no skew,
  principal point inside the image, ``T_rc`` a rotation with det +1) and the first frame has its size;
  every later frame is checked as :meth:`Run.frame` reads it.

The file formats are documented in ``data/README.md``.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ekfslam_edu.filter.spec import NOISE_KEYS, FilterSpec
from ekfslam_edu.util.validate import parse_int, parse_real
from ekfslam_edu.vision.camera import Camera, Observation
from ekfslam_edu.vision.detect import check_plausible_camera
from ekfslam_edu.vision.image_files import decode

DEFAULT_RUN = Path(__file__).resolve().parents[2] / "data" / "room"

ENCODER_COLUMNS = ("t", "ticks_l", "ticks_r")
TRUTH_COLUMNS = ("t", "x", "y", "theta")
FRAME_COLUMNS = ("index", "t", "file")
MARKER_COLUMNS = ("id", "x", "y", "yaw")
OBSERVATION_COLUMNS = ("frame_index", "t", "id", "r", "phi")
_ID = (0, 2 ** 31 - 1, "")
#: The plausible range of every CSV column and robot.json/camera.json number (the bad-value policy,
#: data/README.md): outside it a value is a corrupt row, not a measurement, and the file is refused up front.
BOUNDS = {"t": (-1e10, 1e10, "s"), "ticks_l": (-2 ** 53, 2 ** 53, "ticks"), "ticks_r": (-2 ** 53, 2 ** 53, "ticks"),
          "x": (-1e3, 1e3, "m"), "y": (-1e3, 1e3, "m"), "theta": (-1e4, 1e4, "rad"), "yaw": (-1e4, 1e4, "rad"),
          "index": _ID, "frame_index": _ID, "id": _ID, "r": (None, 1e3, "m"), "phi": (-1e4, 1e4, "rad"),
          "wheelbase": (None, 10.0, "m"), "metres_per_tick_l": (None, 1.0, "m"), "metres_per_tick_r": (None, 1.0, "m"),
          "max_wheel_speed": (None, 100.0, "m/s"), "marker_length": (1e-4, 10.0, "m"), "k": (None, 10.0, ""),
          "k_r": (None, 10.0, ""), "k_phi": (None, 10.0, ""), "sigma_r_min": (None, 100.0, "m"),
          "sigma_phi_min": (None, math.pi, "rad"), "edge_offset_px": (-100.0, 100.0, "px")}


# ------------------------------------------------------------------ CSV / JSON readers
def _read_text(path: Path) -> str:
    """The file's text; not UTF-8 (a binary file) or a NUL byte → ValueError naming the file and row."""
    if not path.is_file():
        raise ValueError(f"{path}: file is missing")
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        row = data[:e.start].count(b"\n")
        raise ValueError(f"{path}: row {row}: not UTF-8 text (byte 0x{data[e.start]:02x}; a binary file?)") from None
    nul = text.find("\0")
    if nul >= 0:
        raise ValueError(f"{path}: row {text.count(chr(10), 0, nul)}: holds a NUL byte (a binary file?)")
    return text


def _read_csv(path: Path, columns, integer=(), text=()):
    """Read a CSV with exactly ``columns``; return ``{column: array}``. Integer/text columns as named.

    The file must end with a line break: a last row without one was cut short (an interrupted write)."""
    content = _read_text(path)
    rows = list(csv.reader(content.splitlines()))
    if not rows:
        raise ValueError(f"{path}: file is empty (expected header {','.join(columns)})")
    if not content.endswith(("\n", "\r")):
        raise ValueError(f"{path}: row {len(rows) - 1}: the last row has no line end (the file was cut short?)")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in columns if c not in header]
    extra = [c for c in header if c not in columns]
    if missing or extra or len(header) != len(columns):
        raise ValueError(f"{path}: header {header} does not match the expected columns {list(columns)}"
                         + (f"; missing {missing}" if missing else "") + (f"; unexpected {extra}" if extra else ""))
    pos = [header.index(c) for c in columns]
    data = {c: [] for c in columns}
    for n, row in enumerate(rows[1:], start=1):
        if len(row) == 0:
            continue
        if len(row) != len(columns):
            raise ValueError(f"{path}: row {n} has {len(row)} cells, expected {len(columns)}")
        for c, p in zip(columns, pos, strict=True):
            cell = row[p].strip()
            if c in text:
                if not cell:
                    raise ValueError(f"{path}: row {n}, column {c!r} is empty")
                data[c].append(cell)
                continue
            lo, hi, unit = BOUNDS.get(c, (None, None, ""))
            parse = parse_int if c in integer else parse_real
            data[c].append(parse(cell, f"{path}: row {n}, column {c!r}", lo, hi, unit))
    out = {}
    for c in columns:
        if c in text:
            out[c] = np.array(data[c], dtype=object)
        else:
            out[c] = np.array(data[c], dtype=np.int64 if c in integer else float)
    return out


def _increasing(path: Path, t: np.ndarray, column="t", strict=True, allow_empty=False):
    if t.size == 0 and allow_empty:
        return
    if t.size == 0:
        raise ValueError(f"{path}: no data rows")
    d = np.diff(t)
    bad = np.nonzero(d <= 0 if strict else d < 0)[0]
    if bad.size:
        n = int(bad[0]) + 2
        raise ValueError(f"{path}: row {n}: {column} = {t[n - 1]} does not increase "
                         f"(previous row has {t[n - 2]})")


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise ValueError(f"{path}: file is missing")
    try:
        d = json.loads(_read_text(path), parse_constant=_no_constant)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    except ValueError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a JSON object {{...}}, got {type(d).__name__}")
    return d


def _no_constant(name):
    raise ValueError(f"{name} is not a JSON number")


def _number(path: Path, d: dict, key: str, positive=False, nonnegative=False) -> float:
    if key not in d:
        raise ValueError(f"{path}: missing key {key!r}")
    v = d[key]
    try:
        finite = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(float(v))
    except OverflowError:                                          # an integer literal beyond any float
        finite = False
    if not finite:
        raise ValueError(f"{path}: {key!r} must be a finite number, got {str(v)[:40]}")
    lo, hi, unit = BOUNDS.get(key, (None, None, ""))
    if lo is not None and v < lo or hi is not None and v > hi:
        raise ValueError(f"{path}: {key!r} is {v:g}, outside the plausible range {'' if lo is None else f'{lo:g}'}.."
                         f"{'' if hi is None else f'{hi:g}'} {unit}".rstrip())
    if positive and v <= 0:
        raise ValueError(f"{path}: {key!r} must be > 0, got {v}")
    if nonnegative and v < 0:
        raise ValueError(f"{path}: {key!r} must be >= 0, got {v}")
    return float(v)


# ------------------------------------------------------------------ the run
@dataclass
class Observations:
    """The precomputed front-end output: equal-length arrays, one entry per accepted detection."""

    frame_index: np.ndarray
    t: np.ndarray
    marker_id: np.ndarray
    r: np.ndarray
    phi: np.ndarray
    _by_frame: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        # built once: the main job asks for every frame's list (for_frame hands out a copy)
        by = {}
        for i, m, r, p in zip(self.frame_index.tolist(), self.marker_id.tolist(), self.r.tolist(),
                              self.phi.tolist(), strict=True):
            by.setdefault(i, []).append(Observation(m, r, p))
        self._by_frame = by

    def __len__(self):
        return int(self.frame_index.size)

    def for_frame(self, i) -> list[Observation]:
        """The observations of frame ``i`` as :class:`camera.Observation` (empty list if none)."""
        return list(self._by_frame.get(int(i), ()))


@dataclass
class Run:
    """One recorded run. Arrays are read-only copies of the files; see ``data/README.md`` for units."""

    name: str
    path: Path
    encoder_t: np.ndarray
    ticks_l: np.ndarray
    ticks_r: np.ndarray
    truth_t: np.ndarray
    truth_poses: np.ndarray
    frame_t: np.ndarray
    frame_paths: list
    camera: Camera
    marker_length: float
    aruco_dictionary: str
    markers: dict
    marker_yaws: dict
    wheelbase: float
    metres_per_tick_l: float
    metres_per_tick_r: float
    max_wheel_speed: float
    noise: dict                      # robot.json's "noise" object, as read (NOISE_KEYS)
    observations: Observations
    edge_offset_px: float = 0.0      # camera.json's measured edge correction (aruco.offset_edges), 0 if absent
    spec: FilterSpec | None = None   # the filter's spec, parsed from ``noise`` once by load_run

    @property
    def n_frames(self) -> int:
        return len(self.frame_paths)

    def frame(self, i) -> np.ndarray:
        """Frame ``i`` as a uint8 grayscale ``(height, width)`` array (decoded on each call)."""
        i = int(i)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame index {i} outside [0, {self.n_frames})")
        return _read_frame(self.frame_paths[i], i, self.camera)

    def wheel_displacements(self):
        """``(Δs_l, Δs_r)`` in metres, length N−1: tick differences × the nominal metres per tick."""
        return (np.diff(self.ticks_l).astype(float) * self.metres_per_tick_l,
                np.diff(self.ticks_r).astype(float) * self.metres_per_tick_r)

    @property
    def duration(self) -> float:
        return float(self.encoder_t[-1] - self.encoder_t[0])


def _read_frame(p: Path, i: int, camera: Camera) -> np.ndarray:
    try:
        data = np.fromfile(p, dtype=np.uint8)
    except OSError as e:
        raise ValueError(f"{p}: frame {i} cannot be read ({e.strerror or e})") from None
    # libjpeg decodes a cut-short JPEG without an error (grey below the cut): require its end marker
    if p.suffix.lower() in (".jpg", ".jpeg") and not (data.size >= 4 and data[-2] == 0xFF and data[-1] == 0xD9):
        raise ValueError(f"{p}: frame {i} cannot be read: not a complete JPEG (no end-of-image marker; cut short?)")
    img, said = decode(data, cv2.IMREAD_GRAYSCALE) if data.size else (None, "")
    if img is None:
        raise ValueError(f"{p}: frame {i} cannot be read as an image")
    if said:                                       # decoded, but libjpeg found damage: no silent grey patch
        raise ValueError(f"{p}: frame {i} cannot be read: corrupt image data ({said})")
    if img.shape != (camera.height, camera.width):
        raise ValueError(f"{p}: frame {i} is {img.shape[1]}x{img.shape[0]}, camera.json says "
                         f"{camera.width}x{camera.height}")
    return img


def _same_clock(gt_p: Path, gt_t: np.ndarray, enc_t: np.ndarray) -> None:
    """Ground truth must be sampled at the encoder times, row for row; say what differs."""
    if gt_t.size != enc_t.size:
        raise ValueError(f"{gt_p}: {gt_t.size} rows over t = {gt_t[0]:g}..{gt_t[-1]:g} s, but encoders.csv has "
                         f"{enc_t.size} rows over t = {enc_t[0]:g}..{enc_t[-1]:g} s: ground truth must be "
                         "sampled at every encoder time")
    off = np.nonzero(np.abs(gt_t - enc_t) > 1e-6)[0]
    if off.size:
        k = int(off[0])
        raise ValueError(f"{gt_p}: row {k + 1}: t = {gt_t[k]:g} s but encoders.csv row {k + 1} has t = {enc_t[k]:g} s "
                         f"(offset {gt_t[k] - enc_t[k]:+g} s; {off.size} rows differ): ground truth must be "
                         "on the encoders' clock")


def _inside_span(p: Path, t: np.ndarray, enc_t: np.ndarray, what: str) -> None:
    """Every time of ``t`` within the encoders' span (the filter has no odometry outside it)."""
    out = np.nonzero((t < enc_t[0] - 1e-6) | (t > enc_t[-1] + 1e-6))[0]
    if out.size:
        k = int(out[0])
        raise ValueError(f"{p}: row {k + 1}: {what} time t = {t[k]:g} s lies outside the encoders' span "
                         f"{enc_t[0]:g}..{enc_t[-1]:g} s ({out.size} rows do)")


def _possible_increments(p: Path, enc: dict, mpt_l: float, mpt_r: float, v_max: float) -> None:
    """No wheel moves faster than ``v_max`` between two encoder samples."""
    dt = np.diff(enc["t"])
    for col, mpt in (("ticks_l", mpt_l), ("ticks_r", mpt_r)):
        speed = np.abs(np.diff(enc[col])) * mpt / dt
        bad = np.nonzero(speed > v_max)[0]
        if bad.size:
            k = int(bad[0]) + 2
            raise ValueError(f"{p}: row {k}, column {col!r}: an increment of {int(enc[col][k - 1] - enc[col][k - 2])} "
                             f"ticks in {dt[k - 2]:g} s is {speed[k - 2]:.3g} m/s, faster than robot.json's "
                             f"max_wheel_speed {v_max:g} m/s")


def load_run(path=None) -> Run:
    """Load and validate the run in directory ``path`` (default :data:`DEFAULT_RUN`)."""
    path = DEFAULT_RUN if path is None else Path(path)
    if not path.is_dir():
        hint = (" (the bundled run lives in the repository's data/ folder: install the course from a "
                "clone with `pip install -e .`)") if path == DEFAULT_RUN else ""
        raise ValueError(f"{path}: run directory does not exist{hint}")

    enc_p = path / "encoders.csv"
    enc = _read_csv(enc_p, ENCODER_COLUMNS, integer=("ticks_l", "ticks_r"))
    _increasing(enc_p, enc["t"])
    if enc["t"].size < 2:
        raise ValueError(f"{enc_p}: only one sample; odometry needs at least two")

    gt_p = path / "ground_truth.csv"
    gt = _read_csv(gt_p, TRUTH_COLUMNS)
    _increasing(gt_p, gt["t"])
    _same_clock(gt_p, gt["t"], enc["t"])

    fr_p = path / "frames.csv"
    fr = _read_csv(fr_p, FRAME_COLUMNS, integer=("index",), text=("file",))
    _increasing(fr_p, fr["t"])
    _inside_span(fr_p, fr["t"], enc["t"], "frame")
    if not np.array_equal(fr["index"], np.arange(fr["index"].size)):
        bad = int(np.nonzero(fr["index"] != np.arange(fr["index"].size))[0][0]) + 1
        raise ValueError(f"{fr_p}: row {bad}: index must count 0, 1, 2, … (got {fr['index'][bad - 1]})")
    frame_paths = []
    for n, name in enumerate(fr["file"], start=1):
        p = path / name
        if not p.is_file():
            raise ValueError(f"{fr_p}: row {n}: frame file {p} is missing")
        frame_paths.append(p)

    cam_p = path / "camera.json"
    cam_d = _read_json(cam_p)
    try:
        camera = check_plausible_camera(Camera.from_dict(cam_d))
    except (ValueError, TypeError) as e:
        raise ValueError(f"{cam_p}: {e}") from None
    marker_length = _number(cam_p, cam_d, "marker_length", positive=True)
    edge_offset = _number(cam_p, cam_d, "edge_offset_px") if "edge_offset_px" in cam_d else 0.0
    dictionary = cam_d.get("dictionary")
    if not isinstance(dictionary, str) or not hasattr(cv2.aruco, dictionary):
        raise ValueError(f"{cam_p}: 'dictionary' must name an OpenCV ArUco dictionary, got {dictionary!r}")

    mk_p = path / "markers.csv"
    mk = _read_csv(mk_p, MARKER_COLUMNS, integer=("id",))
    if len(set(mk["id"].tolist())) != mk["id"].size:
        raise ValueError(f"{mk_p}: marker ids are not unique")
    if mk["id"].size == 0:
        raise ValueError(f"{mk_p}: no markers (the header alone): the run needs its true map")
    markers = {int(i): np.array([x, y]) for i, x, y in zip(mk["id"], mk["x"], mk["y"], strict=True)}
    yaws = {int(i): float(a) for i, a in zip(mk["id"], mk["yaw"], strict=True)}

    rb_p = path / "robot.json"
    rb = _read_json(rb_p)
    wheelbase = _number(rb_p, rb, "wheelbase", positive=True)
    mpt_l = _number(rb_p, rb, "metres_per_tick_l", positive=True)
    mpt_r = _number(rb_p, rb, "metres_per_tick_r", positive=True)
    v_max = _number(rb_p, rb, "max_wheel_speed", positive=True)
    _possible_increments(enc_p, enc, mpt_l, mpt_r, v_max)
    noise_d = rb.get("noise")
    if not isinstance(noise_d, dict):
        raise ValueError(f"{rb_p}: missing object 'noise' with keys {list(NOISE_KEYS)}")
    noise = {k: _number(rb_p, noise_d, k, nonnegative=True) for k in NOISE_KEYS}
    spec = FilterSpec.from_mapping(noise, f"{rb_p}: noise")

    ob_p = path / "observations.csv"
    ob = _read_csv(ob_p, OBSERVATION_COLUMNS, integer=("frame_index", "id"))
    _increasing(ob_p, ob["t"], strict=False, allow_empty=True)
    if ob["t"].size:
        _inside_span(ob_p, ob["t"], enc["t"], "observation")
        fi = ob["frame_index"]
        bad = np.nonzero((fi < 0) | (fi >= len(frame_paths)))[0]
        if bad.size:
            raise ValueError(f"{ob_p}: row {int(bad[0]) + 1}: frame_index {fi[bad[0]]} is not a frame of frames.csv")
        mism = np.nonzero(np.abs(fr["t"][fi] - ob["t"]) > 1e-6)[0]
        if mism.size:
            raise ValueError(f"{ob_p}: row {int(mism[0]) + 1}: t does not match frame {fi[mism[0]]}'s time")
        badr = np.nonzero(ob["r"] <= 0)[0]
        if badr.size:
            raise ValueError(f"{ob_p}: row {int(badr[0]) + 1}: range r must be > 0")
        badp = np.nonzero(np.abs(ob["phi"]) > math.pi + 1e-6)[0]
        if badp.size:
            raise ValueError(f"{ob_p}: row {int(badp[0]) + 1}: bearing phi = {ob['phi'][badp[0]]} outside [-pi, pi]")
    observations = Observations(ob["frame_index"], ob["t"], ob["id"], ob["r"], ob["phi"])
    _read_frame(frame_paths[0], 0, camera)       # the image size against the camera's, once at load

    arrays = dict(encoder_t=enc["t"], ticks_l=enc["ticks_l"], ticks_r=enc["ticks_r"], truth_t=gt["t"],
                  truth_poses=np.column_stack([gt["x"], gt["y"], gt["theta"]]), frame_t=fr["t"])
    for a in arrays.values():
        a.setflags(write=False)
    return Run(name=path.name, path=path, frame_paths=frame_paths, camera=camera, marker_length=marker_length,
               aruco_dictionary=dictionary, markers=markers, marker_yaws=yaws, wheelbase=wheelbase,
               metres_per_tick_l=mpt_l, metres_per_tick_r=mpt_r, max_wheel_speed=v_max, noise=noise, spec=spec,
               observations=observations, edge_offset_px=float(edge_offset), **arrays)
