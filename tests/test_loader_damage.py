"""Damaged files: whatever the corruption, the loader and the analysis either work (with
warnings) or raise one clear :class:`TrialError`; never another exception."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from pipeline.analyse import analyse
from pipeline.loader import load
from recorder.sim import SimSource
from recorder.writer import write_log
from trials.errors import TrialError
from trials.plans import load_plan


@pytest.fixture(scope="module")
def good_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    plan = load_plan("paper-fig2", ["duration_s=6"])
    src = SimSource(plan)
    path = tmp_path_factory.mktemp("damage") / "good.mcap"
    write_log(path, src.blocks(), metadata=dict(src.metadata), plan_text=plan.to_toml())
    return path.read_bytes()


def _damage(data: bytes, seed: int) -> bytes:
    r = random.Random(seed)
    d = bytearray(data)
    kind = seed % 5
    if kind == 0:  # bit flips anywhere
        for _ in range(r.randint(1, 20)):
            d[r.randrange(len(d))] ^= 1 << r.randrange(8)
    elif kind == 1:  # cut short
        d = d[: r.randrange(len(d))]
    elif kind == 2:  # a zeroed range
        a = r.randrange(len(d))
        n = min(len(d) - a, r.randint(1, 5000))
        d[a : a + n] = bytes(n)
    elif kind == 3:  # a range written twice
        a = r.randrange(len(d))
        d[a:a] = d[a : min(len(d), a + r.randint(1, 3000))]
    else:  # the summary, message indexes and footer at the end
        for _ in range(r.randint(1, 10)):
            d[len(d) - 1 - r.randrange(min(len(d), 30000))] ^= 0xFF
    return bytes(d)


@pytest.mark.parametrize("first_seed", range(0, 200, 40))
def test_damage_gives_a_log_or_one_clear_error(
    good_log: bytes, tmp_path: Path, first_seed: int
) -> None:
    outcomes = {"loaded": 0, "refused": 0}
    for seed in range(first_seed, first_seed + 40):
        path = tmp_path / f"damaged-{seed}.mcap"
        path.write_bytes(_damage(good_log, seed))
        try:
            log = load(path)
            analyse(log).to_dict()
            outcomes["loaded"] += 1
        except TrialError as exc:
            assert str(path) in str(exc) or path.name in str(exc), str(exc)
            outcomes["refused"] += 1
    assert sum(outcomes.values()) == 40


def test_a_corrupt_message_index_falls_back_to_the_chunk(good_log: bytes, tmp_path: Path) -> None:
    # message indexes carry no CRC: point one at garbage, the chunk itself is intact
    data = bytearray(good_log)
    path = tmp_path / "good.mcap"
    path.write_bytes(bytes(data))
    ticks = len(load(path).state)
    pos, marker = 8, -1  # walk the records (opcode u8, length u64) to the first index
    while pos + 9 <= len(data):
        op, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == 0x07:  # Message Index: channel u16, pairs byte count u32, (time, offset)…
            marker = pos
            break
        pos += 9 + length
    assert marker > 0
    # overwrite the first (log_time, offset) pair's offset with a wild value
    data[marker + 9 + 6 + 8 : marker + 9 + 6 + 16] = (2**40).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    log = load(path)
    assert len(log.state) == ticks
