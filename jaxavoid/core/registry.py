"""The names of the registered planners, so that ``SimConfig(method=...)`` can refuse an unknown one on the host
without the model layer importing the planners. :mod:`jaxavoid.planners` registers each planner here once."""

from __future__ import annotations

_METHODS: list[str] = []


def register_method(name: str) -> None:
    """Make ``name`` a valid ``SimConfig.method`` (registering twice is harmless)."""
    if name not in _METHODS:
        _METHODS.append(name)


def method_names() -> tuple[str, ...]:
    """The registered planner names, in registration order."""
    return tuple(_METHODS)
