"""Checks for notebook 14 (the capstone: the learner's own EKF-SLAM, assembled from chapters 01-05).

The learner writes a class (``MyEKFSLAM``) with the public face of :class:`ekfslam_edu.filter.slam.EKFSLAM`
— ``MyEKFSLAM(pose=…, wheelbase=…, k=…, k_r=…, k_phi=…, sigma_r_min=…, sigma_phi_min=…)``, ``predict(ds_l,
ds_r)``, ``update(marker_id, r, phi)``, ``mean``, ``cov``, ``pose``, ``pose_cov``, ``landmark_ids``,
``landmarks`` — from their functions of chapters 01-05. :func:`check_capstone` first asks that every such
function it calls (found by name: ``my_odometry_step``, ``my_observe``, …) passed its chapter's check ("not
solved yet" names the ones missing), then drives it beside the package's filter over a seeded stream
(:func:`ekfslam_edu.course.capstone.seeded_events`) and names the first step, the function and the piece
where they part (:mod:`ekfslam_edu.course.capstone_diagnosis`), and whether the learner's own piece for that
step, given the right inputs, gives the package's result (then the slip is in the assembly).
:func:`side_by_side` does the same on a real stream for the notebook's runs. :data:`MISTAKES` and
:func:`show_mistakes`: the usual slips and what the check says about them.
"""

from __future__ import annotations

import types

import numpy as np

from ekfslam_edu.course import capstone
from ekfslam_edu.course.capstone_diagnosis import diagnose
from ekfslam_edu.exercises.ch06_full_slam import recheck
from ekfslam_edu.exercises import (ExerciseFailed, NotSolved, ReferenceGiven, call, exercise, hint_ladder, passed, print_mistakes,
                                   solved)
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.filter.textbook import TextbookEKFSLAM, projection_F_i
from ekfslam_edu.models import measurement, motion
from ekfslam_edu.models.geometry import wrap_angle

#: the pieces, by the words their function's name holds (first match wins), with the check each passed
PIECES = (("inverse_observe", "ch05_initialization.check_inverse_observe"),
          ("odometry", "ch01_motion.check_odometry_step"),
          ("predict_cov", "ch02_prediction.check_predict_covariance"),
          ("noise", "ch03_aruco.check_measurement_noise"),
          ("observe", "ch04_update.check_observe"),
          ("update", "ch04_update.check_update"),
          ("augment", "ch05_initialization.check_augment"))
FACE = ("predict", "update", "mean", "cov", "pose", "pose_cov", "landmark_ids", "landmarks")


def _role(name: str) -> str | None:
    for words, check in PIECES:
        if words in name:
            return check
    return None


def _scope(f) -> dict:
    """The names a function sees: its module's globals and the variables it closes over."""
    scope = dict(f.__globals__)
    for n, cell in zip(f.__code__.co_freevars, f.__closure__ or (), strict=True):
        try:
            scope[n] = cell.cell_contents
        except ValueError:                         # an empty cell
            pass
    return scope


def pieces(cls) -> dict[str, tuple[object, str]]:
    """``{name: (function, check)}``: the learner's functions ``cls``'s methods call (directly or through each
    other) that are pieces of chapters 01-05 by their name, with the chapter check each must have passed."""
    codes, found, seen = [], {}, set()
    for v in getattr(cls, "__dict__", {}).values():
        f = v.fget if isinstance(v, property) else getattr(v, "__func__", v)
        if isinstance(f, types.FunctionType):
            codes.append((f.__code__, _scope(f)))
    while codes:
        code, scope = codes.pop()
        if id(code) in seen:
            continue
        seen.add(id(code))
        codes.extend((c, scope) for c in code.co_consts if isinstance(c, types.CodeType))
        for n in (*code.co_names, *code.co_freevars):
            g = scope.get(n)
            if isinstance(g, types.FunctionType) and not (g.__module__ or "").startswith("ekfslam_edu"):
                codes.append((g.__code__, _scope(g)))
                if _role(n):
                    found.setdefault(n, (g, _role(n)))
    return found


def _late(cls, found=None) -> list[tuple[str, str, bool]]:
    """``[(piece, why, failed)]`` for the pieces ``cls`` calls that do not pass their chapter check."""
    found = pieces(cls) if found is None else found
    late = []
    for n, (g, check) in sorted(found.items()):
        if not solved(g):
            why, failed = recheck(g, check)
            if why:
                late.append((f"{n} ({check})", why, failed))
    return late


def _missing(cls, found=None) -> str | None:
    """The pieces that do not pass, each with why; raises :class:`ExerciseFailed` when one fails its check."""
    late = _late(cls, found)
    failed = [f"{piece}: {why}" for piece, why, bad in late if bad]
    if failed:
        raise ExerciseFailed(f"{getattr(cls, '__name__', 'your filter')} calls " + "; and ".join(failed)
                             + " — fix that piece first (its chapter's cell shows the same message)")
    return "; ".join(f"{piece}: {why}" for piece, why, _ in late) or None


def _notebook_pieces(cls) -> dict:
    """The pieces named ``my_…`` in the namespace ``cls`` was defined in (for a class whose methods are stubs)."""
    init = getattr(cls, "__init__", None)
    glb = getattr(init, "__globals__", {})
    return {n: (g, _role(n)) for n, g in glb.items() if n.startswith("my_") and _role(n)
            and isinstance(g, types.FunctionType)}


def _build(cls, stream: capstone.Stream):
    if cls in (EKFSLAM, TextbookEKFSLAM, _Assembled) or (isinstance(cls, type) and issubclass(cls, (EKFSLAM, TextbookEKFSLAM))):
        raise ReferenceGiven(f"{cls.__name__} is the package's own filter: the capstone needs the filter you assembled")
    name = getattr(cls, "__name__", "your filter")
    mine = call(lambda: cls(pose=stream.start.copy(), wheelbase=stream.wheelbase, **stream.noise),
                name=f"{name}(pose=…, wheelbase=…, k=…, k_r=…, k_phi=…, sigma_r_min=…, sigma_phi_min=…)")
    lacking = [a for a in FACE if not hasattr(type(mine), a) and not hasattr(mine, a)]
    if lacking:
        raise ExerciseFailed(f"{name} has no {', '.join(lacking)}: the loop and the check read {', '.join(FACE)}")
    if any(isinstance(v, (EKFSLAM, TextbookEKFSLAM)) for v in vars(mine).values()):
        raise ExerciseFailed(f"{name} holds the package's filter: the capstone is your own, built from your functions")
    return mine


def side_by_side(cls, stream: capstone.Stream, every_step: bool = True) -> capstone.SideBySide:
    """Drive ``cls``'s filter and the package's over ``stream``; the :class:`SideBySide` if they never part,
    else :class:`ExerciseFailed` naming the step, the function and the piece (a stub: :class:`NotSolved`).

    ``every_step=False`` (long runs) compares the poses and the final state only, and drives both filters
    again step by step to name the parting if there is one."""
    sb = capstone.SideBySide(_build(cls, stream), capstone.package_filter(stream), stream, call=call)
    try:
        parting = sb.run(every_step)
    except NotSolved as exc:
        late = _missing(cls, _notebook_pieces(cls))
        raise NotSolved(f"{getattr(cls, '__name__', 'your filter')}.{exc}" + (f"; and {late}" if late else "")) from None
    except ExerciseFailed as exc:
        raise ExerciseFailed(f"{capstone.describe_step(*sb.at)}: {exc}{_shapes(cls, sb, str(exc))}") from None
    if parting is not None and not every_step:
        return side_by_side(cls, stream, every_step=True)             # they part: find where, step by step
    if parting is not None:
        raise ExerciseFailed(f"on {stream.name}, {diagnose(parting)}{_assembly(cls, parting)}")
    return sb


def _assembly(cls, p) -> str:
    """Whether the learner's own piece for the step, called with the right inputs, gives the package's result."""
    found = {check: (n, g) for n, (g, check) in pieces(cls).items()}
    (m0, P0, ids), (pm, pP, _) = p.before, p.package
    nz = p.noise
    try:
        if p.kind == "predict":
            (n1, f1), (n2, f2) = found["ch01_motion.check_odometry_step"], found["ch02_prediction.check_predict_covariance"]
            pose, G_xi, G_u = f1(m0[:3].copy(), *p.args, p.wheelbase)
            cov = f2(P0.copy(), G_xi, G_u, motion.control_covariance(*p.args, nz["k"]))
            mean, names = np.concatenate([pose, m0[3:]]), f"{n1} and {n2} (with Σ_u = diag((k Δs_l)², (k Δs_r)²))"
        else:
            mid, r, phi = p.args
            z = np.array([r, wrap_angle(phi)])
            Q = measurement.measurement_noise(r, z[1], nz["k_r"], nz["k_phi"], nz["sigma_r_min"], nz["sigma_phi_min"])
            if p.kind == "update":
                names, f = found["ch04_update.check_update"]
                mean, cov = f(m0.copy(), P0.copy(), 3 + 2 * ids.index(mid), z.copy(), Q)
                given = f"index {3 + 2 * ids.index(mid)}, z = (r, φ) and Q"
            else:
                names, f = found["ch05_initialization.check_augment"]
                mean, cov = f(m0.copy(), P0.copy(), r, z[1], Q)
                given = "r, φ and Q"
    except Exception:  # no such piece, or it does not run here: the diagnosis above stands alone
        return ""
    scale = capstone.ATOL + capstone.RTOL * max(1.0, float(np.abs(pP).max()), float(np.abs(pm).max()))
    if np.shape(mean) == pm.shape and np.shape(cov) == pP.shape and np.abs(mean - pm).max() <= scale \
            and np.abs(cov - pP).max() <= scale:
        what = "the odometry step and the prediction" if p.kind == "predict" else f"{given} (eq. 10 at the measured z)"
        one = p.kind != "predict"
        return (f". Your {names}, given {what} at this step, give{'s' if one else ''} the package's result: the slip "
                f"is in how {getattr(cls, '__name__', 'your filter')}.{'update' if one else 'predict'} calls "
                f"{'it' if one else 'them'}")
    return f". Your {names} already differ{'s' if p.kind != 'predict' else ''} at this step, given the right inputs"


def _shapes(cls, sb, crash: str) -> str:
    """For a crash: the piece that returns a wrongly shaped Jacobian at this step's state, if one does."""
    m = np.asarray(sb.mine.mean, dtype=float)
    want = {"ch04_update.check_observe": ((m[:3], m[:2] + 1.0), ("z_hat", "H_nu"), [(2,), (2, 5)]),
            "ch01_motion.check_odometry_step": ((m[:3], 0.01, 0.02, sb.stream.wheelbase), ("pose", "G_xi", "G_u"),
                                                [(3,), (3, 3), (3, 2)]),
            "ch05_initialization.check_inverse_observe": ((m[:3], 1.0, 0.3), ("m", "G_p", "G_z"), [(2,), (2, 3), (2, 2)])}
    for n, (g, check) in pieces(cls).items():
        if check in want:
            args, names, shapes = want[check]
            try:
                out = g(*args)
                got = [np.shape(o) for o in out]
            except Exception:  # the piece's own crash is reported by the message already
                continue
            for what, s, e in zip(names, got, shapes, strict=False):
                if s != e:
                    return f"; {n} returns {what} of shape {s}, it is {e[0]}×{e[1]}" if len(e) == 2 else ""
    shape_error = any(w in crash for w in ("mismatch", "shape", "broadcast", "align"))
    return ("; check the shapes: H_ν is 2×5 (eq. 13), H = H_ν F_i 2×n (eq. 14), G_ξ 3×3, G_u′ 3×2, G_p 2×3, G_z 2×2"
            if shape_error else "")


@exercise("capstone")
def check_capstone(cls) -> None:
    """Check the learner's EKF-SLAM class ``cls`` against the package's, step by step, on a seeded stream."""
    missing = _missing(cls)
    if missing:
        raise NotSolved(f"{getattr(cls, '__name__', 'your filter')} calls {missing}")
    stream = capstone.seeded_events()
    sb = side_by_side(cls, stream)
    kinds = [e[0] for e in stream.events]
    n_obs = sum(len(e[1]) for e in stream.events if e[0] == "frame")
    passed(f"{getattr(cls, '__name__', 'your filter')} matches the package's EKFSLAM at all {sb.steps} steps of a "
           f"seeded drive ({kinds.count('predict')} predictions, {n_obs} observations of "
           f"{len(sb.package.landmark_ids)} markers; headings and a bearing innovation across ±π)")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
HINTS = {
    "capstone": [
        "predict moves the robot block with your odometry step (eq. 1, 3, 4) and the covariance with your "
        "prediction (eq. 6); Σ_u = diag((k Δs_l)², (k Δs_r)²) is built from the filter's k.",
        "update first evaluates Q (eq. 10, with the floors) at the measured (r, φ), then: a mapped marker goes to "
        "your EKF update (eq. 14-15), a new one to your augmentation (eq. 17-20).",
        "A marker's rows in the state are 3 + 2j and 3 + 2j + 1, j its place in the order first seen: keep the "
        "ids in a list and append a new one after augmenting.",
        "The failure names the step and the piece: run that step by hand on the state before it (the check's "
        "message gives the marker and the values) and compare with the chapter where the piece comes from.",
    ],
}
hint = hint_ladder(HINTS)


# ------------------------------------------------------------------ the usual slips
class _Assembled:
    """The capstone's filter assembled from the article's pieces, with switches for the usual slips."""

    wrap_innovation, gain_right, cross, transposed_H = True, False, True, False

    def __init__(self, pose, wheelbase, k, k_r, k_phi, sigma_r_min=0.0, sigma_phi_min=0.0):
        self.mu, self.P, self.ids = np.array(pose, dtype=float), np.zeros((3, 3)), []
        self.b, self.k, self.noise = wheelbase, k, (k_r, k_phi, sigma_r_min, sigma_phi_min)

    def predict(self, ds_l, ds_r):
        self.mu[:3], G_xi, G_u = motion.odometry_step(self.mu[:3], ds_l, ds_r, self.b)
        R = G_u @ motion.control_covariance(ds_l, ds_r, self.k) @ G_u.T
        P = self.P.copy()
        P[:3, :3] = G_xi @ P[:3, :3] @ G_xi.T + R
        P[:3, 3:] = G_xi @ P[:3, 3:]
        P[3:, :3] = P[:3, 3:].T
        self.P = P

    def update(self, marker_id, r, phi):
        z = np.array([r, wrap_angle(phi)])
        Q = measurement.measurement_noise(r, z[1], *self.noise)
        n = self.mu.size
        if marker_id not in self.ids:
            m, G_p, G_z = measurement.inverse_observe(self.mu[:3], r, z[1])
            P = np.zeros((n + 2, n + 2))
            P[:n, :n] = self.P
            if self.cross:
                P[n:, :n] = G_p @ self.P[:3, :]
                P[:n, n:] = P[n:, :n].T
            P[n:, n:] = G_p @ self.P[:3, :3] @ G_p.T + G_z @ Q @ G_z.T
            self.mu, self.P = np.concatenate([self.mu, m]), P
            self.ids.append(marker_id)
            return
        i = 3 + 2 * self.ids.index(marker_id)
        z_hat, H_nu = measurement.observe(self.mu[:3], self.mu[i:i + 2])
        H = (H_nu.T if self.transposed_H else H_nu) @ projection_F_i(n, i)
        K = self.P @ H.T @ np.linalg.inv(H @ self.P @ H.T + Q)
        nu = z - z_hat
        nu[1] = wrap_angle(nu[1]) if self.wrap_innovation else nu[1]
        self.mu = self.mu + K @ nu
        self.mu[2] = wrap_angle(self.mu[2])
        A = np.eye(n) - K @ H
        self.P = self.P @ A if self.gain_right else A @ self.P

    mean = property(lambda self: self.mu.copy())
    cov = property(lambda self: self.P.copy())
    pose = property(lambda self: self.mu[:3].copy())
    pose_cov = property(lambda self: self.P[:3, :3].copy())
    landmark_ids = property(lambda self: list(self.ids))
    landmarks = property(lambda self: {m: self.mu[3 + 2 * j:5 + 2 * j].copy() for j, m in enumerate(self.ids)})


def _slip(name: str, **switches) -> type:
    return type(name, (_Assembled,), switches)


MISTAKES = {"a transposed H_ν": _slip("TransposedH", transposed_H=True),
            "Σ (I − K H) instead of (I − K H) Σ": _slip("GainOnTheRight", gain_right=True),
            "no cross-covariance Σ_mx for a new landmark": _slip("NoCrossCovariance", cross=False),
            "the bearing innovation not wrapped": _slip("UnwrappedBearing", wrap_innovation=False)}


def show_mistakes(*names: str) -> None:
    """Print what :func:`check_capstone` says about the usual slips (``names``: keys of :data:`MISTAKES`)."""
    print_mistakes(MISTAKES, names, check=check_capstone)
