"""`astroclimb bench bus`: one Dynamixel bus cycle, ours beside the ROBOTIS SDK's, in the same run.

A cycle is a Sync Write of goal positions (address 116, 4 bytes) and a Sync Read of present current,
velocity and position (addresses 126-135) for 12 joint servos + 4 grippers. Where it runs:

- by default against the in-memory device chain (``hil.dynamixel_chain``: no wire time, so the figures
  are CPU cost; they include the emulated servos' own work, reported as ``device_cpu_per_cycle_s``);
- ``--port URL``: a real bus or any emulator on a port; both clients on the same port, one after the other;
- ``--emulate``: a wire-timed emulator of ideal servos on a pty, in a child process (:mod:`hil.bench`),
  so the CPU figures are each client's own; both clients on the same pty;
- ``--hil``: the wire-timed pty emulator in this process at 1 and 4 Mbps, rates beside the wire budget.

Our client uses the bus timing a config's bus would (``--retries``, ``--latency-s``, ``--return-delay-s``,
``--margin-s``; the ``[hardware]`` keys of the same names, same defaults). It is a benchmark: replies
that come late are figures in the result (``timeouts``, ``late_replies``, ``retries``, ``short_reads``,
``missing_replies``, see :class:`hil.bench.MeasuredCycle`), and so are the SDK's failed reads; every run
finishes. ``cpu_ratio_vs_sdk`` is our CPU per cycle over the SDK's (target: at most 0.2).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from controller.cli.common import add_json_arg, emit
from drivers.dynamixel.ids import parse_ids

GOAL, GOAL_SIZE, STATE, STATE_SIZE = 116, 4, 126, 10
CPU_RATIO_TARGET = 0.2


def _nonneg(kind: type, hi: float) -> Any:
    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not 0 <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected 0..{hi}, got {text}")
        return v

    return parse


def register(sub: argparse._SubParsersAction) -> None:
    from drivers.setup import BusSetup, HardwareSetup

    p = sub.add_parser("bus", help="time one Dynamixel bus cycle (sync write + sync read), ours and the SDK's")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--port", default=None, help="pyserial URL or device path (default: the in-memory chain)")
    where.add_argument("--emulate", action="store_true",
                       help="against a wire-timed emulator of ideal servos on a pty, in a child process")
    where.add_argument("--hil", action="store_true",
                       help="through the wire-timed pty emulator in this process at 1 and 4 Mbps (cycle_rate_hz per baud)")
    p.add_argument("--baud", type=int, default=4_000_000, help="baud rate (default 4000000)")
    p.add_argument("--ids", type=parse_ids, default=list(range(1, 17)), help="servo IDs (default 1-16)")
    p.add_argument("--cycles", type=int, default=2000, help="timed cycles per client (default 2000)")
    p.add_argument("--retries", type=_nonneg(int, 10), default=HardwareSetup.retries,
                   help=f"Sync Read retries for missing servos, as [hardware] retries (default {HardwareSetup.retries})")
    p.add_argument("--latency-s", type=_nonneg(float, 0.05), default=BusSetup.latency_s,
                   help=f"the USB adapter's latency timer, as a bus's latency_s (default {BusSetup.latency_s})")
    p.add_argument("--return-delay-s", type=_nonneg(float, 0.000508), default=BusSetup.return_delay_s,
                   help="the servos' Return Delay Time, as a bus's return_delay_s (default "
                        f"{BusSetup.return_delay_s}; --emulate's servos answer after it)")
    p.add_argument("--margin-s", type=_nonneg(float, 0.1), default=BusSetup.margin_s,
                   help=f"slack added to every reply timeout, as a bus's margin_s (default {BusSetup.margin_s})")
    p.add_argument("--late-window-s", type=_nonneg(float, 1.0), default=None,
                   help="after a cycle with a timeout, listen this long for late replies before the next "
                        "cycle (default 0.02)")
    p.add_argument("--no-sdk", action="store_true", help="skip the ROBOTIS dynamixel-sdk comparison")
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


def _bus_args(args: argparse.Namespace) -> dict[str, Any]:
    return {"retries": args.retries, "latency_s": args.latency_s, "return_delay_s": args.return_delay_s,
            "margin_s": args.margin_s}


def run(args: argparse.Namespace) -> int:
    from controller.errors import ConfigError
    from drivers.dynamixel.bus import DynamixelBus, open_port
    from hil.bench import LATE_WINDOW_S, ChildEmulator, MeasuredCycle, time_cycles

    if not 1 <= args.cycles <= 10_000_000:
        raise ConfigError(f"--cycles: expected a whole number in [1, 10000000], got {args.cycles}")
    if args.baud <= 0:
        raise ConfigError(f"--baud: expected a baud rate > 0 bps, got {args.baud}")
    ids = list(args.ids)
    if args.hil:
        return _run_hil(args, ids)
    late_window_s = LATE_WINDOW_S if args.late_window_s is None else args.late_window_s
    emulator = ChildEmulator(ids, args.baud, args.return_delay_s) if args.emulate else None
    try:
        target = emulator.path if emulator else args.port

        def make_port() -> tuple[Any, _Meter | None, str]:
            if target is None:
                from hil.dynamixel_chain import ChainPort
                from hil.bench import ideal_chain

                port = ChainPort(ideal_chain(ids, args.return_delay_s), "dxlchain://bench", args.baud)
                return port, _Meter(port), "in-memory chain"
            return open_port(target, args.baud), None, target

        port, meter, where = make_port()
        bus = DynamixelBus(port, args.baud, **_bus_args(args))
        cyc = MeasuredCycle(bus, ids, write_address=GOAL, write_size=GOAL_SIZE, read_address=STATE,
                            read_size=STATE_SIZE, late_window_s=late_window_s)

        def start() -> None:
            cyc.reset()
            if meter:
                meter.cpu_s = 0.0

        result: dict[str, Any] = {"port": where, "baud_bps": args.baud, "ids": ids, "cycles": args.cycles,
                                  "write": f"sync write {GOAL}+{GOAL_SIZE}",
                                  "read": f"sync read {STATE}-{STATE + STATE_SIZE - 1}",
                                  "bus": {**_bus_args(args), "late_window_s": late_window_s}}
        try:
            result.update(time_cycles(cyc, args.cycles, on_start=start,
                                      excluded=lambda: (cyc.late_wait_s, cyc.late_cpu_s)))
            if meter:
                result["device_cpu_per_cycle_s"] = meter.cpu_s / args.cycles
                result["driver_cpu_per_cycle_s"] = result["cpu_per_cycle_s"] - meter.cpu_s / args.cycles
            result.update(cyc.figures())
        finally:
            bus.close()
            if target is not None:
                port.close()

        result["sdk"] = None if args.no_sdk else _sdk_cycle(args, ids, make_port)
        sdk = result["sdk"]
        result["sdk_cpu_per_cycle_s"] = sdk["cpu_per_cycle_s"] if sdk else None
        if sdk and sdk["cpu_per_cycle_s"] > 0:
            # the in-memory chain's servos answer inside the clients' writes: compare the drivers alone
            key = "driver_cpu_per_cycle_s" if "driver_cpu_per_cycle_s" in result else "cpu_per_cycle_s"
            ratio = result[key] / sdk[key] if sdk[key] > 0 else None
            result["cpu_ratio_of"] = key
            result["cpu_ratio_vs_sdk"] = ratio
            result["cpu_ratio_target"] = CPU_RATIO_TARGET
            result["cpu_ratio_met"] = ratio is not None and ratio <= CPU_RATIO_TARGET
        else:
            result["cpu_ratio_vs_sdk"] = None
    finally:
        if emulator is not None:
            line = emulator.stop()
            result_emulator = {"pid": emulator.pid, "port": emulator.path, **line}
    if emulator is not None:
        result["emulator"] = result_emulator

    emit(result, args.json, _human)
    return 0


def _sdk_cycle(args: argparse.Namespace, ids: list[int], make_port: Any) -> dict[str, Any] | None:
    """The same cycle through the ROBOTIS SDK (its own timing: a 16 ms latency allowance); a failed
    Sync Read is counted by its result text, not raised."""
    from hil.bench import time_cycles
    from hil.robotis_sdk import sdk_available, sdk_port

    if not sdk_available():
        return None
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
    k = [0]
    failures: dict[str, int] = {}

    def theirs() -> None:
        k[0] += 1
        gw.clearParam()
        v = 2048 + (k[0] & 63)
        for i in ids:
            gw.addParam(i, [v & 0xFF, v >> 8 & 0xFF, 0, 0])
        gw.txPacket()
        rc = gr.txRxPacket()
        if rc != dynamixel_sdk.COMM_SUCCESS:
            text = pk.getTxRxResult(rc)
            failures[text] = failures.get(text, 0) + 1
            return
        for i in ids:
            gr.getData(i, 126, 2), gr.getData(i, 128, 4), gr.getData(i, 132, 4)

    def start() -> None:
        failures.clear()
        if meter:
            meter.cpu_s = 0.0

    try:
        out = time_cycles(theirs, args.cycles, on_start=start)
    finally:
        if args.port is not None or args.emulate:
            port.close()
    if meter:
        out["device_cpu_per_cycle_s"] = meter.cpu_s / args.cycles
        out["driver_cpu_per_cycle_s"] = out["cpu_per_cycle_s"] - meter.cpu_s / args.cycles
    out["failed_reads"] = sum(failures.values())
    out["failures"] = dict(failures)
    out["version"] = _sdk_version()
    return out


def _human(r: dict[str, Any]) -> str:
    lines = [f"bus cycle on {r['port']} at {r['baud_bps']} baud, {len(r['ids'])} servos: "
             f"{r['write']} + {r['read']}, {r['cycles']} cycles"]
    b = r["bus"]
    lines.append(f"our bus timing: retries {b['retries']}, latency {b['latency_s'] * 1e3:g} ms, return delay "
                 f"{b['return_delay_s'] * 1e6:g} us, margin {b['margin_s'] * 1e3:g} ms")
    lines.append(f"{'client':<22}{'rate':>12}{'CPU/cycle':>14}{'of which servos':>18}   late/failed")

    def row(name: str, f: dict[str, Any], tail: str) -> str:
        dev = f.get("device_cpu_per_cycle_s")
        return (f"{name:<22}{f['cycle_rate_hz']:>9.0f} Hz{f['cpu_per_cycle_s'] * 1e6:>11.1f} us"
                f"{(f'{dev * 1e6:.1f} us' if dev is not None else '-'):>18}   {tail}")

    lines.append(row("astroclimb drivers", r, f"{r['timeouts']} timeouts, {r['retries']} retries, "
                                              f"{r['late_replies']} late replies, {r['short_reads']} short reads"))
    sdk = r["sdk"]
    if sdk:
        lines.append(row(f"dynamixel-sdk {sdk['version']}", sdk, f"{sdk['failed_reads']} failed reads"))
        ratio = r["cpu_ratio_vs_sdk"]
        what = "the drivers' CPU" if r.get("cpu_ratio_of") == "driver_cpu_per_cycle_s" else "CPU"
        lines.append(f"{what} per cycle, ours / the SDK's: "
                     f"{'-' if ratio is None else f'{ratio:.3f}'} (target <= {CPU_RATIO_TARGET})")
    else:
        lines.append("dynamixel-sdk          not installed (pip install dynamixel-sdk) or --no-sdk")
    if r.get("emulator"):
        e = r["emulator"]
        lines.append(f"emulator (pid {e['pid']}): {e.get('replies', '?')} replies, {e.get('collisions', '?')} collisions")
    return "\n".join(lines)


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
                        read_size=STATE_SIZE, **_bus_args(args))
    result = {"port": f"hil pty emulator (wire-timed, return delay {args.return_delay_s * 1e6:g} us)", "ids": ids,
              "cycles": args.cycles, "write": f"sync write {GOAL}+{GOAL_SIZE}",
              "read": f"sync read {STATE}-{STATE + STATE_SIZE - 1}", "bus": _bus_args(args),
              "bauds": per, "cycle_rate_hz": {b: f["cycle_rate_hz"] for b, f in per.items()}}
    for key in ("timeouts", "retries", "late_replies", "short_reads", "missing_replies", "collisions"):
        result[key] = sum(f[key] for f in per.values())

    def human(r: dict[str, Any]) -> str:
        lines = [f"bus cycle through the pty emulator, {len(r['ids'])} servos: {r['write']} + {r['read']}, "
                 f"{r['cycles']} cycles"]
        lines.append(f"{'baud':>10}{'rate':>12}{'p50 cycle':>12}{'wire budget':>14}{'budget rate':>14}"
                     f"{'timeouts':>10}{'late':>6}")
        for f in r["bauds"].values():
            lines.append(f"{f['baud_bps']:>10}{f['cycle_rate_hz']:>9.0f} Hz{f['cycle_p50_s'] * 1e3:>9.2f} ms"
                         f"{f['wire_budget_s'] * 1e3:>11.2f} ms{f['wire_budget_hz']:>11.0f} Hz"
                         f"{f['timeouts']:>10}{f['late_replies']:>6}")
        return "\n".join(lines)

    emit(result, args.json, human)
    return 0
