"""Files that are complete or absent: write to a temporary file beside the target, fsync, then rename.

Used by everything that stores results (sweeps, the comparison, tuning), so that an interrupted run never leaves
half a file behind under the final name. A write that fails (full disk, denied write) removes its temporary file
and raises :class:`StorageError`, one line naming the file and the reason. :func:`write_with_checksum` also keeps
a ``sha256sum`` line in a sidecar file, and :func:`acquire_lock` / :class:`FolderLock` are the lock files that stop
two processes from writing the same results.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import os
import socket
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from jaxavoid.core.files import StorageError, atomic_write, cannot_write


def write_with_checksum(path: Path, data: bytes, sidecar: Path) -> str:
    """Write ``data`` at ``path`` atomically, with its SHA-256 in the file ``sidecar`` (a ``sha256sum`` line:
    ``sha256sum -c`` run in ``path``'s folder checks it); returns the hex digest.

    The sidecar goes first: a file under ``path`` whose bytes do not match its sidecar is a torn or corrupted file
    (or one whose rewrite was interrupted between the two renames), never a valid one."""
    path = Path(path)
    digest = hashlib.sha256(data).hexdigest()
    atomic_write(sidecar, f"{digest}  {path.name}\n")
    atomic_write(path, data)
    return digest


def verify_checksum(path: Path, sidecar: Path) -> str | None:
    """None when ``path`` matches the digest in ``sidecar``; otherwise why not (no sidecar: ``"no checksum"``)."""
    try:
        recorded = Path(sidecar).read_text().split()[0]
    except (OSError, IndexError, UnicodeDecodeError):
        return "no checksum"
    try:
        actual = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as error:
        return f"unreadable ({error.strerror or error})"
    return None if actual == recorded else "checksum mismatch (truncated or corrupted)"


def parquet_bytes(frame: pd.DataFrame) -> bytes:
    """``frame`` (without its index) as the bytes of a Parquet file."""
    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), sink)
    return sink.getvalue().to_pybytes()


def atomic_parquet(frame: pd.DataFrame, path: Path) -> None:
    """Write ``frame`` (without its index) as a Parquet file at ``path``, atomically."""
    atomic_write(path, parquet_bytes(frame))


def atomic_csv(table, path: Path) -> Path:
    """Write a table as CSV at ``path``, atomically, and return the path.

    ``table`` is a DataFrame (written without its index, by ``DataFrame.to_csv``) or rows: dicts with the same keys,
    the header from the first, each cell as the ``csv`` module writes it (``str`` of the value, "nan" and "inf"
    for those floats, lines ending in CRLF)."""
    if isinstance(table, pd.DataFrame):
        text = table.to_csv(index=False)
    else:
        rows = list(table)
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
        text = buffer.getvalue()
    atomic_write(path, text)
    return Path(path)


class LockedError(StorageError):
    """A live process holds a conflicting lock; the message names it (host, pid, since when, what it claims)."""


@dataclasses.dataclass(frozen=True)
class FolderLock:
    """A lock file this process holds; :meth:`release` removes it (only while it is still ours)."""

    path: Path
    token: str

    def release(self) -> None:
        holder = _read_holder(self.path)
        if holder is not None and holder.get("token") == self.token:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def acquire_lock(folder: Path, name: str, claim: dict, conflicts: Callable[[dict, dict], bool],
                 what: str) -> tuple[FolderLock, list[str]]:
    """Take the lock file ``folder/NAME.lock`` for this process.

    Every other ``*.lock`` in ``folder`` is read first: one whose process is gone (same host, its pid dead, or the
    pid reused by a process started later) is stale and removed; a live one named ``NAME``, or whose ``claim``
    ``conflicts(claim, its_claim)``, refuses this one with :class:`LockedError` naming its holder. A holder on
    another host cannot be checked and counts as live. The read-check-write runs under ``flock`` on
    ``folder/.guard``, so two processes starting at once cannot both take conflicting locks.

    Returns the lock and a description of each stale lock removed.
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise cannot_write(folder, error) from error
    with _guard(folder):
        recovered = []
        for other in sorted(folder.glob("*.lock")):
            holder = _read_holder(other)
            if holder is None or not _alive(holder):
                with contextlib.suppress(FileNotFoundError):
                    other.unlink()
                recovered.append(f"{other.name} ({describe_holder(holder)})")
                continue
            if other.name == f"{name}.lock" or conflicts(claim, holder.get("claim", {})):
                raise LockedError(f"{what} is locked by {describe_holder(holder)}; wait for it to end, or if that "
                                  f"process is gone, delete {other}")
        token = uuid.uuid4().hex
        holder = {"host": socket.gethostname(), "pid": os.getpid(), "start_ticks": _start_ticks(os.getpid()),
                  "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "token": token, "claim": claim}
        path = folder / f"{name}.lock"
        atomic_write(path, json.dumps(holder, indent=1) + "\n")
    return FolderLock(path, token), recovered


def describe_holder(holder: dict | None) -> str:
    if holder is None:
        return "unreadable"
    label = holder.get("claim", {}).get("label")
    return (f"process {holder.get('pid')} on host {holder.get('host')} since {holder.get('since')}"
            + (f", {label}" if label else ""))


def _read_holder(path: Path) -> dict | None:
    try:
        holder = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return holder if isinstance(holder, dict) and isinstance(holder.get("pid"), int) else None


def _alive(holder: dict) -> bool:
    if holder.get("host") != socket.gethostname():
        return True  # no way to look at another machine's processes
    pid = holder["pid"]
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it exists, another user's
    recorded, now = holder.get("start_ticks"), _start_ticks(pid)
    return recorded is None or now is None or recorded == now


def _start_ticks(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (Linux ``/proc/PID/stat`` field 22), to tell a reused
    pid from the lock's holder; None where there is no ``/proc``."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
        return int(text.rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


@contextlib.contextmanager
def _guard(folder: Path):
    try:
        import fcntl
    except ImportError:  # no flock (Windows): the lock files alone
        yield
        return
    try:
        descriptor = os.open(folder / ".guard", os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as error:
        raise cannot_write(folder / ".guard", error) from error
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX)
        yield
    finally:
        os.close(descriptor)
