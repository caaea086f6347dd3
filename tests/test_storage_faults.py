"""Faults in a sweep's storage: a second run of the same chunks is refused naming the lock's holder, a stale lock
is recovered, different shards run at once; a truncated or corrupted part is detected, recomputed and reported; a
full disk or a denied write leaves no partial file and ends the command with one line and exit status 2.

The lock holders are small child processes that take a lock and wait (they import the storage layer, not the
closed loop); the sweeps share test_shards.py's spec, so the loop compiles once per process.
"""

from __future__ import annotations

import errno
import os
import socket
import subprocess
import sys

import pytest

from jaxavoid.cli import main
from jaxavoid.core import files
from jaxavoid.experiments import storage
from jaxavoid.experiments.storage import LockedError
from jaxavoid.experiments.sweep import run_sweep
from jaxavoid.experiments.sweep_storage import load_results
from tests.test_shards import CHUNKS, SPEC, assert_same_rows, child_env, write_spec

_HOLDER = """
import os, sys
from pathlib import Path
from jaxavoid.experiments.sweep_storage import lock_shard

out, index, count, mode = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
lock, _ = lock_shard(out, (index, count), int(sys.argv[5]))
print(os.getpid(), flush=True)
if mode == "die":
    os._exit(0)  # gone without releasing: the lock file stays, stale
sys.stdin.read()  # hold until the parent closes our stdin
lock.release()
"""


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return run_sweep(SPEC, tmp_path_factory.mktemp("reference"), progress=False)


def hold_lock(tmp_path, out, shard, mode="hold"):
    """A child process holding the lock of ``shard`` on ``out``; returns it and its pid."""
    script = tmp_path / "holder.py"
    script.write_text(_HOLDER)
    child = subprocess.Popen([sys.executable, str(script), str(out), str(shard[0]), str(shard[1]), mode,
                              str(CHUNKS)], env=child_env(), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    line = child.stdout.readline()
    assert line.strip().isdigit(), f"the holder said {line!r}: {child.stderr.read()}"
    return child, int(line)


def release(child):
    child.stdin.close()
    child.wait(timeout=60)
    child.stdout.close()
    child.stderr.close()


def test_a_second_run_of_the_same_chunks_is_refused_naming_the_holder(reference, tmp_path, capsys):
    out = tmp_path / "locked"
    child, pid = hold_lock(tmp_path, out, (0, 1))
    try:
        holder = f"process {pid} on host {socket.gethostname()}"
        for shard in ((0, 1), (0, 2), (1, 2)):  # the whole sweep overlaps every shard
            with pytest.raises(LockedError, match=f"is locked by {holder} since .*, the whole sweep; wait for it"):
                run_sweep(SPEC, out, progress=False, shard=shard, resume=True)
        assert main(["sweep", write_spec(tmp_path), "--out", str(out), "--quiet", "--resume"]) == 2
        error = capsys.readouterr().err.strip()
        assert error.startswith("jaxavoid sweep: error: the whole sweep of ") and holder in error
        assert len(error.splitlines()) == 1 and "Traceback" not in error
        assert sorted(p.name for p in (out / "parts").iterdir()) == [], "a refused run computed something"
    finally:
        release(child)
    assert child.returncode == 0
    # once the holder is done the same run goes ahead
    assert_same_rows(run_sweep(SPEC, out, progress=False, resume=True), reference)


def test_different_shards_run_while_one_is_held(reference, tmp_path):
    out = tmp_path / "shards"
    child, pid = hold_lock(tmp_path, out, (0, 2))
    try:
        with pytest.raises(LockedError, match=f"shard 0/2 of .* is locked by process {pid} .*, shard 0/2"):
            run_sweep(SPEC, out, progress=False, shard=(0, 2))
        # shard 0/3 (chunk 0) overlaps shard 0/2 (chunks 0, 2); shard 1/2 (chunk 1) does not
        with pytest.raises(LockedError, match="shard 0/3 of"):
            run_sweep(SPEC, out, progress=False, shard=(0, 3))
        other = run_sweep(SPEC, out, progress=False, shard=(1, 2))
        assert other.computed_chunks == 1 and other.missing_chunks == (0, 2)
        assert sorted(p.name for p in (out / "locks").glob("*.lock")) == ["shard-0-of-2.lock"]
    finally:
        release(child)
    assert_same_rows(run_sweep(SPEC, out, progress=False, shard=(0, 2)), reference)


def test_a_stale_lock_is_recovered(reference, tmp_path, capsys):
    out = tmp_path / "stale"
    child, pid = hold_lock(tmp_path, out, (0, 1), mode="die")
    release(child)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # the holder is gone, its lock is not
    assert (out / "locks" / "shard-0-of-1.lock").exists()
    assert main(["sweep", write_spec(tmp_path), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert f"removed the stale lock shard-0-of-1.lock (process {pid} on host {socket.gethostname()}" in printed
    assert_same_rows(load_results(out), reference)
    assert list((out / "locks").glob("*.lock")) == []


def test_a_lock_whose_pid_was_reused_is_stale(tmp_path):
    """The lock names this very pid but another start time: the process that took it is gone."""
    import json

    folder = tmp_path / "locks"
    lock, _ = storage.acquire_lock(folder, "a", {}, lambda mine, theirs: True, "a")
    holder = json.loads(lock.path.read_text())
    assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
    with pytest.raises(LockedError, match=f"b is locked by process {os.getpid()}"):
        storage.acquire_lock(folder, "b", {}, lambda mine, theirs: True, "b")
    if holder["start_ticks"] is None:
        pytest.skip("no /proc: a reused pid cannot be told from its first process")
    lock.path.write_text(json.dumps(holder | {"start_ticks": holder["start_ticks"] - 1}))
    _, recovered = storage.acquire_lock(folder, "b", {}, lambda mine, theirs: True, "b")
    assert recovered == [f"a.lock (process {os.getpid()} on host {socket.gethostname()} since {holder['since']})"]


def test_damaged_parts_are_detected_recomputed_and_reported(reference, tmp_path, capsys):
    out = tmp_path / "damaged"
    run_sweep(SPEC, out, progress=False)
    parts = out / "parts"
    truncated, flipped = parts / "chunk-00001.parquet", parts / "chunk-00002.parquet"
    truncated.write_bytes(truncated.read_bytes()[:100])
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit: still a readable Parquet file, perhaps, but not the one written
    flipped.write_bytes(bytes(data))
    untouched = (parts / "chunk-00000.parquet").stat().st_mtime_ns

    loaded = load_results(out)
    assert loaded.missing_chunks == (1, 2) and not loaded.complete
    assert [k for k, _ in loaded.repaired_chunks] == [1, 2]
    assert all("checksum mismatch" in reason for _, reason in loaded.repaired_chunks)
    assert main(["sweep", write_spec(tmp_path), "--out", str(out), "--quiet", "--resume"]) == 0
    printed = capsys.readouterr().out
    assert "chunk 1: damaged part (checksum mismatch (truncated or corrupted)), recomputed" in printed
    assert "chunk 2: damaged part (checksum mismatch (truncated or corrupted)), recomputed" in printed
    assert "2 of 3 chunks computed" in printed
    assert (parts / "chunk-00000.parquet").stat().st_mtime_ns == untouched, "a sound part was recomputed"
    assert_same_rows(load_results(out), reference)
    # the checksums are sha256sum lines: the standard tool agrees
    check = subprocess.run(["sha256sum", "-c", *[f"../checksums/chunk-{k:05d}.parquet.sha256" for k in range(CHUNKS)]],
                           cwd=parts, capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr


def test_a_part_without_a_checksum_is_checked_by_its_sets(reference, tmp_path):
    """Parts written before checksums were kept have no sidecar: accepted when they hold their chunk's sets."""
    out = tmp_path / "legacy"
    run_sweep(SPEC, out, progress=False)
    (out / "checksums" / "chunk-00001.parquet.sha256").unlink()
    assert load_results(out).complete
    (out / "checksums" / "chunk-00002.parquet.sha256").unlink()
    (out / "parts" / "chunk-00002.parquet").write_bytes(b"PAR1 not a part")
    loaded = load_results(out)
    assert loaded.missing_chunks == (2,) and loaded.repaired_chunks[0][1].startswith("unreadable")


def fail_writes_of(fragment: str, written: int):
    """A stand-in for the durable write that, for a temporary file whose path holds ``fragment``, writes the first
    ``written`` bytes and then fails as a full disk does."""
    real = files._write_durably

    def write(handle, data):
        name = os.readlink(f"/proc/self/fd/{handle.fileno()}")
        if fragment in name:
            handle.write(data[:written])
            handle.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(handle, data)

    return write


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc to tell the files apart")
def test_a_full_disk_leaves_no_partial_file_and_one_line(reference, tmp_path, capsys, monkeypatch):
    out = tmp_path / "full"
    monkeypatch.setattr(files, "_write_durably", fail_writes_of("/parts/.chunk-00001.parquet.", 100))
    assert main(["sweep", write_spec(tmp_path), "--out", str(out), "--quiet"]) == 2
    error = capsys.readouterr().err.strip()
    assert error == f"jaxavoid sweep: error: cannot write {out / 'parts' / 'chunk-00001.parquet'}: " \
                    "No space left on device"
    assert sorted(p.name for p in (out / "parts").iterdir()) == ["chunk-00000.parquet"]
    assert [p for p in out.rglob("*.tmp")] == [], "a temporary file was left behind"
    assert list((out / "locks").glob("*.lock")) == [], "the failed run kept its lock"
    monkeypatch.undo()
    assert main(["sweep", write_spec(tmp_path), "--out", str(out), "--quiet", "--resume"]) == 0
    assert "2 of 3 chunks computed" in capsys.readouterr().out
    assert_same_rows(load_results(out), reference)


def test_a_full_disk_on_the_manifest_is_one_line_too(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(files, "_write_durably", fail_writes_of("/.manifest.json.", 10))
    out = tmp_path / "early"
    assert main(["sweep", write_spec(tmp_path), "--out", str(out), "--quiet"]) == 2
    error = capsys.readouterr().err.strip()
    assert error == f"jaxavoid sweep: error: cannot write {out / 'manifest.json'}: No space left on device"
    assert os.listdir(out) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_one_line(tmp_path, capsys):
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        assert main(["sweep", write_spec(tmp_path), "--out", str(folder / "out"), "--quiet"]) == 2
    finally:
        folder.chmod(0o755)
    error = capsys.readouterr().err.strip()
    assert error.startswith(f"jaxavoid sweep: error: cannot write {folder / 'out'}: Permission denied")
    assert os.listdir(folder) == []

