"""The exceptions mpvbench raises.

Every error the library raises on bad input or a bad state is a :class:`MpvbenchError`; its message
says what went wrong and, where it can, how to fix it. Only the command line turns these into exit
codes and one-line ``Error: ...`` messages.
"""

from __future__ import annotations

__all__ = [
    "MpvbenchError",
    "IngestError",
    "NoSystemError",
    "SchemaError",
    "ConfigError",
    "StoreError",
    "StoreLockedError",
    "DownloadError",
    "PowerFlowNotConverged",
]


class MpvbenchError(Exception):
    """Base class of every error mpvbench raises on purpose."""


class IngestError(MpvbenchError):
    """A raw file cannot be read or mapped to a system."""


class NoSystemError(IngestError):
    """A raw file belongs to no system: no ``files`` pattern, folder or device id maps it."""


class SchemaError(MpvbenchError):
    """A table does not match its schema."""


class ConfigError(MpvbenchError):
    """A configuration file or option is invalid (systems.toml, a study file, an option)."""


class StoreError(MpvbenchError):
    """The store is missing, damaged, or cannot be written."""


class StoreLockedError(StoreError):
    """Another process holds the store's write lock."""


class DownloadError(MpvbenchError):
    """A release file could not be fetched, or its content does not match the manifest.

    Parameters
    ----------
    message : str
        Names every file that failed and why.
    report : mpvbench.releases.DownloadReport, optional
        What happened to each file of the release.
    """

    def __init__(self, message: str, *, report=None):
        super().__init__(message)
        self.report = report


class PowerFlowNotConverged(MpvbenchError):
    """The AC power flow of a scenario's time step did not converge.

    Parameters
    ----------
    message : str
        Human-readable description naming the scenario and the step.
    scenario : str, optional
        Scenario identifier.
    step : int, optional
        Index of the first time step that did not converge.
    """

    def __init__(self, message: str, *, scenario: str | None = None, step: int | None = None):
        super().__init__(message)
        self.scenario = scenario
        self.step = step
