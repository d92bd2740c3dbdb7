"""What an LMS reads: a roster, a wide ``gradebook.csv`` and one short feedback file per learner.

``grade … --roster roster.csv --gradebook gradebook.csv --feedback DIR``. The roster is a CSV with a
header holding ``folder`` and ``id`` (extra columns ignored): the learner folder's name and the id the LMS
knows. The gradebook has one row per learner: ``id``, ``folder``, then one column per notebook (points
earned, the header saying out of how many) and ``total``. The points per exercise are
:mod:`ekfslam_edu.instructor.points`'s. ``DIR/<id>.txt`` lists each exercise's status, points and
one-line reason.
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

from ekfslam_edu.instructor import points as _points
from ekfslam_edu.util import atomic


def read_roster(path) -> dict[str, str]:
    """``{folder name: learner id}`` from a CSV with columns ``folder`` and ``id``; one clear line if not."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"--roster: {path}: cannot be read ({type(exc).__name__})") from None
    reader = csv.DictReader(io.StringIO(text))
    if not reader.fieldnames or not {"folder", "id"} <= {f.strip() for f in reader.fieldnames}:
        raise ValueError(f"--roster: {path}: needs a header with the columns folder and id")
    roster, ids = {}, set()
    for n, row in enumerate(reader, start=2):
        row = {k.strip(): (v or "").strip() for k, v in row.items() if k}
        folder, learner = row.get("folder", ""), row.get("id", "")
        if not folder or not learner:
            raise ValueError(f"--roster: {path}: line {n}: a folder and an id are both needed")
        if folder in roster or learner in ids:
            raise ValueError(f"--roster: {path}: line {n}: {folder if folder in roster else learner} appears twice")
        roster[folder] = learner
        ids.add(learner)
    return roster


def possible(course) -> dict[str, int]:
    """``{notebook: points possible}``."""
    return {nb: sum(_points.points(e["exercise"]) for e in ex) for nb, ex in course.items()}


def learner_points(rows, course) -> dict[str, dict[str, int]]:
    """``{learner: {notebook: points earned}}`` (a skipped folder earns zero everywhere)."""
    out = {}
    for r in rows:
        mine = out.setdefault(r["learner"], dict.fromkeys(course, 0))
        if r["status"] == "passed" and r["notebook"] in mine:
            mine[r["notebook"]] += _points.points(r["exercise"])
    return out


def gradebook_csv(rows, course, roster: dict[str, str], cell) -> str:
    """The wide gradebook; ``cell`` escapes each text cell (``grade.cell``)."""
    most = possible(course)
    earned = learner_points(rows, course)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["id", "folder", *(f"{nb.removesuffix('.ipynb')} (of {most[nb]})" for nb in course),
                     f"total (of {sum(most.values())})"])
    for learner, got in earned.items():
        writer.writerow([cell(roster.get(learner, learner)), cell(learner), *(got[nb] for nb in course),
                         sum(got.values())])
    return buf.getvalue()


def feedback_text(learner: str, rows, course) -> str:
    most, got = possible(course), learner_points(rows, course).get(learner, {})
    lines = [f"{learner}: {sum(got.values())} of {sum(most.values())} points", ""]
    for r in (r for r in rows if r["learner"] == learner):
        if not r["notebook"]:
            lines.append(f"not graded: {r['detail']}")
            continue
        worth = _points.points(r["exercise"])
        earned = worth if r["status"] == "passed" else 0
        lines.append(f"{r['notebook']} {r['exercise']}: {r['status']} ({earned}/{worth}) {r['detail'][:300]}".rstrip())
    return "\n".join(lines) + "\n"


def file_name(learner_id: str) -> str:
    """A safe file name for a learner id (letters, digits, ``._-``; anything else becomes ``_``)."""
    name = re.sub(r"[^\w.-]", "_", learner_id, flags=re.ASCII).lstrip(".") or "learner"
    return name[:100]


def write_feedback(folder, rows, course, roster: dict[str, str]) -> int:
    """One ``<id>.txt`` per learner into ``folder`` (replaced whole, only if this command wrote it)."""
    learners = list(dict.fromkeys(r["learner"] for r in rows))
    names = {}
    for learner in learners:
        base = file_name(roster.get(learner, learner))
        name, k = base, 2
        while name in names.values():
            name, k = f"{base}-{k}", k + 1
        names[learner] = name
    with atomic.replace_directory(folder, force=True, name="--feedback", command="grade") as tmp:
        for learner in learners:
            (tmp / f"{names[learner]}.txt").write_text(feedback_text(learner, rows, course), encoding="utf-8")
    return len(learners)
