"""Several batches of different sizes evaluated in one call, the metrics returned in the input order.

A group is a batched Scenario and the input positions of its scenarios; each is evaluated with its own obstacle
capacity (``SimConfig.obstacle_capacity`` set to the batch's N), one compiled rollout per distinct shape. The
calls are dispatched one after another without waiting (JAX runs them asynchronously) and read back at the end.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxavoid.core.validation import ValidationError
from jaxavoid.model.metrics import Metrics
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.sim.loop import evaluate


def _pairs(groups):
    if hasattr(groups, "batches") and hasattr(groups, "positions"):
        return list(zip(groups.batches, groups.positions, strict=True))
    return [(batch, tuple(positions)) for batch, positions in groups]


def evaluate_groups(groups, params: Params | None = None, config: SimConfig | None = None, *,
                    devices=None) -> Metrics:
    """Evaluate every group (a :class:`~jaxavoid.recorded.groups.Groups`, or (batch, positions) pairs) under
    ``params`` and ``config`` (its ``obstacle_capacity`` replaced by each batch's) and return NumPy
    :class:`~jaxavoid.model.metrics.Metrics` of shape (S,) or (P, S), S the positions over all groups, each
    scenario at its input position."""
    config = SimConfig() if config is None else config
    pairs = _pairs(groups)
    if not pairs:
        raise ValidationError("evaluate_groups needs at least one group")
    order = np.concatenate([np.asarray(positions, int) for _, positions in pairs])
    if not np.array_equal(np.sort(order), np.arange(order.size)):
        raise ValidationError(f"the groups' positions must cover 0 … {order.size - 1} once each")
    pending = [evaluate(batch, params, dataclasses.replace(config, obstacle_capacity=batch.obstacles.capacity),
                        devices=devices).metrics for batch, _ in pairs]
    parts = jax.device_get(pending)
    fields = {}
    for field in dataclasses.fields(Metrics):
        values = np.concatenate([np.asarray(getattr(part, field.name)) for part in parts], axis=-1)
        result = np.empty_like(values)
        result[..., order] = values
        fields[field.name] = result
    return Metrics(**fields)
