"""Stage 3: the loop delay, per direction of valve motion."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.stages._check import Status
from pipeline.stages.delay import DelayParams, estimate_delay
from tests.support.step_logs import (
    FS_HZ,
    log_from_rows,
    make_log,
    make_rows,
    reduced_smc,
    ripple,
    write_and_load,
)

T = np.arange(0.0, 30.0, 1.0 / FS_HZ)
CLOSING_S, OPENING_S = 0.2311, 0.1527  # not whole samples: sub-sample refinement needed


def _moves(t: np.ndarray, *, every_s: float = 2.0, size_deg: float = 1.5) -> np.ndarray:
    """Valve moves up and down by ``size_deg``, each a smooth 0.3 s ramp."""
    x = np.full(t.shape, 70.0)
    for i, onset in enumerate(np.arange(1.0, t[-1] - 1.0, every_s)):
        x += (size_deg if i % 2 == 0 else -size_deg) * 0.5 * (1.0 + np.tanh((t - onset) / 0.08))
    return x


def _direction_dependent(t: np.ndarray, *, noise_deg: float = 0.01, seed: int = 1):
    """x1(t − h) with h by the direction of the motion that arrives: 0.2311 s closing
    (angle rising), 0.1527 s opening, plus pump ripple through the pressure and noise."""
    est = _moves(t)
    rising = np.gradient(_moves(t - 0.19)) >= 0
    h = np.where(rising, CLOSING_S, OPENING_S)
    rng = np.random.default_rng(seed)
    meas = _moves(t - h) + ripple(t, freq_hz=23.0, amplitude_bar=0.15)
    meas += noise_deg * rng.standard_normal(t.shape)
    return est, meas, h


def _log(est, meas, *, t=T, plant_delay=None, metadata=None, **kw):
    return make_log(
        t,
        pressure_bar=np.full(t.shape, 2.0),
        setpoint_bar=np.full(t.shape, 2.0),
        angle_est_deg=est,
        angle_meas_deg=meas,
        plant_delay_s=plant_delay,
        metadata=metadata,
        **kw,
    )


@pytest.fixture(scope="module")
def two_delays():
    est, meas, h = _direction_dependent(T)
    return _log(est, meas, plant_delay=h)


def test_direction_dependent_delays_to_sub_sample_accuracy(two_delays) -> None:
    res = estimate_delay(two_delays)
    assert res.reference == "angle_est_deg"  # no controller metadata: x̂1 itself
    np.testing.assert_allclose(res.closing.delay_s, CLOSING_S, atol=0.3e-3)
    np.testing.assert_allclose(res.opening.delay_s, OPENING_S, atol=0.3e-3)
    assert res.closing.quality > 0.95 and res.opening.quality > 0.95
    assert res.opening.segments == res.closing.segments >= 6
    # checked against /sprayer/plant.delay_s, per direction
    assert res.closing.truth_s == pytest.approx(CLOSING_S)
    assert res.opening.truth_s == pytest.approx(OPENING_S)
    assert res.max_s == res.closing.delay_s
    assert all(c.status is Status.PASS for c in res.checks())
    d = res.to_dict()
    for key in ("loop_delay_s", "opening_s", "closing_s", "quality", "truth_s", "reason"):
        assert key in d
    assert d["opening_quality"] > 0.95 and d["closing_quality"] > 0.95
    json.dumps(d, allow_nan=False)
    assert set(res.to_dataframe()["direction"]) == {"pooled", "opening", "closing"}


def test_truth_check_flags_a_wrong_truth(two_delays) -> None:
    plant = two_delays.plant
    wrong = type(plant)(plant.time_ns, {**plant.columns, "delay_s": plant["delay_s"] + 0.05})
    log = dataclasses.replace(two_delays, plant=wrong)
    checks = estimate_delay(log).checks()
    assert {c.status for c in checks} == {Status.WARN}


def test_a_plant_without_transport_delay_is_not_compared_with_zero(two_delays) -> None:
    # a play or compliance model logs delay_s = 0: the lag is real but not a transport delay
    plant = two_delays.plant
    zero = type(plant)(plant.time_ns, {**plant.columns, "delay_s": np.zeros(len(plant))})
    log = dataclasses.replace(two_delays, plant=zero)
    res = estimate_delay(log)
    np.testing.assert_allclose(res.closing.delay_s, CLOSING_S, atol=0.3e-3)
    assert res.truth_s is None and res.opening.truth_s is None
    assert "no transport delay" in res.notes["truth"]
    assert all(c.status is Status.PASS for c in res.checks())


@settings(max_examples=12, deadline=None)
@given(delay=st.floats(0.03, 0.5), seed=st.integers(0, 1000))
def test_known_delays_are_recovered(delay: float, seed: int) -> None:
    t = T[:12000]
    est = _moves(t, every_s=1.5)
    rng = np.random.default_rng(seed)
    meas = _moves(t - delay, every_s=1.5) + 0.005 * rng.standard_normal(t.shape)
    res = estimate_delay(_log(est, meas, t=t))
    np.testing.assert_allclose(res.loop_delay_s, delay, atol=0.5e-3)
    np.testing.assert_allclose([res.opening.delay_s, res.closing.delay_s], delay, atol=0.5e-3)


def test_a_peak_at_the_edge_of_the_search_range_is_not_a_delay() -> None:
    t = T[:12000]
    est = _moves(t, every_s=1.5)
    meas = _moves(t - 0.59, every_s=1.5)  # 10 ms inside max_lag_s = 0.6 s
    res = estimate_delay(_log(est, meas, t=t))
    assert res.loop_delay_s is None and "search limit" in (res.reason or "")
    assert res.opening.beyond_range and res.max_s is None  # the slower one is unknown
    near = estimate_delay(_log(est, meas, t=t), params=DelayParams(max_lag_s=0.8))
    np.testing.assert_allclose(near.loop_delay_s, 0.59, atol=0.5e-3)


@pytest.fixture(scope="module")
def closed_loop():
    """The paper's design (ĥ = 0) on the reduced model with a 0.2 s delay."""
    sim = reduced_smc(E=5.0, h_hat_s=0.0, delay_s=0.2)
    meta = {"E": "5", "h_hat_s": "0", "Km_deg_per_vs": "10", "c0_v": "1", "c1_v": "1"}
    log = _log(
        sim["est_deg"],
        sim["meas_deg"],
        t=sim["t_s"],
        plant_delay=np.full(sim["t_s"].shape, 0.2),
        metadata=meta,
        voltage_v=sim["voltage_v"],
    )
    return log


@pytest.mark.parametrize("reference", ["auto", "observer", "voltage"])
def test_closed_loop_model_references_find_the_delay(closed_loop, reference: str) -> None:
    res = estimate_delay(closed_loop, params=DelayParams(reference=reference))
    expected = "voltage" if reference == "voltage" else "observer"
    assert res.reference.startswith("motor model" if expected == "voltage" else "observer")
    for d in (res.pooled, res.opening, res.closing):
        np.testing.assert_allclose(d.delay_s, 0.2, atol=1e-3)
        assert d.quality > 0.95


def test_closed_loop_estimate_alone_is_biased(closed_loop) -> None:
    # why "auto" prefers a model: with ĥ = 0, x̂1 runs ahead of the valve
    res = estimate_delay(closed_loop, params=DelayParams(reference="estimate"))
    assert res.reference == "angle_est_deg"
    assert res.loop_delay_s is not None and res.loop_delay_s - 0.2 > 0.005


def test_pid_log_uses_the_voltage_model() -> None:
    sim = reduced_smc(E=5.0, delay_s=0.12)
    meta = {"E": "nan", "Km_deg_per_vs": "10", "c0_v": "1", "c1_v": "1"}
    res = estimate_delay(
        _log(None, sim["meas_deg"], t=sim["t_s"], metadata=meta, voltage_v=sim["voltage_v"])
    )
    assert res.reference.startswith("motor model")
    np.testing.assert_allclose(res.loop_delay_s, 0.12, atol=1e-3)
    assert res.truth_s is None  # a rig log: no plant truth, still works


def test_no_motion_gives_none_with_a_reason() -> None:
    t = T[:5000]
    flat = np.full(t.shape, 70.0) + 1e-3 * np.random.default_rng(2).standard_normal(t.shape)
    res = estimate_delay(_log(np.full(t.shape, 70.0), flat, t=t))
    assert res.loop_delay_s is None and res.opening.delay_s is None
    assert "no valve motion" in res.reason
    assert all(c.status is Status.SKIP for c in res.checks())
    json.dumps(res.to_dict(), allow_nan=False)


def test_uncorrelated_measurement_is_none_not_zero() -> None:
    t = T[:12000]
    rng = np.random.default_rng(4)
    noise = np.cumsum(rng.standard_normal(t.shape)) * 0.01  # a random walk, not the valve
    res = estimate_delay(_log(_moves(t), noise, t=t))
    assert res.loop_delay_s is None
    assert "min_quality" in res.reason or "search limit" in res.reason
    assert res.pooled.quality is not None and res.pooled.quality < 0.5


def test_missing_columns_and_nan_estimate() -> None:
    t = T[:3000]
    res = estimate_delay(_log(None, None, t=t))
    assert res.loop_delay_s is None and "finite" in res.reason
    assert res.to_dict()["opening_s"] is None


def test_gap_does_not_break_the_estimate() -> None:
    est, meas, h = _direction_dependent(T, seed=3)
    log = _log(est, meas, plant_delay=h, drop=slice(10_950, 11_100))  # during a motion
    res = estimate_delay(log)
    np.testing.assert_allclose(res.closing.delay_s, CLOSING_S, atol=0.5e-3)
    np.testing.assert_allclose(res.opening.delay_s, OPENING_S, atol=0.5e-3)


def test_same_delay_through_the_writer_and_loader(tmp_path: Path) -> None:
    t = T[:12000]
    est, meas, h = _direction_dependent(t)
    rows, plant = make_rows(
        t,
        pressure_bar=np.full(t.shape, 2.0),
        setpoint_bar=np.full(t.shape, 2.0),
        angle_est_deg=est,
        angle_meas_deg=meas,
        plant_delay_s=h,
    )
    loaded = write_and_load(tmp_path / "delay.mcap", rows, plant)
    assert estimate_delay(loaded).to_dict() == estimate_delay(log_from_rows(rows, plant)).to_dict()


def test_rare_motion_in_a_long_still_log() -> None:
    t = np.arange(0.0, 200.0, 1.0 / FS_HZ)
    rng = np.random.default_rng(8)

    def moves(tt: np.ndarray) -> np.ndarray:
        x = np.full(tt.shape, 70.0)
        for sign, onset in ((1.0, 40.0), (-1.0, 110.0), (1.0, 170.0)):
            x += sign * 1.5 * 0.5 * (1.0 + np.tanh((tt - onset) / 0.08))
        return x

    est = moves(t) + 0.003 * rng.standard_normal(t.shape)  # noise, mostly standing still
    meas = moves(t - 0.17) + 0.01 * rng.standard_normal(t.shape)
    res = estimate_delay(_log(est, meas, t=t))
    assert res.pooled.segments == 3  # the noise of the still hours is not motion
    np.testing.assert_allclose(res.loop_delay_s, 0.17, atol=0.5e-3)


def test_a_valve_that_never_stops() -> None:
    t = T[:20000]
    est = 70.0 + 1.2 * np.sin(2 * np.pi * 1.25 * t)  # a limit cycle: always moving
    res = estimate_delay(_log(est, 70.0 + 1.2 * np.sin(2 * np.pi * 1.25 * (t - 0.2)), t=t))
    np.testing.assert_allclose(res.loop_delay_s, 0.2, atol=0.5e-3)


# ---- on the project's own simulator, recorded and loaded like a real trial ------------


def _simulated(tmp_path: Path, plan_name: str, overrides: list[str]):
    from pipeline.loader import load
    from recorder.sim.source import SimSource
    from recorder.writer import write_log
    from trials.plans import load_plan

    source = SimSource(load_plan(plan_name, overrides), block_ticks=5000)
    path = write_log(tmp_path / f"{plan_name}.mcap", source.blocks(), metadata=source.metadata)
    return load(path)


def test_simulated_reduced_loop_matches_the_plant_delay(tmp_path: Path) -> None:
    # theorem2: reduced model with a constant pure delay h = 0.2 s, the paper's ĥ = 0
    log = _simulated(tmp_path, "theorem2", ["duration_s=12"])
    res = estimate_delay(log)
    assert res.reference.startswith("observer model")
    assert res.truth_s == pytest.approx(0.2)
    for d in (res.pooled, res.opening, res.closing):
        if d.delay_s is not None:  # one 2 -> 3 bar step may not move the valve both ways
            np.testing.assert_allclose(d.delay_s, 0.2, atol=1e-3)
    assert res.loop_delay_s is not None
    assert all(c.status is Status.PASS for c in res.checks() if c.status is not Status.SKIP)


def test_simulated_full_plant_model_follows_the_true_valve(tmp_path: Path) -> None:
    # paper-fig2 on the full plant: the lag from the true valve angle to the angle read
    # back through the pressure is what the model reference must reproduce
    import dataclasses

    from pipeline.log import Series

    log = _simulated(tmp_path, "paper-fig2", ["duration_s=30", "plant.delay_model=pure"])
    res = estimate_delay(log)
    assert log.plant is not None
    columns = dict(log.state.columns)
    columns["angle_est_deg"] = log.plant["valve_angle_deg"]
    truth_log = dataclasses.replace(
        log, state=Series(log.state.time_ns, columns), metadata={**log.metadata, "E": "nan"}
    )
    valve = estimate_delay(truth_log, params=DelayParams(reference="estimate"))
    assert valve.reference == "angle_est_deg"
    np.testing.assert_allclose(
        [res.opening.delay_s, res.closing.delay_s],
        [valve.opening.delay_s, valve.closing.delay_s],
        atol=3e-3,
    )
    assert res.opening.delay_s > res.closing.delay_s  # the slower direction is opening


def test_motion_around_a_nozzle_change_is_left_out(two_delays) -> None:
    import dataclasses

    from pipeline.log import Series

    t0 = int(two_delays.state.time_ns[0])
    change_s = np.array([5.05, 9.05])  # inside the moves that start at 5 s and 9 s
    jump = 0.4 * ((T >= 5.05) & (T < 9.05))  # eq 20's map moves while a section is shut
    state = two_delays.state
    meas = state["angle_meas_deg"] + jump
    nozzles = Series(
        time_ns=np.concatenate(([t0], t0 + np.round(change_s * 1e9).astype(np.int64))),
        columns={
            "open_mask": np.array([127, 63, 127], dtype=np.uint32),
            "sections": np.full(3, 7, dtype=np.uint8),
        },
    )
    log = dataclasses.replace(
        two_delays,
        state=Series(state.time_ns, {**state.columns, "angle_meas_deg": meas}),
        nozzles=nozzles,
    )
    res = estimate_delay(log)
    assert "nozzle" in res.notes["nozzles"]
    np.testing.assert_allclose(res.closing.delay_s, CLOSING_S, atol=0.5e-3)
    np.testing.assert_allclose(res.opening.delay_s, OPENING_S, atol=0.5e-3)
