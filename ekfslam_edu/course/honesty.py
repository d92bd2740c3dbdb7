"""Chapter 09's studies: the filter's remedies on the bundled MR.CLAM robots, over a short span, cached;
and exercise 2's runs (the heading noise fitted on one robot, graded by component on the four others).

Every run uses the first :data:`SPAN_S` seconds of a robot (the chapter must run in seconds) with the
calibration of ``data/mrclam6/noise.json``; results are cached per (robot, configuration) for the
kernel's life, so a configuration is run once however many cells read it. The full-length numbers on
all five robots of Dataset 6 are in ``docs/honest_ekf_slam.md``.

The remedy table (ten 300 s runs at the data's full rate, about 17 s of CPU) and the bias left on each robot
after the calibration (a maximum-likelihood fit on all its measurements, about 8 s) are too slow for a
notebook cell, so the chapter reads them from a generated file, :data:`TABLE_FILE`, which

    python -m ekfslam_edu.course.honesty            # about 25 s of CPU

rewrites from the same functions (:func:`compute_table`). The file records a digest of ``noise.json``, and
:func:`table` refuses a file made from another ``noise.json`` or for other robots, span or remedies.
"""

from __future__ import annotations

import functools
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from ekfslam_edu.datasets import mrclam
from ekfslam_edu.evaluation import metrics, mrclam_fit
from ekfslam_edu.filter.spec import STRUCTURED_KEYS
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.runs import mrclam_run, report
from ekfslam_edu.util import atomic
from ekfslam_edu.util.cli import Parser, parse_args, run_command

SPAN_S = 300.0
FIT_ROBOT, TEST_ROBOT = 3, 1
#: range offset [m], range scale, bearing offset [rad], bearing scale: the RMS spread of the per-robot
#: biases of Dataset 6's other robots around robot 3's calibration (docs/honest_ekf_slam.md)
BIAS_PRIOR_STD = [0.032, 0.020, 0.011, 0.024]


def shipped() -> dict:
    """``run``'s default configuration for MR.CLAM (``data/mrclam6/noise.json``)."""
    return mrclam_run.load_noise()


def wheel_model(noise: dict) -> dict:
    """``noise`` with the article's wheel model (``k``) and white measurement noise: the structured models'
    keys (forward/heading odometry, coloured noise, gate recovery) left out."""
    return {k: v for k, v in noise.items() if k not in STRUCTURED_KEYS}


def residual() -> dict:
    """The residual fit alone (``k`` from 0.24 s windows) with the standard EKF: the chapter's starting point."""
    k = json.loads(mrclam_run.DEFAULT_NOISE_FILE.read_text())["consistency"]["k_residual"]
    return dict(wheel_model(shipped()), k=float(k), filter="ekf")


#: the remedies, each a change of :func:`residual`
REMEDIES = {
    "EKF (residual fit)": {},
    "FEJ": {"filter": "fej"},
    "invariant": {"filter": "invariant"},
    "invariant + bias states": {"filter": "invariant", "bias": "estimate", "bias_prior_std": BIAS_PRIOR_STD},
    "invariant, k fitted for consistency": "wheels",
    "structured models (run's default)": "shipped",
}


def remedy(name: str) -> dict:
    change = REMEDIES[name]
    if change == "shipped":
        return shipped()
    return wheel_model(shipped()) if change == "wheels" else dict(residual(), **change)


@functools.cache
def robot(n: int) -> mrclam.MrclamRobot:
    """Bundled robot ``n``, calibrated as ``noise.json`` says (the same for every remedy)."""
    return mrclam_run.calibrate(mrclam.load_robot(mrclam.DEFAULT_DATASET, n), shipped())


def _key(noise: dict):
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in noise.items()))


def run(n: int, noise: dict) -> dict:
    """The summary of the filter ``noise`` asks for on robot ``n`` over :data:`SPAN_S`, with its traces."""
    return _run(n, _key(noise))


@functools.cache
def _run(n: int, key) -> dict:
    rb = robot(n)
    a = rb.span[0]
    res = mrclam_run.run_mrclam(rb, noise=dict(key), stream=rb.events(a, a + SPAN_S))
    s = report.summarize(res)
    ok = res.truth_ok
    err = metrics.pose_error(res.poses[ok], res.truth[ok])
    eig = np.linalg.eigvalsh(res.pose_covs[ok])
    usable = eig[:, 0] > 1e-9 * eig[:, -1]              # the summary's rule: well-conditioned samples only
    s["trace"] = {"t": res.t[ok] - a, "heading_error": wrap_angle(err[:, 2]),
                  "heading_std": np.sqrt(res.pose_covs[ok, 2, 2]), "nees_t": (res.t[ok] - a)[usable],
                  "pose_nees": metrics.nees(err[usable], res.pose_covs[ok][usable]),
                  "nis_t": np.array([t for t, u in res.updates if u.nis is not None and u.accepted]) - a,
                  "nis": np.array([u.nis for _, u in res.updates if u.nis is not None and u.accepted])}
    s["heading_in_3sigma"] = float(np.mean(np.abs(s["trace"]["heading_error"]) <= 3 * s["trace"]["heading_std"]))
    s["pose_over_dr"] = s["pose_rmse_aligned_m"] / s["dead_reckoning_rmse_m"]
    return s


def remedy_row(name: str, n: int) -> dict:
    """The row of remedy ``name`` on robot ``n`` (:data:`ROW_KEYS`), from :func:`run` (cached)."""
    s = run(n, remedy(name))
    return {"remedy": name, "robot": int(n), **{k: float(s[k]) for k in ROW_KEYS}}


def remedy_rows(robots=(FIT_ROBOT, TEST_ROBOT), names=None) -> list[dict]:
    """One row per (remedy, robot): consistency and accuracy, each run here (see :func:`table` for the file)."""
    return [remedy_row(name, n) for name in names or REMEDIES for n in robots]


#: a row of the remedy table: the world-frame numbers, then the components (heading NEES, 1 when honest;
#: position NEES, 2; the map's shape NEES per dof, 1), then accuracy
ROW_KEYS = ("landmark_fraction_in_3sigma", "landmark_nees_mean", "pose_nees_mean", "nis_mean", "heading_in_3sigma",
            "heading_nees_mean", "position_nees_mean", "map_shape_nees_per_dof", "landmark_rmse_aligned_m",
            "pose_rmse_aligned_m", "pose_over_dr")


def format_rows(rows) -> str:
    """The remedy table: world frame (in 3σ, landmark and pose NEES, NIS, θ in 3σ), by component (θ NEES,
    xy NEES, shape NEES per dof) and accuracy (aligned RMSE, pose RMSE over dead reckoning)."""
    lines = [f"{'remedy':36s} robot  in 3σ  lm NEES  pose NEES   NIS  θ in 3σ │ θ NEES  xy NEES  shape │ "
             "lm RMSE  pose RMSE  pose/DR"]
    for r in rows:
        lines.append(f"{r['remedy']:36s} {r['robot']:5d}  {100 * r['landmark_fraction_in_3sigma']:4.0f}%  "
                     f"{r['landmark_nees_mean']:7.1f}  {r['pose_nees_mean']:9.1f}  {r['nis_mean']:4.2f}  "
                     f"{100 * r['heading_in_3sigma']:6.0f}% │ {r['heading_nees_mean']:6.2f}  "
                     f"{r['position_nees_mean']:7.1f}  {r['map_shape_nees_per_dof']:5.1f} │ "
                     f"{r['landmark_rmse_aligned_m']:5.3f} m  {r['pose_rmse_aligned_m']:7.3f} m  {r['pose_over_dr']:7.2f}")
    return "\n".join(lines)


def bias_left(n: int) -> dict:
    """The systematic error left on robot ``n`` after ``noise.json``'s calibration (fitted on robot 3):
    chapter 08's fit (:func:`ekfslam_edu.evaluation.mrclam_fit.fit_bias_model`, the model chosen by BIC) on
    all of the robot's measurements inside Vicon, for the range (against ``r``) and the bearing (against φ).
    Returns ``{"range": {"model", "offset", "scale"}, "bearing": {…}}`` (metres / radians)."""
    res = mrclam_fit.measurement_residuals(robot(n))
    out = {}
    for part, x, e in (("range", res["r"], res["e_r"]), ("bearing", res["phi"], res["e_phi"])):
        f = mrclam_fit.fit_bias_model(x, e)
        out[part] = {"model": f["model"], "offset": float(f["offset"]), "scale": float(f["scale"])}
    return out


# ------------------------------------------------------------------ the generated file of the slow numbers
#: the remedy table's rows and the bias left per robot, written by ``python -m ekfslam_edu.course.honesty``
TABLE_FILE = mrclam.DEFAULT_DATASET / "chapter09_table.json"
TABLE_COMMAND = "python -m ekfslam_edu.course.honesty"
#: the remedies of the chapter's table, in its order (every remedy but FEJ, which section 2 judges in simulation)
TABLE_REMEDIES = ("EKF (residual fit)", "invariant", "invariant + bias states", "invariant, k fitted for consistency",
                  "structured models (run's default)")
TABLE_ROBOTS = (FIT_ROBOT, TEST_ROBOT)


def noise_digest(path=None) -> str:
    """SHA-256 of ``noise.json``'s content (parsed and re-serialised, so line endings do not count)."""
    path = mrclam_run.DEFAULT_NOISE_FILE if path is None else Path(path)
    canonical = json.dumps(json.loads(Path(path).read_text(encoding="utf-8")), sort_keys=True, allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def _made_for() -> dict:
    return {"noise_sha256": noise_digest(), "span_s": SPAN_S, "robots": list(TABLE_ROBOTS),
            "remedies": list(TABLE_REMEDIES)}


def compute_table() -> dict:
    """Everything :data:`TABLE_FILE` holds, computed now: what it was made for (the digest of ``noise.json``,
    the span, the robots, the remedies), the rows of :func:`remedy_rows` and :func:`bias_left` per robot."""
    return {"made_by": TABLE_COMMAND, **_made_for(),
            "rows": remedy_rows(TABLE_ROBOTS, TABLE_REMEDIES),
            "bias_left": {str(n): bias_left(n) for n in TABLE_ROBOTS}}


def write_table(path=None) -> Path:
    """Compute :func:`compute_table` and write it (strict JSON, atomically) to ``path`` (default :data:`TABLE_FILE`)."""
    path = TABLE_FILE if path is None else Path(path)
    text = json.dumps(compute_table(), indent=1, ensure_ascii=False, allow_nan=False)
    return atomic.write_text(path, text + "\n")


def table(path=None) -> dict:
    """:data:`TABLE_FILE` (or ``path``), checked to be made for today's ``noise.json``, span, robots and remedies:
    ``{"rows": [...], "bias_left": {robot: ...}}`` (robots as ints). A stale file raises ``ValueError``
    naming the command that regenerates it."""
    path = TABLE_FILE if path is None else Path(path)
    return _table(str(path), noise_digest())


@functools.cache
def _table(path: str, digest: str) -> dict:
    name = Path(path).name
    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{name}: missing; write it with {TABLE_COMMAND}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{name}: not valid JSON ({exc.msg}, line {exc.lineno}); rewrite it with "
                         f"{TABLE_COMMAND}") from None
    want = _made_for()
    for key, value in want.items():
        if d.get(key) != value:
            what = "another noise.json" if key == "noise_sha256" else f"{key} {d.get(key)!r}, not {value!r}"
            raise ValueError(f"{name}: made for {what}; regenerate it with {TABLE_COMMAND}")
    return {"rows": d["rows"], "bias_left": {int(n): v for n, v in d["bias_left"].items()}}


def cli(argv=None) -> int:
    """``python -m ekfslam_edu.course.honesty [--out FILE]``: regenerate :data:`TABLE_FILE`."""
    p = Parser(prog=TABLE_COMMAND, description="regenerate chapter 09's remedy table and bias fits "
               "(data/mrclam6/chapter09_table.json): ten 300 s runs and four bias fits, about 25 s of CPU")
    p.add_argument("--out", default=None, help="where to write (default: data/mrclam6/chapter09_table.json)")
    args = parse_args(p, argv)
    out = Path(args.out) if args.out is not None else TABLE_FILE
    if out.is_dir():
        raise ValueError(f"--out {out}: is a folder; give a file name")
    print(f"wrote {write_table(out)}")
    return 0


# ------------------------------------------------------------------ exercise 2: the heading noise, fitted
#: the exercise fits on robot 4 and is graded on the four others (see :func:`grade_heading`)
HEADING_FIT_ROBOT, HEADING_GRADED = 4, (1, 2, 3, 5)
#: the heading terms of the ForwardHeading model (``models/odometry_noise.py``): σ_θ² = c²|Δs| + d²|Δθ| + e²|Δθ|_in place
HEADING_KEYS = ("heading_per_m", "heading_per_rad", "heading_per_rad_in_place")
#: the exercise's runs: the first this many seconds of a robot (the check must take seconds, fit and grade)
HEADING_SPAN_S = 200.0
#: the odometry merged into steps of at most this long [s] for the exercise's runs (measurements keep their times)
MERGE_S = 0.25
#: the grade's bands, issue 24's targets where a fitted heading noise meets them (module of the check)
HEADING_MEDIAN_BAND = (0.5, 2.0)          # heading NEES (1 dof), the median over the graded robots
POSITION_MEDIAN_BAND = (1.0, 4.0)         # position NEES (2 dof), the median
SHAPE_MEDIAN_MAX, SHAPE_WORST_MAX = 2.0, 4.0   # the map's shape NEES per dof, the median and the worst
VACUOUS_MAX = 0.01                        # the share of samples with 3σ_θ ≥ 180°, on every graded robot


def merged_stream(stream: mrclam.EventStream, max_dt: float = MERGE_S) -> mrclam.EventStream:
    """``stream`` with consecutive odometry steps summed into steps of at most ``max_dt`` seconds.

    Every measurement time (and the first and last) stays a grid time, so each measurement is used at its
    own time. Wheel displacements add, so the robot moves as before to first order. With the ForwardHeading
    model the variance of a step is proportional to ``|Δs|`` and ``|Δθ|``, so merging changes the summed
    variance only where a merged step reverses (the old wheel model, ``∝ Δs²`` per step, would change ~N-fold).
    """
    t = np.asarray(stream.t, dtype=float)
    if not (np.isfinite(max_dt) and max_dt > 0):
        raise ValueError(f"max_dt must be a positive number of seconds, got {max_dt!r}")
    must = np.zeros(t.size, dtype=bool)
    must[[0, -1]] = True
    must[np.asarray(stream.obs_step, dtype=int)] = True
    keep = [0]
    for i in range(1, t.size):
        if must[i] or t[i] - t[keep[-1]] >= max_dt - 1e-9:
            keep.append(i)
    keep = np.asarray(keep)
    cl = np.concatenate([[0.0], np.cumsum(stream.ds_l)])
    cr = np.concatenate([[0.0], np.cumsum(stream.ds_r)])
    return mrclam.EventStream(t[keep], np.diff(cl[keep]), np.diff(cr[keep]),
                              np.searchsorted(keep, stream.obs_step), stream.obs_t, stream.obs_subject,
                              stream.obs_r, stream.obs_phi)


def heading_noise(c: float) -> dict:
    """``run``'s shipped configuration with heading noise ``c`` [rad/√m] per metre driven, the two per-radian
    heading terms scaled with it (their shipped ratios to ``c`` kept); the forward noise as shipped."""
    noise = shipped()
    scale = float(c) / noise["heading_per_m"]
    return dict(noise, **{k: noise[k] * scale for k in HEADING_KEYS})


@functools.cache
def _merged(n: int) -> mrclam.EventStream:
    rb = robot(n)
    a = rb.span[0]
    return merged_stream(rb.events(a, a + HEADING_SPAN_S))


def components_at(n: int, c: float) -> dict:
    """The components of the filter with heading noise ``c`` on robot ``n`` (first :data:`HEADING_SPAN_S` s, odometry
    merged into :data:`MERGE_S` s steps): ``heading`` NEES (1 when honest), ``position`` NEES (2), ``shape``
    NEES per dof (1), and ``vacuous``, the share of samples with 3σ_θ ≥ 180°. Cached per ``(n, c)``."""
    return dict(_components(n, float(c)))


@functools.cache
def _components(n: int, c: float) -> tuple:
    res = mrclam_run.run_mrclam(robot(n), noise=heading_noise(c), stream=_merged(n))
    s = report.components(res)
    return (("heading", s["heading_nees_mean"]), ("position", s["position_nees_mean"]),
            ("shape", s["map_shape_nees_per_dof"]), ("vacuous", s["heading_vacuous_fraction"]))


def nees_at(n: int = HEADING_FIT_ROBOT):
    """``c ↦`` :func:`components_at` ``(n, c)``: what the learner's fit may call (robot 4 by default)."""
    return lambda c: components_at(n, c)


def grade_heading(c: float, robots=HEADING_GRADED) -> dict:
    """Heading noise ``c`` judged by component on ``robots`` (not fitted on), against the bands above.

    Returns ``{"robots": {n: components}, "heading", "position", "shape"`` (the medians), ``"shape_worst",
    "vacuous_worst", "verdict", "why"}``. The verdict is ``"overconfident"`` when a median NEES is above its
    band or the shape above its limits, ``"inflated"`` when a median is below its band or a robot's heading
    is vacuous (3σ_θ ≥ 180° on more than :data:`VACUOUS_MAX` of its samples), ``"honest"`` otherwise;
    ``why`` lists the numbers that decided it. The bands are issue 24's targets where a fit meets them
    (``exercises/ch09_honesty.py`` says which and why the per-robot heading band is not one).
    """
    per = {n: components_at(n, c) for n in robots}
    med = {k: float(np.median([p[k] for p in per.values()])) for k in ("heading", "position", "shape")}
    worst_shape = max(p["shape"] for p in per.values())
    worst_vacuous = max(p["vacuous"] for p in per.values())
    high, low = [], []
    if med["heading"] > HEADING_MEDIAN_BAND[1]:
        high.append(f"median heading NEES {med['heading']:.2f} > {HEADING_MEDIAN_BAND[1]:g}")
    if med["position"] > POSITION_MEDIAN_BAND[1]:
        high.append(f"median position NEES {med['position']:.2f} > {POSITION_MEDIAN_BAND[1]:g}")
    if med["shape"] > SHAPE_MEDIAN_MAX or worst_shape > SHAPE_WORST_MAX:
        high.append(f"shape NEES per dof median {med['shape']:.2f}, worst {worst_shape:.2f} "
                    f"(at most {SHAPE_MEDIAN_MAX:g} and {SHAPE_WORST_MAX:g})")
    if med["heading"] < HEADING_MEDIAN_BAND[0]:
        low.append(f"median heading NEES {med['heading']:.2f} < {HEADING_MEDIAN_BAND[0]:g}")
    if med["position"] < POSITION_MEDIAN_BAND[0]:
        low.append(f"median position NEES {med['position']:.2f} < {POSITION_MEDIAN_BAND[0]:g}")
    if worst_vacuous > VACUOUS_MAX:
        low.append(f"3σ_θ ≥ 180° on {100 * worst_vacuous:.0f}% of one robot's samples (at most "
                   f"{100 * VACUOUS_MAX:.0f}%)")
    verdict = "overconfident" if high else ("inflated" if low else "honest")
    return {"robots": per, **med, "shape_worst": worst_shape, "vacuous_worst": worst_vacuous,
            "verdict": verdict, "why": high or low}


if __name__ == "__main__":
    sys.exit(run_command(cli, sys.argv[1:]))
