"""One test per class of fault a user can feed the commands: each must end in exit status 2 and one line
``error: <file or argument>: <what>`` on stderr that names the file or argument — never a traceback, a
half-written file, or a confident summary with exit 0. Corruptions are made in small temporary copies of
the bundled run (CSV/JSON copied, frames linked)."""

import json
import os
import shutil

import cv2
import numpy as np
import pytest

from ekfslam_edu.__main__ import main
from ekfslam_edu.datasets.room import DEFAULT_RUN, load_run
from ekfslam_edu.util.atomic import MANIFEST

N_FRAMES = 20


SECONDS = 10.0


def small_run(tmp_path, n_frames=N_FRAMES, name="run"):
    """The bundled run's CSV/JSON with its first ``n_frames`` frames (linked, not copied), the encoders and the
    truth cut to their first ``SECONDS`` (501 rows each, t = 0 … 10 s; the frames span 2 s)."""
    dst = tmp_path / name
    (dst / "frames").mkdir(parents=True)
    for f in ("camera.json", "markers.csv", "robot.json"):
        shutil.copy(DEFAULT_RUN / f, dst / f)
    for f in ("encoders.csv", "ground_truth.csv"):
        header, *rows = (DEFAULT_RUN / f).read_text().splitlines()
        (dst / f).write_text("\n".join([header] + [r for r in rows if float(r.split(",")[0]) <= SECONDS]) + "\n")
    lines = (DEFAULT_RUN / "frames.csv").read_text().splitlines()[: n_frames + 1]
    (dst / "frames.csv").write_text("\n".join(lines) + "\n")
    for line in lines[1:]:
        f = line.split(",")[2]
        os.symlink(DEFAULT_RUN / f, dst / f)
    obs = (DEFAULT_RUN / "observations.csv").read_text().splitlines()
    keep = [obs[0]] + [ln for ln in obs[1:] if int(ln.split(",")[0]) < n_frames]
    (dst / "observations.csv").write_text("\n".join(keep) + "\n")
    return dst


def rewrite(path, fn):
    """Rewrite a CSV's data rows: ``fn(rows)`` gets and returns the list of row strings (header excluded)."""
    header, *rows = path.read_text().splitlines()
    path.write_text("\n".join([header] + fn(rows)) + "\n")


def fails(capsys, argv, *names):
    """Run the command; it must exit 2 with exactly one ``error:`` line naming every one of ``names``."""
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, (code, err)
    assert len(err) == 1 and err[0].startswith("error: "), err
    for n in names:
        assert n in err[0], (n, err[0])
    return err[0]


def run_args(d, tmp_path, *extra):
    return ["run", str(d), "--observations", "--out", str(tmp_path / "fig"), "--no-progress", *extra]


# ------------------------------------------------------------------ the run as a whole
@pytest.mark.slow
def test_the_small_copy_runs(tmp_path, capsys):
    d = small_run(tmp_path)
    assert main(run_args(d, tmp_path, "--json", str(tmp_path / "s.json"))) == 0
    assert (tmp_path / "fig" / "run_run.png").stat().st_size > 10_000
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["observations"] == sum(1 for _ in open(d / "observations.csv")) - 1


def test_encoders_and_truth_shorter_than_the_frames(tmp_path, capsys):
    d = small_run(tmp_path)
    for f in ("encoders.csv", "ground_truth.csv"):
        rewrite(d / f, lambda rows: rows[:20])                # 0.4 s of odometry, frames over 2 s
    fails(capsys, run_args(d, tmp_path), "frames.csv", "row 5", "outside the encoders' span")


def test_frame_and_observation_times_shifted(tmp_path, capsys):
    d = small_run(tmp_path)
    rewrite(d / "frames.csv", lambda rows: [f"{r.split(',')[0]},{float(r.split(',')[1]) - 5:.3f},{r.split(',')[2]}"
                                            for r in rows])
    fails(capsys, run_args(d, tmp_path), "frames.csv", "row 1", "outside")
    d2 = small_run(tmp_path, name="run2")
    rewrite(d2 / "observations.csv", lambda rows: [",".join([c[0], f"{float(c[1]) + 0.05:.3f}", *c[2:]])
                                                   for c in (r.split(",") for r in rows)])
    fails(capsys, run_args(d2, tmp_path), "observations.csv", "row 1", "frame")


def test_truth_on_another_clock(tmp_path, capsys):
    d = small_run(tmp_path)
    rewrite(d / "ground_truth.csv", lambda rows: [f"{float(r.split(',')[0]) + 0.5:.3f}," + r.split(",", 1)[1]
                                                  for r in rows])
    msg = fails(capsys, run_args(d, tmp_path), "ground_truth.csv", "row 1", "offset +0.5")
    assert "vs" not in msg                                    # says what differs, not "(501 vs 501 rows)"
    d2 = small_run(tmp_path, name="run2")
    rewrite(d2 / "ground_truth.csv", lambda rows: rows[::2])
    fails(capsys, run_args(d2, tmp_path), "ground_truth.csv", "251 rows", "501 rows")


def test_an_impossible_encoder_increment(tmp_path, capsys):
    d = small_run(tmp_path)
    # one sample's left count jumps by 100,000 ticks (and stays there: cumulative counts)
    rewrite(d / "encoders.csv", lambda rows: [",".join([c[0], str(int(c[1]) + (100_000 if k >= 399 else 0)), c[2]])
                                              for k, c in enumerate(r.split(",") for r in rows)])
    fails(capsys, run_args(d, tmp_path), "encoders.csv", "row 400", "ticks_l", "max_wheel_speed")
    rb = json.loads((d / "robot.json").read_text())
    del rb["max_wheel_speed"]
    (d / "robot.json").write_text(json.dumps(rb))
    fails(capsys, run_args(d, tmp_path), "robot.json", "max_wheel_speed")


def test_a_cut_short_last_row(tmp_path, capsys):
    d = small_run(tmp_path)
    text = (d / "encoders.csv").read_text()
    (d / "encoders.csv").write_text(text[:-3])                # "…,100" + "17\n" lost: two digits and the line end
    fails(capsys, run_args(d, tmp_path), "encoders.csv", "row 501", "cut short")


def test_a_binary_csv(tmp_path, capsys):
    d = small_run(tmp_path)
    p = d / "ground_truth.csv"
    p.write_bytes(p.read_bytes()[:200] + bytes(range(128, 256)) + b"\n")
    fails(capsys, run_args(d, tmp_path), "ground_truth.csv", "row", "UTF-8")
    p.write_bytes(b"t,x,y,theta\n0.0,\x00\x01\x02\n")
    fails(capsys, run_args(d, tmp_path), "ground_truth.csv", "row 1", "NUL")


def test_one_encoder_row(tmp_path, capsys):
    d = small_run(tmp_path, n_frames=1)
    for f in ("encoders.csv", "ground_truth.csv"):
        rewrite(d / f, lambda rows: rows[:1])
    fails(capsys, run_args(d, tmp_path), "encoders.csv", "one sample")


def test_header_only_markers(tmp_path, capsys):
    d = small_run(tmp_path)
    (d / "markers.csv").write_text("id,x,y,yaw\n")
    fails(capsys, run_args(d, tmp_path), "markers.csv", "no markers")


@pytest.mark.parametrize("K, what", [
    ([[0, 0, 0], [0, 0, 0], [0, 0, 1]], "focal"),               # zero / singular
    ([[-560, 0, 322.7], [0, 561.12, 237.4], [0, 0, 1]], "focal"),
    ([[560, 0, 322.7], [0, 561.12, 237.4], [0, 0, 0]], "no skew"),
    ([[560, 0, 2000], [0, 561.12, 237.4], [0, 0, 1]], "principal point"),
])
def test_an_improper_camera_matrix(tmp_path, capsys, K, what):
    d = small_run(tmp_path)
    cam = json.loads((d / "camera.json").read_text())
    cam["K"] = K
    (d / "camera.json").write_text(json.dumps(cam))
    fails(capsys, run_args(d, tmp_path), "camera.json", "'K'", what)


def test_a_reflected_mount(tmp_path, capsys):
    d = small_run(tmp_path)
    cam = json.loads((d / "camera.json").read_text())
    T = np.array(cam["T_rc"])
    T[:, 0] *= -1                                             # image x flipped: det -1, still orthonormal
    cam["T_rc"] = T.tolist()
    (d / "camera.json").write_text(json.dumps(cam))
    fails(capsys, run_args(d, tmp_path), "camera.json", "'T_rc'", "det")


def _replace_frame(d, k, img):
    p = d / "frames" / f"{k:06d}.jpg"
    p.unlink()
    if img is None:
        p.write_bytes(b"not a jpeg")
    else:
        assert cv2.imwrite(str(p), img)
    return p


def test_frames_of_another_size(tmp_path, capsys):
    d = small_run(tmp_path)
    crop = cv2.imread(str(DEFAULT_RUN / "frames" / "000000.jpg"), cv2.IMREAD_GRAYSCALE)[:400, :600]
    _replace_frame(d, 0, crop)
    fails(capsys, run_args(d, tmp_path), "000000.jpg", "600x400", "640x480")        # at load
    d2 = small_run(tmp_path, name="run2")
    _replace_frame(d2, 15, crop)                                                     # found during the run
    fails(capsys, ["run", str(d2), "--out", str(tmp_path / "fig"), "--no-progress"], "000015.jpg", "600x400")
    assert not (tmp_path / "fig" / "run_run2.png").exists()


def test_an_unreadable_frame_during_the_run(tmp_path, capsys):
    d = small_run(tmp_path)
    _replace_frame(d, 12, None)
    fails(capsys, ["run", str(d), "--out", str(tmp_path / "fig"), "--no-progress"], "000012.jpg", "cannot be read")


def test_a_cut_short_frame(tmp_path, capsys):
    d = small_run(tmp_path)
    p = d / "frames" / "000009.jpg"
    data = p.read_bytes()
    p.unlink()
    p.write_bytes(data[: len(data) // 2])                     # decodes without an error, grey below the cut
    fails(capsys, ["run", str(d), "--out", str(tmp_path / "fig"), "--no-progress"], "000009.jpg", "cut short")


def test_a_corrupt_frame_is_refused_without_a_libjpeg_warning(tmp_path, capfd):
    d = small_run(tmp_path)
    p = d / "frames" / "000011.jpg"
    data = bytearray(p.read_bytes())
    p.unlink()
    mid = len(data) // 2
    data[mid:mid + 64] = bytes([0xFF, 0x00] * 32)             # damage inside the scan; the end marker kept
    p.write_bytes(bytes(data))
    code = main(["run", str(d), "--out", str(tmp_path / "fig"), "--no-progress"])
    err = capfd.readouterr().err.strip().splitlines()           # fd level: libjpeg writes there, not to sys.stderr
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {p}: frame 11 cannot be read: corrupt image data"), err
    assert not (tmp_path / "fig").exists()


# ------------------------------------------------------------------ arguments, checked before any work
@pytest.fixture
def no_work(monkeypatch):
    """Make any attempt to load a run or simulate one fail the test: arguments must be checked first."""
    def refuse(*a, **k):
        raise AssertionError("work started before the arguments were checked")
    monkeypatch.setattr("ekfslam_edu.runs.commands.load_run", refuse)
    monkeypatch.setattr("ekfslam_edu.runs.simulate.write_run", refuse)


@pytest.mark.parametrize("argv, name", [
    (["run", "--gate", "2"], "--gate"), (["run", "--gate", "nan"], "--gate"), (["run", "--gate", "0"], "--gate"),
    (["simulate", "--out", "X", "--duration", "inf"], "--duration"),
    (["simulate", "--out", "X", "--duration", "-3"], "--duration"),
    (["simulate", "--out", "X", "--jpeg-quality", "500"], "--jpeg-quality"),
    (["simulate", "--out", "X", "--jpeg-quality", "0"], "--jpeg-quality"),
    (["simulate"], "--out"),
    (["consistency", "--runs", "0"], "--runs"), (["consistency", "--k", "nan"], "--k"),
    (["consistency", "--k", "-1"], "--k"), (["bench", "--sizes", "0"], "--sizes"),
    (["frobnicate"], "frobnicate"),
])
def test_bad_arguments(capsys, no_work, tmp_path, argv, name):
    argv = [str(tmp_path / a) if a == "X" else a for a in argv]
    fails(capsys, argv, name)


def test_an_out_that_cannot_be_created(tmp_path, capsys, no_work):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    fails(capsys, ["run", "--observations", "--out", str(blocker / "figs")], "--out")
    fails(capsys, ["run", "--observations", "--json", str(tmp_path)], "--json")
    fails(capsys, ["run", "--observations", "--json", str(blocker / "s.json")], "--json")
    fails(capsys, ["simulate", "--out", str(blocker / "run")], "--out")


def test_run_with_observations_on_a_run_without_them(tmp_path, capsys):
    d = small_run(tmp_path)
    (d / "observations.csv").write_text("frame_index,t,id,r,phi\n")
    fails(capsys, run_args(d, tmp_path), "observations.csv", "no observations")


# ------------------------------------------------------------------ atomic writes
@pytest.mark.slow
def test_simulate_refuses_an_existing_run_and_replaces_it_whole(tmp_path, capsys):
    out = tmp_path / "sim"
    out.mkdir()
    (out / "observations.csv").write_text("stale\n")
    args = ["simulate", "--out", str(out), "--duration", "2.5", "--no-observations", "--no-progress"]
    fails(capsys, args, "--out", "not empty", "--force")
    fails(capsys, args + ["--force"], "--out", "did not write")         # not simulate's: refused even with --force
    assert [p.name for p in out.iterdir()] == ["observations.csv"]
    (out / MANIFEST).write_text(json.dumps({"written_by": "simulate", "files": ["observations.csv"]}))
    assert (out / "observations.csv").read_text() == "stale\n"
    assert main(args + ["--force"]) == 0                                 # simulate's own folder: replaced
    assert (out / "observations.csv").read_text() == "frame_index,t,id,r,phi\n"   # replaced, not merged
    assert load_run(out).n_frames == 26 and len(load_run(out).observations) == 0    # and it loads
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim"]                   # no temporary left


@pytest.mark.slow
def test_an_interrupted_simulate_leaves_the_previous_run(tmp_path, capsys, monkeypatch):
    out = tmp_path / "sim"
    out.mkdir()
    (out / "encoders.csv").write_text("previous\n")
    (out / MANIFEST).write_text(json.dumps({"written_by": "simulate", "files": ["encoders.csv"]}))
    calls = []

    def render(self, *a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return np.zeros((self.camera.height, self.camera.width), np.uint8)

    monkeypatch.setattr("ekfslam_edu.vision.render.Renderer.render", render)
    code = main(["simulate", "--out", str(out), "--force", "--duration", "2.5", "--no-progress"])
    assert code == 130 and "interrupted" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "encoders.csv"]
    assert (out / "encoders.csv").read_text() == "previous\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim"]


def test_an_interrupted_run_leaves_the_previous_figure_and_json(tmp_path, capsys, monkeypatch):
    import matplotlib.figure
    d = small_run(tmp_path)
    fig_dir, js = tmp_path / "fig", tmp_path / "s.json"
    assert main(run_args(d, tmp_path, "--json", str(js))) == 0
    before = (fig_dir / "run_run.png").read_bytes(), js.read_bytes()
    capsys.readouterr()
    real = matplotlib.figure.Figure.savefig

    def savefig_then_ctrl_c(self, fname, **kw):
        real(self, fname, **kw)
        if hasattr(fname, "truncate"):                        # as if cut off while writing (a buffer …
            fname.truncate(124)
        else:                                                 # … or a file)
            with open(fname, "r+b") as f:
                f.truncate(124)
        raise KeyboardInterrupt

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig_then_ctrl_c)
    assert main(run_args(d, tmp_path, "--json", str(js))) == 130
    assert ((fig_dir / "run_run.png").read_bytes(), js.read_bytes()) == before
    assert sorted(p.name for p in fig_dir.iterdir()) == ["run_run.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig", "run", "s.json"]
