"""`astroclimb scan` and `astroclimb bench bus` against the in-memory chain."""

from __future__ import annotations

import json

import pytest

from controller.cli import main
from hil.dynamixel_chain import DynamixelChain, EmulatedServo, register_chain
from drivers.dynamixel.models import XL430_W250
from hil.robotis_sdk import sdk_available


def test_scan_json(capsys):
    url = register_chain("cli-scan", DynamixelChain([EmulatedServo(3), EmulatedServo(7, XL430_W250, position_ticks=3072)]))
    assert main(["scan", "--port", url, "--ids", "1-10", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["id"], r["model"], r["model_number"]) for r in rows] == [(3, "XM430-W350", 1020), (7, "XL430-W250", 1060)]
    assert abs(rows[1]["position_rad"] - 3072 * 2 * 3.141592653589793 / 4096) < 1e-9 and rows[0]["firmware"] == 46


def test_scan_wrong_port_is_one_error_line(capsys):
    assert main(["scan", "--port", "/dev/ttyNOPE3", "--ids", "1"]) == 2
    assert "port /dev/ttyNOPE3" in capsys.readouterr().err


@pytest.mark.skipif(not sdk_available(), reason="the ROBOTIS dynamixel-sdk (in the test extra) is not installed: "
                                                "pip install -e '.[test]'")
def test_bench_bus_json_times_both_clients_on_the_in_memory_chain(capsys):
    """The in-memory chain answers inside the client's write: no wire, no missed reply, so every read of
    both clients is whole and the figures are CPU time only."""
    assert main(["bench", "bus", "--cycles", "50", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["port"] == "in-memory chain" and r["ids"] == list(range(1, 17)) and r["cycles"] == 50
    assert r["cycle_rate_hz"] > 0 and r["cpu_per_cycle_s"] > 0
    assert (r["timeouts"], r["retries"], r["short_reads"], r["missing_replies"], r["late_replies"]) == (0, 0, 0, 0, 0)
    sdk = r["sdk"]
    assert sdk["cpu_per_cycle_s"] > 0 and sdk["failed_reads"] == 0 and sdk["failures"] == {}
    assert r["sdk_cpu_per_cycle_s"] == sdk["cpu_per_cycle_s"]
