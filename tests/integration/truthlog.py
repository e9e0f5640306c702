"""Read the simulator's truth log (MCAP, JSON messages) for tests that judge a flight on it."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

__all__ = ["Truth", "read_truth", "json_messages"]


@dataclass(frozen=True)
class Truth:
    t_s: np.ndarray  # (T,) vehicle time since the simulation started
    names: list[str]
    pos_ned_m: np.ndarray  # (T, N, 3)
    vel_ned_m_s: np.ndarray  # (T, N, 3)
    modes: list[list[str]]  # [T][N]
    armed: np.ndarray  # (T, N)
    on_ground: np.ndarray  # (T, N)
    collisions: list[dict[str, Any]]
    obstacles: list[tuple[float, list[dict[str, Any]]]]  # (t_s, obstacles at t)

    def min_separation_m(self) -> float:
        p = self.pos_ned_m
        d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)
        iu = np.triu_indices(p.shape[1], 1)
        return float(d[:, iu[0], iu[1]].min())

    def landed_and_disarmed(self) -> bool:
        return bool(not self.armed[-1].any() and self.on_ground[-1].all())


def json_messages(path: Path, topics: list[str] | None = None
                  ) -> list[tuple[str, int, dict[str, Any]]]:
    """(topic, log_time, payload) of every JSON message, in file order."""
    out = []
    with open(path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages(topics=topics):
            if ch.message_encoding == "json":
                out.append((ch.topic, msg.log_time, json.loads(msg.data)))
    return out


def read_truth(path: Path) -> Truth:
    ts, pos, vel, modes, armed, ground, names = [], [], [], [], [], [], []
    collisions: list[dict[str, Any]] = []
    obstacles: list[tuple[float, list[dict[str, Any]]]] = []
    for topic, _t, d in json_messages(path):
        if topic == "/truth/vehicles":
            ts.append(d["t_s"])
            names = [v["name"] for v in d["vehicles"]]
            pos.append([v["pos_ned_m"] for v in d["vehicles"]])
            vel.append([v["vel_ned_m_s"] for v in d["vehicles"]])
            modes.append([v["mode"] for v in d["vehicles"]])
            armed.append([v["armed"] for v in d["vehicles"]])
            ground.append([v["on_ground"] for v in d["vehicles"]])
        elif topic == "/truth/collisions":
            collisions.append(d)
        elif topic == "/truth/obstacles":
            obstacles.append((d["t_s"], d["obstacles"]))
    return Truth(np.array(ts), names, np.array(pos), np.array(vel), modes, np.array(armed),
                 np.array(ground), collisions, obstacles)
