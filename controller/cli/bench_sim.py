"""`astroclimb bench sim`: how fast the simulated asteroid runs (real-time factor, physics steps/s).

HubRobo stands in its nominal stance with four grippers holding, on the config's fractal terrain
(256 x 256 samples by default), under servo control at the config's physics step, driven through the
lockstep backend at the control rate. Three figures separate what costs what: the backend alone
(`realtime_factor`), the backend with ground truth recorded every period, and bare pybullet steps.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from controller.cli.common import add_config_arg, add_json_arg, config_of, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="real-time factor of the pybullet world (4 holds, 256 x 256 terrain)")
    add_config_arg(p)
    add_json_arg(p)
    p.add_argument("--seconds", type=float, default=10.0, help="sim time per measurement (default 10)")
    p.set_defaults(func=run)


def _drive(setup, seconds: float, rate_hz: float) -> float:
    """Wall time to drive the backend through ``seconds`` of sim time, holding the spawn stance."""
    from controller.backend import Command

    backend = setup.backend
    backend.open(1.0 / rate_hz)
    cmd = Command(joint_pos_rad=setup.spawn.joint_pos_rad)
    periods = int(round(seconds * rate_hz))
    t0 = time.perf_counter()
    for _ in range(periods):
        backend.write(cmd)
        backend.read()
    return time.perf_counter() - t0


def run(args: argparse.Namespace) -> int:
    import pybullet as pb

    from controller.cli.sim_setup import build_sim
    from controller.errors import ConfigError

    if not 0.1 <= args.seconds <= 3600:
        raise ConfigError(f"bench sim: --seconds must be in [0.1, 3600], got {args.seconds}")
    cfg = config_of(args)
    rate = cfg.loop.rate_hz
    figures: dict[str, Any] = {}
    t0 = time.perf_counter()
    setup = build_sim(cfg, record_truth=False)
    figures["build_s"] = time.perf_counter() - t0
    world = setup.world
    try:
        wall = _drive(setup, args.seconds, rate)
        n_steps = world.steps
        step_wall = _time_world_steps(world, n_steps)
        bare_wall = _time_bare_steps(pb, world, n_steps)
        detached = len(world.detachments)
    finally:
        setup.backend.close()
    setup2 = build_sim(cfg)
    try:
        wall_truth = _drive(setup2, args.seconds, rate)
    finally:
        setup2.backend.close()
    nx, ny = setup.terrain.z_m.shape
    bare_us = bare_wall / n_steps * 1e6
    step_us = step_wall / n_steps * 1e6
    period_us = wall / (args.seconds * rate) * 1e6
    figures.update({
        "realtime_factor": args.seconds / wall,
        "realtime_factor_with_truth": args.seconds / wall_truth,
        "physics_steps_per_s": n_steps / wall,
        "sim_seconds": args.seconds, "physics_dt_s": world.dt_s, "control_rate_hz": rate,
        "terrain_samples": [nx, ny], "grippers_holding": int(world.attached.sum()) if not detached else None,
        "detachments": detached,
        "bare_pybullet_step_us": bare_us, "world_step_us": step_us, "backend_period_us": period_us,
        "bare_pybullet_steps_per_s": 1e6 / bare_us,
    })
    parts = {"pybullet stepSimulation": bare_us * n_steps,
             "servo PD + hold springs (Python)": max(step_us - bare_us, 0.0) * n_steps,
             "backend read/write + IMU": max(period_us * args.seconds * rate - step_us * n_steps, 0.0)}
    total = sum(parts.values())
    figures["time_share"] = {k: v / total for k, v in parts.items()}
    figures["limited_by"] = max(parts, key=parts.get)

    def human(r: dict[str, Any]) -> str:
        lines = [f"simulated asteroid: {r['terrain_samples'][0]} x {r['terrain_samples'][1]} heightfield, "
                 f"4 grippers holding, physics {r['physics_dt_s'] * 1e3:g} ms, control {r['control_rate_hz']:g} Hz, "
                 f"{r['sim_seconds']:g} s of sim time",
                 f"  real-time factor          {r['realtime_factor']:8.2f} x   (backend, no ground truth)",
                 f"  with ground truth         {r['realtime_factor_with_truth']:8.2f} x   (recorded every period)",
                 f"  physics steps per second  {r['physics_steps_per_s']:8.0f}",
                 f"  bare pybullet step        {r['bare_pybullet_step_us']:8.1f} us   "
                 f"({r['bare_pybullet_steps_per_s']:.0f} steps/s)",
                 f"  world step (+ PD, holds)  {r['world_step_us']:8.1f} us",
                 f"  limited by: {r['limited_by']} "
                 f"({', '.join(f'{k} {v:.0%}' for k, v in r['time_share'].items())})"]
        return "\n".join(lines)

    emit(figures, args.json, human)
    return 0


def _time_world_steps(world, n: int) -> float:
    t0 = time.perf_counter()
    world.step(n)
    return time.perf_counter() - t0


def _time_bare_steps(pb, world, n: int) -> float:
    cid = world.client_id
    t0 = time.perf_counter()
    for _ in range(n):
        pb.stepSimulation(physicsClientId=cid)
    return time.perf_counter() - t0
