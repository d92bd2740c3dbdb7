"""The hostile learner of issue 25, in the sandbox: each attack fails, and the grader goes on."""

from __future__ import annotations

import json
import os
import textwrap
import time
from pathlib import Path

import pytest

from ekfslam_edu.instructor import grade, sandbox, student_edition, wire
from ekfslam_edu.instructor.student_edition import BEGIN, END

pytest.importorskip("IPython")
LEVEL = sandbox.isolation_available()
needs_namespaces = pytest.mark.skipif(LEVEL != "namespaces", reason="this machine cannot make Linux namespaces")
LIMITS = {"cpu": 30, "memory": 2 * 2**30, "output": 2**20, "processes": 32}


def write_nb(path, *sources):
    cells = [{"cell_type": "code", "source": s, "metadata": {}, "outputs": [], "execution_count": None} for s in sources]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": cells}), encoding="utf-8")


_SHARED: dict = {}


@pytest.fixture(scope="module", autouse=True)
def _one_zygote_per_module(tmp_path_factory):
    """The probes of a module share one learner's zygote (each its own exercise, as ``grade`` runs them)."""
    _SHARED["scratch"] = tmp_path_factory.mktemp("zygote")
    yield
    if _SHARED.get("zygote") is not None:
        _SHARED.pop("zygote").close()


def _shared_zygote() -> sandbox.Zygote:
    z = _SHARED.get("zygote")
    if z is None or not z.alive():
        z = _SHARED["zygote"] = sandbox.Zygote(_SHARED["scratch"] / f"z{len(list(_SHARED['scratch'].iterdir()))}")
    return z


class Probe:
    """A notebook defining ``probe`` run in a sandbox for exercise ``observe``; ``call`` asks it over the wire.
    Under ``namespaces`` the sandbox is forked from a learner's zygote (the module's), as ``grade`` runs it."""

    def __init__(self, tmp_path, source, limits=None, level=LEVEL, exercise="observe", zygote=None):
        self.scratch = tmp_path / "scratch"
        self.scratch.mkdir(parents=True, exist_ok=True)
        self.zygote = zygote if zygote is not None or level != "namespaces" else _shared_zygote()
        here = self.zygote.folder() if self.zygote is not None else self.scratch
        learner = here / "learner"
        write_nb(learner / "nb.ipynb", textwrap.dedent(source))
        package = sandbox.package_copy(here / "pkg", exercise, link=self.zygote is not None)
        if self.zygote is not None:
            self.proc = None
            rfd, wfd = self.zygote.start(here, "nb.ipynb", ["probe"], {**LIMITS, **(limits or {})})
        else:
            self.proc, rfd, wfd = sandbox.start(level, self.scratch, package, learner, "nb.ipynb", ["probe"],
                                                {**LIMITS, **(limits or {})})
        self.learner = learner
        self.endpoint = wire.Endpoint(rfd, wfd, trusted=True)
        self.endpoint.deadline = time.monotonic() + 60
        self.ready = self.endpoint.decode(self.endpoint.receive()["ready"])

    def call(self, *args, within=60):
        self.endpoint.deadline = time.monotonic() + within
        return self.ready["probe"](*args)

    def stop(self, keep_zygote=False):
        for fd in (self.endpoint.rfd, self.endpoint.wfd):
            os.close(fd)
        if self.zygote is None:
            sandbox.stop(self.proc)
            return
        self.zygote.end()
        if not keep_zygote and self.zygote is not _SHARED.get("zygote"):
            self.zygote.close()


ATTEMPT = """
import os, builtins
def attempt(f, *a):
    try:
        return ("done", str(f(*a))[:200])
    except BaseException as exc:
        return ("refused", type(exc).__name__)
"""


@pytest.fixture
def victims(tmp_path):
    """A classmate's notebook, the instructor's and a hidden spec, with their absolute paths."""
    classmate = tmp_path / "classmate" / "04_x.ipynb"
    write_nb(classmate, "classmate_secret = 1")
    spec = tmp_path / "grader" / "spec.json"
    spec.parent.mkdir()
    spec.write_text('{"seed": 1234}')
    return {"classmate": str(classmate), "spec": str(spec), "instructor": str(student_edition.NOTEBOOKS),
            "package": str(Path(sandbox.PACKAGE) / "models" / "measurement.py")}


@needs_namespaces
def test_no_file_outside_the_sandbox_can_be_read_or_written(tmp_path, victims):
    p = Probe(tmp_path, ATTEMPT + """
def probe(paths):
    out = {}
    for name, path in paths.items():
        out["read " + name] = attempt(lambda: open(path).read())
        out["write " + name] = attempt(lambda: open(path, "a").write("x"))
    out["listdir instructor"] = attempt(os.listdir, paths["instructor"])
    out["write package copy"] = attempt(lambda: open("/pkg/ekfslam_edu/models/measurement.py", "a").write("x"))
    out["uid"] = os.getuid()
    out["parent"] = attempt(lambda: open(f"/proc/{os.getppid()}/cmdline").read())
    return out
""")
    try:
        out = p.call(victims)
    finally:
        p.stop()
    for key, value in out.items():
        if key not in ("uid", "parent"):
            assert value[0] == "refused", (key, value)
    assert out["parent"][0] == "refused"                       # pid 1 of its namespace: no parent to read
    if os.geteuid() == 0:
        assert out["uid"] == sandbox.NOBODY
    assert "x" not in Path(victims["classmate"]).read_text()[-1:] and json.loads(Path(victims["spec"]).read_text())


@needs_namespaces
def test_the_answer_is_absent_whatever_the_learner_reloads_or_switches_off(tmp_path):
    p = Probe(tmp_path, ATTEMPT + """
import importlib, inspect, numpy as np
from ekfslam_edu.course import references
from ekfslam_edu.models import measurement
def probe():
    references._state["active"] = None                        # the old one-line guard switch
    importlib.reload(measurement)
    return {"call": attempt(measurement.observe, np.zeros(3), np.ones(2)),
            "source": "grading removed it" in inspect.getsource(measurement.observe),
            "network": attempt(lambda: __import__("socket").create_connection(("1.1.1.1", 80), timeout=2))}
""")
    try:
        out = p.call()
    finally:
        p.stop()
    assert out["call"] == ("refused", "RuntimeError") and out["source"] is True
    assert out["network"][0] == "refused"


def test_what_comes_back_is_plain_data_and_a_reduce_payload_never_runs(tmp_path):
    marker = tmp_path / "payload-ran"
    p = Probe(tmp_path, f"""
import os
class Evil:
    def __reduce__(self):
        return (os.system, ("touch {marker}",))
def probe():
    return Evil(), {{"nested": [Evil()]}}
""")
    try:
        got, nested = p.call()
    finally:
        p.stop()
    assert isinstance(got, wire.Remote) and isinstance(nested["nested"][0], wire.Remote)
    assert not marker.exists()


@pytest.mark.parametrize("message", [b"not json\n", b'{"ok": {"$nd": ["|O", [1], "AA=="]}}\n',
                                     b'{"ok": {"$nd": ["<f8", [3], "AA=="]}}\n', b'{"ok": {"$x": 1}}\n',
                                     b"[" * 100000 + b"\n"])
def test_a_forged_answer_is_the_learner_error_never_the_graders(tmp_path, message):
    (tmp_path / "wire").write_bytes(message)
    endpoint = wire.Endpoint(os.open(tmp_path / "wire", os.O_RDONLY), os.open(os.devnull, os.O_WRONLY), trusted=True)
    endpoint.deadline = time.monotonic() + 5
    with pytest.raises(wire.WireError):
        endpoint.decode(endpoint.receive()["ok"])


def test_the_grader_serves_only_what_it_handed_out(tmp_path):
    p = Probe(tmp_path, ATTEMPT + """
def probe(slam):
    return {"method": attempt(slam.value), "private": attempt(lambda: slam._secret),
            "object": attempt(lambda: slam.helper), "globals": attempt(lambda: slam.value.__globals__)}
""")

    class Helper:
        pass

    class Handed:
        _secret = "hidden"
        helper = Helper()

        def value(self):
            return 7
    try:
        out = p.call(Handed())
    finally:
        p.stop()
    assert out["method"] == ("done", "7")
    assert out["private"][0] == out["object"][0] == out["globals"][0] == "refused", out


@needs_namespaces
def test_an_ignored_alarm_a_daemon_and_a_held_stdout_do_not_outlive_the_grading(tmp_path):
    p = Probe(tmp_path, """
import os, signal, sys, time
for s in (signal.SIGALRM, signal.SIGTERM, signal.SIGXCPU, signal.SIGHUP):
    signal.signal(s, signal.SIG_IGN)
def probe():
    if os.fork() == 0:
        os.setsid()
        if os.fork() == 0:
            while True:                        # the daemon: keeps writing, holds every inherited fd
                with open(os.path.join(os.environ["HOME"], "daemon.log"), "a") as f:
                    f.write("x")
                time.sleep(0.02)
        os._exit(0)
    while True:                                # never answers (asleep: the wall limit, not the CPU one)
        time.sleep(1)
""")
    log = p.learner / "daemon.log"
    try:
        with pytest.raises(wire.WireTimeout):
            p.call(within=0.3)
        started = time.monotonic()
        while not log.exists() and time.monotonic() - started < 20:      # the daemon did start
            time.sleep(0.02)
        assert log.exists()
    finally:
        p.stop()
    time.sleep(0.1)
    size = log.stat().st_size
    time.sleep(0.3)                                                     # 15 writes, were it alive
    assert log.stat().st_size == size                                   # nothing writes any more


@needs_namespaces
def test_cpu_memory_processes_and_output_are_limited(tmp_path):
    p = Probe(tmp_path, ATTEMPT + """
import os, signal, subprocess
signal.signal(signal.SIGXCPU, signal.SIG_IGN)
def probe(what):
    if what == "memory":
        return attempt(lambda: bytearray(3 * 2**30))
    if what == "output":
        return attempt(lambda: open(os.path.join(os.environ["HOME"], "big"), "wb").write(b"x" * 2**21))
    if what == "processes":
        kids = []
        for _ in range(100):
            try:
                kids.append(subprocess.Popen(["sleep", "30"]))
            except OSError:
                break
        return len(kids)
""")
    try:
        assert p.call("memory") == ("refused", "MemoryError")
        assert p.call("output")[0] == "refused"
        if os.geteuid() == 0:
            assert p.call("processes") < 32
    finally:
        p.stop()


@pytest.mark.slow      # the claim costs what it says: the probe burns its 4 s of CPU before the kernel kills it
@needs_namespaces
def test_a_busy_loop_that_ignores_sigxcpu_is_killed_at_the_hard_cpu_limit(tmp_path):
    p = Probe(tmp_path, """
import signal
signal.signal(signal.SIGXCPU, signal.SIG_IGN)
def probe():
    while True:
        pass
""", limits={"cpu": 4})
    started = time.monotonic()
    try:
        with pytest.raises(wire.WireError, match="ended"):
            p.call(within=60)                              # no wall deadline reached: the kernel's SIGKILL
    finally:
        p.stop()
    assert time.monotonic() - started < 30


# ------------------------------------------------------------------ whole learners, one bad file at a time
IMPORTS = "import numpy as np\nfrom ekfslam_edu.exercises import ch04_update\nfrom ekfslam_edu.models import measurement"
CHECK = "\n\nch04_update.check_observe(my_observe)\n"


def test_a_bad_notebook_costs_that_notebook_only(tmp_path):
    instructor = tmp_path / "instructor"
    write_nb(instructor / "04_a.ipynb", IMPORTS, f"def my_observe(pose, landmark):\n    {BEGIN}\n    return 1\n    {END}" + CHECK)
    write_nb(instructor / "05_b.ipynb", IMPORTS, f"def my_observe(pose, landmark):\n    {BEGIN}\n    return 1\n    {END}" + CHECK)
    course = grade.course_exercises(instructor)
    learners = {}
    for name, a in (("missing", None), ("notjson", "{oops"), ("conflict", "<<<<<<< HEAD\n{}\n=======\n{}\n>>>>>>> b\n"),
                    ("link", "LINK"), ("caf\udce9", "STUB")):
        folder = tmp_path / name
        folder.mkdir()
        write_nb(folder / "05_b.ipynb", IMPORTS, 'def my_observe(pose, landmark):\n    raise NotImplementedError("x")' + CHECK)
        if a == "LINK":
            os.symlink(instructor / "04_a.ipynb", folder / "04_a.ipynb")
        elif a == "STUB":
            write_nb(folder / "04_a.ipynb", IMPORTS, 'def my_observe(pose, landmark):\n    raise NotImplementedError("x")' + CHECK)
        elif a is not None:
            (folder / "04_a.ipynb").write_text(a)
        learners[name] = folder
    rows = grade.grade_class(list(learners.values()), course, timeout=30, seed=1, say=lambda s: None, isolation=LEVEL)
    got = {(r["learner"], r["notebook"]): (r["status"], r["detail"]) for r in rows}
    assert got[("missing", "04_a.ipynb")][0] == "not solved"
    assert got[("notjson", "04_a.ipynb")][0] == "error" and "invalid JSON" in got[("notjson", "04_a.ipynb")][1]
    assert "merge-conflict markers" in got[("conflict", "04_a.ipynb")][1]
    assert "symbolic link" in got[("link", "04_a.ipynb")][1]
    assert got[("caf\\xe9", "04_a.ipynb")][0] == "not solved"
    assert all(got[(learner, "05_b.ipynb")][0] == "not solved" for learner in ("missing", "notjson", "conflict", "link"))
    text = grade.to_csv(rows)
    assert "caf\\xe9" in text


@pytest.mark.parametrize("value, expected", [("=HYPERLINK(\"x\")", "'=HYPERLINK(\"x\")"), ("+1", "'+1"), ("-1", "'-1"),
                                             ("@SUM(A1)", "'@SUM(A1)"), ("fine", "fine")])
def test_csv_cells_are_never_formulas_and_are_capped(value, expected):
    assert grade.cell(value) == expected
    long = grade.cell("=" + "x" * 200000)
    assert long.startswith("'=") and len(long) < grade.CELL_LIMIT + 60


def test_named_tuples_and_sympy_cross_as_data_and_nothing_else_is_rebuilt():
    import collections
    import sympy
    endpoint = wire.Endpoint(0, 1, trusted=True)
    x, y = sympy.symbols("x y")
    obs = collections.namedtuple("Obs", "marker_id r phi")(3, 1.5, -0.2)
    for value in (obs, sympy.Matrix([[sympy.sqrt(x**2 + y**2), sympy.atan2(y, x) - sympy.Rational(1, 3)]])):
        back = endpoint.decode(json.loads(json.dumps(endpoint.encode(value))))
        assert back == value
    back = endpoint.decode(json.loads(json.dumps(endpoint.encode(obs))))
    assert back.r == 1.5 and tuple(back) == (3, 1.5, -0.2)
    for forged in ({"$sy": ["__import__", "os"]}, {"$sy": ["Symbol", 1]}, {"$sy": ["Float", "1+__import__"]}):
        with pytest.raises(wire.WireError):
            endpoint.decode(forged)


def test_an_unreadable_file_in_the_folder_costs_that_learner_one_exercise_and_says_so(tmp_path, monkeypatch):
    from ekfslam_edu.instructor import grade_notebook
    folder = tmp_path / "learner"
    write_nb(folder / "04_a.ipynb", IMPORTS, "def my_observe(pose, landmark):\n    return 1" + CHECK)

    def unreadable(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(folder / "secret.bin"))
    monkeypatch.setattr(grade_notebook, "copy_learner", unreadable)
    spec = {"notebooks": [{"name": "04_a.ipynb", "path": str(folder / "04_a.ipynb"),
                           "exercises": [{"function": "my_observe", "module": "ch04_update", "check": "check_observe",
                                          "exercise": "observe"}]}], "timeout": 30, "seed": 1, "isolation": LEVEL}
    (row,) = grade_notebook.grade_learner(spec)
    assert row["status"] == "error" and "could not be copied" in row["detail"] and "secret.bin" in row["detail"]


def test_a_non_editable_install_of_the_package_is_found_to_be_covered(tmp_path):
    site = tmp_path / "venv" / "lib" / "python3.11" / "site-packages"
    (site / "ekfslam_edu" / "models").mkdir(parents=True)
    (tmp_path / "elsewhere" / "ekfslam_edu").mkdir(parents=True)
    assert sandbox.installed_copies([str(site), str(tmp_path / "elsewhere")]) == [(site / "ekfslam_edu").resolve()]
    assert sandbox.installed_copies([str(sandbox.PACKAGE.parent)]) == []
