"""``run --export DIR``: the estimate as files other tools read (evo's TUM trajectory, CSV, ``.npy``).

- ``trajectory.tum``: one line ``t x y z qx qy qz qw`` per recorded pose (TUM, as evo reads it; a ``#``
  header line). ``t`` is the dataset's own time stamp (MR.CLAM: Unix seconds as in its files; a room run:
  the seconds of ``encoders.csv``), ``z = 0`` and the heading θ becomes ``qz = sin(θ/2)``, ``qw = cos(θ/2)``.
- ``trajectory_cov.csv``: ``t,xx,xy,xθ,yy,yθ,θθ``, the pose covariance's upper triangle at the same times.
- ``map.csv``: ``id,x,y`` per landmark in the state's order (MR.CLAM: the subject ids of
  ``Landmark_Groundtruth.dat``; with id-free association, the filter's own labels).
- ``map_cov.npy``: the landmarks' joint ``2N × 2N`` covariance in ``map.csv``'s order (``[x1, y1, x2, …]``).

The frame is the summary's: the filter's own, started at the true start pose. Numbers are written with 17
significant digits (time stamps to the microsecond), so they read back as the filter's values. The folder
is written whole and atomically (:func:`ekfslam_edu.util.atomic.replace_directory`): a non-empty folder is
refused, and ``--force`` replaces only a folder that ``run --export`` wrote.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.util import atomic
from ekfslam_edu.runs.result import RunResult

COMMAND = "run --export"
FILES = ("trajectory.tum", "trajectory_cov.csv", "map.csv", "map_cov.npy")


def _lines(rows, fmt: str) -> str:
    return "".join(fmt % tuple(r) + "\n" for r in rows)


def export_files(t: ArrayLike, poses: ArrayLike, pose_covs: ArrayLike, ids: Sequence[int], landmarks: ArrayLike,
                 landmark_cov: ArrayLike) -> dict:
    """``{file name: bytes}`` of the four files, from plain arrays.

    ``t`` (K,) time stamps, ``poses`` (K, 3), ``pose_covs`` (K, 3, 3); ``ids`` (N,) landmark ids,
    ``landmarks`` (N, 2) and ``landmark_cov`` (2N, 2N) in the same order.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    covs = np.asarray(pose_covs, dtype=float)
    lms = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    P = np.asarray(landmark_cov, dtype=float)
    ids = [int(i) for i in ids]
    if poses.shape[0] != t.size or covs.shape != (t.size, 3, 3):
        raise ValueError(f"export: {t.size} times need ({t.size}, 3) poses and ({t.size}, 3, 3) covariances, "
                         f"got {poses.shape} and {covs.shape}")
    if len(ids) != lms.shape[0] or P.shape != (2 * len(ids), 2 * len(ids)):
        raise ValueError(f"export: {len(ids)} ids need ({len(ids)}, 2) landmarks and a "
                         f"({2 * len(ids)}, {2 * len(ids)}) covariance, got {lms.shape} and {P.shape}")
    for name, a in (("t", t), ("poses", poses), ("pose_covs", covs), ("landmarks", lms), ("landmark_cov", P)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"export: {name} contains NaN or inf")
    half = 0.5 * poses[:, 2]
    zeros = np.zeros_like(half)
    tum = np.column_stack([t, poses[:, 0], poses[:, 1], zeros, zeros, zeros, np.sin(half), np.cos(half)])
    iu = np.triu_indices(3)
    cov_rows = np.column_stack([t, covs[:, iu[0], iu[1]]])
    npy = io.BytesIO()
    np.save(npy, P, allow_pickle=False)
    return {
        "trajectory.tum": ("# t x y z qx qy qz qw\n" + _lines(tum, "%.6f" + " %.17g" * 7)).encode("ascii"),
        "trajectory_cov.csv": ("t,xx,xy,xθ,yy,yθ,θθ\n" + _lines(cov_rows, "%.6f" + ",%.17g" * 6)).encode("utf-8"),
        "map.csv": ("id,x,y\n" + "".join(f"{i},{x!r},{y!r}\n" for i, (x, y) in zip(ids, lms.tolist(), strict=True))
                    ).encode("ascii"),
        "map_cov.npy": npy.getvalue(),
    }


def result_files(result: RunResult) -> dict:
    """:func:`export_files` of a :class:`~ekfslam_edu.runs.result.RunResult`: every recorded pose at the
    dataset's own time (``result.robot.t0`` added back for MR.CLAM), the final map in the state's order."""
    slam = result.slam
    ids = slam.landmark_ids
    rows = [j for i in ids for j in (slam.index(i), slam.index(i) + 1)]
    t0 = float(getattr(result.robot, "t0", 0.0) or 0.0)
    return export_files(np.asarray(result.t, dtype=float) + t0, result.poses, result.pose_covs, ids,
                        slam.mean[rows].reshape(-1, 2), slam.cov[np.ix_(rows, rows)])


def check_export_dir(path: str | Path, force: bool) -> Path:
    """Before any work: ``path`` can be written and replaced (``ValueError("--export: …")`` otherwise)."""
    atomic.writable_dir(path, "--export")
    return atomic.check_replaceable(path, force, "--export", COMMAND)


def write_export(path: str | Path, files: dict, force: bool = False) -> Path:
    """Write ``files`` as the folder ``path``, whole and atomically (see the module's docstring)."""
    with atomic.replace_directory(path, force=force, name="--export", command=COMMAND) as tmp:
        for name, data in files.items():
            (tmp / name).write_bytes(data)
    return path
