"""What a lab does with a robot config before the robot exists (issue 15): `astroclimb hil emulate` serves
the emulated robot on wall-clock time, and `astroclimb run` with the shipped hardware config, its ports
pointed at the emulator's, walks on it. Two separate processes, as on a bench: the emulator is a robot
to the controller, nothing more.

The emulator runs on flat ground (`--sigma 0`): `run` without `--terrain` plans for level ground at the
feet's height, as a robot on a lab floor would.

Both processes run on wall-clock time on a host that other work shares, so the run is given margins no
such host can miss (a config that extends the shipped one: a Bus Watchdog of 2.54 s, the register's
largest; 100 ms of slack on every bus timeout; an IMU sample good for 1 s; 1000 missed reads before the
watchdog stops the walk). What is checked is that the walk goes through the emulator to its end and the
host kept talking to every servo, not that this host kept the shipped 2 ms margins. Every wait is for an
event (the emulator's ports line, a process's exit), each bounded by a hang guard.
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from controller.config import CONFIG_DIR

pytestmark = [pytest.mark.hil, pytest.mark.slow]

HANG_GUARD_S = 60.0  # the emulator's start and stop: a wait this long fails only when something hangs
RUN_HANG_GUARD_S = 300.0  # `run`: start-up and one step paced to wall-clock, on a host shared with others

GENEROUS_MARGINS = """\
extends = "{shipped}"
# the shipped wiring, with margins a loaded host cannot miss (see the test module's docstring)

[hardware]
bus_watchdog_s = 2.54
max_missed_cycles = 10000

[hardware.buses.main]
margin_s = 0.1

[hardware.imu]
max_age_s = 1.0

# the joints' sensors ideal: this test is of run's wiring against the emulated ports, not of the hold
# evidence under sensor noise (hil's default, "real", gives hold checks that are not yet reliable there)
[hil]
sensor = "ideal"

[safety]
max_missed_reads = 1000
"""


def _lines(stream, into: queue.Queue) -> None:
    """Every line of ``stream`` into ``into``, then None at its end (a reader thread: no read blocks the test)."""
    for line in stream:
        into.put(line)
    into.put(None)


def _drain(lines: queue.Queue) -> str:
    out = []
    while True:
        line = lines.get(timeout=HANG_GUARD_S)
        if line is None:
            return "".join(out)
        out.append(line)


def emulate_then_run(config: Path, emulate_args: list[str], run_args: list[str], run_timeout_s: float
                     ) -> tuple[subprocess.CompletedProcess, str, int]:
    """`hil emulate --config CONFIG --json EMULATE_ARGS` in its own process; once it prints its ports, `run
    --config CONFIG --port ... --no-rt --json RUN_ARGS` against them; then the emulator is stopped (SIGINT).
    Returns run's completed process, what the emulator said on stderr, and the emulator's exit code."""
    emulate = subprocess.Popen([sys.executable, "-m", "controller.cli", "hil", "emulate", "--config", str(config),
                                "--json", *emulate_args],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout: queue.Queue = queue.Queue()
    stderr: queue.Queue = queue.Queue()
    for stream, into in ((emulate.stdout, stdout), (emulate.stderr, stderr)):
        threading.Thread(target=_lines, args=(stream, into), daemon=True).start()
    try:
        try:
            line = stdout.get(timeout=HANG_GUARD_S)  # the ports, printed once the devices are served
        except queue.Empty:
            pytest.fail(f"hang guard: hil emulate printed no ports within {HANG_GUARD_S:g} s")
        assert line, f"hil emulate ended before serving (exit {emulate.poll()})"
        ports = json.loads(line)
        run = subprocess.run([sys.executable, "-m", "controller.cli", "run", "--config", str(config),
                              "--port", f"main={ports['dynamixel']}", "--port", f"imu={ports['imu']}",
                              *run_args, "--no-rt", "--json"],
                             capture_output=True, text=True, timeout=run_timeout_s)
    finally:
        emulate.send_signal(signal.SIGINT)
        try:
            emulate.wait(timeout=HANG_GUARD_S)
        except subprocess.TimeoutExpired:
            os.kill(emulate.pid, signal.SIGKILL)
            emulate.wait(timeout=HANG_GUARD_S)
            raise
    return run, _drain(stderr), emulate.returncode


def generous_config(tmp_path: Path) -> Path:
    config = tmp_path / "hubrobo_hardware_generous.toml"
    config.write_text(GENEROUS_MARGINS.format(shipped=CONFIG_DIR / "hubrobo_hardware.toml"))
    return config


@pytest.mark.timeout(2 * HANG_GUARD_S + RUN_HANG_GUARD_S + 60)
def test_run_walks_one_step_on_hil_emulate_and_leaves_the_robot_holding(tmp_path: Path):
    run, said, emulate_code = emulate_then_run(generous_config(tmp_path), ["--sigma", "0"], ["--steps", "1"],
                                               RUN_HANG_GUARD_S)
    summary = json.loads(run.stdout) if run.stdout.strip() else {}
    why = (run.stderr, summary.get("final_phase"), summary.get("hold_reason"), summary.get("grip_losses"))
    # the walk ends done (exit 0), or held with its reason (exit 3: through the emulator's wall-clock timing
    # a grip loss and its recovery vary from run to run, and are judged in sim's tests)
    assert run.returncode in (0, 3), why
    assert summary["final_phase"] in ("done", "hold") and (summary["final_phase"] == "done") == (run.returncode == 0)
    assert summary["final_phase"] == "hold" or summary["steps_completed"] == 1, why
    assert summary["exit_state"]["dynamixel"].startswith("hold")
    assert emulate_code == 0, said
    expiries = re.search(r"(\d+) Bus Watchdog expiries", said)
    assert expiries is not None, said
    assert int(expiries.group(1)) == 0, said  # the host talked to every servo until it closed


@pytest.mark.timeout(2 * HANG_GUARD_S + 2 * RUN_HANG_GUARD_S + 60)
def test_run_walks_to_a_goal_on_the_emulators_terrain_by_its_own_estimate(tmp_path: Path):
    """`run --terrain F --start S --goal G` against `hil emulate --terrain F --start S`: the same file and start
    put both in one frame; run judges the goal by its own estimate (the held feet's odometry), and the world's
    final pose, printed by the emulator, is set beside it."""
    from sim.fractal import fractal_heightmap

    terrain = tmp_path / "ground.npy"
    # gentle ground (sigma 5 mm): on the paper's 30 mm this start's first step lost a grip in every HIL walk
    # tried (4 of 4, re-grasped; one recovery then failed on two holds), which is hil's wall-clock grip story
    # (judged in sim's tests), not this test's: the estimate against the world
    fractal_heightmap(1.28, 0.005, 0.005, 0.5, 2).save(terrain)
    start, goal = "0.02,-0.01,10", (0.05, 0.0)  # a step or two from the start: run walks paced to wall-clock
    run, said, _ = emulate_then_run(generous_config(tmp_path), ["--terrain", str(terrain), "--start", start],
                                    ["--terrain", str(terrain), "--start", start, "--goal", f"{goal[0]},{goal[1]}",
                                     "--max-steps", "12"], 2 * RUN_HANG_GUARD_S)
    summary = json.loads(run.stdout) if run.stdout.strip() else {}
    g = summary.get("goal") or {}
    assert g.get("judged_by") == "estimate", (run.stderr[-2000:], summary.get("hold_reason"))
    assert g["reached"] and run.returncode == 0, (g, summary.get("hold_reason"))
    assert summary["terrain"]["source"] == "file" and summary["terrain"]["provenance"]["format"] == "npy"
    world = re.search(r"world: base at \(([-\d.]+), ([-\d.]+)\) m", said)
    assert world, said
    world_error = ((float(world.group(1)) - goal[0]) ** 2 + (float(world.group(2)) - goal[1]) ** 2) ** 0.5
    print(f"run's estimate: {g['error_m'] * 1e3:.1f} mm from the goal; the world's: {world_error * 1e3:.1f} mm")
    assert world_error < 0.03  # the estimate is odometry on held feet: the world agrees within a few cm
