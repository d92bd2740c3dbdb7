"""No dotted name that can go stale silently: every command in ``python -m ekfslam_edu``'s table and every
package function the course's :data:`~ekfslam_edu.course.references.REFERENCES` names must resolve."""

from __future__ import annotations

import importlib

import pytest

from ekfslam_edu import __main__ as entry
from ekfslam_edu.course import references


@pytest.mark.parametrize("command", list(entry.COMMANDS))
def test_every_command_resolves_to_a_cli(command):
    module_name, help_ = entry.COMMANDS[command]
    module = importlib.import_module(module_name)       # raises, naming the module, if it is gone
    assert callable(getattr(module, "cli", None)), f"command {command!r}: {module_name} has no cli()"
    assert help_.strip(), f"command {command!r}: no one-line help"


@pytest.mark.parametrize("exercise", list(references.REFERENCES))
def test_every_reference_of_the_course_resolves(exercise):
    stale = [dotted for dotted in references.REFERENCES[exercise] if references.resolve(dotted) is None]
    assert not stale, f"REFERENCES[{exercise!r}] names what does not exist (renamed or moved?): {stale}"


def test_an_unknown_name_does_not_resolve():
    # the check above could not fail if resolve() found everything
    assert references.resolve("ekfslam_edu.models.motion.no_such_function") is None
    assert references.resolve("ekfslam_edu.no_such_module.f") is None
