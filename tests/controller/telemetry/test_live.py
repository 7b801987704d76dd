"""Rerun telemetry: what a saved recording holds, where servers listen, and that telemetry never
touches control (failing sinks, a stalled drain, odd data, a telemetry process that dies or hangs).

Runs drive the real Controller and FixedRateLoop against the kinematic fake backend, with a fake
"truth" provider standing in for the simulator.

No test judges how fast telemetry is (`bench telemetry` prints that): every wait is for a condition, bounded
by HANG_GUARD_S, which fails only when something hangs. The tests that start a telemetry process (or the
command line) are ``slow``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import tracemalloc
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from controller.backend import Command, GripperState, ImuSample, RobotState
from controller.cli.telemetry_args import add_rerun_args, telemetry_from_args, truth_from_ground_truth
from controller.runtime.loop import FixedRateLoop
from controller.telemetry import SinkSpec, Telemetry, TelemetryError, TelemetryWarning, TruthReading
from controller.terrain import HeightMap
from tests.net import free_port

from ..runtime.fakes import FakePlanner
from tests.waiting import HANG_GUARD_S, wait_for

from ..runtime.test_controller import DT, RATE_HZ, make

DETACH_AT_S = 0.6


class FakeTruth:
    """A simulator's truth, scripted: the lh gripper detaches at DETACH_AT_S, forces grow with time."""

    def __init__(self, backend) -> None:
        self.backend = backend
        self.calls = 0

    def __call__(self) -> TruthReading:
        self.calls += 1
        t = self.backend.t
        attached = np.array([True, t < DETACH_AT_S, True, True])
        feet = np.array([[0.14, 0.14, 0.0], [-0.14, 0.14, 0.0], [-0.14, -0.14, 0.0], [0.14, -0.14, 0.0]])
        return TruthReading(np.array([0.0, 0.0, 0.11]), np.array([0.0, 0.0, 0.0, 1.0]), feet,
                            np.tile([0.0, 0.0, 0.1 + t], (4, 1)), attached, 0.05 - 0.01 * t, 0.2 + 0.1 * t, 0.01)


class AlphaPlanner(FakePlanner):
    """The fake planner, with a momentum distribution factor alpha(t) along each swing, like RAMP's."""

    def plan(self, start, limb):
        plan = super().plan(start, limb)
        alpha = np.linspace(0.0, 1.0, len(plan.swing.joints_rad))
        return dataclasses.replace(plan, figures=dataclasses.replace(plan.figures, alpha=alpha))


def run_walk(model, on_cycle_factory=None, steps=2, seconds=4.0):
    """A short walk; returns (controller, backend, loop, telemetry or None)."""
    ctrl, backend, worker, _ = make(model, steps=steps, planner=AlphaPlanner(DT))
    loop = FixedRateLoop(RATE_HZ, paced=False)
    tel = on_cycle_factory(ctrl, backend, loop) if on_cycle_factory else None
    try:
        loop.run(backend, ctrl, max_cycles=int(seconds * RATE_HZ), on_cycle=tel.on_cycle if tel else None)
    finally:
        worker.close()
    return ctrl, backend, loop, tel


def temporal_rows(path: Path) -> tuple[dict[str, int], dict[str, int], dict[str, list]]:
    """Per entity: rows on the timelines, static rows, and the chunks themselves."""
    rows: dict[str, int] = defaultdict(int)
    static: dict[str, int] = defaultdict(int)
    chunks: dict[str, list] = defaultdict(list)
    for c in RrdReader(path).stream().to_chunks():
        (static if c.is_static else rows)[c.entity_path] += c.num_rows
        chunks[c.entity_path].append(c)
    return rows, static, chunks


def column(chunks, name: str) -> list:
    out: list = []
    for c in chunks:
        if c.is_static:
            continue
        b = c.to_record_batch()
        if name in b.schema.names:
            out.extend(b.column(name).to_pylist())
    return out


# ---------------------------------------------------------------------------------- the recording
@pytest.fixture(scope="module")
def saved_run(tmp_path_factory, model):
    path = tmp_path_factory.mktemp("rrd") / "walk.rrd"
    terrain = HeightMap.flat(1.0, 0.005)

    def factory(ctrl, backend, loop):
        return Telemetry(SinkSpec("save", path=path), controller=ctrl, loop=loop, truth=FakeTruth(backend),
                         terrain=terrain, announce=None).start()

    ctrl, backend, loop, tel = run_walk(model, factory)
    stats = tel.close(timeout_s=HANG_GUARD_S)
    return path, ctrl, backend, loop, stats


@pytest.mark.slow
def test_a_saved_recording_has_every_time_series_with_one_row_per_cycle(saved_run):
    path, ctrl, backend, loop, stats = saved_run
    n = loop.recorder.count
    assert n == len(backend.commands) and n > 200
    assert stats.rows_logged == n and stats.rows_dropped == 0 and stats.push_errors == 0
    rows, _, chunks = temporal_rows(path)
    for j in ("lf_yaw", "lf_pitch", "lf_knee", "lh_yaw", "rh_knee", "rf_knee"):
        assert rows[f"/joints/{j}"] == n, j
    for e in ("/imu/lin_acc_m_s2", "/imu/ang_acc_rad_s2", "/monitor/level", "/gait/phase",
              "/contact/max_force_n", "/stability/gia_margin_m_s2", "/momentum/rate_n"):
        assert rows[e] == n, e
    assert rows["/loop/timing_s"] == n - 1  # cycle k's timing arrives with cycle k+1
    ticks = sorted(column(chunks["/joints/lf_pitch"], "tick"))
    assert ticks == list(range(n))
    # setpoint vs measured: the setpoint is what was commanded in that cycle
    sp = np.array([v[0] for v in column(chunks["/joints/lh_pitch"], "Scalars:scalars")])
    assert np.allclose(np.sort(sp), np.sort([c.joint_pos_rad[4] for c in backend.commands]))
    limit = {tuple(v)[1] for v in column(chunks["/contact/max_force_n"], "Scalars:scalars")}
    assert limit == {0.9}
    thresholds = column(chunks["/imu/lin_acc_m_s2"], "Scalars:scalars")[0][1:]
    lim = ctrl.monitor.limits
    assert thresholds == [lim.lin_warn_m_s2, lim.lin_slow_m_s2, lim.lin_stop_m_s2]
    swing_cycles = sum(1 for c in column(chunks["/gait/phase"], "Scalars:scalars") if c == [3.0])
    assert rows["/plan/alpha"] == swing_cycles > 0  # only swing cycles carry alpha
    alpha = [v[0] for v in column(chunks["/plan/alpha"], "Scalars:scalars")]
    assert min(alpha) >= 0.0 and max(alpha) > 0.9


@pytest.mark.slow
def test_a_saved_recording_has_the_3d_scene_decimated_to_about_30_hz(saved_run):
    path, ctrl, backend, loop, _ = saved_run
    rows, static, _ = temporal_rows(path)
    duration_s = backend.t - 1.0 / RATE_HZ
    frames = rows["/world/hubrobo/base_pose"]
    assert abs(frames - duration_s * 30.0) <= 2
    assert rows["/world/hubrobo/joint_transforms"] == 12 * frames
    assert rows["/world/grippers"] == frames
    assert rows["/world/contacts/force_n"] == frames
    assert static["/world/terrain"] == 1
    assert static["/world/hubrobo/tf_static"] == 16
    assert static["/world/hubrobo/base_frame"] == 1
    assert static["/world/hubrobo/visual_geometries/lf_tibia/visual_0"] >= 1
    plans = sum(1 for t in ctrl.machine.transitions if t.target.value == "release")
    assert plans == 2
    for e in ("/world/plan/swing_path", "/world/plan/regression_plane", "/world/plan/foothold", "/log/plan"):
        assert rows[e] == plans, e
    assert rows["/world/detachments"] == 1  # lh let go once


@pytest.mark.slow
def test_a_saved_recording_has_the_text_log(saved_run):
    path, ctrl, *_ = saved_run
    rows, _, chunks = temporal_rows(path)
    assert rows["/log/gait"] == len(ctrl.machine.transitions) > 0
    texts = [t[0] for t in column(chunks["/log/gait"], "TextLog:text")]
    assert any("swing -> grasp" in t for t in texts)
    faults = [t[0] for t in column(chunks["/log/faults"], "TextLog:text")]
    assert any("DETACHMENT: lh" in t for t in faults)


# ---------------------------------------------------------------------------------- sinks
def _listeners(port: int) -> set[str]:
    """Local addresses in LISTEN state on ``port`` (IPv4 and IPv6), from /proc/net/tcp*."""
    found: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            local, state = parts[1], parts[3]
            addr, p = local.split(":")
            if int(p, 16) == port and state == "0A":
                found.add(addr)
    return found


@pytest.mark.slow
def test_serve_listens_on_127_0_0_1_only_and_prints_the_url():
    port = free_port()
    said: list[str] = []
    tel = Telemetry(SinkSpec("serve", grpc_port=port), announce=said.append).start()
    try:
        assert tel.wait_ready(HANG_GUARD_S)
        assert tel.status.active
        wait_for(lambda: _listeners(port), f"a listener on port {port}")  # the server binds after ready
        assert _listeners(port) == {"0100007F"}  # 127.0.0.1, nothing on 0.0.0.0 or ::
        assert tel.url == f"rerun+http://127.0.0.1:{port}/proxy"
        assert any(tel.url in s for s in said)
    finally:
        tel.close(timeout_s=HANG_GUARD_S)


@pytest.mark.slow
def test_connect_to_a_closed_port_warns_quickly_and_leaves_control_unchanged(model):
    _, plain, _, _ = run_walk(model)
    port = free_port()  # nobody listens here

    def factory(ctrl, backend, loop):
        return Telemetry(SinkSpec("connect", url=f"rerun+http://127.0.0.1:{port}/proxy"), controller=ctrl,
                         loop=loop, truth=FakeTruth(backend), announce=None).start()

    with pytest.warns(TelemetryWarning, match="no viewer answers"):
        _, backend, loop, tel = run_walk(model, factory)
        stats = tel.close(timeout_s=HANG_GUARD_S)
    assert not stats.sink_active and stats.rows_discarded == loop.recorder.count
    assert len(backend.commands) == len(plain.commands)
    for a, b in zip(backend.commands, plain.commands):
        assert np.array_equal(a.joint_pos_rad, b.joint_pos_rad) and a.grippers == b.grippers


def test_connect_to_a_closed_port_is_decided_by_a_probe_without_reruns_blocking_connect():
    """Why the warning comes quickly: a TCP probe finds nobody listening, and rerun's own connect (which
    would block ~5 s before giving up) is never called."""
    from controller.telemetry.sinks import open_sink

    class Recording:  # a recording whose connect must not be reached
        def connect_grpc(self, url):
            raise AssertionError("rerun's blocking connect was called for a port nobody listens on")

        def set_sinks(self, *sinks):
            raise AssertionError("a sink was attached for a port nobody listens on")

    port = free_port()
    status = open_sink(Recording(), SinkSpec("connect", url=f"rerun+http://127.0.0.1:{port}/proxy"))
    assert not status.active
    assert any("no viewer answers" in w for w in status.warnings)


@pytest.mark.slow
def test_spawn_without_a_display_is_a_warning(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.warns(TelemetryWarning, match="spawn|display|viewer"):
        tel = Telemetry(SinkSpec("spawn", grpc_port=free_port()), announce=None).start()
        assert tel.wait_ready(HANG_GUARD_S)
        stats = tel.close(timeout_s=HANG_GUARD_S)
    assert not stats.sink_active


@pytest.mark.slow
def test_save_to_an_unwritable_path_is_a_warning(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.warns(TelemetryWarning):
        tel = Telemetry(SinkSpec("save", path=blocker / "sub" / "run.rrd"), announce=None).start()
        stats = tel.close(timeout_s=HANG_GUARD_S)
    assert not stats.sink_active


# ---------------------------------------------------------------------------------- the ring
def _state(t: float, q: np.ndarray | None = None) -> RobotState:
    q = np.zeros(12) if q is None else q
    return RobotState(t, q, np.zeros(12), np.zeros(12), ImuSample(np.zeros(3), np.zeros(3)), (GripperState.HOLDING,) * 4)


@pytest.mark.slow
def test_a_stalled_drain_drops_newest_rows_counts_them_and_keeps_memory_bounded(tmp_path):
    tel = Telemetry(SinkSpec("save", path=tmp_path / "stalled.rrd"), capacity=64, batch_period_s=60.0,
                    announce=None).start()
    assert tel.wait_ready(HANG_GUARD_S)
    cmd = Command(np.zeros(12))
    tel.on_cycle(0, _state(0.0), cmd)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(1, 5000):
        tel.on_cycle(k, _state(k * 0.002), cmd)
    grown = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(before, "filename"))
    tracemalloc.stop()
    assert grown < 64_000  # the states built above come and go; the ring itself does not grow
    assert tel.ring.pending == 64 and tel.ring.dropped == 5000 - 64
    with pytest.warns(TelemetryWarning, match="dropped 4936 of 5000"):
        stats = tel.close(timeout_s=HANG_GUARD_S)
    assert stats.rows_logged == 64 and stats.rows_dropped == 4936
    rows, _, chunks = temporal_rows(tmp_path / "stalled.rrd")
    assert sorted(column(chunks["/joints/lf_yaw"], "tick")) == list(range(64))  # the oldest were kept


@pytest.mark.slow
def test_push_never_raises_on_odd_data_and_nan_is_logged_as_nan(tmp_path):
    path = tmp_path / "odd.rrd"
    tel = Telemetry(SinkSpec("save", path=path), announce=None).start()
    cmd = Command(np.zeros(12))
    q = np.zeros(12)
    q[3] = np.nan
    tel.on_cycle(0, _state(0.0, q), cmd)
    tel.on_cycle(1, _state(0.002, np.full(12, np.inf)), cmd)
    tel.on_cycle(2, _state(0.004, np.zeros(11)), cmd)  # wrong length
    tel.on_cycle(3, RobotState(0.006, None, None, None, None, ()), cmd)  # type: ignore[arg-type]
    tel.on_cycle(4, _state(float("nan")), cmd)  # no usable time: skipped, not a crash
    tel.on_cycle(5, _state(0.010), Command(np.full(12, np.nan)))
    with pytest.warns(TelemetryWarning, match="could not be recorded"):
        stats = tel.close(timeout_s=HANG_GUARD_S)
    assert stats.push_errors == 2
    rows, _, chunks = temporal_rows(path)
    assert rows["/joints/lh_yaw"] == 3  # cycles 0, 1, 5
    values = column(chunks["/joints/lh_yaw"], "Scalars:scalars")
    assert any(np.isnan(v[1]) for v in values)


# ---------------------------------------------------------------------------------- flags and bench
def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_rerun_args(p)
    return p.parse_args(list(argv))


@pytest.mark.slow
def test_flags_default_off_and_a_save_without_a_path_is_an_error(tmp_path):
    assert telemetry_from_args(_args()) is None
    with pytest.raises(TelemetryError, match="--rerun-path"):
        telemetry_from_args(_args("--rerun", "save"))
    with pytest.raises(TelemetryError, match="--rerun-url"):
        telemetry_from_args(_args("--rerun", "connect"))
    tel = telemetry_from_args(_args("--rerun", "save", "--rerun-path", str(tmp_path / "a.rrd")), announce=None)
    assert tel is not None and tel.spec.bind_ip == "127.0.0.1"
    tel.close(timeout_s=HANG_GUARD_S)
    assert (tmp_path / "a.rrd").stat().st_size > 0


def test_save_takes_a_path_ending_in_rrd_right_after_it_and_nothing_else(capsys):
    """`--rerun save run.rrd`, as Rerun's own scripts write `--save PATH`; `--rerun-path` stays."""
    a = _args("--rerun", "save", "run.rrd")
    assert (a.rerun, a.rerun_path) == ("save", Path("run.rrd"))
    a = _args("--rerun", "save", "--rerun-path", "out/x.rrd")
    assert (a.rerun, a.rerun_path) == ("save", Path("out/x.rrd"))
    assert _args("--rerun", "web").rerun == "web"
    for argv, why in ((("--rerun", "save", "notes.txt"), "ending in .rrd"),
                      (("--rerun", "web", "run.rrd"), "after 'web'"),
                      (("--rerun", "save", "a.rrd", "b.rrd"), "only `--rerun save PATH.rrd`"),
                      (("--rerun", "bogus"), "invalid mode 'bogus'")):
        with pytest.raises(SystemExit):
            _args(*argv)
        assert why in capsys.readouterr().err


def test_the_ground_truth_adapter_reads_plain_attributes():
    class Sample:
        base_pos_m = np.zeros(3)
        base_quat_xyzw = np.array([0, 0, 0, 1.0])
        feet_m = np.zeros((4, 3))
        hold_force_n = np.ones((4, 3))
        contact_force_n = np.ones((4, 3))
        attached = np.ones(4, bool)
        gia_margin_m_s2 = 0.1
        max_hold_force_n = 0.5
        com_acc_m_s2 = np.array([0.0, 3.0, 4.0])
        hold_peak_n = np.full(4, 0.25)
        detachments = np.array([0.0, 1.0, 0.0, 0.0])
        detach_force_n = np.array([0.0, 1.2, 0.0, 0.0])
        detach_injected = np.zeros(4)

    class GT:
        latest = Sample()

    r = truth_from_ground_truth(GT(), 2.0)()
    assert r is not None and r.momentum_rate_n == 10.0 and np.all(r.foot_force_n == 2.0)
    assert r.hold_force_n.tolist() == [0.25] * 4 and r.detachments.tolist() == [0, 1, 0, 0]


@pytest.mark.slow
def test_bench_telemetry_reports_push_cost_and_drain_throughput():
    out = subprocess.run([sys.executable, "-m", "controller.cli", "bench", "telemetry", "--json", "--rows", "300"],
                         capture_output=True, text=True, timeout=2 * HANG_GUARD_S)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    # what the figures mean, not how fast this machine is: ordered percentiles of real costs ...
    assert 0 < r["push_p50_s"] <= r["push_p99_s"] <= r["push_max_s"] < float("inf")
    # ... every row logged (300 rows never fill the 8192-row ring, however slow the drain) ...
    assert r["rows_logged"] == 300 and r["rows_dropped"] == 0 and r["file_bytes"] > 0
    # ... and a drain rate that is the batch size over the measured time per batch
    assert r["drain_batch_rows"] == 500 and r["drain_batch_s"] > 0
    assert r["drain_rows_per_s"] == pytest.approx(r["drain_batch_rows"] / r["drain_batch_s"], rel=1e-9)


@pytest.mark.slow
def test_bench_loop_telemetry_compare_reports_interleaved_runs_their_medians_and_ratios(tmp_path, capsys):
    from controller.cli import main

    path = tmp_path / "compare.rrd"
    assert main(["bench", "loop", "--json", "--seconds", "1", "--telemetry-compare", str(path), "--repeat", "2"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(r["without_telemetry"]) == len(r["with_telemetry"]) == 2
    for a, b in zip(r["without_telemetry"], r["with_telemetry"]):
        assert a["rerun"] == "off" and a["telemetry"] is None
        # every row the run pushed is in the file, however many cycles this host managed in its second
        t = b["telemetry"]
        assert b["rerun"] == "save" and t["rows_logged"] == t["rows_pushed"] > 0 and t["rows_dropped"] == 0
    for k in ("compute_p50_s", "compute_p99_s", "lateness_p99_s", "overrun_fraction"):
        lo, hi = sorted(x[k] for x in r["without_telemetry"])
        assert r["median_without"][k] == pytest.approx((lo + hi) / 2)
        a, b = r["median_without"][k], r["median_with"][k]
        assert r["ratios"][k] is None if a == 0 else r["ratios"][k] == pytest.approx(b / a)
    rows, _, _ = temporal_rows(path)  # the last run's recording
    assert rows["/joints/lf_yaw"] == r["with_telemetry"][-1]["telemetry"]["rows_logged"]
    assert main(["bench", "loop", "--seconds", "1", "--telemetry-compare", str(path), "--rerun", "save",
                 "--rerun-path", str(path)]) == 2
    assert "drop --rerun" in capsys.readouterr().err


@pytest.mark.slow
def test_time_series_can_be_decimated_while_every_gait_event_is_still_logged(tmp_path, model):
    """At 100 Hz of a 200 Hz loop the recording holds every second cycle's numbers, and the text log
    still has every transition (events are taken every cycle)."""
    path = tmp_path / "decimated.rrd"

    def factory(ctrl, backend, loop):
        return Telemetry(SinkSpec("save", path=path), controller=ctrl, loop=loop, announce=None,
                         series_hz=RATE_HZ / 2).start()

    ctrl, backend, loop, tel = run_walk(model, factory)
    stats = tel.close(timeout_s=HANG_GUARD_S)
    n = loop.recorder.count
    rows, _, chunks = temporal_rows(path)
    assert rows["/joints/lf_pitch"] == (n + 1) // 2
    assert sorted(column(chunks["/joints/lf_pitch"], "tick")) == list(range(0, n, 2))
    assert rows["/log/gait"] == len(ctrl.machine.transitions)
    assert stats.rows_dropped == 0


# ---------------------------------------------------------------------------------- the telemetry process
class KillAt:
    """Passes cycles to the telemetry; at cycle ``k`` (once the process has logged rows) kills it."""

    def __init__(self, tel: Telemetry, k: int) -> None:
        self.tel, self.k = tel, k

    def on_cycle(self, k, state, command) -> None:
        if k == self.k:
            wait_for(lambda: self.tel.stats().rows_logged > 0, "the telemetry process's first logged rows")
            os.kill(self.tel.process.pid, signal.SIGKILL)
        self.tel.on_cycle(k, state, command)


@pytest.mark.slow
def test_a_killed_telemetry_process_leaves_the_loop_running_and_the_stats_honest(tmp_path, model):
    _, plain, _, _ = run_walk(model)
    made: list[Telemetry] = []

    def factory(ctrl, backend, loop):
        tel = Telemetry(SinkSpec("save", path=tmp_path / "killed.rrd"), controller=ctrl, loop=loop,
                        truth=FakeTruth(backend), announce=None).start()
        assert tel.wait_ready(HANG_GUARD_S)
        made.append(tel)
        return KillAt(tel, 150)

    with pytest.warns(TelemetryWarning) as caught:
        _, backend, loop, _ = run_walk(model, factory)
        stats = made[0].close(timeout_s=HANG_GUARD_S)
    texts = [str(w.message) for w in caught]
    assert len(texts) == 1 and "ended unexpectedly (exit code -9)" in texts[0], texts
    assert len(backend.commands) == len(plain.commands)  # the loop ran every cycle, as without telemetry
    for a, b in zip(backend.commands, plain.commands):
        assert np.array_equal(a.joint_pos_rad, b.joint_pos_rad)
    offered = loop.recorder.count
    assert stats.rows_pushed == offered and stats.push_errors == 0
    assert offered > 300 and 0 < stats.rows_logged <= 150 and stats.rows_dropped >= offered - 150
    assert stats.rows_logged + stats.rows_discarded + stats.rows_dropped == offered
    assert not stats.sink_active and stats.process_exit_code == -9


@pytest.mark.slow
def test_a_stuck_telemetry_process_is_given_up_on_at_close_within_the_timeout(tmp_path):
    """A stopped telemetry process never finishes its file: close() waits the timeout it is given (the
    warning names it), then kills the process (SIGKILL: a stopped process takes nothing else) and counts
    what it did not log as dropped."""
    tel = Telemetry(SinkSpec("save", path=tmp_path / "stuck.rrd"), announce=None).start()
    assert tel.wait_ready(HANG_GUARD_S)
    os.kill(tel.process.pid, signal.SIGSTOP)
    cmd = Command(np.zeros(12))
    for k in range(100):
        tel.on_cycle(k, _state(k * 0.002), cmd)
    with pytest.warns(TelemetryWarning, match="did not finish within 1 s and was stopped") as caught:
        stats = tel.close(timeout_s=1.0)
    assert len(caught) == 1
    assert stats.rows_pushed == 100 and stats.rows_logged + stats.rows_dropped == 100
    assert not tel.process.is_alive() and tel.process.exitcode == -signal.SIGKILL
    assert not stats.sink_active


@pytest.mark.slow
def test_an_event_that_cannot_cross_to_the_telemetry_process_is_one_warning_and_the_file_still_finishes(tmp_path):
    from controller.telemetry.ring import Event

    path = tmp_path / "link.rrd"
    tel = Telemetry(SinkSpec("save", path=path), batch_period_s=0.05, announce=None).start()
    assert tel.wait_ready(HANG_GUARD_S)
    cmd = Command(np.zeros(12))
    for k in range(20):
        tel.on_cycle(k, _state(k * 0.002), cmd)
    # the first 20 rows are vouched for and logged: wait for the telemetry process to say so
    wait_for(lambda: tel.stats().rows_logged >= 20, "the first 20 rows logged")
    assert tel.stats().rows_logged == 20
    tel.events.put(Event(20, 0.04, "plan_error", lambda: None))  # a lambda does not pickle
    for k in range(20, 40):
        tel.on_cycle(k, _state(k * 0.002), cmd)
    # the link fails on the batch that carries the lambda, whether its timer or close() sends it; rows
    # 20-39 come after that event, so none of them is ever vouched for
    with pytest.warns(TelemetryWarning, match="telemetry link failed") as caught:
        stats = tel.close(timeout_s=HANG_GUARD_S)
    assert len(caught) == 1
    assert stats.rows_logged == 20 and stats.rows_dropped == 20
    rows, _, _ = temporal_rows(path)  # a complete file with what was logged
    assert rows["/joints/lf_yaw"] == stats.rows_logged


def test_a_plan_crosses_to_the_telemetry_process_without_its_joint_setpoints(model):
    """The logger reads a plan's swing path, plane, figures and planned base pose; the joint angles and
    rates at the control rate (most of a plan's bytes) stay in the loop's process."""
    import pickle

    from controller.telemetry.live import _for_logging
    from controller.telemetry.ring import Event

    from controller.planning.step import StanceState

    joints = model.ik(model.nominal_feet_base(0.14, 0.14, 0.11))
    plan = AlphaPlanner(DT).plan(StanceState(np.zeros(3), np.array([0, 0, 0, 1.0]), joints, np.zeros((4, 3))), "lh")
    sent = _for_logging(Event(3, 0.5, "plan", plan)).payload
    for traj, orig in ((sent.swing, plan.swing), (sent.base_move, plan.base_move)):
        assert traj.joints_rad.size == 0 and traj.joint_vel_rad_s.size == 0
        assert traj.duration_s == orig.duration_s and traj.dt_s == orig.dt_s
        np.testing.assert_array_equal(traj.base_pos_m, orig.base_pos_m)
        np.testing.assert_array_equal(traj.base_quat_xyzw, orig.base_quat_xyzw)
    np.testing.assert_array_equal(sent.swing_path_world_m, plan.swing_path_world_m)
    np.testing.assert_array_equal(sent.figures.alpha, plan.figures.alpha)
    assert sent.plane_normal is plan.plane_normal and sent.foothold_world_m is plan.foothold_world_m
    assert len(pickle.dumps(sent)) < 0.5 * len(pickle.dumps(plan))
    other = Event(3, 0.5, "monitor", "x")
    assert _for_logging(other) is other
