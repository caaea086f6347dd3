"""A trained policy as one file: ``policy.npz`` holds the actor's weights and, as JSON in ``meta``, the network's
architecture, the observation layout (every entry's name) and the action mode. NumPy only, so that
``jaxavoid.load_policy`` works without the ``rl`` extra.

    meta = {"format": "jaxavoid-policy", "version": 1, "layout": {"action", "obstacles", "direction_range",
            "residual_scale", "hidden"}, "architecture": "mlp tanh", "layers": [[in, out], ...],
            "observation": [names], ...}
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from jaxavoid.core.files import atomic_write
from jaxavoid.core.validation import ValidationError
from jaxavoid.planners.policy import PolicyLayout, PolicyWeights, observation_names

FORMAT, VERSION = "jaxavoid-policy", 1


def policy_meta(weights: PolicyWeights, extra: dict | None = None) -> dict:
    """The JSON description of ``weights`` (module docstring); ``extra`` (JSON values) is stored beside it."""
    layout = weights.layout
    return {"format": FORMAT, "version": VERSION, "architecture": "mlp tanh hidden, linear output (Gaussian mean)",
            "layout": {"action": layout.action, "obstacles": layout.obstacles,
                       "direction_range": layout.direction_range, "residual_scale": layout.residual_scale,
                       "hidden": list(layout.hidden)},
            "layers": [list(np.shape(kernel)) for kernel in weights.kernels],
            "observation": observation_names(layout), **(extra or {})}


def save_policy(weights: PolicyWeights, path, extra: dict | None = None) -> Path:
    """Write ``weights`` to ``path`` (``.npz``) in one file, atomically (:func:`~jaxavoid.core.files.atomic_write`)."""
    if not isinstance(weights, PolicyWeights):
        raise ValidationError(f"save_policy takes PolicyWeights, got {type(weights).__name__}")
    arrays = {f"kernel{i}": np.asarray(k, np.float32) for i, k in enumerate(weights.kernels)}
    arrays |= {f"bias{i}": np.asarray(b, np.float32) for i, b in enumerate(weights.biases)}
    arrays["meta"] = np.array(json.dumps(policy_meta(weights, extra)))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path = Path(path)
    atomic_write(path, buffer.getvalue())
    return path


def load_policy(path) -> PolicyWeights:
    """The :class:`~jaxavoid.planners.policy.PolicyWeights` saved at ``path``: use them as
    ``Params(policy=load_policy(FILE))`` with ``SimConfig(method="policy")``. A file that is not a policy, or whose
    shapes contradict its layout, is refused with a :class:`~jaxavoid.core.validation.ValidationError`."""
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError) as error:
        raise ValidationError(f"cannot read a policy from {str(path)!r}: {error}") from None
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except (KeyError, ValueError):
        raise ValidationError(f"{str(path)!r} is not a jaxavoid policy file (no meta)") from None
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise ValidationError(f"{str(path)!r} is not a version-{VERSION} jaxavoid policy file")
    try:
        layout = PolicyLayout(**{**meta["layout"], "hidden": tuple(meta["layout"]["hidden"])})
    except (KeyError, TypeError) as error:  # a missing or unknown layout field
        raise ValidationError(f"{str(path)!r}: bad policy layout in meta ({error})") from None
    count = len(layout.hidden) + 1
    try:
        kernels = tuple(np.asarray(arrays[f"kernel{i}"], np.float32) for i in range(count))
        biases = tuple(np.asarray(arrays[f"bias{i}"], np.float32) for i in range(count))
    except KeyError as error:
        raise ValidationError(f"{str(path)!r}: missing layer {error}") from None
    sizes = (layout.observation_size, *layout.hidden, layout.action_size)
    for i, (kernel, bias) in enumerate(zip(kernels, biases, strict=True)):
        if kernel.shape != (sizes[i], sizes[i + 1]) or bias.shape != (sizes[i + 1],):
            raise ValidationError(f"{str(path)!r}: layer {i} has shapes {kernel.shape}, {bias.shape}; the layout "
                                  f"needs {(sizes[i], sizes[i + 1])}, {(sizes[i + 1],)}")
        if not (np.all(np.isfinite(kernel)) and np.all(np.isfinite(bias))):
            raise ValidationError(f"{str(path)!r}: layer {i} holds non-finite weights")
    return PolicyWeights(kernels=kernels, biases=biases, layout=layout)
