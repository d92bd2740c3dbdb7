"""Checks for notebook 00 (the robot, the room and the data).

Two warm-up exercises on the raw encoder log, each compared with the package on seeded inputs:

- ``ticks_to_displacements(ticks_l, ticks_r, k_l, k_r) -> (ds_l, ds_r)``: *cumulative* encoder counts
  (as recorded in ``encoders.csv``) → per-sample wheel displacements in metres, ``Δs = k · Δe``
  (:meth:`ekfslam_edu.datasets.room.Run.wheel_displacements`, :func:`ekfslam_edu.models.motion.wheel_displacements`);
- ``dead_reckon(start_pose, ds_l, ds_r, b) -> poses``: integrate eq. 1 over the whole log
  (:func:`ekfslam_edu.models.motion.dead_reckoning`);
- ``kf_1d_step(x, P, u, z, q, r) -> (x, P, K)``: one step of the 1-D linear Kalman filter (prediction
  ``x⁻ = x + u``, ``P⁻ = P + q``; gain ``K = P⁻/(P⁻ + r)``; update ``x⁻ + K (z − x⁻)``, ``(1 − K) P⁻``),
  the warm-up before the Jacobians. :func:`rail_run` simulates a robot on a rail and :func:`kalman_1d`
  filters it (the slider's data).
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.models import motion
from ekfslam_edu.exercises import ExerciseFailed, call, compare, exercise, hint_ladder, passed, unpack
from ekfslam_edu.models.geometry import wrap_angle


def tick_cases():
    """Seeded cumulative tick logs ``(ticks_l, ticks_r, k_l, k_r)``: forward, turning, reversing, one sample."""
    rng = np.random.default_rng(1000)
    cases = []
    for n, drift in ((40, 12), (25, -6), (2, 30)):
        inc_l = rng.integers(-3, 6, n - 1) + drift
        inc_r = rng.integers(-3, 6, n - 1) + drift + rng.integers(0, 4)
        start_l, start_r = (int(v) for v in rng.integers(-5000, 5000, 2))   # logs rarely start at zero
        ticks_l = np.concatenate([[start_l], start_l + np.cumsum(inc_l)]).astype(np.int64)
        ticks_r = np.concatenate([[start_r], start_r + np.cumsum(inc_r)]).astype(np.int64)
        k_l, k_r = (float(v) for v in rng.uniform(1.9e-4, 2.4e-4, 2))
        cases.append((ticks_l, ticks_r, k_l, k_r))
    return cases


def reference_displacements(ticks_l, ticks_r, k_l, k_r):
    """The package's answer: differences of the cumulative counts, times metres per tick."""
    return motion.wheel_displacements(np.diff(ticks_l), np.diff(ticks_r), k_l, k_r)


@exercise("ticks_to_displacements")
def check_ticks_to_displacements(func) -> None:
    """Check ``func(ticks_l, ticks_r, k_l, k_r) -> (ds_l, ds_r)``, arrays of length N−1."""
    cases = tick_cases()
    for ticks_l, ticks_r, k_l, k_r in cases:
        n = ticks_l.size
        inputs = f"{n} cumulative samples starting at ({ticks_l[0]}, {ticks_r[0]}) ticks, k_l={k_l:.3e}, k_r={k_r:.3e}"
        out = unpack(call(func, ticks_l.copy(), ticks_r.copy(), k_l, k_r, name="ticks_to_displacements"), 2,
                     "ds_l, ds_r", "ticks_to_displacements")
        exp_l, exp_r = (np.atleast_1d(v) for v in reference_displacements(ticks_l, ticks_r, k_l, k_r))
        got = [np.atleast_1d(np.asarray(v, dtype=float)) if np.ndim(v) <= 1 else np.asarray(v) for v in out]
        for g, name in zip(got, ("ds_l", "ds_r"), strict=True):
            if g.shape == (n,):
                raise ExerciseFailed(
                    f"{name} for {inputs}: has {n} entries, expected {n - 1}. N cumulative counts give N−1 "
                    "increments Δe = e[i+1] − e[i] (np.diff); a zero prepended for the first sample is not a "
                    "measured displacement")
        hints_l = [(k_l * ticks_l[1:], "the log holds cumulative counts: take the differences Δe = np.diff(ticks) first"),
                   (exp_r, "left and right are swapped"),
                   (k_r * np.diff(ticks_l), "each wheel has its own factor: Δs_l = k_l · Δe_l")]
        hints_r = [(k_r * ticks_r[1:], "the log holds cumulative counts: take the differences Δe = np.diff(ticks) first"),
                   (exp_l, "left and right are swapped"),
                   (k_l * np.diff(ticks_r), "each wheel has its own factor: Δs_r = k_r · Δe_r")]
        compare(got[0], exp_l, "ds_l", inputs, hints_l)
        compare(got[1], exp_r, "ds_r", inputs, hints_r)
    passed(f"ticks_to_displacements: Δs = k · np.diff(ticks) on {len(cases)} seeded encoder logs")


def dead_reckon_cases():
    """Seeded ``(start_pose, ds_l, ds_r, b)``: a left turn through ±π, a random wiggle, a single step."""
    rng = np.random.default_rng(1001)
    n = 120
    turn_l = np.full(n, 0.004) + rng.normal(0, 3e-4, n)
    turn_r = np.full(n, 0.0065) + rng.normal(0, 3e-4, n)     # ≈ 1.0 rad of left turn, crosses +π
    wig_l, wig_r = rng.uniform(-0.01, 0.012, 60), rng.uniform(-0.01, 0.012, 60)
    return [
        (np.array([1.0, 2.0, 2.7]), turn_l, turn_r, 0.30),
        (np.array([-0.4, 0.3, -1.2]), wig_l, wig_r, 0.25),
        (np.array([0.0, 0.0, 0.0]), np.array([0.05]), np.array([0.07]), 0.30),
    ]


@exercise("dead_reckon")
def check_dead_reckon(func) -> None:
    """Check ``func(start_pose, ds_l, ds_r, b) -> poses`` of shape ``(N+1, 3)`` (eq. 1 integrated)."""
    cases = dead_reckon_cases()
    for start, ds_l, ds_r, b in cases:
        inputs = f"start={start.tolist()}, {ds_l.size} steps, b={b}"
        got = call(func, start.copy(), ds_l.copy(), ds_r.copy(), b, name="dead_reckon")
        if got is None:
            raise ExerciseFailed("dead_reckon returned None: return the (N+1, 3) array of poses")
        exp = motion.dead_reckoning(start, ds_l, ds_r, b)
        g = np.asarray(got, dtype=float)
        if g.shape == (ds_l.size, 3):
            raise ExerciseFailed(f"poses for {inputs}: shape {g.shape}, expected {exp.shape} — the start pose "
                                 "is the first row, then one pose after each of the N steps")
        unwrapped = exp.copy()
        unwrapped[:, 2] = start[2] + np.cumsum(np.concatenate([[0.0], (ds_r - ds_l) / b]))
        swapped = motion.dead_reckoning(start, ds_r, ds_l, b)
        ths = start[2] + np.cumsum(np.concatenate([[0.0], (ds_r - ds_l) / b]))
        along = np.column_stack([start[0] + np.concatenate([[0.0], np.cumsum(0.5 * (ds_l + ds_r) * np.cos(ths[:-1]))]),
                                 start[1] + np.concatenate([[0.0], np.cumsum(0.5 * (ds_l + ds_r) * np.sin(ths[:-1]))]),
                                 wrap_angle(ths)])
        compare(g, exp, "poses (eq. 1 integrated)", inputs, [
            (unwrapped, "the heading is right only modulo 2π — wrap it (motion.odometry_step does)"),
            (swapped, "left and right wheel displacements are swapped: the robot turns the wrong way"),
            (along, "each step moves along the old heading θ; eq. 1 moves along θ + Δθ/2 (use motion.odometry_step)"),
        ], atol=1e-9)
    passed(f"dead_reckon integrates eq. 1 like motion.dead_reckoning on {len(cases)} seeded logs "
           "(one crosses ±π)")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
# ------------------------------------------------------------------ the warm-up: a Kalman filter on a rail
def rail_run(n_steps: int = 60, q: float = 0.02 ** 2, r: float = 0.05 ** 2, seed: int = 0):
    """A robot on a rail: commanded steps ``u`` (noisy by ``q``) and a range sensor reading ``z`` (noise ``r``).

    Returns ``(truth, u, z)``: the true positions (n_steps + 1,), the reported steps and the readings (n_steps,)
    of the position after each step. Seeded; the same draws for every ``q``, ``r`` (they only scale them).
    """
    rng = np.random.default_rng(seed)
    u = 0.1 + 0.03 * np.sin(np.arange(n_steps) / 6.0)
    truth = np.concatenate([[0.0], np.cumsum(u + np.sqrt(q) * rng.standard_normal(n_steps))])
    z = truth[1:] + np.sqrt(r) * rng.standard_normal(n_steps)
    return truth, u, z


def kalman_1d(u, z, q: float, r: float, x0: float = 0.0, P0: float = 0.0):
    """The 1-D Kalman filter over a whole run: arrays of the means, variances and gains after each step."""
    x, P, xs, Ps, Ks = float(x0), float(P0), [], [], []
    for uk, zk in zip(u, z, strict=True):
        x, P = x + uk, P + q
        K = P / (P + r)
        x, P = x + K * (zk - x), (1.0 - K) * P
        xs.append(x), Ps.append(P), Ks.append(K)
    return np.array(xs), np.array(Ps), np.array(Ks)


def kf_cases():
    """Seeded ``(x, P, u, z, q, r)``: a vague prior, a precise sensor, a poor sensor, zero motion noise, P = 0."""
    rng = np.random.default_rng(1001)
    cases = [(0.0, 1.0, 0.1, 0.3, 0.01, 0.04), (2.0, 0.05, -0.2, 1.7, 0.001, 1e-4),
             (-1.0, 0.02, 0.5, 0.0, 0.004, 0.5), (0.3, 0.2, 0.0, 0.25, 0.0, 0.1), (1.0, 0.0, 0.1, 1.3, 0.01, 0.01)]
    for _ in range(3):
        cases.append((float(rng.normal()), float(rng.uniform(0.01, 1)), float(rng.normal(0, 0.3)),
                      float(rng.normal()), float(rng.uniform(1e-4, 0.05)), float(rng.uniform(1e-3, 0.3))))
    return cases


@exercise("kf_1d_step")
def check_kf_1d_step(func) -> None:
    """Check ``func(x, P, u, z, q, r) -> (x, P, K)`` on eight seeded steps (vague prior, precise sensor, P = 0)."""
    cases = kf_cases()
    for x, P, u, z, q, r in cases:
        inputs = f"x={x:.3g}, P={P:.3g}, u={u:.3g}, z={z:.3g}, q={q:.3g}, r={r:.3g}"
        got = unpack(call(func, x, P, u, z, q, r, name="kf_1d_step"), 3, "x, P, K", "kf_1d_step")
        xp, Pp = x + u, P + q
        K = Pp / (Pp + r)
        exp = np.array([xp + K * (z - xp), (1 - K) * Pp, K])
        K_no_q = P / (P + r)
        K_bad = r / (Pp + r)
        try:
            g = np.array([float(np.squeeze(v)) for v in got])
        except (TypeError, ValueError) as exc:
            raise ExerciseFailed(f"kf_1d_step must return three numbers (x, P, K): {exc}") from None
        compare(g, exp, "(x, P, K)", inputs, [
            (np.array([x + u + K_no_q * (z - x - u), (1 - K_no_q) * P, K_no_q]),
             "the prediction forgot q: the move u is uncertain, so P⁻ = P + q before the gain"),
            (np.array([xp + K_bad * (z - xp), (1 - K_bad) * Pp, K_bad]),
             "the gain is upside down: K = P⁻/(P⁻ + r) — a precise sensor (small r) must give K near 1"),
            (np.array([xp + K * (z - x), (1 - K) * Pp, K]),
             "the innovation is z − x⁻, the reading minus the *predicted* position (x + u), not minus x"),
            (np.array([xp + K * (z - xp), (1 - K) * P, K]),
             "the variance update is (1 − K) P⁻: shrink the predicted variance P + q, not the old P"),
            (np.array([xp + K * (z - xp), K * Pp, K]), "the new variance is (1 − K) P⁻, not K P⁻"),
            (np.array([xp + K * (z - xp), (1 - K) * Pp, K_no_q]),
             "the K you returned is P/(P + r), from the old P: the gain used (and returned) is P⁻/(P⁻ + r), P⁻ = P + q"),
            (np.array([xp + K * (z - xp), Pp - K, K]), "the new variance is (1 − K) P⁻ = P⁻ − K P⁻, not P⁻ − K"),
            (np.array([x + K * (z - x), (1 - K) * Pp, K]), "predict first: the mean moves by u before the update"),
        ], atol=1e-12)
    passed(f"kf_1d_step: prediction, gain and update on {len(cases)} seeded steps")


HINTS = {
    "ticks_to_displacements": [
        "encoders.csv holds cumulative counts: what a wheel moved between two samples is the difference of "
         "two consecutive counts.",
        "N cumulative counts give N−1 increments Δe = e[i+1] − e[i]; np.diff returns exactly those.",
        "Each wheel has its own metres-per-tick factor: the left increments use k_l, the right ones k_r.",
        "Before running the check, count: N counts in, N−1 displacements out for each wheel, and the pair "
         "comes back left first.",
    ],
    "dead_reckon": [
        "Start from the start pose and apply eq. 1 once per pair (ds_l[i], ds_r[i]), each step from the "
         "pose the previous one produced.",
        "motion.odometry_step(pose, ds_l, ds_r, b) returns (new_pose, G_xi, G_u); only new_pose is needed "
         "here.",
        "The result has N+1 rows: the start pose first, then one pose after each of the N steps.",
        "Try your loop by hand on two steps first: it must return three poses, the first one the start pose "
         "unchanged, each later one computed from the one before it.",
    ],
    "kf_1d_step": [
        "Two halves: predict (the robot moved u, and that move is uncertain by q), then update with z.",
        "Prediction: the mean moves by u and the variance grows by q — variances of independent errors add.",
        "The gain compares the two uncertainties, K = P⁻/(P⁻ + r): a precise sensor (small r) gives K near "
         "1.",
        "The update: the new mean lies between the prediction and z, a fraction K of the way to z; the new "
         "variance is the predicted one times a factor that is 1 when K = 0 and 0 when K = 1. Which factor "
         "is that?",
    ],
}
hint = hint_ladder(HINTS)
