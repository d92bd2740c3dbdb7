"""Fit the filter's noise to one MR.CLAM robot against Vicon: odometry ``k`` and measurement noise (eq. 10).

Systematic errors first (:func:`fit_command_model`: command latency and speed scale; :func:`fit_bias_model`:
range and bearing bias ``offset + scale·x``), each chosen by BIC, because a σ fitted to biased residuals
only widens around the wrong centre; :meth:`~ekfslam_edu.datasets.mrclam.MrclamRobot.calibrated` takes them
out. Then odometry ``k`` in closed form over windows of Vicon motion (:func:`fit_odometry_k`) and
``σ = max(k x, σ_min)`` or a constant σ for range and bearing by maximum likelihood with outliers left
out (:func:`fit_scale_model`, :func:`choose_model`), and a χ²(2) gate at 0.999. The fitting robot is
fixed by a rule stated in advance (:func:`choose_fit_robot`). :func:`fit_noise` returns all of it with
the ``recommended`` configuration that ``run`` reads; the command is ``fit-noise``
(:mod:`ekfslam_edu.runs.fit_noise`). The derivations and the reasons are in ``docs/mrclam_noise_fit.md``.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from scipy import optimize

from ekfslam_edu.datasets import mrclam
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.motion import wheel_displacements_between

OUTLIER_Z = 4.0                  # |e|/σ beyond this is an outlier (Gaussian probability 6e-5)
GATE_PROBABILITY = 0.999


# ------------------------------------------------------------------ odometry
def wheel_errors(robot: mrclam.MrclamRobot, window: float, stream=None):
    """Per window: (true − commanded) displacement of each wheel and the model's ``Σ Δs_i²``.

    Returns ``(eps, var1, n_static)`` with ``eps`` and ``var1`` of shape ``(W, 2)`` (left, right) for
    the windows where both wheels were commanded to move, and the number of windows left out.
    """
    s = robot.events() if stream is None else stream
    b = robot.wheelbase
    cum = [np.concatenate([[0.0], np.cumsum(d)]) for d in (s.ds_l, s.ds_r)]
    sq = [np.concatenate([[0.0], np.cumsum(d * d)]) for d in (s.ds_l, s.ds_r)]
    starts = np.arange(s.t[0], s.t[-1] - window, window)
    ia = np.searchsorted(s.t, starts)
    ib = np.minimum(np.searchsorted(s.t, starts + window), s.t.size - 1)
    valid = robot.truth_valid(s.t[np.concatenate([ia, ib])])        # both ends in one call: half the work
    good = (ib > ia) & valid[:ia.size] & valid[ia.size:]
    ia, ib = ia[good], ib[good]
    ends = robot.truth_at(s.t[np.concatenate([ia, ib])])
    true = np.column_stack(wheel_displacements_between(ends[:ia.size], ends[ia.size:], b))
    cmd = np.column_stack([cum[0][ib] - cum[0][ia], cum[1][ib] - cum[1][ia]])
    var1 = np.column_stack([sq[0][ib] - sq[0][ia], sq[1][ib] - sq[1][ia]])
    moving = np.all(var1 > 1e-10, axis=1)
    return (true - cmd)[moving], var1[moving], int((~moving).sum())


def fit_odometry_k(robot: mrclam.MrclamRobot, window: float, stream=None) -> dict:
    """Maximum-likelihood ``k`` over windows of ``window`` seconds (closed form, see module docstring)."""
    eps, var1, n_static = wheel_errors(robot, window, stream)
    if eps.shape[0] < 10:
        raise ValueError(f"{robot.name}: only {eps.shape[0]} windows of {window} s with motion; cannot fit k")
    k2 = float(np.mean(eps ** 2 / var1))
    return {"k": math.sqrt(k2), "window_s": float(window), "windows": int(eps.shape[0]), "windows_static": n_static}


def k_versus_window(robot, windows=(0.25, 0.5, 1.0, 2.0, 4.0)) -> dict:
    """Fitted ``k`` for several windows: it grows with the window when odometry errors are correlated."""
    s = robot.events()
    return {float(w): fit_odometry_k(robot, w, s)["k"] for w in windows}


def measurement_interval(robot: mrclam.MrclamRobot) -> float:
    """Median time between the robot's successive landmark measurement times [s]."""
    t = np.unique(robot.meas_t)
    if t.size < 2:
        raise ValueError(f"{robot.name}: fewer than 2 measurement times")
    return float(np.median(np.diff(t)))


# ------------------------------------------------------------------ measurements
def measurement_residuals(robot: mrclam.MrclamRobot) -> dict:
    """Measured ``(r, φ)``, and their errors against Vicon (robot pose interpolated, landmark surveyed)."""
    P = robot.truth_at(robot.meas_t)
    L = np.array([robot.landmarks[s] for s in robot.meas_subject]).reshape(-1, 2)
    d = L - P[:, :2]
    r_true = np.hypot(d[:, 0], d[:, 1])
    phi_true = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - P[:, 2])
    ok = robot.truth_valid(robot.meas_t)
    return {"r": robot.meas_r[ok], "phi": robot.meas_phi[ok],
            "e_r": (robot.meas_r - r_true)[ok], "e_phi": wrap_angle(robot.meas_phi - phi_true)[ok]}


def _nll(sigma, e) -> float:
    return float(np.sum(np.log(sigma) + 0.5 * (e / sigma) ** 2) + 0.5 * e.size * math.log(2 * math.pi))


class _FloorModelNll:
    """``_nll(max(K x, S), e)`` for any ``(K, S)`` in O(log n), for the Nelder–Mead of :func:`fit_scale_model`.

    With ``x ≥ 0`` sorted, the errors with ``x < S/K`` are on the floor (``σ = S``), the rest have ``σ = K x``,
    so the sum is ``j ln S + ½ Σ_{i<j} e²/S² + (n−j) ln K + Σ_{i≥j} ln x + ½ Σ_{i≥j} (e/x)²/K²`` with
    prefix sums over the floor and suffix sums over the rest (no cancellation). It is the same function
    as the element-wise sum, to round-off; an evaluation costs a bisection instead of six passes over ``n``.
    """

    def __init__(self, x, e):
        order = np.argsort(x, kind="stable")
        xs, e2 = x[order], (e * e)[order]
        pos = xs > 0                                   # x = 0 is always on the floor (S > 0)
        safe = np.where(pos, xs, 1.0)
        lx, q = np.where(pos, np.log(safe), 0.0), np.where(pos, e2 / (safe * safe), 0.0)
        self.n, self.zeros = int(xs.size), int(np.count_nonzero(~pos))
        self.x = xs.tolist()
        self.floor_e2 = np.concatenate([[0.0], np.cumsum(e2)]).tolist()
        self.tail_lx = np.concatenate([np.cumsum(lx[::-1])[::-1], [0.0]]).tolist()
        self.tail_q = np.concatenate([np.cumsum(q[::-1])[::-1], [0.0]]).tolist()
        self.const = 0.5 * self.n * math.log(2 * math.pi)

    def __call__(self, p) -> float:
        K, S = math.exp(p[0]), math.exp(p[1])
        if not S > 0:
            return math.inf
        j = self.n if K == 0 else bisect.bisect_left(self.x, S / K)
        v = self.const
        if j:
            v += j * math.log(S) + 0.5 * self.floor_e2[j] / (S * S)
        if j < self.n:
            v += (self.n - j) * math.log(K) + self.tail_lx[j] + 0.5 * self.tail_q[j] / (K * K)
        return v


def fit_scale_model(x, e, outlier_z: float = OUTLIER_Z, constant: bool = False) -> dict:
    """ML fit of ``σ = max(k x, σ_min)`` (``constant``: ``σ = σ_min``) to residuals ``e``, outliers trimmed.

    Returns ``k``, ``sigma_min``, the negative log-likelihood on the inliers, the inlier mask and the
    outlier fraction. Trimming iterates: fit on the inliers, re-flag ``|e| > outlier_z σ`` on all.
    """
    x, e = np.abs(np.asarray(x, dtype=float)), np.asarray(e, dtype=float)
    if x.shape != e.shape or e.size < 10:
        raise ValueError(f"fit_scale_model needs ≥ 10 paired residuals, got shapes {x.shape}, {e.shape}")
    inl = np.ones(e.size, dtype=bool)
    params = (0.0, float(np.std(e)))
    for _ in range(50):
        xi, ei = x[inl], e[inl]
        f0 = float(np.sqrt(np.mean(ei ** 2)))
        if constant:
            params = (0.0, f0)                          # the ML constant σ is the RMS
        else:
            k0 = float(np.sqrt(np.mean((ei / np.maximum(xi, 1e-6)) ** 2)))
            cost = _FloorModelNll(xi, ei)
            best = min((optimize.minimize(cost, np.log([k0 * a, f0 * c]), method="Nelder-Mead",
                                          options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000})
                        for a, c in ((1, 0.5), (0.3, 1.0), (0.1, 0.3))), key=lambda r: r.fun)
            params = (math.exp(best.x[0]), math.exp(best.x[1]))
        sigma = np.maximum(params[0] * x, params[1])
        new = np.abs(e) <= outlier_z * sigma
        if np.array_equal(new, inl):
            break
        inl = new
    sigma = np.maximum(params[0] * x, params[1])
    return {"k": params[0], "sigma_min": params[1], "nll": _nll(sigma[inl], e[inl]), "inliers": inl,
            "outlier_fraction": float(1 - inl.mean()), "bias": float(np.mean(e[inl]))}


def choose_model(x, e) -> dict:
    """Eq. 10 with a floor vs a constant σ: each fitted, compared by BIC on the residuals both call inliers.

    The constant model is nested in eq. 10 with a floor (``k → 0``), so the richer model always fits at least
    as well; BIC's ``ln n`` per parameter keeps it from winning on noise alone.
    """
    full = fit_scale_model(x, e)
    const = fit_scale_model(x, e, constant=True)
    inl = full["inliers"] & const["inliers"]
    x, e = np.abs(np.asarray(x, float)), np.asarray(e, float)
    n = int(inl.sum())
    bic_full = 2 * math.log(n) + 2 * _nll(np.maximum(full["k"] * x, full["sigma_min"])[inl], e[inl])
    bic_const = 1 * math.log(n) + 2 * _nll(np.full(n, const["sigma_min"]), e[inl])
    pick = full if bic_full < bic_const else const
    return {"model": "eq10_floor" if pick is full else "constant", "k": pick["k"], "sigma_min": pick["sigma_min"],
            "outlier_fraction": pick["outlier_fraction"], "bias": pick["bias"],
            "bic_eq10_floor": bic_full, "bic_constant": bic_const,
            "eq10_floor": {"k": full["k"], "sigma_min": full["sigma_min"]}, "constant_sigma": const["sigma_min"]}


# ------------------------------------------------------------------ systematic errors (calibration)
def _odometry_nll(robot, window, latency_s, speed_scale, turn_scale) -> tuple[float, float, int]:
    """Profile negative log-likelihood of the wheel errors (``k`` at its closed-form ML), ``k``, wheel errors."""
    eps, var1, _ = wheel_errors(robot.calibrated(latency_s=latency_s, speed_scale=speed_scale,
                                                 turn_scale=turn_scale), window)
    k2 = float(np.mean(eps ** 2 / var1))
    return float(0.5 * np.sum(np.log(2 * math.pi * k2 * var1) + 1.0)), math.sqrt(k2), int(eps.size)


# the nested command models: which of (latency, speed scale, turn scale) each one frees
# (a separate turn scale is not offered: on robot 3 of Dataset 6 its short-window ML is ω × 1.34, yet with it
# dead reckoning over the whole run on that same robot gets worse, 4.2 → 5.1 m — the windows' proportional
# noise weights near-still commands most, so the short-window likelihood is no judge of a turn scale)
COMMAND_MODELS = {"none": (), "latency": ("latency_s",), "latency_speed": ("latency_s", "speed_scale")}


def fit_command_model(robot: mrclam.MrclamRobot, window: float) -> dict:
    """Command latency ``τ``, speed and turn scales (see :meth:`MrclamRobot.calibrated`) by maximum likelihood.

    The likelihood is the odometry fit's (wheel errors over windows, ``k`` profiled out in closed form).
    Three nested models (:data:`COMMAND_MODELS`: none; ``τ``; ``τ`` and one scale of ``v`` and ``ω``);
    the lowest BIC (``ln n`` per free parameter, ``n`` the wheel errors) is kept.
    """
    start = {"latency_s": 0.1, "speed_scale": 1.0, "turn_scale": 1.0}

    def params(free, p):
        d = {"latency_s": 0.0, "speed_scale": 1.0, "turn_scale": 1.0}
        d.update(zip(free, p, strict=True))
        if free == ("latency_s", "speed_scale"):
            d["turn_scale"] = d["speed_scale"]            # one scale for v and ω
        return d

    out = {}
    for name, free in COMMAND_MODELS.items():
        if free:
            def cost(p, free=free):
                d = params(free, p)
                if not 0.0 <= d["latency_s"] <= 2.0 or not (0.5 <= d["speed_scale"] <= 2 and 0.5 <= d["turn_scale"] <= 2):
                    return 1e12
                return _odometry_nll(robot, window, **d)[0]
            x0 = np.array([start[f] for f in free])
            simplex = np.vstack([x0] + [x0 + 0.2 * np.eye(len(free))[i] for i in range(len(free))])
            r = optimize.minimize(cost, x0, method="Nelder-Mead",
                                  options={"xatol": 1e-4, "fatol": 1e-3, "initial_simplex": simplex})
            d = params(free, r.x)
        else:
            d = params(free, ())
        nll, k, n = _odometry_nll(robot, window, **d)
        out[name] = {**{key: float(v) for key, v in d.items()}, "k": k, "bic": 2 * nll + len(free) * math.log(n)}
    pick = min(out, key=lambda m: out[m]["bic"])
    return {"model": pick, **{key: out[pick][key] for key in ("latency_s", "speed_scale", "turn_scale")},
            "candidates": out}


def fit_bias_model(x, e, outlier_z: float = OUTLIER_Z) -> dict:
    """Systematic error ``e ≈ offset + scale · x`` under the noise ``σ = max(k |x|, σ_min)``, by maximum likelihood.

    Three nested models — none, offset, offset and scale — each fitted by alternating weighted least
    squares for the bias with :func:`fit_scale_model` for the noise (outliers trimmed as there). They are
    compared by BIC on the residuals every model calls an inlier (the noise's two parameters counted in
    each). Returns the chosen ``model``, ``offset``, ``scale`` and every candidate's fit.
    """
    x, e = np.asarray(x, dtype=float), np.asarray(e, dtype=float)
    designs = {"none": np.zeros((x.size, 0)), "offset": np.ones((x.size, 1)),
               "offset_scale": np.column_stack([np.ones(x.size), x])}
    fits, memo = {}, {}

    def noise_fit(resid):
        # every design starts from β = 0, and "none" refits what it fitted: the same residuals, bit for bit
        key = resid.tobytes()
        if key not in memo:
            memo[key] = fit_scale_model(x, resid, outlier_z)
        return memo[key]

    for name, A in designs.items():
        beta = np.zeros(A.shape[1])
        for _ in range(8):
            noise = noise_fit(e - A @ beta)
            if A.shape[1] == 0:
                break
            w = 1.0 / np.maximum(noise["k"] * np.abs(x), noise["sigma_min"])
            inl = noise["inliers"]
            new = np.linalg.lstsq(A[inl] * w[inl, None], e[inl] * w[inl], rcond=None)[0]
            if np.allclose(new, beta, atol=1e-7):
                beta = new
                break
            beta = new
        noise = noise_fit(e - A @ beta)
        fits[name] = {"beta": beta, "noise": noise}
    inl = np.logical_and.reduce([f["noise"]["inliers"] for f in fits.values()])
    n = int(inl.sum())
    out = {}
    for name, f in fits.items():
        A, nz = designs[name], f["noise"]
        sigma = np.maximum(nz["k"] * np.abs(x), nz["sigma_min"])
        nll = _nll(sigma[inl], (e - A @ f["beta"])[inl])
        b = list(f["beta"]) + [0.0] * (2 - f["beta"].size)
        out[name] = {"offset": float(b[0]), "scale": float(b[1]), "bic": 2 * nll + (2 + A.shape[1]) * math.log(n)}
    pick = min(out, key=lambda m: out[m]["bic"])
    return {"model": pick, "offset": out[pick]["offset"], "scale": out[pick]["scale"], "candidates": out}


def choose_fit_robot(folder) -> int:
    """The rule, fixed before any fit: fit on the robot with the most landmark measurements inside Vicon."""
    counts = {n: int(np.sum(rb.truth_valid(rb.meas_t)))
              for n in mrclam.robots_in(folder) for rb in [mrclam.load_robot(folder, n)]}
    return max(counts, key=lambda n: (counts[n], -n))


# ------------------------------------------------------------------ the whole fit
def fit_noise(robot: mrclam.MrclamRobot, window=None) -> dict:
    """Fit the systematic and the random errors of one robot against Vicon; the recommended configuration.

    In order: the command latency and speed scale (:func:`fit_command_model`); ``k`` on the commands so
    corrected (:func:`fit_odometry_k`); the range and bearing biases (:func:`fit_bias_model`); eq. 10's
    noise on the bias-corrected residuals (:func:`choose_model`). ``window`` defaults to
    :func:`measurement_interval`. Returns a JSON-ready dict with ``recommended`` (the filter's keyword
    arguments, the calibration :meth:`MrclamRobot.calibrated` applies, ``gate_probability``) and the evidence.
    """
    w = measurement_interval(robot) if window is None else float(window)
    cmd = fit_command_model(robot, w)
    odo = fit_odometry_k(robot.calibrated(latency_s=cmd["latency_s"], speed_scale=cmd["speed_scale"],
                                          turn_scale=cmd["turn_scale"]), w)
    res = measurement_residuals(robot)
    rb_bias = fit_bias_model(res["r"], res["e_r"])
    pb_bias = fit_bias_model(res["phi"], res["e_phi"])
    e_r = res["e_r"] - (rb_bias["offset"] + rb_bias["scale"] * res["r"])
    e_phi = wrap_angle(res["e_phi"] - (pb_bias["offset"] + pb_bias["scale"] * res["phi"]))
    rng = choose_model(res["r"], e_r)
    brg = choose_model(res["phi"], e_phi)
    rng["systematic"], brg["systematic"] = rb_bias, pb_bias
    rng["bias_uncorrected"] = float(np.mean(res["e_r"][np.abs(res["e_r"]) < OUTLIER_Z * rng["constant_sigma"]]))
    return {
        "recommended": {"k": odo["k"], "k_r": rng["k"], "k_phi": brg["k"], "sigma_r_min": rng["sigma_min"],
                        "sigma_phi_min": brg["sigma_min"], "gate_probability": GATE_PROBABILITY,
                        "latency_s": cmd["latency_s"], "speed_scale": cmd["speed_scale"],
                        "turn_scale": cmd["turn_scale"],
                        "range_offset": rb_bias["offset"], "range_scale": rb_bias["scale"],
                        "bearing_offset": pb_bias["offset"], "bearing_scale": pb_bias["scale"]},
        "fitted_on": {"dataset": robot.folder.name, "robot": robot.robot, "measurements": int(res["r"].size),
                      "rule": "the robot with the most landmark measurements inside Vicon (fixed in advance)"},
        "commands": cmd,
        "odometry": odo,
        "range": rng,
        "bearing": brg,
        "method": ("commands: latency τ, speed and turn scales (none / τ / τ+one scale of v and ω by BIC) maximising the odometry "
                   "likelihood below; k: ML of Vicon wheel-displacement increments over windows of the median "
                   "measurement interval under Σ_u = diag((kΔs_r)², (kΔs_l)²) on the corrected commands; "
                   "range/bearing systematic error e = offset + scale·x (none / offset / offset+scale by BIC, "
                   "ML with the noise), subtracted from every measurement; noise: ML of σ = max(k x, σ_min) vs "
                   "constant σ (BIC) on the corrected residuals, outliers |e| > 4σ trimmed and counted; χ²(2) "
                   "gate 0.999 always (it costs 0.1% of consistent re-observations; misreads of known barcodes "
                   "cannot be caught otherwise)"),
        "command": f"python -m ekfslam_edu fit-noise DIR --robot {robot.robot}",
    }


def format_fit(fit: dict) -> str:
    rec, o, r, b = fit["recommended"], fit["odometry"], fit["range"], fit["bearing"]
    return "\n".join([
        f"fitted on:  {fit['fitted_on']['dataset']} robot {fit['fitted_on']['robot']}, "
        f"{fit['fitted_on']['measurements']} landmark measurements",
        f"odometry:   k = {o['k']:.3f} (windows of {o['window_s']:.3f} s, {o['windows']} used, "
        f"{o['windows_static']} with a wheel commanded still left out)",
        f"range:      {r['model']}: k_r = {r['k']:.4f}, σ_r,min = {r['sigma_min']:.4f} m "
        f"(BIC eq.10+floor {r['bic_eq10_floor']:.0f}, constant {r['bic_constant']:.0f}); "
        f"outliers {100 * r['outlier_fraction']:.2f}%, mean error before the bias model "
        f"{100 * r['bias_uncorrected']:.1f} cm",
        f"bearing:    {b['model']}: k_φ = {b['k']:.4f}, σ_φ,min = {b['sigma_min']:.4f} rad "
        f"(BIC eq.10+floor {b['bic_eq10_floor']:.0f}, constant {b['bic_constant']:.0f}); "
        f"outliers {100 * b['outlier_fraction']:.2f}%",
        f"gate:       {'none' if rec['gate_probability'] is None else 'χ²(2) ' + str(rec['gate_probability'])}",
        f"commands:   {fit['commands']['model']}: act {rec['latency_s']:.3f} s late, speed × {rec['speed_scale']:.3f}, "
        f"turn × {rec['turn_scale']:.3f} (BIC " + ", ".join(
            f"{m} {c['bic']:.0f}" for m, c in fit["commands"]["candidates"].items()) + ")",
        f"range bias: {r['systematic']['model']}: e_r = {r['systematic']['offset']:+.4f} m "
        f"{r['systematic']['scale']:+.4f}·r, subtracted (BIC " + ", ".join(
            f"{m} {c['bic']:.0f}" for m, c in r["systematic"]["candidates"].items()) + ")",
        f"bearing bias: {b['systematic']['model']}: e_φ = {b['systematic']['offset']:+.4f} rad "
        f"{b['systematic']['scale']:+.4f}·φ, subtracted (BIC " + ", ".join(
            f"{m} {c['bic']:.0f}" for m, c in b["systematic"]["candidates"].items()) + ")",
    ])
