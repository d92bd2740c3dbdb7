"""The sandbox a learner's code runs in while it is graded.

:func:`isolation_available` says what this machine gives: ``namespaces`` (Linux mount, pid, network, IPC
and UTS namespaces through ``unshare(1)``, a user namespace when not root) or ``none`` (a separate process
with limits only; as root, under uid 65534). :func:`start` launches :mod:`~ekfslam_edu.instructor.sandbox_worker` with the wire on
two pipes. Under ``namespaces`` :func:`enter` (pid 1 of the new namespaces, still trusted; in
:mod:`~ekfslam_edu.instructor.sandbox_enter`, which imports only the standard library) builds
a fresh root on a tmpfs: the system and Python read-only, ``/pkg`` (a copy of the package from which the
exercise's answers are physically removed, :func:`package_copy`) read-only, ``/home/learner`` (a copy of
this learner's notebooks) writable, a private ``/tmp``, ``/proc`` and ``/dev``; pivots into it and detaches
the old root (no other learner, no instructor checkout, no hidden case is there), drops to uid/gid 65534
when run as root, sets ``no_new_privs`` and the limits (RLIMIT_CPU: SIGKILL at the hard limit, which no
handler catches; RLIMIT_AS, RLIMIT_NPROC, RLIMIT_FSIZE, no core), then execs the worker. The network is an
empty namespace. :func:`stop` kills the process group; pid 1 dying ends every process of the namespace.
:class:`Zygote` (what ``grade`` uses under ``namespaces``) pays the start-up once per learner: its pid 1
imports the libraries once and forks each exercise into mount and pid namespaces of its own.
"""

from __future__ import annotations

import ast
import functools
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

from ekfslam_edu.course import references
from ekfslam_edu.instructor.sandbox_enter import (  # noqa: F401 - inside the namespaces: defined there, re-exported
    MS_BIND, MS_NODEV, MS_NOSUID, MS_PRIVATE, MS_RDONLY, MS_REC, MS_REMOUNT, NOBODY, PACKAGE, enter, installed_copies,
    sandbox_environment, set_limits)

LEVELS = ("namespaces", "none")
DATA = PACKAGE.parent / "data"
ENTER = Path(__file__).with_name("sandbox_enter.py")    # pid 1's script: the standard library only


def _unshare_command() -> list[str]:
    user = [] if os.geteuid() == 0 else ["--user", "--map-root-user"]
    return ["unshare", *user, "--mount", "--pid", "--fork", "--kill-child", "--net", "--ipc", "--uts"]


def isolation_available() -> str:
    """``namespaces`` when ``unshare`` can make the namespaces here, else ``none``."""
    if shutil.which("unshare") is None:
        return "none"
    try:
        ok = subprocess.run([*_unshare_command(), "true"], capture_output=True, timeout=20).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    return "namespaces" if ok else "none"


def _link(src, dst, **kwargs):
    """``shutil.copytree``'s copy function for a tree of hard links (a copy when the file systems differ)."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
    return dst


def _remove(source: str, names: list[str], module: str) -> str:
    """``source`` with the definitions ``names`` (``f`` or ``Class.method``) replaced by one ``raise``."""
    lines = source.split("\n")
    spans = []
    tree = ast.parse(source)
    for name in names:
        scope, *rest = name.split(".")
        for node in tree.body:
            target = node if not rest else next((m for m in getattr(node, "body", [])
                                                 if isinstance(m, (ast.FunctionDef, ast.AsyncFunctionDef))
                                                 and m.name == rest[0]), None)
            if getattr(node, "name", None) == scope and isinstance(target, (ast.FunctionDef, ast.AsyncFunctionDef)):
                spans.append((target.lineno, target.end_lineno, target.col_offset, target.name, name))
    for start, end, col, fname, name in sorted(spans, reverse=True):
        why = f"{module}.{name} is the package's own answer to this exercise: grading removed it"
        lines[start - 1:end] = [f"{' ' * col}def {fname}(*args, **kwargs):", f"{' ' * col}    raise RuntimeError({why!r})"]
    return "\n".join(lines)


@functools.lru_cache(maxsize=1)
def _compiled_package() -> Path:
    """A copy of the package with its bytecode (``__pycache__``), made once per grading process: each sandbox
    runs with ``-B`` on a read-only copy, so without it every sandbox compiles every module it imports again
    (about 0.3 s of CPU). The bytecode of a module whose source a copy changes is left out of that copy."""
    import compileall
    import tempfile
    import weakref

    tmp = tempfile.TemporaryDirectory(prefix="grade-package-")
    weakref.finalize(_compiled_package, tmp.cleanup)
    root = Path(tmp.name) / "ekfslam_edu"
    shutil.copytree(PACKAGE, root, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    compileall.compile_dir(root, quiet=2, workers=1)
    return root


def package_copy(dest: Path, exercise: str, link: bool = False) -> Path:
    """A copy of the package under ``dest`` (with ``data/``) in which ``exercise``'s answers are absent, with the
    bytecode of every module it leaves unchanged. ``link``: hard links to one compiled copy instead of copies
    of its files (for a copy the learner cannot write: bound read-only, or owned by root and run as 65534);
    a changed module is always a new file."""
    root = Path(dest)
    shutil.copytree(_compiled_package(), root / "ekfslam_edu", copy_function=_link if link else shutil.copy2)
    if DATA.is_dir():
        os.symlink(DATA, root / "data")                      # bound read-only in the sandbox (enter)
    by_file: dict[Path, list[str]] = {}
    for dotted in references.REFERENCES.get(exercise, ()):
        parts = dotted.split(".")[1:]
        for k in range(len(parts) - 1, 0, -1):
            path = root / "ekfslam_edu" / Path(*parts[:k]).with_suffix(".py")
            if path.is_file():
                by_file.setdefault(path, []).append(".".join(parts[k:]))
                break
    for path, names in by_file.items():
        module = ".".join(path.relative_to(root / "ekfslam_edu").with_suffix("").parts)
        text = _remove(path.read_text(encoding="utf-8"), names, module)
        path.unlink()                                          # never written through a link to the compiled copy
        for stale in (path.parent / "__pycache__").glob(f"{path.stem}.*.pyc"):
            stale.unlink()                                     # the bytecode of the answer goes with its source
        path.write_text(text, encoding="utf-8")
    return root


# ------------------------------------------------------------------ the trusted parent
def start(isolation: str, scratch: Path, package: Path, learner: Path, notebook: str, names: list[str],
          limits: dict, cells: str = "needed"):
    """Launch the worker; returns ``(process, read fd, write fd)``: the parent's ends of the wire. ``cells``:
    ``needed`` (only the cells the names need) or ``all`` (every code cell up to theirs)."""
    to_child, from_parent = os.pipe()
    from_child, to_parent = os.pipe()
    fontlist = font_list()
    config = {"scratch": str(scratch), "package": str(package), "learner": str(learner), "notebook": notebook,
              "names": names, "python": sys.executable, "drop": os.geteuid() == 0, "rfd": to_child,
              "wfd": to_parent, "cells": cells, "fontlist": str(fontlist) if fontlist else None, **limits}
    drop = {}
    if os.geteuid() == 0:
        for p in [learner, *learner.rglob("*")]:
            os.chown(p, NOBODY, NOBODY, follow_symlinks=False)
    if isolation == "namespaces":
        cmd = [*_unshare_command(), sys.executable, "-B", "-I", str(ENTER), json.dumps(config)]
        env, cwd = {**os.environ}, str(scratch)
    else:
        cmd = [sys.executable, "-B", "-m", "ekfslam_edu.instructor.sandbox_worker", notebook, json.dumps(names),
               str(to_child), str(to_parent), json.dumps(limits), cells]
        env, cwd = sandbox_environment(str(package)), str(learner)
        own = scratch / "home"                     # matplotlib's and IPython's folders: this sandbox's own
        (own / "ipython").mkdir(parents=True)
        if fontlist:
            shutil.copyfile(fontlist, own / fontlist.name)
        env.update(MPLCONFIGDIR=str(own), IPYTHONDIR=str(own / "ipython"))
        if os.geteuid() == 0:
            for p in [own, *own.rglob("*")]:
                os.chown(p, NOBODY, NOBODY, follow_symlinks=False)
        if os.geteuid() == 0 and _others_can_run(Path(sys.executable).resolve()):   # still not root: the
            os.chmod(scratch, 0o711)                                                   # grader's files stay 0700
            drop = {"user": NOBODY, "group": NOBODY, "extra_groups": []}
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            pass_fds=(to_child, to_parent), cwd=cwd, env=env, start_new_session=True, **drop)
    os.close(to_child)
    os.close(to_parent)
    return proc, from_child, from_parent


class Zygote:
    """One learner's namespaces, whose pid 1 (:func:`~ekfslam_edu.instructor.sandbox_enter.serve`, trusted)
    imports numpy, IPython, matplotlib… once and forks each exercise from there: each in mount and pid
    namespaces of its own, seeing only its own package copy and copy of the learner's folder (``folder``),
    ended (every process of it) before the next one starts. The same isolation as :func:`start`, but the
    start-up is paid once per learner, not once per exercise."""

    def __init__(self, scratch: Path):
        self.scratch, self.count, self.proc = Path(scratch), 0, None
        (self.scratch / "x").mkdir(parents=True)
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        fontlist = font_list()
        config = {"zygote": True, "scratch": str(self.scratch), "exercises": str(self.scratch / "x"),
                  "data": str(DATA) if DATA.is_dir() else None, "python": sys.executable,
                  "drop": os.geteuid() == 0, "control": theirs.fileno(),
                  "fontlist": str(fontlist) if fontlist else None}
        try:
            self.proc = subprocess.Popen([*_unshare_command(), sys.executable, "-B", "-I", str(ENTER), json.dumps(config)],
                                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, pass_fds=(theirs.fileno(),),
                                         cwd=str(self.scratch), start_new_session=True)
        finally:
            theirs.close()
        self.control = ours
        self.running = False

    def folder(self) -> Path:
        """A new exercise's folder: put its ``pkg`` (:func:`package_copy`) and ``learner`` copies in it."""
        self.count += 1
        path = self.scratch / "x" / str(self.count)
        path.mkdir()
        return path

    def start(self, folder: Path, notebook: str, names: list[str], limits: dict, cells: str = "needed",
              timeout: float = 120.0) -> tuple[int, int]:
        """Run the worker of the exercise prepared in ``folder``; returns the parent's ends of its wire."""
        if os.geteuid() == 0:
            learner = folder / "learner"
            for p in [learner, *learner.rglob("*")]:
                os.chown(p, NOBODY, NOBODY, follow_symlinks=False)
        to_child, from_parent = os.pipe()
        from_child, to_parent = os.pipe()
        request = {"op": "run", "id": folder.name, "notebook": notebook, "names": names, "limits": limits,
                   "cells": cells}
        try:
            reply = self._ask(request, [to_child, to_parent], timeout)
        finally:
            os.close(to_child)
            os.close(to_parent)
        if not reply.get("started"):
            os.close(from_child)
            os.close(from_parent)
            raise OSError(f"the exercise's sandbox could not be made: {reply.get('why', reply)}")
        self.running = True
        return from_child, from_parent

    def end(self, grace: float = 0.0) -> None:
        """End the running exercise: every process of it is gone when this returns (or the zygote is)."""
        if self.running:
            self.running = False
            try:
                self._ask({"op": "end", "grace": grace}, [], grace + 30)
            except OSError:
                self.close()                     # no answer: the whole sandbox goes, and the exercise with it

    def _ask(self, request: dict, fds: list[int], timeout: float) -> dict:
        self.control.settimeout(timeout)
        socket.send_fds(self.control, [json.dumps(request).encode()], fds)
        answer = self.control.recv(1 << 16)
        if not answer:
            raise OSError("the sandbox ended")
        return json.loads(answer)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def close(self) -> None:
        """End the zygote: its socket closed, pid 1 exits and the namespace with it; reaped."""
        self.control.close()
        if self.proc is not None:
            stop(self.proc, grace=5.0)
            self.proc = None


@functools.lru_cache(maxsize=1)
def font_list() -> Path | None:
    """matplotlib's font list (``fontlist-v….json``), built once in this trusted process and copied into each
    sandbox's matplotlib folder: otherwise every sandbox's first ``import matplotlib.pyplot`` rebuilds it
    (about 0.5 s of CPU). ``None`` without matplotlib."""
    try:
        import matplotlib
        from matplotlib import font_manager
    except ImportError:  # pragma: no cover - matplotlib is in the course's stack
        return None
    name = f"fontlist-v{font_manager.FontManager.__version__}.json"
    path = Path(matplotlib.get_cachedir()) / name
    return path if path.is_file() else None


def read_only_copy(isolation: str) -> bool:
    """Whether the learner's code cannot write its package copy: bound read-only (``namespaces``) or, with
    ``none``, owned by root while the worker runs as uid 65534."""
    return isolation == "namespaces" or (os.geteuid() == 0 and _others_can_run(Path(sys.executable).resolve()))


def _others_can_run(path: Path) -> bool:
    """Whether a user other than the owner can reach and execute ``path`` (uid 65534 runs the worker)."""
    return all(os.stat(p).st_mode & 0o001 for p in [path, *path.parents])


def stop(proc, grace: float = 0.0) -> None:
    """End the worker: with ``grace``, first let it exit on its own (the wire closed: its CPU time is then
    counted), then kill its whole process group (and with pid 1, its namespace); reap it."""
    if grace:
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            pass
    for target in (lambda: os.killpg(proc.pid, signal.SIGKILL), lambda: proc.kill()):
        try:
            target()
        except (ProcessLookupError, PermissionError):
            pass
    proc.wait()


if __name__ == "__main__":
    enter(json.loads(sys.argv[1]))                # as before: ``python -m ekfslam_edu.instructor.sandbox CONFIG``
