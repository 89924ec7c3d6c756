"""The stability map's PNG is written the way every output is (trials.output): whole or not
at all, and a folder that cannot take it is a write fault (exit 3), not bad input."""

from __future__ import annotations

from pathlib import Path

import pytest

from trials.campaign.stability import MapPoint, StabilityMap, Verdict
from trials.campaign.stability_plot import draw_map
from trials.errors import EXIT_FAULT, OutputWriteError

MAP = StabilityMap(
    x="plant.delay_up_s",
    y="controller.E",
    points=(
        MapPoint(0.1, 5.0, Verdict.STABLE, 1.2, None),
        MapPoint(0.1, 20.0, Verdict.LIMIT_CYCLE, None, 0.3),
        MapPoint(0.2, 5.0, Verdict.NOT_SETTLED, None, None),
        MapPoint(0.2, 20.0, Verdict.ERROR, None, None),
    ),
    boundary=(),
)


def test_the_map_replaces_a_file_there_and_leaves_no_temporary(tmp_path: Path) -> None:
    out = tmp_path / "map.png"
    out.write_text("old")
    draw_map(MAP, out)
    assert out.read_bytes().startswith(b"\x89PNG")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.png"]


def test_a_folder_that_cannot_take_the_map_is_a_write_fault(tmp_path: Path) -> None:
    with pytest.raises(OutputWriteError, match="cannot write it") as caught:
        draw_map(MAP, tmp_path / "no-such-folder" / "map.png")
    assert caught.value.exit_code == EXIT_FAULT
    assert list(tmp_path.iterdir()) == []
