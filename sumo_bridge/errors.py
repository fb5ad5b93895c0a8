"""Errors of the bridge a user can cause. They subclass ValueError so the CLI prints them
as one line and exits non-zero (pipeline/cli.py). Unknown towns raise
:class:`networks.errors.UnknownTownError`."""


class BridgeError(ValueError):
    """Base class of sumo_bridge errors."""


class SessionOpenError(BridgeError):
    """A second session was opened in a process that already runs one (libsumo allows one)."""


class EgoPlacementError(BridgeError):
    """The ego cannot be placed: unknown lane, position beyond the lane, or a route SUMO rejects."""


class SimulationError(BridgeError):
    """SUMO reported an error while simulating (wraps libsumo's TraCIException)."""
