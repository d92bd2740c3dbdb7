"""The leak check: no line of any answer in any file of the student repository.

:func:`answer_lines` collects every non-trivial line of every solution of the instructor edition: the lines
between ``### BEGIN SOLUTION`` / ``### END SOLUTION`` in any cell (code, markdown, raw) of any notebook,
subfolders included, and every line of a cell tagged ``solution``. :func:`find_leaks` reads every file of a
tree (notebooks cell by cell, their outputs and attachments too; other files as text, whatever their
name) and reports each line that equals one of them once normalised (:func:`normalise`: stripped, runs of
whitespace collapsed). Trivial lines (``return x``, ``pass``, brackets, a bare name, a comment) are
skipped (:func:`trivial`): they occur everywhere and carry no answer.
"""

from __future__ import annotations

import base64
import binascii
import json
import re
from pathlib import Path

from ekfslam_edu.instructor import student_edition

SOLUTION_TAG = student_edition.SOLUTION_TAG
_KEYWORDS = {"pass", "break", "continue", "else:", "try:", "finally:", "return", "raise", "yield", "...",
             "except:", "return None", "return True", "return False"}
_BARE = re.compile(r"(?:return\s+|yield\s+)?[\w.\[\]]+(?:\s*,\s*[\w.\[\]]+)*\s*[,:]?")


def normalise(line: str) -> str:
    """``line`` stripped, with each run of whitespace one space."""
    return " ".join(line.split())


def trivial(norm: str) -> bool:
    """Whether a normalised line is too common to be an answer: a keyword, a bracket, ``return x, y``, a
    comment, an import, a loop's or a condition's head, or under 20 characters besides spaces
    (``n = mean.size``, ``out = cov.copy()``)."""
    if not norm or norm.startswith("#") or norm in _KEYWORDS or norm.startswith(("import ", "from ")):
        return True
    if re.match(r"(for|while|if|elif|with|try|except|def|class)\b.*:$", norm):
        return True
    if len(norm.replace(" ", "")) < 20 or re.fullmatch(r"[\W_]*", norm):
        return True
    return bool(_BARE.fullmatch(norm)) and "=" not in norm and "(" not in norm


def tagged_solution(cell: dict) -> bool:
    """Whether ``cell`` carries the ``solution`` tag."""
    tags = (cell.get("metadata") or {}).get("tags") or []
    return isinstance(tags, list) and SOLUTION_TAG in tags


def _lines(source) -> list[str]:
    return ("".join(source) if isinstance(source, list) else str(source or "")).split("\n")


def notebooks_of(folder: Path) -> list[Path]:
    """Every ``.ipynb`` under ``folder`` (subfolders too), checkpoints left out."""
    return sorted(p for p in Path(folder).rglob("*.ipynb") if ".ipynb_checkpoints" not in p.parts)


def answer_lines(notebooks, skip=()) -> dict[str, str]:
    """``{normalised line: where it comes from}`` for every solution of the instructor notebooks under
    ``notebooks`` (chapters whose file name starts with one of ``skip``'s prefixes are left out: released)."""
    found = {}
    folder = Path(notebooks)
    for path in notebooks_of(folder):
        if path.name.startswith(tuple(skip)) and skip:
            continue
        nb = student_edition.read_notebook(path)
        rel = path.relative_to(folder).as_posix()
        for k, cell in enumerate(nb.get("cells", [])):
            where = f"{rel}: cell {k}"
            blocks = student_edition.solution_blocks(cell.get("source", ""), where)
            if tagged_solution(cell):
                blocks = [_lines(cell.get("source", ""))]
            for block in blocks:
                for line in block:
                    norm = normalise(line)
                    if not trivial(norm):
                        found.setdefault(norm, where)
    return found


def _attachment_texts(cell: dict):
    for name, bundle in (cell.get("attachments") or {}).items():
        for mime, data in (bundle or {}).items():
            try:
                raw = base64.b64decode("".join(data) if isinstance(data, list) else str(data), validate=False)
            except (binascii.Error, ValueError):
                raw = str(data).encode()
            yield f"attachment {name} ({mime})", raw.decode("utf-8", errors="replace")


def _notebook_texts(text: str):
    """``(where, text)`` for each cell's source, outputs and attachments of a notebook; ``None`` if not JSON."""
    try:
        nb = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return None
    cells = nb.get("cells") if isinstance(nb, dict) else None
    if not isinstance(cells, list):
        return None
    out = []
    for k, cell in enumerate(c for c in cells if isinstance(c, dict)):
        out.append((f"cell {k}", "\n".join(_lines(cell.get("source", "")))))
        for output in cell.get("outputs") or []:
            out.append((f"cell {k} output", json.dumps(output, ensure_ascii=False).replace("\\n", "\n")))
        out.extend((f"cell {k} {what}", t) for what, t in _attachment_texts(cell))
    out.append(("metadata", json.dumps(nb.get("metadata", {}), ensure_ascii=False).replace("\\n", "\n")))
    return out


def find_leaks(tree, answers: dict[str, str]) -> list[tuple[str, str, str]]:
    """``[(file, where in it, where the answer comes from)]`` for every line of every file under ``tree``
    (``.git`` left out) that is one of ``answers``' lines."""
    tree = Path(tree)
    leaks = []
    for path in sorted(tree.rglob("*")):
        rel = path.relative_to(tree)
        if rel.parts[0] == ".git" or path.is_symlink() or not path.is_file():
            continue
        text = path.read_bytes().decode("utf-8", errors="replace")
        parts = _notebook_texts(text) if path.suffix == ".ipynb" else None
        for where, body in parts if parts is not None else [("", text)]:
            for n, line in enumerate(body.split("\n"), start=1):
                for piece in line.split("\\n") if parts is not None else (line,):
                    origin = answers.get(normalise(piece.strip('",')))
                    if origin:
                        leaks.append((rel.as_posix(), f"{where} line {n}".strip(), origin))
    return leaks
