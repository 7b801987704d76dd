"""The planners' compiled whole-stance IK gives the robot model's IK, sample for sample.

The model's ``limb_ik_batch`` (whole-array numpy, itself held against Pinocchio's FK in
``test_kinematics``) is the reference: same angles, same branch, same clipping, same feasibility, for
feet inside the workspace, out of reach, beyond the joint limits and folded back past the yaw axis,
with the base tilted and moved.
"""

import numpy as np

from controller.planning.geometry import quat_to_rot
from controller.planning.ik_kernel import limb_constants, stance_ik
from controller.robot.describe import LIMBS

MARGIN = np.radians(2.0)


def _random_quaternions(rng: np.random.Generator, n: int, max_tilt_rad: float) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = rng.uniform(0.0, max_tilt_rad, n)
    return np.concatenate([axis * np.sin(ang / 2)[:, None], np.cos(ang / 2)[:, None]], axis=1)


def test_stance_ik_equals_the_models_ik_of_each_limb_everywhere(model):
    rng = np.random.default_rng(7)
    K = 3000
    quat = _random_quaternions(rng, K, 0.4)
    R = quat_to_rot(quat)
    pos = rng.normal(scale=0.02, size=(K, 3)) + [0.0, 0.0, 0.11]
    nominal = model.nominal_feet_base(0.14, 0.14, 0.11)
    # feet around the nominal stance, spread far enough that some are out of reach, some beyond the
    # limits, and some folded back past the yaw axis
    local = nominal[:, None, :] + rng.normal(scale=0.08, size=(4, K, 3))
    targets = pos[None] + np.einsum("kab,lkb->lka", R, local)
    out = np.empty((K, 12))
    ok = np.empty((4, K), bool)
    stance_ik(quat * 1.5, pos, targets,  # (not unit: the kernel normalises)
              *limb_constants([model.limb_geometry[model.limb_index(l)] for l in LIMBS]),
              MARGIN, out, ok)
    folded = 0
    for j, limb in enumerate(LIMBS):
        ref, ref_ok = model.limb_ik_batch(limb, local[j], MARGIN)
        np.testing.assert_allclose(out[:, 3 * j:3 * j + 3], ref, atol=1e-9)
        np.testing.assert_array_equal(ok[j], ref_ok)
        assert 0.2 < ref_ok.mean() < 0.95  # both feasible and infeasible feet were exercised
        g = model.limb_geometry[model.limb_index(limb)]
        d = local[j, :, :2] - g.hip_m[:2]
        behind = np.cos(g.hip_yaw_rad) * d[:, 0] + np.sin(g.hip_yaw_rad) * d[:, 1] < 0.0  # behind the yaw axis
        folded += int((behind & ref_ok).sum())
    assert folded > 0  # the folded-back branch was exercised too
