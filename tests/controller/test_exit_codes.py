"""How a walk's command (`sim`, `hil`, `run`) exits: a code from how the walk ended, documented where a user
looks (each command's --help, the README), and apart from the codes the CLI already uses.

- 0: done, every foot holding (a walk without grip awareness, ``holds_at_end`` None, counts as holding);
- 3: stopped short: HOLD, or done holding on fewer than all feet, or any other end that is not a fault;
- 4: FAULT or ESTOP;
- 2 stays an error before or instead of a walk (argparse's code, AstroclimbError), 1 Python's own (an
  uncaught exception), 130 an interrupt.
Nothing here walks: the codes are judged on summaries, the flags on the parser and the error path.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from controller.cli import build_parser, main
from controller.cli.exit_codes import WALK_DONE, WALK_FAULT, WALK_STOPPED_SHORT, walk_exit_code

ROOT = Path(__file__).resolve().parents[2]
FOUR_HOLDING = {"lf": "holding", "lh": "holding", "rh": "holding", "rf": "holding"}


def summary(phase: str, holds: dict[str, str] | None = FOUR_HOLDING) -> dict:
    return {"final_phase": phase, "hold_reason": "" if phase == "done" else "why", "holds_at_end": holds}


def test_a_walk_done_with_every_foot_holding_exits_0():
    assert walk_exit_code(summary("done")) == WALK_DONE == 0


def test_a_walk_without_grip_awareness_counts_as_all_holding():
    assert walk_exit_code(summary("done", holds=None)) == WALK_DONE


@pytest.mark.parametrize("state", ["free", "suspect", "lost"])
def test_done_holding_on_fewer_than_all_feet_is_a_walk_stopped_short(state):
    assert walk_exit_code(summary("done", {**FOUR_HOLDING, "rf": state})) == WALK_STOPPED_SHORT


@pytest.mark.parametrize("holds", [FOUR_HOLDING, {**FOUR_HOLDING, "lh": "lost"}, None])
def test_a_walk_that_ends_in_hold_is_a_walk_stopped_short_whatever_its_feet(holds):
    assert walk_exit_code(summary("hold", holds)) == WALK_STOPPED_SHORT


@pytest.mark.parametrize("phase", ["fault", "estop"])
def test_fault_and_estop_have_their_own_code_whatever_the_feet(phase):
    assert walk_exit_code(summary(phase)) == WALK_FAULT
    assert walk_exit_code(summary(phase, {**FOUR_HOLDING, "lf": "lost"})) == WALK_FAULT


@pytest.mark.parametrize("phase", ["swing", "recover", "base_move", "a-phase-added-later"])
def test_a_walk_cut_off_in_any_other_phase_is_a_walk_stopped_short(phase):
    """e.g. a walk ended by the command's own time cap in the middle of a motion."""
    assert walk_exit_code(summary(phase)) == WALK_STOPPED_SHORT


def test_the_walk_codes_are_distinct_and_clash_with_none_the_cli_already_uses():
    used = {1: "Python's uncaught exception", 2: "argparse and AstroclimbError", 130: "KeyboardInterrupt"}
    codes = [WALK_DONE, WALK_STOPPED_SHORT, WALK_FAULT]
    assert len(set(codes)) == 3 and WALK_DONE == 0
    assert not set(codes) & set(used)


@pytest.mark.parametrize("command", ["sim", "hil", "run"])
def test_each_walking_commands_help_lists_its_exit_codes(command, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args([command, "--help"])
    text = capsys.readouterr().out
    epilog = text[text.index("exit status"):]
    for code in (WALK_DONE, WALK_STOPPED_SHORT, WALK_FAULT, 2):
        assert re.search(rf"^\s+{code}\s+\S", epilog, re.M), (command, code, epilog)
    assert "--max-time" in text


def test_runs_help_tells_the_operator_how_to_resume_a_hold(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    text = capsys.readouterr().out
    assert "r + Enter" in text and "SIGUSR2" in text


def test_the_readme_has_the_same_exit_codes():
    readme = (ROOT / "README.md").read_text()
    rows = dict(re.findall(r"^\| `(\d+)` \| (.+?) \|$", readme, re.M))
    assert {int(c) for c in rows} >= {WALK_DONE, WALK_STOPPED_SHORT, WALK_FAULT, 2}, rows
    assert "done" in rows[str(WALK_DONE)] and "HOLD" in rows[str(WALK_STOPPED_SHORT)]
    assert "FAULT" in rows[str(WALK_FAULT)] and "ESTOP" in rows[str(WALK_FAULT)]


@pytest.mark.parametrize("command", [["sim"], ["hil"], ["run"]])
@pytest.mark.parametrize("value", ["0", "-2", "nan", "inf"])
def test_a_max_time_that_is_not_seconds_above_0_is_one_error_line_before_any_walk(command, value, capsys):
    assert main([*command, "--max-time", value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"astroclimb: error: --max-time: expected a number of seconds > 0, got {float(value)}"], err


def test_a_walk_sent_to_a_goal_exits_0_only_when_it_reached_it():
    assert walk_exit_code({**summary("done"), "goal": {"reached": True}}) == WALK_DONE
    assert walk_exit_code({**summary("done"), "goal": {"reached": False}}) == WALK_STOPPED_SHORT
