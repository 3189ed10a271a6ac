"""The exception tree of etswarm: every error the package raises for a user's or a peer's doing is an EtswarmError.

::

    EtswarmError
    ├── ScenarioError (ValueError)      a scenario (config file, overrides, API keywords) is invalid
    │   ├── SweepSpecError              a sweep's --param is not KEY=SPEC with a valid SPEC
    │   └── PluginError                 a plug-in named by a scenario cannot be used
    ├── AnalysisError (ValueError)      a design-time quantity cannot be computed
    ├── ResourceError (MemoryError)     what was asked for does not fit the memory budget
    ├── RunFolderError (OSError)        a run folder is missing, unreadable or holds a result already
    ├── RunIdError (ValueError)         a run id cannot name Zenoh keys
    ├── WireError (ValueError)          a message from the network is rejected (``reason`` says why)
    ├── PortTaken                       a run process found its listen port taken
    ├── SessionFailed                   a run process's Zenoh session did not open (``taken``: its port)
    └── RunAborted                      a distributed run ended before its end (``missing``: the agents to blame)

The command line prints an EtswarmError's message on one line and exits with status 2.
"""


class EtswarmError(Exception):
    """Base class of the errors etswarm reports to users as one line."""


class ScenarioError(EtswarmError, ValueError):
    """The scenario (config file plus overrides) is invalid."""


class SweepSpecError(ScenarioError):
    """A ``--param`` that is not ``KEY=SPEC`` with a valid SPEC."""


class PluginError(ScenarioError):
    """A plug-in a scenario names (a trigger, a robot model) cannot be imported, has the wrong signature, does
    not compile or returns the wrong type."""


class AnalysisError(EtswarmError, ValueError):
    """A design-time quantity cannot be computed (size, solver failure)."""


class ResourceError(EtswarmError, MemoryError):
    """What was asked for would not fit in the memory budget."""


class RunFolderError(EtswarmError, OSError):
    """A run folder is missing, unreadable or incomplete."""


class RunIdError(EtswarmError, ValueError):
    """A run id that cannot name Zenoh keys."""


class WireError(EtswarmError, ValueError):
    """A rejected message; ``reason`` names why (one of :data:`etswarm.wire.schema.REASONS`)."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class PortTaken(EtswarmError):
    """A run process found its listen port taken (by another program) after the plan chose it."""

    def __init__(self, port: int, who: str):
        super().__init__(f"port {port} ({who}) was taken by another program")
        self.port, self.who = port, who


class SessionFailed(EtswarmError):
    """A run process's Zenoh session did not open; ``taken``: because its port is taken (the launcher then
    takes another block of ports)."""

    def __init__(self, message: str, taken: bool):
        super().__init__(message)
        self.taken = taken


class RunAborted(EtswarmError):
    """A distributed run ended before its end; ``missing``: the agents to blame."""

    def __init__(self, reason, missing=()):
        super().__init__(reason)
        self.missing = list(missing)
