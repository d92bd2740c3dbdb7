"""The benchmark compares like with like (timings themselves are printed by `python -m ekfslam_edu bench`)."""

import numpy as np

from ekfslam_edu.runs import bench, bench_run


def test_benchmarked_filters_hold_the_same_map_and_their_timed_steps_are_the_same_math():
    fast, book = bench.build_filters(30, seed=1)
    assert fast.landmark_ids == book.landmark_ids == list(range(30))
    np.testing.assert_allclose(fast.mean, book.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.cov, book.cov, rtol=0, atol=1e-12)
    step_fast, step_book = bench.timed_step(fast, 15), bench.timed_step(book, 15)
    cov0 = fast.cov
    for _ in range(5):
        step_fast()
        step_book()
    assert fast.state_dim == book.state_dim == 3 + 2 * 30          # the map size stays N while timing
    assert not np.allclose(fast.cov, cov0)                         # the timed step really updates Σ
    np.testing.assert_allclose(fast.mean, book.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.cov, book.cov, rtol=0, atol=1e-9)


def test_downdate_table_times_every_kernel_as_a_multiple_of_one_copy():
    rows = bench.downdate_cost([2, 20], min_seconds=0.0)
    assert [r["N"] for r in rows] == [2, 20] and [r["n"] for r in rows] == [7, 43]
    for r in rows:
        assert r["copy"] > 0
        assert all(r[k] > 0 for k in ("symmetric_downdate", "P -= W @ W.T", "2 × dger"))
    table = bench.format_downdate_table(rows)
    assert "symmetric_downdate" in table and "2 × dger" in table and len(table.splitlines()) == 5


def test_run_benchmark_reads_the_same_tables_both_ways_and_states_its_verdict():
    fast, slow = bench_run.parse_ratio(bench_run.mrclam.DEFAULT_DATASET, 2)     # asserts the tables agree
    assert fast > 0 and slow > 0
    phases = {k: 0.5 for k, _ in bench_run.PHASES} | {"dead_reckoning": 0.1, "parse_columns": fast,
                                                     "parse_cells": slow}
    text = bench_run.format_phases(phases | {"command_wall": 2.5, "command_cpu": 2.4}, 2)
    assert "robot 2" in text and "NOT met" in text and len(text.splitlines()) == 4 + len(bench_run.PHASES)
    assert "NOT met" not in bench_run.format_phases(phases | {"command_wall": 1.5, "command_cpu": 1.4}, 2)
