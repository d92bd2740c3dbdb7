"""Shared test setup: a headless matplotlib backend, so the suite runs the same on a laptop and in CI.

The tests sit in folders named after the subpackage they test; the helpers they share
(``checking``, ``browser_harness``) are imported by name from this folder and from ``course/``; the bundled room
run and its textbook result are loaded once per test process for the tests that only read them.
"""

import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
for folder in (Path(__file__).parent, Path(__file__).parent / "course"):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))


@pytest.fixture(scope="session")
def bundled_room():
    """The bundled room run (``data/room``), loaded once per test process; the tests only read it."""
    from ekfslam_edu.datasets.room import load_run
    return load_run()


@pytest.fixture(scope="session")
def bundled_room_result(bundled_room):
    """The textbook EKF on the bundled run's precomputed observations (``run_slam(run, use_frames=False)``), run
    once per test process for every test that reads the whole run's result."""
    from ekfslam_edu.runs.pipeline import run_slam
    return run_slam(bundled_room, use_frames=False)
