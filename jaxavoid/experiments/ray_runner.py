"""A sweep's chunks as Ray tasks (``jaxavoid sweep SPEC --ray``, ``run_design(..., ray=True)``; the ``ray`` extra).

One task per chunk: it evaluates the chunk's C parameter sets on the S scenarios and writes the chunk's part and
checksum atomically into the sweep's folder, which every node must see at the same path (a shared file system).
The driver, the process that called :func:`jaxavoid.experiments.sweep.run_design`, has already written the
manifest and the design and holds the sweep's (or shard's) lock; it only waits for the tasks. A task whose worker
process dies (killed, out of memory, its node lost) is run again by Ray, up to ``retries`` times; since a part
appears only by an atomic rename, a killed attempt leaves at most a temporary file and the retry writes the same
part. A lost driver or head node is recovered by running the sweep again with ``resume``: the parts on disk, not
the scheduler, are the state.

Each worker compiles the closed loop once for the chunk shape (the first task it runs) and reuses it after.
``ray`` is imported here alone, and only when a sweep asks for it.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxavoid.core.validation import ValidationError


class RayTaskError(ValidationError):
    """A chunk's task failed on Ray (after its retries); the message names the chunk and the cause."""


def import_ray():
    """The ``ray`` module, or a one-line :class:`ValidationError` saying how to install it."""
    try:
        import ray
    except ImportError as error:
        raise ValidationError(f"--ray needs the ray extra (pip install 'jaxavoid[ray]'): {error}") from None
    return ray


def run_chunks(job, todo, *, address: str | None, retries: int, stored, device_count: int = 1) -> None:
    """Run chunk k of ``job`` (a :class:`jaxavoid.experiments.sweep.ChunkJob`) as one Ray task for each k in
    ``todo``, calling ``stored(k, sets)`` in this process as each part is on disk.

    Each task shards its chunk over the first ``device_count`` devices of its worker (all of them where it has
    fewer). The driver passes its own count: the per-device batch shape then matches the single-process sweep's,
    and XLA's CPU code, whose float32 rounding depends on that shape, gives the same rows bit for bit.

    Connects to the cluster at ``address`` unless this process is connected to one already (then it is used as
    it is); with neither, starts a local one (and shuts it down at the end)."""
    if not todo:
        return
    ray = import_ray()
    started_here = not ray.is_initialized()
    if started_here:
        try:
            ray.init(address=address, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as error:
            raise ValidationError(f"cannot connect to the Ray cluster {address or '(local)'}: "
                                  f"{_first_line(error)}") from None
    try:
        task = ray.remote(max_retries=retries, retry_exceptions=False)(_run_task)
        shared = ray.put(_portable(job))
        pending = {task.remote(shared, k, device_count): k for k in todo}
        failures = []  # the other tasks go on: their parts are kept, and a resume computes only the failed chunks
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1)
            for reference in finished:
                k = pending.pop(reference)
                try:
                    stored(k, ray.get(reference))
                except ray.exceptions.RayError as error:
                    failures.append(_failure(ray, k, error, retries))
        if failures:
            more = f" ({len(failures)} of {len(todo)} chunks failed)" if len(failures) > 1 else ""
            error = failures[0]
            raise type(error)(f"{error}{more}")
    finally:
        if started_here:
            ray.shutdown()


def _failure(ray, k: int, error, retries: int) -> ValidationError:
    """The one-line error for chunk k's failed task: the task's own ValidationError, or what killed it."""
    if isinstance(error, ray.exceptions.RayTaskError):  # the task raised (not retried)
        cause = getattr(error, "cause", None)
        if isinstance(cause, ValidationError):
            return type(cause)(str(cause))
        return RayTaskError(f"chunk {k} failed in its Ray task: {_first_line(cause or error)}")
    return RayTaskError(f"chunk {k} failed on Ray after {retries} retries: {_first_line(error)}; rerun with --resume")


def _run_task(job, k: int, device_count: int) -> int:
    """One chunk, in a Ray worker, on its first ``device_count`` devices: evaluate, write the part and its
    checksum; returns the number of sets."""
    return job.store(k, job.evaluate(k, jax.devices()[:device_count]))


def _portable(job):
    """The job with its scenarios and base parameters as NumPy arrays (device buffers do not travel)."""
    to_numpy = lambda tree: jax.tree_util.tree_map(np.asarray, tree)  # noqa: E731
    return dataclasses.replace(job, scenarios=to_numpy(job.scenarios), base=to_numpy(job.base))


def _first_line(error) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__
