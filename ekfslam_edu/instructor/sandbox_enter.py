"""The sandbox's first, trusted step inside the new namespaces: build its root, drop privileges, exec the worker.

:mod:`ekfslam_edu.instructor.sandbox` runs this file as a script (``python -B -I …/sandbox_enter.py CONFIG``) under
``unshare``, so that pid 1 of the namespaces starts with the standard library only: importing the package (and
numpy with it) before the worker does would cost every exercise's sandbox its time for nothing. It imports
nothing of the package; :mod:`~ekfslam_edu.instructor.sandbox` re-exports what it defines. As a learner's
zygote (:func:`serve`) it imports only third-party libraries, once, and forks each exercise from there.
"""

from __future__ import annotations

import ctypes
import importlib
import json
import os
import resource
import runpy
import shutil
import socket
import sys
import time
import traceback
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
MS_MOVE = 8192
LEARNER_HOME = "/home/learner"    # the learner's folder inside the sandbox: HOME and the working directory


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


def _build_root(config: dict, zygote: bool) -> None:
    """The fresh root on a tmpfs, pivoted into, the old one detached. ``zygote``: ``/x`` (the grader's folder of
    prepared exercises) instead of one package copy and one learner folder; each exercise binds its own."""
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
    if zygote:
        _bind(Path(config["exercises"]), root, "/x", writable=True)     # detached by each exercise (_exercise)
        for mountpoint in ("pkg/ekfslam_edu", LEARNER_HOME.lstrip("/"), "stage"):     # stage: each builds its /tmp there
            (root / mountpoint).mkdir(parents=True)
        data = config.get("data")
    else:
        _bind(Path(config["package"]) / "ekfslam_edu", root, "/pkg/ekfslam_edu")
        data = Path(config["package"]) / "data"
        _bind(Path(config["learner"]), root, LEARNER_HOME, writable=True)
    if data and Path(data).exists():
        _bind(Path(data).resolve(), root, "/pkg/data")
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
    _umount("/old")
    os.rmdir("/old")
    for fs in ("/", "/dev"):        # read-only: no note left for the next exercise (in a user namespace the
        _mount(None, fs, None, MS_BIND | MS_REMOUNT | MS_RDONLY | MS_NOSUID | MS_NODEV)    # learner owns them)


def _umount(path: str) -> None:
    if _libc.umount2(path.encode(), 2) != 0:                                         # MNT_DETACH
        raise OSError(ctypes.get_errno(), f"umount {path}")


def enter(config: dict) -> None:
    """Build the sandbox's root, pivot into it, drop privileges, set the limits, exec the worker; with
    ``config["zygote"]``, serve one learner's exercises instead (:func:`serve`)."""
    if config.get("zygote"):
        _build_root(config, zygote=True)
        serve(config)
        return
    _build_root(config, zygote=False)
    os.chdir(LEARNER_HOME)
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
    return {**keep, "PYTHONPATH": package, "HOME": LEARNER_HOME, "MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin",
            "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MPLCONFIGDIR": "/tmp", "IPYTHONDIR": "/tmp/ipython"}

# ------------------------------------------------------------------ the zygote: one learner, many exercises
#: what every exercise's worker imports anyway (none of it the package): imported once per learner
PRELOAD = ("numpy", "IPython.core.interactiveshell", "IPython.core.inputtransformer2", "matplotlib.pyplot",
           "scipy.linalg", "scipy.optimize", "scipy.stats", "scipy.spatial.transform", "cv2")
CLONE_NEWNS, CLONE_NEWPID, CLONE_NEWIPC = 0x00020000, 0x20000000, 0x08000000


def serve(config: dict) -> None:
    """pid 1 of one learner's namespaces, trusted: import :data:`PRELOAD` once, then for each ``run`` request
    on the control socket fork an exercise (:func:`_exercise`), and for each ``end`` end it. No learner code
    runs in this process, nor anything of the package; the grader closing the socket ends it (and, pid 1
    gone, every process of the namespace)."""
    os.environ.clear()
    os.environ.update(sandbox_environment("/pkg"))
    os.chdir("/tmp")
    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - a library this machine lacks: the worker imports it (or fails) itself
            pass
    control = socket.socket(fileno=config["control"])
    current = None                                     # (exercise pid, worker pid)
    while True:
        try:
            message, fds, _, _ = socket.recv_fds(control, 1 << 20, 2)
        except OSError:
            message, fds = b"", []
        if not message:
            os._exit(0)
        request = json.loads(message)
        if request["op"] == "run" and current is None and len(fds) == 2:
            try:
                current = _fork_exercise(config, request, fds, control)
                reply = {"started": True}
            except OSError as exc:
                reply = {"started": False, "why": f"{exc}"}
        elif request["op"] == "end" and current is not None:
            reply = {"ended": _end(current, float(request.get("grace", 0)))}
            current = None
        else:
            reply = {"refused": request.get("op")}
        for fd in fds:
            os.close(fd)
        control.send(json.dumps(reply).encode())


def _fork_exercise(config, request, fds, control):
    """Fork the exercise (its own mount and pid namespaces, :func:`_exercise`); ``(its pid, the worker's)``."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        try:
            control.close()
            os.close(r)
            _exercise(config, request, fds, w)
        except BaseException:
            traceback.print_exc()                  # to the zygote's stderr (the grader's /dev/null; a debugger's)
        finally:
            os._exit(111)
    os.close(w)
    got = b""
    while len(got) < 8:
        chunk = os.read(r, 8 - len(got))
        if not chunk:
            break
        got += chunk
    os.close(r)
    if len(got) < 8:
        os.waitpid(pid, 0)
        raise OSError("the exercise's namespaces could not be made")
    return pid, int.from_bytes(got, "little")


def _exercise(config, request, fds, pid_pipe):
    """Trusted: new mount, pid and IPC namespaces; this exercise's package copy (read-only) and learner folder
    bound, a fresh ``/tmp``; the zygote's ``/x`` and ``/tmp`` (and in the worker ``/proc``) detached, so
    nothing of another exercise is reachable; then fork the worker, pid 1 of the new pid namespace, and
    wait for it."""
    if _libc.unshare(CLONE_NEWNS | CLONE_NEWPID | CLONE_NEWIPC) != 0:       # IPC: no shared memory left over
        raise OSError(ctypes.get_errno(), "unshare")
    _mount(None, "/", None, MS_REC | MS_PRIVATE)
    here = Path("/x") / request["id"]
    for source, at, writable in ((here / "pkg" / "ekfslam_edu", "/pkg/ekfslam_edu", False),
                                 (here / "learner", LEARNER_HOME, True)):
        _bind(source, Path("/"), at, writable)
    # the fresh /tmp is built at /stage and moved into place: a Python under /tmp (a CI clone's venv), bound
    # into it while the zygote's /tmp is still there, stays importable
    _mount("tmpfs", "/stage", "tmpfs", MS_NOSUID | MS_NODEV, "size=256m,mode=1777")
    for font in Path("/tmp").glob("fontlist-*.json"):
        Path("/stage", font.name).write_bytes(font.read_bytes())
    for prefix in sorted({sys.base_prefix, sys.prefix}):
        if prefix.startswith("/tmp/"):
            _bind(Path(prefix), Path("/stage"), prefix[len("/tmp/"):])
    for path in ("/x", "/tmp"):
        _umount(path)
    _mount("/stage", "/tmp", None, MS_MOVE)
    worker = os.fork()
    if worker == 0:
        try:
            _worker(config, request, fds)
        except BaseException:
            traceback.print_exc()
        finally:
            os._exit(112)
    os.write(pid_pipe, worker.to_bytes(8, "little"))
    os.close(pid_pipe)
    _, status = os.waitpid(worker, 0)            # pid 1 reaped: every process of its namespace is gone
    os._exit(os.waitstatus_to_exitcode(status) & 0xFF)


def _worker(config, request, fds):
    """pid 1 of the exercise's pid namespace: its own ``/proc``, the learner's uid (or no capability left),
    the sandbox's environment, then the worker module from this exercise's package copy."""
    rfd, wfd = fds
    # the new /proc mounted while the zygote's is still there (a user namespace allows no proc mount that
    # reveals more than one already visible), then moved over it once the zygote's is detached
    os.mkdir("/tmp/.proc")
    _mount("proc", "/tmp/.proc", "proc", MS_NOSUID | MS_NODEV)
    _umount("/proc")
    _mount("/tmp/.proc", "/proc", None, MS_MOVE)
    os.rmdir("/tmp/.proc")
    for fd in range(3, 1024):                      # only the wire crosses into the learner's process
        if fd not in (rfd, wfd):
            try:
                os.close(fd)
            except OSError:
                pass
    os.chdir(LEARNER_HOME)
    if config["drop"]:
        os.setgroups([])
        os.setgid(NOBODY)
        os.setuid(NOBODY)
    else:
        _drop_capabilities()
    sys.path[:0] = [LEARNER_HOME, "/pkg"]       # as ``python -m`` with PYTHONPATH=/pkg in the learner's home
    numpy = sys.modules.get("numpy")
    if numpy is not None:
        numpy.random.seed()                        # a fresh global stream, as a fresh interpreter has
    sys.argv = ["-m", request["notebook"], json.dumps(request["names"]), str(rfd), str(wfd),
                json.dumps(request["limits"]), request.get("cells", "needed")]
    code = 0
    try:
        runpy.run_module("ekfslam_edu.instructor.sandbox_worker", run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - the learner's streams: whatever they are, this process ends
                pass
    os._exit(code)


def _drop_capabilities() -> None:
    """Root of a user namespace (an unprivileged grader): no capability left, none regained by an exec."""
    for cap in range(64):
        _libc.prctl(24, cap, 0, 0, 0)                                                # PR_CAPBSET_DROP
    header = (ctypes.c_uint32 * 2)(0x20080522, 0)                                    # _LINUX_CAPABILITY_VERSION_3
    _libc.capset(header, (ctypes.c_uint32 * 6)())


def _end(current, grace: float) -> int:
    """End the exercise: with ``grace``, let its worker exit on its own first; then kill it (pid 1: with it
    every process of its namespace) and reap. Returns the exercise's exit status."""
    pid, worker = current
    deadline = time.monotonic() + grace
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return status
        if time.monotonic() >= deadline:
            break
        time.sleep(0.005)
    try:
        os.kill(worker, 9)
    except ProcessLookupError:
        pass
    return os.waitpid(pid, 0)[1]


if __name__ == "__main__":
    enter(json.loads(sys.argv[1]))
