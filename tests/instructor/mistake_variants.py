"""The known wrong answers that the checks recognise, and the generator of their fingerprints.

A check names a learner's mistake by comparing the learner's output with what each usual slip gives on the
check's seeded cases. The slips are written here, not in ``ekfslam_edu/exercises/``: each is the answer with
one flag turned, so it stays in the instructor's edition (``student-repo`` leaves ``tests/instructor`` out).
What the package ships is their outputs on the check's cases, ``ekfslam_edu/exercises/mistakes/*.json``,
written by ``python tests/instructor/mistake_variants.py`` and kept current by test_mistake_fingerprints.py.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ekfslam_edu.association import compatibility
from ekfslam_edu.exercises import ch04_update, ch11_association
from ekfslam_edu.filter import textbook
from ekfslam_edu.models import measurement
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.util import atomic

MISTAKES_DIR = Path(ch04_update.__file__).parent / "mistakes"


# ------------------------------------------------------------------ chapter 04: the update
def update_variant(mean, cov, index, z, Q, *, wrap=True, add_Q=True, sign=1.0, gain_right=False, wrap_mean=True,
                   dphi_dtheta=-1.0):
    """The update of eq. 14-15 with optional mistakes: no bearing wrap, no Q in S, flipped innovation,
    ``Σ (I − K H)`` instead of ``(I − K H) Σ`` (``gain_right``), the new heading not wrapped (``wrap_mean``),
    ``H_ν[1, 2] = ∂φ/∂θ`` set to ``dphi_dtheta`` (the slip: +1)."""
    z_hat, H_nu = measurement.observe(mean[:3], mean[index:index + 2])
    if dphi_dtheta != -1.0:
        H_nu = H_nu.copy()
        H_nu[1, 2] = dphi_dtheta
    n = mean.size
    H = H_nu @ textbook.projection_F_i(n, index)
    S = H @ cov @ H.T + (Q if add_Q else 0.0)
    K = cov @ H.T @ np.linalg.inv(S)
    nu = sign * (np.asarray(z, dtype=float) - z_hat)
    if wrap:
        nu[1] = wrap_angle(nu[1])
    new_mean = mean + K @ nu
    if wrap_mean:
        new_mean[2] = wrap_angle(new_mean[2])
    if gain_right:
        return new_mean, cov @ (np.eye(n) - K @ H)
    return new_mean, (np.eye(n) - K @ H) @ cov


def large_prior_gain_right(mean, cov, r, phi, Q, prior_var):
    """Chapter 05: Thrun's route with the covariance update written ``P (I − K H)``."""
    m, _, _ = measurement.inverse_observe(mean[:3], r, phi)
    n = mean.size
    mu = np.concatenate([mean, m])
    P = np.zeros((n + 2, n + 2))
    P[:n, :n] = cov
    P[n:, n:] = prior_var * np.eye(2)
    H = measurement.observe(mu[:3], mu[n:])[1] @ textbook.projection_F_i(n + 2, n)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + Q)
    return mu, P @ (np.eye(n + 2) - K @ H)


#: the slips of ``check_update``, by the name its fingerprint file uses
UPDATE_SLIPS = {"unwrapped": {"wrap": False}, "no_Q": {"add_Q": False}, "flipped": {"sign": -1.0},
                "gain_right": {"gain_right": True}, "heading": {"wrap_mean": False},
                "theta_sign": {"dphi_dtheta": 1.0}}


def ch04_update_fingerprints() -> dict:
    """``{"cases": [{"inputs": …, slip: {"mean": …, "cov": …}}]}``: each slip's output on each of
    ``update_cases()``, beside the case (the check names a slip only on the case it was computed on)."""
    cases = []
    for mean, cov, index, z, Q in ch04_update.update_cases():
        outs = {"inputs": {"mean": mean.tolist(), "cov": cov.tolist(), "index": index, "z": z.tolist(),
                           "Q": Q.tolist()}}
        for slip, flags in UPDATE_SLIPS.items():
            m, c = update_variant(mean, cov, index, z, Q, **flags)
            outs[slip] = {"mean": m.tolist(), "cov": c.tolist()}
        cases.append(outs)
    return {"cases": cases}


# ------------------------------------------------------------------ chapter 11: JCBB
def jcbb_variant(d2, gate, joint_nis, limits, slip: str):
    """The search with one usual slip (a key of ``ch11_association.SEARCH_SLIPS``): never the answer."""
    if slip not in ch11_association.SEARCH_SLIPS:
        raise ValueError(f"slip: one of {', '.join(ch11_association.SEARCH_SLIPS)}, got {slip!r}")
    star, distinct, joint, ties, greedy = (slip != "star", slip != "distinct", slip != "joint", slip != "ties",
                                           slip == "greedy")
    M = d2.shape[0]
    best = {"pairs": [], "nis": 0.0}

    def search(i, pairs, used, nis):
        if i == M:
            k, kb = len(pairs), len(best["pairs"])
            if k > kb or (ties and k == kb and k > 0 and nis < best["nis"]):
                best["pairs"], best["nis"] = list(pairs), nis
            return True
        for j in (int(j) for j in np.argsort(d2[i]) if d2[i, j] <= gate and (not distinct or j not in used)):
            trial = pairs + [(i, j)]
            D2 = joint_nis(trial)
            if not joint or D2 <= limits[len(trial)]:
                search(i + 1, trial, used | {j}, D2)
                if greedy:
                    return True
        if star or not any(d2[i, j] <= gate and j not in used for j in range(d2.shape[1])):
            search(i + 1, pairs, used, nis)
        return True

    search(0, [], frozenset(), 0.0)
    pairing = [None] * M
    for i, j in best["pairs"]:
        pairing[i] = j
    return pairing


def ch11_association_fingerprints() -> dict:
    """``{"cases": [{"name": frame, "d2": …, slip: pairing}]}``: each slip's pairing on each of
    ``jcbb_cases()``, beside the frame's ``d²`` matrix (the check names a slip only on that frame)."""
    gate = compatibility.chi2_threshold(0.99, 2)
    cases = []
    for name, pred, z, Q in ch11_association.jcbb_cases():
        d2 = pred.mahalanobis(z, Q)
        limits = [0.0] + [compatibility.chi2_threshold(0.99, 2 * k) for k in range(1, d2.shape[0] + 1)]

        def joint_nis(pairs, pred=pred, z=z, Q=Q):
            return float(pred.joint_nis([(int(i), int(j)) for i, j in pairs], z, Q))

        outs = {"name": name, "d2": d2.tolist()}
        for slip in ch11_association.SEARCH_SLIPS:
            outs[slip] = jcbb_variant(d2, gate, joint_nis, limits, slip)
        cases.append(outs)
    return {"cases": cases}


#: each fingerprint file of ``ekfslam_edu/exercises/mistakes/`` and the function that computes it
GENERATORS = {"ch04_update.json": ch04_update_fingerprints, "ch11_association.json": ch11_association_fingerprints}


def main() -> int:
    for name, make in GENERATORS.items():
        atomic.write_text(MISTAKES_DIR / name, json.dumps(make(), indent=1) + "\n")
        print(f"wrote ekfslam_edu/exercises/mistakes/{name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
