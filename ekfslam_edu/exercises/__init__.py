"""Checks for the notebooks' exercises: the learner writes a function, a check tests it against the package.

Each chapter has its own module (``ekfslam_edu.exercises.ch01_motion`` …). A check calls the learner's
function on seeded inputs, compares with the package's tested implementation, and prints one ``✓`` line
(stable under nbval) or raises :class:`ExerciseFailed` saying what is wrong, for which input, by how much.

The API a chapter module uses:

- ``@exercise("observe")`` on ``check_x(func, ...)``: returns a true :class:`CheckResult` when passed; a
  stub (``NotImplementedError``) prints ``not solved yet — …`` and returns a false one, so the notebook
  goes on (``if check(my_x): …`` guards code that needs the answer); a wrong answer raises
  :class:`ExerciseFailed`, shown without a traceback, naming first an earlier exercise it relies on that
  failed. Given the package's own answer (``check_observe(measurement.observe)``) it refuses in one line
  (:class:`ReferenceGiven`; the answers per exercise: :mod:`ekfslam_edu.course.references`).
- ``hint = hint_ladder(HINTS)``: ``hint("observe")`` prints one more hint per call (≥ 3 per exercise,
  general first), ``hint()`` lists the exercises, ``hint(name, reset=True)`` starts over.
- ``solved(func)``: whether ``func`` passed its check earlier in the session.
- ``call(func, *args, name=...)``: calls the learner's function; a crash becomes :class:`ExerciseFailed`
  naming the learner's line and the arguments' types and shapes. While ``grade`` grades, the exercise's
  references are absent from the learner's copy of the package (calling one fails, naming it).
- ``compare``, ``expect_close``, ``unpack``, ``passed``: comparison helpers; ``compare``'s ``hints`` pair
  known wrong answers with the explanation shown when the learner's result equals one of them.
"""

from __future__ import annotations

import functools
import inspect
import sys
import traceback
import weakref

import numpy as np

from ekfslam_edu.course import references


class ExerciseFailed(AssertionError):
    """The learner's function disagrees with the package; the message says where.

    IPython shows exceptions that define ``_render_traceback_`` with the lines it returns instead of a
    traceback: the learner sees the message and where to get a hint, nothing else.
    """

    exercise: str | None = None     # set by @exercise: the name the hint ladder knows
    module: str | None = None       # the chapter module's short name, e.g. "ch04_update"

    def _render_traceback_(self):
        lines = [f"ExerciseFailed: {self}"]
        if self.exercise and self.module:
            lines.append(f"(stuck? {self.module}.hint({self.exercise!r}) gives one more hint per call)")
        return lines


class ReferenceGiven(ExerciseFailed):
    """The check was given the package's own answer (``check_observe(measurement.observe)``): one line."""

    def _render_traceback_(self):
        return [f"ExerciseFailed: {self}"]


class CheckResult:
    """What a decorated check returns: true when passed, false when not solved yet.

    It displays nothing in a notebook (``_ipython_display_``), so a cell that ends with a check shows only
    the check's own line, and ``if check(func): ...`` runs code that needs the learner's answer only
    when it passed.
    """

    def __init__(self, solved: bool):
        self.solved = bool(solved)

    def __bool__(self) -> bool:
        return self.solved

    def __repr__(self) -> str:
        return "passed" if self.solved else "not solved yet"

    def _ipython_display_(self) -> None:
        pass


class NotSolved(Exception):
    """The learner's function is still the student edition's stub (it raised ``NotImplementedError``)."""


def passed(what: str) -> None:
    """Report a passed check with one stable line."""
    print(f"✓ {what}")


# ------------------------------------------------------------------ hint ladders
def hint_ladder(hints: dict[str, list[str]]):
    """Return ``hint(exercise=None, reset=False)`` that prints one more of ``hints[exercise]`` per call.

    The ladder of each exercise is ordered from general to nearly the answer; after the last hint the
    last one is repeated with a note that there are no more. ``hint()`` lists the exercise names.
    """
    for name, ladder in hints.items():
        if len(ladder) < 3:
            raise ValueError(f"hints[{name!r}]: at least three hints per exercise, got {len(ladder)}")
    given = dict.fromkeys(hints, 0)

    def hint(exercise: str | None = None, reset: bool = False) -> None:
        if exercise is None:
            print("exercises with hints: " + ", ".join(repr(n) for n in hints))
            return
        if exercise not in hints:
            raise ValueError(f"exercise: unknown name {exercise!r}; this chapter has {', '.join(map(repr, hints))}")
        if reset:
            given[exercise] = 0
        ladder = hints[exercise]
        k = given[exercise]
        if k >= len(ladder):
            print(f"no more hints for {exercise!r}; the last one was:\n  {ladder[-1]}")
            return
        given[exercise] = k + 1
        print(f"hint {k + 1}/{len(ladder)} for {exercise!r}: {ladder[k]}")

    hint.hints = hints
    return hint


# ------------------------------------------------------------------ outcomes of earlier checks
# learner function → (exercise name, True passed / False failed / None not solved); weak so functions
# the learner redefines are forgotten with them.
_outcomes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _called_functions(func):
    """The learner functions ``func`` calls by name (global or closure) that an earlier check has seen."""
    code = getattr(func, "__code__", None)
    glb = getattr(func, "__globals__", {})
    if code is None:
        return []
    names, stack = set(), [code]
    while stack:                                   # names used in nested functions and comprehensions too
        c = stack.pop()
        names.update(c.co_names)
        stack.extend(k for k in c.co_consts if hasattr(k, "co_names"))
    scope = dict(glb)
    for n, cell in zip(code.co_freevars, getattr(func, "__closure__", None) or (), strict=True):
        try:                                       # functions the learner's code reaches through a closure
            scope[n] = cell.cell_contents
        except ValueError:                         # an empty cell
            pass
    names.update(code.co_freevars)
    found = []
    for n in sorted(names):
        g = scope.get(n)
        if g is not None and g is not func and not isinstance(g, type):
            try:
                if g in _outcomes:
                    found.append((n, g))
            except TypeError:                      # not weak-referenceable: not a learner function
                pass
    return found


def _earlier_problem(func) -> str | None:
    """Say which earlier exercise ``func`` relies on that did not pass, if any."""
    for n, g in _called_functions(func):
        exercise, ok = _outcomes[g]
        own = getattr(g, "__name__", n)
        n = n if own == n else f"{n} ({own})"
        if ok is False:
            return f"{_name_of(func)} calls {n}, which failed its own check ({exercise!r}): fix that one first"
        if ok is None:
            return f"{_name_of(func)} calls {n}, which is not solved yet ({exercise!r}): solve that one first"
    return None


def solved(func) -> bool:
    """Whether ``func`` passed its exercise's check earlier in this session (a notebook guards later code that
    runs the learner's function with it: ``if solved(my_slam_loop): ...``)."""
    try:
        return func in _outcomes and _outcomes[func][1] is True
    except TypeError:
        return False


def _name_of(func) -> str:
    return getattr(func, "__name__", "your function")


def exercise(name: str):
    """Decorate a chapter's ``check_x(func, ...)``: hints on failure, "not solved yet" for a stub.

    See the module docstring. The wrapped check returns a true :class:`CheckResult` (passed) or a false
    one (not solved yet) and raises :class:`ExerciseFailed` for a wrong answer.
    """

    def wrap(check):
        module = check.__module__.rsplit(".", 1)[-1]

        @functools.wraps(check)
        def checked(func, *args, **kwargs):
            given = references.reference_given(func, name)
            if given:
                raise ReferenceGiven(f"{given} is the package's own answer to {name!r}: "
                                     "the check needs a function you wrote") from None
            previous, _checking[0] = _checking[0], name
            try:
                check(func, *args, **kwargs)
            except NotSolved as exc:
                _remember(func, name, None)
                print(f"not solved yet — {exc}. When you have written it, run this cell again "
                      f"({module}.hint({name!r}) gives one more hint per call).")
                return CheckResult(False)
            except ExerciseFailed as exc:
                _remember(func, name, False)
                earlier = _earlier_problem(func)
                if earlier:
                    exc.args = (f"{earlier}. Meanwhile: {exc}",)
                exc.exercise, exc.module = name, module
                raise exc.with_traceback(None) from None
            finally:
                _checking[0] = previous
            _remember(func, name, True)
            return CheckResult(True)

        checked.exercise = name
        return checked

    return wrap


#: the exercise whose check is running: while grading, :func:`call` refuses that exercise's references
_checking: list[str | None] = [None]


def _remember(func, name, ok) -> None:
    try:
        _outcomes[func] = (name, ok)
    except TypeError:                              # a builtin or another non-referenceable callable
        pass


# ------------------------------------------------------------------ calling the learner's code
def describe(value) -> str:
    """A short description of an argument: type and shape, never thousands of characters of values."""
    if isinstance(value, np.ndarray):
        if value.ndim == 1 and value.size <= 4:
            return "[" + ", ".join(f"{float(v):.4g}" for v in value) + "]"
        return f"array{value.shape}"
    if isinstance(value, (bool, int, float, np.floating, np.integer)):
        return f"{value:.6g}" if isinstance(value, (float, np.floating)) else repr(value)
    if isinstance(value, (list, tuple, dict)):
        return f"{type(value).__name__} of {len(value)}"
    return type(value).__name__


def _learner_line(exc: BaseException) -> str:
    """``line N: <source>`` of the deepest frame outside the package (the learner's code), if any."""
    frames = traceback.extract_tb(exc.__traceback__)
    package = __file__.rsplit("exercises", 1)[0]
    own = [f for f in frames if not f.filename.startswith(package) and "site-packages" not in f.filename
           and not f.filename.startswith(sys.prefix)]
    if not own:
        return ""
    f = own[-1]
    src = f" `{f.line.strip()}`" if f.line else ""
    return f" in {f.name}, line {f.lineno}:{src}"


def _shorten(text: str, limit: int = 300) -> str:
    return text if len(text) <= limit else text[:limit] + f" … ({len(text) - limit} more characters)"


def _arrays_in(value):
    """The numpy arrays among ``value`` or one level inside it (a list, tuple or dict of arrays)."""
    if isinstance(value, np.ndarray):
        return [("", value)]
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, (list, tuple)) else ()
    return [(f"[{k!r}]", v) for k, v in items if isinstance(v, np.ndarray)]


def _parameter_names(func, n: int) -> list[str]:
    try:
        names = list(inspect.signature(func).parameters)
    except (TypeError, ValueError):
        names = []
    return [names[i] if i < len(names) else f"argument {i + 1}" for i in range(n)]


def _mutated(func, args, before) -> str | None:
    """The first argument (by the learner's parameter name) whose arrays differ from their copies ``before``."""
    names = _parameter_names(func, len(args))
    for i, arg in enumerate(args):
        for (where, array), kept in zip(_arrays_in(arg), before[i], strict=False):
            if array.shape != kept.shape or not np.array_equal(array, kept, equal_nan=True):
                return names[i] + where
    return None


def call(func, *args, name: str = "your function"):
    """Call the learner's function, turning a crash into a readable failure (see the module docstring).

    The learner's function must leave its array arguments as they were: one that writes into an input
    (``cov[:3, :3] = …`` without a copy) is refused with its own message, even when its result is right.
    """
    if not callable(func):
        raise ExerciseFailed(f"{name} must be a function, got {type(func).__name__}")
    before = [[a.copy() for _, a in _arrays_in(arg)] for arg in args]
    with references.refusing(_checking[0]) as refused:
        try:
            out = func(*args)
        except (ExerciseFailed, NotSolved):
            raise
        except references.ReferenceRefused:
            pass
        except NotImplementedError as exc:             # the student edition's stub, here or in a function it calls
            _not_solved(func, exc, name)
        except Exception as exc:  # the learner's bug, reported with where it happened and what it was given
            given = ", ".join(describe(a) for a in args)
            raise ExerciseFailed(f"{name}({given}) raised {type(exc).__name__}: {_shorten(str(exc))}"
                                 f"{_learner_line(exc)}") from None
    if refused:                                    # even when the learner's code caught the refusal
        raise ExerciseFailed(f"{name} calls {refused[0]}, the package's own answer to this exercise, which "
                             "grading refuses: write the computation yourself")
    changed = _mutated(func, args, before)
    if changed:
        raise ExerciseFailed(f"{name} changed its input {changed} in place: the caller's array is not the same "
                             f"after the call. Work on a copy (e.g. new = {changed.split('[')[0]}.copy()) and "
                             "return the result; the filter still needs the old values")
    return out


def _not_solved(func, exc: NotImplementedError, name: str):
    """Raise :class:`NotSolved` for the stub ``func`` (or the stub it calls) that raised ``exc``."""
    frames = traceback.extract_tb(exc.__traceback__)
    inner = frames[-1].name if frames else ""
    own = getattr(func, "__name__", name)
    if len(frames) > 2 and inner != own and inner in getattr(func, "__globals__", {}):
        raise NotSolved(f"{own} calls {inner}, which is still a stub (raises NotImplementedError)") from None
    raise NotSolved(f"{own} still raises NotImplementedError") from None


def expect_close(got, expected, what: str, *, inputs: str = "", atol: float = 1e-9, rtol: float = 1e-7) -> None:
    """Raise :class:`ExerciseFailed` naming ``what`` unless ``got`` matches ``expected`` in shape and value."""
    expected = np.asarray(expected, dtype=float)
    try:
        got = np.asarray(got, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ExerciseFailed(f"{what}: could not read your result as numbers ({_shorten(str(exc))})") from None
    where = f" for {inputs}" if inputs else ""
    if got.shape != expected.shape:
        raise ExerciseFailed(f"{what}{where}: shape {got.shape}, expected {expected.shape}")
    if not np.all(np.isfinite(got)):
        raise ExerciseFailed(f"{what}{where}: contains NaN or inf: {_shorten(str(got.tolist()))}")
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


def print_mistakes(mistakes: dict, names=(), check=None) -> None:
    """Print what a check says about the usual slips, its messages only (never an answer).

    ``mistakes`` maps a slip's name to ``(check, wrong_function)``, or to ``wrong_function`` alone when one
    ``check`` serves them all; ``names`` picks some (default all). Each module's ``show_mistakes`` is this.
    """
    for what in names or mistakes:
        chk, wrong = (check, mistakes[what]) if check is not None else mistakes[what]
        try:
            chk(wrong)
        except ExerciseFailed as exc:
            print(f"{what}:\n  {exc}\n")
