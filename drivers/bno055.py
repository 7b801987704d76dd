"""Bosch BNO055 IMU over its UART protocol (115200 8N1).

Write ``AA 00 reg len data`` -> ``EE 01``; read ``AA 01 reg len`` -> ``BB len data`` or ``EE status``.
Units (UNIT_SEL = 0: m/s^2, deg/s): accelerations 100 LSB per m/s^2, gyro 16 LSB per deg/s,
quaternion 2^14 LSB per unit. A 26-byte read (gyro .. linear acceleration) takes ~2.8 ms on the wire,
longer than a 500 Hz cycle, so the control loop uses :meth:`Bno055.poll`: it sends a request, returns at
once, and picks the answer up on a later cycle; :meth:`Bno055.read_sample` is the blocking form.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from drivers.errors import ImuError, NoReplyError, PortError

CHIP_ID = 0xA0
REG_CHIP_ID = 0x00
REG_GYRO = 0x14  # gyro 0x14, euler 0x1A, quaternion 0x20, linear acceleration 0x28 (each int16 LE)
REG_UNIT_SEL = 0x3B
REG_OPR_MODE = 0x3D
REG_SYS_TRIGGER = 0x3F
MODES = {"CONFIG": 0x00, "IMU": 0x08, "NDOF": 0x0C}
SAMPLE_LEN = 0x2E - REG_GYRO  # 26 bytes: gyro(6) euler(6) quaternion(8) linear accel(6)
STATUS_TEXT = {
    0x01: "write success", 0x02: "read fail", 0x03: "write fail", 0x04: "invalid register address",
    0x05: "register map write disabled", 0x06: "wrong start byte", 0x07: "bus overrun",
    0x08: "maximum length error", 0x09: "minimum length error", 0x0A: "receive character timeout",
}
RETRYABLE = {0x02, 0x03, 0x06, 0x07, 0x0A}
ACC_LSB_PER_M_S2 = 100.0
GYRO_LSB_PER_DEG_S = 16.0
QUAT_LSB = float(1 << 14)


@dataclass(frozen=True)
class ImuReading:
    """One sample in the sensor frame, SI units."""

    t_s: float
    linear_acc_m_s2: np.ndarray  # (3,) gravity removed by the fusion (IMU/NDOF modes)
    angular_vel_rad_s: np.ndarray  # (3,)
    quaternion_wxyz: np.ndarray  # (4,)


def decode_sample(data: bytes, t_s: float) -> ImuReading:
    """Decode the 26 bytes read from 0x14 (gyro .. linear acceleration)."""
    v = struct.unpack("<13h", data)
    gyro = np.radians(np.array(v[0:3], dtype=float) / GYRO_LSB_PER_DEG_S)
    quat = np.array(v[6:10], dtype=float) / QUAT_LSB
    lin = np.array(v[10:13], dtype=float) / ACC_LSB_PER_M_S2
    return ImuReading(t_s, lin, gyro, quat)


QUAT_NORM_TOL = 0.05  # the fused quaternion is unit to a few LSB of 2^14


def implausible(r: ImuReading) -> str:
    """Why a fused sample cannot be right, or "".

    The UART protocol has no checksum: one noise byte inside a reply shifts every field after it and
    still decodes. The fusion modes' quaternion is a unit quaternion, so a shifted reply shows as a norm
    away from 1; a sensor that reset sits in CONFIG mode and reads all zeros."""
    n = float(np.linalg.norm(r.quaternion_wxyz))
    if abs(n - 1.0) <= QUAT_NORM_TOL:
        return ""
    if n == 0.0:
        return "all-zero quaternion (the sensor is in CONFIG mode: did it reset?)"
    return f"quaternion norm {n:.3f}, not 1 (a shifted or garbled reply)"


class Bno055:
    """A BNO055 on a serial port (pyserial URL, path, or an open port object)."""

    def __init__(self, port: str | Any, baud_bps: int = 115200, *, mode: str = "IMU", retries: int = 2,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        if mode not in MODES:
            raise ValueError(f"BNO055 mode must be one of {', '.join(MODES)}, got {mode!r}")
        self._port = None if isinstance(port, str) else port
        self.port_name = port if isinstance(port, str) else str(getattr(port, "port", type(port).__name__))
        self.baud_bps = baud_bps
        self.mode = mode
        self.retries = retries
        self.clock, self.sleep = clock, sleep
        self.device = f"imu (BNO055) on {self.port_name}"
        self._rx = bytearray()
        self._pending_since: float | None = None
        self.latest: ImuReading | None = None
        self.errors = 0
        self.last_error = ""

    # ------------------------------------------------------------------ wire
    def _timeout_s(self, n_bytes: int) -> float:
        return n_bytes * 10.0 / self.baud_bps + 0.005

    def _need(self) -> Any:
        if self._port is None:
            raise PortError(self.device, "not open")
        return self._port

    def _exchange(self, request: bytes, reply_len: int) -> bytes:
        """Send and collect a reply (``EE xx`` or ``BB len data``); raises ImuError / NoReplyError."""
        port = self._need()
        status = None
        for _ in range(self.retries + 1):
            port.reset_input_buffer()
            port.write(request)
            deadline = self.clock() + self._timeout_s(len(request) + reply_len)
            buf = bytearray()
            while self.clock() < deadline:
                buf += port.read(max(1, (reply_len if buf[:1] == b"\xbb" else 2) - len(buf)))
                if len(buf) >= 2 and buf[0] == 0xEE:
                    status = buf[1]
                    break
                if len(buf) >= 2 and buf[0] == 0xBB and len(buf) >= 2 + buf[1]:
                    return bytes(buf[2:2 + buf[1]])
                while buf and buf[0] not in (0xEE, 0xBB):
                    del buf[:1]
            else:
                status = None
            if status == 0x01:
                return b""
            self.errors += 1
            if status is not None and status not in RETRYABLE:
                break
        if status is None:
            raise NoReplyError(self.device, f"no reply ({self.retries + 1} tries)")
        raise ImuError(self.device, status, f"error status 0x{status:02X} ({STATUS_TEXT.get(status, 'unknown')})")

    def read_registers(self, reg: int, n: int) -> bytes:
        if not 1 <= n <= 128:
            raise ValueError("a BNO055 transfer is 1..128 bytes")
        data = self._exchange(bytes((0xAA, 0x01, reg, n)), 2 + n)
        if len(data) != n:
            raise ImuError(self.device, None, f"read of {n} bytes at 0x{reg:02X} returned {len(data)}")
        return data

    def write_register(self, reg: int, data: bytes) -> None:
        self._exchange(bytes((0xAA, 0x00, reg, len(data))) + data, 2)

    # ------------------------------------------------------------------ set-up
    def open(self) -> "Bno055":
        """Open the port, check the chip ID, select SI units and the fusion mode."""
        if self._port is None:
            from drivers.dynamixel.bus import open_port

            self._port = open_port(self.port_name, self.baud_bps, timeout_s=0.005, low_latency=False)
        chip = self.read_registers(REG_CHIP_ID, 1)[0]
        if chip != CHIP_ID:
            raise ImuError(self.device, None, f"chip ID 0x{chip:02X}, expected 0x{CHIP_ID:02X} (is it a BNO055?)")
        self.write_register(REG_OPR_MODE, bytes((MODES["CONFIG"],)))
        self.sleep(0.02)  # any mode -> CONFIG: 19 ms
        self.write_register(REG_UNIT_SEL, b"\x00")  # m/s^2, deg/s, degrees, Celsius
        self.write_register(REG_OPR_MODE, bytes((MODES[self.mode],)))
        self.sleep(0.01)  # CONFIG -> fusion: 7 ms
        return self

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except (OSError, ValueError):
                pass
            self._port = None

    # ------------------------------------------------------------------ samples
    def read_sample(self) -> ImuReading:
        """Blocking read of gyro, quaternion and linear acceleration."""
        r = decode_sample(self.read_registers(REG_GYRO, SAMPLE_LEN), self.clock())
        why = implausible(r)
        if why:
            self.errors += 1
            raise ImuError(self.device, None, f"sample refused: {why}")
        self.latest = r
        return self.latest

    def poll(self) -> ImuReading | None:
        """Non-blocking: collect a finished answer (if any), then keep one request in flight.

        Returns a new reading when one arrived this call; errors are counted, not raised.
        """
        port = self._need()
        fresh = None
        now = self.clock()
        if self._pending_since is not None:
            try:
                n = getattr(port, "in_waiting", 0)
                if n:
                    self._rx += port.read(n)
            except (OSError, ValueError) as exc:
                self._note(f"read failed ({exc})")
                self._pending_since = None
            rx = self._rx
            while rx and rx[0] not in (0xBB, 0xEE):
                del rx[:1]
            if len(rx) >= 2 and rx[0] == 0xEE:
                self._note(f"error status 0x{rx[1]:02X} ({STATUS_TEXT.get(rx[1], 'unknown')})")
                rx.clear()
                self._pending_since = None
            elif len(rx) >= 2 + SAMPLE_LEN and rx[0] == 0xBB:
                if rx[1] == SAMPLE_LEN:
                    r = decode_sample(bytes(rx[2:2 + SAMPLE_LEN]), now)
                    why = implausible(r)
                    if why:
                        self._note(f"sample refused: {why}")
                    else:
                        fresh = self.latest = r
                else:
                    self._note(f"reply of {rx[1]} bytes, expected {SAMPLE_LEN}")
                rx.clear()
                self._pending_since = None
            elif self._pending_since is not None and now - self._pending_since > 4 * self._timeout_s(30):
                self._note("no reply")
                rx.clear()
                self._pending_since = None
        if self._pending_since is None:
            try:
                port.write(bytes((0xAA, 0x01, REG_GYRO, SAMPLE_LEN)))
                self._pending_since = now
            except (OSError, ValueError) as exc:
                self._note(f"write failed ({exc})")
        return fresh

    def _note(self, text: str) -> None:
        self.errors += 1
        self.last_error = text


def to_base(reading: ImuReading, axes: tuple[int, int, int], signs: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Map a reading's vectors into the base frame (axis permutation and signs)."""
    idx = list(axes)
    s = np.asarray(signs, dtype=float)
    return reading.linear_acc_m_s2[idx] * s, reading.angular_vel_rad_s[idx] * s

