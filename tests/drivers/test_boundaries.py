"""The house rule: of the controller, drivers import only controller.backend (hil: only drivers)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports(folder: str) -> set[str]:
    out = set()
    for f in (ROOT / folder).rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                out.add(node.module)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
    return out


def test_drivers_know_only_the_backend_interface():
    assert {m for m in _imports("drivers") if m.split(".")[0] in ("controller", "sim", "hil")} == {"controller.backend"}


def test_hil_uses_drivers_and_sim_not_the_controller_runtime():
    # issue 8: hil wires drivers to sim, and may read the controller's backend/config/robot/terrain only
    mods = _imports("hil")
    allowed = ("controller.backend", "controller.config", "controller.robot", "controller.terrain")
    assert not {m for m in mods if m.split(".")[0] == "controller" and not m.startswith(allowed)}
