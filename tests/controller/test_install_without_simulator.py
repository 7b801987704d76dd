"""The robot's install: the core alone, without the simulator (pybullet) or the report's plotting (matplotlib).

Each check runs the CLI in a fresh interpreter in which importing pybullet or matplotlib fails as it does
where they are not installed (a ``sys.meta_path`` finder raising ModuleNotFoundError ahead of the real
ones), so a module-level import of either on the robot's paths fails here. ``astroclimb --help`` imports
every command's module (each registers its flags), so it covers them all; ``run`` goes on until it opens
the hardware.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from controller.cli.common import missing_extra

pytestmark = pytest.mark.slow  # each test runs the command line in a subprocess

REPO = Path(__file__).resolve().parents[2]
HARDWARE = REPO / "controller" / "configs" / "hubrobo_hardware.toml"
BLOCKED = ("pybullet", "matplotlib")

# runs main(sys.argv[1:]) with the extras' modules unavailable; on the way out, fails (exit 97) if one of
# them was imported after all
WITHOUT_EXTRAS = f"""
import importlib.abc, sys

BLOCKED = {BLOCKED!r}

class NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None

sys.meta_path.insert(0, NotInstalled())
from controller.cli import main

try:
    rc = main(sys.argv[1:])
except SystemExit as exc:  # argparse's --help
    rc = exc.code
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
if loaded:
    print("imported:", loaded, file=sys.stderr)
    rc = 97
sys.exit(rc)
"""


def without_extras(*argv: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT_EXTRAS, *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_the_blocker_makes_the_extras_unimportable():
    code = WITHOUT_EXTRAS.replace("from controller.cli import main", "import pybullet")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "ModuleNotFoundError: No module named 'pybullet'" in p.stderr


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["scan", "--help"]],
                         ids=lambda a: " ".join(a))
def test_help_needs_neither_the_simulator_nor_the_report(argv):
    p = without_extras(*argv)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("usage: astroclimb")


def test_check_config_of_the_hardware_setup_needs_neither():
    p = without_extras("check-config", "--config", str(HARDWARE), "--json")
    assert p.returncode == 0, p.stderr
    result = json.loads(p.stdout)
    assert result["ok"] is True
    assert result["hardware"]["joints"] == 12 and result["hardware"]["imu"] is True


def test_run_gets_as_far_as_the_hardware_without_them(tmp_path):
    """Every import `run` makes happens before it opens a port: a missing adapter is the one error left."""
    missing = tmp_path / "no-such-adapter"
    p = without_extras("run", "--config", str(HARDWARE), "--steps", "1", "--port", f"main={missing}")
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert str(missing) in p.stderr


@pytest.mark.parametrize("argv", [["sim", "--cycles", "1", "--quiet"], ["bench", "loop", "--seconds", "1"]],
                         ids=lambda a: " ".join(a[:2]))
def test_a_command_that_needs_the_simulator_says_how_to_install_it(argv):
    p = without_extras(*argv)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("astroclimb: error: `astroclimb " + " ".join(argv[:2 if argv[0] == "bench" else 1]))
    assert "pybullet" in lines[0] and "pip install -e '.[sim]'" in lines[0]


def test_with_json_the_missing_simulator_is_one_json_object():
    p = without_extras("sim", "--cycles", "1", "--json")
    assert p.returncode == 2
    error = json.loads(p.stdout)
    assert error["type"] == "MissingExtra" and ".[sim]" in error["error"]


def test_missing_extra_names_only_absent_modules_an_extra_provides():
    line = missing_extra(ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib.pyplot"),
                         "astroclimb compare")
    assert line is not None and "matplotlib" in line and "'.[report]'" in line
    assert missing_extra(ModuleNotFoundError("No module named 'ray'", name="ray"), "astroclimb x") is None
    # installed but broken (a shared library that fails to load) is not "not installed": its own traceback
    assert missing_extra(ImportError("libGL.so.1: cannot open shared object file", name="pybullet"), "x") is None
    assert missing_extra(ValueError("pybullet"), "x") is None
