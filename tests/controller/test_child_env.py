"""A helper process (planner, telemetry) goes below the control loop: SCHED_IDLE and nice, unless the
environment asks for time-sharing (the test suite does, so a busy host cannot starve what it tests)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from controller.child_env import TIME_SHARED_VAR

PROBE = ("import os; from controller.child_env import background; background(10, idle=True); "
         "print(os.sched_getscheduler(0), os.nice(0))")
HANG_GUARD_S = 60.0


def _policy_and_nice(env_value: str | None) -> tuple[int, int]:
    env = dict(os.environ)
    env.pop(TIME_SHARED_VAR, None)
    if env_value is not None:
        env[TIME_SHARED_VAR] = env_value
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True,
                         timeout=HANG_GUARD_S).stdout.split()
    return int(out[0]), int(out[1])


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's")
def test_a_helper_goes_sched_idle_and_niced_by_default():
    parent_nice = os.nice(0)
    policy, nice = _policy_and_nice(None)
    assert policy == os.SCHED_IDLE
    assert nice == min(parent_nice + 10, 19)


def test_time_shared_helpers_keep_the_parents_policy_and_priority():
    policy, nice = _policy_and_nice("1")
    assert policy == os.sched_getscheduler(0) and nice == os.nice(0)


def test_the_suite_runs_its_helpers_time_shared():
    assert os.environ.get(TIME_SHARED_VAR) == "1"
