"""How long the controller took to find each lost grip, measured against the simulated world's event.

Only a simulated world (``sim``, ``hil``) knows when a hold really went: an injected ``detach`` fault or
the detachment rule firing. A grip loss the controller reported is matched to the latest world event
of the same limb at or before it; ``detected_after_s`` is the time between them (None when no world
event precedes it: a false alarm, which the summary then shows as such).
"""

from __future__ import annotations

from typing import Any


def add_detection_latency(summary: dict[str, Any]) -> None:
    """Fill ``detected_after_s`` of every ``grip_losses`` entry from the summary's ``detachments``."""
    events = sorted(summary.get("detachments", []), key=lambda d: d["time_s"])
    for loss in summary.get("grip_losses", []):
        before = [d["time_s"] for d in events if d["limb"] == loss["limb"] and d["time_s"] <= loss["t_s"] + 1e-9]
        loss["detected_after_s"] = loss["t_s"] - before[-1] if before else None
