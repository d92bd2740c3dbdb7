"""Load (and validate) a recorded run such as the bundled ``data/room``.

>>> from ekfslam_edu.datasets import load_run
>>> run = load_run()                     # DEFAULT_RUN, found next to the package, never via the cwd
>>> ds_l, ds_r = run.wheel_displacements()
>>> img = run.frame(0)                   # frames are decoded lazily

Every problem — a missing file, a missing or extra column, a non-numeric or NaN cell, timestamps that do
not increase, a frame file that is missing or unreadable — raises a ``ValueError`` naming the file
(and the row, counted from 1 after the header, where one row is at fault). The file formats are
documented in ``data/README.md``.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ekfslam_edu.camera import Camera, Observation

DEFAULT_RUN = Path(__file__).resolve().parents[1] / "data" / "room"

ENCODER_COLUMNS = ("t", "ticks_l", "ticks_r")
TRUTH_COLUMNS = ("t", "x", "y", "theta")
FRAME_COLUMNS = ("index", "t", "file")
MARKER_COLUMNS = ("id", "x", "y", "yaw")
OBSERVATION_COLUMNS = ("frame_index", "t", "id", "r", "phi")
NOISE_KEYS = ("k", "k_r", "k_phi", "sigma_r_min", "sigma_phi_min")


# ------------------------------------------------------------------ CSV / JSON readers
def _read_csv(path: Path, columns, integer=(), text=()):
    """Read a CSV with exactly ``columns``; return ``{column: array}``. Integer/text columns as named."""
    if not path.is_file():
        raise ValueError(f"{path}: file is missing")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path}: file is empty (expected header {','.join(columns)})")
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
            try:
                val = int(cell) if c in integer else float(cell)
            except ValueError:
                raise ValueError(f"{path}: row {n}, column {c!r}: {cell!r} is not "
                                 + ("an integer" if c in integer else "a number")) from None
            if c not in integer and not math.isfinite(val):
                raise ValueError(f"{path}: row {n}, column {c!r} is {cell!r} (NaN or infinite)")
            data[c].append(val)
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
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None


def _number(path: Path, d: dict, key: str, positive=False, nonnegative=False) -> float:
    if key not in d:
        raise ValueError(f"{path}: missing key {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{path}: {key!r} must be a finite number, got {v!r}")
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
        by = {}
        for k, i in enumerate(self.frame_index):
            by.setdefault(int(i), []).append(k)
        self._by_frame = by

    def __len__(self):
        return int(self.frame_index.size)

    def for_frame(self, i) -> list[Observation]:
        """The observations of frame ``i`` as :class:`camera.Observation` (empty list if none)."""
        return [Observation(int(self.marker_id[k]), float(self.r[k]), float(self.phi[k]))
                for k in self._by_frame.get(int(i), [])]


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
    noise: dict
    observations: Observations
    robot: dict = field(default_factory=dict, repr=False)

    @property
    def n_frames(self) -> int:
        return len(self.frame_paths)

    def frame(self, i) -> np.ndarray:
        """Frame ``i`` as a uint8 grayscale ``(height, width)`` array (decoded on each call)."""
        i = int(i)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame index {i} outside [0, {self.n_frames})")
        p = self.frame_paths[i]
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f"{p}: frame {i} cannot be read as an image")
        if img.shape != (self.camera.height, self.camera.width):
            raise ValueError(f"{p}: frame {i} is {img.shape[1]}x{img.shape[0]}, camera.json says "
                             f"{self.camera.width}x{self.camera.height}")
        return img

    def wheel_displacements(self):
        """``(Δs_l, Δs_r)`` in metres, length N−1: tick differences × the nominal metres per tick."""
        return (np.diff(self.ticks_l).astype(float) * self.metres_per_tick_l,
                np.diff(self.ticks_r).astype(float) * self.metres_per_tick_r)

    @property
    def duration(self) -> float:
        return float(self.encoder_t[-1] - self.encoder_t[0])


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

    gt_p = path / "ground_truth.csv"
    gt = _read_csv(gt_p, TRUTH_COLUMNS)
    _increasing(gt_p, gt["t"])
    if gt["t"].size != enc["t"].size or not np.allclose(gt["t"], enc["t"], atol=1e-6):
        raise ValueError(f"{gt_p}: timestamps must match encoders.csv row for row "
                         f"({gt['t'].size} vs {enc['t'].size} rows)")

    fr_p = path / "frames.csv"
    fr = _read_csv(fr_p, FRAME_COLUMNS, integer=("index",), text=("file",))
    _increasing(fr_p, fr["t"])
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
        camera = Camera.from_dict(cam_d)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{cam_p}: {e}") from None
    marker_length = _number(cam_p, cam_d, "marker_length", positive=True)
    dictionary = cam_d.get("dictionary")
    if not isinstance(dictionary, str) or not hasattr(cv2.aruco, dictionary):
        raise ValueError(f"{cam_p}: 'dictionary' must name an OpenCV ArUco dictionary, got {dictionary!r}")

    mk_p = path / "markers.csv"
    mk = _read_csv(mk_p, MARKER_COLUMNS, integer=("id",))
    if len(set(mk["id"].tolist())) != mk["id"].size:
        raise ValueError(f"{mk_p}: marker ids are not unique")
    markers = {int(i): np.array([x, y]) for i, x, y in zip(mk["id"], mk["x"], mk["y"], strict=True)}
    yaws = {int(i): float(a) for i, a in zip(mk["id"], mk["yaw"], strict=True)}

    rb_p = path / "robot.json"
    rb = _read_json(rb_p)
    wheelbase = _number(rb_p, rb, "wheelbase", positive=True)
    mpt_l = _number(rb_p, rb, "metres_per_tick_l", positive=True)
    mpt_r = _number(rb_p, rb, "metres_per_tick_r", positive=True)
    noise_d = rb.get("noise")
    if not isinstance(noise_d, dict):
        raise ValueError(f"{rb_p}: missing object 'noise' with keys {list(NOISE_KEYS)}")
    noise = {k: _number(rb_p, noise_d, k, nonnegative=True) for k in NOISE_KEYS}

    ob_p = path / "observations.csv"
    ob = _read_csv(ob_p, OBSERVATION_COLUMNS, integer=("frame_index", "id"))
    _increasing(ob_p, ob["t"], strict=False, allow_empty=True)
    if ob["t"].size:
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
    observations = Observations(ob["frame_index"], ob["t"], ob["id"], ob["r"], ob["phi"])

    arrays = dict(encoder_t=enc["t"], ticks_l=enc["ticks_l"], ticks_r=enc["ticks_r"], truth_t=gt["t"],
                  truth_poses=np.column_stack([gt["x"], gt["y"], gt["theta"]]), frame_t=fr["t"])
    for a in arrays.values():
        a.setflags(write=False)
    return Run(name=path.name, path=path, frame_paths=frame_paths, camera=camera, marker_length=marker_length,
               aruco_dictionary=dictionary, markers=markers, marker_yaws=yaws, wheelbase=wheelbase,
               metres_per_tick_l=mpt_l, metres_per_tick_r=mpt_r, noise=noise, observations=observations,
               robot=rb, **arrays)
