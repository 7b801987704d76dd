"""Small rotation helpers shared by the planners (quaternions are (x, y, z, w), like Pinocchio's)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def quintic_blend(tau):
    """The quintic 0 -> 1 blend 10 t^3 - 15 t^4 + 6 t^5 on [0, 1] (a scalar or an array): zero velocity and
    acceleration at both ends, so a motion timed by it starts and stops without a jerk step."""
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4) in (x, y, z, w) order."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (x, y, z, w) of one rotation matrix, w >= 0."""
    q = np.array(pin.Quaternion(np.asarray(R, dtype=float)).coeffs())
    return q if q[3] >= 0 else -q


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternion stacks (..., 4), (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def quat_exp(w: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of rotation vectors (..., 3) (axis * angle, rad)."""
    w = np.asarray(w, dtype=float)
    angle = np.linalg.norm(w, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle, with its series near zero
    k = np.where(angle > 1e-8, np.sin(half) / np.maximum(angle, 1e-300), 0.5 - angle ** 2 / 48.0)
    return np.concatenate([w * k, np.cos(half)], axis=-1)


def rot_log(R: np.ndarray) -> np.ndarray:
    """(3,) rotation vector of one rotation matrix."""
    return np.array(pin.log3(np.asarray(R, dtype=float)))
