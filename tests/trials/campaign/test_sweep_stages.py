"""``trial sweep`` runs only the analysis stages its verdicts read: the columns of the
others are null, each point's ``stages`` column says which ran, the columns of those that
ran are those of a full analysis bit for bit; ``--stages all|LIST`` asks for more (and
re-runs the points that ran fewer); an unknown stage is one line, exit 2."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.support.cli import invoke
from tests.support.simulated import SMALL_SWEEP
from trials.campaign._schema import COLUMN_STAGES

_GRID = [*SMALL_SWEEP, "--workers", "1"]
_DEFAULT = "steps,pump,settling,limit_cycle,design"
#: The columns trial stability and trial robustness read.
_VERDICTS = ("status", "limit_cycle", "step_count", "settled_count", "settling_time_s")
_VERDICTS += ("settling_time_max_s", "overshoot_pct", "limit_cycle_pp_bar", "passes_theorem2")


def _rows(store: Path) -> list[dict[str, object]]:
    return pq.read_table(store / "points.parquet").to_pylist()


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("stages")
    code, _out, err = invoke("sweep", *_GRID, "--store", str(root / "default"))
    assert code == 0, err
    code, _out, err = invoke("sweep", *_GRID, "--store", str(root / "all"), "--stages", "all")
    assert code == 0, err
    return root / "default", root / "all"


def test_the_skipped_stages_columns_are_null_and_the_point_says_why(
    stores: tuple[Path, Path],
) -> None:
    default, full = stores
    for row in _rows(default):
        assert row["status"] == "ok" and row["stages"] == _DEFAULT
        for column, stage in COLUMN_STAGES.items():
            if stage not in _DEFAULT.split(","):
                assert row[column] is None, column
    for row in _rows(full):
        assert row["stages"] == "steps,pump,delay,settling,sections,limit_cycle,chattering,design"
        assert row["loop_delay_s"] is not None and row["switching_hz"] is not None


def test_the_stages_that_ran_fill_their_columns_as_a_full_analysis(
    stores: tuple[Path, Path],
) -> None:
    default, full = stores
    ran = [c for c, stage in COLUMN_STAGES.items() if stage in _DEFAULT.split(",")]
    mine = [{c: r[c] for c in ("point", *ran, *_VERDICTS)} for r in _rows(default)]
    theirs = [{c: r[c] for c in ("point", *ran, *_VERDICTS)} for r in _rows(full)]
    assert mine == theirs
    assert {r["limit_cycle"] for r in _rows(default)} == {True, False}  # both verdicts seen


def test_more_stages_rerun_the_points_and_fewer_do_not(
    stores: tuple[Path, Path], tmp_path: Path
) -> None:
    _default, full = stores
    code, _out, err = invoke("sweep", *_GRID, "--store", str(full))
    assert code == 0, err
    assert "4 points, 0 simulated, 4 unchanged" in err  # all stages hold the default ones
    store = tmp_path / "more"
    code, _out, err = invoke("sweep", *_GRID, "--store", str(store))
    assert code == 0, err
    code, _out, err = invoke("sweep", *_GRID, "--store", str(store), "--stages", "chattering")
    assert code == 0, err
    assert "4 points, 4 simulated, 0 unchanged" in err
    rows = _rows(store)
    assert {r["stages"] for r in rows} == {"pump,chattering"}
    for row in rows:  # a stage that did not run is null, never 0 (no steps: no step count)
        assert row["switching_hz"] is not None
        assert row["settling_time_s"] is None and row["step_count"] is None
        assert row["settled_count"] is None and row["limit_cycle"] is None


def test_an_unknown_stage_is_one_line_exit_2_and_no_store(tmp_path: Path) -> None:
    store = tmp_path / "s"
    code, _out, err = invoke("sweep", *_GRID, "--store", str(store), "--stages", "steps,setling")
    assert code == 2, err
    assert "--stages steps,setling: no stage 'setling'" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not store.exists()


def test_a_store_from_before_a_column_was_added_resumes_and_is_queried(
    stores: tuple[Path, Path], tmp_path: Path
) -> None:
    """An earlier version wrote ``points.parquet`` without the ``stages`` column (columns
    are only added within one store schema version): the store still resumes, the points
    are run again (nothing says which stages they ran), and ``trial query`` reads it."""
    import shutil

    import pyarrow.compute as pc

    default, _full = stores
    old = tmp_path / "old"
    shutil.copytree(default, old)
    table = pq.read_table(old / "points.parquet")
    pq.write_table(table.drop_columns(["stages"]), old / "points.parquet")
    code, _out, err = invoke("sweep", *_GRID, "--store", str(old))
    assert code == 0, err
    assert "4 points, 4 simulated, 0 unchanged" in err
    rows = _rows(old)
    assert len(rows) == 4 and {r["stages"] for r in rows} == {_DEFAULT}
    code, out, err = invoke("query", str(old), "SELECT count(*) AS n FROM points", "--csv")
    assert code == 0, err
    assert out.split() == ["n", "4"]
    assert pc.sum(pq.read_table(old / "points.parquet").column("step_count")).as_py() > 0
