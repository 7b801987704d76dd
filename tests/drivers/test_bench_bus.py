"""`astroclimb bench bus` as a benchmark: the bus's timing flags, late replies and timeouts counted as
figures, every run finished, the ROBOTIS SDK's cycle beside ours. No assertion on a time."""

from __future__ import annotations

import json
import os
import time

import pytest

from controller.cli import main
from drivers.dynamixel.bus import STATUS_OVERHEAD, DynamixelBus
from hil.bench import MeasuredCycle, ideal_chain
from hil.dynamixel_chain import ChainPort, DynamixelChain, EmulatedServo, register_chain, unregister_chain
from hil.robotis_sdk import sdk_available
from tests.emanual import (READ_STATUS_EXAMPLE, STATUS_PACKET_OVERHEAD_BYTES, crc16, sync_read_bytes,
                           sync_write_bytes)

IDS = list(range(1, 17))
SYNC_READ = 0x82
STATE_BYTES = 10  # the cycle's Sync Read block: Present Current 2 + Velocity 4 + Position 4 (126-135)
needs_sdk = pytest.mark.skipif(not sdk_available(), reason="the ROBOTIS dynamixel-sdk (in the test extra) is not "
                                                           "installed: pip install -e '.[test]'")


def _bench(capsys, *argv: str) -> dict:
    assert main(["bench", "bus", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_the_bus_timing_flags_are_the_configs_keys_and_reach_the_bus(capsys):
    r = _bench(capsys, "--cycles", "20", "--no-sdk", "--retries", "1", "--latency-s", "0.004",
               "--return-delay-s", "0.0001", "--margin-s", "0.003")
    assert r["bus"] == {"retries": 1, "latency_s": 0.004, "return_delay_s": 0.0001, "margin_s": 0.003,
                        "late_window_s": 0.02}
    assert r["timeouts"] == r["late_replies"] == r["retries"] == r["short_reads"] == 0
    assert r["sdk"] is None and r["cpu_ratio_vs_sdk"] is None


def test_the_defaults_are_the_configs():
    from controller.cli import build_parser
    from drivers.setup import BusSetup, HardwareSetup

    args = build_parser().parse_args(["bench", "bus"])
    assert (args.retries, args.latency_s, args.return_delay_s, args.margin_s) == (
        HardwareSetup.retries, BusSetup.latency_s, BusSetup.return_delay_s, BusSetup.margin_s)


@pytest.mark.parametrize("flag,value", [("--retries", "-1"), ("--latency-s", "0.5"), ("--return-delay-s", "x"),
                                        ("--margin-s", "-0.001")])
def test_a_bad_flag_is_refused_by_the_parser(capsys, flag, value):
    with pytest.raises(SystemExit) as e:
        main(["bench", "bus", flag, value])
    assert e.value.code == 2 and flag in capsys.readouterr().err


class LatePort(ChainPort):
    """The chain's answers to every ``every``-th Sync Read held back ``hold_s`` (a loaded emulator or a
    USB stack delivering late): they arrive after the bus has given up on them."""

    def __init__(self, chain: DynamixelChain, every: int, hold_s: float) -> None:
        super().__init__(chain)
        self.every, self.hold_s = every, hold_s
        self.reads = 0
        self.held: list[tuple[float, bytes]] = []

    def write(self, data) -> int:
        data = bytes(data)
        if len(data) > 7 and data[7] == SYNC_READ:
            self.reads += 1
            if self.reads % self.every == 0:
                self.held.append((time.monotonic() + self.hold_s, self.chain.process(data)))
                return len(data)
        return super().write(data)

    def _release(self) -> None:
        now = time.monotonic()
        while self.held and self.held[0][0] <= now:
            self._rx += self.held.pop(0)[1]

    def read(self, size: int = 1) -> bytes:
        self._release()
        return super().read(size)

    @property
    def in_waiting(self) -> int:
        self._release()
        return len(self._rx)

    def reset_input_buffer(self) -> None:
        self._release()
        super().reset_input_buffer()


def test_late_replies_are_counted_and_kept_out_of_the_next_cycle():
    port = LatePort(ideal_chain(IDS), every=4, hold_s=0.03)
    bus = DynamixelBus(port, 4_000_000, retries=0, latency_s=0.0, return_delay_s=0.0, margin_s=0.001)
    cyc = MeasuredCycle(bus, IDS, late_window_s=0.08)  # the late answers come 30 ms on, the read gives up at ~2 ms
    for _ in range(13):
        cyc()
    f = cyc.figures()
    assert f["timeouts"] == 3 and f["short_reads"] == 3 and f["missing_replies"] == 3 * 16
    assert f["late_replies"] == 3 * 16 and f["retries"] == 0 and f["late_wait_s"] > 0
    assert not port.held and not port._rx  # nothing late was left for the next cycle to take as its own
    assert all(cyc.io.fresh)  # the last cycle's read was whole


def test_a_retry_that_is_answered_late_counts_a_timeout_a_retry_and_the_late_replies():
    port = LatePort(ideal_chain(IDS), every=2, hold_s=0.03)  # every other request: the first try, then ok
    bus = DynamixelBus(port, 4_000_000, retries=1, latency_s=0.0, return_delay_s=0.0, margin_s=0.001)
    cyc = MeasuredCycle(bus, IDS, late_window_s=0.08)
    cyc.reset()
    cyc()  # request 1 answered; cycle 2: request 2 late, its retry (request 3) answered
    cyc()
    f = cyc.figures()
    assert f["timeouts"] == 1 and f["retries"] == 1 and f["short_reads"] == 0 and f["late_replies"] == 16


def test_a_silent_servo_is_figures_not_an_abort():
    chain = DynamixelChain([EmulatedServo(i) for i in IDS if i != 7])
    bus = DynamixelBus(ChainPort(chain), 4_000_000, retries=2, latency_s=0.0, return_delay_s=0.0, margin_s=0.0005)
    cyc = MeasuredCycle(bus, IDS, late_window_s=0.0)
    for _ in range(5):
        cyc()
    f = cyc.figures()
    assert f["short_reads"] == 5 and f["missing_replies"] == 5 and f["retries"] == 10 and f["timeouts"] == 15
    assert f["late_replies"] == 0 and sum(cyc.io.fresh) == 15


@needs_sdk
def test_the_cli_finishes_with_servos_missing_and_counts_the_sdks_failed_reads(capsys):
    url = register_chain("bench-missing", DynamixelChain([EmulatedServo(i) for i in IDS if i != 7]))
    try:
        r = _bench(capsys, "--port", url, "--cycles", "4", "--retries", "1", "--latency-s", "0", "--margin-s",
                   "0.0005", "--late-window-s", "0")
    finally:
        unregister_chain("bench-missing")
    assert r["short_reads"] == 4 and r["missing_replies"] == 4 and r["retries"] == 4 and r["timeouts"] == 8
    # the SDK's reads with id 7 silent fail each cycle too: counted by their result text, not raised
    assert r["sdk"]["failed_reads"] == 4 and sum(r["sdk"]["failures"].values()) == 4


@pytest.mark.slow  # a child process serving a wire-timed pty
@needs_sdk
def test_emulate_runs_both_clients_on_one_pty_served_by_a_child_process(capsys):
    """Ours and the SDK's cycles reach one child emulator on one pty, every byte of them: each client runs
    20 warm-up cycles (min(50, --cycles), hil.bench.time_cycles) and 20 timed ones, a cycle being a Sync
    Write of 16 4-byte goals and a Sync Read of 16 servos' 10-byte block. By the e-Manual's packet layout
    that is at least 2 x 40 x (94 + 30) bytes in and 2 x 40 x 16 status packets of 11 + 10 bytes out (a
    retry asks again and adds to both). How many replies came late is a figure of the host's load, not
    judged; the retry rules they follow are."""
    cycles, retries = 20, 2
    r = _bench(capsys, "--emulate", "--baud", "1000000", "--cycles", str(cycles), "--retries", str(retries))
    e = r["emulator"]
    assert r["port"].startswith("/dev/pts/") and e["port"] == r["port"]
    assert e["pid"] > 0 and e["pid"] != os.getpid() and e["error"] is None
    with pytest.raises(ProcessLookupError):  # the child was ended and reaped once the run finished
        os.kill(e["pid"], 0)
    both_clients_cycles = 2 * (cycles + cycles)
    status_bytes = STATUS_PACKET_OVERHEAD_BYTES + STATE_BYTES
    assert e["rx_bytes"] >= both_clients_cycles * (sync_write_bytes(len(IDS), 4) + sync_read_bytes(len(IDS)))
    assert e["tx_bytes"] >= both_clients_cycles * len(IDS) * status_bytes
    assert e["tx_bytes"] % status_bytes == 0  # whole status packets only
    assert e["replies"] >= both_clients_cycles  # every Sync Read request was answered
    assert r["cycles"] == cycles and r["bus"]["retries"] == retries
    # our figures follow the bus's retry budget: at most `retries` re-asks a cycle, only for missing servos
    assert 0 <= r["retries"] <= retries * cycles and r["retries"] <= r["timeouts"]
    assert 0 <= r["short_reads"] <= cycles
    assert r["short_reads"] <= r["missing_replies"] <= len(IDS) * r["short_reads"]
    sdk = r["sdk"]
    assert 0 <= sdk["failed_reads"] <= cycles and sum(sdk["failures"].values()) == sdk["failed_reads"]
    assert r["cpu_ratio_of"] == "cpu_per_cycle_s"
    assert r["cpu_ratio_vs_sdk"] == pytest.approx(r["cpu_per_cycle_s"] / sdk["cpu_per_cycle_s"])


@needs_sdk
def test_in_memory_the_ratio_compares_the_drivers_without_the_emulated_servos(capsys):
    r = _bench(capsys, "--cycles", "20")
    assert r["cpu_ratio_of"] == "driver_cpu_per_cycle_s"
    assert r["cpu_ratio_vs_sdk"] == pytest.approx(r["driver_cpu_per_cycle_s"] / r["sdk"]["driver_cpu_per_cycle_s"])
    assert r["driver_cpu_per_cycle_s"] == pytest.approx(r["cpu_per_cycle_s"] - r["device_cpu_per_cycle_s"])


def test_a_reply_is_counted_at_the_status_packets_size_in_the_e_manual():
    """A status packet is header 3 + reserved 1 + ID 1 + length 2 + instruction 1 + error 1 + CRC 2 = 11
    bytes around its data (the e-Manual's Read example: 4 bytes of data, 15 in all); the cycle's reply
    for its 10-byte block is 21 bytes, and the bus waits for that many per servo."""
    assert STATUS_PACKET_OVERHEAD_BYTES == 11 and len(READ_STATUS_EXAMPLE) == 11 + 4
    assert STATUS_OVERHEAD == STATUS_PACKET_OVERHEAD_BYTES
    assert MeasuredCycle(DynamixelBus(ChainPort(ideal_chain(IDS))), IDS).reply_bytes == 11 + STATE_BYTES
    # and the emulated servo's answer to that Sync Read is that size, servo by servo
    chain = ideal_chain([1])
    request = bytes.fromhex("FF FF FD 00 FE 08 00 82 7E 00 0A 00 01")  # Sync Read 126+10 from id 1, then CRC
    reply = chain.process(request + crc16(request).to_bytes(2, "little"))
    assert len(reply) == 11 + STATE_BYTES and reply[:4] == bytes.fromhex("FF FF FD 00") and reply[7] == 0x55

