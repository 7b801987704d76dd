"""The HIL rig's clocks and its device faults, seen from the host's side of the bytes.

- ``reboot:SERVO@T``: a brown-out; the servo answers nothing for it, comes back with torque off and its
  Bus Watchdog off, and the world's joint goes limp.
- ``unplug:BUS@T[:D]``: the bus's port fails as a pulled USB adapter does (reads and writes on the open
  port raise, opening the path fails), the rig clocks the world itself meanwhile (the servos hold their
  last goals; one whose watchdog fires holds where it stopped), and the port comes back at the same path.
- A fault that does not apply to the device it names is refused at start, naming what it applies to.
- Drive Mode through the rig: the world follows the shaft, whatever frame the host reads it in.
- Wall-clock time (``hil emulate``): the world steps on its own clock, so the ROBOTIS SDK moves a joint with
  a plain Write; a world slower than real time is counted, not hidden.

Packets are built by hand from the e-Manual's layout (:mod:`tests.hil.test_servo_semantics`) or sent by the
ROBOTIS SDK. Waits poll the devices' state with a generous iteration cap; no assertion is a wall-clock time.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import threading
import time
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest
import serial

from controller.cli.hil_cmd import run_emulate
from controller.cli.sim_setup import build_sim
from hil.faults import FaultError, parse_fault
from hil.pty import HilError
from hil.rig import Rig
from tests.hil.conftest import DXL
from tests.waiting import HANG_GUARD_S
from tests.hil.test_servo_semantics import PING, i32, one, packet, read, statuses, sync_write, value, write

JOINT_IDS = range(1, 13)


def hold_goals(chain) -> dict[int, int]:
    """Every joint servo's goal as it stands (the host's next Sync Write keeps them)."""
    return {i: value(chain, i, 116, 4) for i in JOINT_IDS}


def cycle(chain, goals: dict[int, int]) -> bytes:
    """One lockstep cycle without a host: the goal Sync Write that clocks the world one period."""
    return chain.process(sync_write(116, 4, [(i, i32(g)) for i, g in goals.items()]))


def ticks_of(rig: Rig, joint: int) -> float:
    """The world's joint angle, in the servo's shaft ticks (the config's zero and direction)."""
    j = rig.hw.joints[joint]
    q = rig.world.joint_state()[0][joint]
    return j.zero_ticks + j.direction * q / (2 * np.pi / 4096)


# ---------------------------------------------------------------------------- reboot:SERVO@T
def test_a_reboot_fault_browns_the_servo_out_and_its_joint_goes_limp(dxl_cfg):
    rig = Rig(dxl_cfg, build_sim(dxl_cfg), rate_hz=500.0, faults=[parse_fault("reboot:lf_knee@0.02")])
    try:
        chain = rig.lines["main"].chain
        knee, yaw = rig.joint_names.index("lf_knee"), rig.joint_names.index("lf_yaw")
        kid, yid = rig.hw.joints[knee].id, rig.hw.joints[yaw].id
        assert one(chain, write(kid, 98, bytes([50])))[0] == 0  # the host armed its watchdog (1 s)
        goals = hold_goals(chain)
        for _ in range(30):
            assert cycle(chain, goals) == b""  # nothing on the line: a brown-out sends no status
            if chain[kid].reboots:
                break
        assert chain[kid].reboots == 1
        assert 0.02 <= rig.faults[0].started_s < 0.02 + rig.period_s + 1e-9
        assert value(chain, kid, 64, 1) == 0 and value(chain, kid, 98, 1) == 0  # torque off, watchdog off
        assert value(chain, kid, 116, 4) == value(chain, kid, 132, 4)  # goal: where it is
        # the host still sends goals 100 ticks away for both joints: the torqued yaw follows, the knee is limp
        knee0 = ticks_of(rig, knee)
        goals[yid] += 100
        goals[kid] += 100
        for _ in range(500):
            cycle(chain, goals)
            if abs(ticks_of(rig, yaw) - goals[yid]) < 3:
                break
        assert abs(ticks_of(rig, yaw) - goals[yid]) < 3
        assert abs(ticks_of(rig, knee) - knee0) < 10
        st = rig.stats()
        assert st["reboots"] == 1 and st["watchdog_expiries"] == 0
    finally:
        rig.close()


# ---------------------------------------------------------------------------- faults on the wrong device
@pytest.mark.parametrize("flag, match", [
    ("unplug:lf_knee@1.0", r"unplug applies to a Dynamixel bus \(this setup's: main\)"),
    ("unplug:imu@1.0", r"unplug applies to a Dynamixel bus"),
    ("reboot:main@1.0", r"reboot does not apply to a bus"),
    ("missed:main@1.0:0.5", r"missed does not apply to a bus"),
    ("reboot:imu@1.0", r"does not apply to the imu"),
    ("unplug:can0@1.0", r"no device 'can0'.*Dynamixel buses: main"),
])
def test_a_fault_that_does_not_apply_to_its_device_is_refused(dxl_cfg, flag, match):
    with pytest.raises(HilError, match=match):
        Rig(dxl_cfg, build_sim(dxl_cfg), rate_hz=500.0, faults=[parse_fault(flag)])


def test_reboot_and_unplug_refused_where_they_do_not_apply_on_can_joints(can_cfg):
    with pytest.raises(HilError, match="reboot applies to a Dynamixel servo"):
        Rig(can_cfg, build_sim(can_cfg), rate_hz=250.0, faults=[parse_fault("reboot:lf_knee@1.0")])
    with pytest.raises(HilError, match="is a CAN channel"):
        Rig(can_cfg, build_sim(can_cfg), rate_hz=250.0, faults=[parse_fault("unplug:legs@1.0")])


def test_a_reboot_takes_no_duration():
    with pytest.raises(FaultError, match="reboot takes no duration"):
        parse_fault("reboot:lf_knee@1.0:0.5")
    assert parse_fault("unplug:main@2.0:0.5").until_s == 2.5 and parse_fault("unplug:main@2.0").until_s == np.inf


# ---------------------------------------------------------------------------- unplug:BUS@T:D
def _poll(condition, every_s: float = 0.005) -> bool:
    """Poll a device state until it holds (True) or the hang guard runs out (False)."""
    deadline = time.monotonic() + HANG_GUARD_S
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(every_s)
    return condition()


def test_an_unplugged_bus_fails_on_the_hosts_open_port_and_comes_back_at_the_same_path(dxl_cfg):
    at, lasting = 0.02, 0.2
    rig = Rig(dxl_cfg, build_sim(dxl_cfg), rate_hz=500.0, faults=[parse_fault(f"unplug:main@{at}:{lasting}")]).start()
    path = rig.ports()["dynamixel"]
    assert rig.backend_setup().buses[0].port == path and os.path.islink(path)
    ser = serial.serial_for_url(path, baudrate=4_000_000, timeout=HANG_GUARD_S)
    try:
        chain = rig.lines["main"].chain
        goals = {i: rig.joint_servo[i - 1].get("goal_position") for i in JOINT_IDS}

        def ask(pkt: bytes, n: int) -> bytes:
            ser.write(pkt)
            return ser.read(n)

        assert statuses(ask(write(1, 98, b"\x01"), 11)) == [(1, 0, b"")]  # servo 1: watchdog 20 ms
        assert statuses(ask(write(2, 65, b"\x01"), 11)) == [(2, 0, b"")]  # servo 2: LED on
        failed = None
        for _ in range(200):  # the host's cycles: the goals, then a ping (its answer: the goals are in)
            try:
                ser.write(sync_write(116, 4, [(i, i32(g)) for i, g in goals.items()]))
                assert len(ask(packet(1, PING), 14)) == 14
            except (serial.SerialException, OSError) as exc:  # pyserial's error is an OSError too
                failed = exc
                break
        assert failed is not None, "the port never failed"
        assert at <= rig.faults[0].started_s < at + rig.period_s + 1e-9
        with pytest.raises((serial.SerialException, OSError)):
            ser.write(packet(1, PING))  # every write on the open port fails ...
        with pytest.raises((serial.SerialException, OSError)):
            ser.read(1)  # ... and every read
        assert not os.path.lexists(path)
        with pytest.raises(serial.SerialException):
            serial.serial_for_url(path, baudrate=4_000_000)  # opening the path fails: the adapter is gone
        # nothing clocks the world through the pulled bus: the rig steps it itself, and plugs the bus back
        assert _poll(lambda: rig.faults[0].ended_s is not None)
        assert rig.faults[0].ended_s >= at + lasting and os.path.islink(path)
        st = rig.stats()
        assert st["world_clock"]["self_steps"] >= round(lasting / rig.period_s) - 1 and st["unplugs"] == 1
        ser.close()
        ser = serial.serial_for_url(path, baudrate=4_000_000, timeout=HANG_GUARD_S)  # the same path works again
        assert statuses(ask(packet(1, PING), 14))[0][:2] == (1, 0)
        # the servos stayed powered: their state is kept, and servo 1 heard nothing for 20 ms: it fired and
        # holds where it stopped, torque on
        assert statuses(ask(read(2, 65, 1), 12)) == [(2, 0, b"\x01")]
        assert statuses(ask(read(1, 98, 1), 12)) == [(1, 0, b"\xff")]
        assert statuses(ask(read(1, 64, 1), 12)) == [(1, 0, b"\x01")]
        assert st["watchdog_expiries"] == 1 == chain[1].watchdog_expiries
        # lockstep again: the host's goal write clocks the world, the rig no longer does
        steps = rig.steps
        ser.write(sync_write(116, 4, [(i, i32(g)) for i, g in goals.items()]))
        assert len(ask(packet(2, PING), 14)) == 14 and rig.steps == steps + 1
        assert not rig.self_clocked
    finally:
        ser.close()
        rig.close()
    assert not os.path.lexists(path)


def test_a_line_pulled_and_plugged_back_by_hand_keeps_its_path_and_its_servos(tmp_path):
    from hil.dynamixel_chain import DynamixelChain
    from hil.pty import DeviceLoop
    from hil.rig import DxlLine

    line = DxlLine("bus", DynamixelChain.of([1]), 4_000_000)
    path = line.link_at(str(tmp_path / "ttyUSB0"))
    loop = DeviceLoop([line]).start()
    ser = serial.serial_for_url(path, baudrate=4_000_000, timeout=HANG_GUARD_S)
    try:
        ser.write(write(1, 65, b"\x01"))
        assert statuses(ser.read(11)) == [(1, 0, b"")]
        with loop.lock:
            line.unplug()
        with pytest.raises((serial.SerialException, OSError)):
            ser.write(packet(1, PING))
            ser.read(14)
        assert not os.path.lexists(path) and line.fd is None
        with loop.lock:
            line.replug()
        ser.close()
        ser = serial.serial_for_url(path, baudrate=4_000_000, timeout=HANG_GUARD_S)
        ser.write(read(1, 65, 1))
        assert statuses(ser.read(12)) == [(1, 0, b"\x01")]  # the servo kept its LED on: it stayed powered
        assert line.unplugs == 1
    finally:
        ser.close()
        loop.stop()
        line.close()
    assert not os.path.lexists(path)


# ---------------------------------------------------------------------------- Drive Mode through the rig
def test_a_reversed_servo_reads_its_joint_mirrored_and_the_world_follows_the_shaft(dxl_cfg):
    rig = Rig(dxl_cfg, build_sim(dxl_cfg), rate_hz=500.0)
    try:
        chain = rig.lines["main"].chain
        yaw = rig.joint_names.index("lf_yaw")
        yid = rig.hw.joints[yaw].id
        shaft0 = ticks_of(rig, yaw)
        bus0 = value(chain, yid, 132, 4)
        assert abs(bus0 - shaft0) <= 0.5  # Normal Mode: the bus reads the shaft
        for address, data in [(64, b"\x00"), (10, b"\x01"), (64, b"\x01")]:  # torque off, reverse, torque on
            assert one(chain, write(yid, address, data))[0] == 0
        assert value(chain, yid, 132, 4) == 4096 - bus0  # the same shaft, read the other way round
        assert abs(ticks_of(rig, yaw) - shaft0) < 1e-6  # the world did not move
        goals = hold_goals(chain)
        goals[yid] = 4096 - bus0 - 100  # 100 down on the bus ...
        for _ in range(500):
            cycle(chain, goals)
            if abs(ticks_of(rig, yaw) - (shaft0 + 100)) < 3:
                break
        assert abs(ticks_of(rig, yaw) - (shaft0 + 100)) < 3  # ... is 100 up on the shaft
        assert value(chain, yid, 132, 4) == 4096 - round(ticks_of(rig, yaw))  # and the bus reads it mirrored
    finally:
        rig.close()


# ---------------------------------------------------------------------------- wall-clock time
def test_a_world_slower_than_real_time_is_counted_not_hidden(dxl_cfg):
    rig = Rig(dxl_cfg, build_sim(dxl_cfg), rate_hz=500.0, wall_clock=True)
    write_world = rig.backend.write

    def slow(command):  # every step takes two periods of wall time
        time.sleep(2 * rig.period_s)
        write_world(command)

    rig.backend.write = slow
    rig.start()
    try:
        assert _poll(lambda: rig.self_steps >= 20)
    finally:
        rig.close()
    wc = rig.stats()["world_clock"]
    assert wc["mode"] == "wall clock" and wc["self_steps"] >= 20
    assert wc["late_steps"] >= wc["self_steps"] - 2  # all but the first (and one in flight) started late
    assert wc["lag_s"] >= wc["late_steps"] * rig.period_s


def test_the_world_steps_on_its_own_clock_in_wall_clock_mode(dxl_cfg):
    rig = Rig(dxl_cfg, build_sim(dxl_cfg), rate_hz=500.0, wall_clock=True).start()
    try:
        assert _poll(lambda: rig.steps >= 10)  # no host, no goal write: it steps anyway
        chain = rig.lines["main"].chain
        with rig.loop.lock:
            assert cycle(chain, hold_goals(chain)) == b""
            steps = rig.steps
        assert _poll(lambda: rig.steps > steps)  # a goal Sync Write does not step it: its clock does
    finally:
        rig.close()


def test_a_configurator_session_with_the_robotis_sdk_moves_a_joint_of_hil_emulate():
    """ping, read the control table, torque on, write Goal Position, see Present Position get there."""
    sdk = pytest.importorskip("dynamixel_sdk")
    args = argparse.Namespace(config=DXL, json=True, terrain_seed=None, rate=None, duration=None, fault=[],
                              scenario=None)
    ready, stop = threading.Event(), threading.Event()
    out, err = io.StringIO(), io.StringIO()

    def serve() -> None:
        with redirect_stdout(out), redirect_stderr(err):
            run_emulate(args, ready=ready, stop=stop)

    th = threading.Thread(target=serve)
    th.start()
    try:
        assert ready.wait(60)
        ph = sdk.PortHandler(json.loads(out.getvalue().splitlines()[0])["dynamixel"])
        assert ph.openPort() and ph.setBaudRate(4_000_000)
        pk = sdk.PacketHandler(2.0)
        try:
            assert pk.ping(ph, 1) == (1020, sdk.COMM_SUCCESS, 0)
            for address, size, want in [(0, 2, 1020), (6, 1, 46), (11, 1, 3), (31, 1, 80), (32, 2, 160),
                                        (34, 2, 95), (48, 4, 4095), (52, 4, 0)]:  # model .. position limits
                got = {1: pk.read1ByteTxRx, 2: pk.read2ByteTxRx, 4: pk.read4ByteTxRx}[size](ph, 1, address)
                assert got == (want, sdk.COMM_SUCCESS, 0), address
            assert pk.write1ByteTxRx(ph, 1, 64, 0) == (sdk.COMM_SUCCESS, 0)
            assert pk.read1ByteTxRx(ph, 1, 64)[0] == 0
            assert pk.write1ByteTxRx(ph, 1, 64, 1) == (sdk.COMM_SUCCESS, 0)  # torque on
            assert pk.read1ByteTxRx(ph, 1, 64)[0] == 1
            present, rc, _ = pk.read4ByteTxRx(ph, 1, 132)
            goal = present + 100
            assert rc == sdk.COMM_SUCCESS and pk.write4ByteTxRx(ph, 1, 116, goal) == (sdk.COMM_SUCCESS, 0)
            assert _poll(lambda: abs(pk.read4ByteTxRx(ph, 1, 132)[0] - goal) <= 3)
        finally:
            ph.closePort()
    finally:
        stop.set()
        th.join(30)
    assert not th.is_alive()
    assert "wall-clock time" in err.getvalue() and "late" in err.getvalue()
