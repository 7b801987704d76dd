"""The predictive guard's physics: what the holds must carry for a planned motion at 1e-6 g, against
Newton (the robot's total mass from Pinocchio, a known base acceleration) and the detachment rule."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controller.planning.pull_prediction import PullPrediction, detachment_pull, predict_pulls
from controller.planning.step import Trajectory
from controller.robot.model import RobotModel
from controller.runtime.grip import GripParams
from controller.runtime.grip_policy import GripPolicy

DT = 0.002


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel()


def accelerating_base(model: RobotModel, a_m_s2: np.ndarray, duration_s: float = 0.5) -> Trajectory:
    """Joints fixed in the nominal stance, the base accelerating uniformly from rest."""
    joints = model.ik(model.nominal_feet_base(0.14, 0.14, 0.11))
    t = np.arange(0.0, duration_s + 1e-12, DT)
    pos = 0.5 * np.outer(t * t, a_m_s2)
    return Trajectory(DT, np.tile(joints, (len(t), 1)), np.zeros((len(t), 12)), pos, np.tile([0, 0, 0, 1.0], (len(t), 1)))


def test_the_holds_carry_the_robots_mass_times_its_planned_acceleration(model):
    a = np.array([0.02, -0.01, 0.0])
    pred = predict_pulls(model, accelerating_base(model, a), [0, 1, 2, 3], np.tile([0.0, 0.0, 1.0], (4, 1)))
    mass = pin.computeTotalMass(model.pinocchio_model)
    middle = pred.force_n[2:-2]  # away from the differencing at the ends
    # the rock pushes the robot with m a; the robot pushes the rock with -m a, shared among the feet
    np.testing.assert_allclose(middle.sum(axis=1), np.tile(-mass * a, (len(middle), 1)), rtol=1e-6, atol=1e-9)


def test_slowing_a_motion_by_r_scales_its_predicted_pulls_by_r_squared(model):
    traj = accelerating_base(model, np.array([0.0, 0.0, 0.05]))
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    full = predict_pulls(model, traj, [0, 1, 2, 3], normals)
    half = predict_pulls(model, traj, [0, 1, 2, 3], normals, time_scale=0.5)
    np.testing.assert_allclose(half.peak_n, 0.25 * full.peak_n, rtol=1e-9)


def test_the_detachment_rule_counts_a_pull_whole_and_a_press_by_its_shear():
    n = np.array([[0.0, 0.0, 1.0]] * 3)
    f = np.array([[0.3, 0.0, 0.4], [0.3, 0.0, -0.4], [0.0, 0.0, -0.8]])
    np.testing.assert_allclose(detachment_pull(f, n), [0.5, 0.3, 0.0])


def prediction(peak_n: float) -> PullPrediction:
    return PullPrediction(t_s=np.array([0.0]), pull_n=np.array([[peak_n, 0.0, 0.0, 0.0]]),
                          peak_n=np.array([peak_n, 0.0, 0.0, 0.0]))


def test_a_motion_predicted_under_the_stop_fraction_runs_at_its_pace():
    policy = GripPolicy(GripParams(), 4, DT)
    assert policy.retime(prediction(0.8 * 0.9 - 1e-6), "swing") == (1.0, "")


def test_a_motion_predicted_past_the_stop_fraction_is_slowed_to_the_warn_fraction():
    p = GripParams()
    rate, why = GripPolicy(p, 4, DT).retime(prediction(1.2), "swing")
    assert why == "" and rate < 1.0
    assert 1.2 * rate ** 2 == pytest.approx(p.warn_fraction * p.holding_force_n)


def test_a_motion_that_would_need_too_slow_a_clock_is_refused_by_name():
    rate, why = GripPolicy(GripParams(predict_min_rate=0.25), 4, DT).retime(prediction(20.0), "base move")
    assert rate < 0.25 and why.startswith("predictive guard: the base move is predicted to pull foot 0 20.000 N")


def test_with_the_predictive_guard_off_nothing_is_retimed():
    assert GripPolicy(GripParams(predict=False), 4, DT).retime(prediction(20.0), "swing") == (1.0, "")


def test_the_prediction_at_a_time_is_its_nearest_earlier_sample_on_an_even_grid_with_a_short_last_step():
    t = np.array([0.0, 0.02, 0.04, 0.06, 0.07])  # the motion's end closes the grid early
    pulls = np.arange(5.0)[:, None] * np.ones((1, 4))
    pred = PullPrediction(t_s=t, pull_n=pulls, peak_n=pulls.max(axis=0))
    out = np.zeros(4)
    for when in (-1.0, 0.0, 0.019999, 0.02, 0.05, 0.0650, 0.0699, 0.07, 0.5):
        pred.at(when, out)
        expected = min(max(int(np.searchsorted(t, when, side="right")) - 1, 0), 4)
        np.testing.assert_array_equal(out, pulls[expected])
