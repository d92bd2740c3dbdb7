"""The ``fit-noise`` command: fit an MR.CLAM folder's noise against Vicon.

``python -m ekfslam_edu fit-noise DIR --all-robots [--out PATH]`` is what ``data/mrclam6/noise.json`` is
made with: the structured models fitted on every robot of ``DIR`` (:func:`ekfslam_edu.evaluation.structured_fit.
fit_structured`: forward/heading odometry, coloured measurement noise, the gate-recovery rule, the invariant
filter). ``fit-noise DIR [--robot N] [--window S] [--out PATH] [--leave-one-out]`` is the earlier one-robot
fit (:func:`ekfslam_edu.evaluation.mrclam_fit.fit_noise`; then ``k`` fitted for consistency with the
invariant filter, :mod:`ekfslam_edu.evaluation.consistency_fit`; ``--no-consistency``: the residual fit
alone); ``--leave-one-out`` (:func:`cross_robot`) fits on each robot in turn and runs EKF-SLAM on every robot.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ekfslam_edu.datasets import mrclam
from ekfslam_edu.evaluation import consistency_fit
from ekfslam_edu.evaluation.mrclam_fit import choose_fit_robot, fit_noise, format_fit
from ekfslam_edu.evaluation.structured_fit import fit_structured
from ekfslam_edu.runs import mrclam_run, report
from ekfslam_edu.util import atomic
from ekfslam_edu.util.cli import Parser, positive_float, positive_int, run_command


CROSS_KEYS = ("markers_mapped", "landmark_rmse_aligned_m", "pose_rmse_aligned_m", "dead_reckoning_rmse_m",
              "rejected", "nis_mean", "pose_nees_mean")


def fit_robot(robot: mrclam.MrclamRobot, window: float | None = None, consistency: bool = True) -> dict:
    """``fit_noise`` on ``robot`` and, with ``consistency``, ``k`` refitted so its filter's pose NEES mean is 3."""
    fit = fit_noise(robot, window=window)
    if not consistency:
        return fit
    run = lambda noise: report.summarize(mrclam_run.run_mrclam(robot, noise=noise))      # noqa: E731
    return consistency_fit.with_consistency(fit, consistency_fit.fit_odometry_k(run, fit["recommended"]))


def cross_robot(folder: str | Path, robots: Iterable[int] | None = None, window: float | None = None,
                consistency: bool = True) -> dict:
    """Fit on each robot in turn, run EKF-SLAM with that fit on every robot: ``{fit: {run: summary keys}}``.

    Shows whether the choice of the fitting robot matters (the diagonal is fitted on itself).
    """
    robots = mrclam.robots_in(folder) if robots is None else list(robots)
    loaded = {n: mrclam.load_robot(folder, n) for n in robots}
    out = {}
    for f in robots:
        noise = fit_robot(loaded[f], window=window, consistency=consistency)["recommended"]
        out[f] = {n: {k: report.summarize(mrclam_run.run_mrclam(loaded[n], noise=noise))[k] for k in CROSS_KEYS}
                  for n in robots}
    return out


def format_cross_robot(table: dict) -> str:
    """One line per (fit robot, run robot); the medians over the robots not fitted on."""
    lines = ["fit run  mapped  landmark_al_m  pose_al_m  DR_m  ratio  rejected  NIS   pose_NEES"]
    for f, runs in table.items():
        for n, s in runs.items():
            lines.append(f"{f:3d} {n:3d}  {s['markers_mapped']:6d}  {s['landmark_rmse_aligned_m']:13.3f}  "
                         f"{s['pose_rmse_aligned_m']:9.3f}  {s['dead_reckoning_rmse_m']:4.2f}  "
                         f"{s['pose_rmse_aligned_m'] / s['dead_reckoning_rmse_m']:5.2f}  {s['rejected']:8d}  "
                         f"{s['nis_mean']:4.2f}  {s['pose_nees_mean']:9.1f}")
        other = [s for n, s in runs.items() if n != f]
        if other:
            lines.append(f"{f:3d} others: landmark aligned median "
                         f"{np.median([s['landmark_rmse_aligned_m'] for s in other]):.3f} worst "
                         f"{max(s['landmark_rmse_aligned_m'] for s in other):.3f}; pose aligned median "
                         f"{np.median([s['pose_rmse_aligned_m'] for s in other]):.3f}")
    return "\n".join(lines)


def structured(folder: str | Path) -> dict:
    """:func:`fit_structured` on every robot of ``folder``, with what made it (JSON-ready)."""
    robots = {n: mrclam.load_robot(folder, n) for n in mrclam.robots_in(folder)}
    fit = fit_structured(robots)
    fit.pop("base")
    # k: the article's wheel model for the filters that use it (the course's keyword EKF, the capstone), fitted
    # for consistency on the rule's robot as before; the run's filter uses the forward/heading model instead
    base = fit_robot(robots[fit["calibration_robot"]])
    recommended = {**base["recommended"], **{k: v for k, v in fit["recommended"].items() if k != "k"}}
    return {"recommended": recommended, "consistency": base["consistency"],
            "fitted_on": {"robots": fit["robots"], "calibration_robot": fit["calibration_robot"],
                          "rule": "odometry and coloured noise on every robot pooled; the systematic errors and "
                                  "eq. 10 on the robot with the most landmark measurements inside Vicon"},
            "odometry": fit["odometry"], "coloured": fit["coloured"], "calibration_fit": base,
            "command": "python -m ekfslam_edu fit-noise DIR --all-robots --out noise.json",
            "method": "docs/mrclam_noise_fit.md (the structured models)"}


def format_structured(fit: dict) -> str:
    rec, o = fit["recommended"], fit["odometry"]
    return "\n".join([
        f"fitted on:  robots {', '.join(str(n) for n in fit['fitted_on']['robots'])} "
        f"(systematic errors and eq. 10 on robot {fit['fitted_on']['calibration_robot']})",
        f"odometry:   forward σ² = ({o['forward_per_m']:.3f})² |Δs|, heading σ² = ({o['heading_per_m']:.3f})² |Δs| + "
        f"({o['heading_per_rad']:.3f})² |Δθ| + ({o['heading_per_rad_in_place']:.3f})² |Δθ| in place "
        f"({o['windows']} windows of {o['window_s']:g} s)",
        f"coloured:   range {100 * rec['coloured_range_share']:.0f}% of eq. 10's variance, τ = "
        f"{rec['coloured_range_tau_s']:.0f} s; bearing {100 * rec['coloured_bearing_share']:.0f}%, τ = "
        f"{rec['coloured_bearing_tau_s']:.0f} s",
        f"range:      σ_r = max({rec['k_r']:.4f} r, {rec['sigma_r_min']:.4f} m); bearing σ_φ = "
        f"max({rec['k_phi']:.4f} |φ|, {rec['sigma_phi_min']:.4f} rad); gate χ²(2) {rec['gate_probability']}",
        f"recovery:   {rec['recovery_rejections']} refusals in a row of ≥ {rec['recovery_landmarks']} landmarks → pose "
        f"+ ({rec['recovery_sigma_xy']:.2f} m, {rec['recovery_sigma_theta']:.3f} rad)",
        f"filter:     {rec['filter']}",
    ])


def _main(argv) -> int:
    p = Parser(prog="python -m ekfslam_edu fit-noise",
               description="Fit odometry k and the measurement noise of one MR.CLAM robot against Vicon; "
                           "print the fit and optionally write it as the recommended noise (JSON).")
    p.add_argument("path", help="MR.CLAM dataset folder")
    p.add_argument("--robot", type=positive_int, default=None,
                   help="robot to fit on (default: the one with the most landmark measurements inside Vicon)")
    p.add_argument("--window", type=positive_float, default=None,
                   help="odometry window [s] (default: the median interval between measurements)")
    p.add_argument("--out", default=None, metavar="PATH", help="write the fit here (JSON, e.g. noise.json)")
    p.add_argument("--no-consistency", action="store_true",
                   help="the residual fit only (default: k then refitted so the invariant filter's pose NEES mean is 3)")
    p.add_argument("--leave-one-out", action="store_true",
                   help="fit on each robot of the folder in turn and run EKF-SLAM on the others; print the table")
    p.add_argument("--all-robots", action="store_true",
                   help="the structured models (forward/heading odometry, coloured noise) on every robot of the "
                        "folder: how data/mrclam6/noise.json is made")
    a = p.parse_args(argv)
    if a.all_robots:
        given = [n for n, v in (("--robot", a.robot), ("--window", a.window), ("--leave-one-out", a.leave_one_out or None),
                                ("--no-consistency", a.no_consistency or None)) if v is not None]
        if given:
            raise ValueError(f"{given[0]}: not with --all-robots (it fits every robot, by its own rule)")
        if a.out is not None:
            atomic.writable_file(a.out, "--out")
        fit = structured(a.path)
        try:
            text = json.dumps(fit, indent=2, allow_nan=False) + "\n"
        except ValueError:
            raise ValueError(f"{a.path}: the fit holds a value that is not finite; the data cannot be fitted") from None
        if a.out is not None:
            atomic.write_text(a.out, text)
        print(format_structured(fit))
        if a.out is not None:
            print(f"written:    {a.out}")
        return 0
    if a.leave_one_out:
        print(format_cross_robot(cross_robot(a.path, window=a.window, consistency=not a.no_consistency)))
        return 0
    if a.out is not None:
        atomic.writable_file(a.out, "--out")            # before any work: a file name in a writable folder
    robot = choose_fit_robot(a.path) if a.robot is None else a.robot
    fit = fit_robot(mrclam.load_robot(a.path, robot), window=a.window, consistency=not a.no_consistency)
    try:
        text = json.dumps(fit, indent=2, allow_nan=False) + "\n"      # strict JSON, before any file
    except ValueError:
        raise ValueError(f"{a.path} robot {robot}: the fit holds a value that is not finite; "
                         "the robot's data cannot be fitted") from None
    if a.out is not None:
        atomic.write_text(a.out, text)
    print(format_fit(fit))
    c = fit.get("consistency")
    if c is not None:
        print(f"consistency: k {c['k_residual']:.3f} × {c['scale']:.2f} = {c['k']:.3f}: {c['filter']} filter's pose NEES "
              f"mean {c['value']:.2f} on robot {robot} (target {c['target']:g}"
              + (")" if c["converged"] else ", not reached)"))
    if a.out is not None:
        print(f"written:    {a.out}")
    return 0


def cli(argv: Sequence[str] | None = None) -> int:
    """``fit-noise``: every failure is one ``error: ...`` line and exit status 2."""
    return run_command(_main, argv)
