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

import argparse
import io
import json
import shutil
import subprocess
import tarfile
import tempfile
from pathlib import Path, PurePosixPath

from ekfslam_edu.instructor import leaks, student_edition
from ekfslam_edu.util import cli as _cli

TRAILER = "Student-Edition-Of"
BRANCH = "main"
#: the line put at the top of the student repository's README
README_NOTE = ("> **Student edition.** The exercises in `notebooks/` are yours to solve; the instructor edition "
               "with the solutions is kept in a separate repository.\n\n")
#: the instructor's files, never in the student repository: the grading tools' tests and the tests that hold
#: answers (a test file in which the leak check finds an answer line is left out as well, and said so)
INSTRUCTOR_ONLY = ("tests/instructor", "tests/exercises/test_capstone.py", "tests/exercises/test_ch09_honesty.py",
                   "tests/exercises/test_exercises_core.py", "tests/association/test_association.py")
#: in the student repository's .gitattributes: git merges notebooks with nbdime's driver where it is configured
#: (``nbdime config-git --enable``; binder/start does it in the learners' image), the text merge elsewhere
MERGE_ATTRIBUTE = "*.ipynb merge=jupyternotebook diff=jupyternotebook"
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


def _unsafe_link(member: tarfile.TarInfo) -> str | None:
    """Why the archive member is a link ``student-repo`` refuses (absolute, or leading out of the tree)."""
    if not (member.issym() or member.islnk()):
        return None
    target = member.linkname
    if target.startswith("/") or PurePosixPath(target).is_absolute():
        return f"a link to the absolute path {target}"
    base = PurePosixPath(member.name).parent if member.issym() else PurePosixPath()
    depth = 0
    for part in (base / target).parts:
        depth += -1 if part == ".." else (0 if part == "." else 1)
        if depth < 0:
            return f"a link to {target}, outside the repository"
    return None


def _course_files(checkout: Path, rev: str, dest: Path) -> str:
    """Extract the committed files of ``rev`` into ``dest``; return the full commit hash."""
    commit = git("rev-parse", "--verify", f"{rev}^{{commit}}", cwd=checkout, what="--rev").strip()
    data = subprocess.run(["git", "archive", "--format=tar", commit], cwd=checkout, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        for member in tar.getmembers():
            why = _unsafe_link(member)
            if why:
                raise ValueError(f"{member.name}: {why}; student-repo refuses unsafe links (commit a copy instead)")
        if hasattr(tarfile, "data_filter"):
            tar.extractall(dest, filter="data")
        else:  # pragma: no cover - Python < 3.10.12
            tar.extractall(dest)
    return commit


def _studentize(tree: Path, release=()) -> dict[str, int]:
    """Replace every notebook of ``tree`` (subfolders too) by its student version, the chapters of ``release``
    with their solutions; leave the instructor's files out; mark the README."""
    for rel in INSTRUCTOR_ONLY:
        target = tree / rel
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        elif target.exists() or target.is_symlink():
            target.unlink()
    counts = {}
    for path in leaks.notebooks_of(tree):
        name = path.relative_to(tree).as_posix()
        released = path.name.startswith(tuple(f"{ch}_" for ch in release))
        nb, counts[name] = student_edition.student_notebook(student_edition.read_notebook(path), name, released)
        path.write_text(json.dumps(nb, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    attributes = tree / ".gitattributes"
    lines = attributes.read_text(encoding="utf-8").splitlines() if attributes.is_file() else []
    if MERGE_ATTRIBUTE not in lines:                        # notebooks merged by nbdime once it is configured
        attributes.write_text("\n".join([*lines, MERGE_ATTRIBUTE]) + "\n", encoding="utf-8")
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


def _drop_leaking_tests(tree: Path, answers) -> tuple[list[str], list[tuple[str, str, str]]]:
    """Remove every file under ``tests/`` holding an answer line; return those and the leaks left elsewhere."""
    found = leaks.find_leaks(tree, answers)
    dropped = sorted({f for f, _, _ in found if f.startswith("tests/")})
    for f in dropped:
        (tree / f).unlink()
    return dropped, [leak for leak in found if leak[0] not in dropped]


def write_student_repo(repo, checkout=None, rev: str = "HEAD", release=(), strict: bool = False) -> dict:
    """Create or refresh the student repository ``repo`` from commit ``rev`` of the instructor ``checkout``.

    ``release`` names chapters (``"04"``) whose solutions are given out. Test files holding an answer are
    left out; ``strict`` refuses to publish when an answer line is left anywhere else. Returns ``{"commit",
    "created", "changed", "notebooks": {name: blocks replaced}, "dropped": [test files], "leaks": [(file,
    where, origin)]}``. ``repo`` appears whole or not at all on creation; a refresh is a fast-forward.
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
        answers = leaks.answer_lines(work, skip=[f"{ch}_" for ch in release])     # the instructor's, before stubbing
        counts = _studentize(work, release)
        if not counts:
            raise ValueError(f"--checkout: {top} has no notebooks/*.ipynb at {rev}")
        missing = [ch for ch in release if not any(Path(n).name.startswith(f"{ch}_") for n in counts)]
        if missing:
            raise ValueError(f"--release: no chapter {missing[0]} among the notebooks")
        dropped, remaining = _drop_leaking_tests(work, answers)
        if strict and remaining:
            f, where, origin = remaining[0]
            raise ValueError(f"{f}: {where} is a line of the answer in {origin} ({len(remaining)} such lines in "
                             f"{len({r[0] for r in remaining})} files); nothing was published")
        changed = not refresh or bool(git("status", "--porcelain", cwd=work, what="--repo").strip())
        head = _commit(work, source) if changed else git("rev-parse", "HEAD", cwd=repo, what="--repo").strip()
        if refresh and changed:
            git("pull", "-q", "--ff-only", str(work), BRANCH, cwd=repo, what="--repo")
        elif not refresh:
            _put_in_place(work, repo)
    return {"commit": head, "created": not refresh, "changed": changed, "notebooks": counts, "dropped": dropped,
            "leaks": remaining}


def _chapter(text: str) -> str:
    if not (len(text) == 2 and text.isdigit()):
        raise argparse.ArgumentTypeError(f"a chapter is two digits (e.g. 04), got {text!r}")
    return text


def cli(argv) -> int:
    def main(argv):
        parser = _cli.Parser(prog="python -m ekfslam_edu student-repo",
                             description="Create or refresh the student repository: the course with the student "
                                         "notebooks, in a git history of its own (push it to a separate remote).")
        parser.add_argument("repo", help="the student repository's folder (new, empty, or made by this command)")
        parser.add_argument("--checkout", default=str(student_edition.NOTEBOOKS.parent),
                            help="the instructor checkout (default: the one the package is installed from)")
        parser.add_argument("--rev", default="HEAD", help="the instructor commit to publish (default: HEAD)")
        parser.add_argument("--release", action="append", default=[], type=_chapter, metavar="CHAPTER",
                            help="give out this chapter's solutions (e.g. 04; repeat for more)")
        parser.add_argument("--strict", action="store_true",
                            help="refuse to publish when an answer line is left in any file (tests holding one "
                                 "are always left out)")
        args = _cli.parse_args(parser, argv)
        out = write_student_repo(args.repo, args.checkout, args.rev, release=args.release, strict=args.strict)
        what = "created" if out["created"] else ("refreshed" if out["changed"] else "already up to date")
        print(f"student repository {what}: {args.repo} at {out['commit'][:12]} ({len(out['notebooks'])} notebooks, "
              f"{sum(out['notebooks'].values())} solution blocks replaced by stubs"
              + (f"; chapters released: {', '.join(args.release)}" if args.release else "") + ")")
        if out["dropped"]:
            print(f"left out {len(out['dropped'])} test file(s) holding answers: {', '.join(out['dropped'])}")
        if out["leaks"]:
            files = sorted({f for f, _, _ in out["leaks"]})
            print(f"warning: {len(out['leaks'])} answer line(s) remain in {len(files)} file(s) of the package "
                  f"(its reference implementations and the checks' helpers), e.g. {files[0]}; --strict refuses")
        return 0
    return _cli.run_command(main, argv)
