"""Lost grips in the world: the rock that crumbles (``detach`` faults), re-grasping, and being adrift.

What a robot engineer can rely on:

- ``World.detach(limb)`` removes a foot's hold at once. The gripper then reports EMPTY (closed on
  nothing), or with ``silent=True`` goes on reporting HOLDING while it holds nothing.
- A lost grip, by the pull rule or by ``detach``, is not lost for good: open, close on the terrain,
  and the foot is held again (its hold spring carries load).
- The world counts the feet it holds and calls the robot adrift, for good, the first time fewer than
  two hold.
- ``SimBackend(faults=...)`` applies each detach at its exact physics step; the bus faults are hil's.

The references are the world's own hold force and the motion of the foot under a known test force,
not the gripper's report (which a silent detach makes lie).
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from controller.backend import BackendError, Command, GripperCommand, GripperState
from controller.errors import AstroclimbError
from controller.terrain import HeightMap
from sim.backend import SimBackend
from sim.faults import FaultError, FaultSpec, parse_fault
from sim.process import SimProcessBackend, SimSpec
from sim.truth import GroundTruth
from sim.world import SimError, World, WorldParams

FAST = WorldParams(gripper_close_s=0.05, gripper_open_s=0.05)
LF, LH, RH, RF = range(4)
KEEP = (GripperCommand.KEEP,) * 4


@pytest.fixture(scope="module")
def flat():
    """Flat ground, 0.48 m at 5 mm: the outward normal is +z everywhere."""
    return HeightMap.flat(0.48, 0.005)


@pytest.fixture()
def world(flat):
    w = World(flat, FAST)
    yield w
    w.close()


def _steps(world: World, seconds: float) -> None:
    world.step(int(round(seconds / world.dt_s)))


def _pull_moves_foot_m(world: World, limb: int, force_n: np.ndarray, seconds: float = 0.2) -> float:
    """How far a constant test force moves the foot in ``seconds`` (then the force is removed)."""
    before = world.feet_world_m()[limb].copy()
    world.set_test_force(limb, force_n)
    _steps(world, seconds)
    moved = float(np.linalg.norm(world.feet_world_m()[limb] - before))
    world.set_test_force(limb, np.zeros(3))
    return moved


def _open_then_close(world: World, limb: int) -> list[GripperState]:
    """Open the gripper, then close it again; the states it passes through."""
    seen = []
    world.command_gripper(limb, GripperCommand.OPEN)
    seen.append(world.gripper_states[limb])
    _steps(world, FAST.gripper_open_s + 0.002)
    seen.append(world.gripper_states[limb])
    world.command_gripper(limb, GripperCommand.CLOSE)
    seen.append(world.gripper_states[limb])
    _steps(world, FAST.gripper_close_s + 0.002)
    seen.append(world.gripper_states[limb])
    return seen


# ---------------------------------------------------------------------------------------------- World.detach
def test_a_detach_removes_the_hold_at_once_and_the_gripper_reports_empty(world):
    _steps(world, 0.1)
    assert world.detach(RF) is True
    ev = world.detachments[-1]
    assert (ev.limb, ev.cause, ev.silent, ev.t_s) == ("rf", "injected", False, pytest.approx(0.1))
    assert ev.magnitude_n < 0.01  # standing at 1e-6 g the hold carried almost nothing
    assert world.gripper_states == (GripperState.HOLDING,) * 3 + (GripperState.EMPTY,)
    assert world.attached.tolist() == [True, True, True, False] and world.holding_count == 3
    # the hold is gone: a 0.2 N pull off the ground, which a 4000 N/m hold keeps to ~0.05 mm, lifts the
    # foot against its servos alone (~250 N/m at the foot: ~0.8 mm)
    assert _pull_moves_foot_m(world, RF, np.array([0.0, 0.0, 0.2])) > 5e-4
    assert np.all(world.hold_force_n[RF] == 0.0)
    assert _pull_moves_foot_m(world, LF, np.array([0.0, 0.0, 0.2])) < 1e-4  # the others still hold


def test_a_silent_detach_keeps_reporting_holding_while_the_foot_is_free(world):
    assert world.detach(LH, silent=True) is True
    ev = world.detachments[-1]
    assert (ev.limb, ev.cause, ev.silent) == ("lh", "injected", True)
    assert world.gripper_states[LH] is GripperState.HOLDING  # what the controller is told
    assert not world.attached[LH] and world.holding_count == 3  # what is true
    assert _pull_moves_foot_m(world, LH, np.array([0.0, 0.0, 0.2])) > 5e-4  # as free as after a detach
    assert np.all(world.hold_force_n[LH] == 0.0)
    # a CLOSE to a gripper that says it holds does nothing; an OPEN opens it as usual
    world.command_gripper(LH, GripperCommand.CLOSE)
    assert world.gripper_states[LH] is GripperState.HOLDING and not world.attached[LH]
    _steps(world, 0.3)  # the servos put the foot back on the ground
    assert _open_then_close(world, LH) == [GripperState.OPENING, GripperState.OPEN, GripperState.CLOSING,
                                           GripperState.HOLDING]
    assert world.attached[LH] and world.holding_count == 4
    assert len(world.detachments) == 1


def test_detaching_a_foot_that_is_not_held_does_nothing(world):
    """A fault timed for a foot in the air (or already lost) finds no rock to lose: no event, False."""
    world.command_gripper(LF, GripperCommand.OPEN)
    assert world.detach(LF) is False
    assert world.detach(RH, silent=True) is True
    assert world.detach(RH) is False and world.detach(RH, silent=True) is False  # already lost
    assert [e.limb for e in world.detachments] == ["rh"]
    assert world.gripper_states[LF] is GripperState.OPENING and world.gripper_states[RH] is GripperState.HOLDING


@pytest.mark.parametrize("bad", [4, -1, "rf", 1.0])
def test_detach_refuses_a_limb_index_that_is_not_one(world, bad):
    with pytest.raises(SimError, match="limb index"):
        world.detach(bad)


def test_detach_refuses_an_unknown_cause(world):
    with pytest.raises(SimError, match="cause"):
        world.detach(LF, cause="meteor")
    assert world.holding_count == 4


# ---------------------------------------------------------------------------------------------- re-grasp
def _lose_by_pull(world: World, limb: int) -> None:
    """Ramp a pull along the outward normal until the grasp breaks (the force rule), then let go."""
    n = world.terrain.normal(*world.spawn.feet_world_m[limb, :2])
    lost = len(world.detachments)
    for k in range(1, 301):  # 1 N/s
        world.set_test_force(limb, 0.01 * k * n)
        world.step(10)
        if len(world.detachments) > lost:
            break
    world.set_test_force(limb, np.zeros(3))


@pytest.mark.parametrize("cause", ["pull", "injected"])
def test_a_lost_grip_regrasped_on_the_terrain_holds_again(small_terrain, cause):
    w = World(small_terrain, FAST)
    try:
        _steps(w, 0.1)
        if cause == "pull":
            _lose_by_pull(w, LF)
        else:
            w.detach(LF)
        assert [(e.limb, e.cause) for e in w.detachments] == [("lf", cause)]
        assert w.gripper_states[LF] is GripperState.EMPTY and not w.attached[LF]
        _steps(w, 0.2)  # the servos bring the foot back onto the rock it lost
        assert _open_then_close(w, LF) == [GripperState.OPENING, GripperState.OPEN, GripperState.CLOSING,
                                           GripperState.HOLDING]
        assert w.attached.all() and w.holding_count == 4
        # the new hold carries load: most of a 0.5 N pull off the slope (the limb's servos take the rest)
        n = small_terrain.normal(*w.feet_world_m()[LF, :2])
        pull = 0.5 * n
        w.set_test_force(LF, pull)
        _steps(w, 1.0)
        held = w.hold_force_n[LF]
        assert -held @ pull / (pull @ pull) > 0.8
        assert len(w.detachments) == 1 and w.gripper_states[LF] is GripperState.HOLDING
    finally:
        w.close()


# ---------------------------------------------------------------------------------------------- adrift
def test_the_robot_is_adrift_from_the_first_instant_fewer_than_two_feet_hold(world):
    assert (world.holding_count, world.adrift, world.adrift_since_s) == (4, False, None)
    world.detach(LF)
    _steps(world, 0.01)
    world.detach(LH, silent=True)  # silent or not, a foot that is not held does not hold the robot
    _steps(world, 0.01)
    assert (world.holding_count, world.adrift) == (2, False)  # two feet still hold it
    _steps(world, 0.005)
    world.detach(RH)
    assert (world.holding_count, world.adrift, world.adrift_since_s) == (1, True, pytest.approx(0.025))


def test_adrift_stays_true_after_the_feet_hold_again(world):
    world.command_gripper(LF, GripperCommand.OPEN)
    world.command_gripper(RH, GripperCommand.OPEN)  # rf and lh, two diagonal feet: still held
    assert world.holding_count == 2 and not world.adrift
    world.command_gripper(LH, GripperCommand.OPEN)  # opening lets go too: rf alone
    assert world.holding_count == 1 and world.adrift_since_s == 0.0
    _steps(world, 0.1)
    for limb in (LF, LH, RH):
        world.command_gripper(limb, GripperCommand.CLOSE)
    _steps(world, 0.1)
    assert world.holding_count == 4
    assert world.adrift and world.adrift_since_s == 0.0  # at 1e-6 g a robot once adrift may be anywhere


def test_a_grasp_broken_by_the_pull_counts_towards_adrift(small_terrain):
    w = World(small_terrain, FAST)
    try:
        w.detach(LH)
        w.detach(RH)
        assert (w.holding_count, w.adrift) == (2, False)
        _lose_by_pull(w, LF)
        assert [e.cause for e in w.detachments] == ["injected", "injected", "pull"]
        assert w.holding_count == 1 and w.adrift_since_s == pytest.approx(w.detachments[-1].t_s)
    finally:
        w.close()


def test_a_spawn_without_grasps_is_adrift_from_time_zero(flat):
    w = World(flat, FAST, grasped=False)
    try:
        assert (w.holding_count, w.adrift, w.adrift_since_s) == (0, True, 0.0)
    finally:
        w.close()


# ---------------------------------------------------------------------------------------------- SimBackend
def _hold_still(backend: SimBackend, periods: int) -> None:
    q = backend.world.spawn.joint_pos_rad
    for _ in range(periods):
        backend.write(Command(joint_pos_rad=q, grippers=KEEP))


def test_the_backend_applies_a_detach_at_its_physics_step_inside_a_control_period(flat):
    w = World(flat, FAST)
    truth = GroundTruth(w)
    backend = SimBackend(w, on_period=truth.record,
                         faults=[parse_fault("detach:rf@0.0234"), parse_fault("detach-silent:gripper_lh@0.05")])
    try:
        backend.open(0.01)  # ten physics steps a period
        _hold_still(backend, 2)
        assert w.attached.all() and backend.faults_injected[0]["started_s"] is None
        _hold_still(backend, 1)  # 0.02 .. 0.03 s: rf goes at step 24, not at the period's edge
        ev = w.detachments[0]
        assert (ev.limb, ev.cause, ev.silent, ev.t_s) == ("rf", "injected", False, pytest.approx(0.024))
        assert backend.read().grippers[RF] is GripperState.EMPTY
        _hold_still(backend, 3)  # 0.05 s is a period edge: lh goes at the first step of the next period
        ev = w.detachments[1]
        assert (ev.limb, ev.silent, ev.t_s) == ("lh", True, pytest.approx(0.05))
        assert backend.read().grippers[LH] is GripperState.HOLDING and not w.attached[LH]
        rf, lh = backend.faults_injected
        assert rf == {"fault": "detach:rf@0.0234", "kind": "detach", "device": "rf",
                      "target": "world: the rf foot's hold", "at_s": 0.0234, "duration_s": None,
                      "started_s": pytest.approx(0.024), "ended_s": None,
                      "effect": "hold released; the gripper reports empty"}
        assert lh["started_s"] == pytest.approx(0.05) and lh["device"] == "gripper_lh"
        assert lh["effect"] == "hold released; the gripper still reports holding"
        s = truth.summary()
        assert (s.detachments, s.holding_at_end, s.adrift, s.adrift_since_s) == (2, 2, False, None)
    finally:
        backend.close()


def test_a_detach_timed_for_a_foot_that_is_not_held_is_recorded_as_doing_nothing(flat):
    w = World(flat, FAST)
    backend = SimBackend(w, faults=[parse_fault("detach:lf@0.02")])
    try:
        backend.open(0.01)
        q = w.spawn.joint_pos_rad
        backend.write(Command(joint_pos_rad=q, grippers=(GripperCommand.OPEN,) + KEEP[1:]))
        _hold_still(backend, 2)
        (record,) = backend.faults_injected
        assert record["started_s"] == pytest.approx(0.02)
        assert record["effect"] == "nothing to detach: the lf foot was not held at 0.020 s"
        assert w.detachments == [] and w.gripper_states[LF] is GripperState.OPENING  # on its way, as before
    finally:
        backend.close()


@pytest.mark.parametrize("flag", ["drop:lf_knee@1:0.1", "silent:5@1", "no_grasp:lf@0", "stall:imu@2"])
def test_the_bus_faults_are_refused_by_sim_as_hil_faults(flat, flag):
    w = World(flat, FAST)
    try:
        with pytest.raises(FaultError, match=r"is a hil fault .* astroclimb hil"):
            SimBackend(w, faults=[parse_fault(flag)])
        with pytest.raises(FaultError, match="is a hil fault"):
            SimSpec(flat, FAST, faults=(parse_fault(flag),))  # refused in the caller, before a child starts
    finally:
        w.close()


def test_a_truth_sample_counts_each_foots_lost_grasps_and_a_release_is_not_one(world):
    """Whoever reads only the latest sample (the telemetry, in the loop's thread) can tell the rock
    letting go from the gripper opening on purpose: ``attached`` goes false for both, the count only
    for the loss."""
    truth = GroundTruth(world)
    world.command_gripper(LF, GripperCommand.OPEN)  # a planned release
    _steps(world, 0.1)
    truth.record()
    s = truth.latest
    assert s.attached.tolist() == [False, True, True, True]
    assert s.detachments.tolist() == [0, 0, 0, 0]
    world.detach(RF)
    _steps(world, 0.01)
    truth.record()
    s = truth.latest
    assert s.attached.tolist() == [False, True, True, False]
    assert s.detachments.tolist() == [0, 0, 0, 1] and s.detach_injected.tolist() == [0, 0, 0, 1]
    assert s.detach_force_n[RF] == world.detachments[-1].magnitude_n


@pytest.mark.slow
def test_the_process_hosted_sim_carries_the_faults_and_reports_them_at_the_end(flat):
    spec = SimSpec(flat, FAST, faults=(parse_fault("detach:rh@0.013"), parse_fault("detach:lf@0.02"),
                                       parse_fault("detach-silent:lh@0.03")))
    with SimProcessBackend(spec) as remote:
        remote.open(0.002)
        q = remote.spawn.joint_pos_rad
        for _ in range(25):  # 50 ms
            remote.write(Command(joint_pos_rad=q, grippers=KEEP))
            state = remote.read()
        assert state.grippers == (GripperState.EMPTY, GripperState.HOLDING, GripperState.EMPTY,
                                  GripperState.HOLDING)
    s = remote.truth.summary()  # fetched at close: it outlives the child
    assert (s.detachments, s.holding_at_end, s.adrift, s.adrift_since_s) == (3, 1, True, pytest.approx(0.03))
    assert [(d.limb, d.t_s, d.silent) for d in remote.truth.detachments] == [
        ("rh", pytest.approx(0.013), False), ("lf", pytest.approx(0.02), False), ("lh", pytest.approx(0.03), True)]
    assert [f["started_s"] for f in remote.faults_injected] == [pytest.approx(t) for t in (0.013, 0.02, 0.03)]


# ---------------------------------------------------------------------------------------------- the grammar
def test_detach_faults_parse_on_a_limb_and_take_no_duration():
    assert parse_fault("detach:rf@5.0") == FaultSpec("detach", "rf", 5.0)
    f = parse_fault("detach-silent:gripper_RF@2")
    assert (f.kind, f.limb, f.in_world, f.until_s) == ("detach-silent", "rf", True, float("inf"))
    with pytest.raises(FaultError, match="takes no duration"):
        parse_fault("detach:rf@5:1")
    with pytest.raises(FaultError, match="applies to a limb"):
        parse_fault("detach:rf_knee@5")
    with pytest.raises(FaultError, match=r"--fault 'detach:rf': expected KIND\[:DEVICE\]@T_S"):
        parse_fault("detach:rf")
    assert issubclass(FaultError, BackendError) and issubclass(FaultError, AstroclimbError)


def test_a_scenario_file_may_hold_detach_faults(tmp_path):
    from sim.faults import load_scenario

    p = tmp_path / "crumble.toml"
    p.write_text('[[fault]]\nkind = "detach"\ndevice = "rf"\nat_s = 5.0\n'
                 '[[fault]]\nkind = "detach-silent"\ndevice = "lh"\nat_s = 7\n')
    assert load_scenario(p) == [FaultSpec("detach", "rf", 5.0), FaultSpec("detach-silent", "lh", 7.0)]
    p.write_text('[[fault]]\nkind = "detach"\ndevice = "rf"\nat_s = 5.0\nduration_s = 1.0\n')
    with pytest.raises(FaultError, match=r"crumble.toml: fault\[0\]: .*takes no duration"):
        load_scenario(p)


def test_sim_does_not_import_hil():
    import ast
    from pathlib import Path

    for path in Path(__file__).resolve().parents[2].joinpath("sim").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n == "hil" or n.startswith("hil.") for n in names), f"{path.name} imports hil"


# ---------------------------------------------------------------------------------------------- the command
def _args(**over) -> argparse.Namespace:
    a = dict(terrain_seed=None, sigma=None, hurst=None, cycles=1)
    a.update(over)
    return argparse.Namespace(**a)


def test_the_walk_summary_says_how_the_world_lost_its_grips_and_whether_it_is_adrift(flat):
    from controller.cli.sim_cmd import human_summary, truth_summary
    from controller.config import load_config

    cfg = load_config()
    w = World(flat, FAST)
    truth = GroundTruth(w)
    backend = SimBackend(w, on_period=truth.record, faults=[parse_fault("detach-silent:rf@0.01")])
    try:
        backend.open(0.01)
        _hold_still(backend, 2)
        w.detach(LF)
        w.detach(LH)
        _hold_still(backend, 1)
        s = truth_summary(cfg, _args(), 4, 0.03, truth, faults_injected=backend.faults_injected)
    finally:
        backend.close()
    assert [(d["limb"], d["cause"], d["silent"]) for d in s["detachments"]] == [
        ("rf", "injected", True), ("lf", "injected", False), ("lh", "injected", False)]
    assert (s["holding_at_end"], s["adrift"], s["adrift_since_s"]) == (1, True, pytest.approx(0.02))
    assert [f["fault"] for f in s["faults_injected"]] == ["detach-silent:rf@0.01"]
    text = human_summary({**s, "planner": "ramp", "steps_completed": 0, "final_phase": "hold", "hold_reason": "",
                          "walking_time_s": 0.03, "monitor_events": [], "plan_wall_median_s": 0.0,
                          "plan_wall_max_s": 0.0, "loop": {"rate_hz": 100, "cycles": 3, "overruns": 0,
                                                           "compute_p50_s": 0, "compute_p99_s": 0,
                                                           "compute_max_s": 0}})
    assert "holding at end      1 of 4 feet;  adrift: yes, since t = 0.020 s" in text
    assert "fault injected      detach-silent:rf@0.01 -> world: the rf foot's hold (started 0.010 s" in text
    assert "rf  0.000 N  (injected, silent)" in text


def test_the_fault_flags_list_the_kinds_the_grammar_knows():
    from controller.cli import fault_args
    from sim import faults

    assert fault_args.WORLD_KINDS == faults.WORLD_KINDS and fault_args.BUS_KINDS == faults.BUS_KINDS
    assert fault_args.HOST_KINDS == faults.HOST_KINDS


@pytest.mark.slow
def test_sim_refuses_a_hil_fault_in_one_error_line_before_building_anything():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "controller.cli", "sim", "--fault", "silent:lf_knee@2", "--json"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "silent is a hil fault" in proc.stderr and "astroclimb hil" in proc.stderr
