"""`astroclimb bench soak`: hours of walking, proven: does anything grow while the robot walks?

A robot that walks for an hour runs the same loop a million times. What one gait cycle cannot show is
what grows: memory (the loop runs with the garbage collector off), open files, threads, the loop's
compute time, telemetry rows dropped. The soak walks ``sim`` for ``--cycles`` gait cycles (and ``hil`` for
``--hil-cycles``) with every part in its own process as on the robot (the loop and the controller; the
planner; the world; telemetry with ``--rerun-save``) and samples each process at every gait-cycle
boundary, from a thread of its own (never in the loop's cycle): RSS, open file descriptors and threads
from ``/proc``, and the loop's compute times of the cycle just ended, read from the loop's own recorder
before its 131,072-cycle ring wraps (a gait cycle is ~7,000 control cycles), so the statistics per gait
cycle are kept outside it.

The walk needs ground: a gait cycle advances one stride (8 cm), and the config's 1.28 m terrain is left
after ~6 cycles. The soak's terrain is sized to the walk (a square of the stride times the cycles, plus a
margin each side; its memory, ``terrain_mb``, is given apart: each process holds a copy) and the robot
spawns near its back edge, facing across it.

Figures (``--json``): ``rss_growth_mb`` is the largest growth over the processes from gait cycle 5 (after
warm-up: imports, compiled kernels, the first plans) to the last; ``fd_growth`` and ``thread_growth``
likewise, from the end of the first gait cycle (a multiprocessing queue starts its feeder thread at the
first plan request); ``compute_p99_first_s`` and ``compute_p99_last_s`` are the loop's compute
p99 over the first and the last gait cycle; ``telemetry_rows_dropped``.
"""

from __future__ import annotations

import argparse
import math
import os
import queue
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from controller.cli.common import add_config_arg, add_json_arg, config_of, emit
from controller.errors import ConfigError

WARM_UP_CYCLES = 5  # gait cycles before memory growth is counted (imports, compiled kernels, first plans)
TERRAIN_MARGIN_M = 0.4  # ground beyond the stance at each end of the walk (the stance spans +-0.14 m)
PAGE_MB = 1.0 / 1024.0  # /proc gives kB


@dataclass(frozen=True)
class ProcessSample:
    """One process at one gait-cycle boundary (``cycle`` 0: when the walk starts)."""

    cycle: int
    rss_mb: float
    fds: int
    threads: int


@dataclass(frozen=True)
class CycleFigures:
    """The loop during one gait cycle: its control cycles' compute times (the controller's update, a
    deterministic plan wait excluded), and the loop's overruns in it (only a paced loop overruns)."""

    cycle: int
    sim_t_s: float
    control_cycles: int
    compute_p50_s: float
    compute_p99_s: float
    compute_max_s: float
    over_period: int  # control cycles whose compute alone exceeded the control period
    overruns: int


def read_process(pid: int) -> tuple[float, int, int] | None:
    """(RSS MB, open fds, threads) of a live process from /proc, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            status = f.read()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    rss_kb = threads = 0
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
        elif line.startswith("Threads:"):
            threads = int(line.split()[1])
    return rss_kb * PAGE_MB, fds, threads


class Sampler:
    """Samples the walk's processes at each gait-cycle boundary, on a thread of its own.

    The loop's per-cycle hook calls :meth:`mark` at a boundary (one queue put); everything else, the
    /proc reads and the statistics over the recorder, happens here, off the loop's cycle."""

    def __init__(self, recorder: Any, period_s: float) -> None:
        self.recorder = recorder
        self.period_s = period_s
        self.pids: dict[str, int] = {}
        self.samples: dict[str, list[ProcessSample]] = {}
        self.cycles: list[CycleFigures] = []
        self.gone: dict[str, int] = {}  # process -> the gait cycle at which it was first found gone
        self._marks: "queue.SimpleQueue[tuple[int, int, float, int] | None]" = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="astroclimb-soak-sampler", daemon=True)
        self._last_k = 0

    def watch(self, name: str, pid: int | None) -> None:
        if pid is not None:
            self.pids[name] = pid
            self.samples.setdefault(name, [])

    def start(self) -> None:
        self._thread.start()

    def mark(self, cycle: int, k: int, sim_t_s: float, overruns: int) -> None:
        """Gait cycle ``cycle`` ended at control cycle ``k`` (called in the loop's thread)."""
        self._marks.put((cycle, k, sim_t_s, overruns))

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        """Take the samples still queued, then stop (the walk is over)."""
        self._marks.put(None)
        self._thread.join()

    def _run(self) -> None:
        overruns_before = 0
        while True:
            item = self._marks.get()
            if item is None:
                return
            cycle, k, sim_t_s, overruns = item
            for name, pid in self.pids.items():
                got = read_process(pid)
                if got is None:
                    self.gone.setdefault(name, cycle)
                    continue
                self.samples[name].append(ProcessSample(cycle, *got))
            if cycle > 0:
                self.cycles.append(self._figures(cycle, k, sim_t_s, overruns - overruns_before))
            overruns_before = overruns
            self._last_k = k

    def _figures(self, cycle: int, k: int, sim_t_s: float, overruns: int) -> CycleFigures:
        """The loop's figures over control cycles [previous mark, k), read from its ring: the loop
        records cycle k after its hook, so by the time this runs cycles < k are all in the ring."""
        rec = self.recorder
        n = k - self._last_k
        if n <= 0:
            return CycleFigures(cycle, sim_t_s, 0, 0.0, 0.0, 0.0, 0, overruns)
        if n > rec.capacity:  # cannot happen at a gait cycle's length; say so rather than read wrapped data
            raise ConfigError(f"bench soak: a gait cycle of {n} control cycles is longer than the loop's "
                              f"{rec.capacity}-cycle recorder")
        idx = np.arange(self._last_k, k) % rec.capacity
        c = rec.compute[idx]
        return CycleFigures(cycle, sim_t_s, n, float(np.percentile(c, 50)), float(np.percentile(c, 99)),
                            float(c.max()), int(np.count_nonzero(c > self.period_s)), overruns)


def soak_terrain(cfg: Any, cycles: int, *, seed: int | None, sigma_m: float | None,
                 hurst: float | None) -> tuple[Any, tuple[float, float]]:
    """A fractal terrain big enough for ``cycles`` gait cycles, and the spawn near its back edge."""
    from controller.cli.sim_setup import terrain_of

    walk_m = cycles * cfg.gait.stride_m
    # (n samples a side span n - 1 intervals: two more samples keep the whole margin)
    size_m = max(cfg.sim.terrain.size_m, walk_m + 2 * TERRAIN_MARGIN_M + 2 * cfg.sim.terrain.resolution_m)
    if size_m > 20.0:
        raise ConfigError(f"bench soak: {cycles} cycles walk {walk_m:.1f} m, on terrain of {size_m:.1f} m a side: "
                          "over the simulator's 20 m (walk fewer cycles)")
    heading = math.radians(cfg.gait.heading_deg)
    # the walk is centred on the map, so the robot starts half a walk behind the centre, facing along the
    # heading; a square map has room for any heading (a diagonal has more than it needs)
    spawn = (-walk_m / 2 * math.cos(heading), -walk_m / 2 * math.sin(heading))
    hm = terrain_of(cfg, seed=seed, sigma_m=sigma_m, hurst=hurst, size_m=size_m)
    return hm, spawn


@dataclass
class SoakRun:
    """One soak walk (sim or hil) as measured: its samples, per-cycle figures and summary."""

    backend: str
    cycles: int
    terrain_size_m: float
    terrain_mb: float
    summary: dict[str, Any] = field(default_factory=dict)
    samples: dict[str, list[ProcessSample]] = field(default_factory=dict)
    figures: list[CycleFigures] = field(default_factory=list)
    gone: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0

    def process_growth(self) -> dict[str, dict[str, Any]]:
        """Per process: RSS at the start, after warm-up and at the end, its growth; fds and threads."""
        out: dict[str, dict[str, Any]] = {}
        for name, ss in self.samples.items():
            if not ss:
                continue
            warm = next((s for s in ss if s.cycle >= min(WARM_UP_CYCLES, ss[-1].cycle)), ss[0])
            # fds and threads from the end of the first gait cycle: some are opened at the first use, not
            # at the start (a multiprocessing queue's feeder thread at the first plan request)
            under_way = next((s for s in ss if s.cycle >= min(1, ss[-1].cycle)), ss[0])
            last = ss[-1]
            out[name] = {"rss_start_mb": ss[0].rss_mb, "rss_warm_mb": warm.rss_mb, "rss_end_mb": last.rss_mb,
                         "rss_max_mb": max(s.rss_mb for s in ss), "warm_cycle": warm.cycle, "last_cycle": last.cycle,
                         "rss_growth_mb": last.rss_mb - warm.rss_mb,
                         "fds_start": ss[0].fds, "fds_end": last.fds, "fds_max": max(s.fds for s in ss),
                         "fds_under_way": under_way.fds, "fd_growth": last.fds - under_way.fds,
                         "threads_start": ss[0].threads, "threads_end": last.threads,
                         "threads_max": max(s.threads for s in ss), "threads_under_way": under_way.threads,
                         "thread_growth": last.threads - under_way.threads,
                         "gone_at_cycle": self.gone.get(name)}
        return out

    def as_dict(self) -> dict[str, Any]:
        procs = self.process_growth()
        figs = self.figures
        s = self.summary
        tel = s.get("telemetry") or {}
        return {
            "backend": self.backend, "cycles": self.cycles, "wall_s": self.wall_s,
            "terrain_size_m": self.terrain_size_m, "terrain_mb": self.terrain_mb,
            "rss_growth_mb": max((p["rss_growth_mb"] for p in procs.values()), default=0.0),
            "fd_growth": max((p["fd_growth"] for p in procs.values()), default=0),
            "thread_growth": max((p["thread_growth"] for p in procs.values()), default=0),
            "compute_p99_first_s": figs[0].compute_p99_s if figs else None,
            "compute_p99_last_s": figs[-1].compute_p99_s if figs else None,
            "overruns": int(sum(f.overruns for f in figs)),
            "telemetry_rows_dropped": tel.get("rows_dropped", 0) if tel else None,
            "telemetry_rows_logged": tel.get("rows_logged") if tel else None,
            "processes": procs,
            "per_cycle": [asdict(f) for f in figs],
            "samples": {n: [asdict(x) for x in ss] for n, ss in self.samples.items()},
            "walk": {k: s.get(k) for k in ("planner", "steps_completed", "steps_requested", "final_phase",
                                           "hold_reason", "distance_m", "speed_m_s", "sim_time_s",
                                           "max_contact_force_n", "min_gia_margin", "holding_at_end", "adrift")}
            | {"detachments": len(s.get("detachments") or []), "grip_losses": len(s.get("grip_losses") or []),
               "loop_cycles": (s.get("loop") or {}).get("cycles"),
               "compute_p99_s": (s.get("loop") or {}).get("compute_p99_s")},
        }


def _walk_args(args: argparse.Namespace, cycles: int, rerun_path: Path | None) -> argparse.Namespace:
    """The flags of one `sim`/`hil` walk of the soak."""
    return argparse.Namespace(
        planner=args.planner, terrain_seed=args.terrain_seed, sigma=args.sigma, hurst=args.hurst, cycles=cycles,
        rate=args.rate, realtime=args.realtime, quiet=True, fault=[], scenario=None,
        rerun="save" if rerun_path is not None else "off", rerun_path=rerun_path, rerun_url=None,
        rerun_bind="127.0.0.1", rerun_hz=100.0, rerun_linger=0.0, rerun_port=0, rerun_web_port=0)


def _hooks(sampler: Sampler, maker: Any, progress: bool, label: str, cycles: int):
    """The soak's telemetry wrapper (it learns the controller, the loop and the planner's and telemetry's
    processes from it) and its per-cycle hook (a gait-cycle boundary is one queue put)."""
    seen: dict[str, Any] = {}
    t0 = time.perf_counter()

    def make_telemetry(*, controller: Any, loop: Any, **context: Any) -> Any:
        seen["controller"], seen["loop"] = controller, loop
        sampler.recorder = loop.recorder
        sampler.period_s = loop.period_s
        sampler.watch("planner", getattr(controller.worker, "pid", None))
        tel = maker(controller=controller, loop=loop, **context) if maker is not None else None
        if tel is not None and getattr(tel, "process", None) is not None:
            sampler.watch("telemetry", tel.process.pid)
        sampler.start()
        sampler.mark(0, 0, 0.0, 0)
        return tel

    last = [0]

    def on_cycle(k: int, state: Any, command: Any) -> None:
        c = seen["controller"]
        done = c.machine.step // 4
        if done > last[0]:
            last[0] = done
            sampler.mark(done, k + 1, state.t_s, seen["loop"].overruns)
            if progress:
                print(f"  soak {label}: cycle {done}/{cycles} at t = {state.t_s:7.1f} s "
                      f"({time.perf_counter() - t0:6.1f} s wall)", file=sys.stderr, flush=True)

    return make_telemetry, on_cycle


def _soak(backend: str, cfg: Any, args: argparse.Namespace, cycles: int, rerun_path: Path | None,
          walk: Callable[..., dict[str, Any]]) -> SoakRun:
    """One soak walk: the terrain sized to it, the sampler watching its processes, ``walk`` run with the
    soak's hooks (``walk(walk_args, on_cycle=, make_telemetry=, terrain=, spawn_xy_m=, sampler=)``)."""
    from controller.cli.telemetry_args import telemetry_maker

    hm, spawn = soak_terrain(cfg, cycles, seed=args.terrain_seed, sigma_m=args.sigma, hurst=args.hurst)
    run = SoakRun(backend, cycles, float((hm.z_m.shape[0] - 1) * hm.resolution_m), hm.z_m.nbytes / 2 ** 20)
    walk_args = _walk_args(args, cycles, rerun_path)
    maker = telemetry_maker(walk_args, cfg)
    sampler = Sampler(None, 1.0 / (args.rate or cfg.loop.rate_hz))
    sampler.watch("loop", os.getpid())
    make_telemetry, on_cycle = _hooks(sampler, maker, not args.quiet, backend, cycles)
    t0 = time.perf_counter()
    try:
        run.summary = walk(walk_args, on_cycle=on_cycle, make_telemetry=make_telemetry, terrain=hm,
                           spawn_xy_m=spawn, sampler=sampler)
    finally:
        if sampler.running:
            sampler.close()
        if maker is not None:
            maker.stop()
    run.wall_s = time.perf_counter() - t0
    run.samples, run.figures, run.gone = sampler.samples, sampler.cycles, sampler.gone
    return run


def soak_sim(cfg: Any, args: argparse.Namespace, cycles: int, rerun_path: Path | None) -> SoakRun:
    """Walk `sim` for ``cycles`` gait cycles, the world and the planner each in its own process."""
    from controller.cli.sim_cmd import simulate

    def walk(walk_args: argparse.Namespace, *, sampler: Sampler, **hooks: Any) -> dict[str, Any]:
        return simulate(cfg, walk_args, sim_process=True, planner_process=True,
                        on_setup=lambda setup: sampler.watch("world", setup.backend.pid), **hooks)

    return _soak("sim", cfg, args, cycles, rerun_path, walk)


def soak_hil(cfg: Any, args: argparse.Namespace, cycles: int) -> SoakRun:
    """Walk `hil` for ``cycles`` gait cycles: the real drivers against the emulated devices (the world and
    the emulators in the loop's process, as `hil` runs them), the planner in its own process."""
    from controller.cli.hil_cmd import hil_walk

    def walk(walk_args: argparse.Namespace, *, sampler: Sampler, **hooks: Any) -> dict[str, Any]:
        return hil_walk(cfg, walk_args, planner_process=True, **hooks)

    return _soak("hil", cfg, args, cycles, None, walk)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("soak", help="walk for many gait cycles and report what grows (memory, fds, threads, "
                                    "loop compute, telemetry drops), per process")
    add_config_arg(p)
    add_json_arg(p)
    p.add_argument("--cycles", type=int, default=50, help="gait cycles of `sim` (default 50; 4 steps each)")
    p.add_argument("--hil-cycles", type=int, default=0,
                   help="gait cycles of `hil` after the sim walk (default 0: none), with the hil config")
    p.add_argument("--hil-config", type=Path, default=None,
                   help="the hil walk's setup file (default: hil's, hubrobo_hardware.toml)")
    p.add_argument("--rerun-save", type=Path, default=None, metavar="PATH",
                   help="record the sim walk to PATH.rrd (telemetry in its own process; default: no telemetry)")
    p.add_argument("--planner", choices=("ramp", "baseline"), default="ramp", help="default ramp")
    p.add_argument("--terrain-seed", type=int, default=None, help="fractal terrain seed (default: the config's)")
    p.add_argument("--sigma", type=float, default=None, help="terrain elevation std, m (default: the config's)")
    p.add_argument("--hurst", type=float, default=None, help="terrain Hurst exponent (default: the config's)")
    p.add_argument("--rate", type=float, default=None, help="control rate, Hz (default: the config's)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the loop to wall clock (overruns then mean something; N cycles take N x 14 s)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def check_args(args: argparse.Namespace) -> None:
    if args.cycles < 1:
        raise ConfigError(f"--cycles: expected a whole number >= 1, got {args.cycles}")
    if args.hil_cycles < 0:
        raise ConfigError(f"--hil-cycles: expected a whole number >= 0, got {args.hil_cycles}")
    if args.rerun_save is not None and args.rerun_save.suffix != ".rrd":
        raise ConfigError(f"--rerun-save: expected a path ending in .rrd, got {args.rerun_save}")


def soak(args: argparse.Namespace) -> dict[str, Any]:
    """Both walks' figures, and the headline keys (the larger of the two walks' growth)."""
    from controller.cli.hil_cmd import HIL_DEFAULT_CONFIG
    from controller.config import load_config

    check_args(args)
    cfg = config_of(args)
    runs = [soak_sim(cfg, args, args.cycles, args.rerun_save).as_dict()]
    if args.hil_cycles:
        runs.append(soak_hil(load_config(args.hil_config or HIL_DEFAULT_CONFIG), args, args.hil_cycles).as_dict())
    sim = runs[0]
    return {
        "rss_growth_mb": max(r["rss_growth_mb"] for r in runs),
        "fd_growth": max(r["fd_growth"] for r in runs),
        "thread_growth": max(r["thread_growth"] for r in runs),
        "compute_p99_first_s": sim["compute_p99_first_s"],
        "compute_p99_last_s": sim["compute_p99_last_s"],
        "telemetry_rows_dropped": sim["telemetry_rows_dropped"],
        "warm_up_cycles": WARM_UP_CYCLES,
        "rerun_save": str(args.rerun_save) if args.rerun_save else None,
        "sim": sim,
        "hil": runs[1] if len(runs) > 1 else None,
    }


def human(d: dict[str, Any]) -> str:
    lines = []
    for r in (d["sim"], d["hil"]):
        if r is None:
            continue
        w = r["walk"]
        lines.append(f"{r['backend']}: {r['cycles']} gait cycles in {r['wall_s']:.0f} s wall on a "
                     f"{r['terrain_size_m']:.2f} m terrain ({r['terrain_mb']:.1f} MB a copy); "
                     f"{w['steps_completed']} of {w['steps_requested']} steps, ended {w['final_phase']}"
                     + (f" ({w['hold_reason']})" if w["hold_reason"] else "")
                     + f", {w['distance_m'] * 100:.1f} cm, {w['detachments']} detachments")
        for name, p in r["processes"].items():
            lines.append(f"  {name:9s} RSS {p['rss_start_mb']:7.1f} -> {p['rss_warm_mb']:7.1f} (cycle "
                         f"{p['warm_cycle']}) -> {p['rss_end_mb']:7.1f} MB (growth {p['rss_growth_mb']:+.1f} MB); "
                         f"fds {p['fds_start']} -> {p['fds_under_way']} (cycle 1) -> {p['fds_end']}; threads "
                         f"{p['threads_start']} -> {p['threads_under_way']} -> {p['threads_end']}"
                         + (f"; GONE at cycle {p['gone_at_cycle']}" if p["gone_at_cycle"] is not None else ""))
        if r["compute_p99_first_s"] is not None:
            lines.append(f"  loop      compute p99 first cycle {r['compute_p99_first_s'] * 1e6:.0f} us, last "
                         f"{r['compute_p99_last_s'] * 1e6:.0f} us; overruns {r['overruns']}")
        if r["telemetry_rows_dropped"] is not None:
            lines.append(f"  telemetry {r['telemetry_rows_logged']} rows logged, {r['telemetry_rows_dropped']} dropped")
    lines.append(f"largest growth: RSS {d['rss_growth_mb']:+.1f} MB (cycle {d['warm_up_cycles']} to the last), "
                 f"fds {d['fd_growth']:+d}, threads {d['thread_growth']:+d} (cycle 1 to the last)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    emit(soak(args), args.json, human)
    return 0
