"""An emulated Bosch BNO055 on its UART (115200 8N1), on a pty, fed with samples by the world.

The register map holds chip ID 0xA0, the operating mode, UNIT_SEL and the data registers (gyro
0x14, quaternion 0x20, linear acceleration 0x28, gravity 0x2E, temperature 0x34, calibration 0x35),
int16 little-endian in the datasheet's units (100 LSB per m/s^2, 16 LSB per deg/s, 2^14 per unit
quaternion). Frames: write ``AA 00 reg len data`` -> ``EE 01``; read ``AA 01 reg len`` -> ``BB len
data``; a bad start byte -> ``EE 06``, a length over 128 -> ``EE 08``, an address past the map ->
``EE 04``. SYS_TRIGGER reset (0x20) puts the device back in CONFIG mode.

Fault switch: ``stalled`` (the sensor stops answering: an I2C/UART lock-up the datasheet warns of).
"""

from __future__ import annotations

import math
import struct

import numpy as np

from hil.pty import WireDevice

CHIP_ID = 0xA0
REG_GYRO, REG_QUAT, REG_LIA, REG_GRV, REG_TEMP, REG_CALIB = 0x14, 0x20, 0x28, 0x2E, 0x34, 0x35
REG_UNIT_SEL, REG_OPR_MODE, REG_SYS_TRIGGER = 0x3B, 0x3D, 0x3F
MAP_SIZE = 0x80


class Bno055Device(WireDevice):
    """A BNO055's UART protocol and register map; :meth:`set_sample` is the world's side."""

    def __init__(self, name: str = "imu", baud_bps: int = 115200, *, axes: tuple[int, int, int] = (0, 1, 2),
                 signs: tuple[int, int, int] = (1, 1, 1)) -> None:
        super().__init__(name, baud_bps)
        self.regs = bytearray(MAP_SIZE)
        self.regs[0] = CHIP_ID
        self.regs[1], self.regs[2], self.regs[3] = 0xFB, 0x32, 0x0F  # accel, mag, gyro chip IDs
        self.regs[REG_TEMP] = 25
        self.regs[REG_CALIB] = 0xFF
        self.axes, self.signs = tuple(axes), tuple(signs)
        self.stalled = False
        self.requests = 0
        self.samples = 0
        self._rx = bytearray()
        self.set_sample(np.zeros(3), np.zeros(3), (1.0, 0.0, 0.0, 0.0))

    def to_sensor(self, v_base: np.ndarray) -> np.ndarray:
        """Base-frame vector -> sensor axes (the inverse of the driver's ``axes``/``signs`` mapping)."""
        out = np.zeros(3)
        for i in range(3):
            out[self.axes[i]] = v_base[i] * self.signs[i]
        return out

    def set_sample(self, linear_acc_m_s2: np.ndarray, angular_vel_rad_s: np.ndarray,
                   quaternion_wxyz: tuple[float, float, float, float] | np.ndarray,
                   gravity_m_s2: np.ndarray | None = None) -> None:
        """The world's reading in the base frame (SI units): written to the data registers, quantized."""
        lin = self.to_sensor(np.asarray(linear_acc_m_s2, dtype=float)) * 100.0
        gyro = self.to_sensor(np.degrees(np.asarray(angular_vel_rad_s, dtype=float))) * 16.0
        quat = np.asarray(quaternion_wxyz, dtype=float) * (1 << 14)
        grv = self.to_sensor(np.zeros(3) if gravity_m_s2 is None else np.asarray(gravity_m_s2)) * 100.0

        def i16(values: np.ndarray) -> list[int]:
            return [max(-32768, min(32767, int(round(v)))) if math.isfinite(v) else 0 for v in values]

        struct.pack_into("<3h", self.regs, REG_GYRO, *i16(gyro))
        struct.pack_into("<4h", self.regs, REG_QUAT, *i16(quat))
        struct.pack_into("<3h", self.regs, REG_LIA, *i16(lin))
        struct.pack_into("<3h", self.regs, REG_GRV, *i16(grv))
        self.samples += 1

    @property
    def mode(self) -> int:
        return self.regs[REG_OPR_MODE]

    def respond(self, data: bytes) -> tuple[bytes, float]:
        self._rx += data
        out = bytearray()
        rx = self._rx
        while rx:
            if rx[0] != 0xAA:
                del rx[:1]
                if not self.stalled:
                    out += b"\xee\x06"
                continue
            if len(rx) < 4:
                break
            op, reg, n = rx[1], rx[2], rx[3]
            if op == 0x00:
                if len(rx) < 4 + n:
                    break
                payload = bytes(rx[4:4 + n])
                del rx[:4 + n]
                self.requests += 1
                if not self.stalled:
                    out += self._write(reg, payload)
            else:
                del rx[:4]
                self.requests += 1
                if not self.stalled:
                    out += self._read(reg, n)
        return bytes(out), 0.0

    def _read(self, reg: int, n: int) -> bytes:
        if n == 0 or n > 128:
            return b"\xee\x08"
        if reg + n > MAP_SIZE:
            return b"\xee\x04"
        return bytes((0xBB, n)) + bytes(self.regs[reg:reg + n])

    def _write(self, reg: int, payload: bytes) -> bytes:
        if not payload or len(payload) > 128:
            return b"\xee\x08"
        if reg + len(payload) > MAP_SIZE or reg < 0x3B:  # data and ID registers are read-only
            return b"\xee\x04"
        if reg <= REG_SYS_TRIGGER < reg + len(payload) and payload[REG_SYS_TRIGGER - reg] & 0x20:
            self.regs[REG_OPR_MODE] = 0x00  # reset: back to CONFIG mode
            return b"\xee\x01"
        self.regs[reg:reg + len(payload)] = payload
        return b"\xee\x01"
