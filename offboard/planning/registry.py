"""The planner registry: a mission's ``[planner] kind`` names a :class:`PlannerSpec`.

A spec gives the planner's typed parameter dataclass (see :mod:`offboard.planning.params`)
and a factory. The built-in planners are registered here. Another package adds its own
through the ``offboard.planners`` entry-point group; the entry point names a
``PlannerSpec`` (or a function without arguments that returns one)::

    [project.entry-points."offboard.planners"]
    my_planner = "my_package.planner:SPEC"

In-process (tests, notebooks), :func:`register` does the same.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from offboard.planning.base import Planner, PlannerContext

__all__ = ["PlannerSpec", "ENTRY_POINT_GROUP", "register", "unregister", "get_spec", "kinds"]

ENTRY_POINT_GROUP = "offboard.planners"


@dataclass(frozen=True)
class PlannerSpec:
    """A planner kind: its parameters (a frozen dataclass type) and how to build one."""

    kind: str
    params_type: type
    factory: Callable[[Any, PlannerContext], Planner]
    description: str = ""

    def build(self, params: Any, context: PlannerContext) -> Planner:
        if not isinstance(params, self.params_type):
            raise TypeError(f"planner {self.kind!r} takes {self.params_type.__name__}, "
                            f"got {type(params).__name__}")
        return self.factory(params, context)


def _nsb() -> PlannerSpec:
    from offboard.planning.nsb import NsbParams, NsbPlanner

    return PlannerSpec("nsb", NsbParams, lambda p, ctx: NsbPlanner(p),
                       "null-space behavioural fusion (seed 002)")


def _geometric() -> PlannerSpec:
    from offboard.planning.reactive.geometric import GeometricParams, GeometricPlanner

    return PlannerSpec("geometric", GeometricParams, lambda p, ctx: GeometricPlanner(p),
                       "point of closest approach and miss distance (seed 004)")


def _repulsion() -> PlannerSpec:
    from offboard.planning.reactive.repulsion import RepulsionParams, RepulsionPlanner

    return PlannerSpec("repulsion", RepulsionParams, lambda p, ctx: RepulsionPlanner(p),
                       "velocity-dependent repulsion forces (seed 004)")


def _astar() -> PlannerSpec:
    from offboard.planning.reactive.astar import AstarParams, AstarPlanner

    return PlannerSpec("astar", AstarParams, lambda p, ctx: AstarPlanner(p),
                       "grid path re-planning with A* search (seed 004)")


def _dmpc() -> PlannerSpec:
    from offboard.planning.dmpc.planner import DmpcParams, DmpcPlanner

    return PlannerSpec("dmpc", DmpcParams, lambda p, ctx: DmpcPlanner(p),
                       "distributed receding-horizon MPC on OSQP (seed 000)")


def _trajectory() -> PlannerSpec:
    from offboard.planning.trajopt.params import TrajectoryParams
    from offboard.planning.trajopt.planner import TrajectoryPlanner

    return PlannerSpec("trajectory", TrajectoryParams, TrajectoryPlanner,
                       "fly a plan optimised offline by pseudospectral collocation "
                       "(seeds 001, 003; offboard plan)")


_BUILTIN: dict[str, Callable[[], PlannerSpec]] = {
    "nsb": _nsb, "geometric": _geometric, "repulsion": _repulsion, "astar": _astar,
    "dmpc": _dmpc, "trajectory": _trajectory}
_registered: dict[str, PlannerSpec] = {}


def register(spec: PlannerSpec) -> None:
    """Register a planner kind in this process (a built-in name cannot be replaced)."""
    if spec.kind in _BUILTIN:
        raise ValueError(f"planner kind {spec.kind!r} is built in")
    _registered[spec.kind] = spec


def unregister(kind: str) -> None:
    _registered.pop(kind, None)


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def kinds() -> list[str]:
    """Every planner kind known: built in, registered, and from entry points."""
    return sorted(set(_BUILTIN) | set(_registered) | set(_entry_points()))


def get_spec(kind: str) -> PlannerSpec:
    """The spec of ``kind``; KeyError names the known kinds."""
    if kind in _BUILTIN:
        return _BUILTIN[kind]()
    if kind in _registered:
        return _registered[kind]
    ep = _entry_points().get(kind)
    if ep is None:
        raise KeyError(f"unknown planner kind {kind!r} (known: {', '.join(kinds())})")
    obj = ep.load()
    spec = obj() if callable(obj) and not isinstance(obj, PlannerSpec) else obj
    if not isinstance(spec, PlannerSpec):
        raise KeyError(f"entry point {ep.value!r} of planner {kind!r} is not a PlannerSpec")
    if spec.kind != kind:
        raise KeyError(f"entry point {kind!r} gives a spec of kind {spec.kind!r}")
    return spec
