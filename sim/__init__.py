"""The simulated asteroid: fractal terrain, the pybullet world, the lockstep backend and ground truth.

``sim`` knows only the controller's backend interface, terrain type, robot description and stability
measure; it never reads the controller's config (``controller.cli.sim_setup`` maps config to
:class:`sim.world.WorldParams`).
"""

from sim.fractal import fractal_heightmap
from sim.world import DetachmentEvent, SimError, Spawn, World, WorldParams

__all__ = ["fractal_heightmap", "World", "WorldParams", "Spawn", "DetachmentEvent", "SimError"]
