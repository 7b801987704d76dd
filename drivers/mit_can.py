"""MIT-mode CAN actuators (Mini Cheetah / CubeMars AK family) over python-can.

Command frame to the motor's ID, 8 bytes: position 16 bit, velocity 12, kp 12, kd 12, torque 12, packed
``p[15:8] p[7:0] v[11:4] v[3:0]|kp[11:8] kp[7:0] kd[11:4] kd[3:0]|t[11:8] t[7:0]``; each value is clamped
to its range, then u = int((x - min) (2^bits - 1) / (max - min)). Reply to the master ID: motor ID,
position 16, velocity 12, torque 12 (6 bytes; some firmware adds temperature and an error byte).
Special frames ``FF x7`` then FC enter motor mode, FD exit, FE set zero. Works on any python-can
interface: ``virtual`` in tests, ``socketcan`` on the robot.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable, Mapping

from drivers.errors import CommunicationError, NoReplyError, PortError

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])


@dataclass(frozen=True)
class MitRanges:
    """Scaling ranges of one model: +-p_max rad, +-v_max rad/s, +-t_max N m; kp 0..kp_max, kd 0..kd_max."""

    name: str
    p_max_rad: float
    v_max_rad_s: float
    t_max_nm: float
    kp_max: float = 500.0
    kd_max: float = 5.0


MIT_MODELS: Mapping[str, MitRanges] = MappingProxyType({
    "AK80-6": MitRanges("AK80-6", 12.5, 22.5, 12.0),
    "AK70-10": MitRanges("AK70-10", 12.5, 50.0, 24.0),
    "AK10-9": MitRanges("AK10-9", 12.5, 50.0, 65.0),
})


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """Clamp, then scale to an unsigned integer of ``bits`` bits."""
    x = lo if x < lo else hi if x > hi else x
    return int((x - lo) * ((1 << bits) - 1) / (hi - lo))


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    return u * (hi - lo) / ((1 << bits) - 1) + lo


def pack_command(r: MitRanges, p_rad: float, v_rad_s: float, kp: float, kd: float, t_nm: float) -> bytes:
    """The 8-byte command frame (values clamped to the model's ranges)."""
    p = float_to_uint(p_rad, -r.p_max_rad, r.p_max_rad, 16)
    v = float_to_uint(v_rad_s, -r.v_max_rad_s, r.v_max_rad_s, 12)
    kpu = float_to_uint(kp, 0.0, r.kp_max, 12)
    kdu = float_to_uint(kd, 0.0, r.kd_max, 12)
    t = float_to_uint(t_nm, -r.t_max_nm, r.t_max_nm, 12)
    return bytes((p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (kpu >> 8), kpu & 0xFF, kdu >> 4,
                  ((kdu & 0xF) << 4) | (t >> 8), t & 0xFF))


def pack_command_into(buf: bytearray, r: MitRanges, p_rad: float, v_rad_s: float, kp: float, kd: float,
                      t_nm: float) -> None:
    """:func:`pack_command` into an existing 8-byte buffer (the control loop's path: no new objects)."""
    p = float_to_uint(p_rad, -r.p_max_rad, r.p_max_rad, 16)
    v = float_to_uint(v_rad_s, -r.v_max_rad_s, r.v_max_rad_s, 12)
    kpu = float_to_uint(kp, 0.0, r.kp_max, 12)
    kdu = float_to_uint(kd, 0.0, r.kd_max, 12)
    t = float_to_uint(t_nm, -r.t_max_nm, r.t_max_nm, 12)
    buf[0] = p >> 8
    buf[1] = p & 0xFF
    buf[2] = v >> 4
    buf[3] = ((v & 0xF) << 4) | (kpu >> 8)
    buf[4] = kpu & 0xFF
    buf[5] = kdu >> 4
    buf[6] = ((kdu & 0xF) << 4) | (t >> 8)
    buf[7] = t & 0xFF


def unpack_command(r: MitRanges, data: bytes) -> tuple[float, float, float, float, float]:
    """Inverse of :func:`pack_command` (what a motor, or its emulator, decodes)."""
    p = data[0] << 8 | data[1]
    v = data[2] << 4 | data[3] >> 4
    kp = (data[3] & 0xF) << 8 | data[4]
    kd = data[5] << 4 | data[6] >> 4
    t = (data[6] & 0xF) << 8 | data[7]
    return (uint_to_float(p, -r.p_max_rad, r.p_max_rad, 16), uint_to_float(v, -r.v_max_rad_s, r.v_max_rad_s, 12),
            uint_to_float(kp, 0.0, r.kp_max, 12), uint_to_float(kd, 0.0, r.kd_max, 12),
            uint_to_float(t, -r.t_max_nm, r.t_max_nm, 12))


@dataclass(frozen=True)
class MitReply:
    """A decoded reply."""

    motor_id: int
    position_rad: float
    velocity_rad_s: float
    torque_nm: float
    temperature_c: float | None = None
    error: int | None = None


def pack_reply(r: MitRanges, motor_id: int, p_rad: float, v_rad_s: float, t_nm: float) -> bytes:
    p = float_to_uint(p_rad, -r.p_max_rad, r.p_max_rad, 16)
    v = float_to_uint(v_rad_s, -r.v_max_rad_s, r.v_max_rad_s, 12)
    t = float_to_uint(t_nm, -r.t_max_nm, r.t_max_nm, 12)
    return bytes((motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF))


def unpack_reply(r: MitRanges, data: bytes) -> MitReply:
    if len(data) < 6:
        raise ValueError(f"MIT reply of {len(data)} bytes, expected 6 or 8")
    p = data[1] << 8 | data[2]
    v = data[3] << 4 | data[4] >> 4
    t = (data[4] & 0xF) << 8 | data[5]
    temp = float(data[6]) - 40.0 if len(data) >= 8 else None  # CubeMars: temperature + 40
    err = data[7] if len(data) >= 8 else None
    return MitReply(data[0], uint_to_float(p, -r.p_max_rad, r.p_max_rad, 16),
                    uint_to_float(v, -r.v_max_rad_s, r.v_max_rad_s, 12), uint_to_float(t, -r.t_max_nm, r.t_max_nm, 12),
                    temp, err)


def open_can(interface: str, channel: str, bitrate_bps: int = 1_000_000) -> Any:
    """Open a python-can bus; a failure is a PortError naming the channel."""
    import can

    try:
        return can.Bus(interface=interface, channel=channel, bitrate=bitrate_bps)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise PortError(f"CAN {interface}:{channel}", f"cannot open ({exc})") from exc


class MitMotor:
    """One MIT-mode actuator on a python-can bus."""

    def __init__(self, bus: Any, can_id: int, model: str = "AK80-6", *, name: str = "",
                 timeout_s: float = 0.01, clock: Callable[[], float] = time.monotonic, master_id: int = 0,
                 ranges: MitRanges | None = None) -> None:
        """``master_id``: the arbitration ID the motors answer on (the host's; 0 on most firmware).
        ``ranges``: the firmware's scaling ranges when they differ from the model's table."""
        self.bus = bus
        self.can_id = can_id
        self.master_id = master_id
        self.ignored_frames = 0  # frames on the reply ID that were not a reply (short, or garbled)
        self.ranges = ranges if ranges is not None else MIT_MODELS[model]
        self.timeout_s = timeout_s
        self.clock = clock
        self.device = f"CAN motor id {can_id}{f' ({name})' if name else ''} ({model})"
        self.last: MitReply | None = None
        self.last_reply_s: float | None = None
        self.sent_s: float | None = None

    def _send(self, data: bytes) -> None:
        import can

        try:
            self.bus.send(can.Message(arbitration_id=self.can_id, data=data, is_extended_id=False))
        except can.CanError as exc:
            raise CommunicationError(self.device, f"send failed ({exc})") from exc
        if self.sent_s is None:
            self.sent_s = self.clock()

    def enter_motor_mode(self) -> MitReply:
        self._send(ENTER_MOTOR_MODE)
        return self.wait_reply()

    def exit_motor_mode(self) -> None:
        self._send(EXIT_MOTOR_MODE)

    def set_zero(self) -> MitReply:
        self._send(SET_ZERO)
        return self.wait_reply()

    def command(self, p_rad: float, v_rad_s: float, kp: float, kd: float, t_nm: float) -> None:
        """Send one command; values outside the model's ranges are clamped (NaN is refused)."""
        values = (p_rad, v_rad_s, kp, kd, t_nm)
        if any(x != x for x in values):
            raise ValueError(f"{self.device}: NaN in command {values}")
        self._send(pack_command(self.ranges, *values))

    def accept(self, data: bytes) -> MitReply | None:
        """Take a reply's data if it is this motor's: its ID first, 6 or 8 bytes (else None, counted)."""
        if not data or data[0] != self.can_id:
            return None
        if len(data) not in (6, 8):
            self.ignored_frames += 1
            return None
        self.last = unpack_reply(self.ranges, bytes(data))
        self.last_reply_s = self.clock()
        return self.last

    def wait_reply(self) -> MitReply:
        deadline = self.clock() + self.timeout_s
        while True:
            left = deadline - self.clock()
            if left <= 0:
                raise NoReplyError(self.device, f"no reply within {self.timeout_s * 1e3:.1f} ms")
            msg = self.bus.recv(timeout=left)
            if msg is not None and self.accept_frame(msg):
                return self.last  # type: ignore[return-value]

    def accept_frame(self, msg: Any) -> MitReply | None:
        """A received frame, if it is this motor's reply: on the master ID, never a command frame that
        another node sent to a motor (its first byte can equal any motor's ID)."""
        if msg.arbitration_id != self.master_id or getattr(msg, "is_extended_id", False):
            return None
        return self.accept(msg.data)

    def silent(self) -> bool:
        """True when the motor has not answered for longer than the timeout since it was first addressed."""
        ref = self.last_reply_s if self.last_reply_s is not None else self.sent_s
        return ref is not None and self.clock() - ref > self.timeout_s


class MitGroup:
    """Several motors on one bus: one command each per cycle, then collect the replies (the CAN
    equivalent of a sync write + sync read); silent motors are reported, not raised."""

    def __init__(self, bus: Any, motors: list[MitMotor]) -> None:
        self.bus = bus
        self.motors = {m.can_id: m for m in motors}

    def exchange(self, commands: Mapping[int, tuple[float, float, float, float, float]],
                 wait_s: float = 0.001) -> list[MitMotor]:
        """Send every command, read replies until all arrived or ``wait_s`` passed; the silent motors.

        Replies that have already arrived are read even once ``wait_s`` has passed: a host descheduled
        past the deadline (a busy robot computer) must not call a motor silent whose reply is waiting."""
        for can_id, cmd in commands.items():
            self.motors[can_id].command(*cmd)
        pending = set(commands)
        deadline = time.monotonic() + wait_s
        while pending:
            left = deadline - time.monotonic()
            msg = self.bus.recv(timeout=max(left, 0.0))  # past the deadline: only what is already here
            if msg is None:
                if left <= 0:
                    break
                continue
            if not msg.data:
                continue
            m = self.motors.get(msg.data[0])
            if m is not None and m.accept_frame(msg):
                pending.discard(m.can_id)
        return [m for m in self.motors.values() if m.silent()]
