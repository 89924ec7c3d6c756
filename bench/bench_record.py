"""Benchmark: `trial record` of a 600 s plan (1.2 M messages) end to end, and where the
time goes. Prints its figures; not a timed test.

    python bench/bench_record.py [--duration 600] [--plan paper-fig2]

End to end runs the real command in a subprocess twice: once with an empty numba cache
(the first run after install compiles the kernel) and once with the cache warm (every
run after). The breakdown runs the same steps in a child process with timers around each:
interpreter start, imports, numba load (cache) + first block, simulation, serialisation,
zstd compression, file writes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _run(cmd: list[str], env: dict[str, str] | None = None) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def end_to_end(plan: str, duration_s: float, tmp: Path) -> dict[str, Any]:
    out = tmp / "e2e.mcap"
    cmd = [sys.executable, "-m", "trials", "record", "--plan", plan,
           "--duration", str(duration_s), "-o", str(out), "--force"]  # fmt: skip
    cold_env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba-cold"))
    cold_s = _run(cmd, cold_env)
    warm_s = _run(cmd, cold_env)  # the cache the cold run filled
    default_s = _run(cmd)  # the installed package's own cache, as a user runs it
    return {
        "cold_cache_s": cold_s,
        "warm_cache_s": warm_s,
        "default_cache_s": default_s,
        "size_bytes": out.stat().st_size,
    }


class _Timed:
    """Wraps an object and adds the time spent in the named methods to ``seconds``."""

    def __init__(self, inner: Any, names: tuple[str, ...]) -> None:
        self._inner = inner
        self._names = names
        self.seconds = 0.0

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._inner, name)
        if name not in self._names:
            return attr

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - start

        return timed


def breakdown(plan_name: str, duration_s: float, out: Path) -> dict[str, Any]:
    """Runs in a fresh child process, so that imports are measured cold."""
    t0 = time.perf_counter()
    import numpy as np  # noqa: F401  (numpy's own import, part of every start)

    t_numpy = time.perf_counter()
    from recorder.record import record  # noqa: F401
    from recorder.sim import SimSource
    from recorder.writer import LogWriter
    from trials.cli import app  # noqa: F401  (typer, rich and every command module)
    from trials.plans import load_plan

    t_imports = time.perf_counter()
    plan = load_plan(plan_name, [f"duration_s={duration_s!r}"])
    source = SimSource(plan)
    blocks_iter = iter(source.blocks())
    first = next(blocks_iter)
    t_first = time.perf_counter()
    blocks = [first, *blocks_iter]
    t_sim = time.perf_counter()

    writer = LogWriter(out, metadata=source.metadata, plan_text=plan.to_toml(), force=True)
    compressor = _Timed(writer._compressor, ("compress",))
    file = _Timed(writer._file, ("write", "flush"))
    writer._compressor = compressor  # type: ignore[assignment]
    writer._file = file  # type: ignore[assignment]
    t_w0 = time.perf_counter()
    for block in blocks:
        writer.write(block)
    writer.close()
    t_w1 = time.perf_counter()
    write_total = t_w1 - t_w0
    return {
        "numpy_import_s": t_numpy - t0,
        "imports_s": t_imports - t_numpy,
        "numba_load_and_first_block_s": t_first - t_imports,
        "simulate_s": t_sim - t_first,
        "serialise_s": write_total - compressor.seconds - file.seconds,
        "compress_s": compressor.seconds,
        "write_s": file.seconds,
        "writer_total_s": write_total,
        "messages": writer.message_count,
        "ticks": sum(len(b.state) for b in blocks),
        "size_bytes": out.stat().st_size,
    }


def mcap_writer_baseline(plan_name: str, duration_s: float, out: Path) -> dict[str, Any]:
    """The same messages through mcap's own Python ``Writer`` (payloads pre-serialised by
    this project's encoder, so only the writer is timed), zstd chunks of 256 KiB."""
    from mcap.writer import CompressionType, Writer

    from recorder._records import FixedLayout
    from recorder.sim import SimSource
    from trials.contract import MSGDEF, PLANT_DTYPE, SCHEMA_NAME, STATE_DTYPE
    from trials.plans import load_plan

    plan = load_plan(plan_name, [f"duration_s={duration_s!r}"])
    blocks = list(SimSource(plan).blocks())
    layouts = {"state": FixedLayout(STATE_DTYPE, channel_id=1),
               "plant": FixedLayout(PLANT_DTYPE, channel_id=2)}  # fmt: skip
    payloads: list[tuple[int, int, bytes]] = []
    for block in blocks:
        for cid, (name, data) in enumerate((("state", block.state), ("plant", block.plant)), 1):
            times = data["time_ns"].astype("u8")
            rows = layouts[name].rows(data, times, first_sequence=0)[:, 31:]
            payloads.extend((cid, int(t), bytes(r)) for t, r in zip(times, rows, strict=True))
    start = time.perf_counter()
    with out.open("wb") as f:
        writer = Writer(f, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="ros2")
        for topic in ("/sprayer/state", "/sprayer/plant"):  # channel ids 1, 2
            sid = writer.register_schema(
                SCHEMA_NAME[topic], "ros2msg", MSGDEF[SCHEMA_NAME[topic]].encode()
            )
            writer.register_channel(topic, "cdr", sid)
        for cid, t, data in payloads:
            writer.add_message(cid, log_time=t, data=data, publish_time=t)
        writer.finish()
    wall = time.perf_counter() - start
    return {"messages": len(payloads), "wall_s": wall, "size_bytes": out.stat().st_size}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plan", default="paper-fig2")
    parser.add_argument("--duration", type=float, default=600.0)
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    parser.add_argument(
        "--baseline", action="store_true", help="only time mcap's own Writer on the messages"
    )
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(breakdown(args.plan, args.duration, args.child)))
        return
    if args.baseline:
        with tempfile.TemporaryDirectory() as tmp_dir:
            base = mcap_writer_baseline(args.plan, args.duration, Path(tmp_dir) / "base.mcap")
        rate = base["messages"] / base["wall_s"]
        print(f"mcap.writer.Writer, {base['messages']} pre-serialised messages: "
              f"{base['wall_s']:.2f} s ({rate / 1e3:.0f} k messages/s), "
              f"{base['size_bytes'] / 2**20:.1f} MiB")  # fmt: skip
        return
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        python_s = min(_run([sys.executable, "-c", "pass"]) for _ in range(3))
        help_s = min(_run([sys.executable, "-m", "trials", "--help"]) for _ in range(3))
        e2e = end_to_end(args.plan, args.duration, tmp)
        child_start = time.perf_counter()
        child = subprocess.run(
            [sys.executable, __file__, "--plan", args.plan, "--duration", str(args.duration),
             "--child", str(tmp / "parts.mcap")],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        child_wall = time.perf_counter() - child_start
        parts = json.loads(child.stdout)
    messages, mib = parts["messages"], e2e["size_bytes"] / 2**20
    print(f"trial record --plan {args.plan} --duration {args.duration:g}: "
          f"{parts['ticks']} ticks, {messages} messages, {mib:.1f} MiB")  # fmt: skip
    print(f"  end to end, numba cache empty : {e2e['cold_cache_s']:6.2f} s wall")
    print(f"  end to end, numba cache warm  : {e2e['warm_cache_s']:6.2f} s wall")
    print(f"  end to end, installed cache   : {e2e['default_cache_s']:6.2f} s wall")
    print(f"  python -c pass                : {python_s:6.2f} s")
    print(f"  trial --help (start-up)       : {help_s:6.2f} s")
    print(f"  breakdown (child process, {child_wall:.2f} s wall incl. interpreter start):")
    for key, label in [
        ("numpy_import_s", "import numpy"),
        ("imports_s", "import trial (typer, rich, mcap, numba, sim)"),
        ("numba_load_and_first_block_s", "numba load + first block"),
        ("simulate_s", "simulate the rest"),
        ("serialise_s", "serialise (numpy records, index, crc)"),
        ("compress_s", "zstd compress"),
        ("write_s", "file write + flush"),
    ]:
        print(f"    {label:<46}: {parts[key]:6.2f} s")
    writer_rate = messages / parts["writer_total_s"]
    print(f"  writer alone: {writer_rate / 1e6:.2f} M messages/s, "
          f"{e2e['size_bytes'] / parts['writer_total_s'] / 2**20:.0f} MiB/s written")  # fmt: skip


if __name__ == "__main__":
    main()
