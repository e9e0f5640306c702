"""The safety filter: the smallest change to the planner's velocities that keeps the fleet safe.

At every tick each vehicle's command ``u`` (world NED, m/s) is the solution of

    min_u |u - u_planner|^2   s.t.  every row below,  |u| <= v_max,

solved exactly (:mod:`offboard.safety.qp`). The rows are barrier certificates in the
sense of Wang, Ames and Egerstedt (2017): each keeps a distance ``D`` above a margin by
bounding how fast the command may close on it, ``n . (u - v_other) <= c(gap)``, where
``n`` is the unit direction to the nearest point of the other body, ``v_other`` its
velocity and ``gap = D - margin``. The bound is the stopping distance of the airframe,
not a distance test: a vehicle that keeps closing at ``c`` for ``response_s`` and then
brakes at ``braking_m_s2`` stops within the gap,

    c response_s + c^2 / (2 braking_m_s2) = gap,   c = a (sqrt(T^2 + 2 gap / a) - T),

and inside the margin (``gap < 0``) the bound is ``inside_gain_s * gap``: the command
takes the vehicle out. The rows:

* **vehicle pairs**, at ``d_safe_vehicle_m`` between centres, shared reciprocally: the
  pair's bound (both vehicles braking) is split so that each vehicle takes half of
  what the two planner commands break, as ORCA splits its velocity obstacles (van den
  Berg et al. 2011). A vehicle the service does not command (lost, landed) takes no
  share: the other takes all of it.
* **obstacles**, declared or tracked, static or moving (with their velocity), at
  ``obstacle_margin_m`` from the surface, grown by ``track_margin_sigma`` standard
  deviations of a track's position.
* **no-fly zones**, as columns, at ``no_fly_margin_m`` from the boundary.
* **the gap between two static bodies too close to pass**: two columns (or two
  spheres) whose surfaces are nearer than their two margins leave no way between them,
  only a notch where the two rows point nearly opposite ways and cannot both be met (a
  vehicle that slides into it along one is squeezed against the other). The gap is
  kept out as one body: a capsule along the segment between their centres, of the
  smaller radius, at the smaller margin, so the pair is gone round as one.
* **the ground**: the terrain where the mission has one, at ``floor_m``; the row follows
  the terrain's slope under the vehicle.
* **moving obstacles on their predicted paths**: for an obstacle faster than
  ``moving_m_s``, the velocity obstacle of the next ``horizon_s`` seconds (the cone of
  relative velocities that meet the obstacle's margin within the horizon, each obstacle
  at its velocity) is kept out of, by ORCA's half-space at the point of its boundary
  nearest the planner's relative velocity, taken whole (the obstacle does not
  cooperate). A crossing is then timed: the vehicle slows, or goes first, by the least
  change, instead of being pushed along by the obstacle once it is close.

**Liveness.** A barrier holds a vehicle back along ``n``; what it holds back
(``n . u_planner - bound``) is turned aside by ``sidestep_gain``, horizontally, to one
side of the body it is held by: the side the planner's command already leans to, else
the right. The side is kept while the row is in force, so noise does not swap it. A
vehicle flown straight at a sphere thus slides round it, and two vehicles that meet
head-on pass each other on their right.

Rows that cannot all be met (a crowd, an obstacle coming on faster than a vehicle can
flee) are relaxed together by one slack, each kind in proportion to the room its margin
leaves (pairs least); the block is then marked ``soft``. A pair whose two halves were
not both met is split again about what each vehicle was given, so that the other takes
up what one could not (:attr:`SafetyFilter.RESPLITS` times).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.common.geometry import capsule_points, ground_down_m, nearest_points
from offboard.domain import FleetState, ObstacleEstimate, World
from offboard.safety.barrier import (
    GROUND,
    NO_FLY,
    OBSTACLE,
    PATH,
    VEHICLE,
    filter_fleet,
    fleet_rows,
)
from offboard.safety.params import FilterParams

__all__ = ["SafetyFilter", "FilterResult", "stopping_speed", "ROW_KINDS"]

Array = NDArray[np.float64]

#: row kinds, in the order of their codes
ROW_KINDS = ("vehicle", "obstacle", "path", "no_fly", "ground")
_SIDESTEP_MIN_M_S = 0.05  # what a row must hold back before it turns the vehicle aside
_TOL = 1e-9


def stopping_speed(gap_m: Array, braking_m_s2: float, response_s: float,
                   inside_gain_s: float) -> Array:
    """The closing speed from which a vehicle stops within ``gap_m`` (see the module doc);
    ``inside_gain_s * gap`` (negative: away) inside the margin."""
    g = np.asarray(gap_m, dtype=float)
    a, t = braking_m_s2, response_s
    out = a * (np.sqrt(t * t + 2.0 * np.maximum(g, 0.0) / a) - t)
    return np.where(g >= 0.0, out, inside_gain_s * g)


@dataclass(frozen=True)
class FilterResult:
    """What the filter sent and what it did, per vehicle."""

    vel_ned_m_s: Array  # (N, 3)
    change_m_s: Array  # (N,) |sent - planner's|
    changed: NDArray[np.bool_]  # (N,) the filter moved the command
    soft: NDArray[np.bool_]  # (N,) its rows could not all be met: relaxed together
    sidestep: NDArray[np.bool_]  # (N,) turned aside (liveness)
    binding: tuple[str, ...]  # (N,) what held each vehicle most ("" if nothing)
    rows: int  # rows in this tick's programme


def _obstacle_key(o: ObstacleEstimate, zone: bool) -> int:
    source = 2 if zone else (1 if o.source == "track" else 0)
    return source * 1_000_000_000 + int(o.obstacle_id) % 1_000_000_000


_BRIDGE = 3  # the source code of a bridge's key


@dataclass(frozen=True)
class _Bridges:
    """Capsules across the gaps too narrow to pass (see the module doc), one per pair."""

    ends_a: Array  # (B, 3)
    ends_b: Array  # (B, 3)
    radius: Array
    margin: Array
    column: NDArray[np.bool_]
    height: Array
    kind: NDArray[np.int64]
    key: NDArray[np.int64]
    pairs: tuple[tuple[int, int], ...]  # the two bodies' keys


def _bridges(bodies: list[ObstacleEstimate], centres: Array, margin: Array,
             kinds: NDArray[np.int64], keys: NDArray[np.int64],
             static: NDArray[np.bool_]) -> _Bridges | None:
    """The bridges between the static ``bodies`` whose surfaces are nearer than their two
    margins: column with column, sphere with sphere."""
    m = len(bodies)
    if m < 2 or np.count_nonzero(static) < 2:
        return None
    radius = np.array([o.radius_m for o in bodies], dtype=float)
    column = np.array([o.kind == "cylinder" for o in bodies], dtype=bool)
    d = centres[:, None, :] - centres[None, :, :]
    dist = np.where(column[:, None] & column[None, :], np.hypot(d[..., 0], d[..., 1]),
                    np.linalg.norm(d, axis=2))
    gap = dist - radius[:, None] - radius[None, :]
    near = ((gap < margin[:, None] + margin[None, :]) & static[:, None] & static[None, :]
            & (column[:, None] == column[None, :]))
    i, j = np.nonzero(np.triu(near, 1))
    if not len(i):
        return None
    kind = np.where((kinds[i] == OBSTACLE) | (kinds[j] == OBSTACLE), OBSTACLE, NO_FLY)
    ident = (keys[i] * 1_000_003 + keys[j]) % 1_000_000_000
    height = np.array([min(bodies[a].height_m, bodies[b].height_m) for a, b in zip(i, j)],
                      dtype=float)
    return _Bridges(centres[i], centres[j], np.minimum(radius[i], radius[j]),
                    np.minimum(margin[i], margin[j]), column[i], height,
                    kind.astype(np.int64), _BRIDGE * 1_000_000_000 + ident,
                    tuple((int(keys[a]), int(keys[b])) for a, b in zip(i, j)))


_EMPTY = np.zeros(0, dtype=np.int64)


def _member(x: NDArray[np.int64], sorted_y: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which of ``x`` are in ``sorted_y`` (sorted)."""
    if not len(sorted_y):
        return np.zeros(len(x), dtype=bool)
    at = np.minimum(np.searchsorted(sorted_y, x), len(sorted_y) - 1)
    return np.asarray(sorted_y[at] == x)


_WARM = False


def kernels_cached() -> bool | None:
    """Whether numba's cache holds the filter's compiled kernels for this source and this
    numba (None: it cannot tell). Without them the first filter compiles them: seconds."""
    try:
        from numba.core.registry import CPUDispatcher

        from offboard.safety import barrier, qp

        kernels = [v for mod in (barrier, qp) for v in vars(mod).values()
                   if isinstance(v, CPUDispatcher)]
        return bool(kernels) and all(k._cache._cache_file._load_index()  # type: ignore[attr-defined]
                                     for k in kernels)
    except Exception:
        return None


def warm_up() -> None:
    """Load the compiled kernels once per process (compiling them the first time on a
    machine; numba keeps them in its cache), through the calls a tick makes: pair,
    obstacle, path, no-fly and ground rows, a relaxed block and a sidestep, so that no
    tick of a flight pays for a compilation."""
    global _WARM
    if _WARM:
        return
    _WARM = True
    from offboard.common.geometry import NoFlyZone
    from offboard.domain import Goal, Route

    names = ("a", "b", "c")
    f = SafetyFilter(names, FilterParams(), 5.0, 2.0)
    pos = np.array([[0.0, 0.0, -0.5], [2.5, 0.0, -5.0], [1.2, 0.6, -5.0]])
    fleet = FleetState(0.0, names, pos, np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 0.5]]),
                       np.zeros(3), np.ones(3, dtype=bool))
    obstacles = (ObstacleEstimate(1, "sphere", np.array([4.0, 0.0, -5.0]), 1.0,
                                  np.array([-3.0, 0.0, 0.0])),
                 ObstacleEstimate(2, "cylinder", np.array([0.0, 3.0, 0.0]), 1.0))
    world = World(obstacles, Goal(1.0, vehicles=tuple(Route(pos[i:i + 1]) for i in range(3))),
                  None, 5.0, 3.0, 2.0, (NoFlyZone(1, (-3.0, 0.0), 1.0),))
    u = np.array([[5.0, 0.0, 1.0], [-5.0, 0.0, 0.0], [0.0, 5.0, 0.0]])
    for _ in range(2):  # the second with the first's warm start and sides
        f.apply(u, fleet, world)


class SafetyFilter:
    """The filter for a fleet of ``names``; keeps the warm start and the chosen sides
    between ticks (:meth:`reset` forgets them). The first filter of a process loads the
    compiled kernels (:func:`warm_up`)."""

    RESPLITS = 2  # a broken pair is split again about what each vehicle was given

    def __init__(self, names: tuple[str, ...], params: FilterParams, v_max_m_s: float,
                 d_safe_vehicle_m: float) -> None:
        self.names = names
        self.n = len(names)
        self.params = params
        self.v_max_m_s = float(v_max_m_s)
        self.d_safe_vehicle_m = float(d_safe_vehicle_m)
        self._hint: NDArray[np.int64] = _EMPTY  # sorted codes of last tick's active rows
        # the sides chosen (+1 right, -1 left), by row code (sorted)
        self._side_codes: NDArray[np.int64] = _EMPTY
        self._sides: Array = np.zeros(0)
        cap = self.n * params.max_rows
        self._a = np.zeros((cap, 3))
        self._b = np.zeros(cap)
        self._kind = np.zeros(cap, dtype=np.int64)
        self._key = np.zeros(cap, dtype=np.int64)
        self._slack = np.zeros(cap)
        self._hints = np.zeros(cap, dtype=bool)
        self._start = np.zeros(self.n + 1, dtype=np.int64)
        self._bridged: dict[int, tuple[int, int]] = {}  # this tick's bridges: their bodies' keys
        warm_up()

    def reset(self) -> None:
        self._hint = _EMPTY
        self._side_codes = _EMPTY
        self._sides = np.zeros(0)

    def _obstacles(self, world: World) -> tuple[list[ObstacleEstimate], Array,
                                                 NDArray[np.int64], NDArray[np.int64]]:
        """The bodies (obstacles, then no-fly zones as columns), their margins, kinds and
        keys."""
        prm = self.params
        bodies: list[ObstacleEstimate] = list(world.obstacles)
        margin = [prm.obstacle_margin_m + (prm.track_margin_sigma * o.position_sigma_m
                                           if o.source == "track" else 0.0) for o in bodies]
        keys = [_obstacle_key(o, False) for o in bodies]
        kinds = [OBSTACLE] * len(bodies)
        for z in world.no_fly_zones:
            c = z.center_ne_m
            bodies.append(ObstacleEstimate(z.zone_id, "cylinder", np.array([c[0], c[1], 0.0]),
                                           z.radius_m, np.zeros(3), z.height_m))
            margin.append(prm.no_fly_margin_m)
            keys.append(_obstacle_key(bodies[-1], True))
            kinds.append(NO_FLY)
        return (bodies, np.asarray(margin, dtype=float), np.asarray(kinds, dtype=np.int64),
                np.asarray(keys, dtype=np.int64))

    def _ground(self, pos: Array, world: World) -> tuple[Array, Array]:
        """The ground row's normal (N, 3) (the terrain's slope) and each height above it."""
        n = pos.shape[0]
        x = np.where(np.isfinite(pos[:, 0]), pos[:, 0], 0.0)
        y = np.where(np.isfinite(pos[:, 1]), pos[:, 1], 0.0)
        a = np.zeros((n, 3))
        a[:, 2] = 1.0  # NED: the height falls as u_z - slope . u_xy
        ground = ground_down_m(world.terrain, x, y)
        if world.terrain is not None:
            e = 0.5
            a[:, 0] = -(ground_down_m(world.terrain, x + e, y)
                        - ground_down_m(world.terrain, x - e, y)) / (2 * e)
            a[:, 1] = -(ground_down_m(world.terrain, x, y + e)
                        - ground_down_m(world.terrain, x, y - e)) / (2 * e)
        return a, np.asarray(ground - pos[:, 2], dtype=float)

    # ------------------------------------------------------------------ the filter
    def apply(self, u_planner: Array, fleet: FleetState, world: World) -> FilterResult:
        """The filtered commands (N, 3) for the planner's ``u_planner`` (N, 3)."""
        prm = self.params
        n = self.n
        u0 = np.ascontiguousarray(np.asarray(u_planner, dtype=float).reshape(n, 3))
        pos = np.ascontiguousarray(np.asarray(fleet.pos_ned_m, dtype=float))
        vel = np.asarray(fleet.vel_ned_m_s, dtype=float)
        act = np.ascontiguousarray(np.asarray(fleet.active, dtype=bool))
        valid = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(vel), axis=1)
        vel = np.ascontiguousarray(np.where(np.isfinite(vel), vel, 0.0))
        bodies, margin, kinds, keys = self._obstacles(world)
        m = len(bodies)
        self._bridged = {}
        if m:
            centres = np.ascontiguousarray(np.array([o.center_ned_m for o in bodies],
                                                    dtype=float))
            ovel = np.ascontiguousarray(np.array([o.velocity_ned_m_s for o in bodies],
                                                 dtype=float))
            rel, clear = nearest_points(np.where(valid[:, None], pos, 0.0), bodies, centres)
            radius = np.array([o.radius_m for o in bodies], dtype=float)
            column = np.array([o.kind == "cylinder" for o in bodies], dtype=bool)
            moving = (np.linalg.norm(ovel, axis=1) > prm.moving_m_s) & (kinds == OBSTACLE)
            br = _bridges(bodies, centres, margin, kinds, keys, ~moving)
            if br is not None:
                b_rel, b_clear = capsule_points(np.where(valid[:, None], pos, 0.0),
                                                br.ends_a, br.ends_b, br.radius, br.column,
                                                br.height)
                rel = np.concatenate([rel, b_rel], axis=1)
                clear = np.concatenate([clear, b_clear], axis=1)
                centres = np.ascontiguousarray(
                    np.concatenate([centres, 0.5 * (br.ends_a + br.ends_b)]))
                ovel = np.ascontiguousarray(np.concatenate([ovel, np.zeros((len(br.key), 3))]))
                margin = np.concatenate([margin, br.margin])
                radius = np.concatenate([radius, br.radius])
                kinds = np.concatenate([kinds, br.kind])
                keys = np.concatenate([keys, br.key])
                column = np.concatenate([column, br.column])
                moving = np.concatenate([moving, np.zeros(len(br.key), dtype=bool)])
                self._bridged = dict(zip(br.key.tolist(), br.pairs))
        else:
            centres = ovel = np.zeros((0, 3))
            rel, clear = np.zeros((n, 0, 3)), np.zeros((n, 0))
            radius = np.zeros(0)
            column = moving = np.zeros(0, dtype=bool)
        ground_a, ground_h = self._ground(pos, world)
        a, b, kind, key = self._a, self._b, self._kind, self._key
        slack, hints, start = self._slack, self._hints, self._start
        total = fleet_rows(
            u0, pos, vel, act, valid, np.ascontiguousarray(rel), np.ascontiguousarray(clear),
            centres, ovel, margin, radius, kinds, keys, column, moving, ground_a,
            np.ascontiguousarray(ground_h), prm.braking_m_s2, prm.response_s, prm.lag_s,
            prm.inside_gain_s, self.d_safe_vehicle_m, self.v_max_m_s, prm.horizon_s,
            prm.floor_m, prm.max_rows, self._hint, a, b, kind, key, slack, hints, start)
        if total == 0:
            self.reset()
            zero = np.zeros(n, dtype=bool)
            return FilterResult(u0.copy(), np.zeros(n), zero, zero, zero.copy(), ("",) * n, 0)
        out = np.zeros((n, 3))
        mode = np.zeros(n, dtype=np.int64)
        active = np.zeros(total, dtype=bool)
        turned = np.zeros(n, dtype=bool)
        cap = total + len(self._side_codes)
        new_codes = np.zeros(cap, dtype=np.int64)
        new_sides = np.zeros(cap)
        hint_out = np.zeros(total, dtype=np.int64)
        first = np.zeros(n, dtype=np.int64)
        kept, n_act = filter_fleet(
            u0, act, start, a, b, kind, key, slack, hints, total, self.v_max_m_s, _TOL,
            prm.sidestep_gain, _SIDESTEP_MIN_M_S, self.RESPLITS, self._side_codes,
            self._sides, out, active, mode, turned, new_codes, new_sides, hint_out, first)
        order = np.argsort(new_codes[:kept])
        self._side_codes, self._sides = new_codes[:kept][order], new_sides[:kept][order]
        self._hint = np.sort(hint_out[:n_act])
        out = np.where(act[:, None], out, u0)
        change = np.linalg.norm(out - u0, axis=1)
        changed = change > 1e-3
        binding = [""] * n
        if changed.any():  # each changed vehicle's tightest active row
            for i in np.flatnonzero(changed & (first >= 0)).tolist():
                r = int(first[i])
                binding[i] = self._describe(int(kind[r]), int(key[r]))
        return FilterResult(out, change, changed, (mode == 1) & act, turned & act,
                            tuple(binding), total)

    def _describe(self, kind: int, key: int) -> str:
        if kind == VEHICLE:
            return f"vehicle {self.names[key]}" if 0 <= key < self.n else "vehicle"
        if kind == GROUND:
            return "ground"
        source, ident = divmod(key, 1_000_000_000)
        if source == _BRIDGE:
            pair = self._bridged.get(key)
            if pair is None:
                return "the gap between two bodies"
            return "the gap between " + " and ".join(self._describe(OBSTACLE, k) for k in pair)
        what = {0: "obstacle", 1: "track", 2: "no-fly zone"}.get(source, "obstacle")
        return f"{what} {ident}" + (" (path)" if kind == PATH else "")
