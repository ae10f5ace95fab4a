"""Route and path: the dense path along the route, its frames and curvature, stop lines on it."""
from __future__ import annotations

import numpy as np

from eta_bench.agents.expert.config import ExpertConfig
from eta_bench.sim.snapshot import RoadMap, Snapshot


def ramp(u: np.ndarray) -> np.ndarray:
    """Cosine ramp 0 -> 1 over u in [0, 1]."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(u, 0.0, 1.0))


def feasible(pts: np.ndarray, min_radius: float) -> np.ndarray:
    """The route points smoothed where their curvature exceeds what the car can steer
    (highway-env's bicycle at the steering limit: radius L/2 / sin(atan(tan(max)/2)) with
    L = 5 m, about 5.6 m; junction right turns are 5.25 m arcs), so that the planned path is
    the path driven."""
    k_max = 1.0 / min_radius
    p = np.array(pts, dtype=float)
    for _ in range(60):
        d1 = np.gradient(p, axis=0)
        d2 = np.gradient(d1, axis=0)
        k = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(
            np.linalg.norm(d1, axis=1) ** 3, 1e-9)
        bad = np.nonzero(k[2:-2] > k_max)[0] + 2
        if len(bad) == 0:
            break
        sel = np.unique(np.clip(np.concatenate([bad - 2, bad - 1, bad, bad + 1, bad + 2]),
                                1, len(p) - 2))
        p[sel] = 0.25 * p[sel - 1] + 0.5 * p[sel] + 0.25 * p[sel + 1]
    return p


def feeding_lanes(road: RoadMap, lane: tuple, from_lane: tuple | None = None) -> set:
    """A lane and the lanes that feed it: the ones that end where it starts. The oncoming lane
    (b -> a of lane a -> b) ends there too but feeds nothing into it; it counts only where the
    ego leaves it (from_lane), back from an overtake on a two-way road. Out of a parking strip,
    a queue in the oncoming lane would otherwise hold the ego for good."""
    a, b, i = lane
    from_oncoming = from_lane is not None and tuple(from_lane[:2]) == (b, a)
    return {tuple(lane)} | {li for li in road.lanes if li[1] == a and li[2] == i
                            and (li[0] != b or from_oncoming)}


class RoutePlan:
    """The route as the expert plans along it: base path (Shape: (P, 2), 1 m of route s apart),
    forward and right unit vectors, signed curvature, and the stop lines (lights, stop signs)
    that lie on it by route s [m]."""

    def __init__(self, cfg: ExpertConfig, snap: Snapshot):
        r = snap.route
        self.road = snap.road
        self.legs = r.legs
        self.route_lanes = set(r.lanes)
        self.s = np.array(r.s, dtype=float)  # Shape: (P,)
        self.base = feasible(r.points, cfg.speed_min_radius)
        d = np.gradient(self.base, axis=0)
        self.fwd = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        self.right = np.stack([-self.fwd[:, 1], self.fwd[:, 0]], 1)
        self.P = len(self.s)
        heading = np.unwrap(np.arctan2(self.fwd[:, 1], self.fwd[:, 0]))
        self.kappa = np.convolve(np.gradient(heading, self.s), np.ones(3) / 3, mode="same")
        k = np.abs(np.gradient(heading, self.s))
        self.curv = np.convolve(k, np.ones(5) / 5, mode="same")  # Shape: (P,)
        # Stop lines along the route: (light id, route s) and (stop sign index, route s).
        self.lights = []
        for tl in snap.lights:
            for lane_idx, s_line in tl.lanes:
                s = self.s_of(self.road.lane(lane_idx).position(s_line, 0.0))
                if s is not None:
                    self.lights.append((tl.light_id, s))
        self.signs = []
        for i, ss in enumerate(snap.stop_signs):
            s = self.s_of(self.road.lane(ss.lane).position(ss.s, 0.0))
            if s is not None:
                self.signs.append((i, s))

    def s_of(self, p, tol: float = 1.0) -> float | None:
        """Route s [m] of the base point nearest to p, if within tol [m]."""
        d = np.linalg.norm(self.base - np.asarray(p), axis=1)
        i = int(np.argmin(d))
        return float(self.s[i]) if d[i] <= tol else None

    def index(self, s: float) -> int:
        return min(max(int(s), 0), self.P - 1)

    def locate(self, pos: np.ndarray, progress: float) -> float:
        """The ego's route s [m] on the (unshifted) base path near the route progress."""
        i0 = self.index(progress)
        lo, hi = max(0, i0 - 5), min(self.P, i0 + 30)
        d = self.base[lo:hi] - pos
        j = lo + int(np.argmin(np.einsum("ij,ij->i", d, d)))
        return float(self.s[j] + np.dot(pos - self.base[j], self.fwd[j]))

    def points(self, path: np.ndarray, ss) -> np.ndarray:
        """Points of a path (Shape: (P, 2)) at route s values. Shape: (..., 2)."""
        return np.stack([np.interp(ss, self.s, path[:, 0]), np.interp(ss, self.s, path[:, 1])], -1)

    def project(self, pts, path, s_e, back=10.0, fwd=90.0):
        """Path coordinates (s, lateral, distance) of points (..., 2) against the path near s_e."""
        lo = int(np.clip(s_e - back, 0, self.P - 1))
        hi = int(np.clip(s_e + fwd, lo + 2, self.P))
        seg = path[lo:hi]
        flat = np.asarray(pts, dtype=float).reshape(-1, 2)
        d2 = ((flat[:, None, :] - seg[None, :, :]) ** 2).sum(-1)
        k = np.argmin(d2, axis=1)
        rel = flat - seg[k]
        sl = self.s[lo + k] + np.einsum("ij,ij->i", rel, self.fwd[lo + k])
        lat = np.einsum("ij,ij->i", rel, self.right[lo + k])
        dist = np.sqrt(d2[np.arange(len(k)), k])
        shp = np.shape(pts)[:-1]
        return sl.reshape(shp), lat.reshape(shp), dist.reshape(shp)
