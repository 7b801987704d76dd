"""Dynamixel Protocol 2.0 packets: CRC-16, byte stuffing, encoders, and a streaming receiver.

Packet: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L CRC_H``; LEN counts INST, params and
CRC. Status packets carry INST 0x55 and an error byte first in their params. The CRC (poly 0x8005,
init 0, not reflected) covers every byte from the first FF to the last param as sent, i.e. after
stuffing. Pure functions and one small stateful receiver; no I/O here (``bus`` does the I/O, the
``hil`` emulator reuses this module for the device side).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Iterable, Sequence

HEADER = b"\xff\xff\xfd\x00"
STUFF_PATTERN = b"\xff\xff\xfd"
BROADCAST_ID = 0xFE
MAX_ID = 252
STATUS = 0x55
MAX_LENGTH = 1024  # longest LEN the receiver accepts (the ROBOTIS SDK's own limit)


class Instruction(enum.IntEnum):
    """Protocol 2.0 instruction codes."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


ERROR_ALERT = 0x80
ERROR_NAMES: dict[int, str] = {
    1: "result fail", 2: "instruction error", 3: "CRC error", 4: "data range error",
    5: "data length error", 6: "data limit error", 7: "access error",
}


def describe_error(error: int) -> str:
    """Human text for a status error byte, e.g. "data range error + hardware alert"."""
    parts = []
    code = error & 0x7F
    if code:
        parts.append(ERROR_NAMES.get(code, f"unknown error {code}"))
    if error & ERROR_ALERT:
        parts.append("hardware alert")
    return " + ".join(parts) or "no error"


# ---------------------------------------------------------------------------- CRC-16 (poly 0x8005)
def _make_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


CRC_TABLE = _make_table()


def _make_word_table() -> tuple[int, ...]:
    """A 16-bit CRC's register after two more bytes depends only on (register ^ next big-endian word):
    one lookup per two bytes."""
    t = CRC_TABLE
    return tuple((((t[w >> 8] << 8) & 0xFFFF) ^ t[(w & 0xFF) ^ (t[w >> 8] >> 8)]) for w in range(65536))


CRC_WORD_TABLE = _make_word_table()
_WORDS = {n: struct.Struct(f">{n}H") for n in range(1, 64)}


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS as Protocol 2.0 uses it; ``crc`` continues an earlier run."""
    n = len(data) >> 1
    if n:
        words = _WORDS.get(n) or struct.Struct(f">{n}H")
        wt = CRC_WORD_TABLE
        for w in words.unpack_from(data):
            crc = wt[crc ^ w]
    if len(data) & 1:
        crc = ((crc << 8) & 0xFFFF) ^ CRC_TABLE[(crc >> 8) ^ data[-1]]
    return crc


# ---------------------------------------------------------------------------- stuffing
def stuff(body: bytes | bytearray) -> bytes:
    """Insert FD after every FF FF FD in INST..params (what a sender must do)."""
    body = bytes(body)
    if STUFF_PATTERN not in body:
        return body
    return body.replace(STUFF_PATTERN, b"\xff\xff\xfd\xfd")


def unstuff(body: bytes | bytearray) -> bytes:
    """Remove the FD after every FF FF FD FD (what a receiver does after checking the CRC).

    An unstuffed FF FF FD xx (xx != FD), as the ROBOTIS Python SDK sends it, is left as it is.
    """
    body = bytes(body)
    if b"\xff\xff\xfd\xfd" not in body:
        return body
    return body.replace(b"\xff\xff\xfd\xfd", STUFF_PATTERN)


# ---------------------------------------------------------------------------- encoders
def encode(dev_id: int, instruction: int, params: bytes | bytearray = b"") -> bytes:
    """A whole packet (instruction or status) with stuffing, LEN and CRC."""
    if not 0 <= dev_id <= 0xFE:
        raise ValueError(f"Dynamixel ID must be 0..254, got {dev_id}")
    body = stuff(bytes((instruction,)) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes((dev_id, length & 0xFF, length >> 8))
    pkt = head + body
    crc = crc16(pkt)
    return pkt + bytes((crc & 0xFF, crc >> 8))


def encode_status(dev_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    """A status packet (what a device answers)."""
    return encode(dev_id, STATUS, bytes((error,)) + bytes(params))


def ping(dev_id: int) -> bytes:
    return encode(dev_id, Instruction.PING)


def read(dev_id: int, address: int, length: int) -> bytes:
    return encode(dev_id, Instruction.READ, struct.pack("<HH", address, length))


def write(dev_id: int, address: int, data: bytes | bytearray) -> bytes:
    return encode(dev_id, Instruction.WRITE, struct.pack("<H", address) + bytes(data))


def reg_write(dev_id: int, address: int, data: bytes | bytearray) -> bytes:
    return encode(dev_id, Instruction.REG_WRITE, struct.pack("<H", address) + bytes(data))


def action(dev_id: int = BROADCAST_ID) -> bytes:
    return encode(dev_id, Instruction.ACTION)


def reboot(dev_id: int) -> bytes:
    return encode(dev_id, Instruction.REBOOT)


def sync_read(address: int, length: int, ids: Sequence[int], fast: bool = False) -> bytes:
    inst = Instruction.FAST_SYNC_READ if fast else Instruction.SYNC_READ
    return encode(BROADCAST_ID, inst, struct.pack("<HH", address, length) + bytes(ids))


def sync_write(address: int, length: int, items: Iterable[tuple[int, bytes | bytearray]]) -> bytes:
    params = bytearray(struct.pack("<HH", address, length))
    for dev_id, data in items:
        if len(data) != length:
            raise ValueError(f"sync write to ID {dev_id}: {len(data)} bytes of data, expected {length}")
        params.append(dev_id)
        params += data
    return encode(BROADCAST_ID, Instruction.SYNC_WRITE, params)


def bulk_read(items: Iterable[tuple[int, int, int]], fast: bool = False) -> bytes:
    """Bulk Read of (ID, address, length) per device."""
    params = bytearray()
    for dev_id, address, length in items:
        params += struct.pack("<BHH", dev_id, address, length)
    return encode(BROADCAST_ID, Instruction.FAST_BULK_READ if fast else Instruction.BULK_READ, params)


def encode_fast_status(segments: Sequence[tuple[int, int, bytes | bytearray]]) -> bytes:
    """The one-packet reply of Fast Sync/Bulk Read: ID 0xFE, 0x55, then ``ERR ID data CRC`` per device.

    Each device's CRC is the running CRC of the packet up to its data, so the last one is the CRC of
    the whole packet. Sent unstuffed (the ROBOTIS SDK reads it without removing stuffing).
    """
    total = 1 + sum(len(d) + 4 for _, _, d in segments)
    pkt = bytearray(HEADER + bytes((BROADCAST_ID, total & 0xFF, total >> 8, STATUS)))
    for error, dev_id, data in segments:
        pkt.append(error)
        pkt.append(dev_id)
        pkt += data
        crc = crc16(pkt)
        pkt.append(crc & 0xFF)
        pkt.append(crc >> 8)
    return bytes(pkt)


def decode_fast_status(params: bytes, lengths: Sequence[tuple[int, int]]) -> dict[int, tuple[int, bytes]]:
    """Split a Fast Sync/Bulk Read reply's params into {ID: (error, data)}; ``lengths`` are (ID, n).

    ``params`` is everything after INST 0x55 up to (not including) the packet CRC.
    """
    out: dict[int, tuple[int, bytes]] = {}
    i = 0
    for k, (_, n) in enumerate(lengths):
        end = i + 2 + n
        if end > len(params):
            break
        out[params[i + 1]] = (params[i], params[i + 2:end])
        i = end + (2 if k < len(lengths) - 1 else 0)
    return out


# ---------------------------------------------------------------------------- decoding
@dataclass(frozen=True)
class Packet:
    """One received packet. ``params`` are unstuffed; for status packets they start with the error byte."""

    id: int
    instruction: int
    params: bytes

    @property
    def is_status(self) -> bool:
        return self.instruction == STATUS

    @property
    def error(self) -> int:
        """The status error byte (status packets only)."""
        return self.params[0]

    @property
    def data(self) -> bytes:
        """A status packet's data, after the error byte."""
        return self.params[1:]


def decode(raw: bytes | bytearray) -> Packet:
    """Decode exactly one whole packet; raises ValueError on a bad header, length or CRC."""
    raw = bytes(raw)
    if len(raw) < 10 or raw[:4] != HEADER:
        raise ValueError("not a Protocol 2.0 packet (header)")
    length = raw[5] | raw[6] << 8
    if len(raw) != 7 + length or length < 3:
        raise ValueError(f"LEN {length} does not match {len(raw)} bytes")
    crc = raw[-2] | raw[-1] << 8
    if crc16(raw[:-2]) != crc:
        raise ValueError("CRC mismatch")
    if raw[7] == STATUS and length < 4:
        raise ValueError(f"status packet with LEN {length}: no error byte")
    return _packet_of(raw, 7 + length)


def _packet_of(buf: bytes | bytearray, total: int) -> Packet:
    dev_id, inst = buf[4], buf[7]
    params = bytes(buf[8:total - 2])
    if not (dev_id == BROADCAST_ID and inst == STATUS):  # fast replies are sent unstuffed
        params = unstuff(params)
    return Packet(dev_id, inst, params)


class Receiver:
    """Finds packets in a byte stream: skips garbage, checks LEN and CRC, resynchronises after errors.

    ``feed`` bytes as they arrive; ``next_packet`` returns the next valid packet or None when more bytes
    are needed. A candidate header whose packet never completes (a garbled LEN) holds the stream until
    ``expire`` drops it, which a caller does when its timeout passes. Counters say what was discarded.
    """

    __slots__ = ("_buf", "max_length", "dropped_bytes", "crc_errors", "length_errors")

    def __init__(self, max_length: int = MAX_LENGTH) -> None:
        self._buf = bytearray()
        self.max_length = max_length
        self.dropped_bytes = 0
        self.crc_errors = 0
        self.length_errors = 0

    def __len__(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes | bytearray) -> None:
        self._buf += data

    def clear(self) -> None:
        self.dropped_bytes += len(self._buf)
        self._buf.clear()

    def expire(self) -> None:
        """Give up on the pending candidate (drop one byte) so the search resumes after it."""
        if self._buf:
            del self._buf[:1]
            self.dropped_bytes += 1

    def next_packet(self) -> Packet | None:
        buf = self._buf
        while True:
            i = buf.find(HEADER)
            if i < 0:
                keep = 3 if len(buf) >= 3 else len(buf)  # a header may be split across feeds
                while keep and not HEADER.startswith(bytes(buf[len(buf) - keep:])):
                    keep -= 1
                self.dropped_bytes += len(buf) - keep
                del buf[:len(buf) - keep]
                return None
            if i:
                self.dropped_bytes += i
                del buf[:i]
            if len(buf) < 7:
                return None
            length = buf[5] | buf[6] << 8
            if length < 3 or length > self.max_length:
                self.length_errors += 1
                self.dropped_bytes += 1
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                return None
            crc = buf[total - 2] | buf[total - 1] << 8
            if crc16(memoryview(buf)[:total - 2]) != crc:
                self.crc_errors += 1
                self.dropped_bytes += 1
                del buf[:1]
                continue
            if buf[7] == STATUS and length < 4:  # a status must carry its error byte: not a packet
                self.length_errors += 1
                self.dropped_bytes += total
                del buf[:total]
                continue
            pkt = _packet_of(buf, total)
            del buf[:total]
            return pkt
