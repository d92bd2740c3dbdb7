"""Chapters 11 and 12's multi-line exercises: the JCBB search and the landmark-quality rule."""

import numpy as np
import pytest

from checking import fails
from ekfslam_edu.association import rules as A
from ekfslam_edu.runs import events as EV
from ekfslam_edu.runs import replay as RP
from ekfslam_edu.datasets import room
from ekfslam_edu.exercises import ch11_association, ch12_association_real
from ekfslam_edu.filter.slam import EKFSLAM


def make_search(bounded=True, limit_of_one_pairing=False):
    """The search, or with a slip: no bound (exhaustive), or χ²(2) for every hypothesis size."""
    def search(d2, gate, joint_nis, limits):
        return _search(d2, gate, joint_nis, limits, bounded, limit_of_one_pairing)
    return search


def _search(d2, gate, joint_nis, limits, bounded, limit_of_one_pairing):
    M, best = d2.shape[0], {"pairs": [], "nis": 0.0}

    def go(i, pairs, used, nis):
        if i == M:
            if len(pairs) > len(best["pairs"]) or (len(pairs) == len(best["pairs"]) and pairs and nis < best["nis"]):
                best["pairs"], best["nis"] = list(pairs), nis
            return
        for j in (int(j) for j in np.argsort(d2[i]) if d2[i, j] <= gate and j not in used):
            D2 = joint_nis(pairs + [(i, j)])
            if D2 <= limits[1 if limit_of_one_pairing else len(pairs) + 1]:
                go(i + 1, pairs + [(i, j)], used | {j}, D2)
        if not bounded or len(pairs) + (M - i - 1) >= len(best["pairs"]):
            go(i + 1, pairs, used, nis)

    go(0, [], frozenset(), 0.0)
    out = [None] * M
    for i, j in best["pairs"]:
        out[i] = j
    return out


search = make_search()


def test_jcbb_refuses_an_exhaustive_search_and_chi2_of_two_for_every_size():
    """Both used to pass: the frames were small enough for any search, and no hypothesis's joint D² fell between
    χ²(2) and χ²(2k)."""
    fails(ch11_association.check_jcbb, make_search(bounded=False), "ten landmarks", "exhaustive search",
          "the bound is missing")
    fails(ch11_association.check_jcbb, make_search(limit_of_one_pairing=True), "ten landmarks",
          "compared with limits[1] = χ²(2)", "χ²(2k), limits[k]")


def test_jcbb_search_passes():
    """Each slip is named in tests/instructor/test_mistake_fingerprints.py, beside the slips themselves."""
    assert ch11_association.check_jcbb(search)


def test_the_slip_variants_are_never_the_answer():
    with pytest.raises(ValueError, match="slip"):
        ch12_association_real.quality_variant({}, [], [], 0, 5, 3, None)


def test_jcbb_cases_make_nearest_neighbour_fail():
    name, pred, z, Q = ch11_association.jcbb_cases()[0]
    d2 = pred.mahalanobis(z, Q)
    assert np.argmin(d2[0]) == 1 and ch11_association.package_jcbb(pred, z, Q, 9.21, 0.99)[0] == [0, 1]


def rule(provisional, created, observed, frame, window, min_observations):
    prov = {k: list(v) for k, v in provisional.items()}
    prov.update({lid: [frame, 1] for lid in created})
    for lid in observed:
        if lid in prov:
            prov[lid][1] += 1
    removed = []
    for lid, (first, seen) in list(prov.items()):
        if seen >= min_observations or frame - first >= window:
            del prov[lid]
            if seen < min_observations:
                removed.append(lid)
    return prov, removed


def test_quality_rule_passes_and_each_slip_is_named():
    assert ch12_association_real.check_quality_rule(rule)
    for slip, why in ch12_association_real.QUALITY_SLIPS.items():
        def slipped(p, cr, ob, f, w, m, slip=slip):
            return ch12_association_real.quality_variant(p, cr, ob, f, w, m, slip)
        fails(ch12_association_real.check_quality_rule, slipped, why[:40])


@pytest.mark.slow
def test_learner_quality_reproduces_the_package_rule_on_the_room_run():
    run = room.load_run()
    make = lambda: EKFSLAM(pose=np.array(run.truth_poses[0], float), wheelbase=run.wheelbase, **run.noise)  # noqa: E731
    mine = RP.evaluate(make(), A.NearestNeighbour(0.999, alpha=2.0, quality=ch12_association_real.LearnerQuality(rule)),
                       EV.room_events(run), run.markers)
    ref = RP.evaluate(make(), A.NearestNeighbour(0.999, alpha=2.0), EV.room_events(run), run.markers)
    assert mine["spurious_landmarks"] == ref["spurious_landmarks"]
    assert mine["association_precision"] == ref["association_precision"]


def test_refuse_with_ratio_instead_of_its_log_is_named():
    def with_ratio(ll_row, d2_row, j, gate, ratio):
        rivals = [k for k in range(len(d2_row)) if k != j and d2_row[k] <= gate]
        return bool(rivals) and ll_row[j] - max(ll_row[k] for k in rivals) < ratio
    fails(ch12_association_real.check_refuse, with_ratio, "ln λ")
