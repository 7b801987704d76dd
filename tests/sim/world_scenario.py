"""A fixed command sequence through the simulated world, recorded: the physics-equivalence reference.

``run_scenario`` drives :class:`sim.backend.SimBackend` over a small fractal terrain through 360 control
periods (2 ms, 720 physics steps) that visit every path of the world's step: four holds under a joint
sinusoid with velocities given, a gripper opened, swung and closed again, a sideways test force, an
upward pull that breaks a hold, a silent injected detachment, torque off, commands without velocities,
a gripper opened from EMPTY, and physics steps taken on the world directly (odd counts). It records,
every period, what the backend reads (joints, efforts, IMU with noise and bias, gripper states), the
base pose and twist, the hold forces, the ground contact forces, and at the end the ground truth's
columns and the detachment events.

The stored reference (``data/world_reference.npz``) was written by this module at the commit before the
world's hot loop was batched and compiled (``python3 -m tests.sim.world_scenario --write``), with ground
truth recorded every period (without it the states were bit for bit the same, checked when writing). ``tests/sim/test_world_equivalence.py`` runs the same
scenario on today's code and compares. Regenerate it only for an intended change of the physics.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from controller.backend import Command, GripperCommand, GripperState
from controller.terrain import HeightMap

DATA = Path(__file__).parent / "data" / "world_reference.npz"
PERIODS = 460
PERIOD_S = 0.002
_GRIPPER_CODE = {g: i for i, g in enumerate(GripperState)}
K, O, C = GripperCommand.KEEP, GripperCommand.OPEN, GripperCommand.CLOSE


def reference_terrain() -> HeightMap:
    """The scenario's terrain: stored in the reference (no dependence on the FFT of the numpy at hand)."""
    from sim.fractal import fractal_heightmap

    return fractal_heightmap(size_m=0.48, resolution_m=0.005, sigma_m=0.03, hurst=0.8, seed=5)


def _commands(q0: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray | None, tuple, bool]:
    """The command of period ``k``: joints, velocities (or None), gripper commands, torque flag."""
    t = k * PERIOD_S
    w = 2.0 * math.pi * 1.5
    phase = np.arange(12) * 0.7
    q = q0 + 0.001 * np.sin(w * t + phase)
    qd = 0.001 * w * np.cos(w * t + phase)
    # lf (joints 0..2) lifts its pitch and knee from period 30, back to the stance by period 120
    if 30 <= k < 120:
        s = math.sin(math.pi * (k - 30) / 90.0) ** 2
        q[1] += 0.04 * s
        q[2] -= 0.03 * s
    grippers = [K, K, K, K]
    if k == 25:
        grippers[0] = O
    if k == 125:
        grippers[0] = C  # closes at period 225, on the ground or on nothing
    if k == 360:
        grippers[1] = O  # lh: opened from whatever the pull left it in
    if k == 420:
        grippers[1] = C
    torque_on = not (320 <= k < 340)
    return q, (None if k >= 350 else qd), tuple(grippers), torque_on


def _test_force(k: int) -> tuple[int, np.ndarray] | None:
    if k == 40:
        return 2, np.array([0.1, -0.1, 0.0])  # rh sideways
    if k == 90:
        return 2, np.zeros(3)
    if k == 250:
        return 1, np.array([0.0, 0.0, 1.0])  # lh pulled up: more than the holding force
    if k == 280:
        return 1, np.zeros(3)
    return None


# truth columns written after the reference was: counts of the world's own events, not physics (a test
# of the truth checks them against the world's detachment list)
BOOKKEEPING = ("detachments", "detach_force_n", "detach_injected")


def run_scenario(record_truth: bool = True, terrain: HeightMap | None = None) -> dict[str, np.ndarray]:
    """The scenario on the code at hand, on ``terrain`` (default :func:`reference_terrain`): every
    recorded quantity as arrays (first axis: period)."""
    from sim.backend import ImuParams, SimBackend
    from sim.faults import parse_fault
    from sim.truth import GroundTruth
    from sim.world import World, WorldParams

    terrain = reference_terrain() if terrain is None else terrain
    world = World(terrain, WorldParams())
    truth = GroundTruth(world)
    imu = ImuParams(accel_noise_m_s2=1e-4, gyro_noise_rad_s=2e-4, accel_bias_m_s2=(1e-3, 0.0, -2e-3),
                    gyro_bias_rad_s=(0.0, 5e-4, 0.0), seed=7)
    backend = SimBackend(world, imu, on_period=truth.record if record_truth else None,
                         faults=[parse_fault("detach-silent:rf@0.6005")])
    rec: dict[str, list] = {k: [] for k in ("t_s", "q", "qd", "tau", "acc", "gyro", "grippers", "base_pos",
                                            "base_quat", "base_v", "base_w", "hold_force", "contact_feet",
                                            "contact_body", "held")}
    try:
        backend.open(PERIOD_S)
        q0 = world.spawn.joint_pos_rad.copy()
        for k in range(PERIODS):
            force = _test_force(k)
            if force is not None:
                world.set_test_force(*force)
            q, qd, grippers, torque_on = _commands(q0, k)
            backend.write(Command(joint_pos_rad=q, joint_vel_rad_s=qd, grippers=grippers, torque_on=torque_on))
            if k in (200, 201, 400):
                world.step(7 if k != 201 else 1)  # the world stepped directly, between periods
            s = backend.read()
            pos, quat = world.base_pose()
            v, w = world.base_twist()
            feet_f, body_f = world.contact_forces_n()
            for key, value in (("t_s", s.t_s), ("q", s.joint_pos_rad), ("qd", s.joint_vel_rad_s),
                               ("tau", s.joint_effort_nm), ("acc", s.imu.linear_acc_m_s2),
                               ("gyro", s.imu.angular_vel_rad_s),
                               ("grippers", [_GRIPPER_CODE[g] for g in s.grippers]), ("base_pos", pos),
                               ("base_quat", quat), ("base_v", v), ("base_w", w),
                               ("hold_force", world.hold_force_n), ("contact_feet", feet_f),
                               ("contact_body", body_f), ("held", world.attached)):
                rec[key].append(np.array(value, dtype=float))
        out = {k: np.array(v) for k, v in rec.items()}
        if record_truth:
            out.update({f"truth_{k}": np.asarray(v, dtype=float) for k, v in truth.arrays().items()
                        if k not in BOOKKEEPING})
        d = world.detachments
        out["detach_t_s"] = np.array([e.t_s for e in d])
        out["detach_limb"] = np.array([world.limbs.index(e.limb) for e in d], dtype=float)
        out["detach_force_n"] = np.array([e.force_n for e in d]).reshape(-1, 3)
        out["detach_normal_n"] = np.array([e.normal_n for e in d])
        out["detach_injected"] = np.array([e.cause == "injected" for e in d], dtype=float)
        out["detach_silent"] = np.array([e.silent for e in d], dtype=float)
        out["adrift_since_s"] = np.array([np.nan if world.adrift_since_s is None else world.adrift_since_s])
        out["peak_n"] = world.take_hold_peak_n()
    finally:
        backend.close()
    return out


def write_reference(path: Path = DATA) -> None:
    """Record the scenario with ground truth on. Without it the world's states are the same (checked
    here, bit for bit; only the hold peak differs, which the truth takes every period): recording truth
    must not change the physics."""
    import importlib.metadata as md

    terrain = reference_terrain()
    on, off = run_scenario(True, terrain), run_scenario(False, terrain)
    for k, v in off.items():
        if k != "peak_n" and not np.array_equal(v, on[k], equal_nan=True):
            raise SystemExit(f"the world with and without ground truth differ in {k}: not writing a reference")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, terrain_z_m=terrain.z_m, terrain_resolution_m=np.array(terrain.resolution_m),
                        pybullet_version=np.array(md.version("pybullet")), **on)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"(re)write {DATA}")
    args = ap.parse_args()
    if args.write:
        write_reference()
        print(f"wrote {DATA}")
    else:
        r = run_scenario()
        print({k: v.shape for k, v in r.items()})
