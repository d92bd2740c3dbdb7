"""Numbers in data files, through the commands: integers range-checked (an int64 overflow in an MR.CLAM
barcode or subject column), ``1_0`` not a number, absurd values (a Vicon heading of 1e300, a speed of 1e300)
refused up front naming file and row — the bad-value policy of ``data/README.md``. Each case: exit 2, one
``error: <file>: row …`` line on stderr (fd level), no traceback, the data and the outputs' folder intact."""

import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from command_checking import command_fails as fails
from command_checking import tree
from room_prefix import room_prefix
from ekfslam_edu.datasets import mrclam, room

T0 = 1248444175.0


def _write(path, rows):
    text = "# MR.CLAM-like\n" + "".join(" \t".join(str(c) for c in r) + "\n" for r in rows)
    with gzip.open(path, "wt") as f:
        f.write(text)


def make_mrclam_folder(d):
    """A small MR.CLAM folder: robot 1 drives a circle for 20 s and sees 3 landmarks."""
    rng = np.random.default_rng(0)
    d.mkdir()
    (d / "Barcodes.dat").write_text("# subject barcode\n1 5\n2 14\n6 63\n7 81\n8 7\n")
    (d / "Landmark_Groundtruth.dat").write_text("# s x y sx sy\n6 2.0 0.0 0.0001 0.0001\n"
                                                "7 0.0 2.0 0.0001 0.0001\n8 -2.0 0.0 0.0001 0.0001\n")
    t = T0 + 1.0 + np.arange(0, 20, 0.01)
    _write(d / "Robot1_Odometry.dat.gz", [(f"{a:.3f}", 0.1, 0.1) for a in t])
    tt = T0 + np.arange(0, 22, 0.01)
    ang = 0.1 * (tt - t[0])
    _write(d / "Robot1_Groundtruth.dat.gz", [(f"{a:.3f}", f"{np.sin(b):.6f}", f"{1 - np.cos(b):.6f}",
                                               f"{np.angle(np.exp(1j * b)):.6f}") for a, b in zip(tt, ang, strict=True)])
    _write(d / "Robot1_Measurement.dat.gz", [(f"{T0 + 1.5 + 0.5 * k:.3f}", [63, 81, 7][k % 3],
                                               f"{1.0 + rng.uniform():.3f}", f"{rng.uniform(-0.5, 0.5):.3f}")
                                              for k in range(36)])
    return d


@pytest.fixture(scope="module")
def mrclam_template(tmp_path_factory):
    return make_mrclam_folder(tmp_path_factory.mktemp("template") / "mr")


@pytest.fixture
def mrclam_folder(tmp_path, mrclam_template):
    """A fresh copy of the small MR.CLAM folder in ``tmp_path`` (written once per module), for a test to corrupt."""
    return Path(shutil.copytree(mrclam_template, tmp_path / "mr"))


def corrupt(path, row, col, value):
    """Set data row ``row`` (from 1), column ``col`` of an MR.CLAM file to ``value``."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        lines = f.read().splitlines()
    data = [i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")]
    cells = lines[data[row - 1]].split()
    cells[col] = value
    lines[data[row - 1]] = " ".join(cells)
    with opener(path, "wt") as f:
        f.write("\n".join(lines) + "\n")
    return path



@pytest.mark.parametrize("name, row, col, value, what", [
    ("Robot1_Measurement.dat.gz", 3, 1, "99999999999999999999", "too large for a 64-bit integer"),
    ("Barcodes.dat", 2, 1, "-99999999999999999999", "too large for a 64-bit integer"),
    ("Barcodes.dat", 4, 0, "99999999999999999999", "too large for a 64-bit integer"),
    ("Landmark_Groundtruth.dat", 1, 0, "1_0", "'1_0' is not an integer"),
    ("Robot1_Groundtruth.dat.gz", 7, 3, "1e300", "outside the plausible range"),
    ("Robot1_Odometry.dat.gz", 5, 1, "1e300", "outside the plausible range"),
    ("Robot1_Odometry.dat.gz", 6, 2, "1_0", "'1_0' is not a number"),
    ("Robot1_Measurement.dat.gz", 2, 2, "1e300", "outside the plausible range"),
    ("Robot1_Measurement.dat.gz", 4, 2, "1e-300", "plausible: at least 0.01 m"),
    ("Robot1_Measurement.dat.gz", 4, 3, "0x1p3", "is not a number"),
])
@pytest.mark.parametrize("command", ["run", "fit-noise"])
def test_mrclam_bad_numbers_name_file_and_row(tmp_path, capfd, mrclam_folder, name, row, col, value, what, command):
    d = mrclam_folder
    p = corrupt(d / name, row, col, value)
    before = tree(tmp_path)
    argv = [command, d, "--robot", "1"] + (["--out", tmp_path / "figs", "--no-progress"] if command == "run"
                                          else ["--out", tmp_path / "fit" / "noise.json"])
    fails(capfd, argv, p, f"row {row}", what)
    assert tree(tmp_path) == before


def test_a_clean_mrclam_folder_is_accepted(mrclam_folder):
    rb = mrclam.load_robot(mrclam_folder, 1)
    assert rb.meas_t.size == 36 and rb.truth.shape[1] == 3


# ------------------------------------------------------------------ the room run's files
def room_copy(tmp_path):
    """The room run's first 5 s (its files, the frames linked): every corrupted cell below lies in it."""
    return room_prefix(tmp_path / "room", 5.0, link_frames=True)


def set_cell(path, row, column, value):
    header, *rows = path.read_text().splitlines()
    k = header.split(",").index(column)
    cells = rows[row - 1].split(",")
    cells[k] = value
    rows[row - 1] = ",".join(cells)
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


@pytest.mark.parametrize("name, row, column, value, what", [
    ("encoders.csv", 9, "ticks_l", "99999999999999999999", "too large for a 64-bit integer"),
    ("encoders.csv", 9, "ticks_l", "1_0", "'1_0' is not an integer"),
    ("ground_truth.csv", 12, "theta", "1e300", "outside the plausible range"),
    ("ground_truth.csv", 12, "x", "1_0", "'1_0' is not a number"),
    ("markers.csv", 2, "id", "99999999999", "outside the plausible range"),
    ("observations.csv", 3, "r", "1e300", "outside the plausible range"),
])
def test_room_bad_numbers_name_file_and_row(tmp_path, capfd, name, row, column, value, what):
    d = room_copy(tmp_path)
    p = set_cell(d / name, row, column, value)
    before = tree(tmp_path)
    fails(capfd, ["run", d, "--observations", "--out", tmp_path / "figs", "--no-progress"], p, f"row {row}",
          column, what)
    assert tree(tmp_path) == before


@pytest.mark.parametrize("key, value, what", [
    ("wheelbase", "1e300", "outside the plausible range"),
    ("wheelbase", "1" + "0" * 400, "must be a finite number"),       # an integer literal beyond any float
    ("max_wheel_speed", "NaN", "NaN is not a JSON number"),
    ("max_wheel_speed", "Infinity", "Infinity is not a JSON number"),
])
def test_room_json_absurd_values_are_refused_by_key(tmp_path, key, value, what):
    d = room_copy(tmp_path)
    p = d / "robot.json"
    text = p.read_text()
    start = text.index(f'"{key}":') + len(f'"{key}":')
    end = min(i for i in (text.find(",", start), text.find("\n", start)) if i > 0)
    p.write_text(text[:start] + " " + value + text[end:])
    with pytest.raises(ValueError, match=what) as e:
        room.load_run(d)
    assert str(e.value).startswith(f"{p}: ")


def test_room_camera_with_an_absurd_focal_length_is_refused(tmp_path, capfd):
    d = room_copy(tmp_path)
    p = d / "camera.json"
    cam = json.loads(p.read_text())
    cam["K"][1][1] = 1e300
    p.write_text(json.dumps(cam))
    before = tree(tmp_path)
    fails(capfd, ["run", d, "--observations", "--out", tmp_path / "figs", "--no-progress"], p, "'K'",
          "fy = 1e+300 px is not a plausible focal length")
    assert tree(tmp_path) == before
