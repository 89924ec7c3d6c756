"""numba caches the kernel keyed on kernel.py alone: its stamp must name its inlined deps."""

from __future__ import annotations

import hashlib
from pathlib import Path

from recorder.sim import kernel

SIM = Path(kernel.__file__).resolve().parent


def test_kernel_dependency_stamp_is_current() -> None:
    h = hashlib.sha256()
    for name in ("_layout.py", "controllers.py", "motor.py"):
        h.update((SIM / name).read_bytes())
    assert h.hexdigest()[:16] == kernel.DEPENDENCY_STAMP, (
        "recorder/sim/{_layout,controllers,motor}.py changed: set DEPENDENCY_STAMP in "
        f"recorder/sim/kernel.py to {h.hexdigest()[:16]!r} so numba recompiles the kernel"
    )
