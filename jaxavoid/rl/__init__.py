"""Learning from the paper's reward (§1.3): the closed loop as a gymnax environment, PPO in JAX, adapters.

Needs the optional extra ``rl`` (gymnax, gymnasium) for everything but :func:`load_policy` and
:func:`save_policy`, which use NumPy only. Names resolve on first use, so ``import jaxavoid.rl`` loads nothing
heavy.

- :class:`AvoidEnv`, :class:`EnvState`, :class:`EnvParams` (:mod:`jaxavoid.rl.env`);
- :func:`make_train`, :class:`PPOConfig` (:mod:`jaxavoid.rl.ppo`);
- :func:`legacy` and :class:`AvoidVectorEnv` (:mod:`jaxavoid.rl.adapters`);
- :func:`load_policy`, :func:`save_policy` (:mod:`jaxavoid.rl.policy_file`).
"""

from __future__ import annotations

import importlib as _importlib

_HOMES = {
    "AvoidEnv": "jaxavoid.rl.env", "EnvState": "jaxavoid.rl.env", "EnvParams": "jaxavoid.rl.env",
    "make_train": "jaxavoid.rl.ppo", "PPOConfig": "jaxavoid.rl.ppo",
    "legacy": "jaxavoid.rl.adapters", "AvoidVectorEnv": "jaxavoid.rl.adapters",
    "load_policy": "jaxavoid.rl.policy_file", "save_policy": "jaxavoid.rl.policy_file",
}


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module 'jaxavoid.rl' has no attribute {name!r}")
    value = getattr(_importlib.import_module(_HOMES[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOMES))


__all__ = sorted(_HOMES)
