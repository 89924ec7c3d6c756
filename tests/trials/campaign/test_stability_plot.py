"""The stability map's PNG is written the way every output is (trials.output): whole or not
at all, and a folder that cannot take it is a write fault (exit 3), not bad input."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from trials.campaign.render import boundary_table
from trials.campaign.stability import MapPoint, StabilityMap, Verdict, theorem_axes
from trials.campaign.stability_plot import draw_map, map_figure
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
    bounds=True,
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


def test_the_bound_curves_are_drawn_only_over_a_delay_and_the_gain() -> None:
    """E = π/(2h) needs x to be a delay h: over the play or a stiffness the curves (and
    the π/(2x) column) would mean nothing."""
    assert theorem_axes("plant.delay_up_s", "controller.E")
    assert not theorem_axes("plant.backlash_deg", "controller.E")
    assert not theorem_axes("plant.delay_up_s", "controller.a")
    assert len(map_figure(MAP).axes[0].lines) == 3
    play = dataclasses.replace(MAP, x="plant.backlash_deg", bounds=False)
    assert len(map_figure(play).axes[0].lines) == 0
    assert [c.header for c in boundary_table(MAP).columns][-1] == "π/(2x)"
    assert "π/(2x)" not in [c.header for c in boundary_table(play).columns]
