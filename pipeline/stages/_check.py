"""One line of the report's check table."""

from __future__ import annotations

from enum import StrEnum
from typing import NamedTuple

__all__ = ["Check", "Status"]


class Status(StrEnum):
    """How a check came out."""

    PASS = "pass"
    WARN = "warn"
    FAIL = "fail"
    SKIP = "skip"  # could not be evaluated (the reason is in the detail)


class Check(NamedTuple):
    """A named check with its outcome and a one-line detail for the table."""

    name: str
    status: Status
    detail: str
