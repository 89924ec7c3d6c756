"""Helpers for tests that run ``trial`` and the emulated adapters as real processes."""

from __future__ import annotations

import subprocess


def finish(proc: subprocess.Popen[str], timeout: float) -> tuple[str, str]:
    """Its (stdout, stderr) once it exits; killed if it has not within ``timeout`` s."""
    try:
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
