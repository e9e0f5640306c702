"""The flight's Foxglove views, as the Foxglove SDK's well-known messages (protobuf).

* ``/scene``: ``foxglove.SceneUpdate`` in frame ``ned``: each vehicle (a sphere and its
  name), each obstacle (a sphere or a cylinder standing on the ground), each no-fly zone
  (an orange column), each obstacle track (its radius, and its 2-sigma position
  covariance ellipsoid) and each vehicle's planned path (a line), replacing the last
  update whole (it deletes everything older first, so that a dropped track goes).
* ``/tf``: ``foxglove.FrameTransforms``, ``world`` -> ``ned``: NED rendered upright in
  Foxglove's z-up 3D panel.
* ``/location/<vehicle>``: ``foxglove.LocationFix``, for the Map panel.

The messages come from ``foxglove.messages`` (the SDK's schemas, no hand-written JSON
schema). :func:`schema_of` gives the MCAP schema (name, encoding, data) of each.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from foxglove import messages as fm

__all__ = ["Track", "scene_update", "frame_transforms", "location_fix", "schema_of",
           "NED_IN_WORLD_XYZW", "DRAWN_INFINITE_HEIGHT_M"]

# NED -> Foxglove's z-up world: p_world = R p_ned with R = [[0,1,0],[1,0,0],[0,0,-1]],
# a 180 deg rotation about u = (1,1,0)/sqrt(2): q = (u sin 90, cos 90) = (√½, √½, 0, 0).
NED_IN_WORLD_XYZW = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)
# A cylinder obstacle (or no-fly zone) of infinite height is drawn this tall.
DRAWN_INFINITE_HEIGHT_M = 100.0

#: a track: (id, confirmed, position NED m, 3x3 position covariance m^2, radius m)
Track = tuple[int, bool, Sequence[float], Sequence[Sequence[float]], float]

_VEHICLE = fm.Color(r=0.1, g=0.45, b=0.95, a=1.0)
_OBSTACLE = fm.Color(r=0.9, g=0.2, b=0.15, a=0.5)
_NO_FLY = fm.Color(r=1.0, g=0.6, b=0.1, a=0.25)
_TRACK = fm.Color(r=0.6, g=0.2, b=0.9, a=0.6)
_TENTATIVE = fm.Color(r=0.6, g=0.6, b=0.6, a=0.4)
_COVARIANCE = fm.Color(r=0.6, g=0.2, b=0.9, a=0.15)
_PATH = fm.Color(r=0.2, g=0.8, b=0.3, a=0.9)
_TEXT = fm.Color(r=1.0, g=1.0, b=1.0, a=1.0)
_IDENTITY = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def schema_of(cls: Any) -> tuple[str, str, bytes]:
    """(name, encoding, data) of an SDK message class's schema, for an MCAP writer."""
    s = cls.get_schema()
    return str(s.name), str(s.encoding), bytes(s.data)


def _stamp(t_ns: int) -> fm.Timestamp:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return fm.Timestamp(sec=sec, nsec=nsec)


def _v(p: Sequence[float]) -> fm.Vector3:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _pose(p: Sequence[float], q: fm.Quaternion = _IDENTITY) -> fm.Pose:
    return fm.Pose(position=_v(p), orientation=q)


def _column(c: Sequence[float], radius_m: float, height_m: float, color: fm.Color
            ) -> fm.CylinderPrimitive:
    h = float(height_m) if math.isfinite(height_m) else DRAWN_INFINITE_HEIGHT_M
    return fm.CylinderPrimitive(pose=_pose((c[0], c[1], -0.5 * h)),
                                size=fm.Vector3(x=2 * radius_m, y=2 * radius_m, z=h),
                                bottom_scale=1.0, top_scale=1.0, color=color)


def _quaternion(r: np.ndarray) -> fm.Quaternion:
    """The unit quaternion of a rotation matrix (a proper one: det +1)."""
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2.0,
                      r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2.0,
                      r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2.0,
                      r[1, 0] - r[0, 1])
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _ellipsoid(p: Sequence[float], cov: Sequence[Sequence[float]], sigmas: float = 2.0
               ) -> fm.SpherePrimitive | None:
    """The ``sigmas`` ellipsoid of a position covariance: a sphere primitive scaled along
    the covariance's principal axes."""
    c = np.asarray(cov, dtype=float)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        return None
    lam, vec = np.linalg.eigh(0.5 * (c + c.T))
    if np.linalg.det(vec) < 0:
        vec[:, 0] = -vec[:, 0]
    size = 2.0 * sigmas * np.sqrt(np.maximum(lam, 0.0))
    return fm.SpherePrimitive(pose=_pose(p, _quaternion(vec)), size=_v(size), color=_COVARIANCE)


def scene_update(t_ns: int, positions: Mapping[str, Sequence[float]],
                 obstacles: Sequence[tuple[int, str, Sequence[float], float, float]] = (),
                 no_fly: Sequence[tuple[int, Sequence[float], float, float]] = (),
                 tracks: Sequence[Track] = (),
                 paths: Mapping[str, Sequence[Sequence[float]]] | None = None,
                 vehicle_radius_m: float = 0.25) -> fm.SceneUpdate:
    """The whole scene at ``t_ns`` (see the module doc). ``positions``: vehicle name ->
    (n, e, d) m, a vehicle with a non-finite coordinate left out; ``obstacles``: (id,
    kind ``sphere`` | ``cylinder``, centre NED, radius, height); ``no_fly``: (id, centre
    (n, e), radius, height); ``paths``: vehicle -> its planned positions (K, 3)."""
    ts = _stamp(t_ns)
    ents: list[fm.SceneEntity] = []

    def entity(eid: str, **kw: Any) -> None:
        ents.append(fm.SceneEntity(timestamp=ts, frame_id="ned", id=eid, frame_locked=False,
                                   **kw))

    d = 2.0 * float(vehicle_radius_m)
    for name, p in positions.items():
        pos = [float(x) for x in p]
        if not all(math.isfinite(x) for x in pos):
            continue
        entity(f"vehicle/{name}",
               spheres=[fm.SpherePrimitive(pose=_pose(pos), size=fm.Vector3(x=d, y=d, z=d),
                                           color=_VEHICLE)],
               texts=[fm.TextPrimitive(pose=_pose((pos[0], pos[1], pos[2] - d)),
                                       billboard=True, font_size=14.0, scale_invariant=True,
                                       color=_TEXT, text=str(name))])
    for ob_id, kind, center, radius_m, height_m in obstacles:
        c = [float(x) for x in center]
        meta = [fm.KeyValuePair(key="kind", value=str(kind))]
        if kind == "sphere":
            r2 = 2.0 * float(radius_m)
            entity(f"obstacle/{ob_id}", metadata=meta, spheres=[fm.SpherePrimitive(
                pose=_pose(c), size=fm.Vector3(x=r2, y=r2, z=r2), color=_OBSTACLE)])
        elif kind == "cylinder":
            entity(f"obstacle/{ob_id}", metadata=meta,
                   cylinders=[_column(c, float(radius_m), float(height_m), _OBSTACLE)])
        else:
            raise ValueError(f"obstacle {ob_id}: kind must be 'sphere' or 'cylinder', "
                             f"got {kind!r}")
    for zone_id, ne, radius_m, height_m in no_fly:
        entity(f"no_fly/{zone_id}", cylinders=[_column((ne[0], ne[1], 0.0), float(radius_m),
                                                       float(height_m), _NO_FLY)])
    for tid, confirmed, p, cov, radius_m in tracks:
        r2 = 2.0 * float(radius_m)
        spheres = [fm.SpherePrimitive(pose=_pose(p), size=fm.Vector3(x=r2, y=r2, z=r2),
                                      color=_TRACK if confirmed else _TENTATIVE)]
        e = _ellipsoid(p, cov)
        if e is not None:
            spheres.append(e)
        entity(f"track/{tid}", spheres=spheres, metadata=[fm.KeyValuePair(
            key="status", value="confirmed" if confirmed else "tentative")])
    for name, pts in (paths or {}).items():
        good = [fm.Point3(x=float(q[0]), y=float(q[1]), z=float(q[2])) for q in pts
                if all(math.isfinite(float(x)) for x in q)]
        if len(good) >= 2:
            entity(f"path/{name}", lines=[fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip, pose=_pose((0.0, 0.0, 0.0)),
                thickness=2.0, scale_invariant=True, points=good, color=_PATH)])
    return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(
        timestamp=ts, type=fm.SceneEntityDeletionType.All, id="")], entities=ents)


def frame_transforms(t_ns: int) -> fm.FrameTransforms:
    x, y, z, w = NED_IN_WORLD_XYZW
    return fm.FrameTransforms(transforms=[fm.FrameTransform(
        timestamp=_stamp(t_ns), parent_frame_id="world", child_frame_id="ned",
        translation=fm.Vector3(x=0.0, y=0.0, z=0.0),
        rotation=fm.Quaternion(x=x, y=y, z=z, w=w))])


def location_fix(t_ns: int, name: str, lat_deg: float, lon_deg: float, alt_m: float
                 ) -> fm.LocationFix:
    return fm.LocationFix(timestamp=_stamp(t_ns), frame_id=f"vehicle/{name}",
                          latitude=float(lat_deg), longitude=float(lon_deg),
                          altitude=float(alt_m),
                          position_covariance_type=fm.LocationFixPositionCovarianceType.Unknown)
