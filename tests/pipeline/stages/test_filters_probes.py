"""The pump-line removal plan estimates each block's fundamental once."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.stages import _filters


def test_a_changing_pump_speed_is_tracked_without_estimating_a_block_twice(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # 20 s at 1 kHz, the line sweeping 20 -> 26 Hz: five 4 s blocks, all of them probes,
    # so tracking the speed needs no estimate beyond the five the probing made
    fs_hz, duration_s = 1000.0, 20.0
    t_s = np.arange(int(fs_hz * duration_s)) / fs_hz
    x = 5.0 + 0.2 * np.sin(2 * np.pi * (20.0 * t_s + 0.15 * t_s**2))
    blocks: list[tuple[int, float]] = []
    real = _filters.estimate_fundamental_hz

    def counted(x_block: np.ndarray, fs: float, **kw: object) -> float | None:
        blocks.append((x_block.size, round(float(x_block[0]), 12)))
        return real(x_block, fs, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(_filters, "estimate_fundamental_hz", counted)
    plan = _filters.plan_removal(x, [slice(0, x.size)], fs_hz)
    assert plan.kind is _filters.RemovalKind.TRACKED
    assert len(plan.track_hz) == 5
    assert np.all(np.diff(plan.track_hz) > 0)
    assert len(blocks) == 5
