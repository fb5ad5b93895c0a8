"""Errors the pipeline CLI turns into one line on stderr and a non-zero exit."""


class PipelineError(Exception):
    """Base class: anything a user can cause with bad input."""


class RouteError(PipelineError):
    """A route file or route that cannot be read or planned."""


class DatasetError(PipelineError):
    """A dataset directory that is missing, corrupt or inconsistent."""


class CheckpointError(PipelineError):
    """A checkpoint that is missing, corrupt or does not match the model."""
