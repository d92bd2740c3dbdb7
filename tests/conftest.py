"""Shared test setup: a headless matplotlib backend, so the suite runs the same on a laptop and in CI."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
