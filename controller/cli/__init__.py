"""The `astroclimb` command: the composition root, the one place that wires backends to the controller.

Each subcommand lives in its own module here, exposing ``register(subparsers)``; heavy imports
(pinocchio, pybullet, drivers) happen inside the command, so ``astroclimb --help`` stays fast, and the
robot's install (the core, without the simulator's pybullet or the report's matplotlib) runs ``run``,
``scan`` and ``check-config``: a command that needs a missing extra says in one line how to install it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import sys
from typing import Sequence

from controller.errors import AstroclimbError

COMMANDS: tuple[str, ...] = (
    "controller.cli.model_cmd",
    "controller.cli.config_cmd",
    "controller.cli.bench_cmd",
    "controller.cli.scan_cmd",
    "controller.cli.sim_cmd",
    "controller.cli.hil_cmd",
    "controller.cli.run_cmd",
    "controller.cli.compare_cmd",
    "controller.cli.campaign_cmd",
    "controller.cli.terrain_cmd",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="astroclimb",
        description="Walk a HubRobo-class climbing robot across an asteroid: RAMP gait planning, "
                    "a fixed-rate controller, simulated (pybullet) and hardware backends.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


# flags whose value is a list of numbers that may start with a minus sign (--goal -0.3,0): argparse takes
# "-0.3,0" for a flag (only a lone negative number passes as a value), so such a value is joined to its flag
_SIGNED_LIST_FLAGS = ("--goal", "--start")
_SIGNED_LIST = re.compile(r"^-\d*\.?\d+(e[-+]?\d+)?([,;][-+]?\d*\.?\d+(e[-+]?\d+)?)*$", re.IGNORECASE)


def join_signed_values(argv: Sequence[str]) -> list[str]:
    """``--goal -0.3,0`` as ``--goal=-0.3,0`` (and the same for ``--start``), other arguments as they are."""
    out: list[str] = []
    items = list(argv)
    k = 0
    while k < len(items):
        a = items[k]
        if a in _SIGNED_LIST_FLAGS and k + 1 < len(items) and _SIGNED_LIST.match(items[k + 1]):
            out.append(f"{a}={items[k + 1]}")
            k += 2
            continue
        out.append(a)
        k += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_signed_values(sys.argv[1:] if argv is None else argv))
    try:
        return int(args.func(args) or 0)
    except AstroclimbError as exc:
        if getattr(args, "json", False):
            print(json.dumps({"error": str(exc), "type": type(exc).__name__}))
        print(f"astroclimb: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:  # the simulator or the report's plotting, left out of the robot's install
        from controller.cli.common import missing_extra

        command = " ".join(["astroclimb", args.command] + ([args.target] if getattr(args, "target", None) else []))
        line = missing_extra(exc, command)
        if line is None:
            raise
        if getattr(args, "json", False):
            print(json.dumps({"error": line, "type": "MissingExtra"}))
        print(f"astroclimb: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("astroclimb: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
