"""nbval's collection of the notebook series: a chapter whose dependency has no wheel for this Python is
skipped, with the reason, instead of failing at its first cell (README: GTSAM 4.3 has no wheel for
Python 3.10, so the smoothing chapter skips there). Chapters are matched by name without their number."""

from __future__ import annotations

import importlib.util

import pytest

#: a chapter's name after its number → the module it cannot run without
NEEDS = {"smoothing_with_gtsam.ipynb": "gtsam"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.path.name.split("_", 1)[-1]
        module = NEEDS.get(name)
        if module is not None and importlib.util.find_spec(module) is None:
            item.add_marker(pytest.mark.skip(reason=f"{item.path.name} needs {module}, which has no wheel for "
                                                    "this Python (README: the Python 3.10 note)"))
