"""Errors of the pipeline's jobs. The CLI turns every :class:`networks.errors.SumodriveError`
(this package's and those of the packages below) into one line on stderr and exit 2."""

from networks.errors import SumodriveError


class PipelineError(SumodriveError):
    """Base class: anything a user can cause with bad input to a job."""
