"""The benchmark compares like with like (timings themselves are printed by `python -m ekfslam_edu bench`)."""

import numpy as np

from ekfslam_edu import bench


def test_benchmark_filters_hold_the_same_map_and_steps_keep_its_size():
    fast, book = bench.build_filters(30, seed=1)
    np.testing.assert_allclose(fast.mean, book.mean, atol=1e-12)
    np.testing.assert_allclose(fast.cov, book.cov, atol=1e-12)
    step_fast, step_book = bench._step(fast, 15), bench._step(book, 15)
    for _ in range(5):
        step_fast()
        step_book()
    assert fast.state_dim == book.mean.size == 3 + 2 * 30
    np.testing.assert_allclose(fast.cov, book.cov, atol=1e-9)   # the timed steps are the same math


def test_benchmark_rows_report_consistent_ratios():
    rows = bench.benchmark([4, 8], min_repeats=2, min_seconds=0.0)
    assert [r["N"] for r in rows] == [4, 8] and [r["n"] for r in rows] == [11, 19]
    for r in rows:
        assert r["speedup"] == r["textbook"] / r["ekfslam"]
        assert r["floor_multiple"] == r["ekfslam"] / r["copy"]
    table = bench.format_table(rows)
    assert table.splitlines()[0].split()[:2] == ["N", "state"] and len(table.splitlines()) == 4
