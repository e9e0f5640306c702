"""Seed 004's reference: a spline through the waypoints, flown at a desired average speed.

The spline is a cubic (:class:`scipy.interpolate.CubicSpline`, natural ends) through
the start point and the route's waypoints, parametrised by chord length and then
re-sampled by arc length. Speed along it follows a trapezoid: accelerate at
``accel_m_s2`` to a cruise speed chosen so that the whole reference averages
``average_m_s`` (at most ``max_m_s``), cruise, then brake to rest on the last point.
Seed 004 flies 7.5 m/s on average and 10 m/s at most.

A vehicle follows its reference with a P law on position, as the seed's navigation does:
``v = v_ref(s) + kp (p_ref(s) - p)``. The reference's progress ``s`` advances at the
profile's speed only while the vehicle is at most ``leash_m`` behind it along the way,
so a vehicle held back (braking, pushed back) does not chase a reference far ahead,
while one beside the reference (passing an obstacle) is led on past it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

__all__ = ["SplineReference", "cruise_speed"]

Array = NDArray[np.float64]


def cruise_speed(length_m: float, average_m_s: float, max_m_s: float, accel_m_s2: float) -> float:
    """The cruise speed of a trapezoid (accelerate, cruise, brake, each at ``accel``) that
    covers ``length_m`` at ``average_m_s`` on average, capped at ``max_m_s``.

    With cruise speed v the time is L/v + v/a, so the average L / (L/v + v/a) is at most
    sqrt(a L) / 2 (at v = sqrt(a L)); a reference too short for the average asked gets
    that best one."""
    if length_m <= 0.0:
        return 0.0
    best = math.sqrt(accel_m_s2 * length_m)
    if average_m_s >= best / 2.0:
        return min(best, max_m_s)
    # v^2/a - (L/avg) v + L = 0, the smaller root
    b = length_m / average_m_s
    disc = b * b - 4.0 * length_m / accel_m_s2
    v = (b - math.sqrt(max(disc, 0.0))) / (2.0 / accel_m_s2)
    return min(v, max_m_s)


class SplineReference:
    """A reference through ``points`` (K, 3), K >= 1 (the first is the start): a
    cubic spline, or straight legs (``linear``)."""

    SAMPLES_PER_M = 4

    def __init__(self, points: Array, average_m_s: float, max_m_s: float,
                 accel_m_s2: float = 2.5, linear: bool = False) -> None:
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        keep = [0]
        for k in range(1, len(pts)):  # repeated points would break the chord parameter
            if np.linalg.norm(pts[k] - pts[keep[-1]]) > 1e-6:
                keep.append(k)
        pts = pts[keep]
        self.points = pts
        if len(pts) == 1:
            self._s = np.array([0.0])
            self._xyz = pts.copy()
            self.length_m = 0.0
        else:
            chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0),
                                                                    axis=1))])
            if len(pts) == 2 or linear:  # a polyline (an A* path): straight legs
                xyz = pts
            else:
                spline = CubicSpline(chord, pts, bc_type="natural")
                u = np.linspace(0.0, chord[-1], max(2, int(chord[-1] * self.SAMPLES_PER_M * 2)))
                xyz = spline(u)
            seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
            self._s = np.concatenate([[0.0], np.cumsum(seg)])
            self._xyz = xyz
            self.length_m = float(self._s[-1])
        self.accel_m_s2 = accel_m_s2
        self.cruise_m_s = cruise_speed(self.length_m, average_m_s, max_m_s, accel_m_s2)
        self.progress_m = 0.0
        self.start_speed_m_s = 0.0  # the profile starts from this speed (a re-planned path)

    @property
    def end(self) -> Array:
        return np.asarray(self._xyz[-1], dtype=float)

    def point(self, s_m: float) -> Array:
        s = min(max(float(s_m), 0.0), self.length_m)
        k = int(np.searchsorted(self._s, s, side="right")) - 1
        if k >= len(self._s) - 1:
            return np.array(self._xyz[-1], dtype=float)
        k = max(k, 0)
        span = self._s[k + 1] - self._s[k]
        u = (s - self._s[k]) / span if span > 0.0 else 0.0
        return np.asarray(self._xyz[k] + u * (self._xyz[k + 1] - self._xyz[k]), dtype=float)

    def points_at(self, s_m: Array) -> Array:
        """(K, 3) the points at arc lengths ``s_m`` (K,)."""
        s = np.clip(np.asarray(s_m, dtype=float), 0.0, self.length_m)
        if len(self._s) < 2:
            return np.repeat(np.asarray(self._xyz[:1], dtype=float), len(s), axis=0)
        k = np.clip(np.searchsorted(self._s, s, side="right") - 1, 0, len(self._s) - 2)
        a, b = self._s[k], self._s[k + 1]
        span = b - a
        u = np.where(span > 0.0, (s - a) / np.where(span > 0.0, span, 1.0), 0.0)
        return np.asarray(self._xyz[k] + u[:, None] * (self._xyz[k + 1] - self._xyz[k]),
                          dtype=float)

    def nearest_s(self, p: Array, from_m: float = 0.0) -> float:
        """The arc length, at ``from_m`` or beyond, of the reference's point nearest
        ``p`` (on its sampled polyline)."""
        xyz, s = self._xyz, self._s
        if len(s) < 2:
            return 0.0
        a, b = xyz[:-1], xyz[1:]
        ab = b - a
        ll = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
        u = np.clip(np.einsum("ij,ij->i", np.asarray(p, dtype=float) - a, ab) / ll, 0.0, 1.0)
        d = np.linalg.norm(a + u[:, None] * ab - p, axis=1)
        at = s[:-1] + u * (s[1:] - s[:-1])
        d = np.where(at >= from_m - 1e-9, d, np.inf)
        return float(at[int(np.argmin(d))]) if np.isfinite(d).any() else float(from_m)

    def tangent(self, s_m: float) -> Array:
        return self.state(s_m)[1]

    def state(self, s_m: float) -> tuple[Array, Array]:
        """The point at arc length ``s_m`` and the unit tangent there (the direction
        from 0.5 m before it to 0.5 m after it; zero on a reference of no length)."""
        if self.length_m <= 0.0:
            return np.array(self._xyz[0], dtype=float), np.zeros(3)
        h = 0.5
        d = self.point(s_m + h) - self.point(s_m - h)
        n = math.sqrt(float(d @ d))
        return self.point(s_m), (d / n if n > 1e-9 else np.zeros(3))

    def speed_at(self, s_m: float) -> float:
        """The trapezoid's speed at arc length ``s_m`` (0 at the end)."""
        if self.length_m <= 0.0 or s_m >= self.length_m:
            return 0.0
        a = self.accel_m_s2
        up = math.sqrt(2.0 * a * max(s_m, 0.0) + max(self.start_speed_m_s, 0.5) ** 2)
        down = math.sqrt(2.0 * a * max(self.length_m - s_m, 0.0))
        return min(self.cruise_m_s, up, down)

    def behind_m(self, pos: Array) -> float:
        """How far ``pos`` is behind the current progress point, along the reference
        (negative: ahead of it)."""
        p, t = self.state(self.progress_m)
        return float((p - pos) @ t)

    def step(self, dt_s: float) -> None:
        """Move the progress on by ``dt_s`` at the profile's speed."""
        if dt_s > 0.0:
            self.progress_m = min(self.length_m,
                                  self.progress_m + self.speed_at(self.progress_m) * dt_s)

    def advance(self, dt_s: float, pos: Array, leash_m: float) -> None:
        """Move the reference's progress on by ``dt_s`` unless the vehicle at ``pos`` is
        more than ``leash_m`` behind it along the reference (a vehicle beside it, going
        round an obstacle, does not hold it up: the reference then leads it past)."""
        if dt_s <= 0.0 or self.behind_m(pos) > leash_m:
            return
        self.step(dt_s)

    def command(self, pos: Array, kp: float) -> Array:
        """The reference-following velocity at the current progress."""
        s = self.progress_m
        p, t = self.state(s)
        return t * self.speed_at(s) + kp * (p - pos)

    @property
    def done(self) -> bool:
        return self.progress_m >= self.length_m - 1e-6
