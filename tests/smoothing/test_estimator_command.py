"""``run --estimator ekf|batch|isam2``: the same summary keys, export files and printed lines for each
estimator; bad combinations are one error line and leave nothing."""

from __future__ import annotations

import json

import pytest
from command_checking import command_fails, tree
from room_prefix import room_prefix

pytest.importorskip("gtsam", reason="gtsam has no wheel for this Python: the smoothers are skipped")

from ekfslam_edu.__main__ import main  # noqa: E402
from ekfslam_edu.runs import export  # noqa: E402
from ekfslam_edu.util import atomic  # noqa: E402


@pytest.fixture(scope="module")
def short_room(tmp_path_factory):
    """The room run's first 30 s (a fifth of it): enough for the smoothers to beat the filter."""
    return room_prefix(tmp_path_factory.mktemp("room") / "room", 30.0)


def run(tmp_path, capfd, estimator, room):
    d = tmp_path / estimator
    argv = ["run", str(room), "--observations", "--no-progress", "--out", str(d), "--json", str(d / "s.json"),
            "--export", str(d / "exp"), "--estimator", estimator]
    assert main(argv) == 0
    out = capfd.readouterr().out
    return json.loads((d / "s.json").read_text()), out, d


def test_each_estimator_gives_the_same_keys_lines_and_files(tmp_path, capfd, short_room):
    ekf, ekf_out, _ = run(tmp_path, capfd, "ekf", short_room)
    for estimator in ("batch", "isam2"):
        s, out, d = run(tmp_path, capfd, estimator, short_room)
        assert sorted(s) == sorted(ekf), estimator
        assert [line.split(":")[0] for line in out.splitlines()] == [line.split(":")[0] for line in ekf_out.splitlines()]
        assert f"{estimator} smoother (GTSAM)" in s["source"] and s["nis_mean"] is None
        assert s["observations"] == ekf["observations"] and s["markers_mapped"] == ekf["markers_mapped"]
        assert s["pose_rmse_m"] < ekf["pose_rmse_m"]                # the smoother uses every observation for every pose
        assert sorted(p.name for p in (d / "exp").iterdir()) == sorted((*export.FILES, atomic.MANIFEST))
        assert (d / f"run_room_{estimator}.png").is_file()


def test_a_smoother_needs_known_ids(tmp_path, capfd):
    before = tree(tmp_path)
    command_fails(capfd, ["run", "--observations", "--no-progress", "--out", str(tmp_path / "o"), "--estimator",
                          "batch", "--association", "nn"], "--estimator batch", "known ids")
    command_fails(capfd, ["run", "--observations", "--no-progress", "--out", str(tmp_path / "o"), "--estimator",
                          "ukf"], "--estimator")
    assert tree(tmp_path) == before
