"""Is the filter consistent? NEES and NIS over Monte Carlo runs of a pure-model simulation.

The world (:mod:`ekfslam_edu.evaluation.model_world`) uses *exactly* the models the filter assumes, so a
correct filter must pass the χ² tests (Bar-Shalom et al., ch. 5.4), and a filter that fails them is wrong —
or is meeting a genuine limit of the EKF, such as the long-run heading overconfidence of EKF-SLAM
(Bailey et al. 2006; Huang, Mourikis & Roumeliotis 2008). The statistics:

- **Pose NEES** ``ε_t = e_tᵀ P_t⁻¹ e_t`` (3 dof) after step ``t``'s update, averaged over the ``R`` runs;
  ``R·ε̄_t ~ χ²(3R)``, bounds :func:`ekfslam_edu.evaluation.metrics.chi2_bounds` ``(3, R)``.
- **NIS** of every re-observation (2 dof). The updates within a step are sequential, so the ``M_t`` NIS of
  step ``t`` pooled over the runs sum to ``χ²(2 M_t)``: their mean ``ν̄_t`` (expected 2) has the bounds
  ``chi2_bounds(2, M_t)``.
- **Horizon** (:func:`ekfslam_edu.evaluation.metrics.horizon`): the first step at which fewer than 90 % of
  the last 100 steps lie inside the band; ``None`` if that never happens.

How often a correct filter passes by chance (the averaged NEES is strongly correlated in time) is
measured in ``docs/consistency_monte_carlo.md``. Run it:
``python -m ekfslam_edu consistency --runs 50 --steps 300 --seed 0``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field, replace

import numpy as np
from tqdm.auto import tqdm

from ekfslam_edu.evaluation import metrics
from ekfslam_edu.evaluation.model_world import HARD_CONFIG, World, WorldConfig, simulate_world
from ekfslam_edu.filter.build import make_filter
from ekfslam_edu.filter.linearisation import BY_NAME
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.filter.spec import SPEC_KEYS, FilterSpec
from ekfslam_edu.models.motion import odometry_step_batch
from ekfslam_edu.util.cli import Parser, nonnegative_float, open_probability, positive_float, positive_int

__all__ = ["FilterRun", "MonteCarloResult", "run_filter", "monte_carlo", "cli"]


# ---------------------------------------------------------------------------------- the filter
@dataclass
class FilterRun:
    """One Monte Carlo run of the filter: estimates after each step (index 0 is the start); not the run
    loop's :class:`ekfslam_edu.runs.result.RunResult`."""

    poses: np.ndarray                # (T+1, 3)
    pose_covs: np.ndarray            # (T+1, 3, 3)
    nis_step: np.ndarray             # (K,) step (1…T) of each re-observation
    nis: np.ndarray                  # (K,) its NIS
    slam: EKFSLAM                    # the filter at the end (map, full covariance)


def run_filter(world: World, run: int = 0, filter_kwargs: dict | None = None) -> FilterRun:
    """Run :class:`EKFSLAM` on run ``run`` of ``world``.

    The filter gets the world's measured controls and observations and, unless ``filter_kwargs``
    overrides them, the world's own noise constants (:meth:`WorldConfig.filter_params`);
    ``filter_kwargs['filter']`` names a linearisation (a key of :data:`ekfslam_edu.filter.linearisation.BY_NAME`);
    the spec's keys build a :class:`~ekfslam_edu.filter.spec.FilterSpec`, the others are the filter's options.
    """
    params = world.config.filter_params()
    params.update(filter_kwargs or {})
    wheelbase = params.pop("wheelbase")
    spec = FilterSpec.from_mapping({k: params.pop(k) for k in list(params) if k in SPEC_KEYS}, "filter_kwargs")
    slam = make_filter(spec, world.pose0, wheelbase, pose_cov=world.P0, **params)
    T = world.n_steps
    poses = np.empty((T + 1, 3))
    covs = np.empty((T + 1, 3, 3))
    poses[0], covs[0] = slam.pose, slam.pose_cov
    nis_step, nis_val = [], []
    seen, z = world.seen[run], world.z[run]
    for t in range(T):
        slam.predict(world.controls[t, 0], world.controls[t, 1])
        for i in np.flatnonzero(seen[t]):
            res = slam.update(int(i), z[t, i, 0], z[t, i, 1])
            if res.nis is not None:
                nis_step.append(t + 1)
                nis_val.append(res.nis)
        poses[t + 1] = slam.pose
        covs[t + 1] = slam.pose_cov
    return FilterRun(poses, covs, np.asarray(nis_step, dtype=int), np.asarray(nis_val, dtype=float), slam)


# ---------------------------------------------------------------------------------- Monte Carlo
@dataclass
class MonteCarloResult:
    """Per-step consistency statistics of ``n_runs`` runs (steps ``1 … n_steps``).

    ``nees`` is the run-averaged pose NEES (3 dof) with the constant bounds ``nees_bounds``;
    ``nis`` the mean NIS per re-observation of that step over all runs (2 dof, expected 2; NaN if none)
    with per-step bounds ``nis_lower/nis_upper`` from ``nis_count`` observations.
    ``nees_runs`` holds every run's NEES, ``pos_err``/``dr_pos_err`` the per-step RMS position error over
    runs of the filter and of dead reckoning; ``rmse``/``dr_rmse`` the per-run trajectory RMSE.
    """

    config: WorldConfig
    filter_kwargs: dict
    seed: int
    n_runs: int
    confidence: float
    window: int
    min_fraction: float
    steps: np.ndarray
    nees: np.ndarray
    nees_bounds: tuple[float, float]
    nees_inside: np.ndarray
    nees_fraction: float
    nees_horizon: int | None
    nis: np.ndarray
    nis_count: np.ndarray
    nis_lower: np.ndarray
    nis_upper: np.ndarray
    nis_inside: np.ndarray            # float: 1 inside, 0 outside, NaN where no re-observation
    nis_fraction: float
    nis_horizon: int | None
    nees_runs: np.ndarray = field(repr=False)
    pos_err: np.ndarray = field(repr=False)
    dr_pos_err: np.ndarray = field(repr=False)
    heading_err: np.ndarray = field(repr=False)
    heading_std: np.ndarray = field(repr=False)
    rmse: np.ndarray = field(repr=False)
    dr_rmse: np.ndarray = field(repr=False)
    seconds: float = 0.0

    @property
    def horizon(self) -> int | None:
        """The first step at which either test stops holding (``None``: both hold throughout)."""
        hs = [h for h in (self.nees_horizon, self.nis_horizon) if h is not None]
        return min(hs) if hs else None

    @property
    def passed(self) -> bool:
        """The acceptance criterion: both averaged statistics inside their band on ≥ ``min_fraction`` of steps."""
        return self.nees_fraction >= self.min_fraction and self.nis_fraction >= self.min_fraction

    def summary(self) -> str:
        lo, hi = self.nees_bounds
        cfg = self.config
        h = lambda v: "none (holds throughout)" if v is None else f"step {v}"
        fk = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.filter_kwargs.items())
        lines = [
            f"{self.n_runs} runs x {cfg.n_steps} steps, seed {self.seed}, {cfg.n_landmarks} landmarks, "
            f"{cfg.loops:.1f} loops" + (f"; filter overrides: {fk}" if fk else ""),
            f"pose NEES (3 dof): mean {np.mean(self.nees):.2f}, {100 * self.confidence:.0f}% band "
            f"[{lo:.2f}, {hi:.2f}], inside on {100 * self.nees_fraction:.1f}% of steps",
            f"NIS (2 dof per observation, {int(self.nis_count.sum())} re-observations): mean "
            f"{np.nanmean(self.nis):.2f}, inside its per-step band on {100 * self.nis_fraction:.1f}% of steps",
            f"horizon ({100 * self.min_fraction:.0f}% of a {self.window}-step window inside): "
            f"NEES {h(self.nees_horizon)}; NIS {h(self.nis_horizon)}",
            f"position RMSE: EKF-SLAM {np.mean(self.rmse):.3f} m, dead reckoning {np.mean(self.dr_rmse):.3f} m "
            f"(mean over runs)",
            "consistent (both >= {:.0f}%): {}".format(100 * self.min_fraction, "yes" if self.passed else "NO"),
        ]
        return "\n".join(lines)


def _nis_bounds(counts: np.ndarray, confidence: float):
    lower = np.full(counts.shape, np.nan)
    upper = np.full(counts.shape, np.nan)
    cache: dict[int, tuple[float, float]] = {}
    for t, m in enumerate(counts):
        if m > 0:
            if m not in cache:
                cache[m] = metrics.chi2_bounds(2, int(m), confidence)
            lower[t], upper[t] = cache[m]
    return lower, upper


def monte_carlo(n_runs: int = 50, n_steps: int = 300, seed: int = 0, n_landmarks: int | None = None,
                filter_kwargs: dict | None = None, *, confidence: float = 0.95, window: int = 100,
                min_fraction: float = 0.9, config: WorldConfig | None = None, progress: bool = False,
                **world_overrides) -> MonteCarloResult:
    """Run the filter on ``n_runs`` seeded realisations of the world and test NEES and NIS.

    ``world_overrides`` change :class:`WorldConfig` fields (``k``, ``wheelbase``, ``max_range``, …);
    ``filter_kwargs`` change the *filter's* :class:`EKFSLAM` arguments only (a mismatched filter), e.g.
    ``{'k': 0.3 * 0.02}`` (overconfident odometry) or ``{'sigma_r_min': 0, 'sigma_phi_min': 0}`` (eq. 10
    without floors). ``progress`` shows a bar over the runs (a widget in a notebook).
    """
    start = time.perf_counter()
    world = simulate_world(seed, n_steps, n_landmarks, n_runs, config, **world_overrides)
    cfg, T, R = world.config, world.n_steps, world.n_runs
    filter_kwargs = dict(filter_kwargs or {})

    poses = np.empty((R, T + 1, 3))
    covs = np.empty((R, T + 1, 3, 3))
    nis_sum = np.zeros(T + 1)
    nis_count = np.zeros(T + 1, dtype=int)
    for j in tqdm(range(R), desc="monte carlo runs", unit="run", disable=not progress, leave=False):
        res = run_filter(world, j, filter_kwargs)
        poses[j], covs[j] = res.poses, res.pose_covs
        np.add.at(nis_sum, res.nis_step, res.nis)
        np.add.at(nis_count, res.nis_step, 1)

    truth = world.true_poses
    nees_runs = metrics.pose_nees(poses[:, 1:], covs[:, 1:], truth[:, 1:])          # (R, T)
    nees = nees_runs.mean(axis=0)
    lo, hi = metrics.chi2_bounds(3, R, confidence)
    nees_inside = (nees >= lo) & (nees <= hi)

    count = nis_count[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        nis = np.where(count > 0, nis_sum[1:] / np.maximum(count, 1), np.nan)
    nis_lo, nis_hi = _nis_bounds(count, confidence)
    nis_inside = np.where(count > 0, ((nis >= nis_lo) & (nis <= nis_hi)).astype(float), np.nan)
    steps = np.arange(1, T + 1)

    err = metrics.pose_error(poses, truth)
    dr = np.empty((T + 1, 3))
    dr[0] = world.pose0
    for t in range(T):
        dr[t + 1] = odometry_step_batch(dr[t], world.controls[t, 0], world.controls[t, 1], cfg.wheelbase)
    dr_err = metrics.pose_error(np.broadcast_to(dr, truth.shape), truth)
    pos2 = np.sum(err[:, 1:, :2] ** 2, axis=-1)
    dr_pos2 = np.sum(dr_err[:, 1:, :2] ** 2, axis=-1)

    return MonteCarloResult(
        config=cfg, filter_kwargs=filter_kwargs, seed=int(seed), n_runs=R, confidence=confidence,
        window=window, min_fraction=min_fraction, steps=steps,
        nees=nees, nees_bounds=(lo, hi), nees_inside=nees_inside,
        nees_fraction=float(np.mean(nees_inside)),
        nees_horizon=metrics.horizon(nees_inside, window, min_fraction, steps),
        nis=nis, nis_count=count, nis_lower=nis_lo, nis_upper=nis_hi, nis_inside=nis_inside,
        nis_fraction=float(np.nanmean(nis_inside)) if np.any(count > 0) else float("nan"),
        nis_horizon=metrics.horizon(nis_inside, window, min_fraction, steps),
        nees_runs=nees_runs,
        pos_err=np.sqrt(pos2.mean(axis=0)), dr_pos_err=np.sqrt(dr_pos2.mean(axis=0)),
        heading_err=np.sqrt(np.mean(err[:, 1:, 2] ** 2, axis=0)),
        heading_std=np.sqrt(covs[:, 1:, 2, 2].mean(axis=0)),
        rmse=np.sqrt(pos2.mean(axis=1)), dr_rmse=np.sqrt(dr_pos2.mean(axis=1)),
        seconds=time.perf_counter() - start,
    )


# ---------------------------------------------------------------------------------- command line
def _parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="python -m ekfslam_edu consistency",
        description="NEES/NIS of EKFSLAM over Monte Carlo runs of the pure-model simulation, with "
                    "chi-square bounds and the horizon where consistency stops holding.")
    p.add_argument("--runs", type=positive_int, default=50, help="Monte Carlo runs (default 50)")
    d, hard = WorldConfig(), replace(WorldConfig(), **HARD_CONFIG)
    p.add_argument("--steps", type=positive_int, default=None,
                   help=f"steps per run (default {d.n_steps}; {hard.n_steps} with --hard)")
    p.add_argument("--seed", type=int, default=0, help="seed of the world and the noise (default 0)")
    p.add_argument("--landmarks", type=positive_int, default=None,
                   help=f"number of landmarks (default {d.n_landmarks}; {hard.n_landmarks} with --hard)")
    p.add_argument("--k", type=nonnegative_float, default=None,
                   help=f"odometry error growth of the world (default {d.k:g}; {hard.k:g} with --hard)")
    p.add_argument("--hard", action="store_true",
                   help="the long, hard world where EKF-SLAM's heading overconfidence shows (Bailey et al. 2006)")
    p.add_argument("--filter-k-scale", type=positive_float, default=1.0,
                   help="scale the filter's k against the world's (< 1: overconfident odometry)")
    p.add_argument("--no-floors", action="store_true",
                   help="filter uses eq. 10 with floors 0 (the world keeps its floors)")
    p.add_argument("--filter", choices=sorted(BY_NAME), default="ekf",
                   help="the filter variant: ekf (default), invariant (right-invariant EKF), fej (first-estimate Jacobians)")
    p.add_argument("--window", type=positive_int, default=100, help="sliding window of the horizon (default 100 steps)")
    p.add_argument("--confidence", type=open_probability, default=0.95, help="two-sided band probability (default 0.95)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return p


def cli(argv=None) -> int:
    """``python -m ekfslam_edu consistency [--runs 50 --steps 300 --seed 0 …]``; returns 0 if consistent, 1 if not."""
    args = _parser().parse_args(argv)
    overrides = dict(HARD_CONFIG) if args.hard else {}
    if args.steps is not None:
        overrides["n_steps"] = args.steps
    if args.landmarks is not None:
        overrides["n_landmarks"] = args.landmarks
    if args.k is not None:
        overrides["k"] = args.k
    cfg = replace(WorldConfig(), **overrides)
    fk = {}
    if args.filter_k_scale != 1.0:
        fk["k"] = cfg.k * args.filter_k_scale
    if args.no_floors:
        fk.update(sigma_r_min=0.0, sigma_phi_min=0.0)
    if args.filter != "ekf":
        fk["filter"] = args.filter
    res = monte_carlo(args.runs, cfg.n_steps, args.seed, filter_kwargs=fk, config=cfg,
                      confidence=args.confidence, window=args.window, progress=not args.no_progress)
    print(res.summary())
    print(f"({res.seconds:.1f} s elapsed)")
    cmd = ["python -m ekfslam_edu consistency", f"--runs {args.runs}", f"--steps {cfg.n_steps}",
           f"--seed {args.seed}"]
    if args.hard:
        cmd.insert(1, "--hard")
    if args.landmarks is not None:
        cmd.append(f"--landmarks {args.landmarks}")
    if args.k is not None:
        cmd.append(f"--k {args.k:g}")
    if args.filter_k_scale != 1.0:
        cmd.append(f"--filter-k-scale {args.filter_k_scale:g}")
    if args.no_floors:
        cmd.append("--no-floors")
    if args.filter != "ekf":
        cmd.append(f"--filter {args.filter}")
    print("rerun: " + " ".join(cmd))
    return 0 if res.passed else 1
