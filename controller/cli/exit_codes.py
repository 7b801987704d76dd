"""The exit code of a walk's command (`sim`, `hil`, `run`): how the walk ended, for a shell or a supervisor.

A script that walks the robot needs to know, without parsing the summary, whether the walk did what it
was asked. The summary (``--json`` or the human text) is printed exactly as without this; only the
process's return code says how it ended:

==== ===================================================================================================
code meaning
==== ===================================================================================================
0    the walk is done (``final_phase`` "done") and every foot is holding (``holds_at_end``; a walk
     without grip awareness, ``holds_at_end`` None, counts as all holding), and a walk sent to a goal
     (``--goal``) reached it (``goal.reached``)
2    an error, before or instead of a walk: a bad flag (argparse's own code), a bad config, a device
     that does not answer (:class:`~controller.errors.AstroclimbError`), a missing extra
3    the walk stopped short: it ended in HOLD (a controlled stop, ``--max-time``, a monitor's stop, a
     lost grip, no foothold toward the goal), or done holding on fewer than all feet, or done without
     reaching its goal (the step limit), or in any other phase (a walk cut off by the command's own
     time cap)
4    the walk ended in FAULT (a fatal device fault) or ESTOP (the e-stop input)
130  interrupted outside the walk (Ctrl-C while it was being set up)
==== ===================================================================================================

1 is left to Python itself (an uncaught exception: a bug). `hil emulate` is not a walk and keeps 0.
"""

from __future__ import annotations

import argparse
from typing import Any, Mapping

WALK_DONE = 0  # done, every foot holding
WALK_STOPPED_SHORT = 3  # HOLD, done on fewer feet, or any other non-fault end
WALK_FAULT = 4  # FAULT or ESTOP
FAULT_PHASES = ("fault", "estop")

# the --help epilog of sim, hil and run, laid out as written (HELP_FORMATTER keeps it so)
EPILOG = """exit status (the summary is printed the same whatever the code):
  0  the walk is done, every foot holding (and its --goal reached)
  3  it stopped short: it ended in HOLD, or done holding on fewer than all feet, or
     done without reaching its --goal
  4  it ended in FAULT or ESTOP
  2  an error before or instead of the walk (a bad flag, config or device)"""
HELP_FORMATTER = argparse.RawDescriptionHelpFormatter  # flags' help wrapped as usual, the epilog kept as is


def walk_exit_code(summary: Mapping[str, Any]) -> int:
    """The process exit code for a walk whose summary (:func:`controller.cli.walk.walk_summary`'s keys
    ``final_phase`` and ``holds_at_end``) is ``summary``: :data:`WALK_DONE`, :data:`WALK_STOPPED_SHORT`
    or :data:`WALK_FAULT` (the table in this module's docstring)."""
    phase = summary["final_phase"]
    if phase in FAULT_PHASES:
        return WALK_FAULT
    holds = summary.get("holds_at_end")
    all_holding = holds is None or all(state == "holding" for state in holds.values())
    goal = summary.get("goal")
    if phase == "done" and all_holding and (goal is None or goal.get("reached")):
        return WALK_DONE
    return WALK_STOPPED_SHORT
