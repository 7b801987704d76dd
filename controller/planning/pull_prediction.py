"""Predict each supporting foot's pull over a planned motion, from the plan and the robot's inertia.

At 1e-6 g the only external forces on a climbing robot are those its holds carry, so whatever the plan
does to the robot's momentum the holds must supply: the rock's forces on the feet sum to the rate of
change of the centroidal momentum, h' = sum(-f_i) and sum((p_i - c) x -f_i) for the angular part (f_i
the force the robot applies to the rock through foot i, c the centre of mass). Along a planned
trajectory (joints, base pose) the momentum follows from Pinocchio's centroidal map, h = A_G(q) v, so
its rate is known before the motion runs. Which support carries how much of it depends on their
stiffness; the prediction takes the least-squares share (the minimum-norm forces that deliver the
wrench: no internal forces), the share a symmetric support would give.

Each foot's predicted force is then judged by the world's detachment rule, as the hold-force guard
judges the measured one (:mod:`controller.runtime.grip_kernel`): pulled away from the surface the whole
force counts; pressed into it, only the shear along it.

Cost: one centroidal-momentum and FK evaluation per sample (a few tens of microseconds in Pinocchio),
``every_s`` apart: ~150 samples for a 3 s swing, run by the planning worker, never in the control loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.planning.geometry import quat_to_rot, rot_log
from controller.planning.step import Trajectory
from controller.robot.model import RobotModel


@dataclass(frozen=True)
class PullPrediction:
    """Predicted pulls over one motion: ``pull_n`` (K, L), NaN for a foot that is not a support, at
    ``t_s`` (K,) along the motion; ``peak_n`` (L,) the largest per foot (0 for non-supports)."""

    t_s: np.ndarray
    pull_n: np.ndarray
    peak_n: np.ndarray
    force_n: np.ndarray | None = None  # (K, L, 3) what each support applies to the rock (world axes)

    @property
    def worst_n(self) -> float:
        return float(self.peak_n.max()) if self.peak_n.size else 0.0

    @property
    def worst_limb(self) -> int:
        return int(np.argmax(self.peak_n)) if self.peak_n.size else -1

    def __post_init__(self) -> None:
        # the samples are evenly spaced but the last (the motion's end): the control loop finds one by
        # arithmetic, not a search (it asks every cycle)
        t = self.t_s
        step = float(t[1] - t[0]) if len(t) > 1 else 0.0
        object.__setattr__(self, "_step_s", step if step > 0.0 else 0.0)
        object.__setattr__(self, "_times", [float(x) for x in t])

    def at(self, t_s: float, out: np.ndarray) -> None:
        """Each foot's predicted pull at ``t_s`` along the motion (nearest earlier sample) into ``out``."""
        times, step = self._times, self._step_s
        last = len(times) - 1
        if step <= 0.0 or not t_s > times[0]:
            k = 0
        else:
            k = min(int((t_s - times[0]) / step), last)
            while k < last and t_s >= times[k + 1]:
                k += 1
            while k > 0 and t_s < times[k]:
                k -= 1
        out[:] = self.pull_n[k]


def detachment_pull(f_n: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(..., 3) forces on the rock and outward normals -> the pull the detachment rule counts (...)."""
    fn = np.sum(f_n * normals, axis=-1)
    shear = np.linalg.norm(f_n - fn[..., None] * normals, axis=-1)
    return np.where(fn > 0.0, np.linalg.norm(f_n, axis=-1), shear)


def predict_pulls(model: RobotModel, traj: Trajectory, supports: list[int], normals_world: np.ndarray,
                  every_s: float = 0.02, time_scale: float = 1.0) -> PullPrediction:
    """The predicted pull on each of ``supports`` (limb indices) over ``traj`` run at ``time_scale``
    (forces from momentum rates scale with its square); ``normals_world`` (L, 3) outward normals."""
    n_limbs = len(model.limbs)
    stride = max(1, int(round(every_s / traj.dt_s)))
    idx = np.arange(0, len(traj.joints_rad), stride)
    if idx[-1] != len(traj.joints_rad) - 1:
        idx = np.append(idx, len(traj.joints_rad) - 1)
    t = idx * traj.dt_s
    k = len(idx)
    h = np.zeros((k, 6))
    com = np.zeros((k, 3))
    feet = np.zeros((k, n_limbs, 3))
    pos, quat = traj.base_pos_m, traj.base_quat_xyzw
    for j, s in enumerate(idx):
        q = model.configuration(traj.joints_rad[s], pos[s], quat[s])
        R = quat_to_rot(quat[s])
        a, b = max(s - 1, 0), min(s + 1, len(traj.joints_rad) - 1)
        dt = (b - a) * traj.dt_s
        twist = np.zeros(6)
        if dt > 0.0:  # the base's twist in its own frame, as Pinocchio's free-flyer velocity has it
            twist[:3] = R.T @ (pos[b] - pos[a]) / dt
            twist[3:] = rot_log(quat_to_rot(quat[a]).T @ quat_to_rot(quat[b])) / dt
        v = model.velocity(traj.joint_vel_rad_s[s], twist)
        h[j] = model.centroidal_momentum(q, v)
        com[j] = model.com_in_world(q)
        feet[j] = model.feet_in_world(q)
    dh = np.gradient(h, t, axis=0) if k > 1 else np.zeros_like(h)
    dh *= time_scale * time_scale
    pull = np.full((k, n_limbs), np.nan)
    forces = np.zeros((k, n_limbs, 3))
    sup = list(supports)
    if sup:
        for j in range(k):
            G = np.zeros((6, 3 * len(sup)))
            for m, i in enumerate(sup):
                r = feet[j, i] - com[j]
                G[:3, 3 * m:3 * m + 3] = np.eye(3)
                G[3:, 3 * m:3 * m + 3] = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
            f = (np.linalg.pinv(G) @ -dh[j]).reshape(len(sup), 3)  # what each foot applies to the rock
            forces[j, sup] = f
            pull[j, sup] = detachment_pull(f, normals_world[sup])
    peak = np.zeros(n_limbs)
    if sup:
        peak[sup] = np.nanmax(pull[:, sup], axis=0)
    return PullPrediction(t_s=t, pull_n=pull, peak_n=peak, force_n=forces)


def with_predicted_pulls(plan, model: RobotModel, terrain, every_s: float = 0.05, swing: bool = True):
    """``plan`` (a StepPlan) with each support's predicted pull over its swing (the other feet) and its
    base move (every foot); normals from ``terrain`` at the footholds (None: the world's z). ``swing``
    False keeps the plan's swing prediction (a re-fitted base move)."""
    import dataclasses

    limbs = model.limbs
    i = limbs.index(plan.limb)

    def normals(feet_world_m: np.ndarray) -> np.ndarray:
        if terrain is None:
            return np.tile([0.0, 0.0, 1.0], (len(limbs), 1))
        return np.array([np.asarray(terrain.normal(float(x), float(y)), dtype=float).reshape(3)
                         for x, y in feet_world_m[:, :2]])

    swing_pulls = plan.swing_pulls
    if swing:
        swing_pulls = predict_pulls(model, plan.swing, [j for j in range(len(limbs)) if j != i],
                                    normals(plan.start.feet_world_m), every_s)
    base = predict_pulls(model, plan.base_move, list(range(len(limbs))), normals(plan.end.feet_world_m), every_s)
    return dataclasses.replace(plan, swing_pulls=swing_pulls, base_move_pulls=base)
