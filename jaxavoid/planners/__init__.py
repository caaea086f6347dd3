"""Planners: one module each, its hard and its relaxed decision side by side, behind one protocol
(:mod:`jaxavoid.planners.base`), looked up by ``SimConfig.method`` in :data:`PLANNERS`.

Adding a planner means one module that defines a :class:`~jaxavoid.planners.base.Planner` and one entry below.
"""

from jaxavoid.core.registry import register_method
from jaxavoid.planners import apf, direct, dwa, free_sectors, policy
from jaxavoid.planners.base import Context, Decision, Planner, Situation, decide, straight_through

PLANNERS: dict[str, Planner] = {planner.name: planner for planner in (
    free_sectors.PLANNER,
    apf.PLANNER,
    dwa.PLANNER,
    direct.PLANNER,
    policy.PLANNER,
)}
for _planner in PLANNERS.values():
    register_method(_planner.name)

# The planners that run with the default Params(): every comparison and sweep over "all methods" means these. A
# learned planner ("policy") needs its weights in Params(policy=...) and joins a comparison when given them.
METHODS = tuple(name for name, planner in PLANNERS.items() if not planner.learned)


def get_planner(name: str) -> Planner:
    """The registered planner called ``name`` (``SimConfig`` has refused unknown names already)."""
    return PLANNERS[name]


__all__ = ["METHODS", "PLANNERS", "Context", "Decision", "Planner", "Situation", "decide", "get_planner",
           "straight_through"]
