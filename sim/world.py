"""The paper's asteroid world in pybullet: a climbing robot (HubRobo by default) on a heightfield, PD
servos, compliant gripper holds.

This module holds :class:`World`, which builds the pybullet scene and steps it; what the world is made
of besides lives beside it, one part per module, and every name is importable from here:

- :mod:`sim.world_params`: :class:`WorldParams`, :class:`SimError` and the records the world hands out
  (:class:`Spawn`, :class:`DetachmentEvent`).
- :mod:`sim.holds`: the spine grippers (closing, the hold spring, detachments, the held count, adrift).
- :mod:`sim.spawn`: putting the robot down on the terrain in its nominal stance at t = 0.
- :mod:`sim.world_reads`: what the world reads back (time, base, joints, feet, CoM, contacts; frames).
- :mod:`sim.air_table`: the paper's second world, the air table (``air_table``): the flat table under
  the bars, the planar constraint on the base, the pinch rule on the bars.

What is modelled here, and how:
- The robot is the one its URDF and limb table describe (:attr:`WorldParams.limbs`, HubRobo's by
  default): every per-limb and per-joint array is sized by the :class:`RobotModel` built from them, and
  each foot is the pybullet link named as its limb's end effector (a fixed joint's child link, whose
  pybullet link name is the URDF frame's).
- Physics in DIRECT mode at a fixed step (1 ms by default), gravity a vector (a tilted slope works).
- The terrain is a :class:`controller.terrain.HeightMap` turned into a pybullet heightfield, so the
  ground the robot walks on is the one the planner queries.
- Ground contact is Bullet's compliant contact. Bullet puts the two bodies' stiffnesses in series and
  adds their dampings, so each side gets 2 K and D / 2 for a combined K, D.
- Servos are a PD torque law with a torque limit, applied as explicit joint torques every physics step
  (pybullet's own velocity motors are switched off), setpoints held between control cycles.
- The grippers' hold springs and their detachment check are applied in :meth:`World.step`, the hot
  loop, from the arrays :mod:`sim.holds` prepares.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from controller.robot.model import RobotModel
from controller.terrain import HeightMap
from sim.holds import ADRIFT_BELOW, GripperHolds
from sim.spawn import BASE_CLEARANCE_M, StanceSpawn
from sim.air_table import AirTable, PinchMiss, PlanarConstraint, angle_about_y
from sim.hold_field import HoldField
from sim.world_params import DETACH_CAUSES, DetachmentEvent, SimError, Spawn, WorldParams
from sim.world_reads import WorldReads

__all__ = ["ADRIFT_BELOW", "AirTable", "BASE_CLEARANCE_M", "DETACH_CAUSES", "DetachmentEvent", "PinchMiss", "SimError",
           "Spawn", "World", "WorldParams"]


class World(WorldReads, GripperHolds, StanceSpawn):
    """A climbing robot standing on a height map, stepped one physics step at a time (no clock is ever read)."""

    def __init__(self, terrain: HeightMap, params: WorldParams = WorldParams(), *,
                 spawn_xy_m: tuple[float, float] = (0.0, 0.0), spawn_yaw_rad: float = 0.0,
                 foot_x_m: float = 0.14, foot_y_m: float = 0.14, height_m: float = 0.11,
                 grasped: bool = True, hold_field: "HoldField | None" = None,
                 air_table: "AirTable | None" = None) -> None:
        """``hold_field``: the graspable world's holding model (:mod:`sim.hold_field`); None: every hold
        holds ``params.holding_force_n`` (the paper's world). ``air_table``: the air-table world
        (:mod:`sim.air_table`: ``terrain`` is then its flat table, the base is held in its plane after every
        step, a pinch holds on its bars only); None: the asteroid."""
        self.params = params
        self.terrain = terrain
        self.hold_field = hold_field
        self.air_table = air_table
        self.pinch_misses: list[PinchMiss] = []  # the air table's closes on no bar, in order
        self._planar = None  # the air table's PlanarConstraint.apply, run after each physics step
        if air_table is not None and spawn_yaw_rad != 0.0:
            raise SimError(f"sim: the air table's base turns about y only: a spawn yaw about z "
                           f"({spawn_yaw_rad!r} rad) would leave its plane")
        self.dt_s = float(params.physics_dt_s)
        self.gravity_m_s2 = np.array(params.gravity_m_s2, dtype=float)
        self.model = RobotModel(params.urdf_path, params.limbs)  # a robot it cannot describe: ModelError
        self.limbs: tuple[str, ...] = self.model.limbs
        self.n_limbs = self.model.n_limbs
        self.n_joints = self.model.n_joints
        self._step = 0
        self._cid = p.connect(p.DIRECT)
        if self._cid < 0:
            raise SimError("sim: could not start a pybullet physics server")
        try:
            self._build(spawn_xy_m, spawn_yaw_rad, foot_x_m, foot_y_m, height_m, grasped)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ construction
    def _build(self, spawn_xy_m, spawn_yaw_rad, foot_x_m, foot_y_m, height_m, grasped) -> None:
        cid, prm = self._cid, self.params
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt_s, numSolverIterations=prm.solver_iterations,
                                    numSubSteps=0, deterministicOverlappingPairs=1, physicsClientId=cid)
        p.setGravity(*self.gravity_m_s2.tolist(), physicsClientId=cid)
        self._terrain_id = self._add_heightfield(self.terrain)
        self._robot = p.loadURDF(str(prm.urdf_path), [0.0, 0.0, 1.0], flags=p.URDF_USE_INERTIA_FROM_FILE,
                                 physicsClientId=cid)
        by_name = {}
        link_by_name = {}
        for j in range(p.getNumJoints(self._robot, physicsClientId=cid)):
            info = p.getJointInfo(self._robot, j, physicsClientId=cid)
            by_name[info[1].decode()] = j
            link_by_name[info[12].decode()] = j
        try:
            self._joint_ids = [by_name[n] for n in self.model.joint_names]
            self._foot_ids = [link_by_name[frame] for frame in self.model.foot_frames]
            self._foot_slot = {link: i for i, link in enumerate(self._foot_ids)}
            # each foot's last moving link (its frame's parent: the tibia), whose x axis is a pinch's approach
            self._tip_links = [p.getJointInfo(self._robot, f, physicsClientId=cid)[16] for f in self._foot_ids]
        except KeyError as exc:
            raise SimError(f"sim: {prm.urdf_path} lacks joint or link {exc}") from None
        self._lower_l = [float(v) for v in self.model.lower_rad]  # set_servos clamps to these
        self._upper_l = [float(v) for v in self.model.upper_rad]
        half_k, half_d = 2.0 * prm.contact_stiffness_n_m, 0.5 * prm.contact_damping_n_s_m
        p.changeDynamics(self._terrain_id, -1, contactStiffness=half_k, contactDamping=half_d,
                         lateralFriction=prm.friction, physicsClientId=cid)
        for link in [-1] + list(range(p.getNumJoints(self._robot, physicsClientId=cid))):
            p.changeDynamics(self._robot, link, contactStiffness=half_k, contactDamping=half_d,
                             lateralFriction=prm.friction, linearDamping=0.0, angularDamping=0.0,
                             jointDamping=0.0, physicsClientId=cid)
        p.setJointMotorControlArray(self._robot, self._joint_ids, p.VELOCITY_CONTROL,
                                    forces=[0.0] * self.n_joints, physicsClientId=cid)
        info = p.getDynamicsInfo(self._robot, -1, physicsClientId=cid)
        self._inertial_local = (tuple(info[3]), tuple(info[4]))  # inertial frame in base_link
        self._inertial_local_inv = p.invertTransform(*self._inertial_local)
        self._inertial_local_rot_t = np.array(p.getMatrixFromQuaternion(info[4])).reshape(3, 3).T
        link_masses = np.array([p.getDynamicsInfo(self._robot, j, physicsClientId=cid)[0]
                                for j in range(-1, p.getNumJoints(self._robot, physicsClientId=cid))])
        self.mass_kg = float(link_masses.sum())
        self._masses_l = [float(m) for m in link_masses]  # base, then the links
        self._all_links = list(range(p.getNumJoints(self._robot, physicsClientId=cid)))
        self._zero_qd = [0.0] * self.n_joints
        self._q_des_l = [0.0] * self.n_joints
        self._qd_des_l = self._zero_qd
        self._torque_on = True
        self._zero_tau = [0.0] * self.n_joints
        self._tau_l = self._zero_tau
        self.forget_state()  # nothing kept of the robot's state yet (sim.world_reads)
        self._init_holds()
        self.spawn = self._spawn_near(np.asarray(spawn_xy_m, dtype=float), float(spawn_yaw_rad),
                                 foot_x_m, foot_y_m, height_m, grasped)
        self._watch_adrift = True
        self._note_holding()  # an ungrasped spawn is adrift from t = 0
        if self.air_table is not None:  # the table's plane: where the spawn put the base's centre of mass
            plane_y = p.getBasePositionAndOrientation(self._robot, physicsClientId=cid)[0][1]
            self._planar = PlanarConstraint(cid, self._robot, plane_y, self._inertial_local[1]).apply

    def _add_heightfield(self, hm: HeightMap) -> int:
        z = np.asarray(hm.z_m, dtype=float)
        nx, ny = z.shape
        x0, x1, y0, y1 = hm.extent_m
        shape = p.createCollisionShape(
            p.GEOM_HEIGHTFIELD, meshScale=[hm.resolution_m, hm.resolution_m, 1.0],
            heightfieldData=z.flatten(order="F").tolist(),  # index i + j * rows, rows along x
            numHeightfieldRows=nx, numHeightfieldColumns=ny, physicsClientId=self._cid)
        return p.createMultiBody(0, shape, basePosition=[(x0 + x1) / 2, (y0 + y1) / 2,
                                                         (z.min() + z.max()) / 2],
                                 physicsClientId=self._cid)

    # ------------------------------------------------------------------ commanding the servos
    def set_servos(self, joint_pos_rad: np.ndarray, joint_vel_rad_s: np.ndarray | None = None,
                   torque_on: bool = True) -> None:
        """Servo setpoints (held until changed); positions are clamped to the joint limits like servo
        firmware does. Inputs must be finite and ``n_joints`` long (checked by the backend)."""
        q = np.asarray(joint_pos_rad, dtype=float).reshape(self.n_joints).tolist()
        # np.clip's result, element by element (a NaN stays NaN)
        self._q_des_l = [lo if v < lo else hi if v > hi else v for v, lo, hi in zip(q, self._lower_l, self._upper_l)]
        self._qd_des_l = self._zero_qd if joint_vel_rad_s is None else \
            np.asarray(joint_vel_rad_s, dtype=float).reshape(self.n_joints).tolist()
        self._torque_on = bool(torque_on)

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps with the current setpoints and gripper commands.

        Each step: gripper timers, the PD torques from the joint state, the hold springs from the palm
        points' state (and the detachment check), then one pybullet step. pybullet is asked once per
        step for all joint states, once for the states of the feet that are held or pushed (none when
        none is), and given all torques in one call; the laws run on the Python floats pybullet returns
        (a compiled kernel would first have to unbox pybullet's nested tuples, which costs more than
        the arithmetic: 5.8 us against 5.1 us for HubRobo's four springs, 3.2 against 2.3 us for the servos).
        The joint states a period ended with are read once, for its reader and its next first step.
        """
        prm = self.params
        cid, robot, joint_ids = self._cid, self._robot, self._joint_ids
        kp, kd, lim = prm.servo_kp_nm_rad, prm.servo_kd_nm_s_rad, prm.servo_torque_limit_nm
        K, D, dt = prm.hold_stiffness_n_m, prm.hold_damping_n_s_m, self.dt_s
        hold2_l = self._hold2_l
        torque_control, world_frame = p.TORQUE_CONTROL, p.WORLD_FRAME
        get_joints, set_motors, get_links = p.getJointStates, p.setJointMotorControlArray, p.getLinkStates
        apply_force, apply_torque, step_sim = p.applyExternalForce, p.applyExternalTorque, p.stepSimulation
        table = self.air_table
        if table is not None:  # a pinch's hold about the post's axis
            k_rot, d_rot, tau_max = table.pinch_stiffness_nm_rad, table.pinch_damping_nms_rad, table.pinch_torque_nm
        zero_tau, zero_hold, peak2 = self._zero_tau, self._zero_hold, self._peak2_l
        planar = self._planar
        for _ in range(n):
            if self._timers_pending:
                self._update_grippers()
            if self._torque_on:
                at, js = self._js_c
                if at != self._step:
                    js = get_joints(robot, joint_ids, physicsClientId=cid)
                tau = [lim if (t := kp * (qr - s[0]) + kd * (vr - s[1])) > lim else -lim if t < -lim else t
                       for qr, vr, s in zip(self._q_des_l, self._qd_des_l, js)]
            else:
                tau = zero_tau
            self._tau_l = tau
            set_motors(robot, joint_ids, torque_control, forces=tau, physicsClientId=cid)
            active = self._active  # the feet held or pushed, with what the step needs of each
            if active:
                states = get_links(robot, self._active_links, computeLinkVelocity=1, computeForwardKinematics=1,
                                   physicsClientId=cid)
                forces = zero_hold.copy()
                clamp_angle = self._clamp_angle_l
                for (i, link, held, ax, ay, az, nx, ny, nz, tx, ty, tz, clamped), st in zip(active, states):
                    px, py, pz = st[4]
                    if held:
                        (cx, cy, cz), (vx, vy, vz), (wx, wy, wz) = st[0], st[6], st[7]
                        rx, ry, rz = px - cx, py - cy, pz - cz  # palm point velocity = v_com + w x r
                        vx += wy * rz - wz * ry
                        vy += wz * rx - wx * rz
                        vz += wx * ry - wy * rx
                        # semi-implicit hold spring: the position predicted one step ahead
                        fx = -K * (px + vx * dt - ax) - D * vx
                        fy = -K * (py + vy * dt - ay) - D * vy
                        fz = -K * (pz + vz * dt - az) - D * vz
                        m2 = fx * fx + fy * fy + fz * fz
                        if m2 > peak2[i]:
                            peak2[i] = m2
                        if m2 > hold2_l[i] and fx * nx + fy * ny + fz * nz < 0.0:
                            self._detach(i, (fx, fy, fz))
                            fx = fy = fz = 0.0
                            clamped = False  # let go this step: nothing clamps the bar any more
                        forces[i] = (fx, fy, fz)
                        if clamped:  # the jaws on the post resist the gripper's turn about y, up to their friction
                            angle = angle_about_y(st[5])
                            turn = math.remainder(angle - clamp_angle[i], 2.0 * math.pi)
                            t_y = -k_rot * (turn + wy * dt) - d_rot * wy
                            if t_y > tau_max or t_y < -tau_max:
                                # the jaws slip round the post (a round post stays gripped): the friction's
                                # torque, and the spring's rest follows so that it is just that
                                t_y = tau_max if t_y > 0.0 else -tau_max
                                clamp_angle[i] = angle - ((-t_y - d_rot * wy) / k_rot - wy * dt)
                            apply_torque(robot, link, (0.0, t_y, 0.0), world_frame, physicsClientId=cid)
                    else:
                        fx = fy = fz = 0.0
                    apply_force(robot, link, (fx + tx, fy + ty, fz + tz), (px, py, pz), world_frame,
                                physicsClientId=cid)
                self._hold_l = forces
            else:
                self._hold_l = zero_hold
            step_sim(physicsClientId=cid)
            if planar is not None:  # the air table: the base back in its plane
                planar()
            self._step += 1
            if self._ground_pending and self._step % 5 == 0:
                self._restore_ground_contacts()

    def close(self) -> None:
        """Shut the physics server down; safe to call twice."""
        if getattr(self, "_cid", -1) >= 0:
            try:
                p.disconnect(physicsClientId=self._cid)
            except p.error:
                pass
            self._cid = -1

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
