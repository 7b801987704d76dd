"""Vectorised limb kinematics and inertia terms over many samples at once, read from the robot model.

``RobotModel.dynamics`` costs ~50 us per configuration (Pinocchio CRBA + Jacobians); the planners need
the same quantities at hundreds of samples per step. Because each limb is a serial chain hanging from
the base, its foot Jacobian J_m,i, its coupling block H_bm,i and its share of H_b depend only on that
limb's own three joint angles (in the base frame, about the base origin). So this module evaluates them
for a whole stack of postures with a few numpy operations, from the same Pinocchio model (joint
placements, axes, link inertias). The results agree with ``RobotModel.dynamics`` to rounding (tested).

Everything here is in the base frame, about the base origin (= the base's centre of mass).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.errors import ModelError
from controller.robot.describe import JOINT_ROLES, LIMBS
from controller.robot.model import RobotModel


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x for a (3,) vector."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class LimbKinematics:
    """One limb at N postures (base frame). Index order: sample, then joint / link, then xyz."""

    theta: np.ndarray  # (N, 3) yaw, pitch, knee
    joint_pos: np.ndarray  # (N, 3, 3) position of each joint's origin
    axes: np.ndarray  # (N, 3, 3) unit axis of each joint
    rot: np.ndarray  # (N, 3, 3, 3) orientation of each link frame
    com: np.ndarray  # (N, 3, 3) CoM of each link (link l carries joint l's body)
    inertia: np.ndarray  # (N, 3, 3, 3) rotational inertia of each link about its CoM, base axes
    foot: np.ndarray  # (N, 3)
    J: np.ndarray  # (N, 3, 3) foot linear velocity per joint rate (J_m)
    Jc: np.ndarray  # (N, 3, 3, 3) link CoM velocity per joint rate: [link, xyz, joint]


class LimbChain:
    """Constants of one limb's chain, and its kinematics / inertia terms for stacks of postures."""

    def __init__(self, model: RobotModel, limb: str) -> None:
        pm = model.pinocchio_model
        self.limb = limb
        self.index = model.limb_index(limb)
        jids = [pm.getJointId(f"{limb}_{r}") for r in JOINT_ROLES]
        if pm.parents[jids[0]] != 1 or pm.parents[jids[1]] != jids[0] or pm.parents[jids[2]] != jids[1]:
            raise ModelError(f"{limb}: joints must form a chain yaw -> pitch -> knee hanging from the base")
        self.place_R = np.array([pm.jointPlacements[j].rotation for j in jids])
        self.place_t = np.array([pm.jointPlacements[j].translation for j in jids])
        axes = []
        for j in jids:
            jm = pm.joints[j]
            name = jm.shortname()
            if name == "JointModelRZ":
                axes.append([0.0, 0.0, 1.0])
            elif name == "JointModelRY":
                axes.append([0.0, 1.0, 0.0])
            elif name == "JointModelRX":
                axes.append([1.0, 0.0, 0.0])
            else:
                axes.append(np.array(jm.extract().axis, dtype=float))
        self.local_axes = np.array(axes, dtype=float)
        self._K = np.array([skew(a) for a in self.local_axes])
        self._K2 = np.einsum("jab,jbc->jac", self._K, self._K)
        self.mass = np.array([pm.inertias[j].mass for j in jids])
        self.lever = np.array([pm.inertias[j].lever for j in jids])
        self.local_inertia = np.array([pm.inertias[j].inertia for j in jids])
        fid = model.foot_frames[self.index]
        self.foot_t = np.array(pm.frames[pm.getFrameId(fid)].placement.translation)
        g = model.limb_geometry[self.index]
        self.geometry = g
        self.lower_rad = g.lower_rad.copy()
        self.upper_rad = g.upper_rad.copy()
        self.total_mass = float(self.mass.sum())

    # ------------------------------------------------------------------ kinematics
    def kinematics(self, theta: np.ndarray) -> LimbKinematics:
        """Frames, CoMs, inertias and Jacobians at the (N, 3) joint angles."""
        th = np.atleast_2d(np.asarray(theta, dtype=float))
        n = th.shape[0]
        rot = np.empty((n, 3, 3, 3))
        pos = np.empty((n, 3, 3))
        R_prev = np.broadcast_to(np.eye(3), (n, 3, 3))
        p_prev = np.zeros((n, 3))
        for j in range(3):
            s, c = np.sin(th[:, j]), np.cos(th[:, j])
            Rj = np.eye(3) + s[:, None, None] * self._K[j] + (1.0 - c)[:, None, None] * self._K2[j]
            p_prev = p_prev + R_prev @ self.place_t[j]
            R_prev = (R_prev @ self.place_R[j]) @ Rj
            rot[:, j] = R_prev
            pos[:, j] = p_prev
        axes = (rot @ self.local_axes[:, :, None])[..., 0]
        com = pos + (rot @ self.lever[:, :, None])[..., 0]
        inertia = rot @ self.local_inertia @ rot.transpose(0, 1, 3, 2)
        foot = pos[:, 2] + rot[:, 2] @ self.foot_t
        J = _cross(axes, foot[:, None, :] - pos).transpose(0, 2, 1)  # (N, xyz, joint)
        # link l's CoM moves with joints j <= l
        lever = com[:, :, None, :] - pos[:, None, :, :]  # [n, link, joint, xyz]
        Jc = _cross(axes[:, None, :, :], lever)
        Jc *= _LOWER[None, :, :, None]
        Jc = Jc.transpose(0, 1, 3, 2)  # [n, link, xyz, joint]
        return LimbKinematics(theta=th, joint_pos=pos, axes=axes, rot=rot, com=com, inertia=inertia,
                              foot=foot, J=J, Jc=Jc)

    def coupling(self, k: LimbKinematics) -> np.ndarray:
        """(N, 6, 3) H_bm of this limb: [linear; angular about the base origin] momentum per joint rate."""
        mJc = k.Jc * self.mass[None, :, None, None]
        lin = mJc.sum(axis=1)
        ang = (_skew_stack(k.com) @ mJc).sum(axis=1)
        # rotational part: link l turns at sum_{j<=l} a_j theta_dot_j
        ang += (k.inertia @ k.axes.transpose(0, 2, 1)[:, None] * _LOWER[None, :, None, :]).sum(axis=1)
        return np.concatenate([lin, ang], axis=1)

    def spatial_inertia(self, k: LimbKinematics) -> np.ndarray:
        """(N, 6, 6) this limb's links' share of H_b (base twist -> momentum, base frame, base origin)."""
        m = self.mass
        S = _skew_stack(k.com)  # (N, 3, 3, 3)
        out = np.zeros((k.theta.shape[0], 6, 6))
        mS = S * m[None, :, None, None]
        mc = mS.sum(axis=1)
        out[:, :3, :3] = self.total_mass * np.eye(3)
        out[:, :3, 3:] = -mc
        out[:, 3:, :3] = mc
        out[:, 3:, 3:] = k.inertia.sum(axis=1) - (mS @ S).sum(axis=1)
        return out

    def mass_moment(self, k: LimbKinematics) -> np.ndarray:
        """(N, 3) sum of m_l c_l over the limb's links (for the CoM)."""
        return np.einsum("l,nla->na", self.mass, k.com)

    # ------------------------------------------------------------------ inverse kinematics
    def ik(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outward-branch closed-form IK of (N, 3) base-frame feet: (angles (N, 3), raw knee cosine (N,)).

        The branch is the model's nominal one (coxa outward, knee folded down). Nothing is clipped to
        the joint limits; the knee cosine c3 is returned unclipped so callers can tell how far out of
        reach a point is (|c3| > 1 is out of reach; the angles then belong to the reach boundary).
        """
        g = self.geometry
        cy, sy = np.cos(g.hip_yaw_rad), np.sin(g.hip_yaw_rad)
        dx, dy = P[:, 0] - g.hip_m[0], P[:, 1] - g.hip_m[1]
        x_h = cy * dx + sy * dy
        y_h = -sy * dx + cy * dy
        rho2 = x_h * x_h + y_h * y_h
        a_y = g.coxa_m[1]
        rr = np.sqrt(np.maximum(rho2 - a_y * a_y, 1e-12))
        yaw = np.arctan2(y_h, x_h) - np.arctan2(a_y, rr)
        r = rr - g.coxa_m[0]
        z = P[:, 2] - g.hip_m[2] - g.coxa_m[2]
        L2, L3 = g.femur_m, g.tibia_m
        c3 = (r * r + z * z - L2 * L2 - L3 * L3) / (2.0 * L2 * L3)
        knee = -np.arccos(np.clip(c3, -1.0, 1.0))
        pitch = np.arctan2(z, r) - np.arctan2(L3 * np.sin(knee), L2 + L3 * np.cos(knee))
        return np.stack([(yaw + np.pi) % (2 * np.pi) - np.pi, pitch, knee], axis=1), c3

    def knee_cosine_gradient(self, P: np.ndarray) -> np.ndarray:
        """(N, 3) d c3 / d foot position (base frame): the smooth reach measure's gradient."""
        g = self.geometry
        cy, sy = np.cos(g.hip_yaw_rad), np.sin(g.hip_yaw_rad)
        dx, dy = P[:, 0] - g.hip_m[0], P[:, 1] - g.hip_m[1]
        x_h = cy * dx + sy * dy
        y_h = -sy * dx + cy * dy
        a_y = g.coxa_m[1]
        rr = np.sqrt(np.maximum(x_h * x_h + y_h * y_h - a_y * a_y, 1e-12))
        r = rr - g.coxa_m[0]
        z = P[:, 2] - g.hip_m[2] - g.coxa_m[2]
        k = 1.0 / (g.femur_m * g.tibia_m)
        dr_dxh, dr_dyh = x_h / rr, y_h / rr
        # (x_h, y_h) = Rz(-yaw_hip) (dx, dy)
        dr_dx = cy * dr_dxh - sy * dr_dyh
        dr_dy = sy * dr_dxh + cy * dr_dyh
        return np.stack([k * r * dr_dx, k * r * dr_dy, k * z], axis=1)


_LOWER = np.tril(np.ones((3, 3)))  # [link, joint]: link l moves with joints j <= l


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis, broadcasting (np.cross is several times slower on small stacks)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _skew_stack(v: np.ndarray) -> np.ndarray:
    """[v]x for a stack (..., 3) -> (..., 3, 3)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


class RobotTerms:
    """All four chains plus the base body: H_b, H_bm, J_m, CoM for stacks of whole-robot postures."""

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        self.chains = tuple(LimbChain(model, l) for l in LIMBS)
        base = model.pinocchio_model.inertias[1]
        m, c = float(base.mass), np.array(base.lever)
        Sc = skew(c)
        self.base_mass = m
        self.base_lever = c
        self.base_spatial = np.block([[m * np.eye(3), -m * Sc],
                                      [m * Sc, np.array(base.inertia) - m * Sc @ Sc]])
        self.total_mass = model.total_mass_kg

    def kinematics(self, joints: np.ndarray) -> list[LimbKinematics]:
        """Per-limb kinematics at (N, 12) joint angles."""
        q = np.atleast_2d(joints)
        return [ch.kinematics(q[:, 3 * i:3 * i + 3]) for i, ch in enumerate(self.chains)]

    def base_inertia(self, kins: list[LimbKinematics]) -> np.ndarray:
        """(N, 6, 6) H_b."""
        return self.base_spatial + sum(ch.spatial_inertia(k) for ch, k in zip(self.chains, kins))

    def com_base(self, kins: list[LimbKinematics]) -> np.ndarray:
        """(N, 3) whole-robot CoM in the base frame."""
        moment = self.base_mass * self.base_lever + sum(ch.mass_moment(k) for ch, k in zip(self.chains, kins))
        return moment / self.total_mass
