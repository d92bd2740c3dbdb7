"""The repository launches on Binder / JupyterHub as it is: repo2docker accepts ``binder/``.

``jupyter-repo2docker --no-build --no-run`` only writes the build recipe (a Dockerfile) and
needs no container engine, so this runs anywhere in a second or two.  It checks what
repo2docker will actually do with ``binder/``, and the locks: ``binder/requirements.txt`` (the
learners' stack, exact versions, no test tool) and ``requirements-test.txt`` (the test tools) pin
everything, satisfy pyproject.toml's lower bounds, and are what the tests run on.
"""

from __future__ import annotations

import os
import subprocess
from importlib import metadata
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.utils import canonicalize_name

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    tomllib = None

REPO = Path(__file__).resolve().parents[2]
BINDER = REPO / "binder"


def _requirement_lines(path: Path) -> list[str]:
    lines = []
    for raw in path.read_text(encoding="utf-8").splitlines():
        line = raw.split(" #", 1)[0].strip()
        if line and not line.startswith("#"):
            lines.append(line)
    return lines


def _is_local(line: str) -> bool:
    """``-e .``, ``./pkg``, ``file:…``, ``-r other.txt``: anything pointing into the checkout."""
    return line.startswith(("-e", "--editable", "-r", "--requirement", "-c", ".", "/", "file:"))


def _requirements(path: Path) -> dict[str, Requirement]:
    reqs = {}
    for line in _requirement_lines(path):
        if _is_local(line):
            continue
        req = Requirement(line)
        reqs[canonicalize_name(req.name)] = req
    return reqs


def _pins(path: Path) -> dict[str, str]:
    pins = {}
    for line in _requirement_lines(path):
        if _is_local(line):
            continue
        req = Requirement(line)
        specs = list(req.specifier)
        assert len(specs) == 1 and specs[0].operator == "==", f"{path.name}: {line!r} is not pinned to one version"
        name = canonicalize_name(req.name)
        assert name not in pins, f"{path.name}: {req.name} pinned twice"
        pins[name] = specs[0].version
    return pins


LEARNERS = _pins(BINDER / "requirements.txt")
TESTS = _pins(REPO / "requirements-test.txt")
# pytest is no longer test-only: gtsam 4.3 (the smoothing chapter) requires it, so the learners' lock pins it
TEST_ONLY = {"nbval", "ruff", "playwright", "jupyter-repo2docker", "coverage", "docker"}


def _project():
    if tomllib is None:
        pytest.skip("tomllib needs Python 3.11 to read pyproject.toml")
    return tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]


def test_environment_installs_the_two_locks_and_the_package():
    lines = _requirement_lines(REPO / "environment.txt")
    assert lines == ["-r binder/requirements.txt", "-r requirements-test.txt", "-e ."], lines
    assert not set(LEARNERS) & set(TESTS), f"pinned in both files: {sorted(set(LEARNERS) & set(TESTS))}"


def test_the_learners_lock_carries_no_test_tool():
    assert not TEST_ONLY & set(LEARNERS), f"binder/requirements.txt carries {sorted(TEST_ONLY & set(LEARNERS))}"
    assert TEST_ONLY <= set(TESTS), f"requirements-test.txt lacks {sorted(TEST_ONLY - set(TESTS))}"


def test_the_locks_satisfy_the_lower_bounds():
    project = _project()
    groups = {"dependencies": (project["dependencies"], LEARNERS),
              "notebooks": (project["optional-dependencies"]["notebooks"], LEARNERS)}
    groups.update({g: (project["optional-dependencies"][g], {**LEARNERS, **TESTS}) for g in ("grade", "test")})
    for group, (reqs, pins) in groups.items():
        for line in reqs:
            req = Requirement(line)
            name = canonicalize_name(req.name)
            assert name in pins, f"pyproject.toml {group}: {req.name} is not pinned"
            assert req.specifier.contains(pins[name], prereleases=True), (
                f"pyproject.toml {group}: {line} but the lock pins {req.name}=={pins[name]}")


def test_the_learners_lock_is_closed_and_installed_here():
    """Every requirement of a pinned learner package is pinned too (read from the installed metadata), and
    the environment running the tests is the lock (.ci/run installs environment.txt)."""
    env = {"extra": "", "python_version": f"{sys.version_info[0]}.{sys.version_info[1]}"}
    for name, version in {**LEARNERS, **TESTS}.items():
        assert metadata.version(name) == version, f"installed {name} {metadata.version(name)}, the lock pins {version}"
    for name in LEARNERS:
        for line in metadata.requires(name) or []:
            req = Requirement(line)
            if req.marker is None or req.marker.evaluate(env):
                assert canonicalize_name(req.name) in LEARNERS, f"{name} needs {req.name}, not in binder/requirements.txt"


def test_binder_requirements_have_no_local_paths():
    # A local path would make repo2docker skip its cached "pre-assemble" pip step, and pip
    # would resolve it against the build's working directory, not binder/.  The package
    # is installed by binder/postBuild instead.
    local = [line for line in _requirement_lines(BINDER / "requirements.txt") if _is_local(line)]
    assert not local, f"binder/requirements.txt must not point into the checkout: {local}"


def test_postbuild_installs_the_package():
    post = BINDER / "postBuild"
    assert post.is_file()
    assert os.access(post, os.X_OK), "binder/postBuild must be executable"
    text = post.read_text(encoding="utf-8")
    assert text.startswith("#!"), "binder/postBuild needs a shebang line"
    assert "pip install" in text and "-e ." in text


def test_runtime_python_satisfies_requires_python():
    runtime = (BINDER / "runtime.txt").read_text(encoding="utf-8").strip()
    name, _, version = runtime.partition("-")
    assert name == "python" and version, f"binder/runtime.txt should read python-X.Y, not {runtime!r}"
    if tomllib is None:
        pytest.skip("tomllib needs Python 3.11 to read pyproject.toml")
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert version in SpecifierSet(project["requires-python"]), (
        f"binder/runtime.txt asks for Python {version}, pyproject.toml requires "
        f"{project['requires-python']}"
    )


@pytest.fixture(scope="module")
def dockerfile() -> str:
    """The Dockerfile repo2docker would build, for the user Binder and JupyterHub use."""
    cmd = [
        sys.executable,
        "-m",
        "repo2docker",
        "--no-build",
        "--no-run",
        # Binder's defaults; as root, repo2docker would write a recipe it refuses to build.
        "--user-id",
        "1000",
        "--user-name",
        "jovyan",
        str(REPO),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, (
        f"repo2docker rejected the repository ({proc.returncode}):\n"
        f"{proc.stderr[-3000:]}\n{proc.stdout[-2000:]}"
    )
    assert "FROM " in proc.stdout, f"no Dockerfile printed:\n{proc.stdout[-2000:]}\n{proc.stderr}"
    return proc.stdout + "\n# stderr:\n" + proc.stderr


def test_repo2docker_accepts_binder_dir(dockerfile):
    install = 'pip install --no-cache-dir -r "binder/requirements.txt"'
    assert install in dockerfile, dockerfile[-3000:]
    assert "RUN ./binder/postBuild" in dockerfile, dockerfile[-3000:]
    # requirements first (cached image layer), the package after the repository is copied in
    copy_repo = dockerfile.index("COPY --chown=1000:1000 src/ ${REPO_DIR}/")
    assert dockerfile.index(install) < copy_repo < dockerfile.index("RUN ./binder/postBuild")


def test_repo2docker_uses_runtime_python(dockerfile):
    version = (BINDER / "runtime.txt").read_text(encoding="utf-8").strip().split("-", 1)[1]
    assert f"Building conda environment for python={version}" in dockerfile, dockerfile[-1500:]


def test_a_hub_image_installs_the_course_outside_home():
    """``--target-repo-dir`` puts the repository (and postBuild's editable install) where a persistent home
    mounted at /home/jovyan cannot hide it."""
    cmd = [sys.executable, "-m", "repo2docker", "--no-build", "--no-run", "--user-id", "1000", "--user-name",
           "jovyan", "--target-repo-dir", "/srv/ekfslam-edu", str(REPO)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # the recipe copies the repository to ${REPO_DIR} and runs postBuild there; repo2docker passes
    # --target-repo-dir as the REPO_DIR build argument (whose default is ${HOME})
    recipe = proc.stdout
    assert "ARG REPO_DIR=${HOME}" in recipe and "WORKDIR ${REPO_DIR}" in recipe, recipe[-3000:]
    assert recipe.index("COPY --chown=1000:1000 src/ ${REPO_DIR}/") < recipe.index("RUN ./binder/postBuild")
    app = pytest.importorskip("repo2docker.app").Repo2Docker(target_repo_dir="/srv/ekfslam-edu")
    assert app.target_repo_dir == "/srv/ekfslam-edu"
