"""Errors of the sensors package that a user can cause; CLIs print them as one line."""

from networks.errors import SumodriveError


class SensorError(SumodriveError):
    """Base class for sensor problems a user can cause."""


class NoEgoError(SensorError):
    """A sensor was asked to render a snapshot that has no ego vehicle."""


class RenderError(SensorError):
    """The render command cannot run (no town, no drivable start, bad output directory)."""


class DatasetError(SensorError):
    """A dataset directory that is missing, corrupt or inconsistent."""
