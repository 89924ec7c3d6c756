"""recorder: sources (the simulator, a CAN bus) and writing them to MCAP trial logs."""

from __future__ import annotations

from recorder.record import EndedBy, RecordSummary, record
from recorder.writer import LogWriter, write_log

__all__ = ["EndedBy", "LogWriter", "RecordSummary", "record", "write_log"]
