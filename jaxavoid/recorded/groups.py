"""Scenes grouped by size, so that no scene is padded to the largest one (``load_many(..., group=True)``).

Padding costs as much as real rows: a batch runs at the speed of its largest scene's disc rows N, edge segments K
and recording length T. Each scene is put in the bucket of (⌈N⌉₂, ⌈K⌉₂, ⌈T⌉₂), each figure rounded up to a power
of two (N at least 8, K at least 16, T at least 64), and each bucket becomes one batch padded to its own largest
sizes: within a group no figure exceeds twice the smallest bucket member's rounded one. A handful of groups
compile a handful of times; :func:`jaxavoid.sim.groups.evaluate_groups` evaluates them in one call and returns
the metrics in the input order.
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class Groups:
    """``batches``: batched Scenarios; ``positions``: for each, the input positions of its scenes (tuple of int
    tuples); ``infos``: every scene's :class:`~jaxavoid.recorded.commonroad.RecordedInfo`, in input order."""

    batches: tuple
    positions: tuple
    infos: list

    def __len__(self) -> int:
        return len(self.batches)

    @property
    def count(self) -> int:
        """S, the scenes over all groups."""
        return sum(len(p) for p in self.positions)


def _bucket(value: int, floor: int) -> int:
    return max(floor, 1 << max(math.ceil(math.log2(max(value, 1))), 0))


def size_key(discs: int, edge_segments: int, steps: int) -> tuple[int, int, int]:
    """The bucket of a scene (module docstring)."""
    return _bucket(discs, 8), _bucket(edge_segments, 16), _bucket(steps, 64)


def group_scenes(scenes, build) -> Groups:
    """``scenes`` (the loader's host scenes) grouped by :func:`size_key`; ``build(members)`` turns a group's
    scenes into (batch, infos). Groups come in the order of their first member."""
    buckets: dict[tuple, list[int]] = {}
    for position, scene in enumerate(scenes):
        segments = max(sum(p.shape[0] - 1 for p in side) for side in (scene.left, scene.right))
        key = size_key(scene.radius.shape[0], segments, scene.position.shape[0])
        buckets.setdefault(key, []).append(position)
    batches, positions, infos = [], [], [None] * len(scenes)
    for members in buckets.values():
        batch, member_infos = build([scenes[i] for i in members])
        batches.append(batch)
        positions.append(tuple(members))
        for i, info in zip(members, member_infos, strict=True):
            infos[i] = info
    return Groups(tuple(batches), tuple(positions), infos)
