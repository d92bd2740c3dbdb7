"""The bundled MR.CLAM folder with one robot's tables cut to their first seconds: the smallest input on which a test
of what a robot's data does (not of the whole recording) still reads the real files, at a fraction of their cost."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path

from ekfslam_edu.datasets import mrclam


def mrclam_prefix(dest: Path, robot: int, seconds: float) -> Path:
    """The bundled MR.CLAM folder with robot ``robot``'s three tables cut to their first ``seconds`` (plain
    ``.dat``; the other robots left out)."""
    dest.mkdir()
    for path in mrclam.DEFAULT_DATASET.iterdir():
        if not path.name.startswith("Robot"):
            shutil.copyfile(path, dest / path.name)
        elif path.name.startswith(f"Robot{robot}_"):
            kept, t0 = [], None
            with (gzip.open(path, "rt", encoding="ascii") if path.name.endswith(".gz")
                  else open(path, encoding="ascii")) as f:
                for line in f:
                    if line.strip() and not line.startswith("#"):
                        t = float(line.split()[0])
                        t0 = t if t0 is None else t0
                        if t > t0 + seconds:
                            break
                    kept.append(line)
            (dest / path.name.removesuffix(".gz")).write_text("".join(kept), encoding="ascii")
    return dest
