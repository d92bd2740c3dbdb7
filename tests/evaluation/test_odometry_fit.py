"""The forward/heading odometry fit recovers known parameters from simulated windows (seeded)."""

import numpy as np
import pytest

from ekfslam_edu.evaluation.odometry_fit import fit_forward_heading, merge, window_z
from ekfslam_edu.models.odometry_noise import FORWARD_HEADING_KEYS, ForwardHeading, step_terms

B = 0.235
TRUE = ForwardHeading(0.06, 0.02, 0.09, 0.14, wheelbase=B)


def simulated_windows(seed, n=3000, steps=20):
    """Windows of ``steps`` commanded steps (driving, turning while driving, turning in place, still),
    each step's wheel errors drawn from ``TRUE``; the window's forward/heading errors are their sums."""
    rng = np.random.default_rng(seed)
    kind = rng.integers(0, 4, size=n)
    v = np.where(kind == 3, 0.0, np.where(kind == 2, 0.0, rng.uniform(0.05, 0.2, n)))
    w = np.where(kind == 0, 0.0, np.where(kind == 3, 0.0, rng.uniform(-0.6, 0.6, n)))
    dt = 0.05
    ds_l = np.repeat(((v - 0.5 * B * w) * dt)[:, None], steps, axis=1)
    ds_r = np.repeat(((v + 0.5 * B * w) * dt)[:, None], steps, axis=1)
    e = TRUE.sample(rng, ds_l, ds_r)
    S, TH, TI = step_terms(ds_l, ds_r, B)
    return {"es": 0.5 * (e[..., 0] + e[..., 1]).sum(1), "eth": ((e[..., 1] - e[..., 0]) / B).sum(1),
            "S": S.sum(1), "TH": TH.sum(1), "TI": TI.sum(1)}


def test_fit_recovers_known_parameters():
    w = merge([simulated_windows(1), simulated_windows(2)])
    fit = fit_forward_heading(w)
    for key in FORWARD_HEADING_KEYS:
        assert fit[key] == pytest.approx(getattr(TRUE, key), rel=0.08), key
    assert fit["trimmed_forward"] < 0.01 and fit["trimmed_heading"] < 0.01


def test_held_out_windows_score_one_and_a_halved_model_four():
    fit = fit_forward_heading(simulated_windows(5))
    z = window_z(fit, simulated_windows(6))
    assert z["forward"] == pytest.approx(1.0, abs=0.15) and z["heading"] == pytest.approx(1.0, abs=0.15)
    half = {k: 0.5 * fit[k] for k in FORWARD_HEADING_KEYS}
    assert window_z(half, simulated_windows(6))["heading"] == pytest.approx(4.0, rel=0.15)


def test_too_few_windows_is_an_error():
    w = {k: v[:5] for k, v in simulated_windows(1).items()}
    with pytest.raises(ValueError, match="windows with motion"):
        fit_forward_heading(w)
    with pytest.raises(ValueError, match="'TI'"):
        fit_forward_heading({k: v for k, v in simulated_windows(1).items() if k != "TI"})
