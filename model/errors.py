"""Errors of the model package a user can cause; CLIs print them as one line."""

from networks.errors import SumodriveError


class ModelError(SumodriveError):
    """Base class of model errors."""


class CheckpointError(ModelError):
    """A checkpoint that is missing, corrupt or does not match the model."""
