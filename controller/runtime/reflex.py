"""The reflex re-grasp: a gripper that reports a loss closes again at once, where its foot is.

When a supporting foot's gripper reports that it let go (EMPTY, JAMMED, OPEN) the palm is, in the first
milliseconds, still at the rock: the surest grasp is the one made there and then, before the robot
turns on its remaining feet and the rock moves away. So in any phase, before any planned recovery, the
gripper opens (a closed jaw must open before it can close on the rock again) and closes, the limb held
where it is. A foot that holds again is re-grasped (its hold is checked before the walk goes on); one
that does not is left to the planned recovery (:mod:`controller.runtime.recovery`), which brings it back
to its foothold.

Per foot: IDLE -> OPENING (until the gripper reports OPEN) -> CLOSING (until it reports HOLDING: caught;
EMPTY, JAMMED, FAULT or a timeout: missed) -> IDLE. Time is passed in; nothing here allocates per cycle.
"""

from __future__ import annotations

import enum

from controller.backend import GripperCommand, GripperState


class ReflexStage(enum.Enum):
    IDLE = "idle"
    OPENING = "opening"
    CLOSING = "closing"


class Reflex:
    """The reflex re-grasps of all feet; :meth:`update` once per cycle writes their gripper commands."""

    def __init__(self, n_limbs: int, open_timeout_s: float, close_timeout_s: float) -> None:
        self.open_timeout_s = open_timeout_s
        self.close_timeout_s = close_timeout_s
        self.stage = [ReflexStage.IDLE] * n_limbs
        self._since = [0.0] * n_limbs
        self.tries = [0] * n_limbs  # reflexes started per foot (this walk)
        self.caught: list[int] = []  # feet that hold again, this cycle
        self.missed: list[int] = []  # feet whose reflex closed on nothing, this cycle

    @property
    def active(self) -> bool:
        return self.stage.count(ReflexStage.IDLE) != len(self.stage)  # (asked every cycle: no generator)

    def busy(self, i: int) -> bool:
        return self.stage[i] is not ReflexStage.IDLE

    def start(self, i: int, t_s: float) -> None:
        """Foot ``i`` re-grasps where it is (no-op while it already does)."""
        if self.stage[i] is ReflexStage.IDLE:
            self.stage[i] = ReflexStage.OPENING
            self._since[i] = t_s
            self.tries[i] += 1

    def update(self, t_s: float, grippers: tuple[GripperState, ...], commands: list[GripperCommand]) -> None:
        """Advance every reflex one cycle; sets :attr:`caught` and :attr:`missed` (empty most cycles)."""
        if self.caught:
            self.caught.clear()
        if self.missed:
            self.missed.clear()
        for i, stage in enumerate(self.stage):
            if stage is ReflexStage.IDLE:
                continue
            state = grippers[i]
            if stage is ReflexStage.OPENING:
                if state is GripperState.OPEN:
                    self.stage[i] = ReflexStage.CLOSING
                    self._since[i] = t_s
                    commands[i] = GripperCommand.CLOSE
                elif state is GripperState.FAULT or t_s - self._since[i] > self.open_timeout_s:
                    self.stage[i] = ReflexStage.IDLE
                    self.missed.append(i)
                else:
                    commands[i] = GripperCommand.OPEN
            else:
                if state is GripperState.HOLDING:
                    self.stage[i] = ReflexStage.IDLE
                    self.caught.append(i)
                elif state in (GripperState.EMPTY, GripperState.JAMMED, GripperState.FAULT) or \
                        t_s - self._since[i] > self.close_timeout_s:
                    self.stage[i] = ReflexStage.IDLE
                    self.missed.append(i)
                else:
                    commands[i] = GripperCommand.CLOSE
