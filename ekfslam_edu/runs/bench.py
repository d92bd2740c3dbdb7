"""``python -m ekfslam_edu bench``: what the block form buys, measured.

For maps of N landmarks, the time of one step (one ``predict`` and one ``update`` of a known landmark)
of :class:`~ekfslam_edu.filter.textbook.TextbookEKFSLAM` (full matrices, O(n³)) and of
:class:`~ekfslam_edu.filter.slam.EKFSLAM` (block form, O(n²)), their ratio, and the EKFSLAM step as a multiple
of one copy of Σ into a preallocated buffer — the memory traffic any update that changes all of Σ must
pay at least. Times are the median of repeated steps on the same filter (the map size stays N); the
step and the copy are timed in alternating rounds and the multiple is the median of the rounds' ratios,
so a burst of load on a shared machine hits both. Ratios, not absolute times, carry over to another
machine (with its cache sizes). ``--downdate`` times the update's Σ pass alone against its alternatives;
``--run`` where ``run`` on one MR.CLAM robot spends its time (:mod:`ekfslam_edu.runs.bench_run`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
from scipy.linalg import blas

from ekfslam_edu.models import measurement
from ekfslam_edu.filter import numerics
from ekfslam_edu.util.cli import Parser, nonnegative_float, positive_int
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.filter.textbook import TextbookEKFSLAM
from ekfslam_edu.association import compatibility
from ekfslam_edu.association.jcbb import JCBB, jcbb
from ekfslam_edu.association.rules import NearestNeighbour
from ekfslam_edu.datasets import mrclam
from ekfslam_edu.datasets.room import load_run
from ekfslam_edu.filter.build import make_filter
from ekfslam_edu.runs import bench_run, events, mrclam_run, replay
from ekfslam_edu.runs.pipeline import room_filter

PARAMS = dict(wheelbase=0.3, k=0.05, k_r=0.02, k_phi=0.05, sigma_r_min=0.01, sigma_phi_min=0.01)
DEFAULT_SIZES = (10, 50, 200, 500, 1000)
TARGET_N, TARGET_SPEEDUP, TARGET_FLOOR_MULTIPLE = 500, 30.0, 3.0
FLOOR_TARGET_SIZES = (500, 1000)          # the step ≤ 3× one Σ copy holds at both
ROUNDS = 5


def build_filters(n_landmarks: int, seed: int = 0) -> tuple[EKFSLAM, TextbookEKFSLAM]:
    """Both filters with the same ``n_landmarks``-landmark map (seeded), ready for repeated steps."""
    rng = np.random.default_rng(seed)
    fast = EKFSLAM(pose_cov=np.diag([1e-4, 1e-4, 1e-5]), capacity=n_landmarks, **PARAMS)
    book = TextbookEKFSLAM(pose_cov=np.diag([1e-4, 1e-4, 1e-5]), **PARAMS)
    for mid in range(n_landmarks):
        r, phi = rng.uniform(0.5, 5.0), rng.uniform(-np.pi, np.pi)
        fast.update(mid, r, phi)
        book.update(mid, r, phi)
    return fast, book


def _median_time(step, min_repeats: int, min_seconds: float) -> float:
    times = []
    start = time.perf_counter()
    while len(times) < min_repeats or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
        if len(times) >= 10_000:
            break
    return float(np.median(times))


def timed_step(f: EKFSLAM | TextbookEKFSLAM, marker_id: int) -> Callable[[], None]:
    """One predict + one update of a known landmark, measured at its predicted value (the map size stays)."""
    i = f.index(marker_id)                              # the landmark's rows, looked up once

    def run():
        f.predict(0.010, 0.012)
        mean = f.mean
        z, _ = measurement.observe(mean[:3], mean[i:i + 2])
        f.update(marker_id, z[0] + 1e-3, z[1])
    return run


def benchmark(sizes: Sequence[int] = DEFAULT_SIZES, seed: int = 0, min_repeats: int = 3,
              min_seconds: float = 0.3) -> list[dict]:
    """Rows of ``dict(N, n, textbook, ekfslam, copy, speedup, floor_multiple)``; times in seconds."""
    rows = []
    for N in sizes:
        fast, book = build_filters(int(N), seed)
        n = fast.state_dim
        src, dst = fast.cov, np.empty((n, n))
        t_copy, t_fast, multiple = alternating(lambda dst=dst, src=src: np.copyto(dst, src),
                                               {"ekfslam": timed_step(fast, N // 2)}, max(min_repeats, 20), min_seconds)
        t_book = _median_time(timed_step(book, N // 2), min_repeats, min_seconds if N <= 200 else 0.0)
        rows.append(dict(N=int(N), n=n, textbook=t_book, ekfslam=t_fast["ekfslam"], copy=t_copy,
                         speedup=t_book / t_fast["ekfslam"], floor_multiple=multiple["ekfslam"]))
    return rows


def alternating(reference: Callable[[], object], steps: dict, min_repeats: int, min_seconds: float,
                rounds: int = ROUNDS) -> tuple[float, dict, dict]:
    """Median times of ``reference`` and of each of ``steps``, timed in ``rounds`` alternating rounds, and
    each step's multiple of the reference: the median over the rounds of their ratio within a round."""
    budget = min_seconds / rounds
    ref, times = [], {k: [] for k in steps}
    for _ in range(rounds):
        ref.append(_median_time(reference, min_repeats, budget))
        for k, step in steps.items():
            times[k].append(_median_time(step, min_repeats, budget))
    multiple = {k: float(np.median(np.array(t) / np.array(ref))) for k, t in times.items()}
    return float(np.median(ref)), {k: float(np.median(t)) for k, t in times.items()}, multiple


def downdate_cost(sizes: Sequence[int] = DEFAULT_SIZES, seed: int = 0, min_seconds: float = 0.3) -> list[dict]:
    """The update's Σ pass ``Σ ← Σ − W Wᵀ`` alone, as multiples of one Σ copy (state size ``3 + 2N``):
    :func:`~ekfslam_edu.filter.numerics.symmetric_downdate` (the filter's), ``P -= W @ W.T`` and two
    in-place ``dger``. Rows of ``dict(N, n, copy, <kernel>: multiple)``."""
    rows = []
    for N in sizes:
        n = 3 + 2 * int(N)
        rng = np.random.default_rng(seed)
        P = np.eye(n) + 1e-3 * rng.standard_normal((n, n))
        P += P.T
        W = 1e-4 * rng.standard_normal((n, 2))     # small: thousands of repeats keep P far from denormals
        w0, w1, dst = W[:, 0].copy(), W[:, 1].copy(), np.empty((n, n))

        def two_dger(P=P, w0=w0, w1=w1):
            blas.dger(-1.0, w0, w0, a=P.T, overwrite_a=True)
            blas.dger(-1.0, w1, w1, a=P.T, overwrite_a=True)

        kernels = {"symmetric_downdate": lambda P=P, W=W, n=n: numerics.symmetric_downdate(P, W, n),
                   "P -= W @ W.T": lambda P=P, W=W: np.subtract(P, W @ W.T, out=P), "2 × dger": two_dger}
        t_copy, _, multiple = alternating(lambda P=P, dst=dst: np.copyto(dst, P), kernels, 20, min_seconds)
        rows.append(dict(N=int(N), n=n, copy=t_copy, **multiple))
    return rows


def format_downdate_table(rows: Sequence[dict]) -> str:
    names = [k for k in rows[0] if k not in ("N", "n", "copy")]
    head = f"{'N':>6} {'state':>6} {'Σ copy ms':>10} " + " ".join(f"{k:>19}" for k in names)
    lines = ["the Σ pass alone, × one Σ copy (median of alternating rounds)", head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['N']:>6} {r['n']:>6} {1e3 * r['copy']:>10.3f} " + " ".join(f"{r[k]:>18.2f}×" for k in names))
    return "\n".join(lines)


def format_table(rows: Sequence[dict]) -> str:
    head = f"{'N':>6} {'state':>6} {'textbook ms':>12} {'EKFSLAM ms':>11} {'Σ copy ms':>10} {'speedup':>8} {'× copy':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['N']:>6} {r['n']:>6} {1e3 * r['textbook']:>12.3f} {1e3 * r['ekfslam']:>11.3f} "
                     f"{1e3 * r['copy']:>10.3f} {r['speedup']:>7.1f}× {r['floor_multiple']:>6.2f}×")
    return "\n".join(lines)


def jcbb_cost(worst: int = 5) -> dict:
    """JCBB's cost per frame, measured: the bundled room run and MR.CLAM robot 1 without ids.

    Each run is replayed with :class:`~ekfslam_edu.association.rules.JCBB` and with
    :class:`~ekfslam_edu.association.rules.NearestNeighbour` (same gate); for every frame with observations,
    the time of ``process`` (associate, update, quality rule) and JCBB's hypotheses examined. Returns per
    run the median and maximum frame time of both and JCBB's ``worst`` frames — most hypotheses —
    (observations, hypotheses, milliseconds); and under ``"cluster"`` the exponential worst case:
    ``m`` observations of a tight cluster of ``m`` landmarks, all mutually compatible (hypotheses, ms).
    """
    def room():
        run = load_run()
        return (lambda: room_filter(run)), (lambda: events.room_events(run))

    def mrclam1():
        robot = mrclam.load_robot(robot=1)
        stream = robot.events()
        spec = mrclam_run.load_config().spec                     # the replay's associator gates, not the filter
        make = lambda: make_filter(spec, pose=robot.truth_at(stream.t[0]), wheelbase=robot.wheelbase,  # noqa: E731
                                   gate_probability=None)
        return make, lambda: events.mrclam_events(stream)

    out = {}
    for name, setup in (("room", room), ("MR.CLAM robot 1", mrclam1)):
        make, make_events = setup()
        costs = {}
        for rule in (JCBB(), NearestNeighbour()):
            costs[rule.name] = np.array(replay.replay(make(), rule, make_events()).frame_cost, dtype=float)
        jc, nn = costs["jcbb"], costs["nn"]
        order = np.lexsort((-jc[:, 2], -jc[:, 1]))[:worst]       # most hypotheses first, then slowest
        out[name] = {"frames": len(jc), "jcbb_median_ms": 1e3 * float(np.median(jc[:, 2])),
                     "jcbb_max_ms": 1e3 * float(jc[:, 2].max()), "nn_median_ms": 1e3 * float(np.median(nn[:, 2])),
                     "nn_max_ms": 1e3 * float(nn[:, 2].max()), "max_hypotheses": int(jc[:, 1].max()),
                     "worst": [(int(jc[i, 0]), int(jc[i, 1]), 1e3 * float(jc[i, 2])) for i in order]}
    out["cluster"] = {}
    for m in (2, 4, 6, 8):
        f = EKFSLAM(pose_cov=np.diag([1e-4, 1e-4, 4e-3]), **PARAMS)
        for j in range(m):                        # m landmarks 5 cm apart across the view, 2 m ahead
            f.update(j, 2.0, 0.025 * (j - (m - 1) / 2))
        obs = [(0, 2.0, 0.025 * (j - (m - 1) / 2) + 0.01) for j in range(m)]
        z, Q = compatibility.observation_arrays(f, obs)
        pred = compatibility.MapPrediction.of(f)
        t0 = time.perf_counter()
        _, _, _, nodes = jcbb(pred, z, Q, compatibility.chi2_threshold(0.99, 2), 0.99)
        out["cluster"][m] = (nodes, 1e3 * (time.perf_counter() - t0))
    return out


def format_jcbb_cost(out: dict) -> str:
    lines = ["JCBB vs nearest neighbour, time per frame with observations (process: associate + update + quality rule)"]
    for name, r in ((k, v) for k, v in out.items() if k != "cluster"):
        lines.append(f"{name}: {r['frames']} frames; JCBB median {r['jcbb_median_ms']:.2f} ms, max {r['jcbb_max_ms']:.2f} ms, "
                     f"at most {r['max_hypotheses']} hypotheses; NN median {r['nn_median_ms']:.2f} ms, "
                     f"max {r['nn_max_ms']:.2f} ms")
        lines += [f"   worst: {n} observations, {h} hypotheses, {ms:.2f} ms" for n, h, ms in r["worst"]]
    lines.append("worst case, m observations of a cluster of m mutually compatible landmarks (JCBB alone):")
    lines += [f"   m = {m}: {h} hypotheses, {ms:.1f} ms" for m, (h, ms) in out["cluster"].items()]
    return "\n".join(lines)


def cli(argv: Sequence[str] | None = None) -> int:
    parser = Parser(prog="python -m ekfslam_edu bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=positive_int, nargs="+", default=list(DEFAULT_SIZES), help="landmark counts N")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--min-seconds", type=nonnegative_float, default=0.3, help="time budget per measurement")
    parser.add_argument("--jcbb", action="store_true",
                        help="instead: JCBB's cost per frame (and its worst frames) on the room run and MR.CLAM robot 1")
    parser.add_argument("--downdate", action="store_true",
                        help="instead: the update's Σ pass alone against P -= W @ W.T and two dger, × one Σ copy")
    parser.add_argument("--run", action="store_true",
                        help="instead: run on one MR.CLAM robot, as a whole and phase by phase, against the 2 s target")
    parser.add_argument("--robot", type=positive_int, default=1, help="with --run: the MR.CLAM robot (default 1)")
    parser.add_argument("--repeats", type=positive_int, default=1,
                        help="with --run: time the whole command this many times, report the best")
    args = parser.parse_args(argv)
    if args.run:
        if args.robot not in mrclam.robots_in(mrclam.DEFAULT_DATASET):
            raise ValueError(f"--robot: no robot {args.robot} in {mrclam.DEFAULT_DATASET}")
        print(bench_run.format_phases(bench_run.run_phases(robot=args.robot, repeats=args.repeats), args.robot))
        return 0
    if args.jcbb:
        print(format_jcbb_cost(jcbb_cost()))
        return 0
    if any(s < 1 for s in args.sizes):
        parser.error("--sizes must be positive landmark counts")
    if args.downdate:
        print(format_downdate_table(downdate_cost(args.sizes, seed=args.seed, min_seconds=args.min_seconds)))
        return 0
    rows = benchmark(args.sizes, seed=args.seed, min_seconds=args.min_seconds)
    print("one step = one predict + one update of a known landmark (median)")
    print(format_table(rows))
    for r in rows:
        if r["N"] == TARGET_N:
            print(f"\nat N = {TARGET_N}: {r['speedup']:.1f}× faster than textbook (target ≥ {TARGET_SPEEDUP:.0f}×: "
                  f"{'met' if r['speedup'] >= TARGET_SPEEDUP else 'NOT met'})")
        if r["N"] in FLOOR_TARGET_SIZES:
            print(f"at N = {r['N']}: {r['floor_multiple']:.2f}× one Σ copy (target ≤ {TARGET_FLOOR_MULTIPLE:.0f}×: "
                  f"{'met' if r['floor_multiple'] <= TARGET_FLOOR_MULTIPLE else 'NOT met'})")
    return 0
