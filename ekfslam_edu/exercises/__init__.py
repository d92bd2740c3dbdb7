"""Checks for the notebooks' exercises: the learner writes a function, a check tests it against the package.

Each chapter has its own module (``ekfslam_edu.exercises.ch01_motion`` and so on). A check calls the
learner's function on seeded inputs, compares with the package's tested implementation, and raises
:class:`ExerciseFailed` with a message that says *what* is wrong (which output, which input, by how much);
on success it prints one line starting with ``✓`` so the notebook output is stable under nbval.
"""

from __future__ import annotations

import numpy as np


class ExerciseFailed(AssertionError):
    """The learner's function disagrees with the package; the message says where."""


def passed(what: str) -> None:
    """Report a passed check with one stable line."""
    print(f"✓ {what}")


def call(func, *args, name: str = "your function"):
    """Call the learner's function, turning a crash into a readable failure."""
    if not callable(func):
        raise ExerciseFailed(f"{name} must be a function, got {type(func).__name__}")
    try:
        return func(*args)
    except ExerciseFailed:
        raise
    except Exception as exc:  # the learner's bug, reported with the inputs that triggered it
        raise ExerciseFailed(f"{name}{args!r} raised {type(exc).__name__}: {exc}") from exc


def expect_close(got, expected, what: str, *, inputs: str = "", atol: float = 1e-9, rtol: float = 1e-7) -> None:
    """Raise :class:`ExerciseFailed` naming ``what`` unless ``got`` matches ``expected`` in shape and value."""
    expected = np.asarray(expected, dtype=float)
    try:
        got = np.asarray(got, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ExerciseFailed(f"{what}: could not read your result as numbers ({exc})") from exc
    where = f" for {inputs}" if inputs else ""
    if got.shape != expected.shape:
        raise ExerciseFailed(f"{what}{where}: shape {got.shape}, expected {expected.shape}")
    if not np.all(np.isfinite(got)):
        raise ExerciseFailed(f"{what}{where}: contains NaN or inf: {got.tolist()}")
    if not np.allclose(got, expected, atol=atol, rtol=rtol):
        diff = np.abs(got - expected)
        k = np.unravel_index(int(np.argmax(diff)), diff.shape) if diff.ndim else ()
        raise ExerciseFailed(f"{what}{where}: largest difference {float(diff.max()):.3g} at index {tuple(int(i) for i in k)}"
                             f" (yours {float(got[k]):.6g}, expected {float(expected[k]):.6g})")


def compare(got, expected, what: str, inputs: str, hints=(), atol: float = 1e-9) -> None:
    """Like :func:`expect_close`, but first test ``got`` against known wrong answers.

    ``hints`` is a sequence of ``(wrong_answer, explanation)``; when ``got`` matches a wrong answer the
    failure message carries its explanation instead of a bare number.
    """
    expected = np.asarray(expected, dtype=float)
    try:
        g = np.asarray(got, dtype=float)
    except (TypeError, ValueError):
        g = None
    if g is not None and g.shape == expected.shape and np.all(np.isfinite(g)) \
            and np.allclose(g, expected, atol=atol, rtol=1e-7):
        return
    if g is not None:
        for wrong, why in hints:
            wrong = np.asarray(wrong, dtype=float)
            if wrong.shape == g.shape and np.allclose(g, wrong, atol=atol, rtol=1e-7):
                raise ExerciseFailed(f"{what} for {inputs}: {why}")
    expect_close(got, expected, what, inputs=inputs, atol=atol)


def unpack(out, n: int, names: str, func_name: str):
    """The learner's function must return a tuple of ``n`` things."""
    if not isinstance(out, (tuple, list)) or len(out) != n:
        raise ExerciseFailed(f"{func_name} must return a tuple ({names}), got {type(out).__name__}"
                             + (f" of length {len(out)}" if isinstance(out, (tuple, list)) else ""))
    return out
