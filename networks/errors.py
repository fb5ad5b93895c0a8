"""Errors of the networks package; CLIs print them as one line and exit non-zero."""


class NetworkError(Exception):
    """Base class for town and map problems a user can cause."""


class UnknownTownError(NetworkError):
    """No built-in or imported town of that name."""


class SpecError(NetworkError):
    """A town spec (YAML) that is malformed or inconsistent."""


class NetFileError(NetworkError):
    """A net, OpenDRIVE or OSM file that is missing, corrupt or rejected by netconvert."""


class TownNameError(NetworkError):
    """A user town name that is malformed or taken by a built-in town."""
