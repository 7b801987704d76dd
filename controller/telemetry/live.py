"""Live telemetry: the loop's ``on_cycle`` hook and the thread that drains it into Rerun.

The hook copies plain numbers into a preallocated :class:`~controller.telemetry.ring.TelemetryRing`
(a few microseconds, no locks, no I/O, never raises); rare things (phase changes, monitor decisions,
new plans, faults) go to a bounded event queue. A daemon thread wakes every ``batch_period_s``, drains
what is there and logs it with ``send_columns``. A full ring drops telemetry rows, never cycles.
"""

from __future__ import annotations

import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from controller.backend import Command, RobotState
from controller.robot.describe import URDF_PATH
from controller.telemetry import layout as L
from controller.telemetry.layout import TruthProvider
from controller.telemetry.logger import RerunLogger, Thresholds
from controller.telemetry.ring import Event, EventQueue, TelemetryRing
from controller.telemetry.sinks import SinkSpec, SinkStatus, open_sink
from controller.terrain import HeightMap

COST_SAMPLES = 1 << 16


@dataclass(frozen=True)
class TelemetryStats:
    """How telemetry fared: rows pushed, logged and dropped, push cost, the sink's outcome."""

    rows_pushed: int
    rows_logged: int
    rows_dropped: int  # ring full (the thread or the sink fell behind)
    rows_discarded: int  # drained while no sink was active (a failed sink)
    events_dropped: int
    push_errors: int
    push_cost_p50_s: float
    push_cost_p99_s: float
    push_cost_max_s: float
    sink_active: bool
    warnings: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class Telemetry:
    """One run's telemetry. Create, :meth:`start`, pass :attr:`on_cycle` to the loop, :meth:`close`.

    ``controller`` is read (never written) by the hook in the loop thread: phase, step, monitor, plan,
    tau, time scale. ``loop`` (a FixedRateLoop) gives the timing of each cycle. ``truth`` is an optional
    :data:`TruthProvider`, called in the loop thread, for what only a simulator knows.
    """

    def __init__(self, spec: SinkSpec, *, controller: Any = None, loop: Any = None,
                 truth: TruthProvider | None = None, terrain: HeightMap | None = None,
                 thresholds: Thresholds | None = None, joint_names: tuple[str, ...] | None = None,
                 limbs: tuple[str, ...] = ("lf", "lh", "rh", "rf"), urdf_path: Path = URDF_PATH,
                 capacity: int = 8192, batch_period_s: float = 0.1, rate_3d_hz: float = 30.0,
                 app_id: str = "astroclimb", announce: Callable[[str], None] | None = print,
                 feet_from_model: bool = True, series_hz: float | None = None) -> None:
        self.spec = spec
        loop_hz = float(getattr(loop, "rate_hz", 0.0) or 0.0)
        # time series every this many cycles (events are still taken every cycle): logging all 500 Hz
        # rows costs the drain thread interpreter time the loop then misses
        self._every = max(1, int(round(loop_hz / series_hz))) if series_hz and loop_hz else 1
        self.controller = controller
        self.loop = loop
        self.truth = truth
        self.terrain = terrain
        self.urdf_path = Path(urdf_path)
        self.batch_period_s = batch_period_s
        self.rate_3d_hz = rate_3d_hz
        self.app_id = app_id
        self._announce = announce
        self.limbs = limbs
        if thresholds is None:
            mon = getattr(controller, "monitor", None)
            lim = getattr(mon, "limits", None)
            thresholds = Thresholds(
                (lim.lin_warn_m_s2, lim.lin_slow_m_s2, lim.lin_stop_m_s2) if lim else (np.nan,) * 3,
                (lim.ang_warn_rad_s2, lim.ang_slow_rad_s2, lim.ang_stop_rad_s2) if lim else (np.nan,) * 3,
                0.9)
        self.thresholds = thresholds
        self._joint_names = joint_names
        self._feet_from_model = feet_from_model
        self.ring = TelemetryRing(capacity, L.WIDTH)
        self.events = EventQueue()
        self._costs = np.zeros(COST_SAMPLES)
        self._n_cost = 0
        self.push_errors = 0
        self.first_push_error = ""
        self.rows_discarded = 0
        self.status = SinkStatus()
        self._warnings: list[str] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._closed = False
        self._rec: Any = None
        self._logger: RerunLogger | None = None
        # what the hook has seen, to queue only changes
        self._n_transitions = 0
        self._n_monitor = 0
        self._n_plan_errors = 0
        self._plan: Any = None
        self._faults: tuple = ()
        self._gcode = L.GRIPPER_CODES
        self._pcode = L.PHASE_CODES
        self._clock = time.perf_counter

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Telemetry":
        """Open the recording and the sink (network sinks in the thread) and start draining."""
        import rerun as rr

        if self._thread is not None:
            return self
        self._rec = rr.RecordingStream(self.app_id, make_default=False, make_thread_default=False)
        if not self.spec.blocking:
            self._open_sink()
        self._thread = threading.Thread(target=self._run, name="astroclimb-telemetry", daemon=True)
        self._thread.start()
        return self

    def wait_ready(self, timeout_s: float = 10.0) -> bool:
        """Wait until the sink is open (or has failed) and the static scene is logged."""
        return self._ready.wait(timeout_s)

    def close(self, timeout_s: float = 10.0) -> TelemetryStats:
        """Drain what is left, flush and finish the sink (a saved file is complete afterwards)."""
        if not self._closed:
            self._closed = True
            self._stop.set()
            if self._thread is not None:
                self._thread.join(timeout_s)
                if self._thread.is_alive():
                    self._warn(f"rerun: telemetry thread still busy after {timeout_s:.0f} s; recording may be incomplete")
            rec = self._rec
            if rec is not None and self.status.active and (self._thread is None or not self._thread.is_alive()):
                try:
                    rec.flush(timeout_sec=timeout_s)
                    if self.spec.mode in ("save", "connect", "spawn"):
                        rec.disconnect()  # finishes the file (footer) or the stream
                except Exception as exc:
                    self._warn(f"rerun: flushing the recording failed ({exc})")
        return self.stats()

    def __enter__(self) -> "Telemetry":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def url(self) -> str | None:
        return self.status.url

    def stats(self) -> TelemetryStats:
        n = min(self._n_cost, COST_SAMPLES)
        c = self._costs[:n]
        return TelemetryStats(
            rows_pushed=self.ring.write, rows_logged=self._logger.rows_logged if self._logger else 0,
            rows_dropped=self.ring.dropped, rows_discarded=self.rows_discarded,
            events_dropped=self.events.dropped, push_errors=self.push_errors,
            push_cost_p50_s=float(np.percentile(c, 50)) if n else 0.0,
            push_cost_p99_s=float(np.percentile(c, 99)) if n else 0.0,
            push_cost_max_s=float(c.max()) if n else 0.0,
            sink_active=self.status.active, warnings=tuple(self._warnings))

    # ------------------------------------------------------------------ the loop's side
    def on_cycle(self, k: int, state: RobotState, command: Command) -> None:
        """Copy this cycle's numbers into the ring. Never blocks, never raises."""
        t0 = self._clock()
        try:
            row = self.ring.slot() if k % self._every == 0 else None
            c = self.controller
            if row is not None:
                row[L.TICK] = k
                row[L.T_S] = state.t_s
                row[L.Q_MEAS] = state.joint_pos_rad
                row[L.Q_CMD] = command.joint_pos_rad
                g, code = state.grippers, self._gcode
                row[26] = code[g[0]]
                row[27] = code[g[1]]
                row[28] = code[g[2]]
                row[29] = code[g[3]]
                if c is not None:
                    m = c.machine
                    row[L.PHASE] = self._pcode[m.phase]
                    row[L.STEP] = m.step
                    mon = c.monitor
                    row[L.MON_LIN] = mon.lin_acc_m_s2
                    row[L.MON_ANG] = mon.ang_acc_rad_s2
                    row[L.MON_LEVEL] = mon.level
                    row[L.TIME_SCALE] = c.time_scale
                    row[L.TAU_S] = c.tau_s
                rec = self.loop.recorder if self.loop is not None else None
                if rec is not None:
                    row[L.LATENESS_PREV_S] = rec.last_lateness_s()
                    row[L.COMPUTE_PREV_S] = rec.last_compute_s()
                tr = self.truth() if self.truth is not None else None
                if tr is not None:
                    row[L.TRUTH_VALID] = 1.0
                    row[L.BASE_POS] = tr.base_pos_m
                    row[L.BASE_QUAT] = tr.base_quat_xyzw
                    row[L.FEET] = np.ravel(tr.feet_m)
                    row[L.FOOT_FORCE] = np.ravel(tr.foot_force_n)
                    row[L.ATTACHED] = tr.attached
                    row[L.GIA_MARGIN] = tr.gia_margin_m_s2
                    row[L.MAX_FORCE] = tr.max_hold_force_n
                    row[L.MOMENTUM_RATE] = tr.momentum_rate_n
                else:
                    row[L.TRUTH_VALID] = 0.0
                self.ring.commit()
            if c is not None:
                self._queue_events(k, state, c)
            elif state.faults and state.faults != self._faults:
                self._faults = state.faults
                for f in state.faults:
                    self.events.put(Event(k, state.t_s, "fault", f"{f.device}: {f.kind}: {f.message}"))
        except Exception as exc:  # telemetry must never take the loop down
            self.push_errors += 1
            if not self.first_push_error:
                self.first_push_error = f"{type(exc).__name__}: {exc}"
        i = self._n_cost
        self._costs[i % COST_SAMPLES] = self._clock() - t0
        self._n_cost = i + 1

    def _queue_events(self, k: int, state: RobotState, c: Any) -> None:
        t = state.t_s
        tr = c.machine.transitions
        if len(tr) != self._n_transitions:
            for x in tr[self._n_transitions:]:
                self.events.put(Event(k, x.t_s, "transition", x))
            self._n_transitions = len(tr)
        ev = c.monitor.events
        if len(ev) != self._n_monitor:
            for x in ev[self._n_monitor:]:
                self.events.put(Event(k, x.t_s, "monitor", x))
            self._n_monitor = len(ev)
        if c.plan is not self._plan:
            self._plan = c.plan
            if c.plan is not None:
                self.events.put(Event(k, t, "plan", c.plan))
        errs = getattr(c, "plan_errors", ())
        if len(errs) != self._n_plan_errors:
            for x in errs[self._n_plan_errors:]:
                self.events.put(Event(k, t, "plan_error", x))
            self._n_plan_errors = len(errs)
        if state.faults and state.faults != self._faults:
            for f in state.faults:
                self.events.put(Event(k, t, "fault", f"{f.device}: {f.kind}: {f.message}"))
        self._faults = state.faults

    # ------------------------------------------------------------------ the thread's side
    def _open_sink(self) -> None:
        self.status = open_sink(self._rec, self.spec)
        for msg in self.status.messages:
            self._say(msg)
        for w in self.status.warnings:
            self._warn(w)

    def _run(self) -> None:
        try:
            if self.spec.blocking:
                self._open_sink()
            if self.status.active:
                self._setup_logger()
        except Exception as exc:
            self.status.active = False
            self._warn(f"rerun: telemetry setup failed ({type(exc).__name__}: {exc}); telemetry off")
        finally:
            self._ready.set()
        buf = np.empty((self.ring.capacity, self.ring.width))
        while True:
            stopping = self._stop.wait(self.batch_period_s)
            while True:
                n = self.ring.drain(buf)
                last_tick = int(buf[n - 1, L.TICK]) if n and np.isfinite(buf[n - 1, L.TICK]) else -1
                events = self.events.take_until(last_tick if not stopping else 1 << 62)
                if n == 0 and not events:
                    break
                self._log(buf[:n], events)
                if n < len(buf):
                    break
            if stopping:
                break
        if self.push_errors:
            self._warn(f"rerun: {self.push_errors} telemetry rows could not be recorded (first: {self.first_push_error})")
        if self.ring.dropped:
            self._warn(f"rerun: dropped {self.ring.dropped} of {self.ring.write + self.ring.dropped} telemetry rows "
                       "(the viewer or sink fell behind); control cycles were not affected")

    def _setup_logger(self) -> None:
        model = None
        names = self._joint_names
        if self._feet_from_model or names is None:
            from controller.robot.model import RobotModel
            m = RobotModel(self.urdf_path)
            names = names or tuple(m.joint_names)
            model = m if self._feet_from_model else None
        initial = getattr(self.controller, "initial", None)
        base = (initial.base_pos_m, initial.base_quat_xyzw) if initial is not None else None
        self._logger = RerunLogger(self._rec, names, self.limbs, self.thresholds, self.urdf_path,
                                   self.rate_3d_hz, model, base)
        self._logger.log_static(self.terrain)

    def _log(self, rows: np.ndarray, events: list[Event]) -> None:
        if not self.status.active or self._logger is None:
            self.rows_discarded += len(rows)
            return
        try:
            self._logger.log_batch(rows, events, self.ring.dropped)
        except Exception as exc:
            self.rows_discarded += len(rows)
            self._warn(f"rerun: logging a batch failed ({type(exc).__name__}: {exc})", once=True)

    def _say(self, msg: str) -> None:
        if self._announce is not None:
            self._announce(msg)

    def _warn(self, msg: str, once: bool = False) -> None:
        if once and msg in self._warnings:
            return
        self._warnings.append(msg)
        warnings.warn(msg, TelemetryWarning, stacklevel=2)


class TelemetryWarning(UserWarning):
    """A telemetry sink or batch failed; the run goes on without it."""
