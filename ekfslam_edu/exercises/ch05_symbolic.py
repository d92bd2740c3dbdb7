"""Checks for notebook 05's symbolic exercise: the learner derives ``G_p`` and ``G_z`` (eq. 19-20) with SymPy.

``symbolic_jacobians(x, y, theta, r, phi) -> (G_p, G_z)``: given five SymPy symbols, the learner returns the
Jacobians of eq. 17 as SymPy matrices in those symbols. :func:`check_symbolic_jacobians` refuses anything that
is not such a matrix (numbers typed in, other symbols), then substitutes the seeded cases of
:func:`ekfslam_edu.exercises.ch05_initialization.inverse_cases` and compares with
:func:`ekfslam_edu.models.measurement.inverse_observe`, naming swapped columns and a transposed matrix.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ekfslam_edu.exercises import ExerciseFailed, call, compare, exercise, hint_ladder, passed, unpack
from ekfslam_edu.exercises.ch05_initialization import inverse_cases
from ekfslam_edu.models import measurement

#: the symbols the check hands the learner's function, in its argument order
SYMBOLS = sp.symbols("x y theta r phi", real=True)
SHAPES = {"G_p": (2, 3), "G_z": (2, 2)}


def _matrix(M, name: str):
    """``M`` as a SymPy matrix in the given symbols, or :class:`ExerciseFailed` saying what it is instead."""
    if not isinstance(M, sp.MatrixBase):
        raise ExerciseFailed(f"{name} must be a SymPy Matrix (what g.jacobian(...) returns), got {type(M).__name__}")
    if M.shape != SHAPES[name]:
        raise ExerciseFailed(f"{name} has shape {M.shape}, expected {SHAPES[name]}: rows (m_x, m_y), one column "
                             f"per variable you differentiate by")
    extra = M.free_symbols - set(SYMBOLS)
    if extra:
        raise ExerciseFailed(f"{name} holds symbols other than the five it was given: "
                             f"{', '.join(sorted(map(str, extra)))} — build eq. 17 from the arguments x, y, theta, r, phi")
    return M


def _values(M, at: dict, name: str) -> np.ndarray:
    try:
        return np.array(M.subs(at).evalf(), dtype=float)
    except (TypeError, ValueError) as exc:
        raise ExerciseFailed(f"{name} could not be evaluated at numbers ({type(exc).__name__}): is every entry an "
                             "expression in x, y, theta, r, phi (sp.cos, sp.sin, not np.cos)?") from None


@exercise("symbolic_jacobians")
def check_symbolic_jacobians(func) -> None:
    """Check ``func(x, y, theta, r, phi) -> (G_p, G_z)`` (SymPy matrices) against eq. 19-20 on seeded cases."""
    x, y, th, r, phi = SYMBOLS
    out = unpack(call(func, *SYMBOLS, name="symbolic_jacobians"), 2, "G_p, G_z", "symbolic_jacobians")
    G_p, G_z = _matrix(out[0], "G_p"), _matrix(out[1], "G_z")
    if not G_p.free_symbols & {th, r, phi} or not G_z.free_symbols & {th, r, phi}:
        raise ExerciseFailed("G_p and G_z must depend on θ, r and φ (their non-unit columns do): they hold plain "
                             "numbers here — differentiate eq. 17 symbolically instead of typing values in")
    cases = inverse_cases()
    for pose, rr, pp in cases:
        at = {x: pose[0], y: pose[1], th: pose[2], r: rr, phi: pp}
        inputs = f"x={pose[0]:.3f}, y={pose[1]:.3f}, θ={pose[2]:.3f}, r={rr:.3f}, φ={pp:.3f}"
        _, exp_Gp, exp_Gz = measurement.inverse_observe(pose, rr, pp)
        compare(_values(G_p, at, "G_p"), exp_Gp, "G_p = ∂g/∂(x, y, θ) (eq. 19)", inputs, [
            (exp_Gp[:, [2, 0, 1]], "the columns are in the order (θ, x, y): the list given to jacobian sets the "
                                   "column order, and G_p's is (x, y, θ)"),
        ])
        compare(_values(G_z, at, "G_z"), exp_Gz, "G_z = ∂g/∂(r, φ) (eq. 20)", inputs, [
            (exp_Gz[:, ::-1], "the columns are swapped: z = (r, φ), range first"),
            (exp_Gz.T, "G_z is transposed: rows (m_x, m_y), columns (r, φ)"),
        ])
    passed(f"symbolic_jacobians: your SymPy G_p and G_z equal eq. 19-20 on {len(cases)} seeded cases")


HINTS = {
    "symbolic_jacobians": [
        "Build eq. 17 from the five symbols you are given, as a 2×1 sp.Matrix; SymPy needs sp.cos and sp.sin "
        "(numpy's do not take symbols).",
        "A SymPy Matrix has .jacobian(list_of_symbols): the order of the list is the order of the columns.",
        "G_p differentiates by the pose (x, y, θ), G_z by the observation (r, φ); print both and compare them "
        "with eq. 19-20 before running the check.",
    ],
}
hint = hint_ladder(HINTS)
