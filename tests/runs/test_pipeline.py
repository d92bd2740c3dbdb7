"""The main job on the bundled run's precomputed observations meets its targets."""

import io
import json

import numpy as np
import pytest
from room_prefix import room_prefix

from ekfslam_edu.runs import commands, pipeline
from ekfslam_edu.runs import report
from ekfslam_edu.datasets.room import DEFAULT_RUN, load_run


@pytest.fixture(scope="module")
def run(bundled_room):
    return bundled_room


@pytest.fixture(scope="module")
def result(bundled_room_result):
    return bundled_room_result


@pytest.fixture(scope="module")
def short_room(tmp_path_factory):
    """The room run's first 15 s (6 markers), for what a command's options do rather than what the whole run reaches."""
    return room_prefix(tmp_path_factory.mktemp("room") / "room", 15.0)


def test_targets_from_observations(run, result):
    s = report.summarize(result)
    assert s["markers_mapped"] == s["markers_total"] == len(run.markers)
    # the bundled run holds a few misread ids (not in markers.csv): mapped, and reported as unknown
    misread = set(run.observations.marker_id.tolist()) - set(run.markers)
    assert s["unknown_ids"] == sorted(misread) and len(misread) <= 3
    assert s["pose_rmse_m"] <= s["dead_reckoning_rmse_m"] / 3
    assert s["landmark_rmse_m"] <= 0.05
    # the map frame is the true start pose: aligning the map onto the truth can only help, a little
    assert s["landmark_rmse_aligned_m"] <= s["landmark_rmse_m"]
    assert s["pose_rmse_aligned_m"] <= 1.5 * s["pose_rmse_m"]
    assert s["heading_rmse_rad"] < s["dead_reckoning_heading_rmse_rad"]
    # the covering noise fit turns the front end's bias into noise: innovations smaller than predicted
    # (data/README.md: NIS mean 0.24), yet not collapsed to nothing
    assert 0.1 < s["nis_mean"] < 2.0
    assert s["nis_fraction_in_95"] > 0.8
    # the map is close to consistent: most true markers inside their 3σ ellipse
    assert s["landmark_fraction_in_3sigma"] >= 0.8
    assert 0.5 < s["landmark_nees_mean"] < 8.0
    assert s["observations"] == len(run.observations) and s["rejected"] == 0


def test_format_summary_states_consistency_and_a_sanitizable_time(run, result):
    import re
    text = report.format_summary(report.summarize(result))
    assert "landmark NEES" in text and "3σ ellipse" in text
    # the notebooks' nbval sanitizer (notebooks/nbval_sanitize.cfg) must find the wall time
    assert re.search(r"\d+(\.\d+)?\s?(s|ms|µs|us|seconds)\b(?= elapsed| wall)", text)


def test_result_shapes_and_synchronisation(run, result):
    n = run.encoder_t.size
    assert result.poses.shape == result.dead_reckoning.shape == result.truth.shape == (n, 3)
    assert result.pose_covs.shape == (n, 3, 3)
    assert len(result.frame_means) == len(result.frame_landmark_ids) == run.n_frames
    assert np.allclose(result.poses[0], run.truth_poses[0])
    # updates are time-ordered and each frame's updates carry that frame's time
    ts = np.array([t for t, _ in result.updates])
    assert np.all(np.diff(ts) >= 0) and set(ts) <= set(run.frame_t.tolist())
    assert len(result.updates) == len(run.observations)
    # the covariance is a covariance
    assert np.all(np.linalg.eigvalsh(result.pose_covs[-1]) > 0)
    ids = result.frame_landmark_ids[-1]
    assert sorted(ids) == sorted(set(run.observations.marker_id.tolist()))     # every id observed, once
    assert set(run.markers) <= set(ids) and len(result.frame_means[-1]) == 3 + 2 * len(ids)


def test_dead_reckoning_ignores_the_camera(run, result):
    from ekfslam_edu.models.motion import dead_reckoning
    ds_l, ds_r = run.wheel_displacements()
    dr = dead_reckoning(run.truth_poses[0], ds_l[:500], ds_r[:500], run.wheelbase)
    assert np.allclose(result.dead_reckoning[:501], dr)


def test_gate_and_filter_kwargs_are_passed(short_room):
    res = pipeline.run_slam(load_run(short_room), use_frames=False, filter_kwargs={"gate_probability": 0.5})
    s = report.summarize(res)
    assert s["rejected"] > 0                       # a 50 % gate rejects many correct updates


def test_cli_reports_a_broken_run(tmp_path, capsys):
    assert commands.cli([str(tmp_path / "nowhere"), "--observations", "--no-progress"]) == 2
    assert "nowhere" in capsys.readouterr().err


def _recorded_opencv():
    import json
    return json.loads((DEFAULT_RUN / "sim.json").read_text())["opencv"]


@pytest.mark.slow
def test_from_frames_on_the_first_laps_part(run):
    """Images → ArUco → filter on the first 30 s: the same observations as the precomputed ones."""
    import cv2
    if cv2.__version__ != _recorded_opencv():
        pytest.skip(f"observations.csv was recorded with OpenCV {_recorded_opencv()}, this is {cv2.__version__}: "
                    "its ArUco detector and JPEG decoder may differ in the last digits, so the committed "
                    "observations are not expected to match exactly")
    from ekfslam_edu.vision.aruco import MarkerFrontEnd
    fe = MarkerFrontEnd.from_run(run)
    for k in range(0, 300, 15):
        got = fe.process(run.frame(k))
        want = run.observations.for_frame(k)
        assert [o.marker_id for o in got] == [o.marker_id for o in want]
        assert np.allclose([o.r for o in got], [o.r for o in want], atol=2e-6)


def test_pose_nees_exposes_an_overconfident_odometry_model(run, result):
    honest = report.summarize(result)
    assert 0 < honest["pose_nees_mean"] < 6, honest["pose_nees_mean"]      # near its 3 dof
    overconfident = report.summarize(pipeline.run_slam(run, use_frames=False,
                                                       filter_kwargs={"k": run.noise["k"] / 10}))
    assert overconfident["pose_nees_mean"] > 3 * honest["pose_nees_mean"]
    assert overconfident["pose_nees_fraction_in_95"] < honest["pose_nees_fraction_in_95"]


def test_frame_covariances_are_recorded_only_when_asked_and_change_nothing(short_room):
    """On the room run's first 15 s: each frame's covariance is kept only with ``record_covariances``, and
    keeping it leaves the estimate the same bits."""
    short = load_run(short_room)
    plain = pipeline.run_slam(short, use_frames=False)
    assert plain.frame_covs == []                                   # not recorded unless asked
    replay = pipeline.run_slam(short, use_frames=False, record_covariances=True)
    assert len(replay.frame_covs) == short.n_frames
    for k in (short.n_frames // 2, short.n_frames - 1):
        assert replay.frame_covs[k].shape == (replay.frame_means[k].size,) * 2
        np.testing.assert_array_equal(replay.frame_means[k], plain.frame_means[k])


def test_frames_path_detects_what_was_recorded_on_any_opencv(run):
    """Images → ArUco on the reading threads → observations, for the first 48 frames (quick): whatever
    OpenCV build decodes and detects, the front end finds the recorded markers with ranges and bearings
    within a millimetre and a milliradian of the committed observations, and closing the stream early
    stops its threads."""
    import threading
    from ekfslam_edu.runs.frames import frame_observations
    before = threading.active_count()
    stream = frame_observations(run)
    got = [next(stream) for _ in range(48)]
    stream.close()
    assert threading.active_count() <= before
    same_ids = 0
    for k, obs in enumerate(got):
        want = run.observations.for_frame(k)
        if [o.marker_id for o in obs] != [o.marker_id for o in want]:
            continue
        same_ids += 1
        assert np.allclose([o.r for o in obs], [o.r for o in want], atol=1e-3)
        assert np.allclose([o.phi for o in obs], [o.phi for o in want], atol=1e-3)
    assert same_ids >= 46, f"only {same_ids} of 48 frames found the recorded markers"
    assert sum(len(o) for o in got) > 48


def test_an_unusable_observation_mid_run_is_dropped_and_counted(result):
    """The data policy (data/README.md): a first sighting too close to found a landmark does not abort the
    run; the loop drops it and counts it by reason, and the summary (hence --json) and its lines say so.
    Three events show the loop's part; the bundled run's result carries the count into the report."""
    import dataclasses
    from ekfslam_edu import EKFSLAM
    from ekfslam_edu.runs.events import FRAME, POSE, PREDICT
    from ekfslam_edu.runs.loop import drive
    slam = EKFSLAM(wheelbase=0.3, k=0.05, k_r=0.01, k_phi=0.01, sigma_r_min=0.01, sigma_phi_min=0.01)
    events = [(PREDICT, 0.01, 0.01), (FRAME, [(17, 0.001, 0.1), (5, 1.0, 0.2)], [17, 5], 0.1), (POSE, 0.1)]
    trace = drive(slam, events)
    assert trace.dropped == {"too close for a new landmark": 1} and slam.landmark_ids == [5]
    s = report.summarize(dataclasses.replace(result, refused=trace.dropped))
    assert s["refused_observations"] == {"too close for a new landmark": 1}
    assert "1 refused (too close for a new landmark)" in report.format_summary(s)


def test_without_ids_the_summary_gives_the_sensor_limit_and_the_options_reach_the_rule(tmp_path, short_room):
    """run --association nn scores the rule twice: on the filter's estimate and given the true pose and map
    (the sensor's limit); the rule's options come from the command line and are refused for known ids."""
    import json
    from ekfslam_edu.__main__ import main
    js = tmp_path / "s.json"
    assert main(["run", str(short_room), "--observations", "--association", "nn", "--tentative", "--ambiguity-ratio",
                 "off", "--json", str(js), "--out", str(tmp_path), "--no-progress"]) == 0
    s = json.loads(js.read_text())
    assert s["association"] == "nn"
    assert 0.9 < s["sensor_precision"] <= 1.0 and 0.9 < s["sensor_recall"] <= 1.0
    assert s["sensor_recall"] >= s["association_recall"] - 0.01      # the truth helps the rule, never hurts much
    assert main(["run", "--observations", "--tentative", "--no-progress"]) == 2


def test_sensor_scores_name_pairings_right_and_wrong():
    """Given the true map, an observation exactly at a landmark pairs with it; one between two close
    landmarks is refused as ambiguous; NEW is never right (every true landmark is in the map)."""
    from ekfslam_edu.association.rules import NearestNeighbour
    from ekfslam_edu.evaluation.association_eval import sensor_scores
    from ekfslam_edu.models.measurement import observe
    markers = {1: np.array([2.0, 0.0]), 2: np.array([2.0, 0.02]), 3: np.array([0.0, 3.0])}
    noise = lambda r, phi: np.diag([0.01 ** 2, 0.01 ** 2])             # noqa: E731
    pose = np.zeros(3)
    z3 = observe(pose, markers[3])[0]
    mid = observe(pose, (markers[1] + markers[2]) / 2)[0]
    far = observe(pose, np.array([-3.0, 0.0]))[0]
    frames = [(pose, [(0, *z3), (0, *mid), (0, *far)], [3, 1, 3])]
    s = sensor_scores(NearestNeighbour(0.99, ambiguity_ratio=10.0), frames, markers, noise)
    assert s == {"sensor_precision": 0.5, "sensor_recall": 1 / 3}     # 3 right, mid refused, far a wrong NEW


def test_a_json_that_cannot_be_written_leaves_no_figure_behind(tmp_path, capsys, monkeypatch):
    """Both outputs or neither: when --json fails after the figure was written, the figure is taken back
    (removed when it is new, the previous bytes restored otherwise) and the error is one line. The run
    itself is not what is tested: a stand-in figure and summary, through the same writer."""
    from pathlib import Path

    from ekfslam_edu.util import atomic
    from ekfslam_edu.util.cli import run_command

    figure, js = tmp_path / "fig" / "run_room.png", tmp_path / "s.json"
    figure.parent.mkdir()
    monkeypatch.setattr(report, "figure_png", lambda result: io.BytesIO(b"the new figure"))
    monkeypatch.setattr(report, "format_summary", lambda summary: "summary")
    real = atomic.write_bytes

    def full_disk_for_the_json(path, data):
        if Path(path) == js:
            raise OSError(28, "No space left on device", str(path))
        real(path, data)

    write = lambda argv: report.write_outputs(None, {"markers_mapped": 1}, figure, js)   # noqa: E731
    monkeypatch.setattr(atomic, "write_bytes", full_disk_for_the_json)
    assert run_command(write, []) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "s.json" in err[0], err
    assert not figure.exists() and not js.exists()
    figure.write_bytes(b"an older figure")
    assert run_command(write, []) == 2
    assert figure.read_bytes() == b"an older figure" and not js.exists()
    monkeypatch.setattr(atomic, "write_bytes", real)
    assert run_command(write, []) == 0
    assert figure.read_bytes() == b"the new figure" and json.loads(js.read_text()) == {"markers_mapped": 1}


def test_run_on_the_room_is_honest_with_its_default_filter(tmp_path, capsys, result):
    """The run command from observations prints its summary and writes the figure and the JSON; its room
    filter (pipeline.ROOM_FILTER: invariant EKF with a range-offset state) meets the consistency targets on
    the bundled run, and is no less accurate than the textbook EKF (``result``)."""
    import json
    js = tmp_path / "s.json"
    assert commands.cli(["--observations", "--json", str(js), "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "markers mapped" in out and "landmark RMSE" in out
    assert (tmp_path / "run_room.png").stat().st_size > 10_000
    s = json.loads(js.read_text())
    textbook = report.summarize(result)
    assert s["landmark_nees_mean"] <= 3.0 < textbook["landmark_nees_mean"]
    assert s["landmark_fraction_in_3sigma"] >= 0.95 > textbook["landmark_fraction_in_3sigma"]
    assert s["pose_nees_fraction_in_95"] >= 0.90
    assert s["landmark_rmse_m"] <= textbook["landmark_rmse_m"] and s["pose_rmse_m"] <= textbook["pose_rmse_m"]


def test_without_ids_mrclam_runs_with_the_residual_k():
    """The k fitted for consistency widens every gate; id-free association takes the residual k instead."""
    import json
    from ekfslam_edu.datasets.mrclam import DEFAULT_DATASET
    from ekfslam_edu.runs import mrclam_run
    d = json.loads((DEFAULT_DATASET / "noise.json").read_text())
    known, free = mrclam_run.load_noise(), mrclam_run.load_noise(without_ids=True)
    assert known["k"] == d["recommended"]["k"] and free["k"] == d["consistency"]["k_residual"] < known["k"]
    assert {k: v for k, v in known.items() if k != "k"} == {k: v for k, v in free.items() if k != "k"}
