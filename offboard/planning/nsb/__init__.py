"""Null-space-based (NSB) behavioural formation planner of seed 002.

Each vehicle ``i`` fuses three prioritised tasks into one velocity setpoint:

1. obstacle and inter-vehicle collision avoidance (highest),
2. formation keeping about a virtual leader ``p_c``,
3. goal attraction (lowest),

with the seed's fusion formula

    v_NSB = v_1 + N(J_1) [v_2 + N(J_2) v_3],   v_k = J_k^+ sigma_dot_k,d,
    N(J)  = I - J^+ J,

which guarantees ``J_1 v_NSB = sigma_dot_1,d``: the lower tasks only act in the null
space of the avoidance task and never move a vehicle along an active obstacle normal.
Under the reciprocal rule task 1 also holds rows of vehicle pairs, whose Jacobians span
both vehicles' velocities; the vehicles tied by such rows are fused together.

Everything but the planner class is a pure function of arrays, vectorised with the
vehicles on the leading axis (shapes ``(..., k, 3)`` for stacked task Jacobians), so one
implementation serves one vehicle and the whole fleet. World frame NED, metres, seconds.

Choices the seed leaves open, made here:

* The formation centre is a *virtual leader* that moves towards the goal with the
  seed's goal-attraction gain, slowed while vehicles are far from their slots; its
  velocity ``v_c`` is fed forward in the formation task (the seed's "the centroid
  moves independently or its velocity is known").
* With ``J_f = I`` the null space of task 2 is ``{0}``, so task 3 has no effect
  wherever task 2 is on (which, here, is always). The fusion is still computed in full,
  as the seed writes it; goal progress comes from the leader, who is attracted to the
  goal by the same law as task 3.
* Several active avoidance rows (obstacles and neighbours) are stacked into one task
  ``J_1`` (k x 3); ``v_1 = J_1^+ sigma_dot`` is the least-squares solution when k > 3 or
  rows are dependent (then ``J_1 v = sigma_dot`` holds only in the least-squares sense).
* Inter-vehicle avoidance, ``NsbParams.neighbour_rule``:

  - ``'reciprocal'`` (default): a pair's distance is one task of both vehicles, held to
    ``dD/dt >= h(D)`` with seed 002's ``h = lambda_o (d_safe - D)`` inside ``d_safe`` and a
    closing-speed limit outside it, each vehicle taking half the rate (all of it when
    the other is inactive). The pair rows that bind are the ones on, and a roundabout
    breaks symmetric deadlock between vehicles flying to goals of their own. The law,
    the choice of rows and the argument that it does not oscillate are given with the
    code (:mod:`~offboard.planning.nsb.reciprocal`).
  - ``'lower_id'`` (seed 002's rule): an active drone i avoids active drones j < i only,
    with the row ``lambda_o (d_safe - D)`` switched on below ``d_safe``. The lowest-ID
    vehicle of a pair flies straight, and the other faces the whole closing speed alone:
    vehicles exchanging places through one point come within 0.3 m. Kept so that the
    seed's mission can be flown as the seed describes it.

  An inactive vehicle cannot avoid anyone: under either rule the active ones avoid it.
* With the reference integrated (below), a neighbour row acts on the closer of the
  reference pair and the measured pair (lower-ID rule), or on both (reciprocal rule), so
  a lagging vehicle is still kept clear.
* A moving obstacle's estimated velocity is fed forward in its row, so the *relative*
  distance obeys the seed's law: ``J (v_i - v_obs) = lambda_o (d_safe - D)``. For a static

The package, one job per module:

* :mod:`~offboard.planning.nsb.algebra`: pseudo-inverses, null-space projectors, the
  fusion, saturation;
* :mod:`~offboard.planning.nsb.tasks`: task 1's obstacle rows and the lower-ID rule,
  tasks 2 and 3, the virtual leader;
* :mod:`~offboard.planning.nsb.pairs`: the pair rows of the reciprocal rule and their
  saturation;
* :mod:`~offboard.planning.nsb.solver`: the least-distance problems of the reciprocal rule
  and their solvers (the compiled kernels in :mod:`~offboard.planning.nsb.active_set`);
* :mod:`~offboard.planning.nsb.reciprocal`: task 1 of the fleet under the reciprocal rule;
* :mod:`~offboard.planning.nsb.planner`: :class:`NsbPlanner` and :class:`NsbParams`.
"""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType

from offboard.planning.nsb.algebra import (
    RCOND,
    fuse,
    fuse_terms,
    null_space_projector,
    pinv_task,
    saturate,
    saturate_priority,
)
from offboard.planning.nsb.pairs import (
    NeighbourPairs,
    neighbour_pairs,
    pair_floor,
    pair_jacobian,
    pair_rate,
    pair_reach_m,
    pair_shares,
    roundabout_sidestep,
    saturate_groups,
)
from offboard.planning.nsb.planner import NsbParams, NsbPlanner
from offboard.planning.nsb.reciprocal import ReciprocalResult, reciprocal_avoidance
from offboard.planning.nsb.solver import (
    DEFAULT_SOLVER,
    Daqp,
    DualActiveSet,
    LeastDistance,
    LeastDistanceSolver,
    PairSystem,
    least_distance,
)
from offboard.planning.nsb.tasks import (
    avoidance_task,
    formation_task,
    goal_gain,
    goal_task,
    leader_velocity,
    lower_id_rule,
    obstacle_task,
    surface_distance,
    timed_leader,
)

__all__ = [
    "NsbParams",
    "NsbPlanner",
    "RCOND",
    "pinv_task",
    "null_space_projector",
    "fuse_terms",
    "fuse",
    "surface_distance",
    "obstacle_task",
    "avoidance_task",
    "lower_id_rule",
    "NeighbourPairs",
    "ReciprocalResult",
    "pair_rate",
    "pair_floor",
    "pair_reach_m",
    "neighbour_pairs",
    "pair_jacobian",
    "pair_shares",
    "roundabout_sidestep",
    "saturate_groups",
    "least_distance",
    "LeastDistanceSolver",
    "LeastDistance",
    "PairSystem",
    "DualActiveSet",
    "Daqp",
    "DEFAULT_SOLVER",
    "reciprocal_avoidance",
    "formation_task",
    "goal_gain",
    "goal_task",
    "leader_velocity",
    "timed_leader",
    "saturate",
    "saturate_priority",
]


def _modules() -> list[ModuleType]:
    """The package's modules (a kernel is found wherever it moves)."""
    return [importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)]


def kernels_cached() -> bool | None:
    """Whether numba's cache holds every compiled kernel of this package for its source
    and numba (None: it cannot tell). Without them, the planner's construction compiles
    them first: the first run after an install spends seconds there before it flies."""
    try:
        from numba.core.registry import CPUDispatcher

        kernels = list({id(v): v for m in _modules() for v in vars(m).values()
                        if isinstance(v, CPUDispatcher)}.values())
        # numba's own index of a kernel's cached versions; empty when the source or the
        # numba version changed since (numba's private API: any surprise is "cannot tell")
        return bool(kernels) and all(k._cache._cache_file._load_index()  # type: ignore[attr-defined]
                                     for k in kernels)
    except Exception:
        return None

