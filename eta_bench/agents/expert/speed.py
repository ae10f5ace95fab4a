"""Longitudinal speed: the nominal speed, curve caps, and the minimum of IDM accelerations to
leaders, lights, stop signs and waiting points."""
from __future__ import annotations

import numpy as np

from eta_bench.agents.expert.config import EGO_L, EGO_W, VEHICLE_KINDS, WALKER_KINDS, ExpertConfig
from eta_bench.agents.expert.forecast import Actors, corners, follow_lane, on_lane, stop_speed
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.sim.snapshot import Snapshot

STOP_STANDING = 0.1  # [m/s] below this the ego counts as standing at a stop sign
STOP_HOLD = 1.3  # [s] standing this long at the line serves a stop sign (Bench2Drive: 1.25 s)
REAR_MARGIN = 0.3  # [m] an ego stopping for a light its front has passed keeps its rear this short of the line
REAR_DECEL = 4.5  # [m/s2] hardest braking to keep the rear short of a red light's line
CROSS_MARGIN = 0.5  # [s] a crossing walker off the path this long before the ego arrives does not lead
LEAD_LOOK = 1.0  # [s] a leader turning on a junction's connector: its speed along the path over this


def idm(cfg: ExpertConfig, v: float, v0: float, gap: float, v_lead: float, s0: float,
        T: float) -> float:
    """IDM acceleration [m/s2] behind a leader `gap` metres ahead (bumper to bumper)."""
    a, b = cfg.idm_acc, cfg.idm_decel
    s_star = s0 + max(0.0, v * T + v * (v - v_lead) / (2 * np.sqrt(a * b)))
    free = 1 - (v / max(v0, 0.1)) ** cfg.idm_delta if v0 > 0.1 else -1.0
    return a * (free - (s_star / max(gap, 0.1)) ** 2)


def curve_speed(cfg: ExpertConfig, plan: RoutePlan, in_junction: np.ndarray, s_e: float,
                v_nom: float) -> float:
    """The speed [m/s] allowed now by the curves and junctions ahead, braking at decel_plan."""
    ahead = (plan.s >= s_e) & (plan.s <= s_e + 60.0)
    v_cap = np.sqrt(cfg.speed_lat_acc / np.maximum(plan.curv, 1e-4))
    v_cap = np.minimum(v_cap, cfg.speed_yaw_rate / np.maximum(plan.curv, 1e-4))
    v_cap = np.where(in_junction, np.minimum(v_cap, cfg.speed_junction_speed), v_cap)
    ds = np.maximum(plan.s[ahead] - s_e, 0.0)
    return float(np.min(np.sqrt(v_cap[ahead] ** 2 + 2 * cfg.speed_decel_plan * ds), initial=v_nom))


def hazard_cap(cfg: ExpertConfig, hazards: list, s_e: float) -> tuple[float, str] | None:
    """The speed [m/s] from which the ego can still stop short of the nearest point where an
    actor beside the path may enter it (forecast.kerb_hazards), and the cause."""
    front = s_e + EGO_L / 2
    best = None
    for s_c, half, kind, aid in hazards:
        room = s_c - half - front - cfg.walker_margin
        if room < -half - EGO_L:
            continue
        floor = cfg.walker_min_speed if kind in ("pedestrian", "bicycle") else cfg.cut_in_min_speed
        decel = cfg.walker_decel if kind in ("pedestrian", "bicycle") else cfg.cut_in_decel
        v = max(stop_speed(room, decel, cfg.walker_reaction), floor)
        if best is None or v < best[0]:
            best = (v, f"{'kerb' if kind in ('pedestrian', 'bicycle') else 'cut_in'}:{kind}:{aid}")
    return best


def time_to_leave(lat: np.ndarray, v_lat: float, band: float, min_speed: float) -> float:
    """Time [s] an actor whose box corners lie lat [m] right of the path (4,) takes to leave the
    band of +-band [m] around it, moving across at v_lat [m/s] (> 0: to the right); inf where it
    moves across at min_speed or slower."""
    if abs(v_lat) <= min_speed:
        return np.inf
    room = band - lat.min() if v_lat > 0 else lat.max() + band
    return float(room / abs(v_lat))


def leaders(cfg: ExpertConfig, plan: RoutePlan, acts: Actors, path, s_e, v: float = 0.0,
            snap: Snapshot | None = None) -> list:
    """(bumper gap [m], speed along the path [m/s], actor index, static) of actors on the
    planned path ahead (within half a lane of it). A walker crossing the path that, at its
    speed, has left it CROSS_MARGIN before the ego's front gets there at the ego's speed does
    not lead: it is the forecasts' business. With the snapshot's map, a car driving along a
    junction's connector moves along the path as fast as its forecast along its lane
    (forecast.follow_lane) moves on it over LEAD_LOOK, if faster than its velocity's share
    along the path now: a car turning into the ego's exit ahead of it pulls away along it,
    though it still heads across the path."""
    if acts.n == 0:
        return []
    cor = corners(acts.pos, acts.yaw, acts.len, acts.wid)
    sl, lat, _ = plan.project(cor, path, s_e, back=2.0, fwd=cfg.idm_leader_range)
    band = EGO_W / 2 + cfg.idm_lateral_margin
    on = (lat.min(1) < band) & (lat.max(1) > -band)
    s_min = sl.min(1)
    ahead = (s_min > s_e + EGO_L / 2 - 1.0) & (s_min < s_e + cfg.idm_leader_range)
    out = []
    for i in np.nonzero(on & ahead)[0]:
        k = plan.index(s_min[i])
        vel = acts.v[i] * np.array([np.cos(acts.yaw[i]), np.sin(acts.yaw[i])])
        gap = float(s_min[i] - (s_e + EGO_L / 2))
        if acts.kind[i] in WALKER_KINDS and v > 0.1:
            v_lat = float(np.dot(vel, plan.right[k]))
            if time_to_leave(lat[i], v_lat, band, 0.5) + CROSS_MARGIN < gap / v:
                continue
        v_along = float(np.dot(vel, plan.fwd[k]))
        a = acts.states[i]
        if snap is not None and a.kind in VEHICLE_KINDS and a.speed >= 0.05 and \
                a.lane is not None and snap.road.lane(a.lane).junction >= 0 and \
                on_lane(snap.road, a) is not None:
            p, _ = follow_lane(snap, a, np.array([0.0, LEAD_LOOK]))
            s_p, l_p, _ = plan.project(p, path, s_e, back=2.0, fwd=cfg.idm_leader_range)
            if abs(l_p[1]) < band + acts.wid[i] / 2:
                v_along = max(v_along, float(s_p[1] - s_p[0]) / LEAD_LOOK)
        out.append((gap, v_along, int(i), bool(acts.static[i])))
    return out


class SignMemory:
    """What the ego remembers of lights and stop signs: stop signs served, the standing timer,
    and per light whether it decided to go on a yellow."""

    def __init__(self):
        self.stop_done: dict[int, float] = {}  # stop sign index -> route s of its line
        self.stop_timer = 0.0  # [s]
        self.yellow_go: dict[int, bool] = {}

    def pending_before(self, plan: RoutePlan, s: float) -> bool:
        """A stop sign before route s [m] not yet served."""
        return any(i not in self.stop_done for i, s_l in plan.signs if s_l <= s + 1.0)

    def light_limits(self, cfg, plan: RoutePlan, snap: Snapshot, front, v, v0, dt) -> list:
        """(IDM acceleration, cause) to each red or yellow light's stop line ahead. On yellow
        the ego goes on where it cannot stop comfortably (more than 3 m/s2). A light is passed
        when the ego's rear has crossed its line (Bench2Drive's red-light test): an ego whose
        front is past the line, as when it waits in the junction on green, stops on red with
        its rear short of the line where it can at yield_rear_decel, and goes on where not."""
        states = {tl.light_id: tl.state for tl in snap.lights}
        out = []
        for lid, s_line in plan.lights:
            st = states[lid]
            gap = s_line - front
            rear_gap = gap + EGO_L - REAR_MARGIN  # [m] front's room before the rear reaches it
            if st == "green" or rear_gap < 0.0:
                self.yellow_go.pop(lid, None)
                continue
            if st == "yellow":
                if lid not in self.yellow_go:
                    self.yellow_go[lid] = v * v / (2 * max(gap, 0.1)) > 3.0 or gap < 0.5
                if self.yellow_go[lid]:
                    continue
            if gap >= -0.5:
                out.append((idm(cfg, v, v0, gap, 0.0, cfg.idm_s0_light, cfg.idm_t_line),
                            f"light:{st}"))
            elif v * v <= 2 * REAR_DECEL * rear_gap:
                # Front past the line, rear not: brake to stand with the rear short of it.
                out.append((-v * v / (2 * max(rear_gap, 0.05)) - 0.5, f"light:{st}"))
        return out

    def sign_limits(self, cfg, plan: RoutePlan, front, v, v0, dt) -> list:
        """(IDM acceleration, cause) to each stop sign's line not yet served; a sign is served
        after STOP_HOLD standing within reach of its line."""
        out = []
        for i, s_line in plan.signs:
            if i in self.stop_done:
                continue
            gap = s_line - front
            if gap < -1.0:
                continue
            if -1.0 <= gap <= 6.0 and v < STOP_STANDING:
                self.stop_timer += dt
                if self.stop_timer >= STOP_HOLD:
                    self.stop_done[i] = s_line
                    self.stop_timer = 0.0
                    continue
            out.append((idm(cfg, v, v0, gap, 0.0, cfg.idm_s0_stop, cfg.idm_t_line), "stop_sign"))
        return out
