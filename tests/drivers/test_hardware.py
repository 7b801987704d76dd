"""HardwareBackend on the in-memory chain: the cycle, faults instead of exceptions, refusals, start-up checks."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from controller.backend import Backend, Command, GripperCommand, GripperState
from controller.config import CONFIG_DIR
from drivers.dynamixel import protocol as p
from drivers.dynamixel.models import XL430_W250
from drivers.errors import (CommandRejectedError, CorruptReplyError, HardwareAlertError, ModelMismatchError,
                            NoReplyError, PortError)
from drivers.hardware import HardwareBackend
from drivers.setup import parse_hardware
from hil.dynamixel_chain import ChainPort, DynamixelChain, EmulatedServo
from tests.drivers.fakes import STILL, FakeBno055


TABLE = tomllib.loads((CONFIG_DIR / "hubrobo_hardware.toml").read_text())["hardware"]
I = p.Instruction


def make(chain=None, imu=None, clock=None, **over):
    """The hardware backend on an in-memory chain; ``clock`` is its own (default: the wall clock)."""
    table = dict(TABLE, **over)
    setup = parse_hardware(table, "hubrobo_hardware.toml")
    chain = chain or DynamixelChain.of(range(1, 17), clock=STILL)
    imu = imu or FakeBno055()
    kwargs = {} if clock is None else {"clock": clock}
    return HardwareBackend(setup, ports={"main": ChainPort(chain), "imu": imu}, **kwargs), chain, imu


def motion_commands(chain):
    """Packets that could move the robot: goal or torque writes of any kind."""
    out = []
    for q in chain.log:
        if q.instruction in (I.WRITE, I.REG_WRITE, I.SYNC_WRITE, I.BULK_WRITE, I.ACTION):
            addr = q.params[0] | q.params[1] << 8 if q.instruction != I.ACTION else -1
            # set-up writes that cannot move a joint: the operating mode (EEPROM, torque off), clearing a
            # Bus Watchdog left by an earlier run, a gripper's Goal Current (its force cap, not a goal)
            if addr not in (11, 98, 102):
                out.append(q)
    return out


def test_is_a_backend_and_one_sync_write_one_sync_read_per_cycle():
    hb, chain, imu = make()
    assert isinstance(hb, Backend) and hb.lockstep is False
    imu.set_sample(gyro_lsb=(16, -32, 0), lin_lsb=(100, 0, -981))
    state = hb.open(0.002)
    assert state.valid and state.faults == () and state.grippers == (GripperState.OPEN,) * 4
    assert motion_commands(chain) == []  # opening sends nothing that moves
    q = np.linspace(-0.5, 0.0, 12)
    hb.write(Command(q, torque_on=False))
    n0 = len(chain.log)
    hb.write(Command(q, torque_on=False))
    hb.read()
    assert [x.instruction for x in chain.log[n0:]] == [I.SYNC_WRITE, I.SYNC_READ]
    hb.write(Command(q))  # torque on: one extra sync write of Torque Enable
    state = hb.read()
    np.testing.assert_allclose(state.joint_pos_rad, q, atol=2 * np.pi / 4096)
    assert state.imu.valid
    np.testing.assert_allclose(state.imu.linear_acc_m_s2, [1.0, 0.0, -9.81])
    np.testing.assert_allclose(state.imu.angular_vel_rad_s, np.radians([1.0, -2.0, 0.0]))
    assert chain[3].get("goal_position") == 2048 - round(q[2] / (2 * np.pi / 4096))  # lf_knee direction -1
    hb.close()
    hb.close()


def test_silent_servo_is_a_fault_not_an_exception():
    hb, chain, _ = make(max_missed_cycles=3)
    hb.open(0.002)
    chain[5].silent = True
    faults = [hb.read().faults for _ in range(3)]
    assert faults[0][0].device == "servo id 5 (lh_pitch) on dxlchain://memory"
    assert faults[0][0].kind == "timeout" and not faults[0][0].fatal
    assert faults[2][0].fatal
    n0 = len(chain.log)
    hb.write(Command(np.zeros(12)))
    sync = [x for x in chain.log[n0:] if x.instruction == I.SYNC_WRITE][0]
    assert 5 not in sync.params[4::5]  # a dead servo gets no goal


def test_hardware_alert_is_a_fatal_fault_and_gets_no_goal():
    hb, chain, _ = make()
    hb.open(0.002)
    hb.write(Command(np.zeros(12)))
    chain[9].set_hardware_error(0x04)
    state = hb.read()
    f = [x for x in state.faults if x.device.startswith("servo id 9")][0]
    assert (f.kind, f.fatal) == ("overheat", True) and "rh_knee" in f.device
    assert hb.health()[f.device].hardware_error == 0x04
    n0 = len(chain.log)
    hb.write(Command(np.zeros(12)))
    sync = [x for x in chain.log[n0:] if x.instruction == I.SYNC_WRITE][0]
    assert 9 not in sync.params[4::5]


@pytest.mark.parametrize("bad, match", [
    (lambda q: q.__setitem__(4, np.nan), "lh_pitch"),
    (lambda q: q.__setitem__(2, 0.5), r"lf_knee .*0\.5 rad refused"),
])
def test_bad_commands_are_refused_and_never_sent(bad, match):
    hb, chain, _ = make()
    hb.open(0.002)
    q = np.zeros(12)
    bad(q)
    n0 = len(chain.log)
    with pytest.raises(CommandRejectedError, match=match):
        hb.write(Command(q))
    with pytest.raises(CommandRejectedError, match="shape"):
        hb.write(Command(np.zeros(11)))
    assert chain.log[n0:] == []


def test_wrong_port():
    setup = parse_hardware(dict(TABLE, imu={"port": "/dev/ttyNOPE9"}), "x.toml")
    chain = DynamixelChain.of(range(1, 17), clock=STILL)
    with pytest.raises(PortError, match="/dev/ttyNOPE9"):
        HardwareBackend(setup, ports={"main": ChainPort(chain)}).open(0.002)
    assert motion_commands(chain) == []
    setup = parse_hardware(dict(TABLE, buses={"main": {"port": "/dev/ttyNOPE8"}}), "x.toml")
    with pytest.raises(PortError, match="/dev/ttyNOPE8"):
        HardwareBackend(setup).open(0.002)


def _chain_with(fault):
    chain = DynamixelChain.of(range(1, 17), clock=STILL)
    fault(chain)
    return chain


@pytest.mark.parametrize("fault, error, match", [
    (lambda c: setattr(c[7], "silent", True), NoReplyError, r"servo id 7 \(rh_yaw\).*no reply"),
    (lambda c: setattr(c[2], "corrupt_crc", True), CorruptReplyError, r"servo id 2 \(lf_pitch\).*CRC"),
    (lambda c: c.servos.__setitem__(14, EmulatedServo(14, XL430_W250)), ModelMismatchError,
     r"servo id 14 \(gripper lh\).*model number 1060 \(XL430-W250\), expected 1020"),
    (lambda c: c[11].set_hardware_error(0x20), HardwareAlertError, r"servo id 11 \(rf_pitch\).*overload"),
])
def test_start_up_problems_name_the_device_and_send_nothing(fault, error, match):
    chain = _chain_with(fault)
    hb, _, _ = make(chain)
    with pytest.raises(error, match=match):
        hb.open(0.002)
    assert motion_commands(chain) == []


def test_gripper_close_holds_when_stopped_short_with_current():
    now = [100.0]  # the backend's clock, moved by the test: the grasp is confirmed after settle_s of it
    hb, chain, _ = make(clock=lambda: now[0])
    hb.open(0.002)
    grip = chain[13]

    def stalled_on_rock(s):  # the world: the fingers stop half-way, pressing at the current cap
        if s.torque_on and s.get("goal_position") != 2048:
            s.set_present(position_ticks=2300, velocity_raw=0, current_raw=s.get("goal_current"),
                          moving=0, moving_status=0x00)

    grip.dynamics = stalled_on_rock
    hb.write(Command(np.zeros(12), grippers=(GripperCommand.CLOSE,) + (GripperCommand.KEEP,) * 3))
    assert hb.read().grippers[0] is GripperState.CLOSING
    assert grip.get("goal_current") == round(0.3 / 2.69e-3)  # the current cap was written
    now[0] += 0.06
    assert hb.read().grippers[0] is GripperState.HOLDING
    grip.dynamics = None
    grip.set_present(position_ticks=2048 + round(1.2 / (2 * np.pi / 4096)), moving=0, moving_status=1)
    assert hb.read().grippers[0] is GripperState.EMPTY  # slipped through to the closed position


def _cycle(hb, bus, q):
    """One write + read; the bus time it cost (wire + timeouts waited out) and how many waits expired."""
    t0, w0 = bus.bus_time_s(), bus.expired_waits
    hb.write(Command(q))
    state = hb.read()
    return state, bus.bus_time_s() - t0, bus.expired_waits - w0


def test_a_dead_servo_stops_costing_a_timeout_every_cycle_and_is_probed():
    hb, chain, _ = make(max_missed_cycles=4, drop_after_cycles=2, probe_every=5, health_every=10_000)
    hb.open(0.002)
    bus = hb._buses[0].bus
    q = np.zeros(12)
    _cycle(hb, bus, q)  # the first write also switches torque on (extra packets)
    healthy = [_cycle(hb, bus, q)[1] for _ in range(3)]
    assert all(abs(x - healthy[0]) < 1e-12 for x in healthy)  # same bytes each cycle, no waits
    chain[5].silent = True
    first, second = _cycle(hb, bus, q), _cycle(hb, bus, q)
    assert first[2] == 1 + hb.setup.retries and second[2] == 1  # a fresh dropout is retried, then one try
    assert not second[0].faults[0].fatal and "left out of the sync read" in second[0].faults[0].message
    quiet = [_cycle(hb, bus, q) for _ in range(2)]  # out of the sync read, pinged every cycle: no waits
    assert [w for _, _, w in quiet] == [0, 0]
    assert [f.fatal for f in quiet[-1][0].faults] == [True]  # silent max_missed_cycles cycles in a row
    n0 = len(chain.log)
    after = [_cycle(hb, bus, q) for _ in range(20)]
    for state, t, waits in after:
        assert waits == 0 and t <= healthy[0]  # out of the sync read: one reply fewer, nothing to wait for
        assert t > 0.9 * healthy[0]
        f = [x for x in state.faults if x.device.startswith("servo id 5 ")]
        assert len(f) == 1 and f[0].fatal and f[0].kind == "timeout" and "pinged every 5" in f[0].message
    log = chain.log[n0:]
    reads = [x for x in log if x.instruction == I.SYNC_READ]
    writes = [x for x in log if x.instruction == I.SYNC_WRITE]
    assert len(reads) == len(writes) == 20
    assert all(list(x.params[4:]) == [i for i in range(1, 17) if i != 5] for x in reads)
    assert all(x.params[4::5] == bytes(i for i in range(1, 17) if i != 5) for x in writes)  # the others: commanded
    assert [x.id for x in log if x.instruction == I.PING] == [5] * 4  # every 5 cycles once fatal, never waited for
    chain[5].silent = False  # back: answers the next ping, rejoins the sync read, stays fatal (no goals)
    for _ in range(6):
        state, t, waits = _cycle(hb, bus, q)
    f = [x for x in state.faults if x.device.startswith("servo id 5 ")][0]
    assert (f.kind, f.fatal) == ("recovered", True) and waits == 0
    n0 = len(chain.log)
    _cycle(hb, bus, q)
    read = [x for x in chain.log[n0:] if x.instruction == I.SYNC_READ][0]
    write = [x for x in chain.log[n0:] if x.instruction == I.SYNC_WRITE][0]
    assert 5 in read.params[4:] and 5 not in write.params[4::5]
