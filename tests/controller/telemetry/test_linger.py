"""A served recording outlives the walk: `serve` and `web` keep their ports up after the summary is
printed, until Ctrl-C (or ``--rerun-linger S`` seconds), and a Ctrl-C then ends the command cleanly.

Before, the server went away with the process, and a browser opened a moment after a 15 s walk got
"connection refused". ``--rerun-linger 0`` keeps that behaviour for scripts and tests.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest

from controller.telemetry import SinkSpec, Telemetry

from tests.net import free_port, listening as _listening

from .test_live import _listeners

pytestmark = pytest.mark.slow  # each test starts the command line or a telemetry process

START_S = 180.0  # generous: a cold start imports pybullet, compiles kernels and walks a gait cycle


class _Lines:
    """A child's stderr, line by line, read by a thread so that the test can wait on a condition."""

    def __init__(self, stream) -> None:
        self.q: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream) -> None:
        for line in stream:
            self.q.put(line)
        self.q.put(None)

    def wait_for(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self.q.get(timeout=max(deadline - time.monotonic(), 0.01))
            except queue.Empty:
                return False
            if line is None:
                return False
            self.seen.append(line)
            if text in line:
                return True


def _sim(*flags: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "controller.cli", "sim", *flags], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def test_sim_web_prints_its_summary_then_serves_both_ports_until_sigint_and_exits_0():
    grpc, web = free_port(), free_port()
    proc = _sim("--cycles", "1", "--rerun", "web", "--rerun-port", str(grpc), "--rerun-web-port", str(web))
    err = _Lines(proc.stderr)
    try:
        assert err.wait_for("still serving its recording", START_S), "".join(err.seen)[-3000:]
        assert "until Ctrl-C" in err.seen[-1]
        assert _listeners(grpc) == {"0100007F"}  # the data: this machine only
        assert _listening(web)  # the viewer page
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=60)
        took_s = time.monotonic() - t0
        summary = proc.stdout.read()
        assert code == 0, "".join(err.seen)[-3000:]
        assert "steps completed     4 of 4" in summary  # printed before the linger
        assert not _listening(grpc) and not _listening(web)
        print(f"exited {took_s:.2f} s after SIGINT")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_rerun_linger_0_stops_serving_with_the_walk():
    grpc, web = free_port(), free_port()
    proc = _sim("--cycles", "0", "--rerun", "web", "--rerun-linger", "0", "--rerun-port", str(grpc),
                "--rerun-web-port", str(web), "--quiet")
    out, err = proc.communicate(timeout=START_S)
    assert proc.returncode == 0, err[-3000:]
    assert "still serving" not in err
    assert not _listening(grpc)


def test_rerun_linger_s_ends_by_itself():
    grpc = free_port()
    proc = _sim("--cycles", "0", "--rerun", "serve", "--rerun-linger", "0.5", "--rerun-port", str(grpc), "--quiet")
    out, err = proc.communicate(timeout=START_S)
    assert proc.returncode == 0, err[-3000:]
    assert "still serving its recording at rerun+http://127.0.0.1" in err and "for 0.5 s (--rerun-linger)" in err
    assert "rerun: stopped serving" in err


@pytest.mark.parametrize("bad", ["-1", "nan"])
def test_a_negative_or_nan_linger_is_refused_in_one_line(bad):
    proc = _sim("--cycles", "0", "--rerun", "serve", "--rerun-linger", bad, "--quiet")
    out, err = proc.communicate(timeout=START_S)
    assert proc.returncode == 2 and "--rerun-linger: expected seconds >= 0" in err


def test_a_lingering_telemetry_serves_after_close_until_linger_ends_it():
    port = free_port()
    tel = Telemetry(SinkSpec("serve", grpc_port=port), announce=None, linger=True).start()
    try:
        assert tel.wait_ready(30) and tel.status.active
        stats = tel.close()
        assert stats.process_exit_code is None and tel.serving  # closed: every row logged, still serving
        assert _listening(port)
        assert tel.linger(0.0) == "timeout"
        assert not tel.serving and tel.process.exitcode == -9  # ended at once: nothing was left to save
        assert not _listening(port)
    finally:
        tel.stop_serving()


def test_a_telemetry_without_linger_stops_serving_at_close():
    port = free_port()
    tel = Telemetry(SinkSpec("serve", grpc_port=port), announce=None).start()
    assert tel.wait_ready(30)
    tel.close()
    assert not tel.serving and tel.linger(None) == "not serving"
    assert not _listening(port)


def test_a_saved_recording_never_lingers(tmp_path):
    tel = Telemetry(SinkSpec("save", path=tmp_path / "a.rrd"), announce=None, linger=True).start()
    assert tel.wait_ready(30)
    tel.close()
    assert not tel.serving and tel.process.exitcode == 0


def test_a_walk_run_from_code_does_not_leave_a_server_behind():
    """`simulate()` called by a script (a campaign, a test) with `--rerun serve` and no linger of its
    own: the server it made stops with the walk, instead of serving until the interpreter exits."""
    import argparse

    from controller.cli.fault_args import add_fault_args
    from controller.cli.sim_cmd import add_sim_args, simulate
    from controller.config import load_config

    port = free_port()
    p = argparse.ArgumentParser()
    add_sim_args(p)
    add_fault_args(p, world_only=True)
    args = p.parse_args(["--quiet", "--cycles", "0", "--rerun", "serve", "--rerun-port", str(port)])
    assert args.rerun_linger is None  # the flags' default: serve until Ctrl-C, had the command lingered
    summary = simulate(load_config(), args)
    assert summary["telemetry"]["sink_active"] and not _listening(port)
