"""Forecasts the expert makes itself from the present: constant velocity and yaw rate, lane
following, box overlaps along the ego's plan, and hazards read from where actors stand."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eta_bench.agents.expert.config import (EGO_L, EGO_W, STATIC_KINDS, VEHICLE_KINDS,
                                            WALKER_KINDS, ExpertConfig)
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.sim.snapshot import BLINK_TURN, ActorState, RoadMap, Snapshot

MAX_YAW_RATE = 1.0  # [rad/s] yaw rates are clipped to this in rollouts
STOP_DECEL = 3.5  # [m/s2] a car that needs more than this to stop at a red line is taken to run it
STOP_DECEL_EASY = 1.5  # [m/s2] below this a car is taken to stop even before it brakes
WALKER_STANDING = 0.1  # [m/s] a pedestrian slower than this stands: its box is forecast in place


@dataclass
class Actors:
    """The actors near the ego as arrays (N actors)."""

    states: list  # ActorState
    pos: np.ndarray  # Shape: (N, 2)
    yaw: np.ndarray
    len: np.ndarray
    wid: np.ndarray
    v: np.ndarray
    yaw_rate: np.ndarray
    kind: list
    id: list
    static: np.ndarray  # bool
    n: int

    def take(self, idx) -> "Actors":
        """The actors at indices idx, in that order."""
        idx = list(idx)
        return Actors(states=[self.states[i] for i in idx], pos=self.pos[idx].reshape(len(idx), 2),
                      yaw=self.yaw[idx], len=self.len[idx], wid=self.wid[idx], v=self.v[idx],
                      yaw_rate=self.yaw_rate[idx], kind=[self.kind[i] for i in idx],
                      id=[self.id[i] for i in idx], static=self.static[idx], n=len(idx))


def actors_near(snap: Snapshot, pos: np.ndarray, radius: float) -> Actors:
    """Every actor within `radius` [m] per axis of pos."""
    st = [a for a in snap.actors if abs(a.x - pos[0]) < radius and abs(a.y - pos[1]) < radius]
    n = len(st)
    return Actors(
        states=st, pos=np.array([[a.x, a.y] for a in st], dtype=float).reshape(n, 2),
        yaw=np.array([a.heading for a in st], dtype=float),
        len=np.array([a.length for a in st], dtype=float),
        wid=np.array([a.width for a in st], dtype=float),
        v=np.array([a.speed for a in st], dtype=float),
        yaw_rate=np.array([a.yaw_rate for a in st], dtype=float),
        kind=[a.kind for a in st], id=[a.actor_id for a in st],
        static=np.array([a.kind in STATIC_KINDS for a in st], bool), n=n)


def corners(P, H, L, Wd) -> np.ndarray:
    """Corners of oriented boxes. Shape: (..., 4, 2)."""
    c, s = np.cos(H), np.sin(H)
    f = np.stack([c, s], -1) * (np.asarray(L) / 2)[..., None]
    r = np.stack([-s, c], -1) * (np.asarray(Wd) / 2)[..., None]
    return np.stack([P + f - r, P + f + r, P - f + r, P - f - r], -2)


def overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test of oriented boxes, broadcast. a, b: (..., 4, 2). Returns (...)."""
    a, b = np.broadcast_arrays(a, b)
    sep = np.zeros(a.shape[:-2], bool)
    for poly in (a, b):
        for k in range(2):
            e = poly[..., k + 1, :] - poly[..., k, :]
            n = np.stack([-e[..., 1], e[..., 0]], -1)
            pa = np.einsum("...ij,...j->...i", a, n)
            pb = np.einsum("...ij,...j->...i", b, n)
            sep |= (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    return ~sep


def ctrv(pos, yaw, v, yaw_rate, t, acc=None) -> tuple[np.ndarray, np.ndarray]:
    """Constant speed and yaw rate rollouts. pos (N, 2), yaw, v, yaw_rate (N,), t (T,).
    acc (N,) [m/s2], optional: braking (negative values) slows each rollout to a stop along
    the same arc. Returns positions (N, T, 2) and headings (N, T)."""
    pos = np.asarray(pos, dtype=float).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=float).reshape(-1, 1)
    v = np.asarray(v, dtype=float).reshape(-1, 1)
    w = np.clip(np.asarray(yaw_rate, dtype=float).reshape(-1, 1), -MAX_YAW_RATE, MAX_YAW_RATE)
    t = np.asarray(t, dtype=float)[None, :]
    if acc is not None:
        # Braking along the arc the car turns on now: the time it has driven at its present
        # speed when it has covered the braked distance.
        a = np.minimum(np.asarray(acc, dtype=float).reshape(-1, 1), 0.0)
        t_stop = np.where(a < 0, v / np.maximum(-a, 1e-9), np.inf)
        tb = np.minimum(t, t_stop)
        d = v * tb + 0.5 * a * tb * tb
        t = np.where(v > 1e-6, d / np.maximum(v, 1e-6), t)
    h = yaw + w * t
    small = np.abs(w) < 1e-4
    ws = np.where(small, 1.0, w)
    dx = np.where(small, v * t * np.cos(yaw), v / ws * (np.sin(h) - np.sin(yaw)))
    dy = np.where(small, v * t * np.sin(yaw), v / ws * (np.cos(yaw) - np.cos(h)))
    return pos[:, None, :] + np.stack([dx, dy], -1), h


def lane_sequence(road: RoadMap, lane, depth: int = 3, blinker: int = 0) -> list:
    """The lane and the lanes it most likely leads into: at each end the successor that keeps
    the heading best, or, for a car signalling a turn (blinker: +1 right, -1 left), the
    junction connector that turns it most that way (else a car's turn shows only once it is
    on a connector)."""
    seq = [tuple(lane)]
    for _ in range(depth):
        ln = road.lane(seq[-1])
        if not ln.successors:
            break
        h_end = ln.headings[-1]
        turns = [li for li in ln.successors if road.lane(li).junction >= 0 and
                 blinker * road.lane(li).turn >= BLINK_TURN]
        if turns and ln.junction < 0:
            seq.append(tuple(max(turns, key=lambda li: blinker * road.lane(li).turn)))
            continue
        best = min(ln.successors, key=lambda li: abs(
            (road.lane(li).headings[0] - h_end + np.pi) % (2 * np.pi) - np.pi)
            + 10.0 * (li[0] == seq[-1][1] and li[1] == seq[-1][0]))
        if best[1] == seq[-1][0]:
            break  # no U-turns
        seq.append(best)
    return seq


def red_line_gap(snap: Snapshot, a: ActorState) -> float | None:
    """Distance [m] from a car's front to the stop line of a red or yellow light ahead on its
    lane, where the car is taken to stop there: it can at <= STOP_DECEL, and it brakes already or
    needs less than STOP_DECEL_EASY. A car too fast to stop is taken to run the light."""
    if a.lane is None or not snap.lights:
        return None
    ln = snap.road.lane(a.lane)
    s, _ = ln.local_coordinates(a.position)
    front = s + a.length / 2
    best = None
    for tl in snap.lights:
        if tl.state == "green":
            continue
        for li, line in tl.lanes:
            if tuple(li) != tuple(a.lane):
                continue
            gap = line - front
            if gap < -0.5:
                continue
            need = a.speed ** 2 / (2 * max(gap, 0.1))
            if need > STOP_DECEL or (need > STOP_DECEL_EASY and not a.brake_lights):
                continue
            best = gap if best is None else min(best, gap)
    return best


def on_lane(road: RoadMap, a: ActorState) -> float | None:
    """Arc length [m] of a car along its lane where it drives along it (heading within 0.2 rad
    of the lane's, inside its width), else None."""
    if a.lane is None:
        return None
    ln = road.lane(a.lane)
    s0, lat = ln.local_coordinates(a.position)
    dh = abs((ln.heading_at(s0) - a.heading + np.pi) % (2 * np.pi) - np.pi)
    return float(s0) if dh < 0.2 and abs(lat) < ln.width / 2 else None


def follow_lane(snap: Snapshot, a: ActorState, t: np.ndarray,
                acc: float = 0.0) -> tuple[np.ndarray, list]:
    """Positions (T, 2) of a car driving on along its lane and the likeliest successors at its
    present speed (braking at acc [m/s2] to a stop where acc < 0), stopping at a red line it can
    stop at; where the car is off its lane's heading or turning, constant speed and yaw rate.
    Returns the positions and the lanes followed."""
    road = snap.road
    s0 = on_lane(road, a)
    if s0 is None or a.speed < 0.05:
        p, _ = ctrv(a.position, a.heading, a.speed, 0.0 if a.speed < 0.05 else a.yaw_rate, t,
                    None if acc >= 0.0 else np.array([acc]))
        return p[0], [a.lane] if a.lane is not None else []
    lanes = lane_sequence(road, a.lane, blinker=a.blinker)
    t = np.asarray(t, dtype=float)
    if acc < 0.0:
        tb = np.minimum(t, a.speed / -acc)
        dist = a.speed * tb + 0.5 * acc * tb * tb
    else:
        dist = a.speed * t
    gap = red_line_gap(snap, a)
    if gap is not None:
        dist = np.minimum(dist, max(gap, 0.0))
    return along_lanes(road, lanes, s0, dist), lanes


def along_lanes(road, lanes, s0: float, dist: np.ndarray) -> np.ndarray:
    """Positions (T, 2) dist [m] (T,) along the lanes' centre polylines joined, from arc length
    s0 [m] of the first lane on."""
    first = road.lane(lanes[0])
    keep = first.s > s0
    pts = [first.position(s0, 0.0)[None], first.points[keep]]
    cum = [np.array([0.0]), first.s[keep] - s0]
    off = first.length - s0
    for li in lanes[1:]:
        g = road.lane(li)
        pts.append(g.points[1:])
        cum.append(off + g.s[1:])
        off += g.length
    P, S = np.concatenate(pts), np.concatenate(cum)  # Shape: (K, 2), (K,)
    return np.stack([np.interp(dist, S, P[:, 0]), np.interp(dist, S, P[:, 1])], 1)


def ego_boxes(cfg: ExpertConfig, plan: RoutePlan, path, s_e, v, horizon, go=None, stop=None):
    """Times (T,) and ego boxes (T, 4, 2) along the planned path at the present speed (at least
    the planning floor), heading along the path, grown above 5 m/s. go: (acceleration [m/s2],
    speed cap [m/s], and optionally profile(t, v): the route s [m] of its centre at times t
    setting off at v) of a crossing the ego has committed to: it speeds up as planned. stop:
    route s [m] where the ego's centre stops as planned (a junction gate holds it there)."""
    t = np.arange(0.0, horizon + 1e-9, cfg.forecast_dt)
    vp = max(v, cfg.forecast_plan_min_speed)
    if go is None:
        ss = s_e + vp * t
    elif len(go) > 2:
        ss = go[2](t, v)  # the profile sets off from the speed it has: no planning floor
    else:
        vv = np.minimum(vp + go[0] * t, max(go[1], vp))
        ss = s_e + np.concatenate([[0.0], np.cumsum(0.5 * (vv[1:] + vv[:-1]) * np.diff(t))])
    if stop is not None:
        ss = np.minimum(ss, max(stop, s_e))
    ss = np.clip(ss, 0, plan.s[-1])
    pts = plan.points(path, ss)
    # Headings along the planned (shifted) path: a box turning back into its lane turns with it.
    d = plan.points(path, ss + 1.0) - plan.points(path, ss - 1.0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    grow = v > 5.0
    L = EGO_L * (cfg.forecast_ego_length_scale if grow else 1.0)
    Wd = EGO_W * (cfg.forecast_ego_width_scale if grow else 1.0)
    return t, corners(pts, yaw, np.full(len(t), L), np.full(len(t), Wd))


def first_overlap(cfg: ExpertConfig, plan: RoutePlan, acts: Actors, ego, path, s_e, v,
                  horizon, go=None, stop=None, snap: Snapshot | None = None
                  ) -> tuple[float | None, str | None]:
    """First time [s] an ego box along the path overlaps an actor's box forecast at constant
    speed and yaw rate (pedestrians at least ped_min_size square, walking ones at least at
    ped_min_speed; a vehicle braking harder than brake_min brakes on at that rate). With the
    snapshot's map, a car driving along a junction's connector, or signalling a turn, is
    forecast along its lanes (follow_lane): a turn under way bends on faster than its yaw rate
    now (a car entering a right turn, forecast on its present yaw rate, runs into the ego
    waiting beside its exit), and a signalled one bends where its lane does; its box keeps its
    length (lengthened, its corners cut outside the arc it follows).
    go, stop: see ego_boxes."""
    if acts.n == 0:
        return None, None
    t, eb = ego_boxes(cfg, plan, path, s_e, v, horizon, go, stop)
    if stop is not None and stop <= s_e:
        # Held where it stands: its own box, not its path's (standing mid-turn, its heading
        # lags the path's).
        eb = np.repeat(corners(ego.position[None], np.array([ego.heading]), np.array([EGO_L]),
                               np.array([EGO_W])), len(t), axis=0)
    egof = np.array([np.cos(ego.heading), np.sin(ego.heading)])
    rel = acts.pos - ego.position
    # Actors behind the ego's rear are not the ego's to avoid.
    keep = (rel @ egof > -EGO_L / 2) & (np.linalg.norm(rel, axis=1) < 40.0)
    idx = np.nonzero(keep)[0]
    if len(idx) == 0:
        return None, None
    L = acts.len[idx] * cfg.forecast_actor_length_scale
    Wd = acts.wid[idx].copy()
    V = acts.v[idx].copy()
    ped = np.array([acts.kind[i] == "pedestrian" for i in idx])
    L = np.where(ped, np.maximum(L, cfg.forecast_ped_min_size), L)
    Wd = np.where(ped, np.maximum(Wd, cfg.forecast_ped_min_size), Wd)
    # A walking pedestrian at least at ped_min_speed; one that stands stays where it is (where
    # it stands and how it faces are the kerb cap's business, kerb_hazards): walked forward at
    # the floor speed, a pedestrian waiting at the kerb held the ego short of it for good, out
    # of reach of the trigger that starts its walk (ParkingCrossingPedestrian: 6 m).
    V = np.where(ped & (V >= WALKER_STANDING), np.maximum(V, cfg.forecast_ped_min_speed), V)
    # Vehicles braking now brake on (to a stop): an oncoming car braking for the ego in its lane
    # is not forecast to run into it.
    brake = np.array([acts.kind[i] in VEHICLE_KINDS and acts.states[i].accel_along <
                      -cfg.forecast_brake_min for i in idx])
    A = np.where(brake, [acts.states[i].accel_along for i in idx], 0.0)
    Pt, Ht = ctrv(acts.pos[idx], acts.yaw[idx], V, acts.yaw_rate[idx], t, A)  # Shape: (N, T, 2)
    if snap is not None:
        for r, i in enumerate(idx):
            a = acts.states[i]
            if a.kind in VEHICLE_KINDS and a.speed >= 0.05 and a.lane is not None and \
                    (snap.road.lane(a.lane).junction >= 0 or a.blinker) and \
                    on_lane(snap.road, a) is not None:
                p, _ = follow_lane(snap, a, t, float(A[r]))
                Pt[r] = p
                Ht[r] = headings(p, a.heading)
                L[r] = a.length  # on its lane's arc a lengthened box cuts outside the curve
    # Bounding circles first: only pairs that can touch get the box test.
    ec = eb.mean(-2)  # Shape: (T, 2)
    r_e = 0.5 * np.hypot(*(eb[0, 0] - eb[0, 2]))
    r_a = 0.5 * np.hypot(L, Wd)
    near = np.linalg.norm(Pt - ec[None], axis=-1) <= (r_a[:, None] + r_e)  # Shape: (N, T)
    rows = np.nonzero(near.any(1))[0]
    if len(rows) == 0:
        return None, None
    idx, Pt, Ht, L, Wd = idx[rows], Pt[rows], Ht[rows], L[rows], Wd[rows]
    ob = corners(Pt, Ht, np.repeat(L[:, None], len(t), 1), np.repeat(Wd[:, None], len(t), 1))
    hit = overlap(eb[None], ob) & near[rows]  # Shape: (N, T)
    if not hit.any():
        return None, None
    ti = np.nonzero(hit.any(0))[0][0]
    who = idx[np.nonzero(hit[:, ti])[0][0]]
    return float(t[ti]), f"{acts.kind[who]}:{acts.id[who]}"


def headings(pts: np.ndarray, fallback: float) -> np.ndarray:
    """Headings [rad] (T,) of a trajectory of positions (T, 2), from its central differences
    (the tangent at each position: a step's own heading turns half the step's angle ahead of it
    on an arc); where it does not move, the last heading (fallback at its start)."""
    if len(pts) < 2:
        return np.full(len(pts), float(fallback))
    d = np.gradient(np.asarray(pts, dtype=float), axis=0)
    moving = np.linalg.norm(d, axis=1) > 1e-3
    h = np.full(len(pts), float(fallback))
    last = float(fallback)
    for k in range(len(pts)):
        if moving[k]:
            last = float(np.arctan2(d[k, 1], d[k, 0]))
        h[k] = last
    return h


def stop_speed(room: float, decel: float, reaction: float) -> float:
    """The highest speed [m/s] from which the ego stops within room [m] after a reaction time."""
    b, tr = decel, reaction
    return float(-b * tr + np.sqrt((b * tr) ** 2 + 2 * b * max(room, 0.0)))


def kerb_hazards(cfg: ExpertConfig, plan: RoutePlan, acts: Actors, path, s_e) -> list:
    """Actors that may step or pull into the path from where they stand, with the route s [m]
    where they would enter it: (s_entry, half extent along the path [m], kind, id).

    A walker (pedestrian or bicycle) beside the path, within walker_kerb_lateral of it, facing
    it (heading within walker_facing of the direction towards the path) and not walking away:
    by where it stands and how it faces. A vehicle (not a parked prop) standing beside the path
    in the next lane or strip, about parallel to it: it may pull out."""
    out = []
    if acts.n == 0:
        return out
    front = s_e + EGO_L / 2
    sl, lat, _ = plan.project(acts.pos, path, s_e, back=0.0, fwd=cfg.walker_range)
    for i in range(acts.n):
        a = acts.states[i]
        s_a, l_a = float(sl[i]), float(lat[i])
        if not front - 1.0 < s_a < s_e + cfg.walker_range:
            continue
        k = plan.index(s_a)
        r = plan.right[k]
        side = np.sign(l_a) if abs(l_a) > 1e-6 else 1.0
        edge = abs(l_a) - EGO_W / 2
        h = np.array([np.cos(a.heading), np.sin(a.heading)])
        towards = float(-side * np.dot(h, r))  # > 0: heading towards the path
        if a.kind in WALKER_KINDS:
            if edge < 0.0 or edge > cfg.walker_kerb_lateral:
                continue  # on the path (the box forecast's) or far from it
            if a.speed > 0.3 and towards < 0.0:
                continue  # walking away
            if towards < np.cos(cfg.walker_facing) and a.speed < 0.3:
                continue  # standing, facing along the road
            if a.speed > 0.3 and towards < 0.2:
                continue  # walking along the road
            out.append((s_a, 0.5 * max(a.length, a.width), a.kind, a.actor_id))
        elif a.kind == "vehicle" and a.speed < cfg.cut_in_speed:
            along = float(np.dot(h, plan.fwd[k]))
            if along < np.cos(cfg.cut_in_angle):
                continue
            gap = abs(l_a) - (EGO_W + a.width) / 2
            if not cfg.cut_in_gap_min < gap < cfg.cut_in_gap_max:
                continue
            out.append((s_a - a.length / 2, 0.0, a.kind, a.actor_id))
    return out
