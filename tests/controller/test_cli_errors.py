"""A bad value on the command line is one error line naming what is wrong, exit status 2, no traceback.

The project's rule (docs/how-it-works.md: "A bad value, flag or device is one error line naming it, exit
status 2"), checked for every command's flags that take a value: through ``controller.cli.main`` in this
process (the exit code and stderr), and the same cases as a user types them, ``python3 -m controller.cli``
in a subprocess. A value argparse cannot convert (``--rate fast``) is argparse's own error: its usage block,
then one ``error: argument --rate: ...`` line, status 2. A value out of range is the project's
``astroclimb: error: --rate: expected ...`` line, status 2 (with ``--json``, also one JSON object on stdout).
Nothing here walks: every error is raised before a walk, a bus or a Ray starts.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from controller.cli import main

ROOT = Path(__file__).resolve().parents[2]
HANG_GUARD_S = 120  # a subprocess that has not answered by then hangs (an error path returns in ~2 s)


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory) -> dict[str, Path]:
    """Files and folders a user can get wrong: configs, scenarios, campaign folders."""
    d = tmp_path_factory.mktemp("bad")
    files = {"missing": d / "no-such-file.toml"}
    files["malformed_toml"] = d / "malformed.toml"
    files["malformed_toml"].write_text("not = [valid toml\n")
    files["bad_value"] = d / "bad-value.toml"
    files["bad_value"].write_text("[loop]\nrate_hz = -5\n")
    files["unknown_key"] = d / "unknown-key.toml"
    files["unknown_key"].write_text("[loop]\nrate_hertz = 500\n")
    files["scenario_kind"] = d / "scenario-kind.toml"
    files["scenario_kind"].write_text('[[fault]]\nkind = "explode"\ndevice = "rf"\nat_s = 1.0\n')
    files["scenario_no_time"] = d / "scenario-no-time.toml"
    files["scenario_no_time"].write_text('[[fault]]\nkind = "detach"\ndevice = "rf"\n')
    # campaign folders: none, a file, an empty folder, a 0-byte results file, another program's database,
    # garbage bytes, a results file that holds no walk
    files["no_folder"] = d / "no-such-campaign"
    files["a_file"] = d / "a-file.txt"
    files["a_file"].write_text("not a folder\n")
    for name in ("empty", "zero_bytes", "foreign", "garbage", "no_walk"):
        (d / name).mkdir()
        files[name] = d / name
    (d / "zero_bytes" / "results.sqlite").write_bytes(b"")
    db = sqlite3.connect(d / "foreign" / "results.sqlite")
    db.execute("CREATE TABLE photos (id INTEGER PRIMARY KEY, name TEXT)")
    db.execute("INSERT INTO photos VALUES (1, 'comet.jpg')")
    db.commit()
    db.close()
    (d / "garbage" / "results.sqlite").write_bytes(bytes(range(256)) * 64)
    from controller.cli.campaign.store import Store

    store = Store(d / "no_walk" / "results.sqlite")
    store.begin(command="astroclimb campaign", walks=4)  # a campaign that began and walked nothing
    store.close()
    return files


# (argv, the fragment the one error line holds); {name} is a path of bad_files
CASES: list[tuple[list[str], str]] = [
    # sim: cycles, config, scenario, rate, faults, terrain
    (["sim", "--cycles", "-1"], "--cycles: expected a whole number >= 0, got -1"),
    (["sim", "--cycles", "x"], "argument --cycles: invalid int value: 'x'"),
    (["sim", "--config", "{missing}"], "{missing}: cannot read config file"),
    (["sim", "--config", "{malformed_toml}"], "{malformed_toml}: not valid TOML"),
    (["sim", "--config", "{bad_value}"], "{bad_value}: loop.rate_hz: expected a number >= 10"),
    (["sim", "--config", "{unknown_key}"], "rate_hertz"),
    (["sim", "--scenario", "{missing}"], "{missing}: cannot read the fault scenario"),
    (["sim", "--scenario", "{malformed_toml}"], "{malformed_toml}: cannot read the fault scenario"),
    (["sim", "--scenario", "{scenario_kind}"], "unknown kind 'explode'"),
    (["sim", "--scenario", "{scenario_no_time}"], "fault[0].at_s: missing"),
    (["sim", "--rate", "0"], "--rate: expected a number in [10, 2000] Hz, got 0.0"),
    (["sim", "--rate", "-5"], "--rate: expected a number in [10, 2000] Hz, got -5.0"),
    (["sim", "--rate", "nan"], "--rate: expected a number in [10, 2000] Hz, got nan"),
    (["sim", "--rate", "inf"], "--rate: expected a number in [10, 2000] Hz, got inf"),
    (["sim", "--rate", "fast"], "argument --rate: invalid float value: 'fast'"),
    (["sim", "--fault", "explode:rf@1"], "unknown kind 'explode'"),
    (["sim", "--fault", "detach:xx@1"], "got 'xx'"),
    (["sim", "--fault", "detach:rf@soon"], "--fault 'detach:rf@soon': expected KIND[:DEVICE]@T_S"),
    (["sim", "--fault", "detach:rf@-1"], "start time must be a number >= 0 s, got -1.0"),
    (["sim", "--fault", "detach:rf@nan"], "start time must be a number >= 0 s, got nan"),
    (["sim", "--fault", "drop:lf_knee@1"], "drop is a hil fault"),
    (["sim", "--sigma", "nan"], "--sigma: expected a number in [0, 0.5] m, got nan"),
    (["sim", "--hurst", "1"], "--hurst: expected a number in (0, 1), got 1.0"),
    (["sim", "--planner", "fast"], "argument --planner: invalid choice: 'fast'"),
    # hil: the bus faults' devices, durations, its config
    (["hil", "--cycles", "-1"], "--cycles: expected a whole number >= 0, got -1"),
    (["hil", "--rate", "nan"], "--rate: expected a number in [10, 2000] Hz, got nan"),
    (["hil", "--fault", "drop:nojoint@1:1"], "no device 'nojoint'"),
    (["hil", "--fault", "crc:99@1"], "no device '99'"),
    (["hil", "--fault", "crc:lf_knee@1:-0.1"], "duration must be a number > 0 s, got -0.1"),
    (["hil", "--fault", "drop:rf_knee@x"], "--fault 'drop:rf_knee@x': expected KIND[:DEVICE]@T_S"),
    (["hil", "--fault", "detach:rf@1:2"], "detach takes no duration"),
    (["hil", "--config", "{missing}"], "{missing}: cannot read config file"),
    (["hil", "--config", str(ROOT / "controller/configs/hubrobo.toml")], "this setup has no [hardware] section"),
    # scan: IDs, baud, timeout, port
    (["scan", "--port", "loop://", "--ids", "300"], "argument --ids: IDs must be 0..252, got '300'"),
    (["scan", "--port", "loop://", "--ids", "5-1"], "argument --ids: IDs must be 0..252, got '5-1'"),
    (["scan", "--port", "loop://", "--ids", "x"], "argument --ids: expected IDs like 1-16 or 1,3,5-7, got 'x'"),
    (["scan", "--port", "loop://", "--ids", "-3"], "argument --ids: expected IDs like 1-16 or 1,3,5-7, got '-3'"),
    (["scan", "--port", "loop://", "--ids", ""], "argument --ids: expected IDs like 1-16 or 1,3,5-7, got ''"),
    (["scan", "--port", "loop://", "--baud", "0"], "--baud: expected baud rates > 0 bps, got 0"),
    (["scan", "--port", "loop://", "--timeout-margin-s", "-1"], "--timeout-margin-s: expected a number in [0, 1] s"),
    (["scan", "--port", "/dev/astroclimb-no-such-port", "--ids", "1"],
     "port /dev/astroclimb-no-such-port: cannot open at 4000000 baud"),
    (["scan", "--ids", "1"], "the following arguments are required: --port"),
    # bench targets
    (["bench", "loop", "--seconds", "-1"], "--seconds: expected a number in [1, 3600], got -1.0"),
    (["bench", "loop", "--seconds", "nan"], "--seconds: expected a number in [1, 3600], got nan"),
    (["bench", "loop", "--rate", "0"], "--rate: expected a number in [10, 2000] Hz, got 0.0"),
    (["bench", "loop", "--trivial", "--rate", "0"], "--rate: expected a number in [10, 2000] Hz, got 0.0"),
    (["bench", "loop", "--switch-interval", "0"], "--switch-interval: expected a number in (0, 1] s, got 0.0"),
    (["bench", "loop", "--spin-us", "-1"], "--spin-us: expected a number >= 0 us, got -1.0"),
    (["bench", "loop", "--truth-every", "0"], "--truth-every: expected a whole number in [1, 10000], got 0"),
    (["bench", "loop", "--repeat", "0"], "--repeat: expected a whole number in [1, 100], got 0"),
    (["bench", "sim", "--seconds", "-1"], "--seconds must be in [0.1, 3600], got -1.0"),
    (["bench", "sim", "--walks", "-1"], "--walks must be a whole number in [0, 100], got -1"),
    (["bench", "sim", "--walk-cycles", "-1"], "--walk-cycles must be a whole number in [0, 100], got -1"),
    (["bench", "plan", "--steps", "0"], "--steps: expected a whole number in [1, 1000], got 0"),
    (["bench", "plan", "--repeat", "0"], "--repeat: expected a whole number in [1, 100], got 0"),
    (["bench", "model", "--repeat", "0"], "--repeat: expected a whole number in [1, 100000], got 0"),
    (["bench", "model", "--repeat", "-1"], "--repeat: expected a whole number in [1, 100000], got -1"),
    (["bench", "telemetry", "--rows", "0"], "--rows: expected a whole number in [1, 10000000], got 0"),
    (["bench", "telemetry", "--rate-hz", "0"], "--rate-hz: expected a number in [10, 2000] Hz, got 0.0"),
    (["bench", "telemetry", "--rate-hz", "nan"], "--rate-hz: expected a number in [10, 2000] Hz, got nan"),
    (["bench", "bus", "--cycles", "0"], "--cycles: expected a whole number in [1, 10000000], got 0"),
    (["bench", "bus", "--cycles", "-1"], "--cycles: expected a whole number in [1, 10000000], got -1"),
    (["bench", "bus", "--baud", "0"], "--baud: expected a baud rate > 0 bps, got 0"),
    (["bench", "bus", "--ids", "300"], "argument --ids: IDs must be 0..252, got '300'"),
    (["bench", "bus", "--retries", "-1"], "argument --retries: expected 0..10, got -1"),
    (["bench", "bus", "--latency-s", "nan"], "argument --latency-s: expected 0..0.05, got nan"),
    (["bench", "nosuch"], "argument TARGET: invalid choice: 'nosuch'"),
    # campaign --redraw on a bad folder
    (["campaign", "--redraw", "{no_folder}"], "--redraw: {no_folder}: no such folder"),
    (["campaign", "--redraw", "{a_file}"], "--redraw: {a_file} is not a folder"),
    (["campaign", "--redraw", "{empty}"], "{empty}/results.sqlite: no results file here"),
    (["campaign", "--redraw", "{zero_bytes}"], "{zero_bytes}/results.sqlite: holds no results (an empty database"),
    (["campaign", "--redraw", "{foreign}"], "{foreign}/results.sqlite: not a campaign's results file"),
    (["campaign", "--redraw", "{garbage}"], "{garbage}/results.sqlite: not a readable results file "
                                            "(file is not a database)"),
    (["campaign", "--redraw", "{no_walk}"], "--redraw: {no_walk}/results.sqlite holds no walk yet"),
]


def _argv(argv: list[str], files: dict[str, Path]) -> list[str]:
    return [a.format(**files) for a in argv]


def _the_one_error_line(err: str) -> str:
    """The stderr of a refused command holds exactly one error line (argparse's usage block and the
    simulator's build banner are not error lines), and no traceback; returns it."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if "error" in ln.lower()]
    assert len(lines) == 1, err
    return lines[0]


def run_main(argv: list[str], capsys) -> tuple[int, str, str]:
    """``main(argv)`` as the console script runs it: argparse's refusals exit through SystemExit."""
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("argv, fragment", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_a_bad_value_through_main_is_one_error_line_and_status_2(argv, fragment, bad_files, capsys):
    code, out, err = run_main(_argv(argv, bad_files), capsys)
    assert code == 2, (code, out, err)
    line = _the_one_error_line(err)
    assert fragment.format(**bad_files) in line, line
    assert line.startswith("astroclimb"), line  # the program names itself: "astroclimb: error: ..." or argparse's


def test_with_json_the_error_is_also_one_json_object_on_stdout(capsys):
    code, out, err = run_main(["sim", "--cycles", "-1", "--json"], capsys)
    assert code == 2
    doc = json.loads(out)
    assert doc == {"error": "--cycles: expected a whole number >= 0, got -1", "type": "ConfigError"}
    assert _the_one_error_line(err) == "astroclimb: error: --cycles: expected a whole number >= 0, got -1"


def test_a_refused_campaign_folder_is_left_as_it_was(bad_files, capsys):
    """--redraw on another program's database neither adds tables to it nor writes a report beside it."""
    folder = bad_files["foreign"]
    before = (folder / "results.sqlite").read_bytes()
    code, _, _ = run_main(["campaign", "--redraw", str(folder)], capsys)
    assert code == 2
    assert (folder / "results.sqlite").read_bytes() == before
    assert sorted(p.name for p in folder.iterdir()) == ["results.sqlite"]


# ------------------------------------------------------------------------- as a user types them

# one case of each kind, as a user types them (main, above, covers every case)
SUBPROCESS_ARGV: tuple[tuple[str, ...], ...] = (
    ("sim", "--cycles", "-1"), ("sim", "--cycles", "x"), ("sim", "--config", "{missing}"),
    ("sim", "--config", "{malformed_toml}"), ("sim", "--scenario", "{missing}"), ("sim", "--rate", "nan"),
    ("sim", "--rate", "fast"), ("sim", "--fault", "explode:rf@1"), ("hil", "--fault", "drop:nojoint@1:1"),
    ("scan", "--port", "loop://", "--ids", "300"), ("bench", "loop", "--seconds", "-1"),
    ("bench", "bus", "--cycles", "0"), ("bench", "model", "--repeat", "0"),
    ("campaign", "--redraw", "{no_folder}"), ("campaign", "--redraw", "{empty}"),
    ("campaign", "--redraw", "{garbage}"))
SUBPROCESS_CASES = [(a, f) for a, f in CASES if tuple(a) in SUBPROCESS_ARGV]
assert len(SUBPROCESS_CASES) == len(SUBPROCESS_ARGV)


def run_cli(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "controller.cli", *argv], cwd=ROOT, capture_output=True,
                          text=True, timeout=HANG_GUARD_S)


@pytest.mark.slow
@pytest.mark.parametrize("argv, fragment", SUBPROCESS_CASES, ids=[" ".join(a) for a, _ in SUBPROCESS_CASES])
def test_a_bad_value_in_a_process_is_one_error_line_and_exit_status_2(argv, fragment, bad_files):
    proc = run_cli(_argv(argv, bad_files))
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert fragment.format(**bad_files) in _the_one_error_line(proc.stderr)
    assert proc.stdout == ""


@pytest.mark.slow
def test_the_console_script_refuses_as_main_does(bad_files):
    """The installed `astroclimb` script (pyproject's entry point) exits as `python3 -m controller.cli`."""
    import shutil

    script = shutil.which("astroclimb")
    if script is None:
        pytest.skip("the astroclimb console script is not on PATH (pip install -e . puts it there)")
    proc = subprocess.run([script, "sim", "--rate", "nan"], cwd=ROOT, capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert proc.returncode == 2
    assert _the_one_error_line(proc.stderr) == "astroclimb: error: --rate: expected a number in [10, 2000] Hz, got nan"


@pytest.mark.slow
def test_cycles_0_is_not_an_error_but_the_stance_only_walk():
    """`--cycles 0` is accepted on purpose (the check is ">= 0"): the robot takes its stance, grasps with
    all four grippers and walks no step; campaigns use it as their cheapest walk."""
    proc = run_cli(["sim", "--cycles", "0", "--json", "--quiet"])
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert (doc["steps_requested"], doc["steps_completed"], doc["final_phase"]) == (0, 0, "done")
    assert doc["holding_at_end"] == 4 and doc["detachments"] == []
