"""Kinematics of the model against independent references: pybullet's FK, finite differences, closed forms."""

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from controller.errors import JointLimitError, UnreachableError
from controller.robot.describe import URDF_PATH

RNG_SEED = 7


def random_joints(model, rng, n=None):
    shape = (12,) if n is None else (n, 12)
    return rng.uniform(model.lower_rad, model.upper_rad, size=shape)


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


@pytest.fixture(scope="module")
def bullet():
    cid = p.connect(p.DIRECT)
    body = p.loadURDF(str(URDF_PATH), flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
    index = {p.getJointInfo(body, j, physicsClientId=cid)[1].decode(): j
             for j in range(p.getNumJoints(body, physicsClientId=cid))}
    links = {p.getJointInfo(body, j, physicsClientId=cid)[12].decode(): j
             for j in range(p.getNumJoints(body, physicsClientId=cid))}
    yield cid, body, index, links
    p.disconnect(cid)


def test_feet_match_pybullet_for_random_poses(model, bullet):
    cid, body, index, links = bullet
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(25):
        joints = random_joints(model, rng)
        pos, quat = rng.uniform(-1, 1, 3), random_quat(rng)
        # pybullet places the base by its inertial frame, which it rotates to the principal axes of
        # HubRobo's non-diagonal base inertia: compose the URDF base frame with that local frame
        local_pos, local_orn = p.getDynamicsInfo(body, -1, physicsClientId=cid)[3:5]
        inertial = p.multiplyTransforms(pos.tolist(), quat.tolist(), local_pos, local_orn)
        p.resetBasePositionAndOrientation(body, *inertial, physicsClientId=cid)
        for name, angle in zip(model.joint_names, joints):
            p.resetJointState(body, index[name], float(angle), physicsClientId=cid)
        theirs = np.array([p.getLinkState(body, links[f], computeForwardKinematics=True,
                                          physicsClientId=cid)[4] for f in model.foot_frames])
        ours = model.feet_in_world(model.configuration(joints, pos, quat))
        np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_palm_sphere_centres_match_pybullets_foot_links(model, bullet):
    """The palm sphere sits on the tibia axis behind the foot point: its centre is where pybullet puts
    the foot link's centre of mass (the URDF places both at the sphere's centre)."""
    cid, body, index, links = bullet
    rng = np.random.default_rng(RNG_SEED + 1)
    local_pos, local_orn = p.getDynamicsInfo(body, -1, physicsClientId=cid)[3:5]
    p.resetBasePositionAndOrientation(body, *p.multiplyTransforms([0, 0, 0], [0, 0, 0, 1], local_pos, local_orn),
                                      physicsClientId=cid)
    for _ in range(10):
        joints = random_joints(model, rng)
        for name, angle in zip(model.joint_names, joints):
            p.resetJointState(body, index[name], float(angle), physicsClientId=cid)
        for i, (limb, frame) in enumerate(zip(model.limbs, model.foot_frames)):
            theirs = p.getLinkState(body, links[frame], computeForwardKinematics=True, physicsClientId=cid)[0]
            np.testing.assert_allclose(model.palm_centres_base(limb, joints[3 * i:3 * i + 3]), theirs, atol=1e-6)


def test_closed_form_fk_agrees_with_pinocchio(model):
    rng = np.random.default_rng(RNG_SEED)
    joints = random_joints(model, rng, 50)
    for k in range(50):
        feet = model.feet_in_base(joints[k])
        for i, limb in enumerate(model.limbs):
            np.testing.assert_allclose(model.limb_fk(limb, joints[k, 3 * i:3 * i + 3]), feet[i], atol=1e-12)


def test_ik_round_trips_fk_over_the_workspace(model):
    """Every posture within the joint limits: IK(FK(angles)) reaches the same foot position, and where
    the foot is outward of the yaw axis (the nominal branch) it finds the very same angles."""
    rng = np.random.default_rng(RNG_SEED)
    joints = random_joints(model, rng, 2000)
    for i, limb in enumerate(model.limbs):
        g = model.limb_geometry[i]
        angles = joints[:, 3 * i:3 * i + 3]
        feet = model.limb_fk(limb, angles)
        solved, feasible = model.limb_ik_batch(limb, feet)
        assert feasible.all()
        np.testing.assert_allclose(model.limb_fk(limb, solved), feet, atol=1e-9)
        reach_r = g.coxa_m[0] + g.femur_m * np.cos(angles[:, 1]) + g.tibia_m * np.cos(angles[:, 1] + angles[:, 2])
        outward = reach_r > 0.005
        assert outward.mean() > 0.8
        np.testing.assert_allclose(solved[outward], angles[outward], atol=1e-6)


def test_single_point_ik_reaches_the_target_by_pinocchios_fk(model):
    rng = np.random.default_rng(1)
    joints = random_joints(model, rng)
    targets = model.feet_in_base(joints)  # Pinocchio
    for i, limb in enumerate(model.limbs):
        solved = joints.copy()
        solved[3 * i:3 * i + 3] = model.limb_ik(limb, targets[i])
        np.testing.assert_allclose(model.feet_in_base(solved)[i], targets[i], atol=1e-9)


def test_nominal_stance_uses_the_knee_up_branch(model):
    feet = model.nominal_feet_base(0.14, 0.14, 0.11)
    joints = model.ik(feet)
    np.testing.assert_allclose(model.feet_in_base(joints), feet, atol=1e-12)
    assert np.all(joints[2::3] < 0), "knee folded down, knee joint above the foot"
    assert np.all(joints[1::3] > 0)


def test_unreachable_point_raises_and_nearest_returns_a_feasible_posture(model):
    far = np.array([0.6, 0.6, -0.1])
    with pytest.raises(UnreachableError, match="lf"):
        model.limb_ik("lf", far)
    angles = model.limb_ik("lf", far, nearest=True)
    assert np.all(angles >= model.lower_rad[:3]) and np.all(angles <= model.upper_rad[:3])
    reached = model.limb_fk("lf", angles)
    assert np.linalg.norm(reached - far) < np.linalg.norm(model.limb_fk("lf", np.zeros(3)) - far) + 1e-9


def test_point_behind_the_hip_needs_yaw_beyond_its_limit(model):
    # straight to the side of the left-front hip at 90 deg from its outward direction
    hip = model.limb_geometry[0].hip_m
    target = hip + np.array([-0.13, 0.13, -0.1])  # 135 deg in the base frame: yaw of +90 deg
    with pytest.raises(JointLimitError, match="lf_yaw"):
        model.limb_ik("lf", target)


def test_margin_shrinks_the_feasible_set(model):
    angles = np.array([np.radians(59.5), 0.2, -1.0])
    foot = model.limb_fk("lf", angles)
    model.limb_ik("lf", foot)  # inside the limits
    with pytest.raises(JointLimitError):
        model.limb_ik("lf", foot, margin_rad=np.radians(2))


def test_nan_target_is_refused(model):
    with pytest.raises(UnreachableError, match="not finite"):
        model.limb_ik("lf", np.array([np.nan, 0.0, 0.0]))


def test_joint_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(RNG_SEED)
    eps = 1e-7
    for _ in range(10):
        joints = random_joints(model, rng)
        dyn = model.dynamics(model.configuration(joints, rng.uniform(-1, 1, 3), random_quat(rng)))
        for i, limb in enumerate(model.limbs):
            for k in range(3):
                dq = np.zeros(3)
                dq[k] = eps
                a = joints[3 * i:3 * i + 3]
                fd = (model.limb_fk(limb, a + dq) - model.limb_fk(limb, a - dq)) / (2 * eps)
                np.testing.assert_allclose(dyn.J_m[i][:, k], fd, atol=1e-6)


def test_base_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(RNG_SEED)
    eps = 1e-7
    pm = model.pinocchio_model
    for _ in range(5):
        q = model.configuration(random_joints(model, rng), rng.uniform(-1, 1, 3), random_quat(rng))
        dyn = model.dynamics(q)
        R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        for k in range(6):
            dv = np.zeros(18)
            dv[k] = eps
            fd = (model.feet_in_world(pin.integrate(pm, q, dv)) - model.feet_in_world(pin.integrate(pm, q, -dv))) / (2 * eps)
            for i in range(4):
                np.testing.assert_allclose(dyn.J_b[i][:, k], R.T @ fd[i], atol=1e-6)


def test_manipulability_falls_to_zero_with_the_leg_stretched(model):
    bent = model.configuration(np.tile([0.0, 0.2, -1.5], 4))
    straight = model.configuration(np.tile([0.0, 0.2, 0.0], 4))
    w_bent = model.dynamics(bent).manipulability
    w_straight = model.dynamics(straight).manipulability
    assert np.all(w_bent > 1e-3)
    assert np.all(w_straight < 1e-9)


def test_manipulability_is_det_for_a_square_jacobian(model):
    dyn = model.dynamics(model.configuration(np.tile([0.1, 0.3, -1.2], 4)))
    np.testing.assert_allclose(dyn.manipulability, np.abs(np.linalg.det(dyn.J_m)), rtol=1e-9)
