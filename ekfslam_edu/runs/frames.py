"""The room run's frames as observations: decoding and detection on reading threads, refinement in batches.

The frames of a recorded run are decoded and run through the ArUco detector (``MarkerFrontEnd.find``,
OpenCV only) on other threads, a few frames ahead, while the caller refines corners in batches
(``process_found_many``) and runs the filter: decoding and detection release the GIL.
:func:`frame_observations` yields every frame's observations in order.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

import cv2

from ekfslam_edu.vision.aruco import MarkerFrontEnd
from ekfslam_edu.datasets.room import Run


def found_ahead(run: Run, fe: MarkerFrontEnd, ahead: int = 3, workers: int = 2) -> Iterator:
    """Frames ``0, 1, …`` decoded and run through ``fe.find`` (OpenCV only) on ``workers`` other threads,
    ``ahead`` frames in advance, while the caller refines corners and runs the filter: image decoding and
    ArUco detection release the GIL, so they run beside it. Yields in frame order; a frame that cannot be
    read raises its ``ValueError`` when its turn comes.

    Each reading thread has its own copy of the front end (its own detector). Meanwhile OpenCV runs
    single-threaded (restored afterwards): its own worker threads cost a third more CPU per frame
    (1.8 → 2.5 ms on the bundled run) and took the cores from this work. Two readers, not one: with one,
    the caller waited for frames for ~0.7 s of the bundled run's 4 s."""
    local = threading.local()

    def find(k):
        if not hasattr(local, "fe"):
            local.fe = dataclasses.replace(fe)
        return local.fe.find(run.frame(k))

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            pending = deque(pool.submit(find, k) for k in range(min(ahead, run.n_frames)))
            nxt = len(pending)
            try:
                while pending:
                    found = pending.popleft().result()
                    if nxt < run.n_frames:
                        pending.append(pool.submit(find, nxt))
                        nxt += 1
                    yield found
            finally:
                for f in pending:
                    f.cancel()
    finally:
        cv2.setNumThreads(threads)


#: frames whose corners are refined together (MarkerFrontEnd.process_found_many): sharing the refinement's
#: per-call overhead halves the front end's time on the bundled run; the reading thread keeps twice as many ready
REFINE_BATCH = 8


def observed_in_batches(fe: MarkerFrontEnd, found: Iterable, batch: int = REFINE_BATCH) -> Iterator[list]:
    """The observations of each frame that ``found`` yields, in order, ``batch`` frames refined at a time.

    A frame that cannot be read raises its ``ValueError`` after the frames before it were yielded, as
    it would one frame at a time.
    """
    while True:
        chunk, error = [], None
        try:
            while len(chunk) < batch:
                chunk.append(next(found))
        except StopIteration:
            pass
        except ValueError as exc:
            error = exc
        yield from fe.process_found_many(chunk)
        if error is not None:
            raise error
        if len(chunk) < batch:
            return


def frame_observations(run: Run, front_end: MarkerFrontEnd | None = None) -> Iterator[list]:
    """The observations of frames ``0, 1, …`` of ``run`` in order (default front end
    ``MarkerFrontEnd.from_run(run)``); close the generator to stop the reading threads at once."""
    fe = front_end or MarkerFrontEnd.from_run(run)
    if not run.n_frames:
        return
    frames = found_ahead(run, fe, ahead=2 * REFINE_BATCH)
    observed = observed_in_batches(fe, frames)
    try:
        yield from observed
    finally:
        observed.close()
        frames.close()           # stops the reading threads at once on an error or Ctrl-C
