"""The graspable world's holding model: what a closed spine gripper holds depends on where it closed.

The paper assumes a gripper holds anywhere. A real spine gripper holds where its spines find rock to
embrace: the foothold's graspability (controller.ground.graspability: the share of the gripper's mask
the rock fills, less the share of the fingers' sweep it blocks). The model, stated once:

    holding force = holding_force_n x clip((score - floor_score) / (threshold - floor_score), 0, 1)

so a cell the planner calls graspable (score >= threshold) holds the full force, one at the floor or
below holds nothing, and the ones between hold in proportion. The score of a foothold is the best of
the cells within one cell of the palm point, as the planner reads it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.world_params import SimError


@dataclass(frozen=True, eq=False)
class HoldField:
    """Scores (nx, ny) of cells at x0 + i res, y0 + j res, and the holding model's two scores."""

    scores: np.ndarray
    origin_m: tuple[float, float]
    resolution_m: float
    threshold: float = 0.9
    floor_score: float = 0.5

    def __post_init__(self) -> None:
        s = np.asarray(self.scores, dtype=np.float32)
        if s.ndim != 2 or min(s.shape) < 2 or not np.all(np.isfinite(s)):
            raise SimError(f"sim: a hold field needs a finite 2-D grid of scores, got shape {s.shape}")
        if not (self.resolution_m > 0 and 0.0 <= self.floor_score < self.threshold <= 1.0):
            raise SimError(f"sim: hold field: resolution {self.resolution_m} m, floor {self.floor_score} and "
                           f"threshold {self.threshold} must satisfy res > 0, 0 <= floor < threshold <= 1")
        object.__setattr__(self, "scores", s)

    def score_at(self, x_m: float, y_m: float) -> float:
        """The best score within one cell of (x, y); 0 off the grid."""
        nx, ny = self.scores.shape
        i = int(round((x_m - self.origin_m[0]) / self.resolution_m))
        j = int(round((y_m - self.origin_m[1]) / self.resolution_m))
        if i < 0 or j < 0 or i >= nx or j >= ny:
            return 0.0
        return float(self.scores[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2].max())

    def fraction(self, score: float) -> float:
        """The share of the full holding force a foothold of ``score`` holds."""
        return float(min(1.0, max(0.0, (score - self.floor_score) / (self.threshold - self.floor_score))))

    def holding_force_n(self, x_m: float, y_m: float, full_n: float) -> float:
        """What a gripper closed at (x, y) holds."""
        return full_n * self.fraction(self.score_at(x_m, y_m))
