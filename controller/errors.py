"""The project's own exception types: every failure a caller may handle has a name here."""

from __future__ import annotations


class AstroclimbError(Exception):
    """Base of every error astroclimb raises on purpose."""


class ConfigError(AstroclimbError):
    """A configuration file is malformed or a value is out of range; the message names file and key."""


class ModelError(AstroclimbError):
    """The robot description cannot be loaded or does not have the structure the controller expects."""


class KinematicsError(AstroclimbError):
    """A kinematic request has no feasible answer."""


class UnreachableError(KinematicsError):
    """The foot target lies outside the limb's reach (too far from or too close to the hip)."""


class JointLimitError(KinematicsError):
    """The foot target is reachable only with a joint outside its limits."""


class PlanningError(AstroclimbError):
    """No feasible plan: the foothold is out of reach, the swing leaves the joint limits, ..."""
