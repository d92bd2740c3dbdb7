"""The checks' known mistakes are data: regenerating it from the slips gives the committed files.

The slips themselves (tests/instructor/mistake_variants.py) stay in the instructor's edition; the package
ships only their outputs on the checks' seeded cases (ekfslam_edu/exercises/mistakes/). These tests fail when
a check's cases or a slip change without the data being regenerated, and show that each slip is named.
"""

import json

import numpy as np
import pytest

from checking import fails
from ekfslam_edu.exercises import ch04_update, ch05_initialization, ch11_association
from ekfslam_edu.instructor import grade_notebook
from tests.exercises.test_exercises_association import make_search
from tests.instructor import mistake_variants as MV


@pytest.mark.parametrize("name", sorted(MV.GENERATORS))
def test_the_committed_fingerprints_are_what_the_slips_give(name):
    committed = json.loads((MV.MISTAKES_DIR / name).read_text(encoding="utf-8"))["cases"]
    fresh = MV.GENERATORS[name]()["cases"]
    assert len(committed) == len(fresh)
    for old, new in zip(committed, fresh, strict=True):
        assert old.keys() == new.keys()
        for slip in new:
            if slip == "d2":
                np.testing.assert_allclose(old[slip], new[slip], rtol=0, atol=1e-12)
            elif isinstance(new[slip], dict):                     # arrays: equal up to round-off
                for key in new[slip]:
                    np.testing.assert_allclose(old[slip][key], new[slip][key], rtol=0, atol=1e-12)
            else:                                                 # names and pairings: equal
                assert old[slip] == new[slip], (name, slip)


def test_the_fingerprint_files_ship_as_package_data():
    text = (MV.MISTAKES_DIR.parents[1].parent / "pyproject.toml").read_text(encoding="utf-8")
    assert '"ekfslam_edu.exercises" = ["mistakes/*.json"]' in text


def test_each_update_slip_is_named():
    messages = {"unwrapped": "was not wrapped: near ±π", "no_Q": "the measurement noise Q is missing",
                "flipped": "ν = z − ẑ, not ẑ − z", "gain_right": "you computed Σ (I − K H)",
                "heading": "new mean's heading was not wrapped", "theta_sign": "your H has ∂φ/∂θ = +1"}
    assert messages.keys() == MV.UPDATE_SLIPS.keys()
    for slip, flags in MV.UPDATE_SLIPS.items():
        def slipped(mean, cov, index, z, Q, flags=flags):
            return MV.update_variant(mean, cov, index, z, Q, **flags)
        fails(ch04_update.check_update, slipped, messages[slip])
    assert ch04_update.check_update(MV.update_variant)


@pytest.mark.parametrize("name, flags", [("the bearing innovation not wrapped", {"wrap": False}),
                                         ("Σ (I − K H) instead of (I − K H) Σ", {"gain_right": True}),
                                         ("the new heading not wrapped", {"wrap_mean": False})])
def test_the_shipped_wrong_updates_are_the_slips(name, flags):
    """The notebook's wrong updates are built from the textbook filter, not from the slips: same results."""
    wrong = ch04_update.MISTAKES[name][1]
    cases = ch04_update.update_cases()
    cases.append((np.array([0.0, 0.0, 0.0, -2.0, 0.02]), np.diag([1e-3, 1e-3, 8e-3, 1e-2, 1e-2]), 3,
                  np.array([2.01, -np.pi + 0.01]), np.diag([0.03 ** 2, 0.02 ** 2])))
    for mean, cov, index, z, Q in cases:
        got, expected = wrong(mean, cov, index, z, Q), MV.update_variant(mean, cov, index, z, Q, **flags)
        np.testing.assert_allclose(got[0], expected[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(got[1], expected[1], rtol=0, atol=1e-10)


def test_each_search_slip_is_named():
    for slip, why in ch11_association.SEARCH_SLIPS.items():
        def slipped(d2, gate, joint_nis, limits, slip=slip):
            return MV.jcbb_variant(d2, gate, joint_nis, limits, slip)
        fails(ch11_association.check_jcbb, slipped, why[:40])


def test_the_search_slips_are_never_the_answer():
    with pytest.raises(TypeError):
        MV.jcbb_variant(np.zeros((1, 1)), 9.2, lambda p: 0.0, [0.0, 9.2])
    with pytest.raises(ValueError, match="slip"):
        MV.jcbb_variant(np.zeros((1, 1)), 9.2, lambda p: 0.0, [0.0, 9.2], "nonsense")


def test_on_the_hidden_cases_of_grade_no_slip_is_named_from_another_case():
    """``grade`` salts the checks' seeds: the recorded outputs belong to other cases, so none is used there
    (a slip is then reported as a plain mismatch, never as another case's mistake)."""
    with grade_notebook.hidden_cases(12345):
        known = ch04_update.update_slips()
        random_cases = ch04_update.update_cases()[:3]                  # the seeded ones; the last two are fixed
        assert all(ch04_update._slips_of(case, known) == {} for case in random_cases)
        assert ch04_update.check_update(MV.update_variant)
        fails(ch04_update.check_update, lambda *a: MV.update_variant(*a, sign=-1.0), "the updated mean")
        assert ch11_association.check_jcbb(make_search())
        for slip in ch11_association.SEARCH_SLIPS:
            fails(ch11_association.check_jcbb, lambda *a, slip=slip: MV.jcbb_variant(*a, slip), "jcbb for")


def test_the_shipped_large_prior_gain_on_the_right_is_the_slip():
    """Chapter 05's ``P (I − K H)``, built from the literal filter as ``P P' P⁻¹``, equals the slip (hidden
    cases and a prior of 10³ too)."""
    wrong = ch05_initialization.MISTAKES["P (I − K H) in the large-prior route"][1]
    for seed in (None, 1, 12345):
        with grade_notebook.hidden_cases(seed):
            rng = np.random.default_rng(507)
            for n_lm in (0, 1, 3):
                mean, cov, r, phi, Q = ch05_initialization._random_case(n_lm, rng)
                for prior_var in (1.0, 10.0 ** float(rng.uniform(0, 2)), 1e3):
                    got = wrong(mean, cov, r, phi, Q, prior_var)
                    expected = MV.large_prior_gain_right(mean, cov, r, phi, Q, prior_var)
                    np.testing.assert_allclose(got[0], expected[0], rtol=0, atol=1e-10)
                    np.testing.assert_allclose(got[1], expected[1], rtol=0, atol=1e-10)
