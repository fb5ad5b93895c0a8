"""Errors of the bridge a user can cause. They derive from
:class:`networks.errors.SumodriveError`, so the CLI prints them as one line and exits
non-zero, and from ValueError as before. Unknown towns raise
:class:`networks.errors.UnknownTownError`."""

from networks.errors import SumodriveError


class BridgeError(SumodriveError, ValueError):
    """Base class of sumo_bridge errors."""


class SessionOpenError(BridgeError):
    """A second session was opened in a process that already runs one (libsumo allows one)."""


class EgoPlacementError(BridgeError):
    """The ego cannot be placed: unknown lane, position beyond the lane, or a route SUMO rejects."""


class SimulationError(BridgeError):
    """SUMO reported an error while simulating (wraps libsumo's TraCIException)."""
