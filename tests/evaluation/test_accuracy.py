"""The front end's accuracy against the bundled run's ground truth."""

import numpy as np
import pytest

from ekfslam_edu.evaluation import accuracy


@pytest.mark.slow
def test_detection_report_on_part_of_the_bundled_run():
    from ekfslam_edu.datasets.room import load_run
    run = load_run()
    rep = accuracy.detection_report(run, frames=range(0, run.n_frames, 10))
    assert rep["rate_within"] >= 0.95
    assert rep["near"]["range_median"] <= 0.02
    # the bundled camera's errors are mostly a bias (data/README.md: mount pose, latency, edge bias), the
    # ranges 0.4-1 % long, growing with range: measured here as the median signed relative error per bin
    err = rep["errors"]
    rel = err.range_error / err.r_true
    near, mid, far = ((err.r_true >= lo) & (err.r_true < hi) for lo, hi in ((0.5, 1.0), (1.0, 1.5), (1.5, 2.0)))
    bias = [float(np.median(rel[m])) for m in (near, mid, far)]
    assert 0.002 < bias[0] < bias[1] < bias[2] < 0.015, bias
    assert rep["false_positives"] == 0
    assert sum(rep["in_view"]) > 100


def test_markers_in_view_of_many_frames_is_markers_in_view_of_each():
    """The report tests every frame in one projection: the same ids, order and ranges as the camera's
    per-frame markers_in_view, for markers ahead, behind, beside and across the image border."""
    from ekfslam_edu.vision.camera import Camera, markers_in_view, markers_in_view_batch, mount_transform
    K = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
    cam = Camera(K=K, dist=[0.05, -0.02, 0.0, 0.0, 0.0], width=640, height=480,
                 T_rc=mount_transform(height=0.25, pitch=0.35, forward=0.1))
    rng = np.random.default_rng(11)
    markers = {int(i): rng.uniform(-4.0, 4.0, 2) for i in rng.choice(1000, 15, replace=False)}
    poses = np.column_stack([rng.uniform(-1, 1, (60, 2)), rng.uniform(-np.pi, np.pi, 60)])
    got = markers_in_view_batch(cam, poses, markers, 0.05)
    want = [markers_in_view(cam, p, markers, 0.05) for p in poses]
    assert got == want
    counts = [len(v) for v in want]
    assert max(counts) >= 3 and min(counts) == 0                   # some frames see several, some none
    assert markers_in_view_batch(cam, poses[:2], {}, 0.05) == [[], []]
