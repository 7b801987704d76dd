"""HardwareBackend: the real robot behind the controller's :class:`controller.backend.Backend` interface.

Built from a :class:`drivers.setup.HardwareSetup` (``parse_hardware(cfg.hardware, cfg.source)``). Per
cycle and per Dynamixel bus: one Sync Write of every goal, one Sync Read of every state (joints and
grippers, addresses 122..135; every ``health_every`` cycles 122..146, adding voltage and temperature);
the BNO055 is polled without blocking. A servo that stops answering, or raises a hardware alert, is a
:class:`DeviceFault` in the RobotState (fatal once it has been silent ``max_missed_cycles`` cycles, or
at once for an alert) and gets no more goals; nothing a device does raises out of :meth:`read`.

:meth:`open` checks every device (port, ping, model number, hardware error, operating mode) before it
sends anything that moves the robot; a problem there raises a DriverError naming the device.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from controller.backend import (N_JOINTS, Command, DeviceFault, GripperCommand, GripperState, ImuSample,
                                RobotState)
from drivers.bno055 import Bno055, to_base
from drivers.dynamixel import protocol as proto
from drivers.dynamixel.bus import CycleIO, DynamixelBus
from drivers.dynamixel.models import (MODELS, RAD_PER_TICK, RAD_S_PER_UNIT, Model, OperatingMode,
                                      describe_hardware_error, model_name, return_delay_to_s)
from drivers.errors import (CommandRejectedError, DriverError, HardwareAlertError, ModelMismatchError)
from drivers.gripper import GripperLogic, GripperReading
from drivers.setup import LIMBS, HardwareSetup

READ_ADDRESS = 122  # Moving, Moving Status, Present PWM, Present Current/Load, Velocity, Position
READ_SIZE = 14
HEALTH_SIZE = 25  # ... through Present Input Voltage (144) and Present Temperature (146)
GOAL_ADDRESS = 116
TORQUE_ADDRESS = 64
GOAL_CURRENT_ADDRESS = 102
_STATE = struct.Struct("<BB2xhii")  # moving, moving status, (pwm), current/load, velocity, position


@dataclass
class DeviceHealth:
    """What the backend knows about one device's condition."""

    device: str
    errors: int = 0
    last_error: str = ""
    missed_cycles: int = 0
    temperature_c: float = math.nan
    voltage_v: float = math.nan
    hardware_error: int = 0
    fatal: bool = False


@dataclass
class _Servo:
    """One servo on a bus: a joint (index 0..11) or a gripper (limb index)."""

    id: int
    model: Model
    device: str
    joint: int = -1
    gripper: int = -1
    slot: int = 0  # index in its bus's CycleIO
    bus: int = 0  # index of its bus
    direction: int = 1
    zero_ticks: int = 2048
    health: DeviceHealth = field(default_factory=lambda: DeviceHealth(""))


@dataclass
class _Bus:
    bus: DynamixelBus
    servos: list[_Servo]
    io: CycleIO
    goals: list[int]
    mask: list[bool]


class HardwareBackend:
    """Dynamixel joints and grippers, and a BNO055, as one Backend (real time, not lockstep)."""

    lockstep = False

    def __init__(self, setup: HardwareSetup, *, ports: dict[str, object] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """``ports`` may give already-open port objects by bus name (or "imu"), e.g. emulators in tests."""
        mit = [j.name for j in setup.joints if j.kind != "dynamixel"]
        if mit:
            raise DriverError(f"{setup.source}: hardware.joints.{mit[0]}",
                              "MIT-mode CAN joints are driven by drivers.mit_can; HardwareBackend runs "
                              "Dynamixel joints only so far")
        self.setup = setup
        self.clock = clock
        self._ports = dict(ports or {})
        self._buses: list[_Bus] = []
        self._joint_servo: list[_Servo] = []
        self._grippers: list[GripperLogic] = []
        self._gripper_servo: list[_Servo] = []
        self._gripper_by_servo: dict[tuple[int, int], GripperLogic] = {}
        self._imu: Bno055 | None = None
        self._pos = np.zeros(N_JOINTS)
        self._vel = np.zeros(N_JOINTS)
        self._eff = np.zeros(N_JOINTS)
        self._lo = np.array([j.min_rad for j in setup.joints])
        self._hi = np.array([j.max_rad for j in setup.joints])
        self._cycle = 0
        self._torque_on: bool | None = None
        self._open = False

    # ------------------------------------------------------------------ set-up
    def open(self, control_period_s: float) -> RobotState:
        s = self.setup
        self.control_period_s = control_period_s
        try:
            for b in s.buses:
                self._open_bus(b.name)
            if s.imu is not None:
                port = self._ports.get("imu", s.imu.port)
                self._imu = Bno055(port, s.imu.baud_bps, mode=s.imu.mode, retries=s.imu.retries).open()
        except BaseException:
            self.close()
            raise
        self._open = True
        t = self.clock()
        for k, g in enumerate(self._grippers):
            srv = self._gripper_servo[k]
            bus = self._bus_of(srv)
            mv, ms, cur, _, pos = _STATE.unpack(bus.io.data[srv.slot][:READ_SIZE])
            g.start(GripperReading(pos, mv, ms, cur), t)
            bus.goals[srv.slot] = g.goal_ticks
        return self.read()

    def _open_bus(self, name: str) -> None:
        s = self.setup
        b = s.bus(name)
        names: dict[int, str] = {}
        members: list[tuple[int, Model, int, int, int, int]] = []  # id, model, joint, gripper, dir, zero
        for k, j in enumerate(s.joints):
            if j.bus == name:
                names[j.id] = j.name
                members.append((j.id, MODELS[j.model], k, -1, j.direction, j.zero_ticks))
        for k, g in enumerate(s.grippers):
            if g.bus == name:
                names[g.id] = f"gripper {g.limb}"
                members.append((g.id, MODELS[g.model], -1, k, g.direction, g.zero_ticks))
        bus = DynamixelBus(self._ports.get(name, b.port), b.baud_bps, retries=s.retries, latency_s=b.latency_s,
                           return_delay_s=b.return_delay_s, margin_s=b.margin_s, names=names)
        bus.open()
        self._buses.append(_Bus(bus, [], None, [], []))  # type: ignore[arg-type]  (closed on failure)
        servos = []
        delays = [b.return_delay_s]
        for dev_id, model, joint, grip, direction, zero in members:
            dev = bus.device(dev_id)
            reply = bus.ping(dev_id)  # silent / CRC -> NoReplyError / CorruptReplyError naming the servo
            if reply.model_number != model.model_number:
                raise ModelMismatchError(dev, f"model number {reply.model_number} ({model_name(reply.model_number)}), "
                                              f"expected {model.model_number} ({model.name})")
            head = bus.read(dev_id, 0, 12)  # raises HardwareAlertError (with the error bits) on an alert
            hw = bus.read_int(dev_id, 70, 1)
            if hw:
                raise HardwareAlertError(dev, hw, f"hardware error: {describe_hardware_error(hw)[1]} "
                                                  f"(status 0x{hw:02X}); reboot clears it")
            delays.append(return_delay_to_s(head[9]))
            mode = head[11]
            torque = bus.read_int(dev_id, TORQUE_ADDRESS, 1)
            want = {OperatingMode.POSITION, OperatingMode.EXTENDED_POSITION} if joint >= 0 else \
                {OperatingMode.CURRENT_BASED_POSITION if model.has_current else OperatingMode.POSITION}
            if mode not in want:
                target = min(want)
                if torque:
                    raise DriverError(dev, f"operating mode {mode}, expected {int(target)} ({target.name.lower()}); "
                                           "turn torque off so it can be set")
                bus.write_int(dev_id, 11, 1, int(target))  # EEPROM, torque is off: a set-up write, no motion
            srv = _Servo(dev_id, model, dev, joint, grip, len(servos), len(self._buses) - 1, direction, zero,
                         DeviceHealth(dev))
            servos.append(srv)
            if joint >= 0:
                self._joint_servo.append(srv)
            if torque and self._torque_on is None:
                self._torque_on = True
        bus.return_delay_s = max(delays)
        ids = [sv.id for sv in servos]
        io = CycleIO(bus, ids, write_address=GOAL_ADDRESS, write_size=4, read_address=READ_ADDRESS,
                     read_size=READ_SIZE)
        self._buses[-1] = _Bus(bus, servos, io, [0] * len(ids), [True] * len(ids))
        if io.read(READ_ADDRESS, HEALTH_SIZE) < len(ids):
            missing = [sv.device for sv, f in zip(servos, io.fresh) if not f]
            raise DriverError(missing[0], "stopped answering during start-up")
        for k, sv in enumerate(servos):
            self._buses[-1].goals[k] = _STATE.unpack(io.data[k][:READ_SIZE])[4]  # hold where it is
        self._joint_servo.sort(key=lambda sv: sv.joint)
        for sv in servos:
            if sv.gripper >= 0:
                self._grippers.append(GripperLogic(s.grippers[sv.gripper]))
                self._gripper_servo.append(sv)
        order = sorted(range(len(self._grippers)), key=lambda k: self._gripper_servo[k].gripper)
        self._grippers = [self._grippers[k] for k in order]
        self._gripper_servo = [self._gripper_servo[k] for k in order]
        self._gripper_by_servo = {(sv.id, sv.bus): g for sv, g in zip(self._gripper_servo, self._grippers)}

    def _bus_of(self, srv: _Servo) -> _Bus:
        return self._buses[srv.bus]

    def close(self) -> None:
        for b in self._buses:
            try:
                b.bus.close()
            except DriverError:
                pass
        self._buses = []
        if self._imu is not None:
            self._imu.close()
            self._imu = None
        self._open = False

    # ------------------------------------------------------------------ per cycle
    def health(self) -> dict[str, DeviceHealth]:
        """Per-device condition: error counts, last error, temperature, voltage."""
        out = {sv.device: sv.health for b in self._buses for sv in b.servos}
        if self._imu is not None:
            out[self._imu.device] = DeviceHealth(self._imu.device, self._imu.errors, self._imu.last_error)
        return out

    def read(self) -> RobotState:
        t = self.clock()
        self._cycle += 1
        health_cycle = self._cycle % self.setup.health_every == 0
        size = HEALTH_SIZE if health_cycle else READ_SIZE
        faults: list[DeviceFault] = []
        any_fresh = False
        for b in self._buses:
            crc_before = b.bus.rx.crc_errors
            # retry within the cycle only for a fresh dropout: a servo already missing gets one try a cycle
            retries = 0 if any(sv.health.missed_cycles for sv in b.servos) else None
            try:
                b.io.read(READ_ADDRESS, size, retries)
            except DriverError as exc:  # the port itself failed: every servo on it is missing this cycle
                for k in range(len(b.io.fresh)):
                    b.io.fresh[k] = False
                faults.append(DeviceFault(f"port {b.bus.port_name}", "port", str(exc), fatal=False))
            crc = b.bus.rx.crc_errors > crc_before
            for k, sv in enumerate(b.servos):
                h = sv.health
                if not b.io.fresh[k]:
                    h.missed_cycles += 1
                    h.errors += 1
                    err = b.io.errors[k]
                    kind = "status" if err & 0x7F else ("crc" if crc else "timeout")
                    h.last_error = (f"status error: {proto.describe_error(err)}" if kind == "status"
                                    else "reply failed the CRC check" if kind == "crc" else "no reply")
                    if h.missed_cycles >= self.setup.max_missed_cycles:
                        h.fatal = True
                    faults.append(DeviceFault(sv.device, kind, h.last_error, fatal=h.fatal))
                    continue
                h.missed_cycles = 0
                data = b.io.data[k]
                mv, ms, cur, vel, pos = _STATE.unpack_from(data)
                if size == HEALTH_SIZE:
                    h.voltage_v = (data[22] | data[23] << 8) * 0.1
                    h.temperature_c = float(data[24])
                if b.io.errors[k] & proto.ERROR_ALERT and not h.hardware_error:
                    self._on_alert(b, sv)
                if h.hardware_error:
                    kind, text = describe_hardware_error(h.hardware_error)
                    faults.append(DeviceFault(sv.device, kind, f"hardware alert: {text}", fatal=True))
                if sv.joint >= 0:
                    j = sv.joint
                    any_fresh = True
                    self._pos[j] = sv.direction * (pos - sv.zero_ticks) * RAD_PER_TICK
                    self._vel[j] = sv.direction * vel * RAD_S_PER_UNIT
                    self._eff[j] = sv.direction * sv.model.effort_nm(cur)
                else:
                    g = self._gripper_by_servo[sv.id, sv.bus]
                    g.update(GripperReading(pos, mv, ms, cur), t)
                    if h.hardware_error or h.fatal:
                        g.fail("device")
        grippers = self._gripper_states(faults, t)
        imu = self._read_imu(t, faults)
        for b in self._buses:
            for k, sv in enumerate(b.servos):
                b.mask[k] = not (sv.health.fatal or sv.health.hardware_error)
        return RobotState(t, self._pos.copy(), self._vel.copy(), self._eff.copy(), imu, grippers,
                          tuple(faults), valid=any_fresh)

    def _on_alert(self, b: _Bus, sv: _Servo) -> None:
        try:
            sv.health.hardware_error = b.bus.read_int(sv.id, 70, 1) or 0x80
        except HardwareAlertError as exc:
            sv.health.hardware_error = exc.hw_error or 0x80
        except DriverError:
            sv.health.hardware_error = 0x80
        sv.health.errors += 1
        sv.health.fatal = True
        sv.health.last_error = f"hardware alert: {describe_hardware_error(sv.health.hardware_error)[1]}"

    def _gripper_states(self, faults: list[DeviceFault], t: float) -> tuple[GripperState, ...]:
        if not self._grippers:
            return (GripperState.FAULT,) * len(LIMBS)
        out = []
        for g in self._grippers:
            if g.state is GripperState.FAULT and g.fault_kind != "device":
                faults.append(DeviceFault(g.describe(), g.fault_kind, f"{g.describe()}: {g.fault_kind}", fatal=False))
            out.append(g.state)
        return tuple(out)

    def _read_imu(self, t: float, faults: list[DeviceFault]) -> ImuSample:
        imu, s = self._imu, self.setup.imu
        if imu is None or s is None:
            return ImuSample(np.zeros(3), np.zeros(3), valid=False)
        errors = imu.errors
        imu.poll()
        if imu.errors > errors:
            faults.append(DeviceFault("imu", "imu", imu.last_error, fatal=False))
        r = imu.latest
        if r is None:
            return ImuSample(np.zeros(3), np.zeros(3), valid=False)
        lin, gyro = to_base(r, s.axes, s.signs)
        return ImuSample(lin, gyro, valid=(t - r.t_s) <= s.max_age_s)

    def write(self, command: Command) -> None:
        """Send one cycle's goals; a malformed or out-of-range command raises and sends nothing."""
        if not self._open:
            raise DriverError("hardware backend", "not open")
        q = np.asarray(command.joint_pos_rad, dtype=float)
        if q.shape != (N_JOINTS,):
            raise CommandRejectedError("hardware backend", f"joint_pos_rad has shape {q.shape}, expected (12,)")
        bad = ~np.isfinite(q) | (q < self._lo) | (q > self._hi)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            js = self.setup.joints[j]
            raise CommandRejectedError(f"joint {js.name} ({self._joint_servo[j].device})",
                                       f"command {float(q[j])!r} rad refused (allowed {js.min_rad:g}..{js.max_rad:g}); nothing sent")
        if len(command.grippers) != len(LIMBS) or not all(isinstance(c, GripperCommand) for c in command.grippers):
            raise CommandRejectedError("hardware backend", f"grippers must be {len(LIMBS)} GripperCommand values")
        t = self.clock()
        buses = self._buses
        for j, sv in enumerate(self._joint_servo):
            buses[sv.bus].goals[sv.slot] = sv.zero_ticks + sv.direction * int(round(q[j] / RAD_PER_TICK))
        for k, g in enumerate(self._grippers):
            if g.command(command.grippers[k], t):
                sv = self._gripper_servo[k]
                b = self._bus_of(sv)
                b.goals[sv.slot] = g.goal_ticks
                if g.model.has_current and g.state is GripperState.CLOSING and not sv.health.fatal:
                    try:
                        b.bus.write_int(sv.id, GOAL_CURRENT_ADDRESS, 2, g.goal_current_raw)
                    except DriverError as exc:
                        sv.health.errors += 1
                        sv.health.last_error = str(exc)
        for b in self._buses:
            b.io.write(b.goals, b.mask)
        if command.torque_on != self._torque_on:
            value = b"\x01" if command.torque_on else b"\x00"
            for b in self._buses:
                items = [(sv.id, value) for sv, m in zip(b.servos, b.mask) if m]
                if items:
                    b.bus.sync_write(TORQUE_ADDRESS, 1, items)
            self._torque_on = command.torque_on
