"""`astroclimb scan --port URL`: find the Dynamixel servos on a bus (ID, model, firmware, position)."""

from __future__ import annotations

import argparse
from typing import Any

from controller.cli.common import add_json_arg, emit
from drivers.dynamixel.ids import parse_ids


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scan", help="find the Dynamixel servos on a bus (ID, model, firmware, position)")
    p.add_argument("--port", required=True, help="pyserial URL or device path (/dev/ttyUSB0, dxlchain://NAME, ...)")
    p.add_argument("--baud", type=int, nargs="+", default=[4_000_000],
                   help="baud rate(s) to try, in order (default 4000000)")
    p.add_argument("--ids", type=parse_ids, default=list(range(0, 253)), help="IDs to ping, e.g. 1-16 (default 0-252)")
    p.add_argument("--timeout-margin-s", type=float, default=0.001, help="slack on each ping's timeout")
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from controller.errors import ConfigError
    from drivers.dynamixel.bus import DynamixelBus
    from drivers.dynamixel.models import ticks_to_rad
    from drivers.errors import DriverError

    bad = [b for b in args.baud if b <= 0]
    if bad:
        raise ConfigError(f"--baud: expected baud rates > 0 bps, got {bad[0]}")
    if not 0.0 <= args.timeout_margin_s <= 1.0:
        raise ConfigError(f"--timeout-margin-s: expected a number in [0, 1] s, got {args.timeout_margin_s}")
    found: list[dict[str, Any]] = []
    for baud in args.baud:
        with DynamixelBus(args.port, baud, retries=0, margin_s=args.timeout_margin_s) as bus:
            for reply in bus.scan(args.ids):
                try:
                    position = ticks_to_rad(bus.read_int(reply.id, 132, 4, signed=True))
                except DriverError:
                    position = float("nan")
                found.append({"id": reply.id, "model_number": reply.model_number, "model": reply.model,
                              "firmware": reply.firmware, "position_rad": position, "baud_bps": baud})

    def human(r: dict[str, Any]) -> str:
        rows = r["servos"]
        if not rows:
            return f"no servo answered on {args.port} at {', '.join(map(str, args.baud))} baud"
        lines = [f"{'id':>4}  {'model':<12}{'number':>7}{'firmware':>10}{'position (rad)':>16}{'baud':>10}"]
        lines += [f"{s['id']:>4}  {s['model']:<12}{s['model_number']:>7}{s['firmware']:>10}"
                  f"{s['position_rad']:>16.4f}{s['baud_bps']:>10}" for s in rows]
        return "\n".join(lines)

    if args.json:
        import json

        print(json.dumps(found))
    else:
        emit({"servos": found}, False, human)
    return 0
