"""The campaign's progress on stderr: walks done, failures and the ETA.

On a terminal, one bar redrawn in place (and a line for each failed walk); otherwise (a log file, CI) one
line per finished walk. The ETA is the walks left times the mean time between finishes so far in this run.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


def _duration(s: float) -> str:
    s = max(0, int(round(s)))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


class Progress:
    """``update(label, row)`` once per finished walk; ``close()`` at the end."""

    WIDTH = 28

    def __init__(self, total: int, *, skipped: int = 0, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.total = total
        self.skipped = skipped
        self.done = 0
        self.failed = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        if self.tty:
            self._draw()

    def eta_s(self) -> float | None:
        if self.done == 0:
            return None
        return (time.perf_counter() - self.t0) / self.done * (self.total - self.done)

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * self.WIDTH) + "-" * (self.WIDTH - int(frac * self.WIDTH))
        eta = self.eta_s()
        return (f"campaign [{bar}] {self.done}/{self.total} walks, {self.failed} failed, "
                f"ETA {'?' if eta is None else _duration(eta)} ({_duration(time.perf_counter() - self.t0)} elapsed)")

    def _draw(self) -> None:
        self.stream.write("\r\033[K" + self.line())
        self.stream.flush()

    def update(self, label: str, row: dict[str, Any]) -> None:
        self.done += 1
        if row["status"] != "ok":
            self.failed += 1
        if not self.enabled:
            return
        if row["status"] == "ok":
            what = (f"{row.get('ending') or row.get('final_phase')}, {row['steps_completed']}/{row['steps_requested']} "
                    f"steps, {row['detachments']} detachment(s)" + (", adrift" if row.get("adrift") else "")
                    + (f", {row['false_losses']} false loss(es)" if row.get("false_losses") else "")
                    + ("" if row.get("reached") is None else
                       f", goal {'reached' if row['reached'] else 'NOT reached'}"
                       + ("" if row.get("goal_error_m") is None else f" ({row['goal_error_m'] * 1000:.1f} mm)"))
                    + f", {row['wall_s']:.0f} s")
        else:
            what = f"{row['status'].upper()}: {row.get('error')}"
        if self.tty:
            if row["status"] != "ok":
                self.stream.write(f"\r\033[K  {label}: {what}\n")
            self._draw()
        else:
            eta = self.eta_s()
            self.stream.write(f"campaign {self.done}/{self.total} ({self.failed} failed, ETA "
                              f"{'?' if eta is None else _duration(eta)}): {label}: {what}\n")
            self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
