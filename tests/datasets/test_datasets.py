"""The loader on the bundled run, and on small broken copies of it: every fault names its file (and row)."""

import shutil

import numpy as np
import pytest

from ekfslam_edu.datasets.room import DEFAULT_RUN, load_run
from ekfslam_edu.vision.camera import Camera, Observation


@pytest.fixture(scope="module")
def run(bundled_room):
    return bundled_room


def test_default_run_is_found_next_to_the_package_not_the_cwd(monkeypatch, tmp_path):
    (tmp_path / "data" / "room").mkdir(parents=True)  # a decoy where a cwd-relative lookup would look
    monkeypatch.chdir(tmp_path)
    run = load_run()
    assert run.path.is_absolute() and tmp_path not in run.path.parents
    assert run.n_frames > 1000 and (run.path / "encoders.csv").is_file()


def test_bundled_run_shapes_and_values(run):
    n, m = run.encoder_t.size, run.n_frames
    assert run.name == "room"
    assert run.ticks_l.shape == run.ticks_r.shape == run.truth_t.shape == (n,)
    assert run.ticks_l.dtype.kind == "i"
    assert run.truth_poses.shape == (n, 3)
    assert np.all(np.diff(run.encoder_t) > 0) and np.all(np.diff(run.frame_t) > 0)
    assert np.all(np.abs(run.truth_poses[:, 2]) <= np.pi + 1e-5)   # written with 6 decimals
    assert run.frame_t.shape == (m,) and len(run.frame_paths) == m and m > 1000
    assert isinstance(run.camera, Camera) and run.camera.width == 640
    img = run.frame(0)
    assert img.dtype == np.uint8 and img.shape == (run.camera.height, run.camera.width)
    assert 0.1 <= run.marker_length <= 0.2 and run.aruco_dictionary.startswith("DICT_")
    assert 20 <= len(run.markers) <= 30 and all(v.shape == (2,) for v in run.markers.values())
    assert 0.2 <= run.wheelbase <= 0.4
    assert set(run.noise) == {"k", "k_r", "k_phi", "sigma_r_min", "sigma_phi_min"}
    ds_l, ds_r = run.wheel_displacements()
    assert ds_l.shape == ds_r.shape == (n - 1,)
    assert np.all(np.abs(ds_l) < 0.02)                  # < 1 m/s at 50 Hz
    obs = run.observations
    assert len(obs) == obs.frame_index.size == obs.t.size == obs.marker_id.size == obs.r.size == obs.phi.size > 1000
    ids = obs.marker_id.tolist()
    assert sum(i in run.markers for i in ids) >= 0.99 * len(ids)   # all but a few misread ids are true markers
    k = int(obs.frame_index[0])
    got = obs.for_frame(k)
    assert got and all(isinstance(o, Observation) for o in got)
    assert obs.for_frame(-5) == []


def test_frame_index_is_checked(run):
    with pytest.raises(IndexError):
        run.frame(run.n_frames)


N_FRAMES = 3


def broken_copy(tmp_path):
    """The CSV/JSON of the bundled run plus its first frames, with frames.csv and observations.csv cut to them
    and the encoders and the truth to their first second (50 rows each)."""
    dst = tmp_path / "run"
    (dst / "frames").mkdir(parents=True)
    for name in ("camera.json", "markers.csv", "robot.json"):
        shutil.copy(DEFAULT_RUN / name, dst / name)
    for name in ("encoders.csv", "ground_truth.csv"):
        header, *rows = (DEFAULT_RUN / name).read_text().splitlines()
        (dst / name).write_text("\n".join([header] + [r for r in rows if float(r.split(",")[0]) < 1.0]) + "\n")
    lines = (DEFAULT_RUN / "frames.csv").read_text().splitlines()
    (dst / "frames.csv").write_text("\n".join(lines[: N_FRAMES + 1]) + "\n")
    for line in lines[1: N_FRAMES + 1]:
        f = line.split(",")[2]
        shutil.copy(DEFAULT_RUN / f, dst / f)
    obs = (DEFAULT_RUN / "observations.csv").read_text().splitlines()
    keep = [obs[0]] + [ln for ln in obs[1:] if int(ln.split(",")[0]) < N_FRAMES]
    (dst / "observations.csv").write_text("\n".join(keep) + "\n")
    return dst


def edit_line(path, row, fn):
    """Apply ``fn`` to line ``row`` (0 = header) of a CSV."""
    lines = path.read_text().splitlines()
    lines[row] = fn(lines[row])
    path.write_text("\n".join(lines) + "\n")


def test_the_small_copy_itself_loads(tmp_path):
    r = load_run(broken_copy(tmp_path))
    assert r.n_frames == N_FRAMES and r.frame(1).shape == (480, 640)


@pytest.mark.parametrize("name", ["encoders.csv", "ground_truth.csv", "frames.csv", "camera.json",
                                  "markers.csv", "robot.json", "observations.csv"])
def test_missing_file(tmp_path, name):
    d = broken_copy(tmp_path)
    (d / name).unlink()
    with pytest.raises(ValueError, match=f"{name}.*missing"):
        load_run(d)


def test_extra_column(tmp_path):
    d = broken_copy(tmp_path)
    p = d / "encoders.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join([lines[0] + ",temperature"] + [ln + ",20" for ln in lines[1:]]) + "\n")
    with pytest.raises(ValueError, match=r"encoders\.csv.*unexpected \['temperature'\]"):
        load_run(d)


def test_missing_column(tmp_path):
    d = broken_copy(tmp_path)
    p = d / "ground_truth.csv"
    lines = [",".join(ln.split(",")[:3]) for ln in p.read_text().splitlines()]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"ground_truth\.csv.*missing \['theta'\]"):
        load_run(d)


def test_non_increasing_timestamps(tmp_path):
    d = broken_copy(tmp_path)
    edit_line(d / "encoders.csv", 10, lambda ln: "0.100," + ln.split(",", 1)[1])   # row 10 has t = 0.18
    with pytest.raises(ValueError, match=r"encoders\.csv: row 10: t = 0.1 does not increase"):
        load_run(d)


def test_nan_cell(tmp_path):
    d = broken_copy(tmp_path)
    edit_line(d / "ground_truth.csv", 5, lambda ln: ",".join(ln.split(",")[:2] + ["nan"] + ln.split(",")[3:]))
    with pytest.raises(ValueError, match=r"ground_truth\.csv: row 5, column 'y'.*NaN"):
        load_run(d)


def test_non_numeric_ticks(tmp_path):
    d = broken_copy(tmp_path)
    edit_line(d / "encoders.csv", 7, lambda ln: ",".join(ln.split(",")[:2] + ["12.5"]))
    with pytest.raises(ValueError, match=r"encoders\.csv: row 7, column 'ticks_r'.*not an integer"):
        load_run(d)


def test_missing_frame_file(tmp_path):
    d = broken_copy(tmp_path)
    (d / "frames" / "000002.jpg").unlink()
    with pytest.raises(ValueError, match=r"frames\.csv: row 3: frame file .*000002\.jpg is missing"):
        load_run(d)


def test_unreadable_frame(tmp_path):
    d = broken_copy(tmp_path)
    (d / "frames" / "000001.jpg").write_bytes(b"this is not a jpeg")
    r = load_run(d)                                    # frames are read lazily ...
    r.frame(0)
    with pytest.raises(ValueError, match=r"000001\.jpg: frame 1 cannot be read"):
        r.frame(1)                                     # ... and fail naming the file


def test_bad_json(tmp_path):
    d = broken_copy(tmp_path)
    (d / "robot.json").write_text('{"wheelbase": 0.3}')
    with pytest.raises(ValueError, match=r"robot\.json: missing key 'metres_per_tick_l'"):
        load_run(d)
    (d / "camera.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"camera\.json: not valid JSON"):
        load_run(d)


def test_observation_of_an_unknown_frame(tmp_path):
    d = broken_copy(tmp_path)
    edit_line(d / "observations.csv", 1, lambda ln: "99," + ln.split(",", 1)[1])
    with pytest.raises(ValueError, match=r"observations\.csv: row 1: frame_index 99"):
        load_run(d)
