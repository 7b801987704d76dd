"""`astroclimb bench bus`: one Dynamixel bus cycle, ours beside the ROBOTIS SDK's, in the same run.

A cycle is a Sync Write of goal positions (address 116, 4 bytes) and a Sync Read of present current,
velocity and position (addresses 126-135) for 12 joint servos + 4 grippers. By default against the
in-memory device chain (``hil.dynamixel_chain``: no wire time, so the figures are CPU cost); with
``--port URL`` against a real bus or any emulator. ``cpu_per_cycle_s`` is process CPU time per cycle
(for the in-memory chain it includes the emulated servos' own work, reported as
``device_cpu_per_cycle_s``).
"""

from __future__ import annotations

import argparse
import time
from typing import Any, Callable

from controller.cli.common import add_json_arg, emit
from controller.cli.scan_cmd import _ids

GOAL, GOAL_SIZE, STATE, STATE_SIZE = 116, 4, 126, 10


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bus", help="time one Dynamixel bus cycle (sync write + sync read), ours and the SDK's")
    p.add_argument("--port", default=None, help="pyserial URL or device path (default: the in-memory chain)")
    p.add_argument("--baud", type=int, default=4_000_000, help="baud rate (default 4000000)")
    p.add_argument("--ids", type=_ids, default=list(range(1, 17)), help="servo IDs (default 1-16)")
    p.add_argument("--cycles", type=int, default=2000, help="timed cycles per client (default 2000)")
    p.add_argument("--no-sdk", action="store_true", help="skip the ROBOTIS dynamixel-sdk comparison")
    p.add_argument("--hil", action="store_true",
                   help="through the wire-timed pty emulator at 1 and 4 Mbps, return delay 0 (cycle_rate_hz per baud)")
    add_json_arg(p)
    p.set_defaults(func=run)


class _Meter:
    """Wraps a port's write to add up the CPU time the in-memory servos spend answering."""

    def __init__(self, port: Any) -> None:
        self.port, self.cpu_s = port, 0.0
        inner = port.write

        def write(data: Any) -> int:
            t0 = time.process_time()
            n = inner(data)
            self.cpu_s += time.process_time() - t0
            return n

        port.write = write


def _time(cycle: Callable[[], None], n: int, meter: _Meter | None) -> dict[str, float]:
    for _ in range(min(50, n)):
        cycle()
    if meter:
        meter.cpu_s = 0.0
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        cycle()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    out = {"cycle_rate_hz": n / wall, "wall_per_cycle_s": wall / n, "cpu_per_cycle_s": cpu / n}
    if meter:
        out["device_cpu_per_cycle_s"] = meter.cpu_s / n
        out["driver_cpu_per_cycle_s"] = (cpu - meter.cpu_s) / n
    return out


def run(args: argparse.Namespace) -> int:
    from drivers.dynamixel.bus import CycleIO, DynamixelBus, open_port
    from drivers.errors import DriverError

    ids = list(args.ids)
    if args.hil:
        return _run_hil(args, ids)

    def make_port() -> tuple[Any, _Meter | None, str]:
        if args.port is None:
            from hil.dynamixel_chain import ChainPort, DynamixelChain

            chain = DynamixelChain.of(ids)
            chain.keep_log = False
            for s in chain.servos.values():
                s.table[64] = 1  # torque on: the ideal servos follow their goals
            port = ChainPort(chain, "dxlchain://bench", args.baud)
            return port, _Meter(port), "in-memory chain"
        return open_port(args.port, args.baud), None, args.port

    port, meter, where = make_port()
    bus = DynamixelBus(port, args.baud, retries=0, return_delay_s=0.0)
    io = CycleIO(bus, ids, write_address=GOAL, write_size=GOAL_SIZE, read_address=STATE, read_size=STATE_SIZE)
    goals = [2048] * len(ids)
    k = [0]

    def ours() -> None:
        k[0] += 1
        for i in range(len(goals)):
            goals[i] = 2048 + (k[0] & 63)
        io.write(goals)
        if io.read() != len(ids):
            raise DriverError(f"bus {where}", f"only {sum(io.fresh)} of {len(ids)} servos answered the sync read")

    result: dict[str, Any] = {"port": where, "baud_bps": args.baud, "ids": ids, "cycles": args.cycles,
                              "write": f"sync write {GOAL}+{GOAL_SIZE}", "read": f"sync read {STATE}-{STATE + STATE_SIZE - 1}"}
    result.update(_time(ours, args.cycles, meter))
    bus.close()
    if args.port is not None:
        port.close()

    sdk: dict[str, Any] | None = None
    from hil.robotis_sdk import sdk_available, sdk_port

    if not args.no_sdk and sdk_available():
        import dynamixel_sdk

        port, meter, _ = make_port()
        if hasattr(port, "timeout"):
            port.timeout = 0  # as the SDK opens its ports: it polls
        ph = sdk_port(port, args.baud)
        pk = dynamixel_sdk.PacketHandler(2.0)
        gw = dynamixel_sdk.GroupSyncWrite(ph, pk, GOAL, GOAL_SIZE)
        gr = dynamixel_sdk.GroupSyncRead(ph, pk, STATE, STATE_SIZE)
        for i in ids:
            gr.addParam(i)

        def theirs() -> None:
            k[0] += 1
            gw.clearParam()
            v = 2048 + (k[0] & 63)
            for i in ids:
                gw.addParam(i, [v & 0xFF, v >> 8 & 0xFF, 0, 0])
            gw.txPacket()
            rc = gr.txRxPacket()
            if rc != dynamixel_sdk.COMM_SUCCESS:
                raise DriverError(f"bus {where}", f"dynamixel-sdk sync read failed: {pk.getTxRxResult(rc)}")
            for i in ids:
                gr.getData(i, 126, 2), gr.getData(i, 128, 4), gr.getData(i, 132, 4)

        sdk = _time(theirs, args.cycles, meter)
        sdk["version"] = _sdk_version()
        if args.port is not None:
            port.close()
    result["sdk"] = sdk
    result["sdk_cpu_per_cycle_s"] = sdk["cpu_per_cycle_s"] if sdk else None

    def human(r: dict[str, Any]) -> str:
        lines = [f"bus cycle on {r['port']} at {r['baud_bps']} baud, {len(r['ids'])} servos: "
                 f"{r['write']} + {r['read']}, {r['cycles']} cycles"]
        lines.append(f"{'client':<22}{'rate':>12}{'CPU/cycle':>14}{'of which servos':>18}")

        def row(name: str, f: dict[str, Any]) -> str:
            dev = f.get("device_cpu_per_cycle_s")
            return (f"{name:<22}{f['cycle_rate_hz']:>9.0f} Hz{f['cpu_per_cycle_s'] * 1e6:>11.1f} us"
                    f"{(f'{dev * 1e6:.1f} us' if dev is not None else '-'):>18}")

        lines.append(row("astroclimb drivers", r))
        if r["sdk"]:
            lines.append(row(f"dynamixel-sdk {r['sdk']['version']}", r["sdk"]))
        else:
            lines.append("dynamixel-sdk          not installed (pip install dynamixel-sdk) or --no-sdk")
        return "\n".join(lines)

    emit(result, args.json, human)
    return 0


def _sdk_version() -> str:
    try:
        from importlib.metadata import version

        return version("dynamixel-sdk")
    except Exception:  # noqa: BLE001 (metadata missing is not an error here)
        return "?"


def _run_hil(args: argparse.Namespace, ids: list[int]) -> int:
    """The cycle through hil's pty emulator with wire timing, per baud, beside the wire budget."""
    from hil.bench import bench_pty_bus

    bauds = [1_000_000, 4_000_000]
    per = bench_pty_bus(bauds, ids, args.cycles, write_address=GOAL, write_size=GOAL_SIZE, read_address=STATE,
                        read_size=STATE_SIZE)
    result = {"port": "hil pty emulator (wire-timed, return delay 0)", "ids": ids, "cycles": args.cycles,
              "write": f"sync write {GOAL}+{GOAL_SIZE}", "read": f"sync read {STATE}-{STATE + STATE_SIZE - 1}",
              "bauds": per, "cycle_rate_hz": {b: f["cycle_rate_hz"] for b, f in per.items()}}

    def human(r: dict[str, Any]) -> str:
        lines = [f"bus cycle through the pty emulator, {len(r['ids'])} servos: {r['write']} + {r['read']}, "
                 f"{r['cycles']} cycles"]
        lines.append(f"{'baud':>10}{'rate':>12}{'p50 cycle':>12}{'wire budget':>14}{'budget rate':>14}")
        for f in r["bauds"].values():
            lines.append(f"{f['baud_bps']:>10}{f['cycle_rate_hz']:>9.0f} Hz{f['cycle_p50_s'] * 1e3:>9.2f} ms"
                         f"{f['wire_budget_s'] * 1e3:>11.2f} ms{f['wire_budget_hz']:>11.0f} Hz")
        return "\n".join(lines)

    emit(result, args.json, human)
    return 0
