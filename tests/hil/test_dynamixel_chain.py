"""The in-memory Dynamixel chain: control-table rules and reply order, checked at the byte level."""

from __future__ import annotations

from drivers.dynamixel import protocol as p
from drivers.dynamixel.models import XL430_W250
from hil.dynamixel_chain import ChainPort, DynamixelChain, EmulatedServo


def ask(chain: DynamixelChain, packet: bytes) -> list[p.Packet]:
    rx = p.Receiver()
    rx.feed(chain.process(packet))
    out = []
    while (q := rx.next_packet()) is not None:
        out.append(q)
    return out


def test_ping_reply_is_the_reference_vector():
    chain = DynamixelChain([EmulatedServo(1, firmware=38)])
    chain[1].table[0:2] = (1030).to_bytes(2, "little")
    assert chain.process(p.ping(1)) == bytes.fromhex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")


def test_eeprom_only_with_torque_off_and_read_only_items():
    chain = DynamixelChain.of([1])
    assert ask(chain, p.write(1, 11, b"\x04"))[0].error == 0
    ask(chain, p.write(1, 64, b"\x01"))
    assert ask(chain, p.write(1, 11, b"\x03"))[0].error == 7  # access error
    assert ask(chain, p.write(1, 132, bytes(4)))[0].error == 7  # present position is read-only
    assert ask(chain, p.write(1, 117, bytes(2)))[0].error == 7  # the middle of an item


def test_modes_limits_and_model_differences():
    chain = DynamixelChain([EmulatedServo(1), EmulatedServo(2, XL430_W250)])
    assert ask(chain, p.write(2, 11, b"\x05"))[0].error == 4  # XL430 has no current-based position mode
    assert ask(chain, p.write(1, 11, b"\x05"))[0].error == 0
    assert ask(chain, p.write(2, 102, bytes(2)))[0].error == 7  # XL430 has no Goal Current
    ask(chain, p.write(2, 48, (3000).to_bytes(4, "little")))
    assert ask(chain, p.write(2, 116, (3500).to_bytes(4, "little")))[0].error == 6  # past Max Position Limit


def test_status_return_level():
    chain = DynamixelChain.of([1])
    ask(chain, p.write(1, 68, b"\x01"))
    assert ask(chain, p.write(1, 65, b"\x01")) == []  # level 1: no status for writes
    assert len(ask(chain, p.read(1, 65, 1))) == 1
    ask(chain, p.write(1, 68, b"\x00"))
    assert ask(chain, p.read(1, 65, 1)) == [] and len(ask(chain, p.ping(1))) == 1


def test_hardware_error_alert_until_reboot():
    chain = DynamixelChain.of([1])
    ask(chain, p.write(1, 64, b"\x01"))
    chain[1].set_hardware_error(0x20)  # overload is in the default Shutdown mask: torque goes off
    assert not chain[1].torque_on
    r = ask(chain, p.read(1, 70, 1))[0]
    assert r.error & 0x80 and r.data == b"\x20"
    assert ask(chain, p.write(1, 64, b"\x01"))[0].error & 0x7F == 1  # torque refused while in error
    ask(chain, p.reboot(1))
    assert ask(chain, p.read(1, 70, 1))[0].error == 0 and chain[1].reboots == 1


def test_reply_order_sync_bulk_fast():
    chain = DynamixelChain.of([1, 2, 3])
    assert [q.id for q in ask(chain, p.sync_read(0, 2, [3, 1, 2]))] == [3, 1, 2]
    assert [q.id for q in ask(chain, p.bulk_read([(2, 0, 2), (1, 132, 4)]))] == [2, 1]
    fast = ask(chain, p.sync_read(132, 4, [2, 3], fast=True))
    assert len(fast) == 1 and fast[0].id == p.BROADCAST_ID
    assert set(p.decode_fast_status(fast[0].params, [(2, 4), (3, 4)])) == {2, 3}
    assert ask(chain, p.write(p.BROADCAST_ID, 65, b"\x01")) == []  # broadcast write: no reply
    assert all(s.table[65] == 1 for s in chain.servos.values())


def test_reg_write_waits_for_action_and_goal_hook():
    seen = []
    chain = DynamixelChain([EmulatedServo(1, dynamics=lambda s: seen.append(s.get("goal_position")))])
    ask(chain, p.reg_write(1, 116, (1000).to_bytes(4, "little")))
    assert chain[1].get("goal_position") == 2048
    ask(chain, p.action())
    ask(chain, p.read(1, 132, 4))
    assert seen == [1000]


def test_port_object_behaves_like_pyserial():
    port = ChainPort(DynamixelChain.of([4]))
    port.write(list(p.ping(4)))  # pyserial accepts a list of ints
    assert port.in_waiting == 14
    assert p.decode(port.read(100)).id == 4
    port.reset_input_buffer()
    assert port.read(5) == b""
