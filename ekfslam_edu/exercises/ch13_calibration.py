"""Checks for notebook 13 (camera calibration, the digital twin, the small-marker range bias).

Exercises:

- ``range_ratio(side_px, edge_shift_px) -> ratio``: how much too far a marker of ``side_px`` looks when
  every one of its edges sits ``edge_shift_px`` inside (negative) or outside (positive) its true place,
  to first order (a pinhole range is inversely proportional to the apparent size);
- ``offset_edges(corners, offset_px) -> corners``: move each side of a quadrilateral outwards and
  re-intersect, compared with :func:`ekfslam_edu.vision.edge_refinement.offset_edges`.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.vision import edge_refinement
from ekfslam_edu.exercises import call, compare, exercise, hint_ladder, passed

HINTS = {
    "range_ratio": [
        "A pinhole camera sees a marker of side L at range r as s = f L / r pixels: r = f L / s.",
        "If every edge moves by δ outwards, the apparent side is s + 2δ (both opposite edges move).",
        "The measured range comes from the apparent side through the same pinhole formula: write r_measured "
         "and r_true with it and divide — f and L cancel (for small δ a first-order form is accepted too).",
    ],
    "offset_edges": [
        "Work side by side: side i runs from corner i to corner i+1.",
        "Move each side along its unit normal, the one pointing away from the centre of the four corners.",
        "Each new corner is where two neighbouring moved sides cross: write each moved side as a point plus "
         "a multiple of its direction, and solve for the two multiples where they meet.",
    ],
}
hint = hint_ladder(HINTS)


@exercise("range_ratio")
def check_range_ratio(func) -> None:
    """Check ``func(side_px, edge_shift_px)`` against ``s / (s + 2δ)`` (first order ``1 − 2δ/s`` accepted)."""
    cases = [(20.0, -0.15), (33.0, -0.15), (80.0, 0.3), (12.0, -0.5), (25.0, 0.0)]
    for s, d in cases:
        got = call(func, s, d, name="range_ratio")
        exact, first = s / (s + 2 * d), 1 - 2 * d / s
        inputs = f"side {s} px, edge shift {d:+} px"
        target = exact if abs(float(got) - exact) <= abs(float(got) - first) else first
        compare(got, target, "the range ratio r_measured / r_true", inputs, [
            (s / (s + d), "both opposite edges move: the side grows by 2δ, not δ"),
            ((s + 2 * d) / s, "upside down: a marker that looks bigger looks nearer (ratio below 1)"),
        ], atol=1e-6 if target is exact else 1e-12)
    passed(f"range_ratio right on {len(cases)} cases: a 20 px marker with edges 0.15 px inside looks "
           f"{100 * (20 / 19.7 - 1):.1f} % too far")


@exercise("offset_edges")
def check_offset_edges(func) -> None:
    """Check ``func(corners, offset_px)`` against :func:`ekfslam_edu.vision.edge_refinement.offset_edges` on seeded quads."""
    rng = np.random.default_rng(1010)
    n = 0
    for _ in range(6):
        c = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) * rng.uniform(10, 60)
        c = c + rng.normal(0, 2.0, c.shape) + rng.uniform(50, 400, 2)
        if rng.uniform() < 0.5:
            c = c[::-1].copy()                       # either orientation
        for d in (0.2, -0.4):
            got = call(func, c.copy(), d, name="offset_edges")
            expected = edge_refinement.offset_edges(c, d)
            compare(got, expected, "the offset corners", f"a {np.ptp(c[:, 0]):.0f} px quad, offset {d:+} px", [
                (edge_refinement.offset_edges(c, -d), "the normals point inwards: flip them away from the centre"),
                (c + d * (c - c.mean(axis=0)) / np.linalg.norm(c - c.mean(axis=0), axis=1)[:, None],
                 "moving the corners along the diagonals is not moving the edges: a corner moves √2·d "
                 "on a square, and differently on a skewed quad — intersect the moved lines"),
            ], atol=1e-6)
            n += 1
    passed(f"offset_edges matches the package on {n} seeded quadrilaterals")
