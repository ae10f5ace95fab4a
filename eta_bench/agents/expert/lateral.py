"""Lane changes and overtakes: the route's lane changes, passing obstacles, yielding to an
emergency vehicle; each a sideways shift of the path with cosine ramps."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eta_bench.agents.expert.config import EGO_L, EGO_W, VEHICLE_KINDS, ExpertConfig
from eta_bench.agents.expert.forecast import Actors, corners
from eta_bench.agents.expert.route import RoutePlan, feeding_lanes, ramp
from eta_bench.sim.snapshot import Snapshot
from eta_bench.sim.world import Command

LANE_SHIFT = 3.5  # [m] one lane sideways
MERGE_GAP = 2.0  # [m] bumper gap a lane change leaves the new follower at least
GAP_SPEED_BELOW = 3.0  # [m/s] aligning with a gap, the ego keeps at most this below the traffic
LEAN_BESIDE = 1.0  # [m] boxes closer than this along the lane are beside each other
LEAN_BRAKE = 5.0  # [m/s2] braking a lean may ask of the car behind (the traffic's IDM: comfortable
# braking 5, at most 6)
LEAN_BRAKE_HOLD = 6.0  # [m/s2] the same for a lean begun already (the traffic's braking limit)
LEAN_TIME_MIN = 1.0  # [s] the ego's centre moves sideways no faster than this into the reach
LEAN_REACH = 0.75  # [m] off its lane's centre, the ego is within the next lane's reach
LEAN_SEEN = 2 / 3  # [-] share of the lean's ramp after which the ego's centre is within the
# target lane's reach (lane width / 2 + 1 m of its centre, with a 1 m lean): the car behind brakes


@dataclass
class Bridge:
    """A lane change of the route: the route's lateral move from s_a to s_b [m] by D [m]."""

    s_a: float
    s_b: float
    D: float
    lanes: set
    deadline: float
    state: str = "wait"  # wait | native | deferred | released | done
    s_go: float = 0.0
    s_early: float = 0.0
    ramp: float = 8.0
    lean: bool = False  # waiting: leaning towards the target lane (lean_safe)
    s_lean: float = 0.0  # [m] route s where the lean's ramp starts
    lean0: float = 0.0  # [m] the lean's offset when the change was released (its ramp starts there)
    bound: float = 1e9  # [m] route s where the old lane stops being drivable


@dataclass
class Shift:
    """An own lateral move: offset [m] (positive right) from s0 (ramp in over r_in) to s1
    (ramp out over r_out; s1 = inf keeps it)."""

    s0: float
    r_in: float
    s1: float
    r_out: float
    offset: float
    kind: str = "overtake"


def route_bridges(cfg: ExpertConfig, plan: RoutePlan) -> list[Bridge]:
    """The route's lane changes, with how far back each may start."""
    road, legs = plan.road, plan.legs
    out = []
    for k in range(1, len(legs)):
        if legs[k].command not in (Command.CHANGELANELEFT, Command.CHANGELANERIGHT):
            continue
        pa = road.lane(legs[k - 1].lane).position(legs[k - 1].s1, 0.0)
        pb = road.lane(legs[k].lane).position(legs[k].s0, 0.0)
        sa, sb = plan.s_of(pa, 3.0), plan.s_of(pb, 3.0)
        if sa is None or sb is None or sb <= sa:
            continue
        # Lateral size of the move, across the old lane (the path's own tangent at the kink
        # already leans into the bridge).
        h_old = road.lane(legs[k - 1].lane).heading_at(legs[k - 1].s1)
        D = float(np.dot(pb - pa, [-np.sin(h_old), np.cos(h_old)]))
        lanes = feeding_lanes(road, legs[k].lane, from_lane=legs[k - 1].lane)
        old = road.lane(legs[k - 1].lane)
        old_end = plan.s_of(old.position(old.length, 0.0), 1e9)
        bound = min(old_end - 8.0 if old_end is not None else 1e9, plan.s[-1] - 5.0)
        br = Bridge(sa, sb, D, lanes, max(min(sb + 40.0, bound), sb))
        br.bound = bound
        # How far back the move may start: the stretch before s_a where the point D aside
        # of the old lane lies on the target road.
        br.s_early = sa
        for q in range(int(sa) - 1, max(int(sa) - 80, 0), -1):
            p_t = plan.base[q] + D * plan.right[q]
            li = road.closest_lane(p_t)
            if li[:2] not in {x[:2] for x in lanes} or li[2] != legs[k].lane[2]:
                break
            if abs(road.lane(li).local_coordinates(p_t)[1]) > 0.5:
                break
            br.s_early = float(q)
        out.append(br)
    # A change followed by another may wait until the next one's own end, where its old lane
    # runs on that far (HighwayExit: into the flow's lane, then onto the exit lane).
    for a, b in zip(out, out[1:]):
        a.deadline = max(a.deadline, min(b.s_b, a.bound))
    return out


def merge_time(cfg: ExpertConfig, dist, v, v_nom):
    """Time [s] and speed [m/s] at which the ego covers dist [m] accelerating at idm_acc."""
    a = cfg.idm_acc
    t = (np.sqrt(v * v + 2 * a * dist) - v) / a
    v_m = v + a * t
    if v_m > v_nom:
        t_acc = max(v_nom - v, 0.0) / a
        d_acc = v * t_acc + 0.5 * a * t_acc ** 2
        t, v_m = t_acc + (dist - d_acc) / max(v_nom, 0.1), v_nom
    return float(t), float(v_m)


def _cars_in(snap: Snapshot, acts: Actors, target_lanes):
    """Each car on target_lanes: (state, its lane's direction at the lane's start (2,), speed)."""
    for i, a in enumerate(acts.states):
        if a.kind not in VEHICLE_KINDS or a.lane is None or a.lane not in target_lanes:
            continue
        h0 = snap.road.lane(a.lane).heading_at(0.0)
        yield a, np.array([np.cos(h0), np.sin(h0)]), acts.v[i]


def lane_safe(cfg: ExpertConfig, snap: Snapshot, acts: Actors, target_lanes, p_merge, t_m,
              v_m) -> bool:
    """MOBIL-like gap test: the ego at p_merge after t_m [s] at v_m [m/s] in one of
    target_lanes; cars there at constant speed. The new leader keeps leader_gap (more when the
    ego is faster). The new follower, a car of the world's traffic that brakes (IDM) for a car
    in its lane, keeps follower_time_gap plus MERGE_GAP and matches the ego's speed before it
    comes within MERGE_GAP of the ego's rear, braking at most follower_brake."""
    ego = snap.ego.position
    for a, f, vv in _cars_in(snap, acts, target_lanes):
        x_v = float(np.dot(a.position, f)) + vv * t_m
        x_e = float(np.dot(p_merge, f))
        if x_v >= x_e and float(np.dot(a.position - ego, f)) < EGO_L:
            return False  # not ahead now, ahead by then: it passes the ego mid-change
        if x_v >= x_e:
            gap = x_v - x_e - (a.length + EGO_L) / 2
            if gap < cfg.lane_change_leader_gap + max(0.0, v_m - vv) * 1.5:
                return False
        else:
            gap = x_e - x_v - (a.length + EGO_L) / 2
            if gap < vv * cfg.lane_change_follower_time_gap + MERGE_GAP:
                return False
            closing = max(vv - v_m, 0.0)
            if closing ** 2 / (2 * max(gap - MERGE_GAP, 0.1)) > cfg.lane_change_follower_brake:
                return False
    return True


def lean_safe(cfg: ExpertConfig, snap: Snapshot, acts: Actors, plan: RoutePlan, target_lanes,
              s_e, v, leaning: bool = False) -> bool:
    """Whether the ego may lean towards target_lanes now. The traffic there takes a car within
    lane width / 2 + 1 m of its lane for a leader, which the lean puts the ego in after LEAN_SEEN
    of its ramp (t_l at the present speed): from then on the car behind brakes for the ego (IDM,
    up to 6 m/s2), and a car beside it would be side-swiped. So no car there may be beside the
    ego (boxes overlapping along the lane, LEAN_BESIDE to spare) from now to t_l at constant
    speed, and the car behind must stop behind the ego from t_l on braking at most LEAN_BRAKE.
    leaning: the ego leans already; a car behind that brakes already has seen it and brakes on
    (IDM): the lean holds while no car is beside the ego."""
    t_l = max(LEAN_SEEN * cfg.lane_change_ramp_min / max(v, 3.0), LEAN_TIME_MIN)
    ego = snap.ego.position
    if leaning and snap.ego.lane is not None and snap.ego.lane not in target_lanes:
        # Part of the way there already: only the rest of the way to the reach is to come.
        lat = abs(snap.road.lane(snap.ego.lane).local_coordinates(ego)[1])
        t_l *= float(np.clip(1.0 - lat / LEAN_REACH, 0.0, 1.0))
    for a, f, vv in _cars_in(snap, acts, target_lanes):
        reach = (a.length + EGO_L) / 2 + LEAN_BESIDE
        d0 = float(np.dot(a.position - ego, f))  # > 0: ahead of the ego
        d1 = d0 + (vv - v) * t_l
        if min(d0, d1) < reach and max(d0, d1) > -reach:
            return False  # beside the ego now or before the lean is seen
        if d1 < 0 and not (leaning and a.accel_along < -cfg.forecast_brake_min):
            gap = -d1 - (a.length + EGO_L) / 2
            closing = max(vv - v, 0.0)
            limit = LEAN_BRAKE_HOLD if leaning else LEAN_BRAKE
            if closing ** 2 / (2 * max(gap - MERGE_GAP, 0.1)) > limit:
                return False
    return True


def oncoming_stop(cfg: ExpertConfig, v: float) -> float:
    """Distance [m] an oncoming car at v [m/s] covers before it stands, once the ego pulls into
    its lane: a reaction time, then comfortable braking (a driver brakes for a car coming at it
    in its lane; the world's traffic is IDM and does)."""
    return v * cfg.overtake_oncoming_reaction + v * v / (2 * cfg.overtake_oncoming_decel)


def gap_speed(cfg: ExpertConfig, snap: Snapshot, acts: Actors, lanes, v_nom):
    """A speed that brings the ego beside the nearest gap of the target lane that lane_safe
    would take at the traffic's speed (two car lengths, the leader gap, the follower's time
    gap and MERGE_GAP, centre to centre)."""
    cars = [(float(np.dot(a.position, np.array([np.cos(a.heading), np.sin(a.heading)]))), a)
            for a in acts.states if a.kind in VEHICLE_KINDS and a.lane in lanes]
    if not cars:
        return None
    f = np.array([np.cos(snap.ego.heading), np.sin(snap.ego.heading)])
    x_e = float(np.dot(snap.ego.position, f))
    cars.sort(key=lambda c: c[0])
    xs = [c[0] for c in cars]
    v_tr = float(np.mean([c[1].speed for c in cars]))
    best = None
    edges = [-1e3] + xs + [1e3]
    for k in range(len(edges) - 1):
        lo, hi = edges[k], edges[k + 1]
        need = (2 * EGO_L + cfg.lane_change_leader_gap + MERGE_GAP
                + v_tr * cfg.lane_change_follower_time_gap)
        if hi - lo < need:
            continue
        mid = min(max(x_e, lo + 0.6 * need), hi - 0.4 * need)
        if best is None or abs(mid - x_e) < abs(best - x_e):
            best = mid
    if best is None:
        return max(v_tr - 2.0, 0.0)
    # Never far below the traffic's speed: slower, each gap would pass the ego before the car
    # behind it could brake for the ego comfortably.
    return float(np.clip(v_tr + 0.3 * (best - x_e), max(v_tr - GAP_SPEED_BELOW, 0.0), v_nom))


class LateralPlanner:
    """The route's lane changes (bridges), own shifts (overtakes, yielding to an emergency
    vehicle) and the waiting points and speed targets they ask of the speed layer."""

    def __init__(self, cfg: ExpertConfig, plan: RoutePlan):
        self.cfg = cfg
        self.plan = plan
        self.bridges = route_bridges(cfg, plan)
        self.shifts: list[Shift] = []
        self.shift = np.zeros(plan.P)
        self.ev_yield = False
        self.pass_target: set | None = None  # actor indices of the obstacle being passed
        self.pass_blocked = False  # in a junction, with no lane of the route to pass it by
        self.gates: list[tuple[float, str]] = []  # (route s of a waiting point [m], cause)
        self.v_align: float | None = None
        self.lean: tuple[float, float] | None = None  # (route s [m], offset [m]) of a deferred pass
        self.shift_own = np.zeros(plan.P)  # the shift without the lean
        self.show_to = False  # an oncoming car would let the ego pass once it brakes for it

    def update(self, snap: Snapshot, acts: Actors, s_e, v, v_nom) -> np.ndarray:
        """Plan this tick's lateral moves; returns the shifted path (Shape: (P, 2))."""
        self.gates, self.v_align = [], None
        self._bridges(snap, acts, s_e, v, v_nom)
        self._overtake(snap, acts, s_e, v, v_nom)
        self._emergency(snap, acts, s_e, v, v_nom)
        self.shift = self._compute_shift()
        return self.plan.base + self.shift[:, None] * self.plan.right

    def changing_lane(self, s_e) -> bool:
        return any(b.state in ("native", "released") and b.s_a - 2 < s_e < b.s_b + 5
                   for b in self.bridges) or any(sh.s0 - 2 < s_e < sh.s0 + sh.r_in + 5
                                                 for sh in self.shifts)

    def _target_lanes_at(self, snap: Snapshot, p) -> set:
        """The lane at p and its feeders, for a lane change from the ego's lane."""
        return feeding_lanes(snap.road, snap.road.closest_lane(p), from_lane=snap.ego.lane)

    def _ramp(self, v) -> float:
        return max(self.cfg.lane_change_ramp_min, self.cfg.lane_change_ramp_time * v)

    def _bridges(self, snap, acts, s_e, v, v_nom) -> None:
        cfg, plan = self.cfg, self.plan
        for b in self.bridges:
            if b.state == "done":
                continue
            if b.state in ("native", "released") and s_e > max(b.s_b, b.s_go) + 30:
                b.state = "done"
                continue
            if b.state in ("native", "released"):
                continue
            if s_e < b.s_a - cfg.lane_change_check_dist:
                return  # later bridges wait for this one
            vm = max(v, 3.0)
            if b.state == "wait":
                t_m = max(b.s_b - s_e, 1.0) / vm
                p_m = plan.base[plan.index(b.s_b)]
                safe = lane_safe(cfg, snap, acts, b.lanes, p_m, t_m, vm)
                if safe:
                    if s_e > b.s_a - 3.0 and b.lean:
                        self._release(b, s_e, v)  # from the lean, not back to the old lane
                        return
                    if s_e > b.s_a - 3.0:
                        b.state = "native"
                        return
                elif s_e > b.s_a - 3.0:
                    b.state = "deferred"
                else:
                    # Not yet at the change: already fall in beside a gap, so that the lean
                    # (lean_safe) finds one before the ego has to slow for the deadline.
                    self.v_align = gap_speed(cfg, snap, acts, b.lanes, v_nom)
                if b.state == "wait" and b.s_early + 2.0 < s_e < b.s_a - 3.0:
                    # Early: where the target lane already runs beside the old one.
                    rp = self._ramp(v)
                    t_m, v_m = merge_time(cfg, rp + 2.0, v, v_nom)
                    q = plan.index(s_e + rp + 2)
                    p_m = plan.base[q] + b.D * plan.right[q]
                    if lane_safe(cfg, snap, acts, b.lanes, p_m, t_m, v_m):
                        self._release(b, s_e, v)
                        self.v_align = None
                    else:
                        self._lean(b, snap, acts, s_e, v)
                    return
                if b.state == "wait":
                    return
            if b.state == "deferred":
                rp = self._ramp(v)
                t_m = (rp + 2.0) / vm
                p_m = plan.base[plan.index(s_e + rp + 2)]
                if lane_safe(cfg, snap, acts, b.lanes, p_m, t_m, vm):
                    self._release(b, s_e, v)
                else:
                    self.gates.append((b.deadline, "lane_change_wait"))
                    self.v_align = gap_speed(cfg, snap, acts, b.lanes, v_nom)
                    self._lean(b, snap, acts, s_e, v)
            return

    def _release(self, b: Bridge, s_e, v) -> None:
        """Start the lane change now, from where the lean has taken the path."""
        b.lean0 = float(self._lean_offset(b, s_e + 1.0))
        b.state, b.s_go, b.ramp, b.lean = "released", s_e + 1.0, self._ramp(v), False

    def _lean(self, b: Bridge, snap, acts, s_e, v) -> None:
        """Lean towards the target lane while lean_safe lets the ego; the ramp starts at the ego."""
        ok = lean_safe(self.cfg, snap, acts, self.plan, b.lanes, s_e, v, b.lean)
        if ok and not b.lean:
            b.s_lean = s_e
        b.lean = ok

    def _lean_offset(self, b: Bridge, s):
        """The lean's offset [m] from the old lane at route s (scalar or array)."""
        if not b.lean:
            return 0.0 * np.asarray(s)
        nudge = np.sign(b.D) * min(self.cfg.lane_change_lean, abs(b.D))
        return nudge * ramp((np.asarray(s) - b.s_lean) / self.cfg.lane_change_ramp_min)

    def _emergency(self, snap, acts, s_e, v, v_nom) -> None:
        """An emergency vehicle behind in the own lane: move to a side lane (right first) when
        the gap test passes; until then lean towards that lane, which its traffic understands
        (a car within lane width / 2 + 1 m of its lane is a leader: the follower there drops
        back and opens the gap), and match the nearest gap's speed."""
        cfg = self.cfg
        if self.ev_yield:
            return
        ego = snap.ego
        f = np.array([np.cos(ego.heading), np.sin(ego.heading)])
        lean = next((sh for sh in self.shifts if sh.kind == "emergency_lean"
                     and not np.isfinite(sh.s1)), None)  # one ramping out is no lean
        for ev in snap.actors:
            if ev.kind != "emergency":
                continue
            d = ev.position - ego.position
            if not (-cfg.emergency_detect_range < np.dot(d, f) < 0
                    and abs(f[0] * d[1] - f[1] * d[0]) < 2.5):
                continue
            li = ego.lane
            if li is None:
                return
            n = len(snap.road.road_lanes(li[0], li[1]))
            here = snap.road.lane(li).local_coordinates(ego.position)[0]
            wait = None  # (side, its lanes) of the first side lane without a gap yet
            for side in (1, -1):
                j = li[2] + side
                if not 0 <= j < n:
                    continue
                if lean is not None and np.sign(lean.offset) != side:
                    continue  # leaning towards the other side already
                lanes = self._target_lanes_at(snap, snap.road.lane((li[0], li[1], j)).position(here, 0.0))
                rp = self._ramp(v)
                p_m = ego.position + f * (rp + 2) + side * LANE_SHIFT * np.array([-f[1], f[0]])
                if lane_safe(cfg, snap, acts, lanes, p_m, (rp + 2) / max(v, 3.0), v):
                    # The rest of the way from the lean, if any.
                    done = lean.offset if lean is not None else 0.0
                    self.shifts.append(Shift(s_e + 1.0, rp, np.inf, 0.0,
                                             side * LANE_SHIFT - done, "emergency"))
                    self.ev_yield = True
                    return
                if wait is None:
                    wait = (side, lanes)
            if wait is not None:
                # No gap on either side yet: lean towards the first (right first).
                self.v_align = gap_speed(cfg, snap, acts, wait[1], v_nom)
                if lean is None:
                    self.shifts.append(Shift(s_e + 1.0, cfg.lane_change_ramp_min, np.inf, 0.0,
                                             wait[0] * cfg.lane_change_nudge, "emergency_lean"))
            return
        if lean is not None:
            lean.s1, lean.r_out = s_e + 1.0, cfg.lane_change_ramp_min  # gone: back to the centre

    def _overtake(self, snap, acts, s_e, v, v_nom) -> None:
        """Obstacles in the own lane: plan and commit a pass (side lane or oncoming lane)."""
        cfg, plan = self.cfg, self.plan
        self.pass_target, self.pass_blocked = None, False
        if acts.n == 0:
            self.lean = None
            return
        for sh in self.shifts:
            if sh.kind == "overtake" and s_e < sh.s1 + sh.r_out:
                if abs(sh.offset) < LANE_SHIFT / 2:
                    self._extend_nudge(acts, sh, s_e)
                self._maybe_abort(snap, acts, sh, s_e, v, v_nom)
                return  # one pass at a time
        base = plan.base + self.shift_own[:, None] * plan.right
        cor = corners(acts.pos, acts.yaw, acts.len, acts.wid)
        sl, lat, _ = plan.project(cor, base, s_e, back=0.0, fwd=cfg.overtake_detect_range)
        band = EGO_W / 2 + cfg.idm_lateral_margin
        on = (lat.min(1) < band) & (lat.max(1) > -band)
        slow = acts.static | ((acts.v < cfg.overtake_slow_share * v_nom) &
                              np.array([k == "bicycle" for k in acts.kind]))
        s_min, s_max = sl.min(1), sl.max(1)
        ahead = (s_min > s_e) & (s_min < s_e + cfg.overtake_detect_range)
        cand = np.nonzero(on & slow & ahead)[0]
        if len(cand) == 0:
            self.lean = None
            return
        # Cluster: everything slow/static on or near the path within 15 m of each other.
        near = np.nonzero(slow & (lat.min(1) < band + 1.5) & (lat.max(1) > -band - 1.5) &
                          (s_max > s_e))[0]
        order = near[np.argsort(s_min[near])]
        first = s_min[cand].min()
        s_a, s_b = first, first
        members = []
        for i in order:
            if s_min[i] < s_a - 0.5:
                continue
            if s_min[i] <= s_b + 15.0:
                s_b = max(s_b, s_max[i])
                members.append(int(i))
        self.pass_target = set(members)
        lat_min = float(min(lat[i].min() for i in members))
        lat_max = float(max(lat[i].max() for i in members))
        moving = float(max(acts.v[i] for i in members))
        # A nudge within the own lane is enough when the intrusion is shallow.
        need_left = lat_min - EGO_W / 2 - cfg.overtake_nudge_margin  # shift to the left (< 0)
        need_right = lat_max + EGO_W / 2 + cfg.overtake_nudge_margin
        rp = max(cfg.lane_change_ramp_min, cfg.lane_change_ramp_time * max(v, 4.0))
        side_lane = snap.ego.lane is not None and snap.ego.lane[2] > 0
        if -cfg.overtake_nudge_max < need_left < 0 and (moving < 0.5 or (
                not side_lane and moving < cfg.overtake_nudge_moving_share * v_nom)):
            # Bicycles riding at the lane's edge of a road without a side lane in the ego's
            # direction are passed the same way, inside the own lane (as PDM-Lite does); the
            # nudge lasts while they ride on beside it (_extend_nudge).
            s_end = s_b + 2.0
            if moving > 0.5:
                v_pass = max(v_nom, moving + 3.0)
                s_end = s_a + (s_b - s_a + 10.0) * v_pass / max(v_pass - moving, 1.0) + 2.0
            self.shifts.append(Shift(s_a - cfg.overtake_margin_before - rp, rp, s_end, rp,
                                     need_left, "overtake"))
            return
        if 0 < need_right < cfg.overtake_nudge_max and moving < 0.5 and lat_min < -band + 0.6:
            self.shifts.append(Shift(s_a - cfg.overtake_margin_before - rp, rp, s_b + 2.0, rp,
                                     need_right, "overtake"))
            return
        # A full pass through the left lane.
        li = snap.ego.lane
        if li is None:
            return
        road = snap.road
        s0 = max(s_a - cfg.overtake_margin_before - rp, s_e + 1.0)
        if s0 - s_e > 25.0 and li[2] == 0:
            return  # decide closer
        pass_len = s_b - s_a
        if moving > 0.5:
            # Moving obstacles: the zone grows while the ego passes them.
            v_pass = max(v_nom, moving + 3.0)
            pass_len = (pass_len + 10.0) * v_pass / max(v_pass - moving, 1.0)
        s1 = s_a + pass_len + cfg.overtake_margin_after
        if li[2] > 0:
            # Side lane of a multi-lane road: MOBIL-like gap test, then stay there.
            here = road.lane(li).local_coordinates(snap.ego.position)[0]
            lanes = self._target_lanes_at(snap, road.lane((li[0], li[1], li[2] - 1)).position(here, 0.0))
            s0 = s_e + 1.0
            t_m, v_m = merge_time(cfg, rp + 1.0, v, v_nom)
            q = plan.index(s0 + rp)
            p_m = plan.base[q] - LANE_SHIFT * plan.right[q]
            if lane_safe(cfg, snap, acts, lanes, p_m, t_m, v_m):
                self.shifts.append(Shift(s0, rp, np.inf, 0.0, -LANE_SHIFT, "overtake"))
            else:
                self.v_align = gap_speed(cfg, snap, acts, lanes, v_nom)
                if s_a - s_e < cfg.idm_obstacle_s0 + EGO_L + 2 * cfg.lane_change_ramp_min \
                        and self.lean is None and lean_safe(cfg, snap, acts, plan, lanes, s_e, v):
                    # Lean towards the side lane (as a deferred lane change does): its traffic
                    # takes a car within lane width / 2 + 1 m of its lane for a leader and
                    # stops behind it, which opens the gap.
                    self.lean = (s_e + 1.0, -cfg.lane_change_nudge)
            return
        oncoming = [x for x in road.road_lanes(li[1], li[0]) if x in plan.route_lanes]
        if not oncoming:
            # No oncoming lane the route may use. On a junction's connector there never is one:
            # the ego waits behind the obstacle at the vehicle gap (at the pass's standstill gap
            # its centre stood 13.2 m from BlockedIntersection's blocker, which Bench2Drive
            # removes 10 s after the ego comes within 13 m of it: F0008 of a fresh suite).
            self.pass_blocked = road.lane(li).junction >= 0
            return
        zone_end = s1 + rp
        if self._oncoming_clear(snap, s_e, v, v_nom, zone_end):
            self.shifts.append(Shift(s0, rp, s1, rp, -LANE_SHIFT, "overtake"))
        elif self.show_to and s_a - s_e < cfg.idm_obstacle_s0 + EGO_L + 2 * cfg.lane_change_ramp_min:
            # An oncoming car that could still stop short of the zone but does not brake: lean
            # towards its lane (highway-env's traffic takes a car within lane width / 2 + 1 m of
            # its lane for a leader), so that it sees the ego and brakes.
            if self.lean is None:
                self.lean = (s_e + 1.0, -cfg.lane_change_nudge)
        else:
            self.lean = None

    def _extend_nudge(self, acts: Actors, sh: Shift, s_e) -> None:
        """A nudge past riding bicycles lasts until the ego's rear is past the last of them
        that still rides beside the own path."""
        cfg, plan = self.cfg, self.plan
        if acts.n == 0 or s_e < sh.s0:
            return
        cor = corners(acts.pos, acts.yaw, acts.len, acts.wid)
        sl, lat, _ = plan.project(cor, plan.base, s_e, back=EGO_L, fwd=cfg.overtake_detect_range)
        band = EGO_W / 2 + cfg.idm_lateral_margin
        riding = np.array([k == "bicycle" for k in acts.kind]) & (acts.v > 0.5)
        on = (lat.min(1) < band) & (lat.max(1) > -band) & riding
        # Those ahead up to the end of the ramp back (and a cluster's 15 m beyond it) too: the
        # ramp back would put them on the path.
        near = on & (sl.max(1) > s_e - EGO_L) & (sl.min(1) < sh.s1 + sh.r_out + 15.0)
        if near.any():
            sh.s1 = max(sh.s1, float(sl.max(1)[near].max()) + EGO_L / 2 + 2.0)

    def _maybe_abort(self, snap, acts, sh: Shift, s_e, v, v_nom) -> None:
        """A pass through the oncoming lane that an oncoming vehicle now blocks (one that came
        into view after the ego committed): back into the own lane where it is free beside the
        ego and over the ramp back, instead of meeting that vehicle head-on."""
        cfg, plan = self.cfg, self.plan
        if not np.isfinite(sh.s1) or sh.offset > 0 or not sh.s0 <= s_e < sh.s1:
            return
        if self._oncoming_clear(snap, s_e, v, v_nom, sh.s1 + sh.r_out, extra=0.0):
            return
        if acts.n:
            cor = corners(acts.pos, acts.yaw, acts.len, acts.wid)
            sl, lat, _ = plan.project(cor, plan.base, s_e, back=EGO_L, fwd=sh.r_out + 2 * EGO_L)
            band = EGO_W / 2 + cfg.idm_lateral_margin
            inside = (lat.min(1) < band) & (lat.max(1) > -band)
            # Slow obstacles may stay just behind the ego's rear: it returns ahead of them.
            span = (sl.max(1) > s_e - EGO_L / 2 - 1.0) & (sl.min(1) < s_e + sh.r_out + EGO_L)
            if np.any(inside & span):
                return  # the own lane is not free there yet
        own = snap.road.closest_lane(plan.base[plan.index(s_e)])
        t_m, v_m = merge_time(cfg, sh.r_out, v, v_nom)
        if not lane_safe(cfg, snap, acts, feeding_lanes(snap.road, own), plan.base[
                plan.index(s_e + sh.r_out)], t_m, v_m):
            return
        sh.s1 = s_e + 1.0

    def _oncoming_clear(self, snap, s_e, v, v_nom, zone_end, extra: float | None = None) -> bool:
        """The ego's time to cover the zone (plus zone_extra) against each oncoming vehicle's
        time to the zone's end, with a margin growing with its speed. Only vehicles there now
        count: one that enters the map at the oncoming lane's start after the ego committed is
        not foreseen. A vehicle that fails the time test but brakes already and can stop short of
        the zone (oncoming_stop) lets the ego go; one that could but does not brake yet sets
        show_to (the ego leans to be seen)."""
        cfg, plan = self.cfg, self.plan
        self.show_to, show = False, False
        v_go = max(v, 1.0)
        dist = zone_end - s_e + (cfg.overtake_zone_extra if extra is None else extra)
        t_acc = max(v_nom - v_go, 0.0) / cfg.idm_acc
        d_acc = v_go * t_acc + 0.5 * cfg.idm_acc * t_acc ** 2
        t_ego = (np.sqrt(v_go ** 2 + 2 * cfg.idm_acc * dist) - v_go) / cfg.idm_acc \
            if dist < d_acc else t_acc + (dist - d_acc) / v_nom
        p_end = plan.base[plan.index(zone_end)]
        f_end = plan.fwd[plan.index(zone_end)]
        for a in snap.actors:
            if a.kind not in VEHICLE_KINDS | {"bicycle"}:
                continue
            hv = np.array([np.cos(a.heading), np.sin(a.heading)])
            if np.dot(hv, f_end) > -0.5:
                continue  # not oncoming
            d_end = float(np.dot(a.position - p_end, f_end))  # > 0: beyond the zone end
            if d_end < -(zone_end - s_e + 5.0):
                continue  # already passed the ego
            if d_end < 0 and a.speed < 0.1:
                return False  # standing in the zone
            t_o = d_end / max(a.speed, 0.1)
            if t_o >= t_ego + cfg.overtake_time_margin + cfg.overtake_time_margin_per_mps * a.speed:
                continue  # it reaches the zone's end after the ego is back in its lane
            if d_end > oncoming_stop(cfg, a.speed) + cfg.overtake_oncoming_gap:
                if a.brake_lights:
                    continue  # it brakes already and can stop short of the zone
                show = True
                continue
            return False
        if show:
            self.show_to = True
            return False
        return True

    def _compute_shift(self) -> np.ndarray:
        s = self.plan.s
        sh = np.zeros(self.plan.P)
        blocked = False  # an earlier change has not begun: later ones keep to the old lane too
        for b in self.bridges:
            if blocked and b.state == "wait":
                sh -= b.D * np.clip((s - b.s_a) / max(b.s_b - b.s_a, 1.0), 0, 1)
            blocked = blocked or b.state in ("wait", "deferred")
            if b.state in ("wait", "deferred", "released") and (b.state != "wait" or b.lean):
                # Offset from the old lane: the path's own (lin) against the planned one.
                lin = b.D * np.clip((s - b.s_a) / max(b.s_b - b.s_a, 1.0), 0, 1)
                if b.state == "released":
                    off = b.lean0 + (b.D - b.lean0) * ramp((s - b.s_go) / b.ramp)
                else:
                    # Waiting: lean towards the target lane (an indicator highway-env's traffic
                    # understands: a car within lane width / 2 + 1 m of its lane is a leader),
                    # where lean_safe lets it.
                    off = self._lean_offset(b, s)
                sh += off - lin
        for x in self.shifts:
            up = ramp((s - x.s0) / max(x.r_in, 1e-3))
            down = 1.0 if not np.isfinite(x.s1) else 1.0 - ramp((s - x.s1) / max(x.r_out, 1e-3))
            sh += x.offset * up * down
        self.shift_own = sh.copy()
        if self.lean is not None:
            # The lean (leftwards) holds until a pass shifts the path further that way.
            sh = np.minimum(sh, self.lean[1] * ramp((s - self.lean[0]) / self.cfg.lane_change_ramp_min))
        return sh
