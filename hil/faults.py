"""Fault injection for the HIL rig: what goes wrong, on which device, when (sim time), for how long.

Flags: ``--fault KIND:DEVICE@T_S[:DURATION_S]`` (repeatable); scenario files (TOML)::

    [[fault]]
    kind = "delay"          # see KINDS
    device = "lf_knee"      # a joint name, a servo ID ("5" or "id5"), a gripper limb ("lf" / "gripper_lf"), "imu"
    at_s = 2.0              # sim time it starts
    duration_s = 0.5        # optional: omitted = until the end of the run
    delay_s = 0.03          # "delay" only: how late each reply is (default 30 ms)

Kinds and what the emulated device does:

- ``drop``     a servo's (or MIT actuator's) replies are lost for the duration (short: retries; long: fatal)
- ``delay``    a servo answers ``delay_s`` late (default 30 ms, past the driver's HIL timeout: retries); in a
  Sync Read the replies behind it wait for it (one wire), so the whole read is late
- ``crc``      a servo answers with a bad CRC
- ``overload`` / ``overheat``  a servo raises Hardware Error Status 0x20 / 0x04 (torque off per its
  Shutdown mask; only a reboot clears it); an MIT actuator reports error 2 (overcurrent) / 1 (overheat)
- ``silent``   a servo or MIT actuator stops answering for good
- ``no_grasp`` a gripper closes on nothing: it reaches its closed position and the world's gripper never holds
- ``stall``    the IMU stops answering
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from hil.pty import HilError

KINDS: tuple[str, ...] = ("drop", "delay", "crc", "overload", "overheat", "silent", "no_grasp", "stall")
DEFAULT_DELAY_S = 0.03  # past the drivers' HIL timeout (wire + 2 x 1 ms latency + 20 ms margin)


@dataclass(frozen=True)
class FaultSpec:
    """One fault: ``kind`` on ``device`` from sim time ``at_s`` for ``duration_s`` (None: to the end)."""

    kind: str
    device: str
    at_s: float
    duration_s: float | None = None
    delay_s: float = DEFAULT_DELAY_S

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise HilError(f"fault {self.text()}: unknown kind {self.kind!r} (known: {', '.join(KINDS)})")
        if not self.device:
            raise HilError(f"fault {self.text()}: no device")
        if not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise HilError(f"fault {self.text()}: start time must be a number >= 0 s, got {self.at_s!r}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise HilError(f"fault {self.text()}: duration must be a number > 0 s, got {self.duration_s!r}")
        if self.kind in ("silent", "overload", "overheat") and self.duration_s is not None:
            raise HilError(f"fault {self.text()}: {self.kind} lasts (a servo's hardware error needs a reboot; "
                           "use drop for a silence that ends)")
        if not (math.isfinite(self.delay_s) and 0 < self.delay_s <= 1.0):
            raise HilError(f"fault {self.text()}: delay_s must be in (0, 1] s, got {self.delay_s!r}")

    @property
    def until_s(self) -> float:
        return math.inf if self.duration_s is None else self.at_s + self.duration_s

    def text(self) -> str:
        """The flag form, ``KIND:DEVICE@T[:DURATION]``."""
        return f"{self.kind}:{self.device}@{self.at_s:g}" + (f":{self.duration_s:g}" if self.duration_s else "")


def parse_fault(text: str) -> FaultSpec:
    """``KIND:DEVICE@T_S[:DURATION_S]`` -> FaultSpec; HilError naming the flag when malformed."""
    try:
        head, when = text.split("@", 1)
        kind, device = head.split(":", 1)
        parts = when.split(":")
        if len(parts) > 2:
            raise ValueError
        at_s = float(parts[0])
        duration = float(parts[1]) if len(parts) == 2 else None
    except ValueError:
        raise HilError(f"--fault {text!r}: expected KIND:DEVICE@T_S[:DURATION_S], e.g. silent:lf_knee@2.0 "
                       f"(kinds: {', '.join(KINDS)})") from None
    return FaultSpec(kind.strip(), device.strip(), at_s, duration)


def load_scenario(path: Path | str) -> list[FaultSpec]:
    """A TOML scenario file: ``[[fault]]`` tables with kind, device, at_s and optional duration_s, delay_s."""
    p = Path(path)
    try:
        table = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise HilError(f"{p}: cannot read the fault scenario ({exc})") from exc
    known = {"kind", "device", "at_s", "duration_s", "delay_s"}
    unknown_top = sorted(set(table) - {"fault"})
    if unknown_top:
        raise HilError(f"{p}: {unknown_top[0]}: unknown key (a scenario is a list of [[fault]] tables)")
    out = []
    for k, f in enumerate(table.get("fault", [])):
        where = f"{p}: fault[{k}]"
        if not isinstance(f, dict):
            raise HilError(f"{where}: expected a table")
        bad = sorted(set(f) - known)
        if bad:
            raise HilError(f"{where}.{bad[0]}: unknown key (known: {', '.join(sorted(known))})")
        for key in ("kind", "device", "at_s"):
            if key not in f:
                raise HilError(f"{where}.{key}: missing (required)")
        try:
            out.append(FaultSpec(str(f["kind"]), str(f["device"]), float(f["at_s"]),
                                 None if f.get("duration_s") is None else float(f["duration_s"]),
                                 float(f.get("delay_s", DEFAULT_DELAY_S))))
        except (TypeError, ValueError) as exc:
            raise HilError(f"{where}: {exc}") from exc
    return out


@dataclass
class ActiveFault:
    """A fault's life in a run: when it really started and ended (sim time), and what it was applied to."""

    spec: FaultSpec
    target: str  # the emulated device, e.g. "dynamixel main id 3 (lf_knee)"
    started_s: float | None = None
    ended_s: float | None = None

    def as_dict(self) -> dict:
        return {"fault": self.spec.text(), "kind": self.spec.kind, "device": self.spec.device,
                "target": self.target, "at_s": self.spec.at_s, "duration_s": self.spec.duration_s,
                "started_s": self.started_s, "ended_s": self.ended_s}
