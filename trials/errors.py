"""The error hierarchy: every error raised on purpose derives from :class:`TrialError`.

Only the CLI catches :class:`TrialError`; it prints the message as one line and exits
non-zero. Any other exception reaching the user is a bug.
"""

from __future__ import annotations

__all__ = [
    "BusError",
    "IdentificationError",
    "LogFormatError",
    "OutputExistsError",
    "OutputWriteError",
    "PlanError",
    "SimulationError",
    "TrialError",
]


class TrialError(Exception):
    """Base for every error raised on purpose."""


class PlanError(TrialError, ValueError):
    """A trial plan (or an override of one) is invalid."""


class LogFormatError(TrialError, ValueError):
    """Not a trial log this version reads, or a damaged one."""


class OutputExistsError(TrialError, FileExistsError):
    """The output file exists and ``--force`` was not given."""


class OutputWriteError(TrialError, OSError):
    """An output could not be written (a full disk, a folder gone); the CLI exits 3."""


class SimulationError(TrialError, RuntimeError):
    """The simulator met a state it cannot continue from (NaN, divergence)."""


class BusError(TrialError, OSError):
    """A CAN bus could not be opened, or failed while recording."""


class IdentificationError(TrialError, ValueError):
    """A log from which the plant cannot be identified (not open-loop pulses)."""
