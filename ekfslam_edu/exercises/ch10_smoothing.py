"""Checks for notebook 10 (the same data through a factor graph, with GTSAM).

The learner writes ``odometry_factor(xi, xj, rel) -> (e, H_i, H_j)``: the odometry factor's error
``e = x_j − (x_i ⊕ rel)`` in the filter's world-frame ``(x, y, θ)``, heading wrapped, and its Jacobians
``H_i = −G`` (for one step of eq. 1, chapter 01's ``G_ξ``), ``H_j = I``. :func:`check_odometry_factor`
compares it with :func:`ekfslam_edu.smoothing.custom.odometry_error` on seeded inputs (one across ±π),
checks the Jacobians against a central difference of the learner's own error, and names the usual slips.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.exercises import ExerciseFailed, call, compare, exercise, hint_ladder, passed, print_mistakes, unpack
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.jacobians import numerical_jacobian
from ekfslam_edu.smoothing.custom import odometry_error


def factor_cases():
    """Seeded ``(xi, xj, rel)``: straight, turning, a heading error across ±π, random."""
    cases = [(np.array([0.0, 0.0, 0.0]), np.array([0.11, 0.01, 0.02]), np.array([0.1, 0.0, 0.0])),
             (np.array([1.0, 2.0, 0.5]), np.array([1.05, 2.1, 0.7]), np.array([0.1, 0.02, 0.25])),
             (np.array([-0.5, 0.3, 3.1]), np.array([-0.6, 0.32, -3.05]), np.array([0.08, 0.01, 0.2]))]
    rng = np.random.default_rng(1010)
    for _ in range(4):
        xi = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)])
        rel = np.array([*rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.5, 0.5)])
        xj = xi + np.array([*rng.uniform(-0.4, 0.4, 2), rng.uniform(-0.6, 0.6)])
        xj[2] = wrap_angle(float(xj[2]))
        cases.append((xi, xj, rel))
    return cases


def _error_hints(xi, xj, rel, e):
    c, s = np.cos(xi[2]), np.sin(xi[2])
    unrotated = xj - (xi + rel)
    unrotated[2] = wrap_angle(float(unrotated[2]))
    return [(np.array([*e[:2], xj[2] - xi[2] - rel[2]]),
             "the heading error is right only modulo 2π: wrap it to (−π, π] with geometry.wrap_angle"),
            (-e, "e has the wrong sign: e = x_j − (x_i ⊕ rel), the measured pose minus the predicted one"),
            (unrotated, "rel is in x_i's frame: rotate its (x, y) by θ_i before adding it, "
                        "x_i ⊕ rel = (x + cos θ·r_x − sin θ·r_y, y + sin θ·r_x + cos θ·r_y, θ + r_θ)"),
            (np.array([xj[0] - (xi[0] + c * rel[0] + s * rel[1]), xj[1] - (xi[1] - s * rel[0] + c * rel[1]), e[2]]),
             "rel is rotated by −θ_i (Rᵀ): into the world it goes with R(θ_i) = [[cos, −sin], [sin, cos]]")]


def _fd_check(func, xi, xj, rel, H_i, H_j, inputs):
    """The learner's Jacobians against a central difference of the learner's own error."""
    def e_of_xi(x):
        return np.asarray(call(func, np.asarray(x, dtype=float), xj.copy(), rel.copy(), name="odometry_factor")[0],
                          dtype=float)

    def e_of_xj(x):
        return np.asarray(call(func, xi.copy(), np.asarray(x, dtype=float), rel.copy(), name="odometry_factor")[0],
                          dtype=float)

    for which, f, x0, H in (("H_i", e_of_xi, xi, H_i), ("H_j", e_of_xj, xj, H_j)):
        gap = float(np.max(np.abs(np.asarray(H, dtype=float) - numerical_jacobian(f, x0, angle_outputs=(2,)))))
        if gap > 1e-5:
            raise ExerciseFailed(f"{which} disagrees with the central difference of your own e by {gap:.2g} "
                                 f"({inputs}): differentiate e, output row by input column")


@exercise("odometry_factor")
def check_odometry_factor(func) -> None:
    """Check ``func(xi, xj, rel) -> (e, H_i, H_j)`` against the odometry factor's error and Jacobians."""
    outputs = []
    for xi, xj, rel in factor_cases():
        inputs = f"xi={np.round(xi, 3).tolist()}, xj={np.round(xj, 3).tolist()}, rel={np.round(rel, 3).tolist()}"
        out = unpack(call(func, xi.copy(), xj.copy(), rel.copy(), name="odometry_factor"), 3, "e, H_i, H_j",
                     "odometry_factor")
        e, H_i, H_j = odometry_error(xi, xj, rel)
        compare(out[0], e, "e = x_j − (x_i ⊕ rel)", inputs, _error_hints(xi, xj, rel, e))
        flipped = H_i.copy()
        flipped[:2, 2] *= -1
        compare(out[1], H_i, "H_i = ∂e/∂x_i = −G", inputs,
                [(-H_i, "H_i has the wrong sign: e = x_j − (x_i ⊕ rel) falls as x_i grows, so H_i = −G"),
                 (H_i.T, "H_i is transposed: row k is the derivative of e_k"),
                 (-np.eye(3), "H_i forgets the θ column: turning x_i swings the predicted position around it "
                              "(−d_y, d_x), as G_ξ's third column in chapter 01"),
                 (flipped, "H_i's θ column has the wrong signs: ∂(x_i ⊕ rel)/∂θ_i = (−d_y, d_x, 1) with (d_x, d_y) "
                           "= R(θ_i)·rel's (x, y)")])
        compare(out[2], H_j, "H_j = ∂e/∂x_j", inputs,
                [(-H_j, "H_j has the wrong sign: e grows with x_j one for one, H_j = I")])
        outputs.append((xi, xj, rel, out, inputs))
    for xi, xj, rel, out, inputs in outputs:          # then the learner's e against the learner's Jacobians
        _fd_check(func, xi, xj, rel, out[1], out[2], inputs)
    passed(f"odometry_factor: e, H_i = −G and H_j = I on {len(factor_cases())} seeded cases "
           "(one across ±π), and the Jacobians match a central difference")


# ------------------------------------------------------------------ hints: ch10.hint("name"), one more per call
HINTS = {
    "odometry_factor": [
        "The error compares the pose the graph holds, x_j, with the pose the odometry predicts from x_i: "
        "e = x_j − (x_i ⊕ rel), with its heading wrapped to (−π, π].",
        "x_i ⊕ rel: rel is in x_i's frame, so its (x, y) is rotated by θ_i before being added; the headings add.",
        "H_j is the identity. H_i = −G, where G is the identity plus a third column (−d_y, d_x, 1) and (d_x, d_y) "
        "is rel's displacement in the world — chapter 01's G_ξ, with Δs(cos a, sin a) written (d_x, d_y).",
        "Check yourself before the check does: perturb one entry of x_i by ±1e-6 and difference your e "
        "(gtsam.utils.numerical_derivative does the same on GTSAM's own tangent).",
    ],
}
hint = hint_ladder(HINTS)


def _transposed(xi, xj, rel):
    e, H_i, H_j = odometry_error(xi, xj, rel)
    return e, H_i.T, H_j


def _plus_sign(xi, xj, rel):
    e, H_i, H_j = odometry_error(xi, xj, rel)
    return e, -H_i, H_j


def _unwrapped(xi, xj, rel):
    e, H_i, H_j = odometry_error(xi, xj, rel)
    e[2] = xj[2] - xi[2] - rel[2]
    return e, H_i, H_j


MISTAKES = {"H_i transposed": _transposed, "H_i = +G (the sign of the error forgotten)": _plus_sign,
            "a heading error that is not wrapped": _unwrapped}


def show_mistakes() -> None:
    """Print what :func:`check_odometry_factor` says about the usual slips (its messages only, no answer)."""
    print_mistakes(MISTAKES, (), check=check_odometry_factor)
