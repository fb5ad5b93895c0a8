"""Errors of the networks package, and the one base of every sumodrive error.

Each package has its own ``errors.py`` whose classes derive from :class:`SumodriveError`;
the CLIs (``python -m pipeline``, ``python -m networks``) catch that base and print the
error as one line on stderr with a non-zero exit."""


class SumodriveError(Exception):
    """Base of every error a user can cause, in every package."""


class NetworkError(SumodriveError):
    """Base class for town and map problems a user can cause."""


class UnknownTownError(NetworkError):
    """No built-in or imported town of that name."""


class SpecError(NetworkError):
    """A town spec (YAML) that is malformed or inconsistent."""


class NetFileError(NetworkError):
    """A net, OpenDRIVE or OSM file that is missing, corrupt or rejected by netconvert."""


class TownNameError(NetworkError):
    """A user town name that is malformed or taken by a built-in town."""


class RouteError(SumodriveError):
    """A route file or route that cannot be read or planned."""


def one_line(exc: BaseException) -> str:
    """An error as one line: an OSError as 'what: path' (its strerror and file names), any
    other as the first line of its message."""
    if isinstance(exc, OSError) and exc.strerror:
        names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
        return ": ".join([exc.strerror, *names])
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
