"""The report of every run: its summary against the truth, the lines ``run`` prints, the figure and ``--json``.

One report for every source (:class:`~ekfslam_edu.runs.result.RunResult`): the keys are those of
:func:`ekfslam_edu.evaluation.summary.summarize_estimate` plus ``source`` and what the source adds in
``result.extra`` (MR.CLAM: ``dataset``, ``robot``, ``noise``, ``dropped``, ``odometry_gaps``, …; listed in
:mod:`ekfslam_edu.runs.mrclam_run`). The "as estimated" numbers compare the map and trajectory with the
truth directly (the filter starts at the true start pose); ``*_aligned_m`` ones first align the map onto
the truth (rigid 2-D, least squares); the honesty-by-component keys (heading, position, the map's shape
with the gauge projected out, landmark pairs: :mod:`ekfslam_edu.evaluation.component_consistency`) judge
each part on its own; ``refused_observations`` counts, by reason, the observations the filter could not use
and the loop dropped. JSON is strict: a number that cannot be computed is ``null``. ``--export`` writes
the estimate itself (:mod:`ekfslam_edu.runs.export`).
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ekfslam_edu.datasets.mrclam import ODOMETRY_GAP
from ekfslam_edu.evaluation import association_eval, plotting
from ekfslam_edu.evaluation.component_consistency import summarize_components
from ekfslam_edu.evaluation.summary import summarize_estimate
from ekfslam_edu.runs import export
from ekfslam_edu.runs.result import RunResult
from ekfslam_edu.util import atomic


def _state_ids(result) -> dict:
    """``{true id: the filter's landmark id}`` for the mapped landmarks that have truth (id-free association:
    each true marker's representative)."""
    slam, log, truth = result.slam, result.association_log, result.true_landmarks
    if log is not None and result.association.name != "known":
        return dict(log.summary(slam, truth)["representatives"])
    return {i: i for i in slam.landmark_ids if i in truth}


def components(result: RunResult) -> dict:
    """The honesty-by-component keys (:func:`~ekfslam_edu.evaluation.component_consistency.summarize_components`)
    of a run: its trusted pose samples, and the mapped landmarks with truth with their joint covariance."""
    slam, ok = result.slam, result.truth_ok
    ids = _state_ids(result)
    order = sorted(ids)
    rows = [j for t in order for j in (slam.index(ids[t]), slam.index(ids[t]) + 1)]
    mean = slam.mean
    return summarize_components(
        poses=result.poses[ok], pose_covs=result.pose_covs[ok], truth=result.truth[ok],
        landmarks=mean[rows].reshape(-1, 2),
        true_landmarks=np.array([result.true_landmarks[t] for t in order], dtype=float).reshape(-1, 2),
        landmark_cov=slam.cov[np.ix_(rows, rows)])


def summarize(result: RunResult) -> dict:
    """Accuracy and consistency of a :class:`~ekfslam_edu.runs.result.RunResult` against its truth."""
    slam, log, truth = result.slam, result.association_log, result.true_landmarks
    lms = slam.landmarks
    covs = {i: slam.landmark_cov(i) for i in lms}
    if log is not None and result.association.name != "known":
        # id-free association names landmarks by itself: compare each true marker's representative
        lms, covs = association_eval.map_by_true_id(log, slam, truth)
    ok = result.truth_ok
    re_obs = [u for _, u in result.updates if not u.new_landmark]
    s = {"source": result.source}
    s.update(result.extra.get("head", {}))
    s.update(summarize_estimate(
        poses=result.poses[ok], pose_covs=result.pose_covs[ok], dead_reckoning=result.dead_reckoning[ok],
        landmarks=lms, landmark_covs=covs, truth=result.truth[ok], true_landmarks=truth,
        nis=[u.nis for u in re_obs if u.accepted and u.nis is not None],
        observations=len(result.updates), rejected=sum(1 for u in re_obs if not u.accepted),
        seconds=result.seconds))
    s.update(components(result))                                       # honesty by component
    s["refused_observations"] = dict(sorted(result.refused.items()))   # dropped mid-run, by reason
    s.update(result.extra.get("tail", {}))
    if log is not None:
        s.update(association_eval.summary_keys(log, slam, truth, result.association.name))
        s.update(result.sensor_scores)
    return s


def _cm(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} cm"


def _num(x, fmt: str, scale: float = 1.0) -> str:
    return "n/a" if x is None else format(scale * x, fmt)


def format_summary(s: dict) -> str:
    """The summary as the lines ``run`` prints; says which numbers are aligned; ``n/a`` where undefined."""
    slam, dr = s["pose_rmse_m"], s["dead_reckoning_rmse_m"]
    ratio = f"   (ratio {slam / dr:.2f})" if slam is not None and dr else ""
    deg = 180.0 / math.pi
    lo, hi = s["nis_bounds_95"]
    lines = [
        f"source:            {s['source']}",
        f"markers mapped:    {s['markers_mapped']} / {s['markers_total']}"
        + (f"  (unknown ids {s['unknown_ids']})" if s["unknown_ids"] else ""),
        f"position RMSE:     SLAM {_cm(slam)} as estimated, {_cm(s['pose_rmse_aligned_m'])} aligned   "
        f"dead reckoning {_cm(dr)}{ratio}",
        f"heading RMSE:      SLAM {_num(s['heading_rmse_rad'], '.2f', deg)} deg   "
        f"dead reckoning {_num(s['dead_reckoning_heading_rmse_rad'], '.2f', deg)} deg",
        f"final position:    SLAM {_cm(s['final_position_error_m'])}   "
        f"dead reckoning {_cm(s['dead_reckoning_final_position_error_m'])}",
        f"landmark RMSE:     {_num(s['landmark_rmse_m'], '.2f', 100)} cm as estimated "
        f"(max {_num(s['landmark_max_error_m'], '.2f', 100)} cm), "
        f"{_num(s['landmark_rmse_aligned_m'], '.2f', 100)} cm aligned",
        f"landmark NEES:     mean {_num(s['landmark_nees_mean'], '.2f')} (2 for a consistent filter), "
        f"{_num(s['landmark_fraction_in_3sigma'], '.0f', 100)}% of the true markers inside their 3σ ellipse "
        "(98.9% expected)",
        f"pose NEES:         mean {_num(s['pose_nees_mean'], '.2f')} (3 for a consistent filter), "
        f"{_num(s['pose_nees_fraction_in_95'], '.1f', 100)}% of the samples inside the 95% chi2(3) bounds",
        f"heading NEES:      mean {_num(s['heading_nees_mean'], '.2f')} (1 for a consistent filter), "
        f"{_num(s['heading_vacuous_fraction'], '.1f', 100)}% of the samples with 3σ_θ ≥ 180° (vacuous)",
        f"position NEES:     mean {_num(s['position_nees_mean'], '.2f')} (2 for a consistent filter)",
        f"map shape:         NEES {_num(s['map_shape_nees_per_dof'], '.2f')} per dof (1 for a consistent map; "
        f"{'n/a' if s['map_shape_dof'] is None else s['map_shape_dof']} dof, the gauge x, y, rotation projected out), "
        f"{_num(s['landmark_pairs_fraction_in_3sigma'], '.0f', 100)}% of the landmark pairs inside their 3σ "
        "(98.9% expected)",
        f"observations:      {s['observations']} ({s['rejected']} rejected by the gate)"
        + "".join(f", {n} refused ({why})" for why, n in s.get("refused_observations", {}).items()),
        f"NIS:               mean {_num(s['nis_mean'], '.2f')} (2 for a consistent filter), "
        f"{_num(s['nis_fraction_in_95'], '.1f', 100)}% inside the 95% chi2(2) bounds [{lo:.3f}, {hi:.2f}]",
        "aligned:           after the least-squares rigid 2-D alignment of the map onto the true markers",
    ]
    if "association" in s:
        lines.append(f"association:       {s['association']}: precision {_num(s['association_precision'], '.2f', 100)}%, "
                     f"recall {_num(s['association_recall'], '.2f', 100)}%, {s['spurious_landmarks']} spurious and "
                     f"{s['missed_landmarks']} missed landmarks, {s['association_rejected']} observations rejected")
        if "sensor_precision" in s:
            lines.append(f"sensor limit:      the same rule given the true pose and map: precision "
                         f"{_num(s['sensor_precision'], '.2f', 100)}%, recall {_num(s['sensor_recall'], '.2f', 100)}%")
    lines.append(f"time:              {s['seconds']:.1f} s elapsed")
    if "dropped" in s:
        lines += _mrclam_lines(s)
    return "\n".join(lines)


def _mrclam_lines(s: dict) -> list[str]:
    """What an MR.CLAM run adds: its start, noise, calibration, gate, dropped measurements and gaps."""
    d, g, nz = s["dropped"], s["odometry_gaps"], s["noise"]
    gate = "no gate" if nz.get("gate_probability") is None else f"χ²(2) gate {nz['gate_probability']}"
    dra = s["dead_reckoning_rmse_aligned_m"]
    return [
        f"start:             the Vicon pose at {s['start_time_s']:.2f} s (first time with both odometry and "
        "Vicon), zero covariance",
        f"noise:             k {nz['k']:.3g}, k_r {nz['k_r']:.3g}, k_φ {nz['k_phi']:.3g}, "
        f"σ_r,min {nz['sigma_r_min']:.3g} m, σ_φ,min {nz['sigma_phi_min']:.3g} rad, {gate}",
        f"calibration:       commands {nz.get('latency_s', 0.0):.3f} s late, speed × {nz.get('speed_scale', 1.0):.3f}, "
        f"turn × {nz.get('turn_scale', 1.0):.3f}; range − ({nz.get('range_offset', 0.0):+.4f} m "
        f"{nz.get('range_scale', 0.0):+.4f}·r), bearing − ({nz.get('bearing_offset', 0.0):+.4f} rad "
        f"{nz.get('bearing_scale', 0.0):+.4f}·φ)",
        f"gated:             {100 * s['rejected_fraction']:.1f}% of the re-observations rejected",
        f"dropped:           {d['robot']} measurements of robots, {d['unknown_barcode']} of unknown barcodes, "
        f"{d['outside_span']} outside the odometry/Vicon span",
        f"odometry gaps:     {g['count']} command intervals > {ODOMETRY_GAP} s ({g['total_s']:.0f} s in all, "
        f"longest {g['longest_s']:.2f} s), bridged by holding the command",
        f"dead reckoning:    {100 * dra:.1f} cm after aligning its own trajectory onto Vicon" if dra is not None
        else "dead reckoning:    n/a",
    ]


def plot_result(result: RunResult, ax: Axes | None = None) -> Axes:
    """Truth, dead reckoning, SLAM trajectory, the mapped markers with 3σ ellipses and the true markers,
    all as estimated (not aligned)."""
    if ax is None:
        import matplotlib.pyplot as plt
        _, ax = plt.subplots(figsize=(8, 7))
    plotting.plot_trajectory(ax, result.truth, color="0.2", lw=1.2, label="ground truth")
    plotting.plot_trajectory(ax, result.dead_reckoning, color="tab:red", lw=1.0, ls="--", label="dead reckoning")
    plotting.plot_trajectory(ax, result.poses, color="tab:blue", lw=1.0, label="EKF-SLAM")
    plotting.plot_true_markers(ax, result.true_landmarks, s=30, edgecolor="0.3")
    slam = result.slam
    lms = slam.landmarks
    plotting.plot_map(ax, lms, {i: slam.landmark_cov(i) for i in lms}, 3, labels=False,
                      label="mapped markers (3σ)", s=40)
    ax.plot(*result.truth[0, :2], "o", color="k", ms=5, label="start")
    return plotting.map_axes(ax, f"{result.name}: EKF-SLAM from {result.source}", legend="outside")


def figure_png(result: RunResult) -> io.BytesIO:
    """:func:`plot_result`'s figure as PNG bytes in memory (8 × 7 in at 120 dpi): what ``run`` saves.

    A bare :class:`~matplotlib.figure.Figure` on the Agg canvas (no pyplot, no backend to pick), its layout
    made room for the title and the outside legend before the one draw (``layout="constrained"``), instead of
    ``bbox_inches="tight"``, which draws the figure twice.
    """
    fig = Figure(figsize=(8, 7), layout="constrained")
    FigureCanvasAgg(fig)
    plot_result(result, ax=fig.add_subplot())
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120, pil_kwargs={"compress_level": 1})   # the same pixels, encoded faster
    return png


def write_outputs(result: RunResult, summary: dict, figure_path: str | Path, json_path: str | Path | None,
                  export_dir: str | Path | None = None, force: bool = False) -> int:
    """What every ``run`` ends with: the figure, the ``--json`` summary (strict JSON), the ``--export`` folder
    (:mod:`ekfslam_edu.runs.export`; ``force`` replaces one it wrote) and the printed lines.

    Everything is made in memory first and written only now, after the run succeeded, each atomically;
    if a later one cannot be written, the earlier ones are put back as they were, so a failed run leaves nothing.
    """
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"     # before any file: a NaN is a bug, not output
    files = None if export_dir is None else export.result_files(result)
    png = figure_png(result)
    written = []                                      # (path, its bytes before or None), to put back
    try:
        for path, data in ((figure_path, png.getvalue()), (json_path, text.encode("utf-8"))):
            if path is None:
                continue
            path = Path(path)
            written.append((path, path.read_bytes() if path.is_file() else None))
            atomic.write_bytes(path, data)
        if files is not None:
            export.write_export(export_dir, files, force=force)
    except BaseException:
        for path, before in reversed(written):
            if before is None:
                path.unlink(missing_ok=True)
            else:
                atomic.write_bytes(path, before)
        raise
    print(format_summary(summary))
    print(f"figure:            {figure_path}")
    if json_path is not None:
        print(f"summary:           {json_path}")
    if export_dir is not None:
        print(f"export:            {export_dir} ({', '.join(export.FILES)})")
    return 0
