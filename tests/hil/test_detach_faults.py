"""``detach`` and ``detach-silent`` through the HIL rig: what the real driver reads from the emulated bytes.

The world's hold goes at the fault's physics step, exactly as in ``sim`` (the world's SimBackend
schedules it). After a ``detach`` the gripper servo answers what a closed, empty gripper answers (its
closed position, no current), and the driver's grasp logic (``drivers/gripper.py``) reads EMPTY. After
a ``detach-silent`` the servo keeps answering a holding grip and the driver reads HOLDING while the
world holds nothing: only the force estimate, a pull check or the IMU can tell.
"""

from __future__ import annotations


import pytest

from controller.backend import Command, GripperCommand, GripperState
from controller.cli.hil_cmd import hil_walk
from drivers.hardware import HardwareBackend
from hil.faults import HilFaultError, parse_fault
from hil.pty import HilError
from hil.rig import Rig
from sim.faults import FaultError
from tests.hil.conftest import rig_bench, walk_args

LF, LH, RH, RF = range(4)
RATE_HZ = 250.0
KEEP = (GripperCommand.KEEP,) * 4


def _cycles(rig: Rig, hw: HardwareBackend, n: int, grippers=KEEP):
    """``n`` control cycles holding the spawn stance (the first with ``grippers``); the last state."""
    q = rig.world.spawn.joint_pos_rad
    state = None
    for k in range(n):
        hw.write(Command(joint_pos_rad=q, grippers=grippers if k == 0 else KEEP))
        state = hw.read()
    return state


@pytest.mark.hil  # the real driver against the rig's ptys, a few hundred cycles: not a walk
def test_after_a_detach_the_driver_reads_an_empty_gripper_and_after_a_silent_one_a_holding_grip(dxl_cfg):
    with rig_bench(dxl_cfg, "detach:rf@0.1", "detach-silent:lh@0.1") as (rig, hw):
        state = _cycles(rig, hw, 20)  # 80 ms
        assert state.grippers == (GripperState.HOLDING,) * 4 and rig.world.attached.all()
        state = _cycles(rig, hw, 10)  # 120 ms: both holds went at 0.1 s
        assert [(d.limb, d.t_s, d.silent) for d in rig.world.detachments] == [
            ("rf", pytest.approx(0.1), False), ("lh", pytest.approx(0.1), True)]
        assert rig.world.attached.tolist() == [True, False, True, False]
        # the rf servo answers a closed, empty gripper: at its closed position, no current
        rf = rig.grippers[RF]
        assert rf.servo.get("present_position") == rf.logic.closed_ticks
        assert rf.servo.get("present_current") == 0
        # and the driver, from those bytes:
        assert state.grippers[RF] is GripperState.EMPTY
        assert state.grippers[LH] is GripperState.HOLDING  # silent: the servo still reports a grip
        assert state.grippers[LF] is GripperState.HOLDING and state.grippers[RH] is GripperState.HOLDING
        records = {f["fault"]: f for f in rig.stats()["faults_injected"]}
        assert records["detach:rf@0.1"]["started_s"] == pytest.approx(0.1)
        assert "gripper rf" in records["detach:rf@0.1"]["target"]
        assert records["detach-silent:lh@0.1"]["effect"] == "hold released; the gripper still reports holding"


@pytest.mark.hil  # the real driver against the rig's ptys, a few hundred cycles: not a walk
def test_a_silently_lost_gripper_opened_and_closed_through_the_driver_holds_again(dxl_cfg):
    with rig_bench(dxl_cfg, "detach-silent:lh@0.02") as (rig, hw):
        _cycles(rig, hw, 10)
        assert not rig.world.attached[LH] and hw.read().grippers[LH] is GripperState.HOLDING
        open_cycles = int((dxl_cfg.sim.gripper_open_s + 0.05) * RATE_HZ)
        state = _cycles(rig, hw, open_cycles, grippers=(KEEP[0], GripperCommand.OPEN, KEEP[2], KEEP[3]))
        assert state.grippers[LH] is GripperState.OPEN
        close_cycles = int((dxl_cfg.sim.gripper_close_s + 0.15) * RATE_HZ)
        state = _cycles(rig, hw, close_cycles, grippers=(KEEP[0], GripperCommand.CLOSE, KEEP[2], KEEP[3]))
        assert state.grippers[LH] is GripperState.HOLDING and rig.world.attached.all()
        assert len(rig.world.detachments) == 1


@pytest.mark.slow
@pytest.mark.hil
def test_a_hil_walk_reports_the_detach_like_sim_and_the_controller_reacts_to_it(dxl_cfg):
    """lh is the first to let go (after the sensors' 0.2 s tare, its release from ~0.2 s, its gripper opening
    from ~0.36 s); rf loses its rock at 0.4 s,
    while it supports. The controller reads rf's empty gripper on the next cycle, calls off lh's release
    (lh closes again: the robot must not stand on two feet), and once lh holds goes to RECOVER for rf. By
    0.6 s rf is not back: its reflex (open, then close, 0.1 s each, where the palm still is) is under way."""
    s = hil_walk(dxl_cfg, walk_args(faults=("detach:rf@0.4",), rate=RATE_HZ), max_s=0.6)
    # the first event is the injected one (what the controller does about it may add others)
    assert (s["detachments"][0]["limb"], s["detachments"][0]["cause"], s["detachments"][0]["silent"]) == \
        ("rf", "injected", False)
    assert s["detachments"][0]["time_s"] == pytest.approx(0.4)
    assert s["grip_losses"][0]["limb"] == "rf" and s["grip_losses"][0]["detected_after_s"] <= 0.02
    (f,) = s["faults_injected"]
    assert s["hil"]["faults_injected"] == [f]  # one record, in both places
    assert f["fault"] == "detach:rf@0.4" and f["started_s"] == pytest.approx(0.4)
    assert "gripper rf" in f["target"] and f["effect"] == "hold released; the gripper reports empty"
    # found on the first read after the hold went, stamped 0 or 1 control period after it: the driver reads
    # its clock (the rig's sim time) as a read starts, which races the world's step for the write before
    (loss,) = s["grip_losses"]
    assert (loss["limb"], loss["phase"], loss["cause"]) == ("rf", "release", "gripper reports empty")
    assert 0.0 <= loss["detected_after_s"] <= 1.0 / RATE_HZ + 1e-9
    assert loss["t_s"] == pytest.approx(0.4 + loss["detected_after_s"])
    # the reaction: lh's release called off in that same cycle, then RECOVER once lh holds again
    walk = [(t["limb"], t["from"], t["to"]) for t in s["transitions"]]
    assert walk == [("lh", "init", "release"), ("lh", "release", "grasp"), ("lh", "grasp", "recover")]
    cancel, recover = s["transitions"][1], s["transitions"][2]
    assert cancel["t_s"] == loss["t_s"] and cancel["cause"] == "rf lost: gripper reports empty: cancel release of lh"
    assert recover["t_s"] > cancel["t_s"] and recover["cause"] == "lh holds; recover: rf lost: gripper reports empty"
    assert (s["final_phase"], s["steps_completed"], s["recoveries"]) == ("recover", 0, [])  # rf's not done by 0.6 s
    # three feet hold, rf is lost at 0.6 s (and being re-grasped: not supporting, still believed lost), nothing else let go
    assert s["holds_at_end"] == {"lf": "holding", "lh": "holding", "rh": "holding", "rf": "lost"}
    assert s["holding_at_end"] == 3 and not s["adrift"] and s["adrift_since_s"] is None
    assert [d["limb"] for d in s["detachments"]] == ["rf"]


def test_hil_faults_still_raise_hil_error_and_know_the_new_kinds(dxl_cfg):
    for bad in ("detach:rf@1:2", "detach:lf_knee@1", "detach:rf"):
        with pytest.raises(HilError):
            parse_fault(bad)
    with pytest.raises(FaultError):  # the same error is the shared grammar's too
        parse_fault("detach:rf@1:2")
    assert issubclass(HilFaultError, HilError) and issubclass(HilFaultError, FaultError)


@pytest.mark.slow
@pytest.mark.hil
def test_through_the_real_drivers_a_lost_grip_is_found_like_in_sim(tmp_path):
    """`astroclimb hil --cycles 1 --fault detach:rf@5.0 --max-time 7` with hil's own config, its joints' sensors ideal (as
    sim's: the test is of the gripper's path through the driver, not of the sensors): the gripper servo reads
    as a closed, empty gripper and the controller finds rf lost the next cycle, as in sim. What the
    recovery then does is judged in sim (tests/controller/test_never_lost.py): through hil's wall-clock
    timing its outcome varies from run to run, and is not reliable yet (the closing note of issue 23)."""
    from controller.config import load_config
    from tests.hil.conftest import DXL

    cfg = tmp_path / "ideal.toml"
    cfg.write_text(f'extends = "{DXL}"\n[hil]\nsensor = "ideal"\n')
    # stopped at 7 s (--max-time): the loss at 5 s is found, and the stop lets its recovery finish first
    s = hil_walk(load_config(cfg), walk_args(faults=("detach:rf@5.0",), max_time_s=7.0))
    # rf's loss found the next cycle
    assert s["grip_losses"][0]["limb"] == "rf" and s["grip_losses"][0]["detected_after_s"] <= 0.02
    assert s["grip_losses"][0]["cause"] == "gripper reports empty"
    assert all(x["outcome"] for x in s["grip_losses"])  # every loss has an outcome, whatever it is
    assert s["moved_with_lost_foot_s"] == 0.0

