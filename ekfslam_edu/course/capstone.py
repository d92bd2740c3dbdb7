"""The capstone's machinery: the learner's EKF-SLAM and the package's, driven side by side over one stream.

:class:`SideBySide` drives two filters with :class:`~ekfslam_edu.filter.slam.EKFSLAM`'s public face over the
same events (:mod:`ekfslam_edu.runs.events`) one step at a time and stops at the first step where their
states part (:class:`Parting`: the step, what it did, both states before and after). A step is one
``predict``, one ``update`` of a mapped marker (eq. 14-15) or one augmentation by a new marker (eq. 17-20).
:mod:`ekfslam_edu.course.capstone_diagnosis` turns a parting into the function and the piece where it happened.

The streams: :func:`seeded_events` (the check's short drive: headings and one bearing innovation across ±π,
a marker first seen while others are mapped, a step that does not move), :func:`room_stream` and
:func:`mrclam_stream` (the notebook's real runs), each with the noise and start the package's filter gets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ekfslam_edu.datasets import mrclam, room
from ekfslam_edu.filter.build import NOISE_KEYS
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.models import measurement, motion
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.runs import mrclam_run
from ekfslam_edu.runs.events import FRAME, POSE, PREDICT, mrclam_events, room_events

#: the check's stream's noise: slopes and floors all non-zero, so Q depends on r, φ and both floors matter
SEEDED_NOISE = {"k": 0.05, "k_r": 0.03, "k_phi": 0.04, "sigma_r_min": 0.02, "sigma_phi_min": 0.01}
SEEDED_WHEELBASE = 0.3
#: a state differs when |Δ| > ATOL + RTOL · (largest |entry| of the package's mean or covariance)
ATOL, RTOL = 1e-9, 1e-6


@dataclass
class Stream:
    """Events with what a filter needs to start: ``start`` pose, ``wheelbase``, ``noise`` (:data:`NOISE_KEYS`)."""

    name: str
    events: list
    start: np.ndarray
    wheelbase: float
    noise: dict
    truth_t: np.ndarray | None = None          # the true path (for the figure), when there is one
    truth: np.ndarray | None = None
    markers: dict | None = None                # the true map


@dataclass
class Parting:
    """The first step where the two filters part (``kind``: ``"predict"``, ``"update"`` or ``"augment"``)."""

    step: int                  # the filter step, counted from 1 (predictions and observations)
    event: int                 # the index of its event in the stream
    t: float                   # the time of the last frame or pose event before it
    kind: str                  # "predict", "update", "augment" (or "somewhere": see SideBySide.run)
    args: tuple                # (ds_l, ds_r) or (marker_id, r, phi)
    before: tuple              # (mean, cov, ids) of the learner's filter before the step (= the package's)
    mine: tuple                # (mean, cov, ids) after it
    package: tuple
    noise: dict
    wheelbase: float
    first_seen: dict = field(default_factory=dict)     # marker id -> step at which the package mapped it


def state(slam) -> tuple:
    """``(mean, cov, landmark ids)`` of a filter (its ``mean``, ``cov`` and ``landmark_ids``)."""
    return np.asarray(slam.mean, dtype=float), np.asarray(slam.cov, dtype=float), list(slam.landmark_ids)


def gap(mine: tuple, package: tuple) -> float:
    """How far the learner's state ``mine`` is from the package's, in tolerances (> 1: they part).

    ``inf`` when the sizes, the landmark order or the finiteness differ; else the larger of
    ``max |Δmean| / (ATOL + RTOL max(1, max |mean|))`` and ``max |ΔΣ| / (ATOL + RTOL max |Σ|)`` — or, when both
    differences are below ``ATOL`` (the usual case, and quicker), the bound ``max(|Δmean|, |ΔΣ|) / ATOL`` ≤ 1.
    """
    m, P, ids = mine
    pm, pP, pids = package
    if m.shape != pm.shape or P.shape != pP.shape or ids != pids:
        return np.inf
    dm, dP = float(np.abs(m - pm).max()), float(np.abs(P - pP).max())
    if dm <= ATOL and dP <= ATOL:
        return max(dm, dP) / ATOL
    if dm != dm or dP != dP:                              # NaN in the learner's state: they part
        return np.inf
    return max(dm / (ATOL + RTOL * max(1.0, float(np.abs(pm).max()))), dP / (ATOL + RTOL * float(np.abs(pP).max())))


class SideBySide:
    """Drive ``mine`` and ``package`` over a :class:`Stream`'s events (see the module docstring).

    ``call(method, *args, name=…)`` calls the learner's methods (the check passes
    :func:`ekfslam_edu.exercises.call`, which names the learner's line when one crashes). After
    :meth:`run`: ``parting`` (``None`` when they never part), ``steps``, ``pose_t``, ``mine_poses``,
    ``package_poses`` (at each pose event until the parting), ``largest_gap`` (:func:`gap` over the steps
    taken) and :attr:`at`, ``(step, t, kind, args)`` of the step being taken (:func:`describe_step`).
    """

    def __init__(self, mine, package, stream: Stream, call=None):
        self.mine, self.package, self.stream = mine, package, stream
        self._call = call or (lambda f, *a, name="": f(*a))
        self.parting: Parting | None = None
        self.steps, self.at, self.largest_gap = 0, "", 0.0
        self.pose_t, self.mine_poses, self.package_poses = [], [], []

    def run(self, every_step: bool = True) -> Parting | None:
        """Drive both filters; the first :class:`Parting`, or ``None``. ``every_step=False`` compares only the
        poses at pose events and the whole state at the end (quicker); then a parting found has
        ``kind == "somewhere"`` — run again with ``every_step=True`` on fresh filters to locate it."""
        mine, package, t = self.mine, self.package, 0.0
        before = state(mine)
        first_seen: dict[int, int] = {}
        for k, ev in enumerate(self.stream.events):
            if ev[0] == POSE:
                t = ev[1]
                self.pose_t.append(t)
                a, b = np.asarray(mine.pose, dtype=float), package.pose
                self.mine_poses.append(a)
                self.package_poses.append(b)
                if not every_step and not np.abs(a - b).max() <= ATOL + RTOL * max(1.0, float(np.abs(b).max())):
                    return self._somewhere(k, t)
                continue
            if ev[0] == PREDICT:
                steps = [("predict", (ev[1], ev[2]))]
            elif ev[0] == FRAME:
                t = ev[3]
                steps = [("observe", (int(o[0]), float(o[1]), float(o[2]))) for o in ev[1]]
            else:
                raise ValueError(f"events: unknown event kind {ev[0]!r}")
            for kind, args in steps:
                if kind == "observe":
                    kind = "update" if args[0] in first_seen else "augment"
                self.steps += 1
                self.at = (self.steps, t, kind, args)
                if kind == "predict":
                    self._call(mine.predict, *args, name=f"{type(mine).__name__}.predict")
                    package.predict(*args)
                else:
                    self._call(mine.update, *args, name=f"{type(mine).__name__}.update")
                    package.update(*args)
                    first_seen.setdefault(args[0], self.steps)
                if not every_step:
                    continue
                after, expected = state(mine), state(package)
                g = gap(after, expected)
                self.largest_gap = max(self.largest_gap, g)
                if g > 1.0:
                    self.parting = Parting(self.steps, k, t, kind, args, before, after, expected,
                                           dict(self.stream.noise), self.stream.wheelbase, dict(first_seen))
                    return self.parting
                before = after
        if not every_step:
            g = gap(state(mine), state(package))
            self.largest_gap = max(self.largest_gap, g)
            if g > 1.0:
                return self._somewhere(len(self.stream.events) - 1, t)
        return None

    def _somewhere(self, k: int, t: float) -> Parting:
        self.parting = Parting(self.steps, k, t, "somewhere", (), (), state(self.mine), state(self.package),
                               dict(self.stream.noise), self.stream.wheelbase)
        return self.parting

    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pose_t, mine_poses, package_poses)`` as arrays ((N,), (N, 3), (N, 3))."""
        return (np.asarray(self.pose_t, dtype=float), np.asarray(self.mine_poses, dtype=float).reshape(-1, 3),
                np.asarray(self.package_poses, dtype=float).reshape(-1, 3))


def describe_step(step: int, t: float, kind: str, args: tuple) -> str:
    """``"step 12 (t = 0.40 s), predict(ds_l=…, ds_r=…)"``, or ``update(id, r=…, φ=…)`` of a mapped or new marker."""
    if kind == "predict":
        what = f"predict(ds_l={args[0]:.4g}, ds_r={args[1]:.4g})"
    else:
        what = (f"update({args[0]}, r={args[1]:.3f}, φ={args[2]:.3f}), marker {args[0]} "
                + ("already mapped" if kind == "update" else "new"))
    return f"step {step} (t = {t:.2f} s), {what}"


def package_filter(stream: Stream) -> EKFSLAM:
    """The package's standard EKF for ``stream``: no gate, the plain covariance update (Table 10.1)."""
    return EKFSLAM(pose=stream.start, wheelbase=stream.wheelbase, **{k: stream.noise[k] for k in NOISE_KEYS})


def seeded_events(seed: int = 1313) -> Stream:
    """The check's stream: 240 steps on a circle among fourteen markers, seen in every direction up to 2.2 m.

    At least twelve are mapped (a bookkeeping slip from the 7th landmark on shows), the heading crosses ±π,
    markers are first seen while others are mapped, one step does not move, and
    whatever the seed, a marker straight behind the robot is re-observed with the bearing innovation across
    ±π: its bearing is measured just on the other side of ±π from what the package's filter predicts.
    """
    rng = np.random.default_rng(seed)
    b, start = SEEDED_WHEELBASE, np.array([0.0, -1.0, 2.9])
    markers = {4: np.array([1.2, 0.4]), 9: np.array([-0.9, 1.1]), 15: np.array([0.2, 1.6]),
               22: np.array([-1.8, -0.5]), 30: np.array([1.9, -1.3])}
    ring = {47: (1.9, 190), 52: (2.0, 235), 58: (1.8, 280), 63: (2.0, 320), 70: (1.9, 355), 77: (0.6, 60),
            85: (1.7, 140), 93: (1.8, 100)}                    # around the circle's centre: more than twelve mapped
    for mid, (radius, deg) in ring.items():
        markers[mid] = np.array([-0.2, -2.0]) + radius * np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
    ds_l = np.full(240, 0.025) + rng.normal(0, 0.002, 240)
    ds_r = np.full(240, 0.034) + rng.normal(0, 0.002, 240)
    ds_l[57] = ds_r[57] = 0.0                                   # a step that does not move: Σ_u = 0
    truth = motion.dead_reckoning(start, ds_l * 1.02, ds_r * 0.99, b)
    markers[41] = truth[36, :2] - 1.0 * np.array([np.cos(truth[36, 2]), np.sin(truth[36, 2])])   # straight behind
    events, sig = [], np.array([0.01, 0.006])
    slam = EKFSLAM(pose=start, wheelbase=b, **SEEDED_NOISE)              # to place the bearing across ±π
    for i in range(truth.shape[0]):
        if i > 0:
            events.append((PREDICT, float(ds_l[i - 1]), float(ds_r[i - 1])))
            slam.predict(*events[-1][1:])
        if i % 4 == 0:
            obs = []
            for mid, m in markers.items():
                z, _ = measurement.observe(truth[i], m)
                if z[0] < 2.2 and (mid != 41 or i in (24, 36)):
                    phi = wrap_angle(z[1] + sig[1] * rng.standard_normal())
                    if mid == 41 and i == 36:                   # true bearing π: measured across ±π from φ̂
                        phi_hat = measurement.observe(slam.pose, slam.landmarks[41])[0][1]
                        phi = -np.pi + 0.004 if phi_hat > 0 else np.pi - 0.004
                    obs.append((mid, float(z[0] + sig[0] * rng.standard_normal()), float(phi)))
                    slam.update(*obs[-1])
            events.append((FRAME, obs, [o[0] for o in obs], 0.04 * i))
        events.append((POSE, 0.04 * i))
    return Stream("the seeded circle", events, start, b, dict(SEEDED_NOISE), 0.04 * np.arange(truth.shape[0]), truth,
                  markers)


def room_stream(run=None) -> Stream:
    """The bundled room run's observations as a :class:`Stream` (the run's own noise, started at the truth)."""
    run = room.load_run() if run is None else run
    return Stream("the room run's observations", list(room_events(run)), np.asarray(run.truth_poses[0], dtype=float),
                  float(run.wheelbase), {k: float(run.noise[k]) for k in NOISE_KEYS},
                  np.asarray(run.encoder_t, dtype=float), np.asarray(run.truth_poses, dtype=float), dict(run.markers))


def mrclam_stream(robot: int = 2, start: float = 240.0, seconds: float = 120.0, every: int = 2, folder=None) -> Stream:
    """``seconds`` of an MR.CLAM robot from ``start`` s into its span (calibrated with ``noise.json``), every
    ``every``-th measurement kept; the filter starts at the Vicon pose there."""
    config = mrclam_run.load_config()
    raw = mrclam.load_robot(folder, robot)
    cal = mrclam_run.calibrate(raw, config)
    t0 = cal.span[0] + float(start)
    st = cal.events(t0, t0 + float(seconds)).subsample(every)
    t = np.asarray(st.t, dtype=float)
    return Stream(f"MR.CLAM robot {robot}, {t[0] - cal.span[0]:.0f}–{t[-1] - cal.span[0]:.0f} s", list(mrclam_events(st)), raw.truth_at(t[0]),
                  float(raw.wheelbase), {**config.wheel_slip.to_mapping(), **config.spec.sensor.to_mapping()}, t, raw.truth_at(t),
                  dict(raw.landmarks))


def package_run(stream: Stream) -> SideBySide:
    """The package's filter alone over ``stream`` (for the figure while the learner's is not written yet)."""
    sb = SideBySide(None, package_filter(stream), stream)
    for ev in stream.events:
        if ev[0] == PREDICT:
            sb.package.predict(ev[1], ev[2])
        elif ev[0] == FRAME:
            for o in ev[1]:
                sb.package.update(o[0], o[1], o[2])
        else:
            sb.pose_t.append(ev[1])
            sb.package_poses.append(sb.package.pose)
    return sb


def plot_side_by_side(axes, sb: SideBySide, stream: Stream) -> list:
    """Three panels on ``axes``: the package's map and path, the learner's (if any), and their distance over time.

    Returns the map panels' legend handles (for one legend under the figure)."""
    t, mine, pkg = sb.poses()
    every = max(1, t.size // 1500)                        # ≤ 1500 points a line: the figure draws quickly
    truth = None if stream.truth is None else stream.truth[::max(1, stream.truth.shape[0] // 1500)]
    for ax, slam, poses, who in ((axes[0], sb.package, pkg, "the package's EKFSLAM"), (axes[1], sb.mine, mine, "your MyEKFSLAM")):
        if truth is not None:
            ax.plot(truth[:, 0], truth[:, 1], color="0.6", lw=1, label="truth")
        if stream.markers:
            xy = np.array(list(stream.markers.values()))
            ax.plot(xy[:, 0], xy[:, 1], "k+", ms=7, label="true markers")
        if slam is None:
            ax.text(0.5, 0.5, "not solved yet", transform=ax.transAxes, ha="center", va="center")
        else:
            ax.plot(poses[::every, 0], poses[::every, 1], color="C0" if slam is sb.package else "C1", lw=1.2,
                    label="estimated path")
            lm = np.array(list(slam.landmarks.values())).reshape(-1, 2)
            ax.plot(lm[:, 0], lm[:, 1], "o", mfc="none", color="C3", ms=6, label="estimated map")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{who}", fontsize=9)
        ax.tick_params(labelsize=7)
    handles = axes[0].get_legend_handles_labels()[0]
    ax = axes[2]
    if sb.mine is not None:
        d = np.hypot(*(mine[:, :2] - pkg[:, :2]).T)
        d = d[: d.size // every * every].reshape(-1, every).max(axis=1)           # the largest in each stretch
        ax.semilogy(t[: d.size * every: every] - t[0], np.maximum(d, 1e-17), color="C1", lw=0.8,
                    label="|your position − the package's|")
        ax.axhline(ATOL + RTOL * max(1.0, float(np.abs(pkg).max())), color="C3", ls="--", lw=1, label="the check's tolerance")
        ax.set_ylim(1e-17, 1e-3)
        ax.legend(fontsize=7, loc="upper right")
    ax.set_xlabel("time [s]", fontsize=8)
    ax.set_ylabel("distance [m]", fontsize=8)
    ax.set_title("your path against the package's", fontsize=9)
    ax.tick_params(labelsize=7)
    return handles
