"""HardwareBackend: the real robot behind the controller's :class:`controller.backend.Backend` interface.

Built from a :class:`drivers.setup.HardwareSetup` (``parse_hardware(cfg.hardware, cfg.source)``). Per
cycle and per Dynamixel bus: one Sync Write of every goal, one Sync Read of every state (joints and
grippers, addresses 122..135; every ``health_every`` cycles 122..146, adding voltage and temperature).
Per CAN channel of MIT-mode joints: :meth:`write` sends one command frame per actuator (position and
velocity feed-forward from the Command, kp/kd from the setup, torque 0) and :meth:`read` collects the
replies (waiting at most ``reply_wait_s`` after the last command). The BNO055 is polled without blocking.

A device that stops answering, or reports a hardware error, is a :class:`DeviceFault` in the RobotState
(fatal once it has been silent ``max_missed_cycles`` cycles, or at once for an alert) and gets no more
goals; nothing a device does raises out of :meth:`read`. A fatal device that is silent is no longer
waited for (out of the Sync Read; no CAN command), so it costs the cycle no timeout; it is probed every
``probe_every`` cycles without waiting (a Ping; an exit-motor-mode frame on CAN) and reported as
"recovered" when it answers again. It stays fatal (no goals) until the backend is reopened.

:meth:`open` checks every device (port, ping, model number, hardware error, operating mode; every MIT
actuator answers an exit-motor-mode frame) before it sends anything that moves the robot; a problem
there raises a DriverError naming the device. Only then do the MIT actuators enter motor mode, which
their firmware does limp (kp = kd = torque = 0) until the first command.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from controller.backend import (N_JOINTS, Command, DeviceFault, GripperCommand, GripperState, ImuSample,
                                RobotState)
from drivers.bno055 import Bno055, to_base
from drivers.dynamixel import protocol as proto
from drivers.dynamixel.bus import CycleIO, DynamixelBus
from drivers.dynamixel.models import (MODELS, RAD_PER_TICK, RAD_S_PER_UNIT, Model, OperatingMode,
                                      describe_hardware_error, model_name, return_delay_to_s)
from drivers.errors import (CommandRejectedError, DriverError, HardwareAlertError, HardwareConfigError,
                            ModelMismatchError, NoReplyError)
from drivers.gripper import GripperLogic, GripperReading
from drivers.mit_can import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, MitMotor, MitReply, open_can, pack_command_into)
from drivers.setup import LIMBS, CanSetup, HardwareSetup

READ_ADDRESS = 122  # Moving, Moving Status, Present PWM, Present Current/Load, Velocity, Position
READ_SIZE = 14
HEALTH_SIZE = 25  # ... through Present Input Voltage (144) and Present Temperature (146)
GOAL_ADDRESS = 116
TORQUE_ADDRESS = 64
GOAL_CURRENT_ADDRESS = 102
TORQUE_OFF_TRIES = 3  # torque-off sends (each read back) per servo in the cycle that turns torque off
_STATE = struct.Struct("<BB2xhii")  # moving, moving status, (pwm), current/load, velocity, position
MIT_ERRORS = {1: "overheat", 2: "overcurrent", 3: "overvoltage", 4: "undervoltage", 5: "encoder",
              6: "phase_imbalance"}  # CubeMars error byte (8-byte replies)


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
    dropped: bool = False  # fatal and silent: out of the Sync Read, pinged every probe_every cycles
    drop_cycle: int = 0
    probing: bool = False  # a Ping went out whose answer has not been collected yet
    back: bool = False  # answered the last probe


@dataclass
class _Actuator:
    """One MIT-mode joint actuator: q = direction * p - zero_rad."""

    joint: int
    motor: MitMotor
    direction: int
    zero_rad: float
    kp: float
    kd: float
    frame: Any  # can.Message, preallocated; its 8 data bytes are rewritten in place every cycle
    health: DeviceHealth
    pending: bool = False  # a frame went out whose reply has not arrived
    send_failed: bool = False  # this cycle's frame could not be sent
    fresh: bool = False  # a reply arrived this cycle
    entered: bool = False  # in motor mode (close() takes it out)
    fatal_cycle: int = 0
    back: bool = False  # answered since it became fatal (the last probe)


@dataclass
class _CanBus:
    setup: CanSetup
    bus: Any
    own: bool  # opened here (closed here)
    actuators: list[_Actuator]
    by_id: dict[int, _Actuator]
    sent: bool = False  # commands went out since the last read
    sent_s: float = 0.0  # monotonic time of the last command sent


@dataclass
class _Bus:
    bus: DynamixelBus
    servos: list[_Servo]
    io: CycleIO
    goals: list[int]
    mask: list[bool]
    probing: bool = False  # a ping is out to a dropped servo


class HardwareBackend:
    """Joints on Dynamixel buses and/or MIT-mode CAN channels, Dynamixel grippers and a BNO055, as one
    Backend (real time, not lockstep)."""

    lockstep = False

    def __init__(self, setup: HardwareSetup, *, ports: dict[str, object] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """``ports`` may give already-open port objects by bus name (or "imu"), e.g. emulators in tests, or
        an open python-can bus by CAN channel name (otherwise the channel opens from its interface)."""
        for j in setup.joints:
            if j.kind == "mit" and not any(c.name == j.bus for c in setup.can):
                raise HardwareConfigError(f"{setup.source}: hardware.joints.{j.name}.can", f"no CAN channel {j.bus!r}")
        self.setup = setup
        self.clock = clock
        self._ports = dict(ports or {})
        self._buses: list[_Bus] = []
        self._joint_servo: list[_Servo] = []
        self._grippers: list[GripperLogic] = []
        self._gripper_servo: list[_Servo] = []
        self._gripper_by_servo: dict[tuple[int, int], GripperLogic] = {}
        self._imu: Bno055 | None = None
        self._can: list[_CanBus] = []
        self._joint_device: list[str] = [f"joint {j.name}" for j in setup.joints]
        self._pos = np.zeros(N_JOINTS)
        self._vel = np.zeros(N_JOINTS)
        self._eff = np.zeros(N_JOINTS)
        self._lo = np.array([j.min_rad for j in setup.joints])
        self._hi = np.array([j.max_rad for j in setup.joints])
        self._cycle = 0
        self._imu_t = -math.inf  # backend time of the last fresh IMU sample
        self._torque_on: bool | None = None
        # torque-off that could not be confirmed: (bus index, servo ID) -> why; retried every torque-off
        # cycle, reported by read() as a fatal DeviceFault naming the servo
        self._torque_unconfirmed: dict[tuple[int, int], str] = {}
        self._open = False

    # ------------------------------------------------------------------ set-up
    def open(self, control_period_s: float) -> RobotState:
        s = self.setup
        self.control_period_s = control_period_s
        try:
            for b in s.buses:
                self._open_bus(b.name)
            for c in s.can:
                self._open_can(c)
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
                self._joint_device[joint] = dev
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

    def _open_can(self, c: CanSetup) -> None:
        """Open one CAN channel; every actuator must answer before any enters motor mode."""
        import can

        s = self.setup
        members = [(k, j) for k, j in enumerate(s.joints) if j.kind == "mit" and j.bus == c.name]
        if not members:
            return
        given = self._ports.get(c.name)
        bus = given if given is not None else open_can(c.interface, c.channel, c.bitrate_bps)
        cb = _CanBus(c, bus, given is None, [], {})
        self._can.append(cb)  # registered first, so close() releases it if a check below fails
        for k, j in members:
            m = MitMotor(bus, j.id, j.model, name=j.name, timeout_s=c.timeout_s, master_id=c.master_id)
            m.device = f"{m.device} on CAN {c.interface}:{c.channel}"
            frame = can.Message(arbitration_id=j.id, data=bytearray(8), is_extended_id=False)
            a = _Actuator(k, m, j.direction, j.zero_rad, j.kp, j.kd, frame, DeviceHealth(m.device))
            cb.actuators.append(a)
            cb.by_id[j.id] = a
            self._joint_device[k] = m.device
        while bus.recv(timeout=0.0) is not None:  # stale frames from before
            pass
        for a in cb.actuators:  # exit motor mode is the firmware's rest state: a safe "are you there?"
            self._ask(a, EXIT_MOTOR_MODE, "exit motor mode (start-up check)")
        for a in cb.actuators:
            reply = self._ask(a, ENTER_MOTOR_MODE, "enter motor mode")
            a.entered = True
            self._take(a, reply)
            # the hold frame read() repeats until the first write: where it is, limp (kp = kd = 0)
            pack_command_into(a.frame.data, a.motor.ranges, reply.position_rad, 0.0, 0.0, 0.0, 0.0)

    def _ask(self, a: _Actuator, data: bytes, what: str) -> MitReply:
        """Send a special frame and wait for the reply, within the retry budget; NoReplyError names it."""
        m = a.motor
        tries = self.setup.retries + 1
        for _ in range(tries):
            m._send(data)
            try:
                return m.wait_reply()
            except NoReplyError:
                continue
        raise NoReplyError(m.device, f"{what}: no reply within {m.timeout_s * 1e3:.1f} ms ({tries} tries); "
                                     "no actuator was commanded")

    def _take(self, a: _Actuator, r: MitReply) -> None:
        """A reply's values into the joint arrays (offset and direction applied) and the health record."""
        j, d = a.joint, a.direction
        self._pos[j] = d * r.position_rad - a.zero_rad
        self._vel[j] = d * r.velocity_rad_s
        self._eff[j] = d * r.torque_nm
        h = a.health
        if r.temperature_c is not None:
            h.temperature_c = r.temperature_c
        if r.error and not h.hardware_error:
            h.hardware_error = r.error
            h.errors += 1
            h.last_error = f"motor error {r.error} ({MIT_ERRORS.get(r.error, 'unknown')})"

    def _bus_of(self, srv: _Servo) -> _Bus:
        return self._buses[srv.bus]

    def close(self) -> None:
        for cb in self._can:
            for a in cb.actuators:
                if a.entered:
                    try:
                        a.motor.exit_motor_mode()
                    except DriverError:
                        pass
                    a.entered = False
            if cb.own:
                try:
                    cb.bus.shutdown()
                except Exception:  # python-can raises its own types (or OSError) on a dead interface
                    pass
        self._can = []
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
    def bus_stats(self) -> dict[str, dict[str, float]]:
        """Per Dynamixel bus: packets and bytes, retry rounds, expired waits, CRC errors, wire and bus time."""
        out = {}
        for b in self._buses:
            d = b.bus
            out[d.port_name] = {"tx_packets": d.tx_packets, "tx_bytes": d.tx_bytes, "rx_bytes": d.rx_bytes,
                                "retries": d.timeouts, "expired_waits": d.expired_waits,
                                "expired_wait_s": d.expired_wait_s, "crc_errors": d.rx.crc_errors,
                                "corrupt": d.corrupt, "wire_time_s": d.wire_time_s(), "bus_time_s": d.bus_time_s()}
        return out

    def health(self) -> dict[str, DeviceHealth]:
        """Per-device condition: error counts, last error, temperature, voltage."""
        out = {sv.device: sv.health for b in self._buses for sv in b.servos}
        out.update((a.motor.device, a.health) for cb in self._can for a in cb.actuators)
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
        max_missed = self.setup.max_missed_cycles
        for b in self._buses:
            self._collect_probes(b)
            crc_before = b.bus.rx.crc_errors
            # retry within the cycle only for a fresh dropout: a servo already missing gets one try a cycle
            retries = 0 if any(sv.health.missed_cycles and not sv.dropped for sv in b.servos) else None
            try:
                b.io.read(READ_ADDRESS, size, retries)
            except DriverError as exc:  # the port itself failed: every servo on it is missing this cycle
                for k in range(len(b.io.fresh)):
                    b.io.fresh[k] = False
                faults.append(DeviceFault(f"port {b.bus.port_name}", "port", str(exc), fatal=False))
            crc = b.bus.rx.crc_errors > crc_before
            dropped_now = False
            for k, sv in enumerate(b.servos):
                h = sv.health
                if sv.dropped:
                    h.missed_cycles += 1
                    faults.append(DeviceFault(sv.device, "timeout", h.last_error, fatal=True))
                    if sv.gripper >= 0:
                        self._gripper_by_servo[sv.id, sv.bus].fail("device")
                    continue
                if not b.io.fresh[k]:
                    h.missed_cycles += 1
                    h.errors += 1
                    err = b.io.errors[k]
                    kind = "status" if err & 0x7F else ("crc" if crc else "timeout")
                    h.last_error = (f"status error: {proto.describe_error(err)}" if kind == "status"
                                    else "reply failed the CRC check" if kind == "crc" else "no reply")
                    if h.missed_cycles >= max_missed:
                        h.fatal = True
                        if kind != "status":  # silent or garbled: stop waiting for it every cycle
                            sv.dropped, sv.drop_cycle, dropped_now = True, self._cycle, True
                            h.last_error = (f"{h.last_error} for {h.missed_cycles} cycles: left out of the "
                                            f"sync read, pinged every {self.setup.probe_every} cycles")
                            kind = "timeout"
                    if h.fatal and sv.gripper >= 0:
                        self._gripper_by_servo[sv.id, sv.bus].fail("device")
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
                    faults.append(DeviceFault(sv.device, kind, f"hardware alert: {text}", fatal=h.fatal))
                elif h.fatal:
                    faults.append(DeviceFault(sv.device, "recovered", "answers again; gets no goals until the "
                                              "backend is reopened", fatal=True))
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
            if dropped_now:
                b.io.set_active([not sv.dropped for sv in b.servos])
            self._send_probes(b)
        for cb in self._can:
            any_fresh = self._can_read(cb, faults) or any_fresh
        grippers = self._gripper_states(faults, t)
        imu = self._read_imu(t, faults)
        for b in self._buses:
            for k, sv in enumerate(b.servos):
                b.mask[k] = not (sv.health.fatal or sv.health.hardware_error)
        if self._torque_unconfirmed:
            for bi, b in enumerate(self._buses):
                for sv in b.servos:
                    why = self._torque_unconfirmed.get((bi, sv.id))
                    if why is not None:
                        faults.append(DeviceFault(sv.device, "torque_off", why, fatal=True))
        return RobotState(t, self._pos.copy(), self._vel.copy(), self._eff.copy(), imu, grippers,
                          tuple(faults), valid=any_fresh)

    # ------------------------------------------------------------------ dead servos: probe, never wait
    def _send_probes(self, b: _Bus) -> None:
        """Ping each dropped servo whose turn it is, without waiting (the bus is idle after the sync read);
        the answer is collected before the bus's next send."""
        every = self.setup.probe_every
        for sv in b.servos:
            if sv.dropped and not sv.probing and (self._cycle - sv.drop_cycle) % every == 0:
                try:
                    b.bus.send_ping(sv.id)
                except DriverError:
                    return
                sv.probing = True
                b.probing = True

    def _collect_probes(self, b: _Bus) -> None:
        """Take the answers to earlier pings; a servo that answered rejoins the sync read (still fatal)."""
        if not b.probing:
            return
        b.probing = False
        try:
            got = b.bus.collect([sv.id for sv in b.servos if sv.probing])
        except DriverError:
            got = {}
        rejoined = False
        for sv in b.servos:
            if sv.probing:
                sv.probing = False
                sv.back = sv.id in got and len(got[sv.id].params) == 4  # error byte + model 2 + firmware
                if sv.back:
                    sv.dropped = False
                    sv.health.missed_cycles = 0
                    sv.health.last_error = "answered a ping after a silence"
                    rejoined = True
        if rejoined:
            b.io.set_active([not sv.dropped for sv in b.servos])

    # ------------------------------------------------------------------ MIT CAN
    def _can_read(self, cb: _CanBus, faults: list[DeviceFault]) -> bool:
        """Collect this cycle's replies; report the silent actuators; probe the fatal ones. Any fresh?"""
        import can

        bus = cb.bus
        if not cb.sent:  # no write since the last read: repeat the last frames, each motor answers a frame
            for a in cb.actuators:
                if not a.health.fatal:
                    self._can_send(cb, a, a.frame)
            cb.sent_s = time.monotonic()
        cb.sent = False
        for a in cb.actuators:
            a.fresh = False
        pending = sum(a.pending for a in cb.actuators)
        deadline = cb.sent_s + cb.setup.reply_wait_s
        master = cb.setup.master_id
        try:
            msg = bus.recv(timeout=0.0)
            while True:
                while msg is not None:
                    data = msg.data
                    if msg.arbitration_id == master and len(data) in (6, 8):
                        a = cb.by_id.get(data[0])
                        if a is not None:
                            r = a.motor.accept(data)
                            if r is not None:
                                if a.pending:
                                    a.pending = False
                                    pending -= 1
                                a.fresh = True
                                self._take(a, r)
                    msg = bus.recv(timeout=0.0)
                left = deadline - time.monotonic()
                if pending <= 0 or left <= 0:
                    break
                msg = bus.recv(timeout=left)
                if msg is None:
                    break
        except (can.CanError, OSError) as exc:
            faults.append(DeviceFault(f"CAN {cb.setup.interface}:{cb.setup.channel}", "port",
                                      f"receive failed ({exc})", fatal=False))
        any_fresh = False
        max_missed, every = self.setup.max_missed_cycles, self.setup.probe_every
        for a in cb.actuators:
            h = a.health
            if h.fatal:
                if a.fresh:
                    a.back = True
                if h.hardware_error:
                    kind = MIT_ERRORS.get(h.hardware_error, "motor_error")
                    faults.append(DeviceFault(a.motor.device, kind, h.last_error, fatal=True))
                elif a.back:
                    faults.append(DeviceFault(a.motor.device, "recovered", "answers again (exit-motor-mode probe);"
                                              " gets no commands until the backend is reopened", fatal=True))
                else:
                    h.missed_cycles += 1
                    faults.append(DeviceFault(a.motor.device, "timeout", h.last_error, fatal=True))
                if (self._cycle - a.fatal_cycle) % every == 0:
                    self._probe(cb, a)
                continue
            if a.fresh:
                h.missed_cycles = 0
                if h.hardware_error:  # the motor reported an error: stop commanding it, make it limp
                    self._make_fatal(cb, a)
                    faults.append(DeviceFault(a.motor.device, MIT_ERRORS.get(h.hardware_error, "motor_error"),
                                              h.last_error, fatal=True))
                    continue
                any_fresh = True
                continue
            kind = "timeout"
            if a.send_failed:  # its frame never went out (error already counted and named)
                kind, a.send_failed = "send", False
            else:
                h.errors += 1
                h.last_error = f"no reply within {cb.setup.reply_wait_s * 1e3:.1f} ms"
            a.pending = False
            h.missed_cycles += 1
            if h.missed_cycles >= max_missed:
                h.last_error = (f"{h.last_error}, {h.missed_cycles} cycles in a row: no longer commanded or "
                                f"waited for, probed every {every} cycles")
                self._make_fatal(cb, a)
            faults.append(DeviceFault(a.motor.device, kind, h.last_error, fatal=h.fatal))
        return any_fresh

    def _can_send(self, cb: _CanBus, a: _Actuator, frame: Any) -> None:
        import can

        try:
            cb.bus.send(frame)
        except (can.CanError, OSError) as exc:  # a full TX queue, a dead interface: this cycle misses it
            a.health.errors += 1
            a.health.last_error = f"send failed ({exc})"
            a.pending = False
            a.send_failed = True
            return
        a.pending = True

    def _make_fatal(self, cb: _CanBus, a: _Actuator) -> None:
        a.health.fatal = True
        a.fatal_cycle = self._cycle
        a.back = False
        self._probe(cb, a)  # at once: a motor we stop commanding must not keep its last command

    def _probe(self, cb: _CanBus, a: _Actuator) -> None:
        """Exit motor mode (limp), not waited for: its reply, if any, arrives in a later read."""
        import can

        a.back = False
        try:
            cb.bus.send(can.Message(arbitration_id=a.motor.can_id, data=EXIT_MOTOR_MODE, is_extended_id=False))
        except (can.CanError, OSError):
            pass

    def _on_alert(self, b: _Bus, sv: _Servo) -> None:
        """A status packet raised the alert bit: read which error (Hardware Error Status, 70) and whether
        the servo's Shutdown mask (63) turned its torque off for it. An error outside the mask (the
        default mask leaves an input-voltage error out) leaves the servo working: a warning, not fatal."""
        try:
            sv.health.hardware_error = b.bus.read_int(sv.id, 70, 1) or 0x80
        except HardwareAlertError as exc:
            sv.health.hardware_error = exc.hw_error or 0x80
        except DriverError:
            sv.health.hardware_error = 0x80
        try:
            shutdown = b.bus.read_despite_alert(sv.id, 63, 1)[0]
        except (DriverError, IndexError):
            shutdown = 0xFF  # unknown: assume the worst
        sv.health.errors += 1
        err = sv.health.hardware_error
        sv.health.fatal = err == 0x80 or bool(err & shutdown)
        sv.health.last_error = f"hardware alert: {describe_hardware_error(err)[1]}" + (
            "" if sv.health.fatal else " (outside the Shutdown mask: torque stays on)")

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
        if imu.poll() is not None:
            self._imu_t = t  # the sample's age in the backend's own clock (sim time in HIL)
        if imu.errors > errors:
            faults.append(DeviceFault("imu", "imu", imu.last_error, fatal=False))
        r = imu.latest
        if r is None:
            return ImuSample(np.zeros(3), np.zeros(3), valid=False)
        lin, gyro = to_base(r, s.axes, s.signs)
        return ImuSample(lin, gyro, valid=(t - self._imu_t) <= s.max_age_s)

    def write(self, command: Command) -> None:
        """Send one cycle's goals; a malformed or out-of-range command raises and sends nothing.

        ``torque_on=False`` (the e-stop) turns torque off on every servo of every bus, faulty ones
        included, and confirms it by reading Torque Enable back (:meth:`_torque_off`); only then is the
        cost of a read-back paid, a torque-on cycle sends what it always did. A bus whose port fails is
        collected, not raised at once: the other buses and the MIT actuators still get this cycle's
        frames, then the first error is raised (the others attached as notes)."""
        if not self._open:
            raise DriverError("hardware backend", "not open")
        q = np.asarray(command.joint_pos_rad, dtype=float)
        if q.shape != (N_JOINTS,):
            raise CommandRejectedError("hardware backend", f"joint_pos_rad has shape {q.shape}, expected (12,)")
        bad = ~np.isfinite(q) | (q < self._lo) | (q > self._hi)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            js = self.setup.joints[j]
            raise CommandRejectedError(f"joint {js.name} ({self._joint_device[j]})",
                                       f"command {float(q[j])!r} rad refused (allowed {js.min_rad:g}..{js.max_rad:g}); nothing sent")
        v = command.joint_vel_rad_s
        if v is not None:
            v = np.asarray(v, dtype=float)
            if v.shape != (N_JOINTS,):
                raise CommandRejectedError("hardware backend", f"joint_vel_rad_s has shape {v.shape}, expected (12,)")
            bad = ~np.isfinite(v)
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                raise CommandRejectedError(f"joint {self.setup.joints[j].name} ({self._joint_device[j]})",
                                           f"velocity feed-forward {float(v[j])!r} rad/s refused; nothing sent")
        if len(command.grippers) != len(LIMBS) or not all(isinstance(c, GripperCommand) for c in command.grippers):
            raise CommandRejectedError("hardware backend", f"grippers must be {len(LIMBS)} GripperCommand values")
        t = self.clock()
        buses = self._buses
        for b in buses:
            self._collect_probes(b)  # before this cycle's first send drops what is waiting
        for sv in self._joint_servo:
            buses[sv.bus].goals[sv.slot] = sv.zero_ticks + sv.direction * int(round(q[sv.joint] / RAD_PER_TICK))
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
        errors: list[DriverError] = []  # a failing bus must not keep the others from their torque-off
        for b in self._buses:
            try:
                b.io.write(b.goals, b.mask)
            except DriverError as exc:
                errors.append(exc)
        if command.torque_on:
            if errors:  # nothing is torqued on while a bus is failing
                raise self._joined(errors)
            if self._torque_on is not True:
                for b in self._buses:
                    items = [(sv.id, b"\x01") for sv, m in zip(b.servos, b.mask) if m]
                    if items:
                        b.bus.sync_write(TORQUE_ADDRESS, 1, items)
                self._torque_on = True
                self._torque_unconfirmed.clear()
        elif self._torque_on is not False:
            self._torque_off(None, TORQUE_OFF_TRIES, errors)
            self._torque_on = False
        elif self._torque_unconfirmed:  # still e-stopped: one more try for the servos not confirmed off
            self._torque_off(set(self._torque_unconfirmed), 1, errors)
        gains = command.torque_on
        for cb in self._can:
            for a in cb.actuators:
                if a.health.fatal:
                    continue
                j, d = a.joint, a.direction
                # motor side: p = direction (q + zero_rad); pack_command_into clamps to the model's ranges
                pack_command_into(a.frame.data, a.motor.ranges, d * (q[j] + a.zero_rad),
                                  d * v[j] if v is not None else 0.0,
                                  a.kp if gains else 0.0, a.kd if gains else 0.0, 0.0)
                self._can_send(cb, a, a.frame)
            cb.sent = True
            cb.sent_s = time.monotonic()
        if errors:
            raise self._joined(errors)

    @staticmethod
    def _joined(errors: list[DriverError]) -> DriverError:
        """The first of a cycle's bus errors, with the others attached as notes (each names its port)."""
        first = errors[0]
        for other in errors[1:]:
            first.add_note(f"also: {other}")
        return first

    def _torque_off(self, only: set[tuple[int, int]] | None, tries: int, errors: list[DriverError]) -> None:
        """Torque off every servo on every bus (``only``: just these (bus index, ID)), faulty ones included,
        and confirm it: Torque Enable is read back and the write re-sent to each servo that does not read
        0, up to ``tries`` sends. The Sync Write is unacknowledged, so a lost packet, a servo busy with an
        error or one that ignores the write would otherwise keep holding torque through an e-stop. A servo
        that cannot be confirmed goes into ``_torque_unconfirmed`` (reported by :meth:`read` as a fatal
        fault naming it, retried next torque-off cycle); a bus that raises is collected into ``errors``
        and the other buses still get their torque-off."""
        unconfirmed: dict[tuple[int, int], str] = {}
        for bi, b in enumerate(self._buses):
            pending = [sv for sv in b.servos if only is None or (bi, sv.id) in only]
            why: dict[int, str] = {}
            sent = 0
            try:
                while pending and sent < tries:
                    b.bus.sync_write(TORQUE_ADDRESS, 1, [(sv.id, b"\x00") for sv in pending])
                    sent += 1
                    got = b.bus.sync_read(TORQUE_ADDRESS, 1, [sv.id for sv in pending], retries=0)
                    still = []
                    for sv in pending:
                        pkt = got.get(sv.id)
                        if pkt is None:
                            why[sv.id] = "no reply to the Torque Enable read-back"
                        elif len(pkt.params) != 2 or pkt.params[0] & 0x7F:
                            why[sv.id] = (f"Torque Enable read-back failed: "
                                          f"{proto.describe_error(pkt.params[0]) if pkt.params else 'no data'}")
                        elif pkt.params[1]:
                            why[sv.id] = "Torque Enable still reads 1"
                        else:
                            continue
                        still.append(sv)
                    pending = still
            except DriverError as exc:
                errors.append(exc)
                for sv in pending:
                    why[sv.id] = f"torque off not sent or not read back ({exc})"
            for sv in pending:
                unconfirmed[bi, sv.id] = f"torque off not confirmed after {sent} tries: {why[sv.id]}"
        if only is None:
            self._torque_unconfirmed = unconfirmed
        else:
            for key in only:
                self._torque_unconfirmed.pop(key, None)
            self._torque_unconfirmed.update(unconfirmed)
