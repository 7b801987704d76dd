"""`astroclimb bench bus --hil`: the achievable Dynamixel cycle rate through a pty with wire timing.

The per-cycle exchange of the HardwareBackend (:class:`drivers.dynamixel.bus.CycleIO`: one Sync Write
of 4-byte goals, one Sync Read of a state block) against an emulated chain of ideal servos on a
:class:`hil.pty.PtyPair`, whose line takes 10 bits per byte at the baud rate plus each servo's
return delay. The wire budget is the same bytes' wire time alone: what no host can beat.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

from drivers.dynamixel.bus import STATUS_OVERHEAD, CycleIO, DynamixelBus
from drivers.errors import DriverError
from hil.dynamixel_chain import DynamixelChain, EmulatedServo
from hil.pty import DeviceLoop, wire_s
from hil.rig import DxlLine


def wire_budget_s(n_servos: int, write_size: int, read_size: int, baud_bps: int) -> float:
    """Wire time of one cycle: the Sync Write, the Sync Read request and every status reply."""
    write = 14 + n_servos * (1 + write_size)  # header 7 + INST + addr 2 + len 2 + CRC 2, then ID + data each
    request = 14 + n_servos  # header 7 + INST + addr 2 + len 2 + CRC 2, then the IDs
    replies = n_servos * (STATUS_OVERHEAD + read_size)
    return wire_s(write + request + replies, baud_bps)


def bench_pty_bus(bauds: Sequence[int], ids: Sequence[int], cycles: int, *, return_delay_s: float = 0.0,
                  write_address: int = 116, write_size: int = 4, read_address: int = 126,
                  read_size: int = 10) -> dict[str, Any]:
    """Cycle rate of ``len(ids)`` servos per baud rate through the wire-timed pty emulator."""
    out: dict[str, Any] = {}
    delay_raw = int(round(return_delay_s / 2e-6))
    for baud in bauds:
        chain = DynamixelChain([EmulatedServo(i, return_delay_raw=delay_raw) for i in ids])
        chain.keep_log = False
        for s in chain.servos.values():
            s.table[64] = 1  # torque on: the ideal servos follow their goals
        line = DxlLine(f"bench {baud}", chain, baud)
        loop = DeviceLoop([line]).start()
        bus = DynamixelBus(line.path, baud, retries=0, return_delay_s=return_delay_s, margin_s=0.02).open()
        try:
            io = CycleIO(bus, list(ids), write_address=write_address, write_size=write_size,
                         read_address=read_address, read_size=read_size)
            goals = [2048] * len(ids)
            short = 0

            def cycle(k: int) -> None:
                nonlocal short
                for i in range(len(goals)):
                    goals[i] = 2048 + (k & 63)
                io.write(goals)
                if io.read() != len(ids):
                    short += 1

            for k in range(min(50, cycles)):
                cycle(k)
            short = 0
            per = []
            t0 = time.perf_counter()
            for k in range(cycles):
                t1 = time.perf_counter()
                cycle(k)
                per.append(time.perf_counter() - t1)
            wall = (time.perf_counter() - t0) / cycles
            per.sort()
        finally:
            bus.close()
            loop.stop()
            line.close()
        if short == cycles:
            raise DriverError(f"bench bus on {line.path}", f"{short} of {cycles} sync reads came back short")
        budget = wire_budget_s(len(ids), write_size, read_size, baud)
        out[str(baud)] = {"baud_bps": baud, "cycle_rate_hz": 1.0 / wall, "wall_per_cycle_s": wall,
                          "wire_budget_s": budget, "wire_budget_hz": 1.0 / budget,
                          "wire_fraction": budget / wall, "short_reads": short,
                          "cycles": cycles,
                          "cycle_p50_s": per[len(per) // 2], "cycle_p99_s": per[int(len(per) * 0.99)]}
    return out
