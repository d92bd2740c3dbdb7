"""What makes each exercise's sandbox cheaper keeps its properties: the package copy carries bytecode, but
never that of a module whose answer it removed, and its changed modules are new files, never written through
a link; pid 1 of the namespaces starts without the package."""

from __future__ import annotations

import ast
import os
import subprocess
import sys

from ekfslam_edu.instructor import sandbox


def test_a_linked_copy_has_bytecode_but_none_of_the_answer_and_its_own_changed_file(tmp_path):
    root = sandbox.package_copy(tmp_path / "pkg", "observe", link=True)
    models = root / "ekfslam_edu" / "models"
    assert list((models / "__pycache__").glob("motion.*.pyc"))                 # unchanged: compiled once
    assert not list((models / "__pycache__").glob("measurement.*.pyc"))        # changed: no stale answer
    source = (models / "measurement.py").read_text(encoding="utf-8")
    observe = next(n for n in ast.parse(source).body if getattr(n, "name", None) == "observe")
    assert "grading removed it" in ast.unparse(observe) and len(observe.body) == 1
    pristine = sandbox._compiled_package() / "models"
    assert os.path.samefile(models / "motion.py", pristine / "motion.py")       # a link: nothing copied
    assert not os.path.samefile(models / "measurement.py", pristine / "measurement.py")
    original = ast.parse((pristine / "measurement.py").read_text(encoding="utf-8")).body
    assert len(next(n for n in original if getattr(n, "name", None) == "observe").body) > 1   # untouched


def test_a_plain_copy_shares_no_file(tmp_path):
    root = sandbox.package_copy(tmp_path / "pkg", "observe")
    motion = root / "ekfslam_edu" / "models" / "motion.py"
    assert not os.path.samefile(motion, sandbox._compiled_package() / "models" / "motion.py")


def test_the_namespaces_first_step_imports_only_the_standard_library():
    code = (f"import runpy, sys; runpy.run_path({str(sandbox.ENTER)!r}, run_name='probe'); "
            "print(sorted(m for m in sys.modules if m.startswith(('ekfslam_edu', 'numpy'))))")
    out = subprocess.run([sys.executable, "-B", "-I", "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
