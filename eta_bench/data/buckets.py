"""Data buckets of the ETA paper's supplement: definitions, thresholds and sampling weights.

Every collected frame (10 Hz) gets a boolean per bucket. The definitions use the logged ego
motion (longitudinal acceleration, front-wheel angle) and privileged world state at the frame's
tick. All geometry is measured along the route: an actor or line is projected onto the route
polyline, giving its arc length s and signed lateral offset d (right positive, as the ego frame);
"ahead" / "behind" are differences of s, "own lane" / "beside" differences of d.

| bucket              | definition                                                                 |
|---------------------|----------------------------------------------------------------------------|
| accel_from_scratch  | speed < SCRATCH_SPEED and a_lon >= ACC_LIGHT                               |
| accel_light         | ACC_LIGHT <= a_lon < ACC_MEDIUM, not from scratch                          |
| accel_medium        | ACC_MEDIUM <= a_lon < ACC_STRONG, not from scratch                         |
| accel_strong        | a_lon >= ACC_STRONG, not from scratch                                      |
| braking             | a_lon <= BRAKE_ACC                                                         |
| coasting            | speed >= COAST_MIN_SPEED and BRAKE_ACC < a_lon < ACC_LIGHT                 |
| steer_left          | steering <= -STEER_ANGLE (front wheel, negative = left)                    |
| steer_right         | steering >= +STEER_ANGLE                                                   |
| hazard_front        | a vehicle with |d - d_ego| < LANE_HALF and bumper gap in (-, FRONT_RANGE]  |
|                     | ahead (gap = s - s_ego - (L + L_ego) / 2, >= -overlap counts as ahead)     |
| hazard_rear         | the same behind, bumper gap <= REAR_RANGE                                  |
| hazard_side         | a vehicle with LANE_HALF <= |d - d_ego| < SIDE_LATERAL and longitudinal     |
|                     | overlap: |s - s_ego| <= (L + L_ego) / 2 + SIDE_MARGIN                     |
| stop_sign           | a stop line of a stop sign on the route ahead within STOP_RANGE            |
| red_light           | a red light's stop line on the route ahead within LIGHT_RANGE              |
| swerving            | route type in SWERVE_TYPES and the ego or its planned path is shifted      |
|                     | more than SHIFT_MIN off the route centreline                               |
| pedestrian          | a pedestrian within PED_RANGE ahead (ego frame 0 < x <= PED_RANGE) and     |
|                     | |y| <= PED_LATERAL                                                         |

a_lon is the ego's longitudinal acceleration, the speed difference over a centred window of
ACC_WINDOW (clamped at the route's ends). "Vehicle" means an actor of VEHICLE_KINDS (moving or
parked cars, emergency vehicles, accident cars, bicycles); cones and debris are not vehicles.
A line (stop sign, light) counts as "on the route" when its lane's centre at the line is within
LINE_LATERAL of the route and the lane runs the route's way (heading within 60 degrees).
"""
from __future__ import annotations

import numpy as np

BUCKETS: tuple[str, ...] = (
    "accel_from_scratch", "accel_light", "accel_medium", "accel_strong", "braking", "coasting",
    "steer_left", "steer_right", "hazard_front", "hazard_rear", "hazard_side", "stop_sign",
    "red_light", "swerving", "pedestrian",
)
BUCKET_INDEX = {b: i for i, b in enumerate(BUCKETS)}

# Sampling weights (the paper: steering buckets 3, light / medium acceleration 2, others 1).
WEIGHTS: dict[str, float] = {b: 1.0 for b in BUCKETS}
WEIGHTS.update(steer_left=3.0, steer_right=3.0, accel_light=2.0, accel_medium=2.0)
OTHER_WEIGHT = 1.0  # the implicit bucket of frames in no bucket

# Thresholds.
ACC_WINDOW = 0.5  # [s] centred window of the acceleration estimate
SCRATCH_SPEED = 2.0  # [m/s]
ACC_LIGHT = 0.3  # [m/s2]
ACC_MEDIUM = 0.9  # [m/s2]
ACC_STRONG = 1.6  # [m/s2] (the expert accelerates at <= 2 m/s2)
BRAKE_ACC = -0.5  # [m/s2]
COAST_MIN_SPEED = 1.0  # [m/s]
STEER_ANGLE = 0.06  # [rad] front-wheel angle; a turn radius below about 85 m
LANE_HALF = 1.75  # [m] half a lane: "own lane"
SIDE_LATERAL = 5.25  # [m] 1.5 lanes: "beside" means in a neighbouring lane
SIDE_MARGIN = 2.0  # [m]
FRONT_RANGE = 20.0  # [m] bumper to bumper
REAR_RANGE = 10.0  # [m]
STOP_RANGE = 20.0  # [m] ego centre to line
LIGHT_RANGE = 30.0  # [m]
LINE_LATERAL = 2.0  # [m]
PED_RANGE = 25.0  # [m]
PED_LATERAL = 10.0  # [m]
SHIFT_MIN = 0.5  # [m]
EGO_LENGTH = 5.0  # [m] highway-env's car
VEHICLE_KINDS = frozenset({"vehicle", "emergency", "parked", "accident", "bicycle"})

# Route types whose scenario needs a lateral shift of the path (the overtaking family, plus
# making way for an emergency vehicle).
SWERVE_TYPES = frozenset({
    "Accident", "AccidentTwoWays", "ConstructionObstacle", "ConstructionObstacleTwoWays",
    "HazardAtSideLane", "HazardAtSideLaneTwoWays", "ParkedObstacle", "ParkedObstacleTwoWays",
    "VehicleOpensDoorTwoWays", "YieldToEmergencyVehicle",
})


def bitmask(flags: np.ndarray) -> int:
    """Bool vector (len(BUCKETS),) -> int with bit i = bucket i."""
    return int(sum(1 << i for i, f in enumerate(np.asarray(flags, bool)) if f))


def from_bitmask(m: int) -> np.ndarray:
    return np.array([(int(m) >> i) & 1 for i in range(len(BUCKETS))], dtype=bool)


def names(flags) -> list[str]:
    return [b for b, f in zip(BUCKETS, np.asarray(flags, bool)) if f]


def longitudinal_acc(speeds20: np.ndarray, dt: float) -> np.ndarray:
    """Per 20 Hz tick, the speed difference over the centred ACC_WINDOW [m/s2]. Shape: (T,)."""
    v = np.asarray(speeds20, dtype=float)
    h = max(1, int(round(ACC_WINDOW / dt / 2)))
    i = np.arange(len(v))
    lo, hi = np.clip(i - h, 0, len(v) - 1), np.clip(i + h, 0, len(v) - 1)
    span = np.maximum(hi - lo, 1) * dt
    return (v[hi] - v[lo]) / span


def motion_buckets(speed: float, a_lon: float, steering: float) -> dict[str, bool]:
    scratch = speed < SCRATCH_SPEED and a_lon >= ACC_LIGHT
    return {
        "accel_from_scratch": scratch,
        "accel_light": (not scratch) and ACC_LIGHT <= a_lon < ACC_MEDIUM,
        "accel_medium": (not scratch) and ACC_MEDIUM <= a_lon < ACC_STRONG,
        "accel_strong": (not scratch) and a_lon >= ACC_STRONG,
        "braking": a_lon <= BRAKE_ACC,
        "coasting": speed >= COAST_MIN_SPEED and BRAKE_ACC < a_lon < ACC_LIGHT,
        "steer_left": steering <= -STEER_ANGLE,
        "steer_right": steering >= STEER_ANGLE,
    }


class RouteFrame:
    """Projection onto the route polyline near the ego: arc length s and signed lateral d."""

    def __init__(self, points: np.ndarray, s: np.ndarray, progress: float, window: float = 80.0):
        i0 = int(np.searchsorted(s, progress - window))
        i1 = int(np.searchsorted(s, progress + window)) + 1
        self.p = points[max(i0, 0):min(i1, len(points))]
        self.s = s[max(i0, 0):min(i1, len(points))]

    def project(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, d, distance to the polyline) of world points (N, 2)."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        a, b = self.p[:-1], self.p[1:]  # Shape: (M, 2) segments
        if len(a) == 0:
            a, b = self.p, self.p + np.array([1e-6, 0.0])
        ab = b - a
        L2 = np.maximum((ab ** 2).sum(1), 1e-12)
        # Shape: (N, M)
        t = np.clip(((pts[:, None] - a[None]) * ab[None]).sum(-1) / L2[None], 0.0, 1.0)
        foot = a[None] + t[..., None] * ab[None]
        dist = np.linalg.norm(pts[:, None] - foot, axis=-1)
        k = dist.argmin(1)
        n = np.arange(len(pts))
        seg_len = np.sqrt(L2)
        s = self.s[:-1][k] + t[n, k] * seg_len[k] if len(self.s) > 1 else self.s[k]
        fwd = ab[k] / seg_len[k, None]
        rel = pts - foot[n, k]
        d = -rel[:, 0] * fwd[:, 1] + rel[:, 1] * fwd[:, 0]  # right of forward (y right frame)
        return s, d, dist[n, k]

    def heading(self, s: float) -> np.ndarray:
        k = int(np.clip(np.searchsorted(self.s, s) - 1, 0, max(len(self.s) - 2, 0)))
        d = self.p[min(k + 1, len(self.p) - 1)] - self.p[k]
        return d / max(np.linalg.norm(d), 1e-9)


def world_buckets(world, route_type: str, ego_pose: np.ndarray, progress: float,
                  path_world: np.ndarray | None) -> dict[str, bool]:
    """The hazard / sign / scenario buckets from privileged state at one tick."""
    from eta_bench.sim import actors as ac

    route = world.route
    rf = RouteFrame(route.points, route.s, progress)
    (s_e,), (d_e,), _ = rf.project(ego_pose[:2])
    out = dict.fromkeys(("hazard_front", "hazard_rear", "hazard_side", "stop_sign", "red_light",
                         "swerving", "pedestrian"), False)
    c, s = np.cos(ego_pose[2]), np.sin(ego_pose[2])
    acts = world.actors()
    if acts:
        pos = np.array([a.position for a in acts], dtype=float)
        sa, da, _ = rf.project(pos)
        for a, s_a, d_a, p in zip(acts, sa, da, pos):
            kind = ac.actor_kind(a)
            if kind in VEHICLE_KINDS:
                half = (float(a.LENGTH) + EGO_LENGTH) / 2
                ds, dd = s_a - s_e, abs(d_a - d_e)
                if dd < LANE_HALF:
                    if ds >= 0 and ds - half <= FRONT_RANGE:
                        out["hazard_front"] = True
                    elif ds < 0 and -ds - half <= REAR_RANGE:
                        out["hazard_rear"] = True
                elif dd < SIDE_LATERAL and abs(ds) <= half + SIDE_MARGIN:
                    out["hazard_side"] = True
            elif kind == "pedestrian":
                rel = p - ego_pose[:2]
                x, y = rel[0] * c + rel[1] * s, -rel[0] * s + rel[1] * c
                if 0.0 < x <= PED_RANGE and abs(y) <= PED_LATERAL:
                    out["pedestrian"] = True

    def line_ahead(lane_idx, s_line, rng) -> bool:
        lane = world.layout.lane(lane_idx)
        p = np.asarray(lane.position(s_line, 0.0), dtype=float)
        (sl,), (dl,), (dist,) = rf.project(p)
        if dist > LINE_LATERAL or not 0.0 <= sl - s_e <= rng:
            return False
        h = lane.heading_at(s_line)
        return float(np.dot([np.cos(h), np.sin(h)], rf.heading(sl))) > 0.5

    out["stop_sign"] = any(line_ahead(ss.lane, ss.s, STOP_RANGE) for ss in world.stop_signs)
    for tl in world.lights:
        if tl.state(world.time) == "red" and any(line_ahead(li, sl, LIGHT_RANGE) for li, sl in tl.lanes):
            out["red_light"] = True
            break
    if route_type in SWERVE_TYPES:
        shift = abs(d_e)
        if path_world is not None and len(path_world):
            shift = max(shift, float(np.abs(rf.project(path_world)[1]).max()))
        out["swerving"] = shift > SHIFT_MIN
    return out


def frame_weights(flags: np.ndarray, mode: str = "balanced", weights: dict[str, float] | None = None) -> np.ndarray:
    """Sampling weight per frame from its buckets. flags: (N, len(BUCKETS)) bool.

    mode "balanced" (default): sample a bucket with probability proportional to its weight, then
    a frame uniformly within it. A frame's weight is thus sum over its buckets b of
    WEIGHTS[b] / n_b (n_b = frames in bucket b); frames in no bucket form an "other" bucket of
    weight OTHER_WEIGHT. Empty buckets drop out (their mass is not redistributed by hand; the
    sampler normalises).
    mode "max": a frame's weight is the largest weight among its buckets (OTHER_WEIGHT if none),
    i.e. steering frames are 3x as likely as a plain frame, without balancing bucket sizes.
    weights: bucket weights that replace those of WEIGHTS (the others stay).
    """
    table = WEIGHTS | dict(weights or {})
    unknown = sorted(set(table) - set(BUCKETS))
    if unknown:
        raise ValueError(f"unknown bucket(s) {', '.join(unknown)} (known: {', '.join(BUCKETS)})")
    f = np.asarray(flags, dtype=bool).reshape(-1, len(BUCKETS))
    w_b = np.array([table[b] for b in BUCKETS])
    none = ~f.any(1)
    if mode == "max":
        w = np.where(f, w_b[None], 0.0).max(1)
        w[none] = OTHER_WEIGHT
        return w
    if mode != "balanced":
        raise ValueError(f"weight mode must be balanced or max, got {mode!r}")
    n_b = f.sum(0)
    per = np.where(n_b > 0, w_b / np.maximum(n_b, 1), 0.0)
    w = (f * per[None]).sum(1)
    if none.any():
        w[none] = OTHER_WEIGHT / none.sum()
    return w
