"""The student edition: every notebook with its exercise solutions replaced by stubs, outputs cleared.

``python -m ekfslam_edu student-edition --out DIR [--force] [--notebooks DIR]``

The instructor notebooks mark each solution the way nbgrader does, with lines ``### BEGIN SOLUTION``
and ``### END SOLUTION`` inside the exercise cell. The student edition replaces everything from the
first marker to the second (both included) with the stub nbgrader's ``ClearSolutions`` writes::

    # YOUR CODE HERE
    raise NotImplementedError("your code here")

indented like the ``### BEGIN SOLUTION`` line (markdown and raw cells get ``YOUR ANSWER HERE``); a cell tagged
``solution`` is dropped whole. Markers match
case-insensitively; a marker-like line in another form (``# begin solution``) is an error. A stub makes
the exercise's check print ``not solved yet — …`` and return a false result instead of failing (see
:mod:`ekfslam_edu.exercises`), so every student notebook still runs top to bottom.

These few lines are written here rather than taken from nbgrader because nbgrader's preprocessors
pull in SQLAlchemy, alembic, Mako and RapidFuzz for a database the course does not use. Notebooks are
read and written as JSON (nbformat 4); the student folder appears complete or not at all.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

from ekfslam_edu.util import cli as _cli, atomic

BEGIN = "### BEGIN SOLUTION"
END = "### END SOLUTION"
CODE_STUB = ("# YOUR CODE HERE", 'raise NotImplementedError("your code here")')
MARKDOWN_STUB = ("YOUR ANSWER HERE",)
#: a cell with this tag in ``metadata.tags`` (solution prose, a wrong answer shown, the last hint) is dropped
SOLUTION_TAG = "solution"

#: where the instructor notebooks live in a source checkout (the package is installed editable)
NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


def _lines(source) -> list[str]:
    """A cell's source (a string or nbformat's list of lines) as lines without their line ends."""
    text = "".join(source) if isinstance(source, list) else str(source)
    return text.split("\n")


def marker(line: str, where: str = "cell") -> str | None:
    """``BEGIN`` or ``END`` when ``line`` is a solution marker (any case), else ``None``.

    A line that reads like a marker in another form (``#begin solution``, ``### END SOLUTION here``)
    raises ``ValueError`` naming ``where``: it would otherwise leave the solution in the student edition.
    """
    mark = line.strip()
    folded = " ".join(mark.upper().split())
    if folded in (BEGIN, END):
        return folded
    words = mark.lstrip("#").strip().upper()
    if words.startswith(("BEGIN SOLUTION", "END SOLUTION", "BEGIN_SOLUTION", "END_SOLUTION")):
        raise ValueError(f"{where}: malformed solution marker {mark!r} (write {BEGIN} / {END} on a line of its own)")
    return None


def solution_blocks(source, where: str = "cell") -> list[list[str]]:
    """The lines strictly between each ``### BEGIN SOLUTION`` / ``### END SOLUTION`` pair of ``source``.

    Markers match in any case. Raises ``ValueError`` naming ``where`` for an unpaired, nested or malformed marker.
    """
    blocks, current = [], None
    for k, line in enumerate(_lines(source), start=1):
        mark = marker(line, f"{where}: line {k}")
        if mark == BEGIN:
            if current is not None:
                raise ValueError(f"{where}: line {k}: {BEGIN} inside another solution block")
            current = []
        elif mark == END:
            if current is None:
                raise ValueError(f"{where}: line {k}: {END} without {BEGIN}")
            blocks.append(current)
            current = None
        elif current is not None:
            current.append(line)
    if current is not None:
        raise ValueError(f"{where}: {BEGIN} without {END}")
    return blocks


def clear_solutions(source, stub=CODE_STUB, where: str = "cell") -> tuple[str, int]:
    """Replace each solution block of ``source`` (markers included) with ``stub``, indented like its
    ``### BEGIN SOLUTION`` line. Returns the new source and the number of blocks replaced."""
    solution_blocks(source, where)                 # validates the pairing first
    out, inside, count = [], False, 0
    for line in _lines(source):
        mark = marker(line, where)
        if mark == BEGIN:
            indent = line[:len(line) - len(line.lstrip())]
            out.extend(indent + s for s in stub)
            inside, count = True, count + 1
        elif mark == END:
            inside = False
        elif not inside:
            out.append(line)
    return "\n".join(out), count


def _as_source(text: str) -> list[str]:
    """nbformat's on-disk form: a list of lines, each but the last ending in a newline."""
    lines = text.split("\n")
    return [line + "\n" for line in lines[:-1]] + ([lines[-1]] if lines[-1] else [])


def _tagged_solution(cell: dict) -> bool:
    tags = (cell.get("metadata") or {}).get("tags") or []
    return isinstance(tags, list) and SOLUTION_TAG in tags


def student_notebook(nb: dict, name: str = "notebook", released: bool = False) -> tuple[dict, int]:
    """The student version of notebook ``nb`` (an nbformat-4 dict): solutions stubbed, outputs cleared.

    A cell tagged ``solution`` is dropped whole; a cell that held a solution block loses its attachments;
    raw cells are stubbed like markdown. ``released`` keeps the solutions (a chapter given out after its
    deadline) and only clears the outputs. Returns the new notebook and its number of solution blocks
    (tagged cells included). ``nb`` is not modified.
    """
    if not isinstance(nb, dict) or not isinstance(nb.get("cells"), list) or nb.get("nbformat") != 4:
        raise ValueError(f"{name}: not an nbformat-4 notebook")
    nb = copy.deepcopy(nb)
    total, kept = 0, []
    for i, cell in enumerate(nb["cells"]):
        where = f"{name}: cell {i}"
        if not isinstance(cell, dict):
            raise ValueError(f"{where}: not a cell")
        stub = CODE_STUB if cell.get("cell_type") == "code" else MARKDOWN_STUB
        text, n = clear_solutions(cell.get("source", ""), stub, where)
        if cell.get("cell_type") == "code":
            cell["outputs"] = []
            cell["execution_count"] = None
            cell.get("metadata", {}).pop("execution", None)
        if _tagged_solution(cell) and not released:
            total += 1
            continue
        if n and not released:
            cell["source"] = _as_source(text)
            cell.pop("attachments", None)
        total += n
        kept.append(cell)
    nb["cells"] = kept
    nb.get("metadata", {}).pop("widgets", None)      # saved widget state belongs to the cleared outputs
    return nb, total


def has_solutions(notebooks=NOTEBOOKS) -> bool:
    """Whether ``notebooks/`` is the instructor edition: some notebook holds a solution block.

    Tests that need the solutions skip on the student edition with this (``pytest.mark.skipif``).
    """
    for path in sorted(Path(notebooks).rglob("*.ipynb")):
        for cell in read_notebook(path).get("cells", []):
            if _tagged_solution(cell) or any(marker(line, path.name) == BEGIN for line in _lines(cell.get("source", ""))):
                return True
    return False


def read_notebook(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a notebook (invalid JSON at line {e.lineno})") from None


def write_student_edition(out, notebooks=NOTEBOOKS, force: bool = False) -> dict[str, int]:
    """Write the student edition of every ``notebooks/*.ipynb`` into folder ``out``.

    The folder is built in a temporary sibling and renamed into place when complete; an existing
    non-empty ``out`` is refused unless ``force`` (then it is replaced whole). Returns
    ``{notebook file name: solution blocks replaced}``.
    """
    notebooks = Path(notebooks)
    if not notebooks.is_dir():
        raise ValueError(f"--notebooks: {notebooks} is not a folder (the student edition is made from a "
                         "source checkout of the course)")
    paths = sorted(p for p in notebooks.rglob("*.ipynb") if ".ipynb_checkpoints" not in p.parts)
    if not paths:
        raise ValueError(f"--notebooks: {notebooks} holds no .ipynb files")
    out = Path(out)
    if out.resolve() == notebooks.resolve():
        raise ValueError(f"--out: {out} is the instructor notebooks' folder")
    students = {p.relative_to(notebooks).as_posix(): student_notebook(read_notebook(p), p.relative_to(notebooks).as_posix())
                for p in paths}                                                   # all checked first
    with atomic.replace_directory(out, force=force, name="--out") as tmp:
        for file_name, (nb, _) in students.items():
            (tmp / file_name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / file_name).write_text(json.dumps(nb, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    return {file_name: n for file_name, (_, n) in students.items()}


def cli(argv) -> int:
    def main(argv):
        parser = _cli.Parser(prog="python -m ekfslam_edu student-edition",
                             description="Write the student edition: exercise solutions replaced by stubs, "
                                         "outputs cleared.")
        parser.add_argument("--out", required=True, help="folder to write the student notebooks into")
        parser.add_argument("--force", action="store_true", help="replace a non-empty --out folder")
        parser.add_argument("--notebooks", default=str(NOTEBOOKS),
                            help="folder of the instructor notebooks (default: the checkout's notebooks/)")
        args = _cli.parse_args(parser, argv)
        counts = write_student_edition(args.out, args.notebooks, force=args.force)
        print(f"student edition: {len(counts)} notebooks, {sum(counts.values())} solution blocks replaced "
              f"by stubs, in {args.out}")
        return 0
    return _cli.run_command(main, argv)
