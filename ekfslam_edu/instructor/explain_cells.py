"""Which cells grading runs for one exercise, and why: ``python -m ekfslam_edu.instructor.explain_cells NOTEBOOK FUNCTION``.

One line per code cell up to the one defining ``FUNCTION``: ``run`` or ``skip``
(:func:`ekfslam_edu.instructor.needed_cells.needed`), with the reason a kept cell is kept.
"""

from __future__ import annotations

import sys

from ekfslam_edu.instructor import needed_cells
from ekfslam_edu.instructor.sandbox_worker import defining_cells, notebook_cells


def explain(cells: list[str], target: int, names=()) -> list[str]:
    """One line per cell up to ``target``: kept or skipped, and what it binds (for an instructor's check)."""
    why: dict = {}
    keep = set(needed_cells.needed(cells, target, names, why))
    lines = []
    for k, src in enumerate(cells[:target + 1]):
        first = src.strip().split("\n")[0][:50]
        reason = "the exercise's cell" if k == target else why.get(k, "every cell before a kept one that reads all")
        lines.append(f"{k:3d} {'run ' if k in keep else 'skip'} {first:50s} {reason if k in keep else ''}")
    return lines


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m ekfslam_edu.instructor.explain_cells NOTEBOOK FUNCTION", file=sys.stderr)
        return 2
    try:
        cells = notebook_cells(argv[0])
    except (OSError, ValueError) as exc:
        print(f"error: {argv[0]}: {exc}", file=sys.stderr)
        return 2
    defining = defining_cells(cells, [argv[1]])
    if not defining:
        print(f"error: no cell of {argv[0]} defines {argv[1]}", file=sys.stderr)
        return 1
    print("\n".join(explain(cells, max(defining), [argv[1]])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
