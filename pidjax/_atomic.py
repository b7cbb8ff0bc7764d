"""Atomic file output: every file pidjax writes appears whole or not at all.

A file is written to `NAME.tmp<pid>` beside its target and renamed over it
(`os.replace`, atomic on POSIX), so a run killed mid-write (SIGTERM, SIGKILL,
a full disk) never leaves a truncated figure, animation, JSON or netCDF file
under the target's name. A temporary whose writer died is removed by the next
write to the same target (`remove_stale`).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def temporary_for(path: Path) -> Path:
    """The temporary file of this process for `path`: `path.tmp<pid>`."""
    return path.with_name(f"{path.name}.tmp{os.getpid()}")


def _writer_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):  # no such process (id out of range)
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def remove_stale(directory: Path, pattern: str = "*") -> list[Path]:
    """Delete the temporaries `<pattern>.tmp<pid>` in `directory` whose writer
    (a process of this host) no longer runs; returns the paths removed."""
    removed = []
    for tmp in Path(directory).glob(f"{pattern}.tmp*"):
        pid = tmp.name.rsplit(".tmp", 1)[-1]
        if pid.isdigit() and not _writer_alive(int(pid)) and tmp.is_file():
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


@contextlib.contextmanager
def replacing(path):
    """Context manager: yields the temporary path to write; on success it
    replaces `path`, on any failure it is removed. An `OSError` (a full disk)
    is raised again naming `path`."""
    path = Path(path)
    remove_stale(path.parent, path.name)
    tmp = temporary_for(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and str(path) not in str(exc):
            raise OSError(exc.errno, f"cannot write {path}: {exc.strerror or exc}") from exc
        raise


def write_bytes(path, data: bytes) -> None:
    """Write `data` to `path` atomically (flushed to disk before the rename)."""
    with replacing(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_text(path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    write_bytes(path, text.encode())
