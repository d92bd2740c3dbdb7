"""Shared by the exercise-check tests: run a check on a wrong answer and read what it says."""

import pytest

from ekfslam_edu.exercises import ExerciseFailed


def fails(check, func, *fragments):
    """``check(func)`` must raise :class:`ExerciseFailed` whose message contains every fragment."""
    with pytest.raises(ExerciseFailed) as info:
        check(func)
    msg = str(info.value)
    for f in fragments:
        assert f in msg, msg
    return msg
