"""HIL test helpers: short walks through the emulators, with the controller's config and faults."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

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


def walk_args(*, faults: tuple[str, ...] = (), rate: float | None = None) -> argparse.Namespace:
    return argparse.Namespace(planner="ramp", terrain_seed=None, sigma=None, hurst=None, cycles=1, rate=rate,
                              realtime=False, quiet=True, rerun="off", fault=list(faults), scenario=None)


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
