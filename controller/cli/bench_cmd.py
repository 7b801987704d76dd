"""`astroclimb bench TARGET`: the project's speed figures, each target in its own module."""

from __future__ import annotations

import argparse
import importlib

BENCHES: tuple[str, ...] = (
    "controller.cli.bench_model",
    "controller.cli.bench_bus",
    "controller.cli.bench_sim",
    "controller.cli.bench_plan",
    "controller.cli.bench_telemetry",
    "controller.cli.bench_loop",
    "controller.cli.bench_soak",
    "controller.cli.bench_grasp",
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure speed figures (model, ...)")
    targets = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    for name in BENCHES:
        importlib.import_module(name).register(targets)
