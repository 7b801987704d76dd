"""Ground truth beside the simulated backend: what really happened, for evaluation only.

The controller never sees this (it is not part of :class:`controller.backend.Backend`); the
composition root hands it to whoever scores a run. One :class:`TruthSample` per recorded control
period: base pose and twist, whole-robot CoM and its acceleration, each foot's hold and contact force,
attached flags, the GIA margin (``controller.stability.gia_margin`` on the true state), the largest
hold force over the attached grippers in the period (the paper's "maximum contact force"), and the
distance walked. Samples are kept as columns in growing numpy arrays, so hours of 500 Hz stay cheap.

Whether the robot is still held is judged by the world itself at every physics step (not only at the
recorded samples): :class:`TruthSummary` carries ``holding_at_end``, ``adrift`` and ``adrift_since_s``
from :class:`sim.world.World`. Injected detachments count in ``detachments`` like any other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.stability import gia_margin
from sim.world import DetachmentEvent, World

# column name -> per-sample shape
_COLUMNS: dict[str, tuple[int, ...]] = {
    "t_s": (), "base_pos_m": (3,), "base_quat_xyzw": (4,), "base_lin_vel_m_s": (3,),
    "base_ang_vel_rad_s": (3,), "com_m": (3,), "com_vel_m_s": (3,), "com_acc_m_s2": (3,),
    "feet_m": (4, 3), "hold_force_n": (4, 3), "hold_peak_n": (4,), "contact_force_n": (4, 3),
    "body_contact_force_n": (3,), "attached": (4,), "gia_margin_m_s2": (), "max_hold_force_n": (),
    "distance_walked_m": (), "path_length_m": (),
}


@dataclass(frozen=True)
class TruthSample:
    """The world at the end of one recorded period (world frame, SI units)."""

    t_s: float
    base_pos_m: np.ndarray  # (3,) URDF base frame origin
    base_quat_xyzw: np.ndarray  # (4,)
    base_lin_vel_m_s: np.ndarray  # (3,)
    base_ang_vel_rad_s: np.ndarray  # (3,)
    com_m: np.ndarray  # (3,) whole robot
    com_vel_m_s: np.ndarray  # (3,)
    com_acc_m_s2: np.ndarray  # (3,) average over the period
    feet_m: np.ndarray  # (4, 3) palm points
    hold_force_n: np.ndarray  # (4, 3) gripper hold force on each foot at the period's last step
    hold_peak_n: np.ndarray  # (4,) largest |hold force| per foot during the period
    contact_force_n: np.ndarray  # (4, 3) ground contact force on each foot
    body_contact_force_n: np.ndarray  # (3,) ground contact on the rest of the robot (base collisions)
    attached: np.ndarray  # (4,) bool
    gia_margin_m_s2: float
    max_hold_force_n: float  # max of hold_peak_n: over the grippers attached during the period, including
    # the force that broke a grasp
    distance_walked_m: float  # horizontal distance of the base from where it spawned
    path_length_m: float  # horizontal path length of the base so far


@dataclass(frozen=True)
class TruthSummary:
    """A run in a few figures."""

    duration_s: float
    samples: int
    max_hold_force_n: float
    min_gia_margin_m_s2: float
    detachments: int  # every grasp lost: broken by the pull or injected (``detach`` faults)
    distance_walked_m: float
    path_length_m: float
    max_body_contact_force_n: float
    holding_at_end: int  # feet held to the ground when the summary was taken (the run's end)
    adrift: bool  # fewer than two feet held at some physics step after the spawn
    adrift_since_s: float | None  # the first such time (None: never)


class GroundTruth:
    """Records the world's true state every ``every`` control periods (call :meth:`record` each period)."""

    def __init__(self, world: World, every: int = 1) -> None:
        if not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be a whole number >= 1, got {every!r}")
        self.world = world
        self.every = every
        self._periods = 0
        self._n = 0
        self._cols = {k: np.zeros((256,) + s, dtype=bool if k == "attached" else float) for k, s in _COLUMNS.items()}
        pos, _ = world.base_pose()
        self._start_xy = pos[:2].copy()
        self._last_xy = pos[:2].copy()
        self._path = 0.0
        com, com_vel = world.com()
        self._last_t = world.t_s
        self._last_com_vel = com_vel
        self.latest: TruthSample = self._sample(np.zeros(3), com, com_vel, world.take_hold_peak_n())
        self._append(self.latest)

    @property
    def detachments(self) -> list[DetachmentEvent]:
        """Every gripper that let go, in order (time, limb, force)."""
        return list(self.world.detachments)

    def record(self) -> None:
        """Count one control period; every ``every`` periods take a sample."""
        self._periods += 1
        if self._periods % self.every:
            return
        world = self.world
        com, com_vel = world.com()
        dt = world.t_s - self._last_t
        acc = (com_vel - self._last_com_vel) / dt if dt > 0 else np.zeros(3)
        self._last_t, self._last_com_vel = world.t_s, com_vel
        self.latest = self._sample(acc, com, com_vel, world.take_hold_peak_n())
        self._append(self.latest)

    def _sample(self, com_acc: np.ndarray, com: np.ndarray, com_vel: np.ndarray, peak: np.ndarray) -> TruthSample:
        world = self.world
        pos, quat = world.base_pose()
        v, w = world.base_twist()
        feet = world.feet_world_m()
        attached = world.attached
        contact_feet, contact_body = world.contact_forces_n()
        xy = pos[:2]
        self._path += float(np.linalg.norm(xy - self._last_xy))
        self._last_xy = xy.copy()
        margin = gia_margin(feet, attached, com, com_acc, world.gravity_m_s2, world.mass_kg,
                            world.params.holding_force_n)
        return TruthSample(
            t_s=world.t_s, base_pos_m=pos, base_quat_xyzw=quat, base_lin_vel_m_s=v, base_ang_vel_rad_s=w,
            com_m=com, com_vel_m_s=com_vel, com_acc_m_s2=com_acc, feet_m=feet,
            hold_force_n=world.hold_force_n, hold_peak_n=peak, contact_force_n=contact_feet,
            body_contact_force_n=contact_body, attached=attached, gia_margin_m_s2=margin,
            max_hold_force_n=float(peak.max()),  # only holding feet have a hold force
            distance_walked_m=float(np.linalg.norm(xy - self._start_xy)), path_length_m=self._path)

    def _append(self, s: TruthSample) -> None:
        if self._n == len(self._cols["t_s"]):
            self._cols = {k: np.concatenate([c, np.zeros_like(c)]) for k, c in self._cols.items()}
        for k in _COLUMNS:
            self._cols[k][self._n] = getattr(s, k)
        self._n += 1

    def arrays(self) -> dict[str, np.ndarray]:
        """Every recorded sample as columns (copies), first axis time; keys as in TruthSample."""
        return {k: c[:self._n].copy() for k, c in self._cols.items()}

    def summary(self) -> TruthSummary:
        """The run so far in a few figures."""
        c = {k: v[:self._n] for k, v in self._cols.items()}
        return TruthSummary(
            duration_s=float(c["t_s"][-1] - c["t_s"][0]), samples=self._n,
            max_hold_force_n=float(c["max_hold_force_n"].max()),
            min_gia_margin_m_s2=float(c["gia_margin_m_s2"].min()),
            detachments=len(self.world.detachments),
            distance_walked_m=float(c["distance_walked_m"][-1]), path_length_m=float(c["path_length_m"][-1]),
            max_body_contact_force_n=float(np.linalg.norm(c["body_contact_force_n"], axis=1).max()),
            holding_at_end=self.world.holding_count, adrift=self.world.adrift,
            adrift_since_s=self.world.adrift_since_s)
