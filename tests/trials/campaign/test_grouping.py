"""Which keys share a dask task (``_grouping.take_group``): small ones, largest first,
up to a byte budget, and fewer as the work runs out, so that the batch ends on keys alone."""

from __future__ import annotations

from trials.campaign._grouping import GROUP_BYTES, TAIL_SHARE, take_group

MB = 1024 * 1024


def _size(key: int) -> int:
    return key


def _groups(sizes: list[int], threads: int) -> list[list[int]]:
    todo = list(reversed(sizes))
    out = []
    while todo:
        out.append(take_group(todo, threads, _size))
    return out


def test_every_key_once_in_order() -> None:
    sizes = sorted((MB * (1 + i % 7) for i in range(300)), reverse=True)
    groups = _groups(sizes, threads=2)
    assert [k for g in groups for k in g] == sizes


def test_small_keys_share_a_task_up_to_the_byte_budget() -> None:
    groups = _groups([3 * MB] * 200, threads=2)
    assert len(groups[0]) == GROUP_BYTES // (3 * MB)
    assert all(sum(g) <= GROUP_BYTES for g in groups)
    assert len(groups) < 200 / 2


def test_a_key_over_the_budget_goes_alone() -> None:
    big = GROUP_BYTES + 1
    groups = _groups([big, big, *[MB] * 100], threads=1)
    assert groups[:2] == [[big], [big]]
    assert len(groups[2]) > 1


def test_the_last_keys_go_alone() -> None:
    threads = 4
    groups = _groups([MB] * 400, threads=threads)
    # Fewer keys left than TAIL_SHARE tasks a thread: one key a task.
    tail = [g for g in groups if len(g) == 1]
    assert len(tail) >= TAIL_SHARE * threads - 1
    assert all(len(g) == 1 for g in groups[-TAIL_SHARE * threads + 1 :])
    # and a task never takes more than the keys left over TAIL_SHARE x threads
    left = 400
    for g in groups:
        assert len(g) == 1 or len(g) <= left // (TAIL_SHARE * threads)
        left -= len(g)


def test_no_size_no_groups() -> None:
    todo = [3, 2, 1]
    assert take_group(todo, 2, None) == [1]
    assert todo == [3, 2]
