"""HIL test helpers: short walks through the emulators, with the controller's config and faults."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import select
from pathlib import Path
from typing import Any, Iterator

import pytest

from controller.config import CONFIG_DIR, Config, load_config

DXL = CONFIG_DIR / "hubrobo_hardware.toml"
CAN = CONFIG_DIR / "hubrobo_can.toml"


def calm(cfg: Config, scale: float = 10.0) -> Config:
    """The config with the IMU monitor's limits raised: these tests are about devices, and a gait in
    development may trip the monitor before the first grasp (sim does the same on the same seed)."""
    m = cfg.monitor
    return dataclasses.replace(cfg, monitor=dataclasses.replace(
        m, **{f: getattr(m, f) * scale for f in ("lin_warn_m_s2", "lin_slow_m_s2", "lin_stop_m_s2",
                                                 "ang_warn_rad_s2", "ang_slow_rad_s2", "ang_stop_rad_s2")}))


class HandClock:
    """A device loop's clock, moved only by the test (seconds)."""

    def __init__(self, now_s: float = 100.0) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def readable(fd: int, timeout_s: float = 0.0) -> bool:
    """Bytes are waiting on ``fd`` (a pty's host side), within ``timeout_s``."""
    return bool(select.select([fd], [], [], timeout_s)[0])


@contextlib.contextmanager
def rig_bench(cfg: Config, *faults: str, rate_hz: float = 250.0, **rig_kw: Any) -> Iterator[tuple[Any, Any]]:
    """The rig on flat ground with ``faults``, and the real HardwareBackend over its ptys, open: the driver
    against the emulators cycle by cycle, without a walk. ``rig_kw`` go to the Rig (e.g.
    ``sensor_imperfection=IDEAL``)."""
    from controller.cli.sim_setup import build_sim
    from controller.terrain import HeightMap
    from drivers.hardware import HardwareBackend
    from hil.faults import parse_fault
    from hil.rig import Rig

    rig = Rig(cfg, build_sim(cfg, terrain=HeightMap.flat(0.48, 0.005)), rate_hz=rate_hz,
              faults=[parse_fault(f) for f in faults], **rig_kw)
    try:
        rig.start()
        hw = HardwareBackend(rig.backend_setup(), clock=lambda: rig.t_s)
        try:
            hw.open(1.0 / rate_hz)
            yield rig, hw
        finally:
            hw.close()
    finally:
        rig.close()


def walk_args(*, faults: tuple[str, ...] = (), rate: float | None = None,
              max_time_s: float | None = None) -> argparse.Namespace:
    """hil's arguments for one cycle; ``max_time_s``: its ``--max-time`` (a controlled stop then)."""
    return argparse.Namespace(planner="ramp", terrain_seed=None, sigma=None, hurst=None, cycles=1, rate=rate,
                              realtime=False, quiet=True, rerun="off", fault=list(faults), scenario=None,
                              max_time=max_time_s)


@pytest.fixture(scope="session")
def dxl_cfg() -> Config:
    return calm(load_config(DXL))


@pytest.fixture(scope="session")
def can_cfg() -> Config:
    return calm(load_config(CAN))


HIL_DIR = Path(__file__).parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every test in this folder drives the real drivers against the emulated devices: marked ``hil``
    (``-m hil`` runs them alone, ``-m 'not hil'`` leaves them out). Collection hooks see the whole
    session's items, so only this folder's are marked."""
    for item in items:
        if HIL_DIR in item.path.parents:
            item.add_marker(pytest.mark.hil)
