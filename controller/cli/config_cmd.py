"""`astroclimb check-config`: validate a setup file and show what it resolves to."""

from __future__ import annotations

import argparse
import dataclasses

from controller.cli.common import add_config_arg, add_json_arg, config_of, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check-config", help="validate a setup file and print the values it resolves to")
    add_config_arg(p)
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = config_of(args)
    result = {"ok": True, "config": dataclasses.asdict(cfg)}

    def human(r: dict) -> str:
        lines = [f"{cfg.source}: ok"]
        for name, value in r["config"].items():
            if isinstance(value, dict):
                lines.append(f"[{name}]")
                lines += [f"  {k} = {v}" for k, v in value.items()]
        return "\n".join(lines)

    emit(result, args.json, human)
    return 0
