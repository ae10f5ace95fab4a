"""Junctions and yielding: where the ego waits before a junction and whether it may go now."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from eta_bench.agents.expert.config import EGO_L, EGO_W, VEHICLE_KINDS, WALKER_KINDS, ExpertConfig
from eta_bench.agents.expert.forecast import (actors_near, along_lanes, corners, ctrv, first_overlap,
                                             follow_lane, headings, red_line_gap)
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.agents.expert.speed import idm, leaders, time_to_leave
from eta_bench.sim import roads
from eta_bench.sim.snapshot import ActorState, Snapshot

MERGE_GAP = 2.0  # [m] bumper gap a merge leaves the new follower at least
STANDING = 0.3  # [m/s]
ROLL_SPEED = 1.0  # [m/s] faster than this the ego rolls: it may go with no one to meet, is not held
TURN_DECEL, TURN_LAT_ACC = 3.0, 4.0  # [m/s2] a car turns only where it can slow to take the arc
CROSS_CLEAR = 0.5  # [s] a car crossing the path ahead holds the ego this long after its box left it
NOSE_STEP = 1.0  # [m] an ego edging in by its own box keeps its stop point at most this far on
EDGE_RATE = 1.5  # [m per m] how fast the corner of a turning box nears a lane it crosses, at most
GO_PATIENCE = 1.5  # [s] a committed ego still standing this long after it went asks again
REACH_MARGIN = 0.3  # [m] kept clear of the reach of a lane whose cars never yield
ESCAPE_MARGIN = 0.3  # [s] an ego leaving a flow's lane is out of its reach this long before its car comes


@dataclass
class Gate:
    """A junction on the route: entry and exit route s [m], whether a light controls the entry,
    where the ego's centre first comes within reach of another arm's lanes [m], and whether the
    ego has committed to go; claimed: the lanes whose cars the ego took to yield to it when it
    went (conflicts); hold: route s of the ego's front where the gate holds it now, or None.
    A committed ego that stands after it has moved, or has not set off GO_PATIENCE after it
    went, asks the gate again."""

    s_in: float
    s_out: float
    center: np.ndarray
    signalised: bool
    s_conflict: float
    state: str = "wait"  # wait | go
    claimed: frozenset = field(default_factory=frozenset)
    hold: float | None = None
    rolling: bool = False  # it has moved since it went
    went_at: float = 0.0  # [s] snapshot time it went
    brake_at: float = 0.0  # [s] snapshot time from which the claimed cars brake for the ego
    edging: bool = False  # it edges in by its own box (own_clearance): the box forecast stands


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


@dataclass
class Conflict:
    """An actor the ego would meet crossing now (conflicts): whether it is a merge
    (it joins the ego's exit behind it), and whether it yields: a car on its lane that, braking
    comfortably once the ego is in its path, stops short of where it would meet it."""

    actor: ActorState
    merge: bool
    yields: bool
    lanes: tuple = ()
    slack: float = 0.0  # [m] room it would have left standing (negative: it cannot stop so)
    t_brake: float = 0.0  # [s] from now: when it would brake for the ego
    plain: bool = False  # a car on a plain road lane (no junction on its path): it never yields


def leader_tracks(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, path, s_e: float,
                  v: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Route s [m] of the rear of the nearest leader on the ego's path (speed.leaders) and its
    speed along the path [m/s] at times t (T,), or None without one: a leader heading the
    ego's way at constant speed; one crossing the path stands where it is until its box has
    left the path's band at its speed across it, CROSS_CLEAR later (inf after)."""
    acts = actors_near(snap, snap.ego.position, cfg.junction_actor_range)
    band = EGO_W / 2 + cfg.idm_lateral_margin
    best_s, best_v = np.full(len(t), np.inf), np.zeros(len(t))
    found = False
    for gap, vl, i, _ in leaders(cfg, plan, acts, path, s_e, v, snap):
        found = True
        rear = s_e + EGO_L / 2 + gap
        k = plan.index(rear)
        u = np.array([np.cos(acts.yaw[i]), np.sin(acts.yaw[i])])
        if float(u @ plan.fwd[k]) > np.cos(np.pi / 4):
            ls, lv = rear + max(vl, 0.0) * t, np.full(len(t), max(vl, 0.0))
        else:
            cor = corners(acts.pos[i:i + 1], acts.yaw[i:i + 1], acts.len[i:i + 1],
                          acts.wid[i:i + 1])
            _, lat, _ = plan.project(cor, path, s_e, back=2.0, fwd=cfg.idm_leader_range)
            t_clear = time_to_leave(lat[0], float(acts.v[i] * (u @ plan.right[k])), band, 0.3)
            ls, lv = np.where(t < t_clear + CROSS_CLEAR, rear, np.inf), np.zeros(len(t))
        nearer = ls < best_s
        best_s, best_v = np.where(nearer, ls, best_s), np.where(nearer, lv, best_v)
    return (best_s, best_v) if found else None


def go_profile(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, path, s_e: float, v: float,
               v_max: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Route s [m] and speed [m/s] (T,) of the ego setting off across a junction: it speeds up
    at go_acc to v_max from s_e at v, behind the leaders on its path (leader_tracks) as the
    speed layer follows them (IDM at s0_vehicle, t_vehicle), never into one. t: evenly spaced
    times [s] from 0."""
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.25
    lead = leader_tracks(cfg, plan, snap, path, s_e, v, t)
    ss, vv = np.empty(len(t)), np.empty(len(t))
    s_cur, v_cur = s_e, max(float(v), 0.0)
    for k in range(len(t)):
        if k:
            a = cfg.junction_go_acc
            if lead is not None and np.isfinite(lead[0][k - 1]):
                gap = lead[0][k - 1] - (s_cur + EGO_L / 2)
                a = min(a, idm(cfg, v_cur, v_max, gap, float(lead[1][k - 1]),
                               cfg.idm_s0_vehicle, cfg.idm_t_vehicle))
            v_new = float(np.clip(v_cur + a * dt, 0.0, max(v_max, v_cur)))
            s_new = s_cur + 0.5 * (v_cur + v_new) * dt
            if lead is not None and s_new + EGO_L / 2 > lead[0][k]:
                s_new = max(min(s_new, float(lead[0][k]) - EGO_L / 2), s_cur)
                v_new = (s_new - s_cur) / dt
            s_cur, v_cur = s_new, v_new
        ss[k], vv[k] = s_cur, v_cur
    return ss, vv


def _candidates(cfg: ExpertConfig, snap: Snapshot) -> list:
    ego = snap.ego
    R = cfg.junction_actor_range
    out = []
    for a in snap.actors:
        if a.kind not in VEHICLE_KINDS | WALKER_KINDS or a.speed < 0.3:
            continue
        if abs(a.x - ego.x) > R or abs(a.y - ego.y) > R:
            continue
        if a.lane is not None and ego.lane is not None and a.lane[:2] == ego.lane[:2]:
            continue  # same lane as the ego: leader or follower, IDM's business
        out.append(a)
    return out


def conflicts(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, path, s_e, v, v0,
              s_out) -> list[Conflict]:
    """The actors the ego would meet crossing the junction now: the ego along its path
    accelerating at go_acc, each other car along its lane (forecast.follow_lane), each moving
    walker (pedestrian or bicycle) at constant speed and yaw rate; a conflict is a pair of
    positions whose 3-circle models come closer than the two circle radii and close_margin
    within the PET window (two cars side by side in their lanes do not).

    A car (not an emergency vehicle) on its lane yields where, reacting yield_reaction after
    the ego first comes into its path and braking at yield_decel, it stands yield_margin short
    of the first point where it would meet the ego's path; a car joining the ego's exit behind
    it does not (a merge needs a gap), unless it only may turn there (car_paths) and, reacting
    so, can slow to the ego's speed at yield_decel keeping MERGE_GAP."""
    dt = 0.25
    t = np.arange(0.0, cfg.junction_horizon + 1e-9, dt)
    ss, vv = go_profile(cfg, plan, snap, path, s_e, v, max(v0, 1.0), t)
    mask = ss <= s_out + 12.0
    if not mask.any():
        return []
    ss, te = ss[mask], t[mask]
    ep = plan.points(path, ss)
    eh = headings(plan.points(path, np.append(ss, ss[-1] + 1.0)), 0.0)[:-1]
    cand = _candidates(cfg, snap)
    if not cand:
        return []
    in_box = ss <= s_out + 1.0
    k_x = int(np.argmax(~in_box)) if (~in_box).any() else len(ss) - 1
    t_x, v_x = te[k_x], vv[:len(ss)][k_x]
    i_x = plan.index(s_out + 6.0)
    p_x, f_x = path[i_x], plan.fwd[i_x]
    exit_lane = snap.road.closest_lane(p_x, float(np.arctan2(f_x[1], f_x[0])))
    def meet(a, op, lanes, maybe=False):
        """The conflict with actor a driving along op (T, 2) on lanes (maybe: a path it may
        take, not its likeliest), or None."""
        on_lane = a.kind == "vehicle" and len(lanes) > 0
        if exit_lane[:2] in {li[:2] for li in lanes}:
            # Same exit as the ego: a merge. The other, behind the ego's exit point when
            # the ego gets there, must keep a time gap, and match the ego's speed braking at
            # most follower_brake before it comes within MERGE_GAP of the ego's rear.
            k = min(int(round(t_x / dt)), len(t) - 1)
            d = float(np.dot(p_x - op[k], f_x))
            k1 = min(k + 1, len(t) - 1)  # its speed then, along op (it may brake for a light)
            vf = a.speed if k1 == k else float(np.linalg.norm(op[k1] - op[k])) / dt
            if d > -3.0:
                gap = d - (EGO_L + a.length) / 2
                closing = max(vf - v_x, 0.0)
                if gap >= vf * cfg.lane_change_follower_time_gap + MERGE_GAP and \
                        closing ** 2 / (2 * max(gap - MERGE_GAP, 0.1)) <= \
                        cfg.lane_change_follower_brake:
                    return None
                # Merging in front of a car that joins the exit is not claimed: it is a gap or
                # nothing. A car that may still turn into the exit (not its likeliest path) has
                # to slow for the turn: it yields where, reacting late, it can slow to the
                # ego's speed at yield_decel keeping MERGE_GAP.
                room = gap - MERGE_GAP - closing * cfg.junction_yield_reaction
                slack = room - closing ** 2 / (2 * cfg.junction_yield_decel)
                return Conflict(a, True, maybe and on_lane and slack >= 0.0, lanes, slack,
                                t_x + cfg.junction_yield_reaction)
        # A walker crosses the box's edges: the ego meets it until its rear has left the box.
        box = in_box if a.kind in VEHICLE_KINDS else ss <= s_out + EGO_L / 2 + 1.0
        if not box.any():
            return None
        d = circle_gap(ep[box], eh[box], op, headings(op, a.heading), a.length)  # (Te, T)
        r_a = cfg.junction_radius if a.kind in VEHICLE_KINDS else body_radius(a.length, a.width)
        close = d < cfg.junction_radius + r_a + cfg.junction_close_margin
        if not close.any():
            return None
        ie, io = np.nonzero(close)
        dtm = t[io] - te[box][ie]  # > 0: the other gets there after the ego
        if a.kind in VEHICLE_KINDS:
            before, after = cfg.junction_pet_before, cfg.junction_pet_after
        else:
            before, after = cfg.junction_walker_pet_before, cfg.junction_walker_pet_after
        if not np.any((dtm > -before) & (dtm < after)):
            return None
        if not on_lane:
            return Conflict(a, False, False, lanes, -np.inf)
        if not any(snap.road.lane(li).junction >= 0 for li in lanes):
            # The world's cars give way only on their way into or through a junction (see
            # "The world"): one on a plain road lane that the ego's exit crosses drives on
            # (InterurbanActorFlow's flow: taken to yield, it met the ego in its lane, 0075).
            return Conflict(a, False, False, lanes, -np.inf, plain=True)
        # It yields where, reacting yield_reaction after the ego's box first comes into its
        # path (within the two half widths and yield_corridor of its track: where the world's
        # cars, as Traffic Manager's, see a car in their way) and then braking at yield_decel,
        # it meets the ego nowhere in the PET window. Near its path by the circles' margin
        # alone, the ego standing at a flow's edge was taken for in it, and a car 62 m away
        # for one that had begun to give way (bench2drive220 0075).
        inside = d < (EGO_W + a.width) / 2 + cfg.junction_yield_corridor
        t_enter = float(te[box][np.nonzero(inside)[0].min() if inside.any() else ie.min()])
        ob = braked(op, a.speed, t, t_enter + cfg.junction_yield_reaction, cfg.junction_yield_decel)
        db = circle_gap(ep[box], eh[box], ob, headings(ob, a.heading), a.length)
        near = (t[None, :] - te[box][:, None] > -before) & (t[None, :] - te[box][:, None] < after)
        slack = float(np.min(np.where(near, db, np.inf))) - (
            cfg.junction_radius + r_a + cfg.junction_close_margin + cfg.junction_yield_margin)
        return Conflict(a, False, slack >= 0.0, lanes, slack,
                        t_enter + cfg.junction_yield_reaction)

    out = []
    for a in cand:
        if a.kind in WALKER_KINDS:
            p, _ = ctrv(a.position, a.heading, a.speed, a.yaw_rate, t)
            c = meet(a, p[0], ())
            if c is not None:
                out.append(c)
            continue
        # A car on its approach may take any connector: it meets the ego if it does on one of
        # them, and yields only if it does on all those.
        found = [c for k, (op, lanes) in enumerate(car_paths(snap, a, t))
                 if (c := meet(a, op, lanes, k > 0)) is not None]
        if found:
            out.append(Conflict(a, all(c.merge for c in found), all(c.yields for c in found),
                                tuple(dict.fromkeys(li for c in found for li in c.lanes)),
                                min(c.slack for c in found), min(c.t_brake for c in found),
                                any(c.plain for c in found)))
    return out


def car_paths(snap: Snapshot, a: ActorState, t: np.ndarray) -> list[tuple[np.ndarray, tuple]]:
    """Where a car may drive at its present speed: along its lane and the likeliest successors
    (forecast.follow_lane) and, on a lane that ends in a junction and without a turn signal
    (a signalled turn is its path), along each other connector
    it may take (braking at TURN_DECEL from now, it can take its arc at TURN_LAT_ACC) and the
    lane that follows it; on every path it stops at a red line it is taken to stop at
    (forecast.red_line_gap). Returns (positions (T, 2), lanes) per path."""
    op, lanes = follow_lane(snap, a, t)
    lanes = tuple(tuple(li) for li in lanes if li is not None)
    out = [(op, lanes)]
    if len(lanes) < 2 or a.speed < 0.05 or a.blinker:
        return out  # a car signalling a turn takes the connector it signals (follow_lane)
    road = snap.road
    first = road.lane(lanes[0])
    s0, _ = first.local_coordinates(a.position)
    d_conn = max(first.length - s0 - a.length / 2, 0.0)
    line = red_line_gap(snap, a)
    for conn in first.successors:
        conn = tuple(conn)
        if conn == lanes[1] or road.lane(conn).junction < 0 or conn[1] == lanes[0][0]:
            continue
        g = road.lane(conn)
        turn = abs((g.headings[-1] - g.headings[0] + np.pi) % (2 * np.pi) - np.pi)
        if turn > 0.1 and a.speed ** 2 - 2 * TURN_DECEL * d_conn > TURN_LAT_ACC * g.length / turn:
            continue  # too fast to take that turn even braking from now
        seq = [lanes[0], conn]
        nxt = road.lane(conn).successors
        if nxt:
            seq.append(tuple(nxt[0]))
        dist = a.speed * np.asarray(t, dtype=float)
        if line is not None:
            dist = np.minimum(dist, max(line, 0.0))
        out.append((along_lanes(road, seq, s0, dist), tuple(seq)))
    return out


def braked(op: np.ndarray, speed: float, t: np.ndarray, t_brake: float, decel: float) -> np.ndarray:
    """Positions (T, 2) along a constant-speed path op (T, 2, at times t) of a car at `speed`
    that brakes at `decel` from t_brake [s] on, to a stop."""
    seg = np.linalg.norm(np.diff(op, axis=0), axis=1)
    S = np.concatenate([[0.0], np.cumsum(seg)])
    tau = np.clip(t - t_brake, 0.0, speed / decel)
    dist = speed * np.minimum(t, t_brake) + speed * tau - 0.5 * decel * tau * tau
    dist = np.minimum(dist, S[-1])
    keep = np.concatenate([[True], seg > 1e-9])
    if keep.sum() < 2:
        return op.copy()
    return np.stack([np.interp(dist, S[keep], op[keep, 0]),
                     np.interp(dist, S[keep], op[keep, 1])], 1)


def assume_yielding(cfg: ExpertConfig, gates: list, acts, now: float):
    """The actors (forecast.Actors) as the box forecast should see them while the ego crosses
    a junction it has claimed: each car on a lane the claim covers that does not brake that
    hard already is taken to stand where it would, braking at yield_decel from the time the
    claim counted on (Gate.brake_at, when the ego comes into its path plus the reaction): a
    constant deceleration from now that stops it in the same distance."""
    claims = [(g.claimed, g.brake_at) for g in gates if g.state == "go" and g.claimed]
    if not claims or acts.n == 0:
        return acts
    states = list(acts.states)
    changed = False
    for i, a in enumerate(states):
        if a.kind != "vehicle" or a.lane is None or a.speed < 0.3:
            continue
        t_b = [max(at - now, 0.0) for lanes, at in claims if tuple(a.lane) in lanes]
        if not t_b:
            continue
        room = a.speed * min(t_b) + a.speed ** 2 / (2 * cfg.junction_yield_decel)
        b = a.speed ** 2 / (2 * room)
        if a.accel_along > -b:
            states[i] = dataclasses.replace(a, ax=-b * np.cos(a.heading),
                                            ay=-b * np.sin(a.heading))
            changed = True
    return dataclasses.replace(acts, states=states) if changed else acts


def box_view(cfg: ExpertConfig, gates: list, acts, s_e: float, v: float, now: float):
    """What the box forecast (forecast.first_overlap) should take of the junctions: the actors
    with the cars of a claimed crossing yielding (assume_yielding), and the route s [m] where
    the ego's centre stops, short of the point a gate holds it at, where it can stop there at
    idm_decel or less (else None): the ego's forecast follows its plan, as PDM's does."""
    front = s_e + EGO_L / 2
    stop = None
    for g in gates:
        if g.edging:
            stop = s_e  # the gate guards its edging in: the forecast stands where it is
            continue
        if g.hold is None or g.hold < front - 0.5:
            continue
        room = g.hold - front
        if v * v > 2 * cfg.idm_decel * max(room, 0.1):
            continue
        s_c = g.hold - EGO_L / 2
        stop = s_c if stop is None else min(stop, s_c)
    return assume_yielding(cfg, gates, acts, now), stop


def _moving_cars(cfg: ExpertConfig, snap: Snapshot, t: np.ndarray):
    """The cars that move on along their lanes within the gate's view, each with its forecast
    along its lane (forecast.follow_lane) at times t: (car, positions (T, 2))."""
    for a in _candidates(cfg, snap):
        if a.kind != "vehicle":
            continue
        op, lanes = follow_lane(snap, a, t)
        if lanes and np.linalg.norm(op[-1] - op[0]) >= 1.0:
            yield a, op


def _gate_times(cfg: ExpertConfig) -> np.ndarray:
    return np.arange(0.0, cfg.junction_horizon + 1e-9, 0.25)


def own_clearance(cfg: ExpertConfig, snap: Snapshot, cars=None) -> float:
    """Least gap [m] of the ego's box, as it stands, to the boxes of a moving car crossing its
    path swept along its forecast (from where it is on); inf where none. A sweep the ego's box
    is in already is that car's to give way in: it does not count. cars: _moving_cars, where
    the caller has them."""
    e = snap.ego
    best = np.inf
    for a, op in cars if cars is not None else _moving_cars(cfg, snap, _gate_times(cfg)):
        d = float(swept_gap(e.position[None], np.array([e.heading]), op,
                            headings(op, a.heading), a.length, a.width)[0])
        if d > 0.0:
            best = min(best, d)
    return best


def corners_grid(p: np.ndarray, h, length: float = EGO_L, width: float = EGO_W) -> np.ndarray:
    """A 7 x 3 grid over a box (the ego's unless length, width [m]) at positions p (..., 2),
    headings h (...), corners included. Shape: (..., 21, 2)."""
    u, w = np.meshgrid(np.linspace(-0.5, 0.5, 7) * length, np.linspace(-0.5, 0.5, 3) * width,
                       indexing="ij")
    u, w = u.ravel(), w.ravel()
    p = np.asarray(p, dtype=float)
    c, s = np.cos(h)[..., None], np.sin(h)[..., None]
    return np.stack([p[..., 0:1] + u * c - w * s, p[..., 1:2] + u * s + w * c], -1)


def _box_distance(pts: np.ndarray, c: np.ndarray, h: np.ndarray, length: float,
                  width: float) -> np.ndarray:
    """Distance [m] of points (..., N, 2) to boxes centred at c (M, 2), heading h (M,):
    (..., N, M), 0 inside."""
    f = np.stack([np.cos(h), np.sin(h)], -1)  # Shape: (M, 2)
    n = np.stack([-f[:, 1], f[:, 0]], -1)
    rel = pts[..., :, None, :] - c  # Shape: (..., N, M, 2)
    du = np.maximum(np.abs(np.einsum("...mj,mj->...m", rel, f)) - length / 2, 0.0)
    dw = np.maximum(np.abs(np.einsum("...mj,mj->...m", rel, n)) - width / 2, 0.0)
    return np.hypot(du, dw)


def swept_gap(ep: np.ndarray, eh: np.ndarray, op: np.ndarray, oh: np.ndarray, length: float,
              width: float) -> np.ndarray:
    """Least gap [m] (S,) between the ego's box at each of S poses (ep (S, 2), eh (S,)) and a
    car's box (length, width) swept along poses op (T, 2), oh (T,): each box's 7 x 3 grid
    against the other box. On a tight arc a car's box corners sweep outside its lane's band."""
    d1 = _box_distance(corners_grid(ep, eh), op, oh, length, width).min(axis=(-2, -1))
    car = corners_grid(op, oh, length, width).reshape(-1, 2)  # Shape: (T * 21, 2)
    d2 = _box_distance(car, ep, eh, EGO_L, EGO_W).min(axis=0)
    return np.minimum(d1, d2)


def nose_s(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, path, s_from: float,
           s_to: float, cars=None) -> float | None:
    """Route s [m] of the ego's centre up to which it may edge into the junction: its box stays
    nose_clear clear of the boxes of every moving car crossing its path swept along its
    forecast (swept_gap); None where no car crosses it between s_from and s_to. cars:
    _moving_cars, where the caller has them."""
    ss = np.arange(s_from, s_to + 1e-9, 0.25)
    if len(ss) < 2:
        return None
    ep = plan.points(path, ss)
    eh = headings(plan.points(path, np.append(ss, ss[-1] + 1.0)), 0.0)[:-1]
    best = None
    for a, op in cars if cars is not None else _moving_cars(cfg, snap, _gate_times(cfg)):
        dist = swept_gap(ep, eh, op, headings(op, a.heading), a.length, a.width)
        inside = np.nonzero(dist < cfg.junction_nose_clear)[0]
        if not len(inside) or inside[0] == 0:
            continue
        s_n = float(ss[inside[0] - 1])
        best = s_n if best is None else min(best, s_n)
    return best


def reach_s(plan: RoutePlan, snap: Snapshot, path, s_from: float, s_to: float,
            lanes) -> float | None:
    """Route s [m] at which the ego's centre, along the path, first comes within the reach of
    one of lanes (highway-env's lane test: lane width / 2 + 1 m, REACH_MARGIN to spare), where
    that lane's cars take it for a leader; None if it does not between s_from and s_to."""
    ss = np.arange(s_from, s_to + 1e-9, 0.25)
    if len(ss) < 2 or not lanes:
        return None
    ep = plan.points(path, ss)
    best = None
    for li in set(lanes):
        ln = snap.road.lane(li)
        for k, p in enumerate(ep):
            if in_reach(ln, p):
                best = float(ss[k]) if best is None else min(best, float(ss[k]))
                break
    return best


def in_reach(lane, p) -> bool:
    """Whether point p is within the reach of lane (highway-env's lane test, REACH_MARGIN to
    spare), where that lane's cars take a car there for a leader."""
    ls, lat = lane.local_coordinates(p)
    return 0.0 <= ls <= lane.length and abs(lat) < lane.width / 2 + 1.0 + REACH_MARGIN


def escape(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, acts, ego, path, s_e: float,
           v: float, v0: float, horizon: float, stop, who: str | None) -> bool:
    """Whether an ego crossing a junction it committed to, already within the reach of the
    plain road lane of the car its box forecast will meet (a flow's lane, whose cars do not
    give way), should go on at full acceleration instead of braking. Braking, it would stand in
    that lane (F0043: it stopped across the flow's lane and the flow's car ran into it); going
    on, along the gate's profile at control_acc_max, it leaves the lane's reach ESCAPE_MARGIN
    before that car's front reaches it, and its boxes meet no other actor's forecast."""
    if who is None:
        return False
    kind, _, aid = who.partition(":")
    k = next((i for i, x in enumerate(acts.states) if str(x.actor_id) == aid), None)
    if k is None or kind not in VEHICLE_KINDS:
        return False
    a = acts.states[k]
    if a.lane is None or a.lane in plan.route_lanes or a.speed < 0.5:
        return False
    lane = snap.road.lane(a.lane)
    if lane.junction >= 0 or reach_s(plan, snap, path, s_e, s_e + 0.25, [a.lane]) is None:
        return False
    stop_at = s_e + v * v / (2 * cfg.control_decel_max)
    if reach_s(plan, snap, path, stop_at, stop_at + 0.25, [a.lane]) is None:
        return False  # braking now, it still stops out of the lane's reach
    # Where along the path the ego's centre leaves the reach.
    ss = np.arange(s_e, min(s_e + 40.0, plan.s[-1]), 0.25)
    out = next((float(s) for s, pt in zip(ss, plan.points(path, ss)) if not in_reach(lane, pt)), None)
    if out is None:
        return False
    fast = dataclasses.replace(cfg, junction_go_acc=cfg.control_acc_max)
    t = np.arange(0.0, horizon + 1e-9, cfg.forecast_dt)
    prof = go_profile(fast, plan, snap, path, s_e, v, v0, t)[0]
    if prof[-1] < out:
        return False
    t_out = float(t[int(np.argmax(prof >= out))])
    ls_car, _ = lane.local_coordinates(np.array([a.x, a.y]))
    ls_ego, _ = lane.local_coordinates(ego.position)
    gap = ls_ego - ls_car - a.length / 2 - EGO_L / 2
    if gap <= 0 or t_out + ESCAPE_MARGIN > gap / a.speed:
        return False
    rest = acts.take([i for i in range(acts.n) if i != k])
    go = (fast.junction_go_acc, v0, lambda tt, v_go: go_profile(fast, plan, snap, path, s_e, v_go, v0, tt)[0])
    return first_overlap(cfg, plan, rest, ego, path, s_e, v, horizon, go, stop, snap)[0] is None


def gate_limits(cfg: ExpertConfig, plan: RoutePlan, snap: Snapshot, gates: list[Gate],
                stops_pending, path, s_e, v, v0) -> list[tuple[float, str]]:
    """Stop points (route s of the ego's front [m], cause) of the junctions the ego must yield
    at now. stops_pending(s_in): a stop sign before s_in not yet served.

    The ego goes when no one would meet it, or when everyone it would meet yields (conflicts):
    it claims their lanes (the box forecast then takes their cars to brake for it,
    assume_yielding). Else it waits short of the first conflict, edging in up to where its box
    stays nose_clear clear of the cars crossing its path (nose_s)."""
    out = []
    front = s_e + EGO_L / 2
    for g in gates:
        g.hold, g.edging = None, False
        if g.state == "go" and v > ROLL_SPEED:
            g.rolling = True
        if g.state == "go" and v < STANDING and s_e < g.s_out and (
                g.rolling or snap.time - g.went_at > GO_PATIENCE):
            # Stopped in the box after all (the box forecast): ask again.
            g.state, g.claimed = "wait", frozenset()
        if s_e > g.s_out:
            g.claimed = frozenset()
        if s_e > g.s_out or g.state == "go":
            continue
        # Wait with the centre short of the first conflict: in the box (rear past the line on
        # green at a light, the front up to `creep` in elsewhere), short of the other lanes.
        stop_s = g.s_conflict - cfg.junction_wait_back + EGO_L / 2
        stop_s = min(stop_s, g.s_in + (EGO_L + 0.5 if g.signalised else cfg.junction_creep))
        if front < g.s_in - cfg.junction_check_dist:
            continue
        if stops_pending(g.s_in):
            continue
        if g.signalised and not green_for_ego(plan, snap, g.s_in):
            continue  # lights handle it
        conf = conflicts(cfg, plan, snap, path, s_e, v, v0, g.s_out)
        if front > g.s_in - 2.0 and all(c.yields for c in conf) and (conf or v > ROLL_SPEED):
            g.state, g.rolling, g.went_at = "go", v > ROLL_SPEED, snap.time
            g.brake_at = snap.time + min((c.t_brake for c in conf), default=0.0)
            # The yielding cars' lanes and where they may turn (a turn shows only on the connector).
            lanes = {li for c in conf for li in c.lanes}
            g.claimed = frozenset(lanes | {nx for li in lanes
                                           for nx in snap.road.lane(li).successors})
            continue
        if not conf:
            continue
        nose, cars = None, None
        # Not into the lane of a car that never yields: edged into a flow's lane off a junction,
        # the ego stood where highway-env's lane test made the flow's next car stop behind it,
        # in the ego's path across that lane (0075: the two waited for each other for good).
        edging = all(c.actor.kind in VEHICLE_KINDS and not c.plain for c in conf)
        if edging:
            t_g = _gate_times(cfg)
            cars = list(_moving_cars(cfg, snap, t_g))
            # A car joining the ego's exit is edged against on each path it may take there.
            cars += [(c.actor, op) for c in conf if c.merge
                     for op, _ in car_paths(snap, c.actor, t_g)[1:]]
            nose = nose_s(cfg, plan, snap, path, max(s_e, stop_s - EGO_L / 2), g.s_out, cars)
        if nose is not None:
            stop_s = max(stop_s, nose + EGO_L / 2)
        # Standing mid-turn, the ego's heading lags its path's, so its own box is further from
        # the crossing cars' swept bodies than its path's at the same s: past the nose point it
        # edges on while its own box is still nose_clear clear of them (each tick anew), its
        # stop point ahead by the clearance left over EDGE_RATE (the corner of a turning box
        # nears a lane it crosses up to that fast per metre on).
        # Standing short of a static stop point that no nose point bounds (the box forecast
        # holds a box whose nose would reach into the crossing lane there, as on a tight right
        # turn), it edges on the same way, up to that stop point.
        near = front >= stop_s - 1.0
        if edging and (near or (v < STANDING and nose is None)):
            room = own_clearance(cfg, snap, cars) - cfg.junction_nose_clear
            if 0.05 < room < np.inf:
                step = front + cfg.idm_s0_gate + min(room / EDGE_RATE, NOSE_STEP)
                # Past a nose point it edges on by its clearance; near a static stop point that
                # no nose point bounds, its clearance alone sets how far (the static point as a
                # floor let it creep on to it whatever its clearance left, and its box's corner
                # met a flow car of a right turn: SignalizedJunctionRightTurn, e2e test seed 3).
                if near:
                    stop_s = max(stop_s, step) if nose is not None else step
                else:
                    stop_s = min(stop_s, step)
                g.edging = True
        if front > stop_s + 0.5:
            if v <= ROLL_SPEED:
                # Standing or creeping in the box (it set off while no one came): stay for a
                # gap. Creeping on, the box forecast braked it later in the lane of a car that
                # came into view meanwhile (0074: flow car 27, 80 m up the lane).
                out.append((front, "junction_yield"))
                g.hold = front
                continue
            # Rolling past the waiting point, with a car that never yields come into view (a
            # flow's car appears at its source up the lane at any time): short of that car's
            # lane if it can stop there comfortably. In its reach the box forecast stopped it
            # across the lane, where the flow's car stopped for it for good (0075: car 17).
            r = reach_s(plan, snap, path, s_e, g.s_out + 10.0,
                        [li for c in conf if c.plain for li in c.lanes[:2]
                         if li not in plan.route_lanes])
            if r is not None and v * v <= 2 * cfg.idm_decel * max(r - s_e, 0.0):
                out.append((r + EGO_L / 2, "junction_yield"))
                g.hold = r + EGO_L / 2
            continue  # else the box forecast guards
        out.append((stop_s, "junction_yield"))
        g.hold = stop_s
    return out
