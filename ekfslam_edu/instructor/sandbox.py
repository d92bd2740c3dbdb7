"""The sandbox a learner's code runs in while it is graded.

:func:`isolation_available` says what this machine gives: ``namespaces`` (Linux mount, pid, network, IPC
and UTS namespaces through ``unshare(1)``, a user namespace when not root) or ``none`` (a separate process
with limits only; as root, under uid 65534). :func:`start` launches :mod:`~ekfslam_edu.instructor.sandbox_worker` with the wire on
two pipes. Under ``namespaces`` this module's :func:`enter` (pid 1 of the new namespaces, still trusted) builds
a fresh root on a tmpfs: the system and Python read-only, ``/pkg`` (a copy of the package from which the
exercise's answers are physically removed, :func:`package_copy`) read-only, ``/home/learner`` (a copy of
this learner's notebooks) writable, a private ``/tmp``, ``/proc`` and ``/dev``; pivots into it and detaches
the old root (no other learner, no instructor checkout, no hidden case is there), drops to uid/gid 65534
when run as root, sets ``no_new_privs`` and the limits (RLIMIT_CPU: SIGKILL at the hard limit, which no
handler catches; RLIMIT_AS, RLIMIT_NPROC, RLIMIT_FSIZE, no core), then execs the worker. The network is an
empty namespace. :func:`stop` kills the process group; pid 1 dying ends every process of the namespace.
"""

from __future__ import annotations

import ast
import ctypes
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

from ekfslam_edu.course import references

LEVELS = ("namespaces", "none")
NOBODY = 65534
PACKAGE = Path(__file__).resolve().parents[1]
DATA = PACKAGE.parent / "data"
_libc = ctypes.CDLL(None, use_errno=True)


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


def package_copy(dest: Path, exercise: str) -> Path:
    """A copy of the package under ``dest`` (with ``data/``) in which ``exercise``'s answers are absent."""
    root = Path(dest)
    shutil.copytree(PACKAGE, root / "ekfslam_edu", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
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
        path.write_text(_remove(path.read_text(encoding="utf-8"), names, module), encoding="utf-8")
    return root


# ------------------------------------------------------------------ inside the new namespaces (trusted)
def installed_copies(paths=None) -> list[Path]:
    """The ``ekfslam_edu`` folders installed into ``sys.path``'s site-packages (a non-editable install), which
    the sandbox covers with an empty file system: only ``/pkg``'s copy, without the answers, is importable."""
    found = []
    for entry in sys.path if paths is None else paths:
        candidate = Path(entry or ".") / "ekfslam_edu"
        if "-packages" in str(entry) and candidate.is_dir() and candidate.resolve() != PACKAGE:
            found.append(candidate.resolve())
    return sorted(set(found))


def _mount(source, target, fstype=None, flags=0, data=None):
    if _libc.mount(str(source).encode() if source else None, str(target).encode(),
                   fstype.encode() if fstype else None, flags, data.encode() if data else None) != 0:
        raise OSError(ctypes.get_errno(), f"mount {source} on {target}")


MS_RDONLY, MS_NOSUID, MS_NODEV, MS_REMOUNT, MS_BIND, MS_REC, MS_PRIVATE = 1, 2, 4, 32, 4096, 16384, 1 << 18


def _bind(source: Path, root: Path, at: str, writable: bool = False):
    target = root / at.lstrip("/")
    if source.is_dir():
        target.mkdir(parents=True, exist_ok=True)
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.touch()
    _mount(source, target, None, MS_BIND | MS_REC)
    if not writable:
        _mount(None, target, None, MS_BIND | MS_REMOUNT | MS_RDONLY | MS_NOSUID | MS_NODEV | MS_REC)


def enter(config: dict) -> None:
    """Build the sandbox's root, pivot into it, drop privileges, set the limits, exec the worker."""
    _mount(None, "/", None, MS_REC | MS_PRIVATE)
    root = Path(config["scratch"]) / "root"
    root.mkdir()
    _mount("tmpfs", root, "tmpfs", MS_NOSUID | MS_NODEV, "size=64m,mode=755")
    for system in ("/usr", "/bin", "/sbin", "/lib", "/lib64", "/lib32", "/etc"):
        p = Path(system)
        if p.is_symlink():
            os.symlink(os.readlink(p), root / system.lstrip("/"))
        elif p.is_dir():
            _bind(p, root, system)
    _bind(Path(config["package"]) / "ekfslam_edu", root, "/pkg/ekfslam_edu")
    if (Path(config["package"]) / "data").exists():
        _bind((Path(config["package"]) / "data").resolve(), root, "/pkg/data")
    _bind(Path(config["learner"]), root, "/home/learner", writable=True)
    for d in ("tmp", "proc", "dev", "old"):
        (root / d).mkdir(exist_ok=True)
    _mount("tmpfs", root / "tmp", "tmpfs", MS_NOSUID | MS_NODEV, "size=256m,mode=1777")
    # Python after the private /tmp, so that an interpreter or venv under /tmp (a CI clone) is not hidden by it
    for prefix in sorted({sys.base_prefix, sys.prefix}):
        if not prefix.startswith(("/usr/", "/bin/", "/lib")):
            _bind(Path(prefix), root, prefix)
    for installed in installed_copies():           # a non-editable install holds every answer: hidden
        if (root / str(installed).lstrip("/")).is_dir():           # (one outside the bound prefixes is not there)
            _mount("tmpfs", root / str(installed).lstrip("/"), "tmpfs", MS_RDONLY | MS_NOSUID | MS_NODEV, "size=4k")
    _mount("proc", root / "proc", "proc", MS_NOSUID | MS_NODEV)
    _mount("tmpfs", root / "dev", "tmpfs", MS_NOSUID, "size=1m,mode=755")
    for dev in ("null", "zero", "urandom", "random"):
        _bind(Path("/dev") / dev, root, f"/dev/{dev}", writable=True)
    if _libc.syscall(155, str(root).encode(), str(root / "old").encode()) != 0:     # pivot_root (x86_64)
        raise OSError(ctypes.get_errno(), "pivot_root")
    os.chdir("/")
    if _libc.umount2(b"/old", 2) != 0:                                               # MNT_DETACH
        raise OSError(ctypes.get_errno(), "umount the old root")
    os.rmdir("/old")
    os.chdir("/home/learner")
    if config["drop"]:
        os.setgroups([])
        os.setgid(NOBODY)
        os.setuid(NOBODY)
    limits = {k: config[k] for k in ("cpu", "memory", "output", "processes")}
    os.execve(config["python"], [config["python"], "-B", "-m", "ekfslam_edu.instructor.sandbox_worker",
                                 config["notebook"], json.dumps(config["names"]), str(config["rfd"]),
                                 str(config["wfd"]), json.dumps(limits), config.get("cells", "needed")],
              _environment("/pkg"))


def set_limits(limits: dict) -> None:
    """``no_new_privs`` and the rlimits (the worker calls this before any learner code runs)."""
    _libc.prctl(38, 1, 0, 0, 0)                                                      # PR_SET_NO_NEW_PRIVS
    cpu = int(limits["cpu"])
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))       # SIGXCPU at the soft limit, SIGKILL at the hard
    resource.setrlimit(resource.RLIMIT_AS, (limits["memory"], limits["memory"]))
    resource.setrlimit(resource.RLIMIT_FSIZE, (limits["output"], limits["output"]))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    if os.getuid() == NOBODY:                   # counted per user: only meaningful for the sandbox's own uid
        resource.setrlimit(resource.RLIMIT_NPROC, (limits["processes"], limits["processes"]))


def _environment(package: str) -> dict:
    keep = {k: os.environ[k] for k in ("LANG", "LC_ALL") if k in os.environ}
    return {**keep, "PYTHONPATH": package, "HOME": "/home/learner", "MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin",
            "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MPLCONFIGDIR": "/tmp", "IPYTHONDIR": "/tmp/ipython"}


# ------------------------------------------------------------------ the trusted parent
def start(isolation: str, scratch: Path, package: Path, learner: Path, notebook: str, names: list[str],
          limits: dict, cells: str = "needed"):
    """Launch the worker; returns ``(process, read fd, write fd)``: the parent's ends of the wire. ``cells``:
    ``needed`` (only the cells the names need) or ``all`` (every code cell up to theirs)."""
    to_child, from_parent = os.pipe()
    from_child, to_parent = os.pipe()
    config = {"scratch": str(scratch), "package": str(package), "learner": str(learner), "notebook": notebook,
              "names": names, "python": sys.executable, "drop": os.geteuid() == 0, "rfd": to_child,
              "wfd": to_parent, "cells": cells, **limits}
    drop = {}
    if os.geteuid() == 0:
        for p in [learner, *learner.rglob("*")]:
            os.chown(p, NOBODY, NOBODY, follow_symlinks=False)
    if isolation == "namespaces":
        cmd = [*_unshare_command(), sys.executable, "-B", "-m", "ekfslam_edu.instructor.sandbox", json.dumps(config)]
        env, cwd = {**os.environ}, str(scratch)
    else:
        cmd = [sys.executable, "-B", "-m", "ekfslam_edu.instructor.sandbox_worker", notebook, json.dumps(names),
               str(to_child), str(to_parent), json.dumps(limits), cells]
        env, cwd = _environment(str(package)), str(learner)
        if os.geteuid() == 0 and _others_can_run(Path(sys.executable).resolve()):   # still not root: the
            os.chmod(scratch, 0o711)                                                   # grader's files stay 0700
            drop = {"user": NOBODY, "group": NOBODY, "extra_groups": []}
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            pass_fds=(to_child, to_parent), cwd=cwd, env=env, start_new_session=True, **drop)
    os.close(to_child)
    os.close(to_parent)
    return proc, from_child, from_parent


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
    enter(json.loads(sys.argv[1]))
