"""`astroclimb bench loop`: the full controller against the simulated robot at 500 Hz, paced to wall-clock.

What it measures is the loop, not the physics: compute is the controller's own update (gait, plan
sampling, Ruckig, monitor, guards), lateness is how late each cycle woke after its deadline, and the
backend's read and write are reported separately. The simulated world runs in its own process (as the
hardware moves while the controller sleeps): write sends the command, read waits for the stepped
state if the physics has not finished. ``--sim-in-process`` steps it in the loop's thread instead
(write is then the physics). The robot walks RAMP steps meanwhile, so the planner is busy as it would
be on the robot. Each run also says what the host did meanwhile (:mod:`controller.cli.host_probe`): the
hypervisor's steal time over the run and the machine probe `bench plan` prints; timings taken while
steal is above ~1 % do not compare with a quiet run's.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path
from typing import Any

from controller.cli.common import add_config_arg, add_json_arg, config_of, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("loop", help="controller loop timing at 500 Hz against the simulated robot (wall-clock paced)")
    add_config_arg(p)
    add_json_arg(p)
    p.add_argument("--seconds", type=float, default=20.0, help="length of the run, s (default 20)")
    p.add_argument("--rate", type=float, default=500.0, help="control rate, Hz (default 500)")
    p.add_argument("--switch-interval", type=float, default=2e-4,
                   help="Python's thread switch interval during the run, s (default 2e-4: the loop thread "
                        "gets the interpreter back from the planner within that)")
    p.add_argument("--spin-us", type=float, default=200.0,
                   help="the loop sleeps until this long before each deadline, then spins (default 200 us; "
                        "a value >= the period never sleeps, as a loop on a dedicated core would)")
    p.add_argument("--sim-in-process", action="store_true",
                   help="step the simulated world in the loop's own thread (as before the world had its own "
                        "process; for comparison): the physics then counts in the loop's write")
    p.add_argument("--truth-every", type=int, default=10,
                   help="record ground truth every this many periods (default 10; the world's own process "
                        "records it after each answer, off the loop, but 1 doubles that process's CPU)")
    p.add_argument("--profile", action="store_true",
                   help="time each stage of the controller's update (p50/p99 per stage) and list every "
                        "overrun with its parts (the classification by cause is always given)")
    p.add_argument("--trivial", action="store_true",
                   help="the floor: the same paced loop against the same world process, with a controller "
                        "that only repeats a hold command (what is left is the OS and the hand-off)")
    p.add_argument("--rt", action="store_true",
                   help="ask the OS for real-time treatment (SCHED_FIFO, mlockall), as on the robot; "
                        "refusals are warnings")
    p.add_argument("--telemetry-compare", type=Path, default=None, metavar="PATH.rrd",
                   help="runs without telemetry and with --rerun save PATH.rrd, alternating: both figure sets, "
                        "their medians and the ratios of the medians")
    p.add_argument("--repeat", type=int, default=1,
                   help="with --telemetry-compare: pairs of runs, interleaved (default 1; on a shared machine "
                        "single runs differ by more than telemetry costs)")
    from controller.cli.telemetry_args import add_rerun_args

    add_rerun_args(p, linger=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from controller.errors import ConfigError

    cfg = config_of(args)
    if not 1.0 <= args.seconds <= 3600.0:
        raise ConfigError(f"--seconds: expected a number in [1, 3600], got {args.seconds}")
    if not 1 <= args.truth_every <= 10000:
        raise ConfigError(f"--truth-every: expected a whole number in [1, 10000], got {args.truth_every}")
    if not 10.0 <= args.rate <= 2000.0:  # (--trivial's loop is built here, not by simulate(), which checks it too)
        raise ConfigError(f"--rate: expected a number in [10, 2000] Hz, got {args.rate}")
    if not 0.0 < args.switch_interval <= 1.0:
        raise ConfigError(f"--switch-interval: expected a number in (0, 1] s, got {args.switch_interval}")
    if not (math.isfinite(args.spin_us) and args.spin_us >= 0.0):
        raise ConfigError(f"--spin-us: expected a number >= 0 us, got {args.spin_us}")
    if not 1 <= args.repeat <= 100:
        raise ConfigError(f"--repeat: expected a whole number in [1, 100], got {args.repeat}")
    if args.telemetry_compare is None:
        emit(measure_trivial(cfg, args) if args.trivial else measure(cfg, args), args.json, human)
        return 0
    if args.rerun != "off":
        raise ConfigError("--telemetry-compare runs without telemetry and with --rerun save itself; drop --rerun")
    saving = argparse.Namespace(**{**vars(args), "rerun": "save", "rerun_path": args.telemetry_compare})
    without, with_ = [], []
    for _ in range(args.repeat):  # interleaved: a drift in the machine's load falls on both
        without.append(measure(cfg, args))
        with_.append(measure(cfg, saving))
    med = {name: {k: statistics.median(r[k] for r in runs) for k in COMPARED}
           for name, runs in (("without", without), ("with", with_))}
    ratios = {k: med["with"][k] / med["without"][k] if med["without"][k] > 0 else None for k in COMPARED}
    emit({"without_telemetry": without, "with_telemetry": with_, "median_without": med["without"],
          "median_with": med["with"], "ratios": ratios}, args.json, human_compare)
    return 0


COMPARED = ("compute_p50_s", "compute_p99_s", "lateness_p99_s", "overrun_fraction")  # ratios: with / without


def measure(cfg: Any, args: argparse.Namespace) -> dict[str, Any]:
    """One paced walk of ``--seconds``: the loop's figures."""
    from controller.cli.host_probe import machine_probe_s, read_cpu_times, steal_fraction
    from controller.cli.sim_cmd import simulate

    probe_s = machine_probe_s()  # before the run: its ~30 ms of work must not fall on the loop
    old = sys.getswitchinterval()
    sys.setswitchinterval(args.switch_interval)
    try:
        sim_args = argparse.Namespace(**vars(args))
        sim_args.planner, sim_args.terrain_seed, sim_args.sigma, sim_args.hurst = "ramp", None, None, None
        sim_args.cycles = max(1, math.ceil(args.seconds / 14.0))
        sim_args.realtime, sim_args.quiet = True, True
        # ground truth is evaluation only: in-process it is part of the loop's write; in its own process
        # it is recorded after each answer, off the loop, but still takes CPU the world's answers need
        in_process = args.sim_in_process
        truth_every = args.truth_every
        profile = None
        if getattr(args, "profile", False):
            from controller.runtime.profile import StageProfile

            profile = StageProfile()
        cpu_before = read_cpu_times()  # over the whole run, its set-up and shut-down included
        summary = simulate(cfg, sim_args, max_s=args.seconds, truth_every=truth_every, spin_s=args.spin_us * 1e-6,
                           realtime_os=args.rt, sim_process=not in_process, profile=profile)
        steal = steal_fraction(cpu_before, read_cpu_times())
    finally:
        sys.setswitchinterval(old)
    loop = summary["loop"]
    return {
        "rate_hz": loop["rate_hz"], "cycles": loop["cycles"], "seconds": loop["wall_s"],
        "compute_p50_s": loop["compute_p50_s"], "compute_p99_s": loop["compute_p99_s"],
        "compute_max_s": loop["compute_max_s"], "lateness_p99_s": loop["lateness_p99_s"],
        "overruns": loop["overruns"], "overrun_fraction": loop["overruns"] / max(loop["cycles"], 1),
        "read_p50_s": loop["read_p50_s"], "write_p50_s": loop["write_p50_s"],
        "sim_process": summary["sim_process"], "truth_every": truth_every,
        "steps_completed": summary["steps_completed"], "telemetry": summary.get("telemetry"),
        "rerun": args.rerun, "spin_us": args.spin_us, "rt": args.rt, "warnings": summary.get("warnings", []),
        "steal_fraction": steal, "machine_probe_s": probe_s,
        "handoff_p50_s": loop["handoff_p50_s"], "handoff_p99_s": loop["handoff_p99_s"],
        "overrun_causes": loop["overrun_causes"], "overrun_cycles": loop["overrun_cycles"],
        "stages": summary.get("stages"),
    }


class HoldController:
    """The trivial controller of ``bench loop --trivial``: the same command every cycle, nothing computed."""

    def __init__(self, joints_rad: Any) -> None:
        from controller.backend import Command

        self.command = Command(joints_rad.copy())
        self.finished = False

    def update(self, state: Any) -> Any:
        return self.command


def measure_trivial(cfg: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The floor of this machine: the paced loop, the world in its own process, a controller that
    computes nothing. Its overruns and lateness are the OS's and the hand-off's, not the controller's."""
    from controller.cli.host_probe import machine_probe_s, read_cpu_times, steal_fraction
    from controller.cli.sim_setup import build_sim
    from controller.runtime.loop import FixedRateLoop, setup_realtime

    probe_s = machine_probe_s()
    setup = build_sim(cfg, truth_every=args.truth_every, process=not args.sim_in_process,
                      rt_priority=40 if args.rt else None)
    backend = setup.backend
    warnings: list[str] = []
    cpu_before = read_cpu_times()
    try:
        state = backend.open(1.0 / args.rate)
        loop = FixedRateLoop(args.rate, paced=True, spin_s=args.spin_us * 1e-6)
        if args.rt:
            warnings = setup_realtime()
        stats = loop.run(backend, HoldController(state.joint_pos_rad), max_cycles=int(args.seconds * args.rate))
    finally:
        backend.close()
    steal = steal_fraction(cpu_before, read_cpu_times())
    return {
        "rate_hz": stats.rate_hz, "cycles": stats.cycles, "seconds": stats.wall_s,
        "compute_p50_s": stats.compute_p50_s, "compute_p99_s": stats.compute_p99_s,
        "compute_max_s": stats.compute_max_s, "lateness_p99_s": stats.lateness_p99_s,
        "overruns": stats.overruns, "overrun_fraction": stats.overrun_fraction,
        "read_p50_s": stats.read_p50_s, "write_p50_s": stats.write_p50_s,
        "sim_process": not setup.in_process, "truth_every": args.truth_every, "steps_completed": 0,
        "telemetry": None, "rerun": "off", "spin_us": args.spin_us, "rt": args.rt, "warnings": warnings,
        "steal_fraction": steal, "machine_probe_s": probe_s,
        "handoff_p50_s": stats.handoff_p50_s, "handoff_p99_s": stats.handoff_p99_s,
        "overrun_causes": stats.overrun_causes, "overrun_cycles": list(stats.overrun_cycles),
        "stages": None, "controller": "trivial (a fixed hold command)",
    }


def human(r: dict[str, Any]) -> str:
    lines = [
        f"controller loop at {r['rate_hz']:.0f} Hz, paced to wall-clock, {r['cycles']} cycles in {r['seconds']:.1f} s"
        f" (telemetry: {r['rerun']}), "
        + (f"controller: {r['controller']}" if r.get("controller") else f"RAMP walking ({r['steps_completed']} steps)"),
        f"  compute (controller.update)   p50 {r['compute_p50_s'] * 1e6:7.1f} us   p99 {r['compute_p99_s'] * 1e6:7.1f} us"
        f"   max {r['compute_max_s'] * 1e3:6.2f} ms",
        f"  wake-up lateness              p99 {r['lateness_p99_s'] * 1e6:7.1f} us",
        f"  backend read / write (sim)    p50 {r['read_p50_s'] * 1e6:7.1f} us / {r['write_p50_s'] * 1e6:7.1f} us"
        + ("   (world in its own process: read waits for its step)" if r["sim_process"]
           else "   (world in the loop's thread: write steps it)"),
        f"  overruns                      {r['overruns']} ({100 * r['overrun_fraction']:.3f} % of cycles)"
        + (": " + ", ".join(f"{c} {n}" for c, n in r["overrun_causes"].items() if n) if r["overruns"] else ""),
        f"  hand-off after the write      p50 {r['handoff_p50_s'] * 1e6:7.1f} us   p99 {r['handoff_p99_s'] * 1e6:7.1f} us",
        f"  host                          {host_line(r)}"]
    if r.get("stages"):
        lines.append("  update by stage               p50 (us)   p99 (us)")
        for name, f in r["stages"].items():
            lines.append(f"    {name:28s}{f['p50_s'] * 1e6:8.1f}   {f['p99_s'] * 1e6:8.1f}")
    t = r["telemetry"]
    if t:
        lines.append(f"  telemetry                     {t['rows_logged']} rows logged, {t['rows_dropped']} dropped; "
                     f"hook p50 {t['push_cost_p50_s'] * 1e6:.1f} us, p99 {t['push_cost_p99_s'] * 1e6:.1f} us")
    return "\n".join(lines)


def host_line(r: dict[str, Any]) -> str:
    """What the host did during the run, as the human output says it."""
    steal = r["steal_fraction"]
    if steal is None:
        said = "steal unknown (no /proc/stat)"
    else:
        said = f"steal {100 * steal:.2f} % of CPU time over the run" + (
            " (above 1 %: these timings do not compare with a quiet run's)" if steal > 0.01 else "")
    return f"{said}; machine probe {r['machine_probe_s'] * 1e3:.2f} ms (compare runs by it)"


def human_compare(r: dict[str, Any]) -> str:
    a, b, q = r["median_without"], r["median_with"], r["ratios"]
    out = [human(x) for pair in zip(r["without_telemetry"], r["with_telemetry"]) for x in pair]
    n = len(r["without_telemetry"])
    out.append(f"  {'run' if n == 1 else f'median of {n} runs':30s}{'without':>10s}{'with':>10s}{'with/without':>14s}")
    for key, name, scale in zip(COMPARED, ("compute p50 (us)", "compute p99 (us)", "lateness p99 (us)",
                                           "overruns (% of cycles)"), (1e6, 1e6, 1e6, 100.0)):
        ratio = f"{q[key]:14.2f}" if q[key] is not None else f"{'-':>14s}"
        out.append(f"  {name:30s}{a[key] * scale:10.3f}{b[key] * scale:10.3f}{ratio}")
    return "\n".join(out)
