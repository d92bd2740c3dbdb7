"""``predict_steps``: a run of predictions on floats, bit for bit what ``predict`` after ``predict`` gives."""

import copy

import numpy as np
import pytest

from ekfslam_edu import EKFSLAM
from ekfslam_edu.filter.bias import BiasBlock
from ekfslam_edu.filter.build import make_filter
from ekfslam_edu.filter.linearisation import FirstEstimates, RightInvariant
from ekfslam_edu.filter.spec import FilterSpec
from ekfslam_edu.models import measurement
from ekfslam_edu.models.coloured_noise import ColouredRangeBearing
from ekfslam_edu.models.noise import RangeBearing, WheelSlip
from ekfslam_edu.models.odometry_noise import ForwardHeading, GateRecovery
from ekfslam_edu.runs.events import FRAME, POSE, PREDICT
from ekfslam_edu.runs.loop import drive

SENSOR = RangeBearing(0.02, 0.05, 0.01, 0.01)
FORWARD_HEADING = ForwardHeading(0.1, 0.05, 0.09, 0.1)
SPECS = {
    "ekf, wheel slip": FilterSpec(odometry=WheelSlip(0.05), sensor=SENSOR),
    "fej, forward-heading": FilterSpec(odometry=FORWARD_HEADING, sensor=SENSOR, linearisation=FirstEstimates),
    "invariant, coloured, recovery": FilterSpec(
        odometry=FORWARD_HEADING, sensor=SENSOR, linearisation=RightInvariant,
        coloured=ColouredRangeBearing(0.8, 14.0, 0.5, 27.0), recovery=GateRecovery(10, 0.2, 0.17, 3)),
    "wheel biases (step by step)": FilterSpec(odometry=WheelSlip(0.05), sensor=SENSOR,
                                              bias=BiasBlock((0.01, 0.01, 0.01, 0.01, 0.01, 0.01))),
}
WORLD = {10 + i: np.array([np.cos(i), np.sin(i)]) * (1.0 + 0.3 * i) for i in range(6)}


def steps(rng, n, in_place=0.2):
    """Wheel steps with some in-place turns and standing still, and their times."""
    ds_l, ds_r = rng.normal(0.02, 0.015, n), rng.normal(0.02, 0.015, n)
    turn = rng.random(n) < in_place
    ds_r[turn] = -ds_l[turn]
    ds_l[::17] = ds_r[::17] = 0.0
    return ds_l, ds_r, rng.uniform(0.01, 0.3, n)


def observe(f, rng, truth_pose):
    for mid, m in WORLD.items():
        z = measurement.observe(truth_pose, m)[0] + rng.normal(0, [0.02, 0.01])
        f.update(mid, *z)


def pair(spec_name):
    f = make_filter(SPECS[spec_name], (0.1, -0.2, 0.3), 0.3, pose_cov=np.diag([1e-3, 2e-3, 1e-4]))
    observe(f, np.random.default_rng(5), np.array([0.1, -0.2, 0.3]))
    return f, copy.deepcopy(f)


def step_by_step(f, ds_l, ds_r, dt):
    poses, covs = [f.pose], [f.pose_cov]
    for a, b, t in zip(ds_l, ds_r, dt if dt is not None else [None] * len(ds_l), strict=True):
        f.predict(a, b, t)
        poses.append(f.pose)
        covs.append(f.pose_cov)
    return np.array(poses), np.array(covs)


def same_filter(a, b):
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    assert a.landmark_ids == b.landmark_ids
    assert getattr(a, "time", None) == getattr(b, "time", None)


@pytest.mark.parametrize("spec_name", SPECS)
def test_a_run_of_steps_is_bit_identical_to_predict_after_predict(spec_name):
    rng = np.random.default_rng(1)
    fast, slow = pair(spec_name)
    for rounds in range(4):                       # runs between updates, the pending sum carried across
        ds_l, ds_r, dt = steps(rng, 60 + 30 * rounds)
        dt = None if rounds == 2 else dt               # a run without times too
        poses, covs = fast.predict_steps(ds_l, ds_r, dt)
        ref_poses, ref_covs = step_by_step(slow, ds_l, ds_r, dt)
        np.testing.assert_array_equal(poses, ref_poses)
        np.testing.assert_array_equal(covs, ref_covs)
        same_filter(fast, slow)
        z_pose = fast.pose
        observe(fast, np.random.default_rng(rounds), z_pose)
        observe(slow, np.random.default_rng(rounds), z_pose)
        same_filter(fast, slow)
    if isinstance(fast.linearisation, FirstEstimates):
        np.testing.assert_array_equal(fast.linearisation.propagated_position, slow.linearisation.propagated_position)


def test_without_landmarks_and_with_no_step_the_pose_is_recorded_as_it_is():
    f = EKFSLAM((1.0, 2.0, 3.0), np.diag([1e-3, 2e-3, 3e-4]), wheelbase=0.3, k=0.05, k_r=0.02, k_phi=0.05)
    poses, covs = f.predict_steps([], [])
    np.testing.assert_array_equal(poses, [f.pose])
    np.testing.assert_array_equal(covs, [f.pose_cov])
    g = copy.deepcopy(f)
    ds_l, ds_r, _ = steps(np.random.default_rng(2), 50)
    poses, covs = f.predict_steps(ds_l, ds_r)
    np.testing.assert_array_equal(poses, step_by_step(g, ds_l, ds_r, None)[0])
    same_filter(f, g)


def test_a_bad_step_is_refused_as_predict_refuses_it_after_the_steps_before_it():
    fast, slow = pair("ekf, wheel slip")
    ds_l, ds_r, dt = steps(np.random.default_rng(3), 40)
    ds_l[25] = np.inf
    with pytest.raises(ValueError) as fast_error:
        fast.predict_steps(ds_l, ds_r, dt)
    for k in range(25):
        slow.predict(ds_l[k], ds_r[k], dt[k])
    with pytest.raises(ValueError) as slow_error:
        slow.predict(ds_l[25], ds_r[25], dt[25])
    assert str(fast_error.value) == str(slow_error.value)
    same_filter(fast, slow)
    dt[3] = -1.0
    with pytest.raises(ValueError, match="dt"):
        fast.predict_steps(ds_l[:10], ds_r[:10], dt[:10])
    with pytest.raises(ValueError, match="one entry per step"):
        fast.predict_steps(ds_l[:10], ds_r[:9])


def test_a_cross_term_that_cannot_wait_is_applied_at_its_step_as_predict_applies_it():
    fast, slow = pair("ekf, wheel slip")
    for f in (fast, slow):         # maxima of |Σ_ξm|, |Σ_θm| that make the pending sum unsafe at the first step
        f._cross_bound = (1.797e308, 1e308)
    ds_l, ds_r, dt = steps(np.random.default_rng(4), 30)
    poses, covs = fast.predict_steps(ds_l, ds_r, dt)
    ref_poses, ref_covs = step_by_step(slow, ds_l, ds_r, dt)
    np.testing.assert_array_equal(poses, ref_poses)
    np.testing.assert_array_equal(covs, ref_covs)
    same_filter(fast, slow)


def test_a_subclass_with_its_own_predict_is_stepped_through_it():
    class Counting(EKFSLAM):
        calls = 0

        def predict(self, ds_l, ds_r, dt=None):
            Counting.calls += 1
            super().predict(ds_l, ds_r, dt)

    f = Counting(wheelbase=0.3, k=0.05, k_r=0.02, k_phi=0.05)
    f.predict_steps(*steps(np.random.default_rng(6), 12)[:2])
    assert Counting.calls == 12


def test_cov_steps_is_cov_unchecked_bit_for_bit():
    rng = np.random.default_rng(7)
    ds_l, ds_r, dt = steps(rng, 500, in_place=0.4)
    for model in (WheelSlip(0.05), FORWARD_HEADING.bound(0.3)):
        np.testing.assert_array_equal(model.cov_steps(ds_l, ds_r, dt),
                                      [model.cov_unchecked(a, b, t) for a, b, t in zip(ds_l, ds_r, dt, strict=True)])


class OneAtATime:
    """A filter's face without ``predict_steps`` (a learner's own filter): the loop reads it step by step."""

    def __init__(self, f):
        self.f = f

    def __getattr__(self, name):
        if name == "predict_steps":
            raise AttributeError(name)
        return getattr(self.f, name)


@pytest.mark.parametrize("spec_name", SPECS)
def test_the_loop_records_the_same_run_with_and_without_runs_of_steps(spec_name):
    rng = np.random.default_rng(8)
    events = [(POSE, 0.0)]
    t = 0.0
    for k in range(300):
        ds_l, ds_r, dt = (float(v[0]) for v in steps(rng, 1))
        t += dt
        events.append((PREDICT, ds_l, ds_r, dt) if k % 50 != 7 else (PREDICT, ds_l, ds_r))
        if k % 40 == 39:
            obs = [(mid, *measurement.observe(np.zeros(3), m)[0]) for mid, m in WORLD.items()]
            events.append((FRAME, obs, [o[0] for o in obs], t))
        if k % 3:
            events.append((POSE, t))
    fast, slow = pair(spec_name)
    a, b = drive(fast, events), drive(OneAtATime(slow), events)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.pose_covs, b.pose_covs)
    np.testing.assert_array_equal(a.pose_t, b.pose_t)
    assert a.poses.shape == (1 + sum(1 for k in range(300) if k % 3), 3)
    same_filter(fast, slow)
