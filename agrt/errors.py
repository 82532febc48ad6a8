"""One error hierarchy for agrt. Every message says what was wrong, where, and what is allowed."""

from __future__ import annotations


class AgrtError(Exception):
    """Root of every error agrt raises on purpose."""


class ConfigError(AgrtError):
    """A configuration file is missing, malformed or out of range."""


class GeometryError(AgrtError):
    """A transform, rotation or trajectory is degenerate or non-finite."""


class RobotModelError(AgrtError):
    """A URDF or robot description cannot be loaded or does not match its config."""


class KinematicsError(AgrtError):
    """IK did not converge or a configuration is outside the model's limits."""


class CollisionError(AgrtError):
    """A configuration or motion would collide."""


class BusError(AgrtError):
    """A zenoh session, key or message is invalid."""


class DecodeError(BusError):
    """A message on the bus failed validation (version, type, shape, dtype, finiteness)."""


class PolicyError(AgrtError):
    """A policy file is not a valid agrt policy or produced invalid output."""


class PlanningError(AgrtError):
    """A chunk was rejected by the planner (IK, limits, speed, collision)."""


class DriverError(AgrtError):
    """A driver reported a fault, disappeared, or refused a request."""


class SafetyStop(AgrtError):
    """Motion was stopped on purpose (e-stop, stale data, lost peer); the reason is the message."""


class PerceptionError(AgrtError):
    """A frame could not be turned into a world point cloud."""


class ClockError(AgrtError):
    """The simulated clock cannot go on: a participant died, stopped acknowledging, or a
    message it waits for never came. The message names the participant, step and key."""


class ClockEnded(ClockError):
    """The clock authority ended the simulation (every participant that ends the run has
    left); a stepping loop that gets it finishes quietly."""
