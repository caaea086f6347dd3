"""Files that are complete or absent: write to a temporary file beside the target, fsync, then rename.

Every layer that writes a file (policies and checkpoints in :mod:`jaxavoid.rl`, scenario files in
:mod:`jaxavoid.recorded`, results in :mod:`jaxavoid.experiments`) writes through :func:`atomic_write`, so that an
interrupted run never leaves half a file under the final name. A write that fails (full disk, denied write) removes
its temporary file and raises :class:`StorageError`, one line naming the file and the reason.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from jaxavoid.core.validation import ValidationError


class StorageError(ValidationError):
    """A file could not be written (full disk, denied write, ...); nothing partial is left under its name."""


def cannot_write(path, error: OSError) -> StorageError:
    """The one-line :class:`StorageError` for an ``OSError`` met while writing ``path``."""
    return StorageError(f"cannot write {path}: {error.strerror or error}")


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write to a temporary file beside ``path``, fsync, then ``os.replace``: readers see all of it or nothing.

    An ``OSError`` on the way (no space left, permission denied, ...) removes the temporary file and becomes a
    :class:`StorageError` naming ``path``; the file under ``path``, if any, is the previous one, untouched."""
    path = Path(path)
    if isinstance(data, str):
        data = data.encode()
    try:
        descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as error:
        raise cannot_write(path, error) from error
    try:
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp's 0600 → the permissions open() would have given
        with os.fdopen(descriptor, "wb") as handle:
            _write_durably(handle, data)
        os.replace(temporary, path)
    except BaseException as error:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        if isinstance(error, OSError):
            raise cannot_write(path, error) from error
        raise
    _fsync_directory(path.parent)


def _write_durably(handle, data: bytes) -> None:
    """All of ``data`` on the disk (a full disk shows here: in write, flush or fsync)."""
    handle.write(data)
    handle.flush()
    os.fsync(handle.fileno())


def _umask() -> int:
    if "umask" not in _UMASK:
        _UMASK["umask"] = os.umask(0o022)
        os.umask(_UMASK["umask"])
    return _UMASK["umask"]


_UMASK: dict[str, int] = {}


def _fsync_directory(folder: Path) -> None:
    """Make the rename itself durable (POSIX); a no-op where directories cannot be opened."""
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)


# ------------------------------------------------------------------------------------------------------- locks
