"""The benchmark compares like with like (timings themselves are printed by `python -m ekfslam_edu bench`)."""

import gzip

import numpy as np

from ekfslam_edu.datasets import mrclam, mrclam_files
from ekfslam_edu.runs import bench, bench_run


def first_rows(dest, robot, rows=2000):
    """The bundled dataset's five tables for ``robot``, each cut to its first ``rows`` lines, in ``dest``."""
    src = mrclam.DEFAULT_DATASET
    for stem in bench_run.TABLES:
        name = stem if stem[0] in "BL" else f"Robot{robot}_{stem}"
        path = mrclam_files.find_dat(src, name)
        text = mrclam_files.read_text(path)
        cut = "".join(text.splitlines(keepends=True)[:rows])
        if path.name.endswith(".gz"):
            with gzip.open(dest / path.name, "wt", encoding="ascii") as f:
                f.write(cut)
        else:
            (dest / path.name).write_text(cut, encoding="ascii")
    return dest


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


def test_run_benchmark_reads_the_same_tables_both_ways_and_states_its_verdict(tmp_path):
    """The tables' first 2000 lines (gzipped where the bundled file is) show the two readings agree; that the
    whole bundled files agree is tests/datasets/test_mrclam_files_fast.py's."""
    fast, slow = bench_run.parse_ratio(first_rows(tmp_path, 2), 2)     # asserts the tables agree
    assert fast > 0 and slow > 0
    phases = {k: 0.5 for k, _ in bench_run.PHASES} | {"dead_reckoning": 0.1, "parse_columns": fast,
                                                     "parse_cells": slow}
    text = bench_run.format_phases(phases | {"command_wall": 2.5, "command_cpu": 2.4}, 2)
    assert "robot 2" in text and "NOT met" in text and len(text.splitlines()) == 4 + len(bench_run.PHASES)
    assert "NOT met" not in bench_run.format_phases(phases | {"command_wall": 1.5, "command_cpu": 1.4}, 2)
