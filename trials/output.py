"""Write an output file whole or not at all: a temporary name beside it, renamed on success.

Every command that writes a finished file (a JSON report, an .rrd, a repaired log, a
golden report) writes it through :func:`replacing`: the bytes go to a fresh hidden file
in the target's folder (the same file system, so the rename is atomic), are fsynced,
and only then take the target's name. A failure on the way (a full disk, Ctrl-C, a
viewer that did not take the recording) removes the temporary file, so no 0-byte or
half-written output is left for the next run to need ``--force`` for. Without ``force``
the rename never replaces a file (a hard link fails on an existing name, atomically), so
a file another process created meanwhile is kept.

A log being recorded is the exception: it must be readable while it grows, so the
writer creates it in place (:class:`recorder.writer.LogWriter`) and the recorder removes
it only when it holds nothing.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path

from trials.errors import OutputExistsError, OutputWriteError, TrialError

__all__ = ["remove_own", "replacing", "temporary_name", "write_bytes"]


def temporary_name(path: Path) -> Path:
    """A hidden name beside ``path`` that no file has yet, created empty with O_EXCL."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # umask applies
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(path))  # pragma: no cover


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_folder(folder: Path) -> None:
    # The rename is durable only once the folder is; some file systems refuse: best effort.
    with contextlib.suppress(OSError):
        _fsync(folder)


def _publish(tmp: Path, path: Path, *, force: bool) -> None:
    if force:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)  # fails on an existing name: no window in which one is replaced
    except FileExistsError:
        raise OutputExistsError(f"{path}: exists; pass --force to overwrite it") from None
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
            raise
        # A file system without hard links (FAT, some network mounts): check, then rename.
        if path.exists() or path.is_symlink():
            raise OutputExistsError(f"{path}: exists; pass --force to overwrite it") from None
        os.replace(tmp, path)
        return
    tmp.unlink()


@contextlib.contextmanager
def replacing(path: str | os.PathLike[str], *, force: bool) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write; give it ``path``'s name on success.

    The temporary file exists (empty) when the block starts; the block may write it or
    hand its name to a library that creates the file anew. A symbolic link keeps being
    one: the file it points to is replaced. A target that exists and is not a regular
    file (``/dev/null``, a FIFO) is yielded itself, to be written in place. When the
    block ends normally the file is fsynced and renamed to ``path`` (over an existing one
    only with ``force``). When it raises (any exception, Ctrl-C too) the temporary file is removed
    and nothing is renamed. An :class:`OSError` that is not a :class:`TrialError`, in the
    block or while finishing, becomes :class:`OutputWriteError` (exit 3 in the CLI).
    Raises :class:`OutputExistsError` when ``path`` appeared meanwhile and not ``force``.
    """
    target = Path(path)
    if target.is_symlink():  # replace what it points to, and keep the link
        target = target.resolve()
    if target.exists() and not target.is_file():
        # A device or a pipe (``/dev/null``, ``/dev/stdout``): written in place, never
        # renamed over, and there is no half-written file to leave behind.
        yield target
        return
    try:
        tmp = temporary_name(target)
    except OSError as exc:
        raise OutputWriteError(f"{target}: cannot write it ({exc.strerror or exc})") from None
    try:
        yield tmp
        _fsync(tmp)
        _publish(tmp, target, force=force)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and not isinstance(exc, TrialError):
            msg = f"writing {target} failed ({exc.strerror or exc}); no partial file was left"
            raise OutputWriteError(msg) from None
        raise
    _fsync_folder(target.parent)


def write_bytes(path: str | os.PathLike[str], data: bytes, *, force: bool) -> None:
    """Write ``data`` to ``path`` through :func:`replacing`: all of it or no file."""
    with replacing(path, force=force) as tmp, tmp.open("wb") as f:
        f.write(data)


def remove_own(path: Path, created: os.stat_result) -> bool:
    """Remove ``path`` if it is still the regular file ``created`` (an ``fstat`` taken when
    this process created it) describes: never a device such as ``/dev/full``, nor a file
    another process put in its place. Call it while the file is still open, so that its
    inode cannot have been reused. Returns whether it was removed."""
    try:
        now = os.lstat(path)
    except OSError:
        return False
    mine = (now.st_dev, now.st_ino) == (created.st_dev, created.st_ino)
    if not (mine and stat.S_ISREG(now.st_mode)):
        return False
    try:
        path.unlink()
    except OSError:
        return False
    return True
