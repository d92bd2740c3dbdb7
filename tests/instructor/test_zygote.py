"""One learner's exercises forked from one zygote keep the isolation of a sandbox each: the second exercise
sees nothing the first left (files, memory, environment, processes, its package copy), every process of the
first is gone before the second starts, and the zygote itself holds nothing of the package."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ekfslam_edu.instructor import grade_notebook, sandbox

from tests.instructor.test_sandbox import ATTEMPT, CHECK, IMPORTS, LEVEL, Probe, write_nb

pytestmark = pytest.mark.skipif(LEVEL != "namespaces", reason="this machine cannot make Linux namespaces")

FIRST = ATTEMPT + """
import os, time, numpy
HOME = os.environ["HOME"]                 # the learner's folder; its parent is the zygote's shared root
SHARED = ("/left-by-one", "/pkg/left-by-one", "/dev/left-by-one", os.path.join(os.path.dirname(HOME), "left-by-one"))
def probe():
    open("/tmp/left-by-one", "w").write("x")
    open(os.path.join(HOME, "left-by-one"), "w").write("x")
    for shared in SHARED:
        attempt(lambda: open(shared, "w").write("x"))       # (the root and /dev are the learner's zygote's)
    numpy.left_by_one = True
    __import__("ctypes").CDLL(None).shmget(2501, 4096, 0o1000 | 0o666)    # System V shared memory, IPC_CREAT
    os.environ["LEFT_BY_ONE"] = "1"
    kid = os.fork()
    if kid == 0:                       # a daemon, in a session of its own: it must not see exercise two
        os.setsid()
        if os.fork() == 0:
            while True:
                time.sleep(0.05)
        os._exit(0)
    os.waitpid(kid, 0)                 # the daemon is running when this returns
    return sorted(int(p) for p in os.listdir("/proc") if p.isdigit())
"""

SECOND = ATTEMPT + """
import os, sys, numpy
import numpy as np
from ekfslam_edu.models import measurement
HOME = os.environ["HOME"]
SHARED = ("/left-by-one", "/pkg/left-by-one", "/dev/left-by-one", os.path.join(os.path.dirname(HOME), "left-by-one"))
def probe():
    return {"tmp": os.path.exists("/tmp/left-by-one"), "home": os.path.exists(os.path.join(HOME, "left-by-one")),
            "shared": [p for p in SHARED if os.path.exists(p)],
            "memory": hasattr(numpy, "left_by_one"), "environment": "LEFT_BY_ONE" in os.environ,
            "shared memory": __import__("ctypes").CDLL(None).shmget(2501, 0, 0) != -1,
            "processes": sorted(int(p) for p in os.listdir("/proc") if p.isdigit()),
            "exercises": attempt(os.listdir, "/x"), "observe": attempt(measurement.observe, np.zeros(3), np.ones(2)),
            "package": sorted({os.path.dirname(m.__file__).split("/ekfslam_edu")[0]
                               for n, m in sys.modules.items() if n.startswith("ekfslam_edu")})}
"""


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid``, from ``/proc`` (the host's pids)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except (OSError, ValueError):
            continue
        children.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(entry.name))
    found, todo = set(), [pid]
    while todo:
        for kid in children.get(todo.pop(), []):
            found.add(kid)
            todo.append(kid)
    return found


def test_a_second_exercise_sees_nothing_of_the_first_and_its_processes_are_gone_first(tmp_path):
    zygote = sandbox.Zygote(tmp_path / "z")
    try:
        first = Probe(tmp_path / "one", FIRST, exercise="observe", zygote=zygote)
        seen = first.call()
        assert seen[0] == 1 and len(seen) == 2             # the worker (pid 1) and its daemon: no zygote
        assert len(_descendants(zygote.proc.pid)) == 4     # below unshare: zygote, exercise, worker, daemon
        first.stop(keep_zygote=True)
        assert len(_descendants(zygote.proc.pid)) == 1     # only the zygote is left: the daemon went with pid 1
        second = Probe(tmp_path / "two", SECOND, exercise="update", zygote=zygote)
        out = second.call()
        second.stop(keep_zygote=True)
    finally:
        zygote.close()
    assert not any(out[k] for k in ("tmp", "home", "shared", "memory", "environment", "shared memory")), out
    assert out["processes"] == [1]
    assert out["exercises"] in (("done", "[]"), ("refused", "FileNotFoundError"))   # no other exercise's folder
    assert out["observe"][0] == "done"                      # the second exercise's copy, which has observe
    assert out["package"] == ["/pkg"]                       # every module of the package from its copy


def test_the_first_exercise_has_its_own_copy_without_its_answer(tmp_path):
    p = Probe(tmp_path, SECOND, exercise="observe", zygote=sandbox.Zygote(tmp_path / "z"))
    try:
        out = p.call()
    finally:
        p.stop()
    assert out["observe"] == ("refused", "RuntimeError") and out["package"] == ["/pkg"]


def test_closing_the_zygote_ends_every_process_of_the_learner(tmp_path):
    zygote = sandbox.Zygote(tmp_path / "z")
    first = Probe(tmp_path, FIRST, zygote=zygote)
    first.call()
    pid = zygote.proc.pid
    zygote.close()                                          # without ending the exercise first
    assert not _descendants(pid)
    assert not os.path.exists(f"/proc/{pid}")


def test_a_zygote_that_cannot_start_costs_each_exercise_an_error_row_not_the_learner(tmp_path, monkeypatch):
    folder = tmp_path / "learner"
    write_nb(folder / "04_a.ipynb", IMPORTS, "def my_observe(pose, landmark):\n    return 1" + CHECK)

    def cannot(self, scratch):
        raise OSError("unshare: no such file")
    monkeypatch.setattr(sandbox.Zygote, "__init__", cannot)
    exercise = {"function": "my_observe", "module": "ch04_update", "check": "check_observe", "exercise": "observe"}
    spec = {"notebooks": [{"name": "04_a.ipynb", "path": str(folder / "04_a.ipynb"), "exercises": [exercise]}] * 2,
            "timeout": 30, "seed": 1, "isolation": "namespaces"}
    rows = grade_notebook.grade_learner(spec)
    assert [r["status"] for r in rows] == ["error", "error"]
    assert all(r["detail"] == "the sandbox could not be started: unshare: no such file" for r in rows)
