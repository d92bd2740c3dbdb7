"""The front end's accuracy against the bundled run's ground truth."""

import numpy as np
import pytest

from ekfslam_edu import accuracy


@pytest.mark.slow
def test_detection_report_on_part_of_the_bundled_run():
    from ekfslam_edu.datasets import load_run
    run = load_run()
    rep = accuracy.detection_report(run, frames=range(0, run.n_frames, 10))
    assert rep["rate_within"] >= 0.95
    assert rep["near"]["range_median"] <= 0.02
    # no range bias: the median signed error within 1.5 m is well under a millimetre
    err = rep["errors"]
    near = err.r_true <= 1.5
    assert abs(np.median(err.range_error[near])) < 0.001
    assert rep["false_positives"] == 0
    assert sum(rep["in_view"]) > 100
