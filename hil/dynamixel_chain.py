"""An in-memory chain of Dynamixel X-series servos, byte for byte (Protocol 2.0), and a port to reach it.

Physics-free: each :class:`EmulatedServo` keeps a real control table (EEPROM writable only with torque
off, read-only items, limits, modes the model lacks, Status Return Level, Hardware Error Status that
only Reboot clears) and answers Ping, Read, Write, Reg Write/Action, Reboot, Sync Read/Write, Bulk Read
and Fast Sync Read in the protocol's reply order. The world is a hook: ``servo.dynamics(servo)`` runs
before every read of the servo and may set the present values from the goal
(:meth:`EmulatedServo.set_present`); the default :func:`ideal_follow` puts a torqued servo at its goal.

Fault injection for tests: ``servo.silent`` (never answers), ``servo.corrupt_crc`` (answers with a bad
CRC), :meth:`EmulatedServo.set_hardware_error`. ``chain.log`` keeps every instruction packet received.

Reach the chain through :class:`ChainPort` (a pyserial-compatible object) or the URL
``dxlchain://NAME`` after :func:`register_chain` (pyserial's ``serial_for_url`` finds the handler in
``hil.protocol_dxlchain``). Issue 8 adds physics and pseudo-terminals on top of these hooks.
"""

from __future__ import annotations

import struct
from typing import Callable, Iterable, Sequence

import serial

from drivers.dynamixel import protocol as proto
from drivers.dynamixel.models import (CENTER_TICKS, CONTROL_TABLE_SIZE, XM430_W350, Model, OperatingMode,
                                      return_delay_to_s)
from drivers.dynamixel.protocol import BROADCAST_ID, Instruction, Packet

ERR_RESULT, ERR_INSTRUCTION, ERR_CRC, ERR_RANGE, ERR_LENGTH, ERR_LIMIT, ERR_ACCESS = 1, 2, 3, 4, 5, 6, 7
TORQUE_ENABLE = 64
HARDWARE_ERROR = 70
SRL = 68


def ideal_follow(servo: "EmulatedServo") -> None:
    """The default world: a torqued servo is at its goal, still, drawing nothing."""
    if servo.torque_on:
        goal = servo.get("goal_position")
        servo.set_present(position_ticks=goal, velocity_raw=0, moving=0, moving_status=0x01)


class EmulatedServo:
    """One X-series servo's control table and instruction semantics."""

    def __init__(self, dev_id: int, model: Model = XM430_W350, *, firmware: int = 46,
                 position_ticks: int = CENTER_TICKS, return_delay_raw: int = 0,
                 dynamics: Callable[["EmulatedServo"], None] | None = ideal_follow) -> None:
        self.model = model
        self.table = bytearray(CONTROL_TABLE_SIZE)
        for addr, value in model.defaults.items():
            size = 2 if addr in (0, 32, 34, 36, 38, 84, 144) else (4 if addr in (44, 48, 52) else 1)
            self.table[addr:addr + size] = value.to_bytes(size, "little")
        self.table[6] = firmware
        self.table[7] = dev_id
        self.table[9] = return_delay_raw
        self._ram_defaults = bytes(self.table[64:])
        self._by_addr = {r.address: r for r in model.table.values()}
        self.dynamics = dynamics
        self.silent = False
        self.corrupt_crc = False
        self.registered: tuple[int, bytes] | None = None
        self.reboots = 0
        self.set_present(position_ticks=position_ticks)
        self.put("goal_position", position_ticks)

    # ------------------------------------------------------------------ table access
    @property
    def id(self) -> int:
        return self.table[7]

    @property
    def torque_on(self) -> bool:
        return bool(self.table[TORQUE_ENABLE])

    @property
    def hardware_error(self) -> int:
        return self.table[HARDWARE_ERROR]

    @property
    def return_delay_s(self) -> float:
        return return_delay_to_s(self.table[9])

    def get(self, name: str) -> int:
        r = self.model.reg(name)
        return int.from_bytes(self.table[r.address:r.address + r.size], "little", signed=r.signed)

    def put(self, name: str, value: int) -> None:
        """Set an item directly (the world's side: no access rules)."""
        r = self.model.reg(name)
        self.table[r.address:r.address + r.size] = int(value).to_bytes(r.size, "little", signed=r.signed)

    def set_present(self, *, position_ticks: int | None = None, velocity_raw: int | None = None,
                    current_raw: int | None = None, temperature_c: int | None = None,
                    voltage_dv: int | None = None, moving: int | None = None,
                    moving_status: int | None = None) -> None:
        """The world's output: present position/velocity/current (or load)/temperature/voltage."""
        if position_ticks is not None:
            self.put("present_position", position_ticks)
        if velocity_raw is not None:
            self.put("present_velocity", velocity_raw)
        if current_raw is not None:
            self.table[126:128] = int(current_raw).to_bytes(2, "little", signed=True)
        if temperature_c is not None:
            self.table[146] = temperature_c
        if voltage_dv is not None:
            self.table[144:146] = int(voltage_dv).to_bytes(2, "little")
        if moving is not None:
            self.table[122] = moving
        if moving_status is not None:
            self.table[123] = moving_status

    def set_hardware_error(self, bits: int) -> None:
        """Raise a hardware error; torque goes off if the Shutdown mask says so (as the firmware does)."""
        self.table[HARDWARE_ERROR] = bits
        if bits & self.table[63]:
            self.table[TORQUE_ENABLE] = 0

    @property
    def alert(self) -> int:
        return proto.ERROR_ALERT if self.table[HARDWARE_ERROR] else 0

    # ------------------------------------------------------------------ instruction semantics
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if length == 0 or address + length > CONTROL_TABLE_SIZE:
            return ERR_ACCESS | self.alert, b""
        if self.dynamics is not None:
            self.dynamics(self)
        return self.alert, bytes(self.table[address:address + length])

    def check_write(self, address: int, data: bytes) -> int:
        """The error code a write would get (0: accepted)."""
        end = address + len(data)
        if not data or end > CONTROL_TABLE_SIZE:
            return ERR_ACCESS
        by_addr = self._by_addr
        a = address
        while a < end:
            r = by_addr.get(a)
            if r is None:
                return ERR_ACCESS  # a gap or the middle of an item
            if not r.writable or (r.eeprom and self.torque_on):
                return ERR_ACCESS
            if a + r.size > end:
                return ERR_LENGTH
            value = int.from_bytes(data[a - address:a - address + r.size], "little", signed=r.signed)
            err = self._check_value(a, value)
            if err:
                return err
            a += r.size
        return 0

    def _check_value(self, address: int, value: int) -> int:
        t = self.table
        if address == 11 and value not in {m.value for m in self.model.modes}:
            return ERR_RANGE
        if address == 7 and not 0 <= value <= proto.MAX_ID:
            return ERR_RANGE
        if address in (TORQUE_ENABLE, 65) and value not in (0, 1):
            return ERR_RANGE
        if address == SRL and value not in (0, 1, 2):
            return ERR_RANGE
        if address == 116 and t[11] == OperatingMode.POSITION:
            lo = int.from_bytes(t[52:56], "little", signed=True)
            hi = int.from_bytes(t[48:52], "little", signed=True)
            if not lo <= value <= hi:
                return ERR_LIMIT
        if address == 102 and abs(value) > int.from_bytes(t[38:40], "little"):
            return ERR_LIMIT
        return 0

    def write(self, address: int, data: bytes) -> int:
        err = self.check_write(address, data)
        if err:
            return err | self.alert
        if address <= TORQUE_ENABLE < address + len(data) and data[TORQUE_ENABLE - address] and self.hardware_error:
            return ERR_RESULT | self.alert  # torque stays off until a reboot clears the error
        self.table[address:address + len(data)] = data
        return self.alert

    def reboot(self) -> None:
        """RAM back to its defaults (torque off, hardware error cleared); EEPROM kept."""
        present = bytes(self.table[122:147])
        self.table[64:] = self._ram_defaults
        self.table[122:147] = present
        self.table[116:120] = self.table[132:136]
        self.registered = None
        self.reboots += 1


class DynamixelChain:
    """Several servos on one bus: parses the host's bytes, answers as the servos would, in order."""

    def __init__(self, servos: Iterable[EmulatedServo]) -> None:
        self.servos: dict[int, EmulatedServo] = {}
        for s in servos:
            if s.id in self.servos:
                raise ValueError(f"two emulated servos with ID {s.id}")
            self.servos[s.id] = s
        self.rx = proto.Receiver()
        self.log: list[Packet] = []
        self.keep_log = True

    @classmethod
    def of(cls, ids: Iterable[int], model: Model = XM430_W350, **kw: object) -> "DynamixelChain":
        return cls(EmulatedServo(i, model, **kw) for i in ids)  # type: ignore[arg-type]

    def __getitem__(self, dev_id: int) -> EmulatedServo:
        return self.servos[dev_id]

    def commands(self, *instructions: int) -> list[Packet]:
        """Received packets with any of these instructions (all when none given)."""
        return [p for p in self.log if not instructions or p.instruction in instructions]

    def process(self, data: bytes | bytearray) -> bytes:
        """Feed host bytes; return every byte the servos answer."""
        self.rx.feed(data)
        out = bytearray()
        pkt = self.rx.next_packet()
        while pkt is not None:
            if pkt.instruction != proto.STATUS:
                if self.keep_log:
                    self.log.append(pkt)
                self._handle(pkt, out)
            pkt = self.rx.next_packet()
        return bytes(out)

    # ------------------------------------------------------------------ replies
    def _status(self, out: bytearray, servo: EmulatedServo, error: int, data: bytes = b"") -> None:
        if servo.silent:
            return
        pkt = proto.encode_status(servo.id, error, data)
        if servo.corrupt_crc:
            pkt = pkt[:-1] + bytes(((pkt[-1] + 1) & 0xFF,))
        out += pkt

    def _handle(self, pkt: Packet, out: bytearray) -> None:
        inst, p = pkt.instruction, pkt.params
        if pkt.id == BROADCAST_ID:
            targets = list(self.servos.values())
        else:
            s = self.servos.get(pkt.id)
            targets = [s] if s is not None else []
        reply = pkt.id != BROADCAST_ID
        if inst == Instruction.PING:
            for s in (targets if reply else sorted(self.servos.values(), key=lambda x: x.id)):
                self._status(out, s, s.alert, bytes(s.table[0:2]) + bytes((s.table[6],)))
        elif inst in (Instruction.READ, Instruction.WRITE, Instruction.REG_WRITE):
            self._single(inst, p, targets, reply, out)
        elif inst == Instruction.ACTION:
            for s in targets:
                err = s.alert
                if s.registered is not None:
                    err = s.write(*s.registered)
                    s.registered = None
                if reply and s.table[SRL] >= 2:
                    self._status(out, s, err)
        elif inst == Instruction.REBOOT:
            for s in targets:
                if reply and s.table[SRL] >= 2:
                    self._status(out, s, 0)
                s.reboot()
        elif inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
            if len(p) < 5:
                return
            address, length = struct.unpack_from("<HH", p)
            segments = []
            for i in p[4:]:
                s = self.servos.get(i)
                if s is None or s.silent:
                    continue
                err, data = s.read(address, length)
                if inst == Instruction.SYNC_READ:
                    self._status(out, s, err, data)
                else:
                    segments.append((err, s.id, data))
            if segments:
                out += proto.encode_fast_status(segments)
        elif inst == Instruction.SYNC_WRITE:
            if len(p) < 4:
                return
            address, length = struct.unpack_from("<HH", p)
            step = 1 + length
            for k in range(4, len(p) - step + 1, step):
                s = self.servos.get(p[k])
                if s is not None:
                    s.write(address, bytes(p[k + 1:k + step]))
        elif inst == Instruction.BULK_READ:
            for k in range(0, len(p) - 4, 5):
                i, address, length = struct.unpack_from("<BHH", p, k)
                s = self.servos.get(i)
                if s is not None and not s.silent:
                    err, data = s.read(address, length)
                    self._status(out, s, err, data)
        else:
            for s in targets:
                if reply:
                    self._status(out, s, ERR_INSTRUCTION | s.alert)

    def _single(self, inst: int, p: bytes, targets: list[EmulatedServo], reply: bool, out: bytearray) -> None:
        for s in targets:
            if inst == Instruction.READ:
                if len(p) != 4:
                    err, data = ERR_LENGTH | s.alert, b""
                else:
                    err, data = s.read(*struct.unpack("<HH", p))
                if reply and s.table[SRL] >= 1:
                    self._status(out, s, err, data)
                continue
            if len(p) < 3:
                err = ERR_LENGTH | s.alert
            elif inst == Instruction.WRITE:
                err = s.write(p[0] | p[1] << 8, bytes(p[2:]))
            else:
                address, data = p[0] | p[1] << 8, bytes(p[2:])
                err = s.check_write(address, data)
                if not err:
                    s.registered = (address, data)
                    s.table[69] = 1
                err |= s.alert
            if reply and s.table[SRL] >= 2:
                self._status(out, s, err)


class ChainPort:
    """A pyserial-compatible port whose far end is a :class:`DynamixelChain` (replies are instant)."""

    def __init__(self, chain: DynamixelChain, name: str = "dxlchain://memory", baudrate: int = 4_000_000) -> None:
        self.chain = chain
        self.port = name
        self.baudrate = baudrate
        self.timeout: float | None = 0.0
        self.is_open = True
        self._rx = bytearray()
        self.written: list[bytes] | None = None  # set to [] to capture what the host sends
        self.noise = b""  # bytes put on the line before every answer (line noise, a stray partial packet)

    def write(self, data: bytes | bytearray) -> int:
        if not self.is_open:
            raise serial.PortNotOpenError()
        if not isinstance(data, (bytes, bytearray)):
            data = bytes(data)  # pyserial accepts any sequence of ints (the ROBOTIS SDK sends lists)
        if self.written is not None:
            self.written.append(bytes(data))
        reply = self.chain.process(data)
        if reply and self.noise:
            self._rx += self.noise
        self._rx += reply
        return len(data)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise serial.PortNotOpenError()
        rx = self._rx
        n = size if size < len(rx) else len(rx)
        out = bytes(rx[:n])
        del rx[:n]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def inject(self, data: bytes) -> None:
        """Put bytes on the line towards the host (noise, stray packets)."""
        self._rx += data

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def reset_output_buffer(self) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.is_open = False


CHAINS: dict[str, DynamixelChain] = {}


def register_chain(name: str, chain: DynamixelChain) -> str:
    """Make ``dxlchain://NAME`` open this chain; returns the URL."""
    CHAINS[name] = chain
    if "hil" not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append("hil")
    return f"dxlchain://{name}"


def unregister_chain(name: str) -> None:
    CHAINS.pop(name, None)


def make_servos(ids: Sequence[int], model: Model = XM430_W350) -> list[EmulatedServo]:
    return [EmulatedServo(i, model) for i in ids]
