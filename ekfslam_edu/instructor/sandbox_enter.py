"""The sandbox's first, trusted step inside the new namespaces: build its root, drop privileges, exec the worker.

:mod:`ekfslam_edu.instructor.sandbox` runs this file as a script (``python -B -I …/sandbox_enter.py CONFIG``) under
``unshare``, so that pid 1 of the namespaces starts with the standard library only: importing the package (and
numpy with it) before the worker does would cost every exercise's sandbox its time for nothing. It imports
nothing of the package; :mod:`~ekfslam_edu.instructor.sandbox` re-exports what it defines.
"""

from __future__ import annotations

import ctypes
import json
import os
import resource
import shutil
import sys
from pathlib import Path

NOBODY = 65534
PACKAGE = Path(__file__).resolve().parents[1]
_libc = ctypes.CDLL(None, use_errno=True)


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
    if config.get("fontlist"):                  # matplotlib's font list, built by the grader: not rebuilt here
        shutil.copyfile(config["fontlist"], root / "tmp" / Path(config["fontlist"]).name)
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
              sandbox_environment("/pkg"))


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


def sandbox_environment(package: str) -> dict:
    keep = {k: os.environ[k] for k in ("LANG", "LC_ALL") if k in os.environ}
    return {**keep, "PYTHONPATH": package, "HOME": "/home/learner", "MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin",
            "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MPLCONFIGDIR": "/tmp", "IPYTHONDIR": "/tmp/ipython"}




if __name__ == "__main__":
    enter(json.loads(sys.argv[1]))
