"""The closed loop: one ``lax.scan`` for the hard, relaxed and straight-through modes, ``rollout`` and batched
``evaluate``. Imports ``core``, ``model`` and ``planners``."""
