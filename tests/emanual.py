"""Independent references from the Dynamixel e-Manual, for tests: computed here bit by bit, never by the
project's encoder (drivers.dynamixel.protocol) they check."""

from __future__ import annotations


def crc16(data: bytes) -> int:
    """CRC-16 as the e-Manual defines it (CRC-16/BUYPASS): polynomial 0x8005 (x^16 + x^15 + x^2 + 1),
    initial value 0, MSB first, no final xor, bit by bit."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


# Protocol 2.0 packet layouts (e-Manual, "Instruction Packet" and "Status Packet"), counted field by field.
STATUS_PACKET_FIELDS_BYTES: tuple[tuple[str, int], ...] = (
    ("header FF FF FD", 3), ("reserved 00", 1), ("packet ID", 1), ("length", 2), ("instruction 55", 1),
    ("error", 1), ("CRC", 2))
STATUS_PACKET_OVERHEAD_BYTES = sum(n for _, n in STATUS_PACKET_FIELDS_BYTES)  # 11: a status packet less its data

# the e-Manual's Read example (ID 1, Present Position 166 = A6 00 00 00): the status packet it shows
READ_STATUS_EXAMPLE = bytes.fromhex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")


def sync_write_bytes(n_ids: int, data_bytes: int) -> int:
    """A Sync Write's size: header 3 + reserved 1 + ID 1 + length 2 + instruction 1 + start address 2 +
    data length 2, then ID 1 + the data per servo, then CRC 2."""
    return 3 + 1 + 1 + 2 + 1 + 2 + 2 + n_ids * (1 + data_bytes) + 2


def sync_read_bytes(n_ids: int) -> int:
    """A Sync Read request's size: header 3 + reserved 1 + ID 1 + length 2 + instruction 1 + start address
    2 + data length 2, then one ID per servo, then CRC 2."""
    return 3 + 1 + 1 + 2 + 1 + 2 + 2 + n_ids + 2
