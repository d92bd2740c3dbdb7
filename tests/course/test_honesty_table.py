"""Chapter 09's generated file (``data/mrclam6/chapter09_table.json``): fresh for today's ``noise.json``, refused
when stale, and regenerated row for row by the functions the chapter names."""

import json
import math

import numpy as np
import pytest

from ekfslam_edu.course import honesty
from ekfslam_edu.util.cli import run_command


def test_the_shipped_table_is_made_for_todays_noise_and_holds_every_row():
    t = honesty.table()
    pairs = [(r["remedy"], r["robot"]) for r in t["rows"]]
    assert pairs == [(name, n) for name in honesty.TABLE_REMEDIES for n in honesty.TABLE_ROBOTS]
    assert set(honesty.TABLE_REMEDIES) <= set(honesty.REMEDIES)
    for r in t["rows"]:
        assert all(math.isfinite(r[k]) for k in honesty.ROW_KEYS), r
    assert set(t["bias_left"]) == set(honesty.TABLE_ROBOTS)
    for fits in t["bias_left"].values():
        assert {fits["range"]["model"], fits["bearing"]["model"]} <= {"none", "offset", "offset_scale"}


def _copy(tmp_path, **changes):
    d = json.loads(honesty.TABLE_FILE.read_text(encoding="utf-8"))
    d.update(changes)
    path = tmp_path / "chapter09_table.json"
    path.write_text(json.dumps(d), encoding="utf-8")
    return path


@pytest.mark.parametrize("changes, says", [
    ({"noise_sha256": "0" * 64}, "made for another noise.json"),
    ({"span_s": 200.0}, "made for span_s 200.0, not 300.0"),
    ({"robots": [1, 3]}, r"made for robots \[1, 3\]"),
    ({"remedies": ["EKF (residual fit)"]}, "made for remedies"),
])
def test_a_stale_table_is_refused_and_names_the_command_that_regenerates_it(tmp_path, changes, says):
    with pytest.raises(ValueError, match=says + ".*regenerate it with python -m ekfslam_edu.course.honesty"):
        honesty.table(_copy(tmp_path, **changes))


def test_a_missing_or_broken_table_says_how_to_write_it(tmp_path):
    with pytest.raises(ValueError, match="missing; write it with python -m ekfslam_edu.course.honesty"):
        honesty.table(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"rows": [', encoding="utf-8")
    with pytest.raises(ValueError, match="not valid JSON"):
        honesty.table(bad)


def test_the_digest_ignores_line_endings_and_sees_a_changed_value(tmp_path):
    text = honesty.mrclam_run.DEFAULT_NOISE_FILE.read_text(encoding="utf-8")
    crlf = tmp_path / "crlf.json"
    crlf.write_bytes(text.replace("\n", "\r\n").encode("utf-8"))
    assert honesty.noise_digest(crlf) == honesty.noise_digest()
    d = json.loads(text)
    d["recommended"]["k"] *= 1.01
    other = tmp_path / "other.json"
    other.write_text(json.dumps(d), encoding="utf-8")
    assert honesty.noise_digest(other) != honesty.noise_digest()


def test_the_command_refuses_bad_arguments_in_one_line(tmp_path, capsys):
    assert run_command(honesty.cli, ["--out", str(tmp_path)]) == 2
    assert run_command(honesty.cli, ["--bogus"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and err[0].startswith("error: --out") and "is a folder" in err[0]
    assert err[1].startswith("error: unrecognized arguments: --bogus")


@pytest.mark.slow
def test_one_row_and_one_bias_fit_regenerate_to_the_shipped_numbers():
    # robot 1, never fitted on, with run's default: a full 300 s run at the data's rate, and chapter 08's bias fit
    name, n = "structured models (run's default)", honesty.TEST_ROBOT
    shipped = next(r for r in honesty.table()["rows"] if (r["remedy"], r["robot"]) == (name, n))
    again = honesty.remedy_row(name, n)
    for k in honesty.ROW_KEYS:
        assert again[k] == pytest.approx(shipped[k], rel=1e-6, abs=0), k
    fits, want = honesty.bias_left(n), honesty.table()["bias_left"][n]
    for part in ("range", "bearing"):
        assert fits[part]["model"] == want[part]["model"]
        np.testing.assert_allclose([fits[part]["offset"], fits[part]["scale"]],
                                   [want[part]["offset"], want[part]["scale"]], rtol=1e-6, atol=1e-12)
