"""Grip awareness, as a robot engineer would specify it: what a foot's hold estimate reads, when a foot
counts as lost, how the hold-force guard grades a pull, and how the active hold check tells a holding
foot from a loose one."""

from __future__ import annotations

import numpy as np
import pytest

from controller.backend import GripperState
from controller.planning.ik_kernel import limb_constants
from controller.robot.model import RobotModel
from controller.runtime import check_kernel
from controller.runtime.grip import CheckVerdict, GripParams, HoldCheck, HoldEstimator, HoldStatus
from controller.runtime.grip_kernel import foot_forces
from controller.runtime.monitor import Reaction
from controller.runtime.recovery import rigid_fit

H = GripperState.HOLDING
DT = 0.002


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="module")
def stance(model: RobotModel) -> np.ndarray:
    return model.ik(model.nominal_feet_base(0.14, 0.14, 0.11))


def estimator(model: RobotModel, **kw) -> HoldEstimator:
    return HoldEstimator(GripParams(**kw), model.limbs, limb_constants(model.limb_geometry)[0], DT)


def efforts_for(model: RobotModel, q: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Joint torques that hold ``forces`` (4, 3) at the feet, from Pinocchio's Jacobians (tau = J^T f)."""
    J = model.dynamics(model.configuration(q)).J_m
    return np.concatenate([J[i].T @ forces[i] for i in range(4)])


def test_foot_force_and_jacobian_from_efforts_match_pinocchio(model, stance):
    rng = np.random.default_rng(3)
    geom = limb_constants(model.limb_geometry)[0]
    for _ in range(20):
        q = stance + rng.normal(0.0, 0.25, 12)
        f = rng.normal(0.0, 0.5, (4, 3))
        raw, filt, pull, primed = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4), np.zeros(4, np.bool_)
        jac = np.zeros((4, 3, 3))
        foot_forces(q, efforts_for(model, q, f), geom, 1.0, np.tile([0.0, 0.0, 1.0], (4, 1)), raw, filt, pull,
                    primed, jac)
        np.testing.assert_allclose(raw, f, atol=1e-9)
        np.testing.assert_allclose(jac, model.dynamics(model.configuration(q)).J_m, atol=1e-12)


def test_pull_counts_as_the_detachment_rule_does(model, stance):
    """Away from the surface the whole force pulls; pressed into it, only the shear along it can slip."""
    geom = limb_constants(model.limb_geometry)[0]
    f = np.array([[0.3, 0.0, 0.4], [0.3, 0.0, -0.4], [0.0, 0.0, -0.8], [0.0, 0.0, 0.0]])
    raw, filt, pull, primed = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4), np.zeros(4, np.bool_)
    foot_forces(stance, efforts_for(model, stance, f), geom, 1.0, np.tile([0.0, 0.0, 1.0], (4, 1)),
                raw, filt, pull, primed, np.zeros((4, 3, 3)))
    np.testing.assert_allclose(pull, [0.5, 0.3, 0.0, 0.0], atol=1e-9)


def test_a_singular_limb_gives_no_estimate_rather_than_a_wrong_one(model):
    geom = limb_constants(model.limb_geometry)[0]
    q = np.zeros(12)  # every knee straight: the limb cannot push along itself
    raw, filt, pull, primed = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4), np.zeros(4, np.bool_)
    foot_forces(q, np.ones(12), geom, 1.0, np.tile([0.0, 0.0, 1.0], (4, 1)), raw, filt, pull, primed,
                np.zeros((4, 3, 3)))
    assert np.isnan(raw).all() and not primed.any()


def test_a_supporting_foot_whose_gripper_reports_empty_is_lost_that_cycle(model, stance):
    g = estimator(model)
    for i in range(4):
        g.support(i, True, 0.0, "held")
    tau = np.zeros(12)
    g.update(0.0, stance, tau, (H, H, H, H), moving=True, phase="swing")
    assert g.lost == [] and g.new_losses == []
    g.update(0.002, stance, tau, (H, H, H, GripperState.EMPTY), moving=True, phase="swing")
    assert g.lost == [3]
    assert [(x.limb, x.phase, x.cause) for x in g.new_losses] == [("rf", "swing", "gripper reports empty")]
    g.update(0.004, stance, tau, (H, H, H, GripperState.EMPTY), moving=True, phase="swing")
    assert g.new_losses == [] and len(g.losses) == 1  # found once, not every cycle


def test_a_released_foot_is_not_judged(model, stance):
    g = estimator(model)
    g.support(0, True, 0.0, "held")
    g.support(1, False, 0.0, "released")
    g.update(0.0, stance, np.zeros(12), (H, GripperState.OPEN, H, H), moving=True, phase="swing")
    assert g.lost == [] and g.status[1] is HoldStatus.FREE


def test_a_foot_that_carries_nothing_while_the_robot_moves_is_suspect_not_lost(model, stance):
    p = GripParams(suspect_s=0.1, no_load_n=0.012)
    g = estimator(model, suspect_s=p.suspect_s, no_load_n=p.no_load_n)
    g.support(0, True, 0.0, "held")
    loaded = efforts_for(model, stance, np.array([[0.05, 0.0, 0.0]] * 4))
    t = 0.0
    for _ in range(100):  # carrying 0.05 N: holding
        g.update(t, stance, loaded, (H,) * 4, moving=True, phase="swing")
        t += DT
    assert g.status[0] is HoldStatus.HOLDING
    quiet_from = t
    while t < quiet_from + 0.3:  # then nothing, at rest: no verdict (a standing foot carries nothing)
        g.update(t, stance, np.zeros(12), (H,) * 4, moving=False, phase="base_move")
        t += DT
    assert g.status[0] is HoldStatus.HOLDING
    moving_from = t
    while g.status[0] is HoldStatus.HOLDING and t < moving_from + 1.0:
        g.update(t, stance, np.zeros(12), (H,) * 4, moving=True, phase="swing")
        t += DT
    assert g.status[0] is HoldStatus.SUSPECT and g.lost == []
    assert t - moving_from == pytest.approx(p.suspect_s, abs=2 * DT)
    g.confirm(0, "resisted the check")
    assert g.status[0] is HoldStatus.HOLDING


@pytest.mark.parametrize("pull_n, level", [(0.40, Reaction.NORMAL), (0.50, Reaction.WARN), (0.58, Reaction.WARN),
                                            (0.60, Reaction.SLOW), (0.71, Reaction.SLOW), (0.73, Reaction.STOP)])
def test_the_guard_grades_the_largest_pull_against_fractions_of_the_holding_force(model, stance, pull_n, level):
    """0.9 N holding force, warn 0.5, slow 0.65, stop 0.8 of it: 0.45, 0.585 and 0.72 N."""
    g = estimator(model, filter_hz=500.0)
    for i in range(4):
        g.support(i, True, 0.0, "held")
    f = np.zeros((4, 3))
    f[2] = [0.0, 0.0, pull_n]  # rh pulled straight away from the surface
    tau = efforts_for(model, stance, f)
    for k in range(20):
        g.update(k * DT, stance, tau, (H,) * 4, moving=False, phase="base_move")
    assert g.level is level
    assert g.max_pull_n == pytest.approx(pull_n, rel=1e-6)
    if level is not Reaction.NORMAL:
        assert g.events[-1].limb == "rh"


def test_the_guard_holds_its_level_for_hold_s_after_the_pull_falls(model, stance):
    g = estimator(model, filter_hz=500.0, hold_s=0.3)
    for i in range(4):
        g.support(i, True, 0.0, "held")
    f = np.zeros((4, 3))
    f[0] = [0.0, 0.0, 0.8]
    hard, none = efforts_for(model, stance, f), np.zeros(12)
    t = 0.0
    for _ in range(10):
        g.update(t, stance, hard, (H,) * 4, moving=False, phase="base_move")
        t += DT
    assert g.level is Reaction.STOP
    dropped = t
    while g.level is Reaction.STOP and t < dropped + 2.0:
        g.update(t, stance, none, (H,) * 4, moving=False, phase="base_move")
        t += DT
    assert g.level is Reaction.NORMAL
    assert t - dropped == pytest.approx(0.3, abs=0.02)


def test_with_the_guard_off_nothing_is_graded(model, stance):
    g = estimator(model, guard=False, filter_hz=500.0)
    g.support(0, True, 0.0, "held")
    f = np.zeros((4, 3))
    f[0] = [0.0, 0.0, 2.0]
    g.update(0.0, stance, efforts_for(model, stance, f), (H,) * 4, moving=False, phase="swing")
    assert g.level is Reaction.NORMAL and g.events == []


def run_check(model, stance, stiffness_n_m: dict[int, float], params: GripParams) -> tuple[HoldCheck, float, float]:
    """Drive a HoldCheck against feet that resist the draw with the given stiffness (0: loose)."""
    check = HoldCheck(params, 12)
    feet = model.feet_in_base(stance)
    J = model.dynamics(model.configuration(stance)).J_m
    force = np.zeros((4, 3))
    limbs = [0, 1, 2]
    check.start(0.0, limbs, feet, J, force, limbs)
    t, peak, verdict_t = 0.0, 0.0, None
    while check.active and t < 5.0:
        t += DT
        for i in limbs:  # the foot's displacement from its joints' offset, and what its hold answers
            dp = J[i] @ check.offset_rad[3 * i:3 * i + 3]
            force[i] = stiffness_n_m[i] * dp
            peak = max(peak, float(np.linalg.norm(force[i])))
        if check.update(t, force):
            verdict_t = t
    return check, peak, verdict_t


def test_the_hold_check_draws_a_holding_foot_only_until_it_resists(model, stance):
    p = GripParams(pull_check_m=0.001, pull_check_s=0.2, pull_check_min_n=0.04)
    check, peak, verdict_t = run_check(model, stance, {0: 300.0, 1: 300.0, 2: 300.0}, p)
    assert all(r >= p.pull_check_min_n for r in check.resisted_n.values())
    # the draw grows only while the resistance is confirmed over its window of samples (at most at the
    # quintic blend's steepest, 15/8 of the mean rate)
    assert peak < p.pull_check_min_n + 300.0 * p.pull_check_m * DT / p.pull_check_s * 15 / 8 * (p.check_window + 3)
    assert verdict_t < p.pull_check_s  # 0.04 N at 300 N/m is 0.13 mm: well before the full draw


def test_the_hold_check_finds_a_loose_foot_once_it_is_drawn_the_whole_way(model, stance):
    p = GripParams(pull_check_m=0.001, pull_check_s=0.2, pull_check_min_n=0.04)
    check, _, verdict_t = run_check(model, stance, {0: 300.0, 1: 0.0, 2: 300.0}, p)
    assert check.resisted_n[1] < p.pull_check_min_n
    assert check.resisted_n[0] >= p.pull_check_min_n and check.resisted_n[2] >= p.pull_check_min_n
    assert verdict_t == pytest.approx(p.pull_check_s, abs=2 * DT)
    assert not check.offset_rad.any()  # every draw let go at the end


def test_the_hold_check_draws_along_the_support_toward_its_centroid(model, stance):
    p = GripParams(pull_check_m=0.001)
    check = HoldCheck(p, 12)
    feet = model.feet_in_base(stance)
    J = model.dynamics(model.configuration(stance)).J_m
    check.start(0.0, [0, 1, 2, 3], feet, J, np.zeros((4, 3)), [0, 1, 2, 3])
    draws = np.array([J[i] @ check._dq[3 * i:3 * i + 3] for i in range(4)])
    centre = feet.mean(axis=0)
    for i in range(4):
        d = centre - feet[i]
        d[2] = 0.0
        np.testing.assert_allclose(draws[i], 0.001 * d / np.linalg.norm(d), atol=1e-12)
    np.testing.assert_allclose(draws.sum(axis=0), 0.0, atol=1e-12)  # the pattern sums to zero


def test_rigid_fit_recovers_a_known_base_pose():
    rng = np.random.default_rng(1)
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    angle = 0.4
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    t = np.array([0.1, -0.2, 0.3])
    pts = rng.normal(size=(3, 3)) * 0.15
    R_fit, t_fit = rigid_fit(pts, pts @ R.T + t)
    np.testing.assert_allclose(R_fit, R, atol=1e-12)
    np.testing.assert_allclose(t_fit, t, atol=1e-12)


def test_a_pull_the_plan_did_not_predict_slows_the_motion_earlier_than_its_size_alone_would(model, stance):
    """Measured minus predicted: 0.5 N on a foot is a warning when the plan predicted 0.45 N of it, but
    the motion slows when the plan predicted none of it (it is off its plan)."""
    f = np.zeros((4, 3))
    f[0] = [0.0, 0.0, 0.5]  # pulled away from the surface: all of it counts
    levels = {}
    for predicted in (0.45, 0.0):
        g = estimator(model, filter_hz=500.0)
        g.support(0, True, 0.0, "held")
        g.predicted_n[:] = np.nan
        g.predicted_n[0] = predicted
        g.update(0.0, stance, efforts_for(model, stance, f), (H,) * 4, moving=False, phase="swing")
        levels[predicted] = g.level
    assert levels[0.45] is Reaction.WARN and levels[0.0] is Reaction.SLOW


def test_a_held_foots_draw_stops_where_it_resisted_while_a_loose_one_is_drawn_on(model, stance):
    """The draw is added to the smoothed command as it is, not smoothed again: the foot that held stays
    exactly where its window filled (no overshoot that would pull its hold harder), the loose one goes on."""
    p = GripParams(pull_check_m=0.001, pull_check_s=0.2, pull_check_min_n=0.04)
    check = HoldCheck(p, 12)
    feet = model.feet_in_base(stance)
    J = model.dynamics(model.configuration(stance)).J_m
    force = np.zeros((4, 3))
    check.start(0.0, [0, 1], feet, J, force, [0, 1, 2, 3])
    stiff = {0: 300.0, 1: 0.0}
    t, held_at = 0.0, None
    trace = []
    while check.judging and t < 1.0:
        t += DT
        for i in (0, 1):
            force[i] = stiff[i] * (J[i] @ check.offset_rad[3 * i:3 * i + 3])
        check.update(t, force)
        trace.append(check.offset_rad.copy())
        if held_at is None and check._flags[0, check_kernel.PASSED]:  # foot 0 passed this cycle
            held_at = len(trace) - 1
    trace = np.array(trace)
    assert held_at is not None
    np.testing.assert_array_equal(trace[held_at:, 0:3], np.broadcast_to(trace[held_at, 0:3], trace[held_at:, 0:3].shape))
    assert np.linalg.norm(trace[-1, 3:6]) > 2 * np.linalg.norm(trace[held_at, 3:6])  # the loose foot drawn on
    assert check.verdicts == {0: CheckVerdict.HELD, 1: CheckVerdict.LOOSE}
