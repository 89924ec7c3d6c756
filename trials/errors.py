"""The error hierarchy: every error raised on purpose derives from :class:`TrialError`.

Each class carries the exit code of the ``trial`` command it ends (``exit_code``): 2 for
bad input (the default), 3 for a fault while recording or writing (the data already
recorded are kept, and the message says where). Only the CLI catches
:class:`TrialError`, in one place (``trials.cli``): it prints the message as one line and
exits with that code. Any other exception reaching the user is a bug.
"""

from __future__ import annotations

from typing import ClassVar

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_FAULT",
    "AnalysisParamsError",
    "BusError",
    "IdentificationError",
    "LogFormatError",
    "OutputExistsError",
    "OutputWriteError",
    "PlanError",
    "RecordingFault",
    "SimulationError",
    "TrialError",
]

#: Bad input: an unknown plan, a malformed file, an existing output without --force.
EXIT_BAD_INPUT = 2
#: A fault while recording or writing: the recording ended on it (bus off, adapter gone,
#: silence, a diverged simulation) and the log is finished, or an output could not be
#: written (a full disk) and no half-written file is left.
EXIT_FAULT = 3


class TrialError(Exception):
    """Base for every error raised on purpose."""

    #: The exit code of a ``trial`` command that ends on this error.
    exit_code: ClassVar[int] = EXIT_BAD_INPUT


class PlanError(TrialError, ValueError):
    """A trial plan (or an override of one) is invalid."""


class AnalysisParamsError(TrialError, ValueError):
    """An analysis parameter (``--set stage.key=value``, ``--params FILE``) is invalid."""


class LogFormatError(TrialError, ValueError):
    """Not a trial log this version reads, or a damaged one."""


class OutputExistsError(TrialError, FileExistsError):
    """The output file exists and ``--force`` was not given."""


class OutputWriteError(TrialError, OSError):
    """An output could not be written (a full disk, a folder gone)."""

    exit_code = EXIT_FAULT


class SimulationError(TrialError, RuntimeError):
    """The simulator met a state it cannot continue from (NaN, divergence)."""

    exit_code = EXIT_FAULT


class RecordingFault(TrialError, RuntimeError):
    """A source failed while recording with an error of its own (an ``OSError``); the
    log was finished with what came before."""

    exit_code = EXIT_FAULT


class BusError(TrialError, OSError):
    """A CAN bus failed while in use (recording, emulating, replaying). A bus that cannot
    be opened, or settings it cannot take, are bad input:
    ``recorder.can.BusOpenError``."""

    exit_code = EXIT_FAULT


class IdentificationError(TrialError, ValueError):
    """A log from which the plant cannot be identified (not open-loop pulses)."""
