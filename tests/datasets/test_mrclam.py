"""MR.CLAM: the loader on good and corrupted data, the event stream, truth interpolation, the noise fit
on synthetic data with known parameters, and the ``run`` / ``fit-noise`` commands."""

from __future__ import annotations

import gzip
import os
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from ekfslam_edu.datasets import mrclam
from ekfslam_edu.runs import report
from ekfslam_edu.evaluation import mrclam_fit
from ekfslam_edu.course import mrclam_studies
from ekfslam_edu.runs import commands, fit_noise, mrclam_run
from ekfslam_edu.__main__ import main as cli_main
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.motion import dead_reckoning

HEAD = "# MR.CLAM-like test file\n# Time [s] ...\n"
T0 = 1248444175.0


def _write(folder: Path, name: str, rows, gz=False):
    text = HEAD + "".join(" \t".join(str(c) for c in r) + "\n" for r in rows)
    if gz:
        with gzip.open(folder / (name + ".gz"), "wt") as f:
            f.write(text)
    else:
        (folder / name).write_text(text)


def make_dataset(folder: Path, robots=(1,), gz=True, seed=0):
    """A small synthetic MR.CLAM folder: robot drives a circle, sees 3 landmarks, truth at 100 Hz."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    _write(folder, "Barcodes.dat", [(1, 5), (2, 14), (6, 63), (7, 81), (8, 7)])
    lms = {6: (2.0, 0.0), 7: (0.0, 2.0), 8: (-2.0, 0.0)}
    _write(folder, "Landmark_Groundtruth.dat", [(s, x, y, 0.0001, 0.0001) for s, (x, y) in lms.items()])
    for n in robots:
        t = T0 + 1.0 + np.arange(0, 20, 0.01)
        v, w = 0.1, 0.1
        _write(folder, f"Robot{n}_Odometry.dat", [(f"{a:.3f}", v, w) for a in t], gz)
        tt = T0 + np.arange(0, 22, 0.01)
        ang = w * (tt - t[0])                      # truth: a circle of radius v/w from the origin
        x, y = (v / w) * np.sin(ang), (v / w) * (1 - np.cos(ang))
        _write(folder, f"Robot{n}_Groundtruth.dat",
               [(f"{a:.3f}", f"{b:.6f}", f"{c:.6f}", f"{d:.6f}") for a, b, c, d in zip(tt, x, y, wrap_angle(ang),
                                                                                       strict=True)], gz)
        rows = []
        for k, tm in enumerate(T0 + 1.5 + np.arange(0, 18, 0.5)):
            bc = [63, 81, 7, 14, 99][k % 5]        # 14 is robot 2, 99 is not in Barcodes.dat
            rows.append((f"{tm:.3f}", bc, f"{1.0 + rng.uniform():.3f}", f"{rng.uniform(-0.5, 0.5):.3f}"))
        _write(folder, f"Robot{n}_Measurement.dat", rows, gz)
    return folder


@pytest.fixture(scope="module")
def ds_template(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("template") / "mr", robots=(1, 2))


@pytest.fixture
def ds(tmp_path, ds_template):
    """A fresh copy of the two-robot synthetic folder, for each test to read or corrupt (written once, copied)."""
    return Path(shutil.copytree(ds_template, tmp_path / "mr"))


# ------------------------------------------------------------------ loader
def test_loads_synthetic_and_drops_robots_and_unknown_barcodes(ds):
    rb = mrclam.load_robot(ds, 1)
    assert rb.dropped["robot"] == 36 // 5 + (1 if 36 % 5 > 3 else 0)   # every 5th from k=3 is robot 2
    assert rb.dropped["unknown_barcode"] == sum(1 for k in range(36) if k % 5 == 4)
    assert set(rb.meas_subject.tolist()) <= {6, 7, 8}
    assert rb.meas_t.size == 36 - rb.dropped["robot"] - rb.dropped["unknown_barcode"] - rb.dropped["outside_span"]


def test_plain_and_gz_give_the_same_robot(tmp_path):
    a = mrclam.load_robot(make_dataset(tmp_path / "a", gz=True), 1)
    b = mrclam.load_robot(make_dataset(tmp_path / "b", gz=False), 1)
    np.testing.assert_array_equal(a.odom_t, b.odom_t)
    np.testing.assert_array_equal(a.truth, b.truth)
    np.testing.assert_array_equal(a.meas_r, b.meas_r)


@pytest.mark.slow
def test_bundled_dataset_six_loads_every_robot():
    assert mrclam.robots_in(mrclam.DEFAULT_DATASET) == [1, 2, 3, 4, 5]
    for n in (2, 4, 5):
        rb = mrclam.load_robot(None, n)
        assert len(rb.landmarks) == 15 and rb.meas_t.size > 1000


def test_another_mrclam_dataset_loads_every_robot():
    """Any other MR.CLAM dataset (1-9) the machine has: ``EKFSLAM_MRCLAM_DIR`` names its folder."""
    folder = os.environ.get("EKFSLAM_MRCLAM_DIR")
    if not folder:
        pytest.skip("EKFSLAM_MRCLAM_DIR is not set: no other MR.CLAM dataset to check on this machine")
    robots = mrclam.robots_in(folder)
    assert robots, f"{folder}: no MR.CLAM robots found"
    for n in robots:
        assert len(mrclam.load_robot(folder, n).landmarks) == 15


def test_bundled_robot_counts():
    rb = mrclam.load_robot(None, 3)
    assert rb.meas_t.size == 4348 and rb.dropped["robot"] == 1277 and rb.dropped["unknown_barcode"] == 2
    assert len(rb.landmarks) == 15


def _corrupt(folder: Path, name: str, line_no: int, new_line: str):
    p = folder / name
    with gzip.open(p, "rt") as f:
        lines = f.read().splitlines()
    lines[line_no - 1] = new_line
    with gzip.open(p, "wt") as f:
        f.write("\n".join(lines) + "\n")
    return p


@pytest.mark.parametrize("name,line,new,what", [
    ("Robot1_Odometry.dat.gz", 5, "1248444176.030 0.1", "row 3 (line 5) has 2 cells"),
    ("Robot1_Odometry.dat.gz", 6, "1248444176.040 abc 0.1", "row 4 (line 6), column 'v': 'abc' is not a number"),
    ("Robot1_Odometry.dat.gz", 7, "1248444176.050 nan 0.1", "row 5 (line 7), column 'v' is 'nan'"),
    ("Robot1_Groundtruth.dat.gz", 10, "1248444175.010 0 0 0", "row 8 (line 10): time"),
    ("Robot1_Measurement.dat.gz", 4, "1248444176.500 63 -1.0 0.1", "row 2 (line 4): range -1.0 must be > 0"),
    ("Robot1_Measurement.dat.gz", 5, "1248444177.000 6.5 1.0 0.1", "column 'barcode': '6.5' is not an integer"),
])
def test_corrupt_rows_name_file_and_row(ds, name, line, new, what):
    p = _corrupt(ds, name, line, new)
    with pytest.raises(ValueError) as e:
        mrclam.load_robot(ds, 1)
    assert str(p) in str(e.value) and what in str(e.value)


def test_truncated_gzip_names_the_file(ds):
    p = ds / "Robot1_Groundtruth.dat.gz"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="Robot1_Groundtruth.dat.gz: cannot be read"):
        mrclam.load_robot(ds, 1)


def test_truncated_last_row_names_file_and_row(ds):
    p = ds / "Robot1_Measurement.dat.gz"
    with gzip.open(p, "rt") as f:
        text = f.read()
    with gzip.open(p, "wt") as f:
        f.write(text.rstrip("\n").rsplit(" ", 1)[0])      # last row loses its last cell
    with pytest.raises(ValueError, match=r"Robot1_Measurement.dat.gz: row 36 \(line 38\) has 3 cells"):
        mrclam.load_robot(ds, 1)


def test_missing_robot_lists_robots_present(ds):
    with pytest.raises(ValueError, match=r"no files for robot 4 .*robots present: \[1, 2\]"):
        mrclam.load_robot(ds, 4)


def test_folder_of_neither_layout_names_both(tmp_path):
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(ValueError) as e:
        mrclam.detect_layout(tmp_path)
    assert "encoders.csv" in str(e.value) and "Barcodes.dat" in str(e.value)
    assert mrclam.detect_layout(mrclam.DEFAULT_DATASET) == "mrclam"


# ------------------------------------------------------------------ events and truth
def test_wheel_displacement_formula():
    ds_l, ds_r = mrclam.wheel_displacements(0.2, 0.5, 0.1, wheelbase=0.235)
    assert ds_l == pytest.approx((0.2 - 0.5 * 0.235 / 2) * 0.1)
    assert ds_r == pytest.approx((0.2 + 0.5 * 0.235 / 2) * 0.1)


def test_event_stream_is_ordered_and_reproduces_the_circle(ds):
    rb = mrclam.load_robot(ds, 1)
    s = rb.events()
    assert np.all(np.diff(s.t) > 0)
    assert np.all(np.diff(s.obs_t) >= 0)
    np.testing.assert_array_equal(s.t[s.obs_step], s.obs_t)        # each observation sits on the grid
    # commands (0.1 m/s, 0.1 rad/s) integrated over the stream follow the true circle closely
    poses = dead_reckoning(rb.truth_at(s.t[0]), s.ds_l, s.ds_r, rb.wheelbase)
    err = np.hypot(*(poses[:, :2] - rb.truth_at(s.t)[:, :2]).T)
    assert err.max() < 1e-3
    assert s.ds_l.sum() == pytest.approx((0.1 - 0.1 * 0.235 / 2) * (s.t[-1] - s.t[0]), rel=1e-9)


def test_truth_heading_interpolated_on_the_circle(ds):
    rb = mrclam.load_robot(ds, 1)
    rb.truth_t = np.array([0.0, 1.0])
    rb.truth = np.array([[0.0, 0.0, math.radians(179)], [1.0, 2.0, math.radians(-179)]])
    p = rb.truth_at(0.5)
    assert abs(wrap_angle(p[2] - math.pi)) < 1e-12                # passes 180°, not 0°
    assert p[:2] == pytest.approx([0.5, 1.0])
    with pytest.raises(ValueError, match="inside the Vicon record"):
        rb.truth_at(1.5)


# ------------------------------------------------------------------ the noise fit on synthetic data
def test_measurement_fit_recovers_known_eq10_parameters():
    rng = np.random.default_rng(1)
    r = rng.uniform(0.5, 6.0, 20000)
    sig = np.maximum(0.04 * r, 0.08)
    e = rng.normal(0, sig)
    e[:200] += rng.choice([-1, 1], 200) * 3.0                    # 1 % gross outliers
    fit = mrclam_fit.choose_model(r, e)
    assert fit["model"] == "eq10_floor"
    assert fit["k"] == pytest.approx(0.04, rel=0.05) and fit["sigma_min"] == pytest.approx(0.08, rel=0.05)
    assert fit["outlier_fraction"] == pytest.approx(0.01, abs=0.002)


def test_measurement_fit_prefers_constant_when_data_is_constant():
    rng = np.random.default_rng(2)
    phi = rng.uniform(-0.6, 0.6, 5000)
    fit = mrclam_fit.choose_model(phi, rng.normal(0, 0.01, phi.size))
    assert fit["model"] == "constant" and fit["sigma_min"] == pytest.approx(0.01, rel=0.05)


def test_odometry_fit_recovers_known_k(ds):
    rb = mrclam.load_robot(ds, 1)
    s = rb.events()
    rng = np.random.default_rng(3)
    k_true = 0.3
    # perturb each step's wheel displacements by the model's noise, then make that the truth
    true_l = s.ds_l + rng.normal(0, k_true * np.abs(s.ds_l))
    true_r = s.ds_r + rng.normal(0, k_true * np.abs(s.ds_r))
    poses = dead_reckoning(rb.truth_at(s.t[0]), true_l, true_r, rb.wheelbase)
    rb.truth_t, rb.truth = s.t.copy(), poses
    fit = mrclam_fit.fit_odometry_k(rb, 0.25, s)
    assert fit["k"] == pytest.approx(k_true, rel=0.1)


# ------------------------------------------------------------------ the run and the commands
def test_run_on_synthetic_maps_every_landmark_and_aligns(ds):
    rb = mrclam.load_robot(ds, 1)
    noise = dict(mrclam_run.UNTUNED_NOISE, gate_probability=0.999)
    s = report.summarize(mrclam_run.run_mrclam(rb, noise=noise))
    assert s["markers_mapped"] == 3 == s["markers_total"]
    assert s["landmark_rmse_aligned_m"] <= s["landmark_rmse_m"] + 1e-12   # alignment can only help


JSON_KEYS = {"markers_mapped", "markers_total", "landmark_rmse_m", "landmark_rmse_aligned_m", "pose_rmse_m",
             "pose_rmse_aligned_m", "dead_reckoning_rmse_m", "observations", "rejected", "nis_mean",
             "pose_nees_mean", "seconds"}


def test_run_command_json_keys(ds, tmp_path, capsys):
    js = tmp_path / "out" / "s.json"
    rc = commands.cli([str(ds), "--robot", "2", "--json", str(js), "--out", str(tmp_path / "fig"),
                         "--no-progress"])
    assert rc == 0
    d = json.loads(js.read_text())
    assert JSON_KEYS <= set(d)
    assert d["robot"] == 2 and d["markers_mapped"] == 3
    assert (tmp_path / "fig" / "run_mr_robot2.png").is_file()
    assert "landmark RMSE" in capsys.readouterr().out


def test_run_failure_writes_nothing(ds, tmp_path, capsys):
    _corrupt(ds, "Robot1_Odometry.dat.gz", 5, "garbage")
    js = tmp_path / "s.json"
    rc = commands.cli([str(ds), "--json", str(js), "--out", str(tmp_path / "fig"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: ") and "row 3 (line 5)" in err[0]
    assert not js.exists() and not any((tmp_path / "fig").glob("*.png"))


@pytest.mark.slow
def test_fit_noise_command_writes_a_loadable_noise_file(tmp_path, capsys):
    src = mrclam.DEFAULT_DATASET
    folder = tmp_path / "one"
    folder.mkdir()
    for name in ("Barcodes.dat", "Landmark_Groundtruth.dat", "Robot1_Odometry.dat.gz",
                 "Robot1_Measurement.dat.gz", "Robot1_Groundtruth.dat.gz"):
        shutil.copy(src / name, folder / name)
    out = tmp_path / "noise.json"
    assert cli_main(["fit-noise", str(folder), "--robot", "1", "--out", str(out)]) == 0
    noise = mrclam_run.load_noise(out)
    assert set(noise) == {*mrclam_run.NOISE_KEYS, "gate_probability", *mrclam_run.CALIBRATION_DEFAULTS, "filter"}
    assert noise["filter"] == "invariant" and noise["k"] > json.loads(out.read_text())["consistency"]["k_residual"]
    assert cli_main(["fit-noise", str(folder), "--robot", "3"]) == 2
    assert "robots present: [1]" in capsys.readouterr().err


@pytest.mark.slow
def test_bundled_noise_file_is_what_fit_noise_gives():
    fit = fit_noise.structured(mrclam.DEFAULT_DATASET)        # fit-noise DIR --all-robots
    stored = json.loads((mrclam.DEFAULT_DATASET / "noise.json").read_text())
    assert set(stored["recommended"]) == set(fit["recommended"])
    for key, v in stored["recommended"].items():
        if isinstance(v, str) or v is None:
            assert fit["recommended"][key] == v, key
        else:
            assert fit["recommended"][key] == pytest.approx(v, rel=1e-6), key


@pytest.mark.slow
def test_bundled_robot_one_reaches_its_numbers():
    """Robot 1 with the shipped structured models: honest by component (docs/mrclam_noise_fit.md)."""
    s = report.summarize(mrclam_run.run_mrclam(mrclam.load_robot(None, 1)))
    assert s["markers_mapped"] == 15
    assert 0.5 <= s["heading_nees_mean"] <= 2 and s["heading_vacuous_fraction"] <= 0.01
    assert 1 <= s["position_nees_mean"] <= 4 and s["map_shape_nees_per_dof"] <= 2
    assert s["landmark_pairs_fraction_in_3sigma"] >= 0.9 and s["landmark_rmse_aligned_m"] < 0.06
    assert s["pose_rmse_aligned_m"] < 0.65 * s["dead_reckoning_rmse_m"]
    assert 0 < s["rejected_fraction"] < 0.05


def test_fit_noise_all_robots_refuses_the_one_robot_options(capsys):
    assert cli_main(["fit-noise", str(mrclam.DEFAULT_DATASET), "--all-robots", "--robot", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --robot: not with --all-robots")


def test_run_dispatches_mrclam_folders_and_names_both_layouts(ds, tmp_path, capsys):
    js = tmp_path / "d.json"
    assert cli_main(["run", str(ds), "--robot", "1", "--json", str(js), "--out", str(tmp_path), "--no-progress"]) == 0
    assert JSON_KEYS <= set(json.loads(js.read_text()))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli_main(["run", str(empty), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "encoders.csv" in err[0] and "Barcodes.dat" in err[0]


def test_command_gaps_are_bridged_by_holding_the_command(tmp_path):
    folder = make_dataset(tmp_path / "gap", gz=False)
    p = folder / "Robot1_Odometry.dat"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:500] + lines[560:]) + "\n")      # 0.6 s without commands
    rb = mrclam.load_robot(folder, 1)
    assert rb.odometry_gaps["count"] == 1 and rb.odometry_gaps["longest_s"] == pytest.approx(0.61, abs=1e-6)
    ev = mrclam_studies.hold_versus_stop(rb)
    assert ev["gaps"] == 1 and ev["hold_error_m"] < 1e-3 < 0.05 < ev["stop_error_m"]
    s = rb.events()
    poses = dead_reckoning(rb.truth_at(s.t[0]), s.ds_l, s.ds_r, rb.wheelbase)
    assert np.hypot(*(poses[-1, :2] - rb.truth_at(s.t[-1])[:2])) < 1e-3   # the hold keeps the circle


# ------------------------------------------------------------------ the chapter 08 exercise checks
def test_ch08_checks_pass_the_package(capsys):
    from ekfslam_edu.exercises import ch08_real_robot as ch08
    assert ch08.check_commands_to_wheels(lambda v, w, dt, b: mrclam.wheel_displacements(v, w, dt, b))
    assert ch08.check_fit_k(lambda eps, var1: np.sqrt(np.mean(eps ** 2 / var1)))
    assert capsys.readouterr().out.count("✓") == 2


@pytest.mark.parametrize("wrong,hint", [
    (lambda v, w, dt, b: ((v + w * b / 2) * dt, (v - w * b / 2) * dt), "swapped"),
    (lambda v, w, dt, b: ((v - w * b) * dt, (v + w * b) * dt), "half the wheel base"),
    (lambda v, w, dt, b: (v - w * b / 2, v + w * b / 2), "multiply by dt"),
])
def test_ch08_commands_check_names_typical_mistakes(wrong, hint):
    from ekfslam_edu.exercises import ExerciseFailed
    from ekfslam_edu.exercises import ch08_real_robot as ch08
    with pytest.raises(ExerciseFailed, match=hint):
        ch08.check_commands_to_wheels(wrong)


@pytest.mark.parametrize("wrong,hint", [
    (lambda eps, var1: np.mean(eps ** 2 / var1), "k²"),
    (lambda eps, var1: np.sqrt(np.mean(eps ** 2) / np.mean(var1)), "window by window"),
])
def test_ch08_fit_k_check_names_typical_mistakes(wrong, hint):
    from ekfslam_edu.exercises import ExerciseFailed
    from ekfslam_edu.exercises import ch08_real_robot as ch08
    with pytest.raises(ExerciseFailed, match=hint):
        ch08.check_fit_k(wrong)


def test_range_scale_recovers_a_known_scale_bias(ds):
    rb = mrclam.load_robot(ds, 1)
    res = mrclam_fit.measurement_residuals(rb)
    r_true = res["r"] - res["e_r"]
    rng = np.random.default_rng(4)
    rb.meas_r = r_true / 1.02 + rng.normal(0, 0.002, r_true.size)   # ranges 2 % short
    assert mrclam_studies.range_scale(rb) == pytest.approx(1.02, abs=0.003)


# ------------------------------------------------------------------ systematic errors (calibration)
# a 1.2 % scale within 0.002 needs 20 000 ranges (9 seeds in 10 at 20 000, 8 at 5000); 5000 are enough to find
# no scale, or no bias, where there is none (10 seeds in 10)
@pytest.mark.parametrize("offset,scale,model,n", [(-0.06, 0.012, "offset_scale", 20000), (-0.06, 0.0, "offset", 5000),
                                                  (0.0, 0.0, "none", 5000)])
def test_bias_fit_recovers_known_offset_and_scale(offset, scale, model, n):
    rng = np.random.default_rng(5)
    r = rng.uniform(0.5, 6.0, n)
    e = offset + scale * r + rng.normal(0, np.maximum(0.04 * r, 0.08))
    e[:n // 200] += 3.0                                           # a few gross outliers (0.5 %)
    fit = mrclam_fit.fit_bias_model(r, e)
    assert fit["model"] == model
    assert fit["offset"] == pytest.approx(offset, abs=0.004) and fit["scale"] == pytest.approx(scale, abs=0.002)


def _wavy_commands(rb):
    """Commands that change (a latency is invisible on the constant circle)."""
    t = rb.odom_t
    rb.v, rb.omega = 0.15 + 0.1 * np.sin(0.9 * t), 0.4 * np.sin(0.6 * t + 1.0)
    return rb


def test_command_fit_recovers_known_latency_and_speed_scale(ds):
    rb = _wavy_commands(mrclam.load_robot(ds, 1))
    moved = rb.calibrated(latency_s=0.2, speed_scale=0.9, turn_scale=0.9).events()   # what the robot did
    rng = np.random.default_rng(6)
    true_l = moved.ds_l + rng.normal(0, 0.05 * np.abs(moved.ds_l))
    true_r = moved.ds_r + rng.normal(0, 0.05 * np.abs(moved.ds_r))
    rb.truth_t, rb.truth = moved.t.copy(), dead_reckoning(rb.truth_at(moved.t[0]), true_l, true_r, rb.wheelbase)
    fit = mrclam_fit.fit_command_model(rb, 0.25)
    assert fit["model"] == "latency_speed"
    assert fit["latency_s"] == pytest.approx(0.2, abs=0.01) and fit["speed_scale"] == pytest.approx(0.9, abs=0.01)
    assert fit["candidates"]["none"]["k"] > 2 * fit["candidates"]["latency_speed"]["k"]


def test_calibrated_robot_takes_the_systematic_errors_out(ds):
    rb = mrclam.load_robot(ds, 1)
    c = rb.calibrated(latency_s=0.2, speed_scale=0.9, turn_scale=1.1, range_offset=-0.05, range_scale=0.01,
                      bearing_offset=0.02, bearing_scale=-0.01)
    np.testing.assert_allclose(c.odom_t, rb.odom_t + 0.2)
    np.testing.assert_allclose(c.v, 0.9 * rb.v)
    np.testing.assert_allclose(c.omega, 1.1 * rb.omega)
    np.testing.assert_allclose(c.meas_r, rb.meas_r - (-0.05 + 0.01 * rb.meas_r))
    np.testing.assert_allclose(c.meas_phi, rb.meas_phi - (0.02 - 0.01 * rb.meas_phi))
    np.testing.assert_array_equal(rb.calibrated().meas_r, rb.meas_r)          # the defaults change nothing
    with pytest.raises(ValueError, match="speed_scale"):
        rb.calibrated(speed_scale=0.0)
    with pytest.raises(ValueError, match="range_offset"):
        rb.calibrated(range_offset=float("nan"))


def test_run_applies_the_noise_files_calibration(ds):
    rb = mrclam.load_robot(ds, 1)
    res = mrclam_fit.measurement_residuals(rb)
    rb.meas_r = (res["r"] - res["e_r"]) - 0.1                     # every range 10 cm short, no noise
    rb.meas_phi = wrap_angle(res["phi"] - res["e_phi"])            # bearings exact
    noise = dict(mrclam_run.UNTUNED_NOISE, gate_probability=None)
    plain = report.summarize(mrclam_run.run_mrclam(rb, noise=noise))
    fixed = mrclam_run.run_mrclam(rb, noise=dict(noise, range_offset=-0.1))
    np.testing.assert_allclose(fixed.stream.obs_r, rb.meas_r + 0.1)
    assert report.summarize(fixed)["landmark_rmse_m"] < plain["landmark_rmse_m"] / 3


def test_noise_file_without_calibration_changes_nothing_and_bad_values_are_named(tmp_path):
    p = tmp_path / "n.json"
    rec = {k: 0.1 for k in mrclam_run.NOISE_KEYS}
    p.write_text(json.dumps({"recommended": rec}))
    assert {k: mrclam_run.load_noise(p)[k] for k in mrclam_run.CALIBRATION_DEFAULTS} == mrclam_run.CALIBRATION_DEFAULTS
    p.write_text(json.dumps({"recommended": dict(rec, latency_s="0.2")}))
    with pytest.raises(ValueError, match="latency_s"):
        mrclam_run.load_noise(p)


@pytest.mark.slow
def test_fit_robot_rule_is_the_one_with_most_measurements():
    assert mrclam_fit.choose_fit_robot(mrclam.DEFAULT_DATASET) == 3            # 4348 vs robot 1's 1534


@pytest.mark.slow
def test_cross_robot_table_runs_every_fit_on_every_robot(ds):
    table = fit_noise.cross_robot(ds)
    assert set(table) == {1, 2} and all(set(runs) == {1, 2} for runs in table.values())
    own = report.summarize(mrclam_run.run_mrclam(mrclam.load_robot(ds, 2),
                                                     noise=fit_noise.fit_robot(mrclam.load_robot(ds, 2))["recommended"]))
    assert table[2][2]["landmark_rmse_aligned_m"] == own["landmark_rmse_aligned_m"]     # the diagonal is fitted on itself
    assert "others: landmark aligned median" in fit_noise.format_cross_robot(table)
