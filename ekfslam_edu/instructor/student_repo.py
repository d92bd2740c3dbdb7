"""The student repository: the whole course with the student notebooks, in a git history of its own.

``python -m ekfslam_edu student-repo DIR`` takes the instructor checkout's committed files
(``git archive HEAD``: the package, data, tests, ``binder/``, ``notebooks/nbval_sanitize.cfg``, …),
replaces every notebook by its student version and commits the lot in repository ``DIR``. The first run
makes a new repository whose only commit is that one: nothing in it leads back to the instructor's
history. Run it again on the same ``DIR`` to refresh it mid-term: it adds one commit on top of the
student history (a fast-forward, which nbgitpuller and ``git pull`` merge like any upstream change).
Every commit names the instructor commit it was made from in a ``Student-Edition-Of:`` trailer; only a
repository whose last commit has that trailer, with a clean work tree, is refreshed.
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import tarfile
import tempfile
from pathlib import Path

from ekfslam_edu.instructor import student_edition
from ekfslam_edu.util import cli as _cli

TRAILER = "Student-Edition-Of"
BRANCH = "main"
#: the line put at the top of the student repository's README
README_NOTE = ("> **Student edition.** The exercises in `notebooks/` are yours to solve; the instructor edition "
               "with the solutions is kept in a separate repository.\n\n")
#: commits are made with this identity when git has none configured
IDENTITY = ("-c", "user.name=ekfslam-edu student edition", "-c", "user.email=student-edition@ekfslam-edu.invalid")


def git(*args, cwd, what: str) -> str:
    """Run ``git args`` in ``cwd``; a failure becomes ``ValueError`` naming ``what``."""
    try:
        proc = subprocess.run(["git", *args], cwd=cwd, capture_output=True, timeout=300)
    except FileNotFoundError:
        raise ValueError(f"{what}: git is not installed") from None
    if proc.returncode != 0:
        reason = " ".join(proc.stderr.decode(errors="replace").split()) or f"git {args[0]} failed"
        raise ValueError(f"{what}: {reason}")
    return proc.stdout.decode(errors="replace")


def _identity(cwd) -> tuple[str, ...]:
    proc = subprocess.run(["git", "config", "user.email"], cwd=cwd, capture_output=True)
    return () if proc.returncode == 0 and proc.stdout.strip() else IDENTITY


def _existing_student_repo(repo: Path) -> bool:
    """Whether ``repo`` is to be created (False) or refreshed (True); refuse anything else."""
    if not repo.exists():
        return False
    if not repo.is_dir():
        raise ValueError(f"--repo: {repo} exists and is not a directory")
    if not any(repo.iterdir()):
        return False
    if not (repo / ".git").exists():
        raise ValueError(f"--repo: {repo} is not empty and not a student repository made by this command")
    last = subprocess.run(["git", "log", "-1", "--format=%B"], cwd=repo, capture_output=True, text=True)
    if last.returncode != 0 or f"{TRAILER}:" not in last.stdout:
        raise ValueError(f"--repo: {repo} is a git repository not made by this command (its last commit has no "
                         f"{TRAILER} trailer)")
    if git("status", "--porcelain", cwd=repo, what="--repo").strip():
        raise ValueError(f"--repo: {repo} has uncommitted changes; commit or remove them first")
    return True


def _course_files(checkout: Path, rev: str, dest: Path) -> str:
    """Extract the committed files of ``rev`` into ``dest``; return the full commit hash."""
    commit = git("rev-parse", "--verify", f"{rev}^{{commit}}", cwd=checkout, what="--rev").strip()
    data = subprocess.run(["git", "archive", "--format=tar", commit], cwd=checkout, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        if hasattr(tarfile, "data_filter"):
            tar.extractall(dest, filter="data")
        else:  # pragma: no cover - Python < 3.10.12
            tar.extractall(dest)
    return commit


def _studentize(tree: Path) -> dict[str, int]:
    """Replace ``tree/notebooks/*.ipynb`` by their student versions; mark the README."""
    counts = {}
    for path in sorted((tree / "notebooks").glob("*.ipynb")):
        nb, counts[path.name] = student_edition.student_notebook(student_edition.read_notebook(path), path.name)
        path.write_text(json.dumps(nb, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    readme = tree / "README.md"
    if readme.is_file():
        text = readme.read_text(encoding="utf-8")
        title, _, rest = text.partition("\n")
        readme.write_text(f"{title}\n\n{README_NOTE}{rest.lstrip(chr(10))}", encoding="utf-8")
    return counts


def _commit(repo: Path, commit: str) -> str:
    git("add", "-A", cwd=repo, what="--repo")
    message = (f"Student edition of the course\n\nNotebooks with the exercises' solutions replaced by stubs, "
               f"made by python -m ekfslam_edu student-repo.\n\n{TRAILER}: {commit}\n")
    git(*_identity(repo), "commit", "-q", "--allow-empty", "-m", message, cwd=repo, what="--repo")
    return git("rev-parse", "HEAD", cwd=repo, what="--repo").strip()


def _put_in_place(work: Path, repo: Path) -> None:
    """Move the finished repository ``work`` to the new or empty folder ``repo`` (one rename when possible)."""
    try:
        repo.parent.mkdir(parents=True, exist_ok=True)
        if repo.is_dir():
            repo.rmdir()                               # empty: checked by _existing_student_repo
        shutil.move(str(work), str(repo))
    except OSError as e:
        raise ValueError(f"--repo: cannot create {repo} ({e.strerror or e})") from None


def write_student_repo(repo, checkout=None, rev: str = "HEAD") -> dict:
    """Create or refresh the student repository ``repo`` from commit ``rev`` of the instructor ``checkout``.

    Returns ``{"commit", "created", "changed", "notebooks": {name: blocks replaced}}``. ``repo`` appears
    whole or not at all on creation; a refresh is a fast-forward of its clean work tree.
    """
    checkout = Path(checkout or student_edition.NOTEBOOKS.parent)
    repo = Path(repo)
    top = Path(git("rev-parse", "--show-toplevel", cwd=checkout, what="--checkout").strip()).resolve()
    if repo.resolve() == top or top in repo.resolve().parents:
        raise ValueError(f"--repo: {repo} is inside the instructor checkout {top}")
    refresh = _existing_student_repo(repo)
    with tempfile.TemporaryDirectory(prefix="student-edition-") as scratch:
        work = Path(scratch) / "repo"
        if refresh:
            git("clone", "-q", "--no-hardlinks", str(repo.resolve()), str(work), cwd=scratch, what="--repo")
            for name in git("ls-files", "-z", cwd=work, what="--repo").split("\0"):
                if name:
                    (work / name).unlink(missing_ok=True)
        else:
            git("init", "-q", "-b", BRANCH, str(work), cwd=scratch, what="--repo")
        source = _course_files(checkout, rev, work)
        counts = _studentize(work)
        if not counts:
            raise ValueError(f"--checkout: {top} has no notebooks/*.ipynb at {rev}")
        changed = not refresh or bool(git("status", "--porcelain", cwd=work, what="--repo").strip())
        head = _commit(work, source) if changed else git("rev-parse", "HEAD", cwd=repo, what="--repo").strip()
        if refresh and changed:
            git("pull", "-q", "--ff-only", str(work), BRANCH, cwd=repo, what="--repo")
        elif not refresh:
            _put_in_place(work, repo)
    return {"commit": head, "created": not refresh, "changed": changed, "notebooks": counts}


def cli(argv) -> int:
    def main(argv):
        parser = _cli.Parser(prog="python -m ekfslam_edu student-repo",
                             description="Create or refresh the student repository: the course with the student "
                                         "notebooks, in a git history of its own (push it to a separate remote).")
        parser.add_argument("repo", help="the student repository's folder (new, empty, or made by this command)")
        parser.add_argument("--checkout", default=str(student_edition.NOTEBOOKS.parent),
                            help="the instructor checkout (default: the one the package is installed from)")
        parser.add_argument("--rev", default="HEAD", help="the instructor commit to publish (default: HEAD)")
        args = _cli.parse_args(parser, argv)
        out = write_student_repo(args.repo, args.checkout, args.rev)
        what = "created" if out["created"] else ("refreshed" if out["changed"] else "already up to date")
        print(f"student repository {what}: {args.repo} at {out['commit'][:12]} ({len(out['notebooks'])} notebooks, "
              f"{sum(out['notebooks'].values())} solution blocks replaced by stubs)")
        return 0
    return _cli.run_command(main, argv)
