"""What open() checks on each servo before anything moves (issue 15): the servo must map ticks as the
config was calibrated (Drive Mode's reverse bit, Homing Offset), must accept every goal the config can
ask for (Min/Max Position Limit, the mode's range; a Sync Write goal outside is dropped without a reply),
and each gripper's Goal Current (its force cap) is set once and read back.

Against the emulated servos' registers (``hil.dynamixel_chain``), which keep the e-manual's rules."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from controller.backend import Command, GripperCommand
from controller.config import CONFIG_DIR
from drivers.dynamixel import protocol as p
from drivers.errors import DriverError, HardwareConfigError
from drivers.hardware import HardwareBackend
from drivers.setup import parse_hardware
from hil.dynamixel_chain import ChainPort, DynamixelChain
from tests.drivers.fakes import STILL, FakeBno055

TABLE = tomllib.loads((CONFIG_DIR / "hubrobo_hardware.toml").read_text())["hardware"]
I = p.Instruction


def backend(chain, table=TABLE):
    return HardwareBackend(parse_hardware(table, "hubrobo_hardware.toml"),
                           ports={"main": ChainPort(chain), "imu": FakeBno055()})


def fresh_chain():
    return DynamixelChain.of(range(1, 17), clock=STILL)


def moved(chain) -> list:
    return [q for q in chain.log if q.instruction in (I.WRITE, I.SYNC_WRITE)
            and (q.params[0] | q.params[1] << 8) in (64, 116)]


def test_a_servo_set_to_reverse_mode_against_the_config_is_refused_by_name():
    chain = fresh_chain()
    chain[3].table[10] = 0x01  # Drive Mode bit 0: position, velocity and current reversed on the bus
    with pytest.raises(HardwareConfigError, match=r"servo id 3 \(lf_knee\).*Drive Mode reverse bit is 1"):
        backend(chain).open(0.002)
    assert moved(chain) == []


def reverse_calibrated(reverse: bool) -> dict:
    """The shipped table with lf_knee's drive_mode_reverse set to ``reverse`` (its direction stays -1)."""
    return {**TABLE, "joints": {**TABLE["joints"], "lf_knee": {**TABLE["joints"]["lf_knee"],
                                                               "drive_mode_reverse": reverse}}}


def test_a_config_that_says_reverse_opens_a_reversed_servo_and_reads_its_shaft_turned_the_other_way():
    """Drive Mode bit 0 (Reverse Mode) counts the shaft the other way round on the bus. The config's
    ``drive_mode_reverse = true`` says lf_knee was calibrated so: open() accepts it, and the joint reads
    and moves mirrored against the same shaft on a servo in Normal Mode.

    By hand, with the e-Manual's Present Position unit (4096 ticks a turn, 0.088 deg a tick) and the config's
    q = direction (ticks - zero_ticks) 2 pi / 4096 (lf_knee: direction -1, zero_ticks 2048): the shaft 512
    ticks (45 deg) below the centre, at 1536, is on the bus 1536 in Normal Mode, q = -(1536 - 2048) ticks =
    +pi/4; in Reverse Mode the bus counts it 4096 - 1536 = 2560 (the emulator's mirror about the centre),
    q = -(2560 - 2048) ticks = -pi/4."""
    shaft_ticks = 2048 - 512
    reads, shafts = {}, {}
    for reverse in (False, True):
        chain = fresh_chain()
        chain[3].table[10] = int(reverse)
        chain[3].set_present(position_ticks=shaft_ticks)
        hb = backend(chain, reverse_calibrated(reverse))
        hb.open(0.002)
        assert chain[3].get("present_position") == (4096 - shaft_ticks if reverse else shaft_ticks)
        reads[reverse] = float(hb.read().joint_pos_rad[2])
        # a knee goal of -pi/2 is bus tick 2048 + 1024 = 3072 either way; the reversed shaft goes to 4096 - 3072
        q = np.zeros(12)
        q[[2, 5]] = -0.5
        q[2] = -math.pi / 2
        hb.write(Command(q))
        shafts[reverse] = chain[3].goal_ticks()
        assert chain[3].get("goal_position") == 3072
        assert float(hb.read().joint_pos_rad[2]) == pytest.approx(-math.pi / 2, abs=1e-12)  # reached, read back
    assert reads[False] == pytest.approx(math.pi / 4, abs=1e-12)
    assert reads[True] == pytest.approx(-math.pi / 4, abs=1e-12)
    assert shafts == {False: 3072, True: 1024}


def test_a_homing_offset_the_config_was_not_calibrated_with_is_refused():
    chain = fresh_chain()
    chain[7].table[20:24] = (512).to_bytes(4, "little", signed=True)
    with pytest.raises(HardwareConfigError, match=r"servo id 7 \(rh_yaw\).*Homing Offset reads 512"):
        backend(chain).open(0.002)
    assert moved(chain) == []


def test_position_limits_narrower_than_the_config_are_refused_before_any_goal():
    chain = fresh_chain()
    # lf_pitch: min_rad..max_rad = -1.0472..1.5708 rad = ticks 1365..3072; the servo accepts 1500..3000 only
    chain[2].table[48:52] = (3000).to_bytes(4, "little")
    chain[2].table[52:56] = (1500).to_bytes(4, "little")
    with pytest.raises(HardwareConfigError, match=r"servo id 2 \(lf_pitch\).*goal ticks 1365\.\.3072.*1500\.\.3000"):
        backend(chain).open(0.002)
    assert moved(chain) == []


def test_limits_that_hold_the_config_open_and_every_goal_reaches_the_servo():
    chain = fresh_chain()
    chain[2].table[48:52] = (3072).to_bytes(4, "little")
    chain[2].table[52:56] = (1365).to_bytes(4, "little")
    hb = backend(chain)
    hb.open(0.002)
    for q_rad in (-1.0472, 1.5708):
        q = np.zeros(12)
        q[[2, 5]] = -0.5
        q[1] = q_rad
        hb.write(Command(q))
        hb.read()
        assert chain[2].get("goal_position") == 2048 + round(q_rad / (2 * np.pi / 4096))


def test_the_grippers_force_cap_is_set_once_at_open_and_closing_sends_only_goals():
    chain = fresh_chain()
    for i in (13, 14, 15, 16):
        chain[i].put("goal_current", 0)
    hb = backend(chain)
    hb.open(0.002)
    cap = hb._grippers[0].goal_current_raw
    assert {chain[i].get("goal_current") for i in (13, 14, 15, 16)} == {cap}
    n0 = len(chain.log)
    q = np.zeros(12)
    q[[2, 5]] = -0.5
    hb.write(Command(q, None, (GripperCommand.CLOSE,) * 4))
    writes = [x for x in chain.log[n0:] if x.instruction == I.WRITE]
    assert writes == []  # no blocking round trip in the cycle


def test_a_gripper_that_cannot_take_its_force_cap_stops_start_up_by_name():
    chain = fresh_chain()
    chain[15].table[38:40] = (10).to_bytes(2, "little")  # Current Limit below the cap: Goal Current refused
    with pytest.raises(DriverError, match=r"servo id 15 \(gripper rh\).*Goal Current"):
        backend(chain).open(0.002)
