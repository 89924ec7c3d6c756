"""Which keys go in one dask task: several small logs while the batch is far from its
end, one at a time near it.

Every dask task costs a round trip besides its work: the client submits it, the scheduler
places it, the worker runs it, the client fetches its result. Measured on 200 logs of
30 s (bench/README.md#campaigns): about 11 ms of the scheduler's CPU and 10 ms of the
client's a task, a tenth of a 30 s log's analysis again, spent on the workers' own cores
when the scheduler and the client run beside them. So a task takes the next keys
(largest first, as the batch orders them) while they add up to at most
:data:`GROUP_BYTES`, about a second of analysis; a larger key goes alone. And so that the
batch does not end with one worker busy on a group while the others wait, a task takes no
more than the keys left over :data:`TAIL_SHARE` times the worker threads: the groups
shrink to one key as the work runs out (guided self-scheduling: Polychronopoulos and
Kuck, IEEE Trans. Computers 36(12), 1987)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Final

__all__ = ["GROUP_BYTES", "TAIL_SHARE", "take_group"]

#: The most bytes of log one task takes when it takes several: five 30 s logs of the
#: simulator (3.3 MB each, 0.2 s of analysis), a little over one second of work.
GROUP_BYTES: Final = 16 * 1024 * 1024
#: A task takes at most (keys left) / (TAIL_SHARE x worker threads) keys.
TAIL_SHARE: Final = 4


def take_group(todo: list[Any], threads: int, size_bytes: Callable[[Any], int] | None) -> list[Any]:
    """Pop the next task's keys off the end of ``todo`` (its next key is the last), at
    least one; only one when ``size_bytes`` is None (a task that groups its own keys)."""
    group = [todo.pop()]
    if size_bytes is None:
        return group
    most = (len(todo) + 1) // (TAIL_SHARE * max(threads, 1))
    total = size_bytes(group[0])
    while todo and len(group) < most and total + size_bytes(todo[-1]) <= GROUP_BYTES:
        total += size_bytes(todo[-1])
        group.append(todo.pop())
    return group
