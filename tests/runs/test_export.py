"""``run --export DIR`` (runs.export) and the honesty-by-component keys of ``run``'s summary: the TUM file parses
the way evo reads it (8 columns, monotone time, unit quaternions), every file reads back as the filter's
values, MR.CLAM's time stamps are its own Unix seconds, and the folder follows the outputs' rules."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from command_checking import command_fails, tree
from mrclam_prefix import mrclam_prefix
from room_prefix import room_prefix

from ekfslam_edu.__main__ import main
from ekfslam_edu.association import rules
from ekfslam_edu.datasets import mrclam
from ekfslam_edu.datasets.room import load_run
from ekfslam_edu.evaluation import component_consistency
from ekfslam_edu.runs import export, mrclam_run, pipeline, report
from ekfslam_edu.util import atomic


@pytest.fixture(scope="module")
def short_room(tmp_path_factory):
    """The room run's first 15 s (6 markers mapped, the map's shape defined even with JCBB): what the export,
    its folder rules and the honesty-by-component keys need to show."""
    return room_prefix(tmp_path_factory.mktemp("room") / "room", 15.0)


@pytest.fixture(scope="module")
def room(short_room):
    return pipeline.run_slam(load_run(short_room), use_frames=False, filter_kwargs=dict(pipeline.ROOM_FILTER))


def read_tum(path):
    """A TUM trajectory as evo reads one: ``#`` lines skipped, 8 space-separated numbers per line."""
    rows = [line.split(" ") for line in path.read_text(encoding="ascii").splitlines() if not line.startswith("#")]
    assert rows and all(len(r) == 8 for r in rows)
    return np.array(rows, dtype=float)


def read_files(folder):
    tum = read_tum(folder / "trajectory.tum")
    cov_lines = (folder / "trajectory_cov.csv").read_text(encoding="utf-8").splitlines()
    assert cov_lines[0] == "t,xx,xy,xθ,yy,yθ,θθ"
    cov = np.array([line.split(",") for line in cov_lines[1:]], dtype=float)
    map_lines = (folder / "map.csv").read_text(encoding="ascii").splitlines()
    assert map_lines[0] == "id,x,y"
    ids = [int(line.split(",")[0]) for line in map_lines[1:]]
    lms = np.array([line.split(",")[1:] for line in map_lines[1:]], dtype=float).reshape(-1, 2)
    return tum, cov, ids, lms, np.load(folder / "map_cov.npy", allow_pickle=False)


def write(folder, files):
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return folder


def test_the_export_reads_back_as_the_filter_s_estimate(room, tmp_path):
    tum, cov, ids, lms, P = read_files(write(tmp_path / "e", export.result_files(room)))
    t = tum[:, 0]
    assert t.size == len(room.poses) and np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t, room.t, rtol=0, atol=5e-7)           # the room's own seconds, to the µs
    np.testing.assert_array_equal(tum[:, 1:3], room.poses[:, :2])      # 17 digits: the same doubles
    assert np.all(tum[:, 3:6] == 0.0)
    np.testing.assert_allclose(np.hypot(tum[:, 6], tum[:, 7]), 1.0, atol=1e-15)
    heading = 2 * np.arctan2(tum[:, 6], tum[:, 7])
    np.testing.assert_allclose(np.angle(np.exp(1j * (heading - room.poses[:, 2]))), 0.0, atol=1e-12)
    iu = np.triu_indices(3)
    np.testing.assert_array_equal(cov[:, 1:], room.pose_covs[:, iu[0], iu[1]])
    np.testing.assert_array_equal(cov[:, 0], t)
    slam = room.slam
    assert ids == slam.landmark_ids
    rows = [j for i in ids for j in (slam.index(i), slam.index(i) + 1)]
    np.testing.assert_array_equal(lms, np.array([slam.landmarks[i] for i in ids]))
    np.testing.assert_array_equal(P, slam.cov[np.ix_(rows, rows)])
    assert P.shape == (2 * len(ids), 2 * len(ids))


def test_mrclam_time_stamps_are_the_dataset_s_unix_seconds(tmp_path):
    """On robot 2's first 60 s (its calibrated span starts 14 s in; the run takes 30 s of it)."""
    robot = mrclam.load_robot(mrclam_prefix(tmp_path / "mrclam", 2, 60.0), robot=2)
    noise = mrclam_run.load_noise()
    cal = mrclam_run.calibrate(robot, noise)
    stream = cal.events(t_end=cal.span[0] + 30.0)
    result = mrclam_run.run_mrclam(robot, noise=noise, stream=stream)
    tum, _, ids, _, _ = read_files(write(tmp_path / "e", export.result_files(result)))
    raw = mrclam.read_dat(mrclam.find_dat(robot.folder, "Robot2_Groundtruth"), ("t", "x", "y", "theta"))["t"]
    np.testing.assert_allclose(tum[:, 0], robot.t0 + stream.t, rtol=0, atol=1e-6)
    assert raw[0] <= tum[0, 0] and tum[-1, 0] <= raw[-1] and tum[0, 0] > 1e9
    assert set(ids) <= set(robot.landmarks) and ids == result.slam.landmark_ids


def test_export_files_refuse_mismatched_or_non_finite_arrays():
    with pytest.raises(ValueError, match="3 times need"):
        export.export_files(np.zeros(3), np.zeros((2, 3)), np.zeros((2, 3, 3)), [], np.zeros((0, 2)), np.zeros((0, 0)))
    with pytest.raises(ValueError, match="landmark_cov contains NaN"):
        export.export_files(np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3, 3)), [7], np.zeros((1, 2)),
                            np.full((2, 2), np.nan))


def test_run_export_writes_the_folder_and_force_replaces_only_its_own(tmp_path, capfd, short_room):
    out, folder, js = tmp_path / "out", tmp_path / "exp", tmp_path / "s.json"
    argv = ["run", str(short_room), "--observations", "--no-progress", "--out", str(out), "--json", str(js), "--export", str(folder)]
    assert main(argv) == 0
    assert "export:" in capfd.readouterr().out
    assert sorted(p.name for p in folder.iterdir()) == sorted((*export.FILES, atomic.MANIFEST))
    read_files(folder)
    # the summary's honesty-by-component keys: present, strict JSON, defined on the room run
    s = json.loads(js.read_text())
    for key in component_consistency.KEYS:
        assert isinstance(s[key], (int, float)) and math.isfinite(s[key]), key
    assert s["components_undefined"] == {} and s["map_shape_dof"] == 2 * s["markers_mapped"] - 3
    before = tree(tmp_path)
    command_fails(capfd, argv, "--export", "--force")                # a non-empty folder needs --force
    assert tree(tmp_path) == before
    assert main(argv + ["--force"]) == 0                             # its own folder: replaced
    capfd.readouterr()
    (folder / "notes.txt").write_text("mine")
    before = tree(tmp_path)
    command_fails(capfd, argv + ["--force"], "--export", "did not write")
    assert tree(tmp_path) == before


def test_bad_export_arguments_are_one_error_line_and_leave_nothing(tmp_path, capfd):
    (tmp_path / "a_file").write_text("x")
    for extra, names in ((["--export", str(tmp_path / "a_file")], ("--export", "not a directory")),
                         (["--export", str(tmp_path / "a_file" / "sub")], ("--export",)),
                         (["--force"], ("--force", "--export"))):
        before = tree(tmp_path)
        command_fails(capfd, ["run", "--observations", "--no-progress", "--out", str(tmp_path / "out"), *extra],
                      *names)
        assert tree(tmp_path) == before


def test_a_failed_export_puts_the_figure_and_json_back(room, tmp_path, monkeypatch):
    fig, js = tmp_path / "f.png", tmp_path / "s.json"
    js.write_text("old")

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "exp"))
    monkeypatch.setattr(export, "write_export", broken)
    with pytest.raises(OSError):
        report.write_outputs(room, report.summarize(room), fig, js, tmp_path / "exp")
    assert not fig.exists() and js.read_text() == "old" and not (tmp_path / "exp").exists()


def test_id_free_association_judges_each_true_marker_s_representative(short_room):
    result = pipeline.run_slam(load_run(short_room), use_frames=False, filter_kwargs=dict(pipeline.ROOM_FILTER),
                               association=rules.make_association("jcbb"))
    s = report.summarize(result)
    assert s["components_undefined"] == {} and s["map_shape_dof"] == 2 * s["markers_mapped"] - 3
    assert 0.0 <= s["landmark_pairs_fraction_in_3sigma"] <= 1.0 and s["map_shape_nees_per_dof"] > 0
