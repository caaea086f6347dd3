"""Files that are complete or absent: write to a temporary file beside the target, fsync, then rename.

Used by everything that stores results (sweeps, the comparison, tuning), so that an interrupted run never leaves
half a file behind under the final name.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import tempfile
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write to a temporary file beside ``path``, fsync, then ``os.replace``: readers see all of it or nothing."""
    path = Path(path)
    if isinstance(data, str):
        data = data.encode()
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp's 0600 → the permissions open() would have given
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise
    _fsync_directory(path.parent)


def _umask() -> int:
    if "umask" not in _UMASK:
        _UMASK["umask"] = os.umask(0o022)
        os.umask(_UMASK["umask"])
    return _UMASK["umask"]


_UMASK: dict[str, int] = {}


def atomic_parquet(frame: pd.DataFrame, path: Path) -> None:
    """Write ``frame`` (without its index) as a Parquet file at ``path``, atomically."""
    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), sink)
    atomic_write(path, sink.getvalue().to_pybytes())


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
