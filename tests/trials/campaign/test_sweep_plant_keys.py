"""The pump speed and the sections shut as sweepable scalars (``pump.rpm``,
``nozzles.shut``): a sweep over them gives rows whose logs show the speed and the mask,
and a bad value is one line, exit 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from pipeline.loader import load
from trials.cli import app
from trials.errors import PlanError
from trials.plans import load_plan

runner = CliRunner()


def test_a_sweep_over_pump_speed_and_sections_shut_shows_in_the_logs(tmp_path: Path) -> None:
    store = tmp_path / "s"
    args = [
        "sweep",
        "paper-fig3",
        "--set",
        "duration_s=2",
        "--grid",
        "pump.rpm=540,900",
        "--grid",
        "nozzles.shut=0,3",
        "--store",
        str(store),
        "--workers",
        "1",
        "--keep-logs",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.stderr
    table = pq.read_table(store / "points.parquet").to_pylist()
    assert sorted((r["pump.rpm"], r["nozzles.shut"]) for r in table) == [
        (540.0, 0.0),
        (540.0, 3.0),
        (900.0, 0.0),
        (900.0, 3.0),
    ]
    flow_lpm: dict[tuple[float, float], float] = {}
    for row in table:
        assert row["status"] == "ok", row["error"]
        log = load(store / "logs" / f"{row['point']}.mcap")
        assert log.metadata["pump_rpm"] == f"{row['pump.rpm']:g}"
        assert log.nozzles is not None and log.plant is not None
        shut = int(row["nozzles.shut"])
        assert set(log.nozzles["open_mask"].tolist()) == {(1 << (7 - shut)) - 1}
        flow_lpm[row["pump.rpm"], shut] = float(np.mean(log.plant["pump_flow_lpm"]))
    # the pump's mean flow is proportional to its speed, whatever the nozzles
    for shut in (0, 3):
        np.testing.assert_allclose(flow_lpm[900.0, shut] / flow_lpm[540.0, shut], 900 / 540, 1e-2)


def test_sections_shut_round_half_up_and_close_the_last_sections() -> None:
    plan = load_plan("paper-fig3", ["nozzles.shut=1.5", "pump.rpm=850.0"])
    assert plan.nozzle_schedule == ((0.0, 0b0011111),)
    assert plan.pump_schedule == ((0.0, 850.0),)
    assert load_plan("paper-fig3", ["nozzles.shut=0.49"]).nozzle_schedule == ((0.0, 127),)


@pytest.mark.parametrize(
    ("value", "words"),
    [
        ("pump.rpm=0", "pump.rpm: must be > 0"),
        ("pump.rpm=fast", "pump.rpm: expected a number"),
        ("nozzles.shut=7", "leaves none open; at most 6"),
        ("nozzles.shut=-1", "nozzles.shut: must be >= 0"),
    ],
)
def test_a_bad_value_is_one_line_exit_2(tmp_path: Path, value: str, words: str) -> None:
    with pytest.raises(PlanError, match=words.replace(".", r"\.")):
        load_plan("paper-fig3", [value])
    out = tmp_path / "x.mcap"
    result = runner.invoke(app, ["record", "-p", "paper-fig3", "--set", value, "-o", str(out)])
    assert result.exit_code == 2
    assert words in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()
