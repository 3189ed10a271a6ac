"""Exception hierarchy of etswarm.

Every error a user can cause (a bad config, a bad command-line value, a run
folder that is not one) is an :class:`EtswarmError`; the CLI prints its message
on one line and exits with status 2.
"""


class EtswarmError(Exception):
    """Base class of the errors etswarm reports to users as one line."""


class ScenarioError(EtswarmError, ValueError):
    """The scenario (config file plus overrides) is invalid."""


class AnalysisError(EtswarmError, ValueError):
    """A design-time quantity cannot be computed (size, solver failure)."""


class RunFolderError(EtswarmError, OSError):
    """A run folder is missing, unreadable or incomplete."""
