"""Checks for notebook 01 (the motion model, eq. 1-4).

The learner writes ``odometry_step(pose, ds_l, ds_r, b) -> (new_pose, G_xi, G_u)``;
:func:`check_odometry_step` compares it with :func:`ekfslam_edu.models.motion.odometry_step` on seeded
inputs (including a heading that crosses ±π) and names the typical mistakes it recognises.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.models import motion
from ekfslam_edu.exercises import call, compare, exercise, hint_ladder, passed, print_mistakes, unpack
from ekfslam_edu.models.geometry import wrap_angle


def odometry_cases():
    """Seeded inputs ``(pose, ds_l, ds_r, b)``: straight, turning, on the spot, across ±π, random."""
    cases = [
        (np.array([0.0, 0.0, 0.0]), 0.10, 0.10, 0.30),
        (np.array([1.0, 2.0, 0.5]), 0.08, 0.12, 0.30),
        (np.array([0.3, -0.2, 1.0]), -0.05, 0.05, 0.25),
        (np.array([-0.5, 0.3, 3.1]), 0.05, 0.15, 0.25),     # θ + Δθ = 3.5 > π: must wrap
    ]
    rng = np.random.default_rng(101)
    for _ in range(4):
        pose = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)])
        cases.append((pose, float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.2, 0.2)),
                      float(rng.uniform(0.15, 0.5))))
    return cases


def _pose_hints(pose, ds_l, ds_r, b, expected):
    x, y, th = pose
    ds, dth = 0.5 * (ds_r + ds_l), (ds_r - ds_l) / b
    return [
        (np.array([*expected[:2], th + dth]),
         "the heading is right only modulo 2π — wrap it to (-π, π] with wrap_angle"),
        (np.array([x + ds * np.cos(th), y + ds * np.sin(th), wrap_angle(th + dth)]),
         "you moved along θ; the chord of the arc points along θ + Δθ/2 (eq. 1)"),
        (np.array([x + ds * np.cos(th + dth), y + ds * np.sin(th + dth), wrap_angle(th + dth)]),
         "you moved along the new heading θ + Δθ; the chord points along θ + Δθ/2 (eq. 1)"),
        (np.array([x + ds * np.cos(th - dth / 2), y + ds * np.sin(th - dth / 2), wrap_angle(th - dth)]),
         "Δθ has the wrong sign: Δθ = (Δs_r − Δs_l)/b, a faster right wheel turns the robot left"),
        (np.array([x + 2 * ds * np.cos(th + dth / 2), y + 2 * ds * np.sin(th + dth / 2), wrap_angle(th + dth)]),
         "Δs is the mean of the two wheels, (Δs_r + Δs_l)/2, not their sum"),
    ]


def _G_u_half_missing(pose, ds_l, ds_r, b, G_u):
    """G_u′ (eq. 4) written with Δs/b where the derivative of θ + Δθ/2 gives Δs/(2b), in G_u's column order."""
    a = pose[2] + 0.5 * (ds_r - ds_l) / b
    h = 0.5 * (ds_l + ds_r) / (2 * b)
    wrong = np.array(G_u, dtype=float)
    for j in range(2):
        sign = np.sign(G_u[2, j] * b)               # +1 for the right wheel's column, −1 for the left one
        wrong[0, j] -= sign * h * np.sin(a)
        wrong[1, j] += sign * h * np.cos(a)
    return wrong


def _lever(pose, ds_l, ds_r, b, G_u):
    """The lever-arm part (∓Δs sin a, ±Δs cos a)/(2b) of G_u's (x, y) rows, in G_u's column order."""
    a = pose[2] + 0.5 * (ds_r - ds_l) / b
    h = 0.5 * (ds_l + ds_r) / (2 * b)
    out = np.zeros((3, 2))
    for j in range(2):
        sign = np.sign(G_u[2, j] * b)
        out[:2, j] = [-sign * h * np.sin(a), sign * h * np.cos(a)]
    return out


def _degree_hints(pose, ds_l, ds_r, b, expected):
    """Poses a learner gets by treating the radian heading as degrees, or by returning θ' in degrees."""
    x, y, th = pose
    ds, dth = 0.5 * (ds_r + ds_l), (ds_r - ds_l) / b
    a = np.radians(th + dth / 2)
    return [
        (np.array([*expected[:2], np.degrees(expected[2])]),
         "the new heading is in degrees: the course works in radians throughout (θ' = θ + Δθ, wrapped to (−π, π])"),
        (np.array([*expected[:2], (np.degrees(th + dth) + 180.0) % 360.0 - 180.0]),
         "the heading was wrapped in degrees ((θ + 180) % 360 − 180) and returned in degrees: keep θ in radians "
         "and wrap with wrap_angle"),
        (np.array([x + ds * np.cos(a), y + ds * np.sin(a), wrap_angle(th + dth)]),
         "np.cos/np.sin were given np.radians(θ + Δθ/2): the heading is already in radians, convert nothing"),
    ]


@exercise("odometry_step")
def check_odometry_step(func) -> None:
    """Check ``func(pose, ds_l, ds_r, b) -> (new_pose, G_xi, G_u)`` against eq. 1, 3 and 4."""
    for pose, ds_l, ds_r, b in odometry_cases():
        inputs = f"pose={np.round(pose, 3).tolist()}, ds_l={ds_l:.3f}, ds_r={ds_r:.3f}, b={b:.3f}"
        out = unpack(call(func, pose.copy(), ds_l, ds_r, b, name="odometry_step"), 3,
                     "new_pose, G_xi, G_u", "odometry_step")
        exp_pose, exp_Gxi, exp_Gu = motion.odometry_step(pose, ds_l, ds_r, b)
        compare(out[0], exp_pose, "new_pose (eq. 1)", inputs,
                _pose_hints(pose, ds_l, ds_r, b, exp_pose) + _degree_hints(pose, ds_l, ds_r, b, exp_pose))
        ds = 0.5 * (ds_l + ds_r)
        Gxi_at_theta = exp_Gxi.copy()                  # the θ column evaluated at θ instead of θ + Δθ/2
        Gxi_at_theta[:2, 2] = [-ds * np.sin(pose[2]), ds * np.cos(pose[2])]
        Gxi_theta_sign = exp_Gxi.copy()                # ∂x'/∂θ = +Δs sin(·), ∂y'/∂θ = −Δs cos(·)
        Gxi_theta_sign[:2, 2] *= -1
        Gxi_identity = np.eye(3)                       # the pose derivative of x + …: the θ column forgotten
        compare(out[1], exp_Gxi, "G_xi = ∂ξ'/∂ξ (eq. 3)", inputs,
                [(exp_Gxi.T, "G_ξ is transposed: row i is the derivative of output i"),
                 (Gxi_theta_sign, "the θ column has the wrong signs: ∂(cos a)/∂θ = −sin a and ∂(sin a)/∂θ = +cos a, "
                                  "so it is (−Δs sin a, +Δs cos a, 1) with a = θ + Δθ/2"),
                 (Gxi_identity, "G_ξ is the identity: x' and y' depend on θ through cos and sin of θ + Δθ/2 — "
                                "differentiate them with respect to θ (the third column)"),
                 (Gxi_at_theta, "G_ξ's θ column uses θ; eq. 1 moves along θ + Δθ/2, so its derivative is "
                                "(−Δs sin(θ + Δθ/2), Δs cos(θ + Δθ/2), 1)")])
        compare(out[2], exp_Gu, "G_u = ∂ξ'/∂u (eq. 4)", inputs,
                [(exp_Gu[:, ::-1], "the columns are swapped: u = [Δs_l, Δs_r], left wheel first (the article prints "
                                   "eq. 4 right wheel first)"),
                 (exp_Gu.T, "G_u is transposed: it is 3×2, rows (x, y, θ), columns (Δs_l, Δs_r)"),
                 (-exp_Gu, "G_u has the wrong sign"),
                 (exp_Gu * np.array([[1.0], [1.0], [-1.0]]),
                  "the θ row has the wrong signs: ∂Δθ/∂Δs_l = −1/b and ∂Δθ/∂Δs_r = +1/b, since Δθ = (Δs_r − Δs_l)/b"),
                 (exp_Gu * np.array([[2.0], [2.0], [1.0]]) - _lever(pose, ds_l, ds_r, b, exp_Gu),
                  "the (x, y) rows miss the factor 1/2 of ∂Δs/∂Δs_l = ∂Δs/∂Δs_r = 1/2 (Δs is the wheels' mean)"),
                 (_G_u_half_missing(pose, ds_l, ds_r, b, exp_Gu),
                  "the lever arm is Δs/(2b), not Δs/b: eq. 1 moves along θ + Δθ/2, and "
                  "∂(θ + Δθ/2)/∂Δs_r = 1/(2b)")])
    passed(f"odometry_step matches eq. 1, 3, 4 on {len(odometry_cases())} seeded cases (including a heading across ±π)")


@exercise("wheel_displacements")
def check_wheel_displacements(func) -> None:
    """Check ``func(delta_ticks_l, delta_ticks_r, metres_per_tick_l, metres_per_tick_r) -> (ds_l, ds_r)``."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        e_l, e_r = (int(v) for v in rng.integers(-400, 400, 2))
        mpt_l, mpt_r = (float(v) for v in rng.uniform(1e-4, 5e-4, 2))
        inputs = f"Δe_l={e_l}, Δe_r={e_r}, metres_per_tick_l={mpt_l:.3e}, metres_per_tick_r={mpt_r:.3e}"
        out = unpack(call(func, e_l, e_r, mpt_l, mpt_r, name="wheel_displacements"), 2, "ds_l, ds_r",
                     "wheel_displacements")
        exp = np.array(motion.wheel_displacements(e_l, e_r, mpt_l, mpt_r))
        compare(np.array(out, dtype=float), exp, "(ds_l, ds_r)", inputs,
                [(exp[::-1], "left and right are swapped"),
                 (np.array([mpt_r * e_l, mpt_l * e_r]),
                  "each wheel needs its own factor: Δs_l = metres_per_tick_l · Δe_l, Δs_r = metres_per_tick_r · Δe_r")])
    passed("wheel_displacements: Δs_l/r = metres_per_tick_l/r · Δe_l/r on 5 seeded cases")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
HINTS = {
    "odometry_step": [
        "Start with eq. 1: Δs = (Δs_r + Δs_l)/2 and Δθ = (Δs_r − Δs_l)/b; the robot moves Δs along θ + "
         "Δθ/2, and the new heading θ + Δθ is wrapped to (−π, π].",
        "G_ξ (eq. 3) is ∂(x', y', θ')/∂(x, y, θ): the identity plus a θ column; differentiate x + Δs cos a "
         "and y + Δs sin a by θ, with a = θ + Δθ/2 — the midpoint heading, not θ.",
        "G_u (eq. 4) is 3×2 with columns ordered like u = [Δs_l, Δs_r] (the article prints the right wheel "
         "first). Use the chain rule: ∂Δs/∂Δs_r = 1/2 and ∂Δθ/∂Δs_r = 1/b, so ∂a/∂Δs_r = 1/(2b).",
        "Each (x, y) entry of G_u is a product-rule derivative of Δs cos a or Δs sin a: one term from ∂Δs "
         "(the 1/2), one from ∂a (the ±1/(2b)). Work out the Δs_r column first; the Δs_l column flips the "
         "signs that come from ∂a and ∂Δθ.",
    ],
    "wheel_displacements": [
        "A wheel's displacement is its tick increment times its own metres-per-tick factor.",
        "The two wheels' factors differ slightly (calibration): do not use one for both.",
        "Check by hand before running the check: 100 ticks at 2·10⁻⁴ m per tick is 2 cm; the pair comes "
         "back left first.",
    ],
}
hint = hint_ladder(HINTS)


def _swapped_columns(pose, ds_l, ds_r, b):
    p, G_xi, G_u = motion.odometry_step(pose, ds_l, ds_r, b)
    return p, G_xi, G_u[:, ::-1]


def _unwrapped_heading(pose, ds_l, ds_r, b):
    p, G_xi, G_u = motion.odometry_step(pose, ds_l, ds_r, b)
    p[2] = pose[2] + (ds_r - ds_l) / b
    return p, G_xi, G_u


def _heading_in_degrees(pose, ds_l, ds_r, b):
    p, G_xi, G_u = motion.odometry_step(pose, ds_l, ds_r, b)
    p[2] = np.degrees(p[2])
    return p, G_xi, G_u


MISTAKES = {"G_u's columns in the article's order [Δs_r, Δs_l]": _swapped_columns,
            "a heading that is not wrapped": _unwrapped_heading,
            "the heading returned in degrees": _heading_in_degrees}


def show_mistakes() -> None:
    """Print what :func:`check_odometry_step` says about the usual slips (its messages only, no answer)."""
    print_mistakes(MISTAKES, (), check=check_odometry_step)
