"""Junctions and yielding: where the ego waits before a junction and whether it may go now."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eta_bench.agents.expert.config import EGO_L, VEHICLE_KINDS, WALKER_KINDS, ExpertConfig
from eta_bench.agents.expert.forecast import ctrv, follow_lane
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.sim import roads
from eta_bench.sim.snapshot import Snapshot

MERGE_GAP = 2.0  # [m] bumper gap a merge leaves the new follower at least
STANDING = 0.3  # [m/s]


@dataclass
class Gate:
    """A junction on the route: entry and exit route s [m], whether a light controls the entry,
    where the ego's centre first comes within reach of another arm's lanes [m], and whether the
    ego has committed to go."""

    s_in: float
    s_out: float
    center: np.ndarray
    signalised: bool
    s_conflict: float
    state: str = "wait"  # wait | go


def junction_gates(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot) -> list[Gate]:
    gates = []
    route_lanes = {leg.lane for leg in plan.legs}
    for jn in snap.road.junctions:
        inside = np.all(np.abs(plan.base - jn.center) <= jn.radius, axis=1)
        if not inside.any():
            continue
        idx = np.nonzero(inside)[0]
        s_in, s_out = float(plan.s[idx[0]]), float(plan.s[idx[-1]])
        sig = any(s_in - 5.0 <= s <= s_in + 1.0 for _, s in plan.lights)
        s_conf = conflict_s(cfg, plan, snap, jn, route_lanes, s_in, s_out)
        gates.append(Gate(s_in, s_out, np.asarray(jn.center), sig, s_conf))
    return gates


def conflict_s(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, jn, route_lanes, s_in,
               s_out) -> float:
    """Route s [m] where the ego's centre first comes within reach of another arm's lane
    through the junction: highway-env traffic takes any car within lane width / 2 + 1 m of
    its lane (or of the next one) for its leader, so an ego waiting there stops the very
    traffic it waits for. The ego waits before it."""
    approaches = dict(jn.approaches)
    own_arms = {k for k, li in approaches.items() if li in route_lanes}
    lanes = [li for (k, m), li in jn.connectors if k not in own_arms and li not in route_lanes]
    lanes += [li for k, li in approaches.items() if k not in own_arms]
    pts = []
    for li in lanes:
        ln = snap.road.lane(li)
        ext = 5.0 if ln.straight else 0.0
        for q in np.arange(-ext, ln.length + ext + 1e-9, 0.5):
            pts.append(ln.position(q, 0.0))
    if not pts:
        return s_out
    pts = np.array(pts)
    reach = 0.5 * roads.LANE_WIDTH + 1.0 + cfg.junction_conflict_margin
    sel = np.nonzero((plan.s >= s_in - 10.0) & (plan.s <= s_out))[0]
    d = np.min(np.linalg.norm(plan.base[sel][:, None, :] - pts[None, :, :], axis=2), axis=1)
    hit = np.nonzero(d < reach)[0]
    return float(plan.s[sel[hit[0]]]) if len(hit) else s_out


def green_for_ego(plan: RoutePlan, snap: Snapshot, s_in: float) -> bool:
    states = {tl.light_id: tl.state for tl in snap.lights}
    for lid, s in plan.lights:
        if s_in - 5.0 <= s <= s_in + 1.0:
            return states[lid] == "green"
    return True


def headings(pts: np.ndarray, fallback: float) -> np.ndarray:
    """Headings [rad] (T,) of a trajectory of positions (T, 2), from its steps; where it does
    not move, the last heading (fallback at its start)."""
    d = np.diff(pts, axis=0)
    moving = np.linalg.norm(d, axis=1) > 1e-3
    h = np.full(len(pts), float(fallback))
    last = float(fallback)
    for k in range(len(d)):
        if moving[k]:
            last = float(np.arctan2(d[k, 1], d[k, 0]))
        h[k] = last
    h[-1] = last
    return h


def circle_gap(p_a, h_a, p_b, h_b, len_b: float = EGO_L) -> np.ndarray:
    """Least distance [m] between the three circle centres of two bodies (the 3-circle model:
    at the centre and a third of the length fore and aft; the first is the ego, the second
    len_b [m] long), for every pair of times. p_a (Ta, 2), h_a (Ta,), p_b (Tb, 2), h_b (Tb,).
    Returns (Ta, Tb)."""
    off = np.array([-1.0, 0.0, 1.0]) / 3

    def centres(p, h, length):
        f = np.stack([np.cos(h), np.sin(h)], -1)  # Shape: (T, 2)
        return p[:, None, :] + length * off[None, :, None] * f[:, None, :]  # Shape: (T, 3, 2)

    ca, cb = centres(p_a, h_a, EGO_L), centres(p_b, h_b, len_b)
    d = np.linalg.norm(ca[:, None, :, None, :] - cb[None, :, None, :, :], axis=-1)
    return d.min(axis=(2, 3))


def body_radius(length: float, width: float) -> float:
    """Circle radius [m] of the 3-circle model of a body: each circle covers a third of it."""
    return float(np.hypot(length / 6, width / 2))


def junction_clear(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, path, s_e, v, v0,
                   s_out) -> bool:
    """Whether the ego, going now, crosses the junction without meeting anyone: the ego along
    its path accelerating at go_acc, each other car along its lane (forecast.follow_lane), each
    moving walker (pedestrian or bicycle) at constant speed and yaw rate; a conflict is a pair
    of positions whose 3-circle models come closer than the two circle radii and close_margin
    within the PET window (two cars side by side in their lanes do not)."""
    dt = 0.25
    t = np.arange(0.0, cfg.junction_horizon + 1e-9, dt)
    vv = np.minimum(np.maximum(v, 0.0) + cfg.junction_go_acc * t, max(v0, 1.0))
    ss = s_e + np.concatenate([[0.0], np.cumsum(0.5 * (vv[1:] + vv[:-1]) * dt)])
    mask = ss <= s_out + 12.0
    if not mask.any():
        return True
    ss, te = ss[mask], t[mask]
    ep = plan.points(path, ss)
    eh = headings(plan.points(path, np.append(ss, ss[-1] + 1.0)), 0.0)[:-1]
    ego = snap.ego
    R = cfg.junction_actor_range
    cand = []
    for a in snap.actors:
        if a.kind not in VEHICLE_KINDS | WALKER_KINDS or a.speed < 0.3:
            continue
        if abs(a.x - ego.x) > R or abs(a.y - ego.y) > R:
            continue
        if a.lane is not None and ego.lane is not None and a.lane[:2] == ego.lane[:2]:
            continue  # same lane as the ego: leader or follower, IDM's business
        cand.append(a)
    if not cand:
        return True
    in_box = ss <= s_out + 1.0
    k_x = int(np.argmax(~in_box)) if (~in_box).any() else len(ss) - 1
    t_x, v_x = te[k_x], vv[:len(ss)][k_x]
    i_x = plan.index(s_out + 6.0)
    p_x, f_x = path[i_x], plan.fwd[i_x]
    exit_lane = snap.road.closest_lane(p_x, float(np.arctan2(f_x[1], f_x[0])))
    for a in cand:
        if a.kind in WALKER_KINDS:
            p, _ = ctrv(a.position, a.heading, a.speed, a.yaw_rate, t)
            op, lanes = p[0], []
        else:
            op, lanes = follow_lane(snap, a, t)  # Shape: (T, 2)
        if exit_lane[:2] in {tuple(li)[:2] for li in lanes if li is not None}:
            # Same exit as the ego: a merge. The other, behind the ego's exit point when
            # the ego gets there, must keep a time gap, and match the ego's speed braking at
            # most follower_brake before it comes within MERGE_GAP of the ego's rear.
            k = min(int(round(t_x / dt)), len(t) - 1)
            d = float(np.dot(p_x - op[k], f_x))
            vf = a.speed
            if d > -3.0:
                gap = d - (EGO_L + a.length) / 2
                if gap < vf * cfg.lane_change_follower_time_gap + MERGE_GAP:
                    return False
                closing = max(vf - v_x, 0.0)
                if closing ** 2 / (2 * max(gap - MERGE_GAP, 0.1)) > cfg.lane_change_follower_brake:
                    return False
                continue
        # A walker crosses the box's edges: the ego meets it until its rear has left the box.
        box = in_box if a.kind in VEHICLE_KINDS else ss <= s_out + EGO_L / 2 + 1.0
        if not box.any():
            continue
        d = circle_gap(ep[box], eh[box], op, headings(op, a.heading), a.length)  # (Te, T)
        r_a = cfg.junction_radius if a.kind in VEHICLE_KINDS else body_radius(a.length, a.width)
        close = d < cfg.junction_radius + r_a + cfg.junction_close_margin
        if not close.any():
            continue
        ie, io = np.nonzero(close)
        dtm = t[io] - te[box][ie]  # > 0: the other gets there after the ego
        if a.kind in VEHICLE_KINDS:
            before, after = cfg.junction_pet_before, cfg.junction_pet_after
        else:
            before, after = cfg.junction_walker_pet_before, cfg.junction_walker_pet_after
        if np.any((dtm > -before) & (dtm < after)):
            return False
    return True


def gate_limits(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, gates: list[Gate],
                stops_pending, path, s_e, v, v0) -> list[tuple[float, str]]:
    """Stop points (route s of the ego's front [m], cause) of the junctions the ego must yield
    at now. stops_pending(s_in): a stop sign before s_in not yet served."""
    out = []
    front = s_e + EGO_L / 2
    for g in gates:
        if g.state == "go" and v < STANDING and s_e < g.s_out:
            g.state = "wait"  # stopped in the box after all (the box forecast): ask again
        if s_e > g.s_out or g.state == "go":
            continue
        # Wait with the centre short of the first conflict: in the box (rear past the line on
        # green at a light, the front up to `creep` in elsewhere), short of the other lanes.
        stop_s = g.s_conflict - cfg.junction_wait_back + EGO_L / 2
        stop_s = min(stop_s, g.s_in + (EGO_L + 0.5 if g.signalised else cfg.junction_creep))
        if front > stop_s + 1.0 and g.state != "wait":
            continue
        if front < g.s_in - cfg.junction_check_dist:
            continue
        if stops_pending(g.s_in):
            continue
        if g.signalised and not green_for_ego(plan, snap, g.s_in):
            continue  # lights handle it
        clear = junction_clear(cfg, plan, snap, path, s_e, v, v0, g.s_out)
        if clear and v > 1.0 and front > g.s_in - 2.0:
            g.state = "go"
        if not clear:
            if front > stop_s + 0.5:
                if v < STANDING:
                    out.append((front, "junction_yield"))  # standing in the box: stay for a gap
                continue  # already past the waiting point and moving: the box forecast guards
            out.append((stop_s, "junction_yield"))
    return out
