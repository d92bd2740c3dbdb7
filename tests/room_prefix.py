"""The bundled room run cut to its first seconds: the smallest input on which a command test still shows what it
names (same files, same formats, same checks at load), at a fraction of the whole run's cost."""

from __future__ import annotations

import shutil
from pathlib import Path

from ekfslam_edu.datasets.room import DEFAULT_RUN

# the time-stamped tables and the column holding their time
TIMED = {"encoders.csv": 0, "ground_truth.csv": 0, "frames.csv": 1, "observations.csv": 1}


def room_prefix(dest: Path, seconds: float, link_frames: bool = False) -> Path:
    """Write the rows of ``data/room`` with ``t <= seconds`` (and the frames they name) to ``dest``; return it.
    ``link_frames``: ``dest/frames`` is a link to the bundled frames folder, for tests that never read an
    image and must not count the frames as files of their own."""
    dest = Path(dest)
    if link_frames:
        dest.mkdir(parents=True)
        (dest / "frames").symlink_to(DEFAULT_RUN / "frames")
    else:
        (dest / "frames").mkdir(parents=True)
    for src in DEFAULT_RUN.iterdir():
        if src.is_file() and src.name not in TIMED:
            shutil.copyfile(src, dest / src.name)
    for name, col in TIMED.items():
        header, *rows = (DEFAULT_RUN / name).read_text().splitlines()
        kept = [row for row in rows if float(row.split(",")[col]) <= seconds]
        assert 0 < len(kept) < len(rows), f"{name}: {seconds} s keeps {len(kept)} of {len(rows)} rows"
        (dest / name).write_text("\n".join([header, *kept]) + "\n")
        if name == "frames.csv" and not link_frames:
            for row in kept:
                file = row.split(",")[2]
                shutil.copyfile(DEFAULT_RUN / file, dest / file)
    return dest
