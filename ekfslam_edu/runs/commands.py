"""The ``run`` command: one parser for every data source, one report.

``python -m ekfslam_edu run [PATH] [--observations] [--gate P] [--association {known,nn,jcbb}] [--alpha A]
[--ambiguity-ratio R|off] [--tentative] [--quality-window N] [--min-observations N] [--robot N] [--noise JSON]
[--untuned] [--estimator {ekf,batch,isam2}] [--out DIR] [--json PATH] [--export DIR [--force]] [--no-progress]`` — without
ids, the summary also gives the same rule's precision and recall given the true pose and map (the sensor's limit).
``--estimator batch|isam2`` re-solves the filter's run as a factor graph (GTSAM, :mod:`ekfslam_edu.smoothing`):
the same summary, ``--json`` keys and ``--export`` files, NIS ``null`` (a smoother has no innovation).

``PATH`` is a recorded room run (default the bundled ``data/room``) or an MR.CLAM dataset folder; the
MR.CLAM options are refused on a room run and ``--observations`` on an MR.CLAM folder. The filter is
the one the evidence chose (docs/honest_ekf_slam.md): on a room run :data:`~ekfslam_edu.runs.pipeline.ROOM_FILTER`,
on MR.CLAM the noise file's (without ids, with the residual ``k``). Every argument is
checked before any work; the figure, the ``--json`` file and the ``--export`` folder
(:mod:`~ekfslam_edu.runs.export`) are written atomically, only after the run succeeded; every failure is one ``error: <file or argument>: <what>`` line (:mod:`ekfslam_edu.util.cli`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from collections.abc import Sequence

from ekfslam_edu.association import rules as assoc
from ekfslam_edu.datasets import mrclam
from ekfslam_edu.datasets.room import load_run
from ekfslam_edu.runs import export, mrclam_run, report
from ekfslam_edu.runs.events import mrclam_events, room_events
from ekfslam_edu.runs.pipeline import ROOM_FILTER, run_slam
from ekfslam_edu.smoothing import estimators, graph
from ekfslam_edu.util import atomic
from ekfslam_edu.util.cli import Parser, open_probability, positive_float, positive_int, run_command


def ratio_or_off(text: str) -> float | str:
    """argparse type: ``off`` (the ambiguity test off) or a likelihood ratio ≥ 1."""
    if text.strip().lower() == "off":
        return "off"
    v = positive_float(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1 or 'off', got {text}")
    return v


def parser() -> Parser:
    p = Parser(prog="python -m ekfslam_edu run",
               description="EKF-SLAM on a recorded room run (frames → ArUco → filter) or an MR.CLAM robot; "
                           "prints a summary against the truth and saves a figure.")
    p.add_argument("path", nargs="?", default=None,
                   help="room run directory (default: the bundled data/room) or MR.CLAM dataset folder")
    p.add_argument("--observations", action="store_true",
                   help="room: use the precomputed observations.csv instead of running the vision front end")
    p.add_argument("--out", default="artifacts", help="directory for the figure (default ./artifacts)")
    p.add_argument("--json", default=None, metavar="PATH",
                   help="also write the summary as JSON to PATH (keys: see data/README.md)")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="also write the estimate to DIR: trajectory.tum (TUM, for evo), trajectory_cov.csv, "
                        "map.csv, map_cov.npy (see data/README.md); a non-empty DIR needs --force")
    p.add_argument("--force", action="store_true",
                   help="with --export: replace a DIR that run --export wrote (never other files)")
    p.add_argument("--gate", type=open_probability, default=None, metavar="P",
                   help="reject re-observations beyond the χ²(2) quantile P, 0 < P < 1 (e.g. 0.999); "
                        "default: none on a room run, the noise file's on MR.CLAM")
    p.add_argument("--association", choices=assoc.CHOICES, default="known",
                   help="data association: known (the ids as given, default), nn (nearest neighbour, "
                        "Table 10.2) or jcbb (joint compatibility); nn and jcbb ignore the ids and use --gate "
                        "(default 0.99) as their χ²(2) gate")
    p.add_argument("--alpha", type=float, default=None, metavar="A",
                   help="nn/jcbb: new-landmark threshold α ≥ 0 on the Mahalanobis distance (default 27.6)")
    p.add_argument("--ambiguity-ratio", type=ratio_or_off, default=None, metavar="R",
                   help="nn/jcbb: refuse a pairing when another landmark is compatible and less than R times "
                        "less likely (R ≥ 1; 'off' turns the test off; default: the rule's own)")
    p.add_argument("--tentative", action="store_true",
                   help="nn/jcbb: a new landmark waits on a tentative list until it is seen again")
    p.add_argument("--quality-window", type=positive_int, default=None, metavar="N",
                   help="nn/jcbb: frames within which a new landmark must be re-observed (default 20)")
    p.add_argument("--min-observations", type=positive_int, default=None, metavar="N",
                   help="nn/jcbb: observations a new landmark needs within the window to stay (default 3)")
    p.add_argument("--robot", type=positive_int, default=None, help="MR.CLAM: robot number (default 1)")
    p.add_argument("--noise", default=None, metavar="JSON",
                   help="MR.CLAM: noise file from fit-noise (default data/mrclam6/noise.json)")
    p.add_argument("--untuned", action="store_true",
                   help="MR.CLAM: the untuned reference noise k 0.5, σ_r 0.15 m, σ_φ 0.05 rad, no gate")
    p.add_argument("--estimator", choices=estimators.ESTIMATORS, default="ekf",
                   help="ekf (the filter, default), batch (the same data as a factor graph, Levenberg-Marquardt) "
                        "or isam2 (incremental); batch and isam2 need gtsam and known ids")
    p.add_argument("--no-progress", action="store_true")
    return p


def cli(argv: Sequence[str] | None = None) -> int:
    """``python -m ekfslam_edu run``: every failure is one ``error: ...`` line and exit status 2."""
    return run_command(main, argv)


def main(argv: Sequence[str] | None) -> int:
    a = parser().parse_args(argv)
    # the associator first: thresholds out of range fail before anything runs
    if a.association == "known":
        given = [n for n, v in (("--ambiguity-ratio", a.ambiguity_ratio is not None),
                                ("--tentative", a.tentative), ("--quality-window", a.quality_window),
                                ("--min-observations", a.min_observations)) if v]
        if given:
            raise ValueError(f"{given[0]}: applies to nn and jcbb, not to known ids")
    try:
        association = assoc.make_association(a.association, alpha=a.alpha,
                                             gate_probability=None if a.association == "known" else a.gate,
                                             window=a.quality_window, min_observations=a.min_observations,
                                             ambiguity_ratio={None: "default", "off": None}.get(a.ambiguity_ratio, a.ambiguity_ratio),
                                             tentative=a.tentative)
    except ValueError as exc:
        raise ValueError(f"--association {a.association}: {exc}") from None
    if a.estimator != "ekf":
        if a.association != "known":
            raise ValueError(f"--estimator {a.estimator}: needs known ids (--association known)")
        try:
            graph.require_gtsam(f"--estimator {a.estimator}")
        except ImportError as exc:
            raise ValueError(str(exc)) from None
    is_mrclam = a.path is not None and Path(a.path).is_dir() and mrclam.detect_layout(a.path) == "mrclam"
    given = [name for name, v in (("--robot", a.robot), ("--noise", a.noise), ("--untuned", a.untuned or None))
             if v is not None]
    if not is_mrclam and given:
        raise ValueError(f"{given[0]}: only for an MR.CLAM folder; {a.path or 'the bundled data/room'} is a room run")
    if is_mrclam and a.observations:
        raise ValueError(f"--observations: only for a room run; {a.path} is an MR.CLAM folder")
    out = atomic.writable_dir(a.out, "--out")
    json_path = None if a.json is None else atomic.writable_file(a.json, "--json")
    if a.force and a.export is None:
        raise ValueError("--force: applies to --export only")
    export_dir = None if a.export is None else export.check_export_dir(a.export, a.force)
    if is_mrclam:
        robot = mrclam.load_robot(a.path, a.robot or 1)
        config = mrclam_run.UNTUNED if a.untuned else mrclam_run.load_config(
            a.noise, without_ids=a.association != "known")
        if a.gate is not None:                        # --gate P overrides the noise file's gate
            config = config.with_gate(float(a.gate))
        result = mrclam_run.run_mrclam(robot, config, progress=not a.no_progress, association=association)
        figure = out / f"run_{robot.folder.name}_robot{robot.robot}.png"
    else:
        run = load_run(a.path)
        if a.observations and len(run.observations) == 0:
            raise ValueError(f"{run.path / 'observations.csv'}: holds no observations (run without "
                             "--observations to detect them in the frames)")
        # known ids: --gate is the filter's own gate; nn/jcbb gate inside the associator
        kw = dict(ROOM_FILTER)
        if a.gate is not None and a.association == "known":
            kw["gate_probability"] = a.gate
        result = run_slam(run, use_frames=not a.observations, progress=not a.no_progress, filter_kwargs=kw,
                          association=association)
        figure = out / f"run_{run.name}.png"
    if a.estimator != "ekf":                          # the same data, re-solved as a factor graph
        events = mrclam_events(result.stream) if is_mrclam else room_events(run)
        result = estimators.as_run_result(result, estimators.smooth(result, events, a.estimator))
        figure = figure.with_name(f"{figure.stem}_{a.estimator}.png")
    return report.write_outputs(result, report.summarize(result), figure, json_path, export_dir, a.force)
