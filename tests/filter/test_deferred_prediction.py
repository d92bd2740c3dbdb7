"""The prediction's deferred robot-map block: k encoder steps applied as one product, seen current by every read."""

import copy

import numpy as np
import pytest

from ekfslam_edu import EKFSLAM
from ekfslam_edu.filter.linearisation import FirstEstimates, RightInvariant, Standard
from ekfslam_edu.models import measurement
from ekfslam_edu.models.noise import RangeBearing, WheelSlip

PARAMS = dict(wheelbase=0.3, k=0.05, k_r=0.02, k_phi=0.05, sigma_r_min=0.01, sigma_phi_min=0.01)


def immediate(f):
    """The same filter with every prediction's Σ_ξm product applied at once (the pre-deferral behaviour)."""
    f._defer_cross = lambda *args: False
    return f


def make(linearisation=Standard):
    return EKFSLAM.from_models((0.0, 0.0, 0.1), np.eye(3) * 1e-3, wheelbase=PARAMS["wheelbase"],
                               odometry=WheelSlip(PARAMS["k"]), sensor=RangeBearing(0.02, 0.05, 0.01, 0.01),
                               linearisation=linearisation)


def drive(filters, seed=0, steps=400, every=25, read=None):
    """Identical random predictions to every filter, and every ``every`` steps an observation of each of 8
    landmarks in range (so runs of up to ``every`` predictions wait between reads). ``read(f)`` after each step."""
    rng = np.random.default_rng(seed)
    world = {10 + i: rng.uniform(-3, 3, 2) for i in range(8)}
    truth = np.array([0.0, 0.0, 0.1])
    for step in range(steps):
        ds_l, ds_r = rng.normal(0.02, 0.015), rng.normal(0.02, 0.015)
        for f in filters:
            f.predict(ds_l, ds_r, 0.05)
        truth = truth + np.array([0.5 * (ds_l + ds_r) * np.cos(truth[2]),
                                  0.5 * (ds_l + ds_r) * np.sin(truth[2]), (ds_r - ds_l) / 0.3])
        if step % every == every - 1:
            for mid, m in world.items():
                z = measurement.observe(truth, m)[0] + rng.normal(0, [0.02, 0.01])
                for f in filters:
                    f.update(mid, *z)
        if read is not None:
            for f in filters:
                read(f)


@pytest.mark.parametrize("linearisation", [Standard, FirstEstimates, RightInvariant])
def test_deferred_and_immediate_products_give_the_same_filter(linearisation):
    deferred, now = make(linearisation), immediate(make(linearisation))
    drive([deferred, now])
    scale = np.abs(now.cov).max()
    assert np.abs(deferred.cov - now.cov).max() <= 1e-12 * scale        # round-off of the summed g only
    assert np.abs(deferred.mean - now.mean).max() <= 1e-12
    assert deferred.landmark_ids == now.landmark_ids


def test_the_product_really_waits_and_every_view_sees_it_applied():
    f = make()
    drive([f], steps=30)                                   # the map exists; 5 predictions since the last update
    assert f._pending is not None                          # the cross block is waiting ...
    reference = immediate(make())
    drive([reference], steps=30)
    assert np.array_equal(f.pose_cov, reference.pose_cov)  # ... the pose block never does
    twin = copy.deepcopy(f)                                # a copy made while it waits carries the sum
    assert np.abs(twin.cov - reference.cov).max() <= 1e-12 * np.abs(reference.cov).max()
    mid = f.landmark_ids[3]
    z_hat, S = f.predicted_observation(mid)
    z_ref, S_ref = reference.predicted_observation(mid)
    assert np.allclose(S, S_ref, rtol=1e-12, atol=0) and np.allclose(z_hat, z_ref, rtol=0, atol=1e-15)
    assert f._pending is None                              # the association's read applied it
    assert f.cov.tobytes() == twin.cov.tobytes()           # and the view had shown exactly that


def test_reading_the_views_between_predictions_leaves_the_run_bit_identical():
    def read(f):                                           # what a recorder or a plot reads after every step
        _ = f.cov, f.pose_cov, f.mean, f.landmarks
        if f.landmark_ids:
            f.landmark_cov(f.landmark_ids[0])

    read_every_step, never_read = make(), make()
    drive([read_every_step], read=read)
    drive([never_read])
    assert read_every_step.cov.tobytes() == never_read.cov.tobytes()
    assert read_every_step.mean.tobytes() == never_read.mean.tobytes()


def test_a_removed_landmark_and_a_new_one_while_waiting_keep_the_blocks_right():
    f, ref = make(), immediate(make())
    drive([f, ref], steps=30)
    for g in (f, ref):
        g.predict(0.03, 0.04, 0.05)
        g.remove_landmark(g.landmark_ids[2])               # reads Σ: the wait ends first
        g.predict(0.03, 0.02, 0.05)
        g.update(99, 1.2, 0.4)                             # a new landmark's Σ_mx uses the current Σ_ξ·
        g.predict(0.01, 0.02, 0.05)
    assert np.abs(f.cov - ref.cov).max() <= 1e-12 * np.abs(ref.cov).max()
    assert f.landmark_ids == ref.landmark_ids
