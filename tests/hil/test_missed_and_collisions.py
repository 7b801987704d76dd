"""A servo that misses the first request of each read (`missed:SERVO@T[:D]`), and the line that counts
collisions: a host packet that arrives while a servo is still answering on the half-duplex bus."""

from __future__ import annotations

import pytest

from controller.cli.hil_cmd import hil_walk
from drivers.dynamixel import protocol as p
from hil.dynamixel_chain import DynamixelChain
from hil.pty import wire_s
from hil.rig import DxlLine
from tests.hil.conftest import walk_args

pytestmark = pytest.mark.slow  # walks through the emulators


def test_a_packet_sent_while_a_servo_answers_is_a_collision():
    line = DxlLine("bus", DynamixelChain.of([1]), 1_000_000)
    try:
        ping = p.ping(1)
        line.feed(ping, 0.0)  # the servo answers after the ping, on the line's schedule
        answer_ends = line.outbox[-1][0]
        line.feed(ping, answer_ends - wire_s(2, 1_000_000))  # talks over the last bytes of the answer
        assert line.collisions == 1
        line.feed(ping, line.outbox[-1][0] + 1e-6)  # waits for the answer: no collision
        assert line.collisions == 1
    finally:
        line.close()


def test_a_servo_that_misses_each_first_request_is_retried_without_a_collision(tmp_path):
    """At 1 Mbaud the answers take long enough on the wire that a retry sent without waiting for them
    lands on top of them (it did before the retries waited for their own replies)."""
    from controller.config import load_config
    from tests.hil.conftest import DXL, calm

    slow = tmp_path / "slow_bus.toml"
    slow.write_text(f'extends = "{DXL}"\n[loop]\nrate_hz = 100.0\n[hardware.buses.main]\nbaud_bps = 1000000\n')
    cfg = calm(load_config(slow))
    s = hil_walk(cfg, walk_args(faults=("missed:lf_knee@0.3:0.4",)), max_s=1.0)
    h = s["hil"]
    assert h["collisions"] == 0
    cycles_missed = round(0.4 * cfg.loop.rate_hz)
    assert abs(h["retries"] - cycles_missed) <= 2  # one retry a cycle while the fault lasts, each answered
    assert not any(f["fatal"] for f in h["device_faults_seen"])
    assert s["final_phase"] not in ("fault", "hold")
