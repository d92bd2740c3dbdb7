"""The MR.CLAM files read a whole column at a time (mrclam_files.read_table) give exactly the tables of the
cell-by-cell reading (mrclam_files.read_cells), and any file that is not plainly valid gets its error."""

from __future__ import annotations

import numpy as np
import pytest

from ekfslam_edu.datasets import mrclam, mrclam_files

COLUMNS = ("t", "barcode", "r", "phi")
INTEGER = ("barcode",)


def same_table(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        # bit for bit: the same doubles, not merely close ones
        np.testing.assert_array_equal(a[k].view(np.uint64) if a[k].dtype == float else a[k],
                                      b[k].view(np.uint64) if b[k].dtype == float else b[k], err_msg=k)


# The two long tables (robot 1's odometry and Vicon truth, about 50 000 rows each) are slow-marked: the quick loop
# reads their first 2000 lines both ways (robot 2's, tests/runs/test_bench.py) and the three short tables whole.
@pytest.mark.parametrize("stem, columns, integer", [
    pytest.param("Robot1_Odometry", ("t", "v", "omega"), (), marks=pytest.mark.slow),
    pytest.param("Robot1_Groundtruth", ("t", "x", "y", "theta"), (), marks=pytest.mark.slow),
    ("Robot1_Measurement", COLUMNS, INTEGER), ("Barcodes", ("subject", "barcode"), ("subject", "barcode")),
    ("Landmark_Groundtruth", ("subject", "x", "y", "x_std", "y_std"), ("subject",))])
def test_the_bundled_files_read_column_wise_are_the_cell_by_cell_tables(stem, columns, integer):
    path = mrclam_files.find_dat(mrclam.DEFAULT_DATASET, stem)
    text = mrclam_files.read_text(path)
    same_table(mrclam_files.read_table(text, path, columns, integer), mrclam_files.read_cells(text, path, columns, integer))


VALID = ["# a header\n# t barcode r phi\n\n1248272272.841 14 1.5 -0.25\n",
         "1.0\t14\t.5\t5.\r\n# a comment in the middle\r\n2.0  +7  1e-3   -0\r\n   \n3 0 2.5E+1 1e-320\n",
         "  1.000000000000000000001 2 0.1000000000000000055511151231257827 -3.141592653589793   \n"]


@pytest.mark.parametrize("text", VALID)
def test_plain_texts_give_the_same_table(text):
    same_table(mrclam_files.read_table(text, "f.dat", COLUMNS, INTEGER),
               mrclam_files.read_cells(text, "f.dat", COLUMNS, INTEGER))


BAD = ["1.0 14 1_0 0.1\n", "1.0 14 nan 0.1\n", "1.0 14 0x10 0.1\n", "1.0 14 1e999 0.1\n", "1.0 14 1.5\n",
       "1.0 14 1.5 0.1 7\n", "1.0 14 200 0.1\n", "1.0 14.0 1.5 0.1\n", "1.0 99999999999999999999 1.5 0.1\n",
       "1.0 -1 1.5 0.1\n", "# only comments\n\n", "1.0 14 1.5 0.1\n2.0 3 \x1f1.5 0.1\n", "1.0 14 ١ 0.1\n",
       "1.0 14 1.5 0.1\n-5 14 1.5 0.1\n"]


@pytest.mark.parametrize("text", BAD)
def test_a_bad_text_gets_the_cell_by_cell_error(text):
    try:
        mrclam_files.read_cells(text, "f.dat", COLUMNS, INTEGER)
        expected = None
    except ValueError as exc:
        expected = str(exc)
    if expected is None:                      # accepted cell by cell (\x1f is whitespace to str.split)
        same_table(mrclam_files.read_table(text, "f.dat", COLUMNS, INTEGER),
                   mrclam_files.read_cells(text, "f.dat", COLUMNS, INTEGER))
        return
    with pytest.raises(ValueError) as got:
        mrclam_files.read_table(text, "f.dat", COLUMNS, INTEGER)
    assert str(got.value) == expected and "f.dat" in expected
