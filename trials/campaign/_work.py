"""One task of a batch: analyse one log into its rows. Runs in a worker process (local
pool or dask worker), so it takes and returns only small picklable values: a path in,
a few hundred rows out, never the log's arrays.

A log new to the store arrives without its content hash: the worker hashes it, just
before it loads it (the file is then in the page cache), so that hashing a folder is
spread over the workers instead of holding up the batch in the parent."""

from __future__ import annotations

import hashlib
import os
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # loaded with the first log: the engine that imports this starts light
    from trials.campaign._rows import FileKey, LogRows

__all__ = [
    "ANALYSIS_PACKAGES",
    "SWEEP_PACKAGES",
    "analyse_log",
    "code_fingerprint",
    "hash_file",
    "params_hash",
    "warm",
]


def hash_file(path: Path) -> str:
    """blake2b (16-byte digest, hex) of the file's content, read in blocks."""
    with path.open("rb") as fh:
        return hashlib.file_digest(fh, lambda: hashlib.blake2b(digest_size=16)).hexdigest()


def warm() -> None:
    """Import the pipeline once per worker (a couple of seconds), before its first log,
    and keep BLAS to one thread: the pool already uses every core, and a second OpenBLAS
    thread spinning beside one worker nearly doubled its CPU time per log. numpy is
    loaded by now (importing this package loads it), so the variables OpenBLAS reads at
    load come too late here: threadpoolctl sets the running pools' size."""
    from threadpoolctl import threadpool_limits

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import pipeline.analyse
    import pipeline.loader  # noqa: F401

    threadpool_limits(1)  # for the rest of the process: it is a worker now


ANALYSIS_PACKAGES = ("pipeline",)
"""The packages whose code decides a batch's rows (loader, stages, report)."""
SWEEP_PACKAGES = ("pipeline", "recorder")
"""A sweep's rows also depend on the simulator (``recorder.sim``)."""


def _analysis_sources(packages: tuple[str, ...]) -> list[tuple[Path, Path]]:
    """(folder, file) for every module whose code decides a store's rows: every module
    of ``packages`` and the modules that turn a report into rows (``_rows``,
    ``_schema``). ``find_spec`` of a top-level package does not import it."""
    from importlib.util import find_spec

    found = []
    for package in packages:
        spec = find_spec(package)
        for folder in spec.submodule_search_locations or [] if spec else []:
            found += [(Path(folder), path) for path in sorted(Path(folder).rglob("*.py"))]
    here = Path(__file__).parent
    return found + [(here, here / name) for name in ("_rows.py", "_schema.py")]


def params_hash(packages: tuple[str, ...] = ANALYSIS_PACKAGES) -> str:
    """What makes two analyses of one file the same: the stage parameters, the software
    version and the analysis code itself (the content of every module of
    :func:`_analysis_sources`). A version covers a release, not a checkout: between two
    releases a metric computed differently, or a new column, would otherwise leave the
    store's rows as the older code made them until ``--force``."""
    import dataclasses
    import json

    import trials
    from pipeline.analyse import AnalysisParams
    from pipeline.report import jsonable

    code = hashlib.blake2b(digest_size=16)
    for folder, path in _analysis_sources(packages):
        code.update(f"{folder.name}/{path.relative_to(folder)}\0".encode())
        code.update(path.read_bytes())
    params = jsonable(dataclasses.asdict(AnalysisParams()))
    text = json.dumps(
        {"params": params, "version": trials.__version__, "code": code.hexdigest()},
        sort_keys=True,
    )
    return hashlib.blake2b(text.encode(), digest_size=8).hexdigest()


def code_fingerprint(packages: tuple[str, ...] = ANALYSIS_PACKAGES) -> str:
    """A fingerprint of the analysis code as installed: the name, size and modification
    time of every module of :func:`_analysis_sources` and the software version.
    Computing :func:`params_hash` imports every stage (about half a second); a batch with
    nothing new to analyse looks this up in the store's manifest instead (a
    millisecond)."""
    import trials

    digest = hashlib.blake2b(trials.__version__.encode(), digest_size=8)
    for folder, path in _analysis_sources(packages):
        st = path.stat()
        name = f"{folder.name}/{path.relative_to(folder)}"
        digest.update(f"{name}:{st.st_size}:{st.st_mtime_ns};".encode())
    return digest.hexdigest()


def analyse_log(key: FileKey, provenance: dict[str, Any]) -> LogRows:
    """The rows of the log at ``key.path``. A log that does not load or analyse becomes
    one run row with ``status = error`` and the one-line reason: the batch goes on. This
    is the one place outside the CLI that catches every error, on purpose: here an error
    is data about the log, not a failure of the command."""
    from pipeline.analyse import analyse_file
    from trials.campaign._rows import error_rows, rows_of

    stamp = {**provenance, "analysed_at": datetime.now(UTC).isoformat(timespec="seconds")}
    try:
        if not key.content_hash:  # new to the store: the parent left the hashing to us
            key = key._replace(content_hash=hash_file(Path(key.path)))
        t0 = time.perf_counter()
        # one stage thread: the pool's processes already use every core
        _log, report = analyse_file(key.path, workers=1)
    except FileNotFoundError:
        return error_rows(key, f"{key.path}: vanished before it was analysed", provenance=stamp)
    except OSError as exc:
        return error_rows(
            key, f"{key.path}: cannot read it ({exc.strerror or exc})", provenance=stamp
        )
    except Exception as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if not message.startswith(key.path):
            message = f"{key.path}: {type(exc).__name__}: {message}"
        return error_rows(key, message, provenance=stamp)
    stamp["analysis_s"] = time.perf_counter() - t0
    return rows_of(report, key, provenance=stamp)
