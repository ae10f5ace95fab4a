"""The PDM-Lite-like privileged expert: route path, scenario layer, hazard layer, control."""
from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass

import numpy as np

from eta_bench.agents import control
from eta_bench.agents.base import Agent, register_agent
from highway_env.road.lane import CircularLane

from eta_bench.sim import actors as ac
from eta_bench.sim import roads
from eta_bench.sim.env import Observation, to_ego_frame
from eta_bench.sim.world import Command

CONFIG_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "expert", "expert.toml")
EGO_L, EGO_W = 5.0, 2.0  # [m] highway-env's car
HW = dict(a=3.0, b=5.0, s0=10.0, T=1.5)  # highway-env traffic IDM (centre-to-centre s0)
STATIC_KINDS = {"cone", "parked", "accident", "debris", "door"}


@dataclass(frozen=True)
class ExpertConfig:
    """All tunables of the expert (units in expert/expert.toml); sections flattened as
    <section>_<name>."""

    speed_limit_share: float = 1.0
    speed_lat_acc: float = 2.5
    speed_yaw_rate: float = 0.6
    speed_junction_speed: float = 8.0
    speed_decel_plan: float = 1.5
    speed_min_radius: float = 6.0
    idm_acc: float = 2.0
    idm_decel: float = 2.5
    idm_delta: float = 4.0
    idm_s0_vehicle: float = 4.0
    idm_t_vehicle: float = 1.0
    idm_s0_light: float = 1.0
    idm_s0_stop: float = 1.5
    idm_s0_gate: float = 0.5
    idm_t_line: float = 0.1
    idm_leader_range: float = 80.0
    idm_lateral_margin: float = 0.4
    idm_obstacle_s0: float = 9.0
    control_acc_max: float = 2.0
    control_decel_max: float = 5.0
    control_jerk: float = 3.5
    control_jerk_emergency: float = 12.0
    control_steer_rate: float = 1.5
    control_lookahead_extra: float = 1.0
    forecast_horizon: float = 2.5
    forecast_horizon_lc: float = 1.1
    forecast_dt: float = 0.25
    forecast_ego_length_scale: float = 1.3
    forecast_ego_width_scale: float = 1.2
    forecast_actor_length_scale: float = 1.2
    forecast_ped_min_size: float = 3.0
    forecast_ped_min_speed: float = 0.5
    forecast_plan_min_speed: float = 2.0
    forecast_actor_range: float = 60.0
    junction_check_dist: float = 35.0
    junction_horizon: float = 8.0
    junction_pet_before: float = 1.0
    junction_pet_after: float = 2.5
    junction_go_acc: float = 1.5
    junction_radius: float = 1.4
    junction_actor_range: float = 90.0
    junction_conflict_margin: float = 0.6
    junction_wait_back: float = 0.5
    lane_change_follower_brake: float = 2.0
    lane_change_follower_time_gap: float = 0.8
    lane_change_leader_gap: float = 4.0
    lane_change_ramp_min: float = 8.0
    lane_change_ramp_time: float = 1.2
    lane_change_check_dist: float = 40.0
    lane_change_nudge: float = 1.0
    overtake_detect_range: float = 45.0
    overtake_slow_share: float = 0.5
    overtake_margin_before: float = 3.0
    overtake_margin_after: float = 6.0
    overtake_zone_extra: float = 10.0
    overtake_time_margin: float = 0.2
    overtake_time_margin_per_mps: float = 0.1
    overtake_nudge_max: float = 1.3
    overtake_nudge_margin: float = 0.5
    emergency_detect_range: float = 100.0
    walker_margin: float = 1.0
    walker_decel: float = 4.0
    walker_reaction: float = 0.3
    walker_min_speed: float = 1.5

    @staticmethod
    def load(path: str = CONFIG_PATH) -> "ExpertConfig":
        with open(path, "rb") as f:
            raw = tomllib.load(f)
        flat = {f"{sec}_{k}": float(v) for sec, d in raw.items() for k, v in d.items()}
        known = {f.name for f in dataclasses.fields(ExpertConfig)}
        unknown = sorted(set(flat) - known)
        if unknown:
            raise ValueError(f"{path}: unknown expert tunables {unknown}")
        return ExpertConfig(**flat)


def _ramp(u: np.ndarray) -> np.ndarray:
    """Cosine ramp 0 -> 1 over u in [0, 1]."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(u, 0.0, 1.0))


def _idm(cfg: ExpertConfig, v: float, v0: float, gap: float, v_lead: float, s0: float,
         T: float) -> float:
    """IDM acceleration [m/s2] behind a leader `gap` metres ahead (bumper to bumper)."""
    a, b = cfg.idm_acc, cfg.idm_decel
    s_star = s0 + max(0.0, v * T + v * (v - v_lead) / (2 * np.sqrt(a * b)))
    free = 1 - (v / max(v0, 0.1)) ** cfg.idm_delta if v0 > 0.1 else -1.0
    return a * (free - (s_star / max(gap, 0.1)) ** 2)


def feeding_lanes(net, lane: tuple, from_lane: tuple | None = None) -> set:
    """A lane and the lanes that feed it: the ones that end where it starts. The oncoming lane
    (b -> a of lane a -> b) ends there too but feeds nothing into it; it counts only where the
    ego leaves it (from_lane), back from an overtake on a two-way road. Out of a parking strip,
    a queue in the oncoming lane would otherwise hold the ego for good."""
    a, b, i = lane
    from_oncoming = from_lane is not None and tuple(from_lane[:2]) == (b, a)
    return {tuple(lane)} | {(x, a, i) for x in net.graph if a in net.graph[x]
                            and len(net.graph[x][a]) > i and (x != b or from_oncoming)}


@dataclass
class _Bridge:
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


@dataclass
class _Shift:
    """An own lateral move: offset [m] (positive right) from s0 (ramp in over r_in) to s1
    (ramp out over r_out; s1 = inf keeps it)."""

    s0: float
    r_in: float
    s1: float
    r_out: float
    offset: float
    kind: str = "overtake"


@register_agent("expert")
class ExpertAgent(Agent):
    """Privileged rule-based planner in the manner of PDM-Lite (see shared/spec/expert.md)."""

    name = "expert"
    sensors = ()
    privileged = True

    def __init__(self, config: ExpertConfig | None = None):
        self.cfg = config or ExpertConfig.load()
        self.predicted_path = np.zeros((20, 2))
        self._world = None
        self._times = []

    # --- setup ----------------------------------------------------------------------------

    def reset(self, route=None) -> None:
        self._world = None
        self.predicted_path = np.zeros((20, 2))
        self._record = {}

    def _setup(self, w) -> None:
        self._world = w
        r = w.route
        self.base = self._feasible(r.points, r.s)
        self.s = r.s
        d = np.gradient(self.base, axis=0)
        self.fwd = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        self.right = np.stack([-self.fwd[:, 1], self.fwd[:, 0]], 1)
        self.P = len(self.s)
        self.shift = np.zeros(self.P)
        self.shifts: list[_Shift] = []
        self.acc_cmd = 0.0
        self.steer_cmd = 0.0
        self.stop_done: dict[int, float] = {}  # stop sign index -> route s of its line
        self.stop_timer = 0.0
        self.yellow_go: dict[int, bool] = {}
        self.brake_hold = 0.0
        self.ev_yield = False
        self.overtake_state = None
        heading = np.unwrap(np.arctan2(self.fwd[:, 1], self.fwd[:, 0]))
        self.kappa = np.convolve(np.gradient(heading, self.s), np.ones(3) / 3, mode="same")
        k = np.abs(np.gradient(heading, self.s))
        self.curv = np.convolve(k, np.ones(5) / 5, mode="same")  # Shape: (P,)
        # Stop lines along the route.
        self.lights = []
        for tl in w.lights:
            for lane_idx, s_line in tl.lanes:
                s = self._route_s_of(w.layout.lane(lane_idx).position(s_line, 0.0))
                if s is not None:
                    self.lights.append((tl, s))
        self.signs = []
        for i, ss in enumerate(w.stop_signs):
            s = self._route_s_of(w.layout.lane(ss.lane).position(ss.s, 0.0))
            if s is not None:
                self.signs.append((i, s))
        # Junction boxes along the route: (s_in, s_out, junction, signalised).
        self.junctions = []
        route_lanes = {leg.lane for leg in r.legs}
        for jn in w.layout.junctions:
            inside = np.all(np.abs(self.base - jn.center) <= jn.radius, axis=1)
            if inside.any():
                idx = np.nonzero(inside)[0]
                s_in, s_out = float(self.s[idx[0]]), float(self.s[idx[-1]])
                sig = any(s_in - 5.0 <= s <= s_in + 1.0 for _, s in self.lights)
                s_conf = self._conflict_s(w, jn, route_lanes, s_in, s_out)
                self.junctions.append([s_in, s_out, jn, sig, "wait", s_conf])
        self.in_junction = np.zeros(self.P, bool)
        for s_in, s_out, *_ in self.junctions:
            self.in_junction |= (self.s >= s_in) & (self.s <= s_out)
        # Walkers that start when the ego reaches a point: (walker, trigger progress, route s
        # where their path meets the ego's, half extent along the route there).
        self.trig_walkers = []
        for wk in w.walkers:
            if wk.trigger is None:
                continue
            seg = np.linspace(0.0, wk.cum[-1], max(2, int(wk.cum[-1] / 0.25) + 1))
            wp = np.stack([np.interp(seg, wk.cum, wk.path[:, 0]),
                           np.interp(seg, wk.cum, wk.path[:, 1])], 1)
            d = np.linalg.norm(self.base[:, None, :] - wp[None, :, :], axis=2)
            near = d.min(1) < EGO_W / 2 + wk.LENGTH / 2 + 0.5
            near &= self.s > wk.trigger
            if near.any():
                self.trig_walkers.append((wk, float(wk.trigger), float(self.s[np.argmax(near)]),
                                          0.5 * max(wk.LENGTH, wk.WIDTH)))
        # Route lane changes.
        self.bridges: list[_Bridge] = []
        net = w.layout.network
        legs = r.legs
        for k in range(1, len(legs)):
            if legs[k].command not in (Command.CHANGELANELEFT, Command.CHANGELANERIGHT):
                continue
            pa = w.layout.lane(legs[k - 1].lane).position(legs[k - 1].s1, 0.0)
            pb = w.layout.lane(legs[k].lane).position(legs[k].s0, 0.0)
            sa, sb = self._route_s_of(pa, 3.0), self._route_s_of(pb, 3.0)
            if sa is None or sb is None or sb <= sa:
                continue
            # Lateral size of the move, across the old lane (the path's own tangent at the kink
            # already leans into the bridge).
            h_old = w.layout.lane(legs[k - 1].lane).heading_at(legs[k - 1].s1)
            D = float(np.dot(pb - pa, [-np.sin(h_old), np.cos(h_old)]))
            lanes = feeding_lanes(net, legs[k].lane, from_lane=legs[k - 1].lane)
            old = w.layout.lane(legs[k - 1].lane)
            old_end = self._route_s_of(old.position(old.length, 0.0), 1e9)
            dead = min(sb + 40.0, old_end - 8.0 if old_end is not None else 1e9,
                       self.s[-1] - 5.0)
            br = _Bridge(sa, sb, D, lanes, max(dead, sb))
            # How far back the move may start: the stretch before s_a where the point D aside
            # of the old lane lies on the target road.
            br.s_early = sa
            for q in range(int(sa) - 1, max(int(sa) - 80, 0), -1):
                p_t = self.base[q] + D * self.right[q]
                li = net.get_closest_lane_index(p_t)
                if li[:2] not in {x[:2] for x in lanes} or li[2] != legs[k].lane[2]:
                    break
                if abs(net.get_lane(li).local_coordinates(p_t)[1]) > 0.5:
                    break
                br.s_early = float(q)
            self.bridges.append(br)

    def _conflict_s(self, w, jn, route_lanes, s_in, s_out) -> float:
        """Route s [m] where the ego's centre first comes within reach of another arm's lane
        through the junction: highway-env traffic takes any car within lane width / 2 + 1 m of
        its lane (or of the next one) for its leader, so an ego waiting there stops the very
        traffic it waits for. The ego waits before it."""
        own_arms = {k for k, li in jn.approaches.items() if li in route_lanes}
        lanes = [li for (k, m), li in jn.connectors.items() if k not in own_arms
                 and li not in route_lanes]
        lanes += [li for k, li in jn.approaches.items() if k not in own_arms]
        pts = []
        for li in lanes:
            ln = w.layout.lane(li)
            ext = 0.0 if isinstance(ln, CircularLane) else 5.0
            for q in np.arange(-ext, ln.length + ext + 1e-9, 0.5):
                pts.append(ln.position(q, 0.0))
        if not pts:
            return s_out
        pts = np.array(pts)
        reach = 0.5 * roads.LANE_WIDTH + 1.0 + self.cfg.junction_conflict_margin
        sel = np.nonzero((self.s >= s_in - 10.0) & (self.s <= s_out))[0]
        d = np.min(np.linalg.norm(self.base[sel][:, None, :] - pts[None, :, :], axis=2), axis=1)
        hit = np.nonzero(d < reach)[0]
        return float(self.s[sel[hit[0]]]) if len(hit) else s_out

    def _feasible(self, pts: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The route points smoothed where their curvature exceeds what the car can steer
        (highway-env's bicycle at the steering limit: radius L/2 / sin(atan(tan(max)/2)) with
        L = 5 m, about 5.6 m; junction right turns are 5.25 m arcs), so that the planned path is
        the path driven."""
        k_max = 1.0 / self.cfg.speed_min_radius
        p = pts.copy()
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

    def _route_s_of(self, p, tol: float = 1.0):
        d = np.linalg.norm(self.base - np.asarray(p), axis=1)
        i = int(np.argmin(d))
        return float(self.s[i]) if d[i] <= tol else None

    # --- the tick -------------------------------------------------------------------------

    def act(self, obs: Observation) -> np.ndarray:
        w = obs.world
        if w is None:
            raise RuntimeError("the expert is privileged: it needs obs.world")
        if self._world is not w:
            self._setup(w)
        cfg = self.cfg
        ego = w.ego
        v = float(ego.speed)
        pos = np.asarray(ego.position, dtype=float)
        yaw = float(ego.heading)
        # Ego on the route (unshifted) near the progress.
        i0 = int(np.clip(obs.progress, 0, self.P - 1))
        lo, hi = max(0, i0 - 5), min(self.P, i0 + 30)
        d = self.base[lo:hi] - pos
        j = lo + int(np.argmin(np.einsum("ij,ij->i", d, d)))
        s_e = float(self.s[j] + np.dot(pos - self.base[j], self.fwd[j]))
        self.s_e = s_e
        lane_v = ego.lane.speed_limit if ego.lane is not None else 11.0
        v_nom = cfg.speed_limit_share * (lane_v or 11.0)
        acts = self._actors(w, pos)
        cause = "cruise"

        # Scenario layer: lateral plan.
        self._update_bridges(w, acts, s_e, v, v_nom)
        self._update_overtake(w, acts, s_e, v, v_nom)
        self._update_emergency(w, acts, s_e, v, v_nom)
        self._compute_shift(s_e, v, acts)
        path = self.base + self.shift[:, None] * self.right

        # Hazard layer: the minimum of IDM accelerations and stop points.
        ahead = (self.s >= s_e) & (self.s <= s_e + 60.0)
        v_cap = np.sqrt(cfg.speed_lat_acc / np.maximum(self.curv, 1e-4))
        v_cap = np.minimum(v_cap, cfg.speed_yaw_rate / np.maximum(self.curv, 1e-4))
        v_cap = np.where(self.in_junction, np.minimum(v_cap, cfg.speed_junction_speed), v_cap)
        ds = np.maximum(self.s[ahead] - s_e, 0.0)
        v_allow = float(np.min(np.sqrt(v_cap[ahead] ** 2 + 2 * cfg.speed_decel_plan * ds),
                               initial=v_nom))
        v0 = min(v_nom, v_allow)
        if v_allow < v_nom - 0.1:
            cause = "curve/junction"
        # A walker that starts once the ego reaches its trigger: there the ego must still be
        # able to stop short of the walker's path (privileged: the script is known).
        prog = float(getattr(w, "ego_progress", s_e))
        for wk, s_trig, s_c, half in self.trig_walkers:
            if wk.active or wk.done or prog > s_trig or s_e > s_c:
                continue
            room = s_c - half - (s_trig + EGO_L / 2) - cfg.walker_margin
            b, tr = cfg.walker_decel, cfg.walker_reaction
            v_t = max(-b * tr + np.sqrt((b * tr) ** 2 + 2 * b * max(room, 0.0)), cfg.walker_min_speed)
            v_w = float(np.sqrt(v_t ** 2 + 2 * cfg.speed_decel_plan * max(s_trig - prog, 0.0)))
            if v_w < v0:
                v0, cause = v_w, f"walker_trigger:{wk.kind}:{wk.actor_id}"
        acc = _idm(cfg, v, v0, 1e6, 0.0, 0.0, 0.0)
        hazards = {}
        front = s_e + EGO_L / 2

        def limit(a, why):
            nonlocal acc, cause
            if a < acc:
                acc, cause = a, why

        # Leaders on the planned path.
        lead = self._leaders(acts, path, s_e)
        for gap, vl, act_i, static in lead:
            s0 = cfg.idm_s0_vehicle
            if static and self._pass_target is not None and act_i in self._pass_target:
                s0 = cfg.idm_obstacle_s0
            limit(_idm(cfg, v, v0, gap, vl, s0, cfg.idm_t_vehicle),
                  f"leader:{acts['kind'][act_i]}:{acts['id'][act_i]}")
        hazards["leader"] = bool(lead)
        # Lights.
        for tl, s_line in self.lights:
            st = tl.state(w.time)
            gap = s_line - front
            if st == "green" or gap < -1.0:
                self.yellow_go.pop(tl.light_id, None)
                continue
            if st == "yellow":
                if tl.light_id not in self.yellow_go:
                    self.yellow_go[tl.light_id] = v * v / (2 * max(gap, 0.1)) > 3.0 or gap < 0.5
                if self.yellow_go[tl.light_id]:
                    continue
            if gap < -0.5:
                continue
            limit(_idm(cfg, v, v0, gap, 0.0, cfg.idm_s0_light, cfg.idm_t_line), f"light:{st}")
            hazards["red_light"] = True
        # Stop signs.
        for i, s_line in self.signs:
            if i in self.stop_done:
                continue
            gap = s_line - front
            if gap < -1.0:
                continue
            if -1.0 <= gap <= 6.0 and v < 0.1:
                self.stop_timer += 0.05
                if self.stop_timer >= 1.3:
                    self.stop_done[i] = s_line
                    self.stop_timer = 0.0
                    continue
            limit(_idm(cfg, v, v0, gap, 0.0, cfg.idm_s0_stop, cfg.idm_t_line), "stop_sign")
            hazards["stop_sign"] = True
        # Junction gates.
        for jrec in self.junctions:
            s_in, s_out, jn, sig, state, s_conf = jrec
            if s_e > s_out or state == "go":
                continue
            # Wait with the centre short of the first conflict: at the line, or (on green at a
            # light) in the box, rear past the line, short of the oncoming lanes.
            stop_s = s_conf - cfg.junction_wait_back + EGO_L / 2
            stop_s = min(stop_s, s_in + EGO_L + 0.5) if sig else min(stop_s, s_in - 0.5)
            if front > stop_s + 1.0 and state != "wait":
                continue
            if front < s_in - cfg.junction_check_dist:
                continue
            if any(i not in self.stop_done for i, s_l in self.signs if s_l <= s_in + 1.0):
                continue
            if sig and not self._green_for_ego(w, s_in):
                continue  # lights handle it
            clear = self._junction_clear(w, acts, path, s_e, v, v0, s_out)
            if clear and v > 1.0 and front > s_in - 2.0:
                jrec[4] = "go"
            if not clear:
                if front > stop_s + 0.5:
                    continue  # already past the waiting point: the box forecast guards
                limit(_idm(cfg, v, v0, stop_s - front, 0.0, cfg.idm_s0_gate, cfg.idm_t_line),
                      "junction_yield")
                hazards["junction_yield"] = True
        # Lane-change gates (route bridges) and overtake waiting points.
        for g_s, why in self._gates:
            limit(_idm(cfg, v, v0, g_s - front, 0.0, cfg.idm_s0_gate, cfg.idm_t_line), why)
            hazards["lane_change_wait"] = True
        if self._v_align is not None:
            a_al = float(np.clip(0.8 * (self._v_align - v), -2.0, 1.5))
            limit(a_al, "gap_align")
        # Box forecast.
        t_hit, who = self._forecast(acts, path, s_e, v, v0)
        if t_hit is not None:
            d_hit = max(v, cfg.forecast_plan_min_speed) * t_hit
            need = -v * v / (2 * max(d_hit - 3.0, 0.5)) - 0.5
            limit(max(min(need, -1.5), -cfg.control_decel_max), f"forecast:{who}")
            hazards["collision_forecast"] = True
            self.brake_hold = 0.5
        elif self.brake_hold > 0:
            self.brake_hold -= 0.05
            limit(min(acc, 0.0), "forecast_hold")

        # Control.
        acc_t = float(np.clip(acc, -cfg.control_decel_max, cfg.control_acc_max))
        if v < 0.05 and acc_t < 0:
            acc_t = max(acc_t, -1.0)
        jerk = cfg.control_jerk
        if acc_t < self.acc_cmd and acc_t < -2.5:
            jerk = cfg.control_jerk_emergency
        step = jerk * 0.05
        self.acc_cmd = float(np.clip(acc_t, self.acc_cmd - step, self.acc_cmd + step))
        if v < 0.05 and self.acc_cmd < 0 and acc_t >= 0:
            self.acc_cmd = 0.0
        # Lateral: pure pursuit on the planned path.
        ld = control.lookahead(v) + cfg.control_lookahead_extra
        tgt = control.point_ahead(path, self.s, s_e, ld)
        # Pure pursuit cuts a curve of radius R by about R - sqrt(R^2 - ld^2): aim at the circle
        # of radius sqrt(R^2 + ld^2) instead, so that the car drives the planned path.
        kt = float(np.interp(s_e + ld, self.s, self.kappa))
        if abs(kt) > 1e-3:
            R = 1.0 / abs(kt)
            it = int(np.clip(s_e + ld, 0, self.P - 1))
            tgt = tgt - np.sign(kt) * self.right[it] * (np.sqrt(R * R + ld * ld) - R)
        tgt_e = to_ego_frame(obs.pose, tgt)
        steer = control.pursuit_steer(tgt_e)
        st_step = cfg.control_steer_rate * 0.05
        self.steer_cmd = float(np.clip(steer, self.steer_cmd - st_step, self.steer_cmd + st_step))
        # What it records.
        ps = s_e + 2.5 + np.arange(20.0)
        pp = np.stack([np.interp(ps, self.s, path[:, 0]), np.interp(ps, self.s, path[:, 1])], 1)
        self.predicted_path = to_ego_frame(obs.pose, pp)
        self._record = {
            "tick": obs.tick, "pose": obs.pose.tolist(), "speed": v, "acceleration": self.acc_cmd,
            "steering": self.steer_cmd, "target_points": np.asarray(obs.target_points).tolist(),
            "command": int(obs.command), "path": self.predicted_path.tolist(),
            "speed_target": float(max(v + acc * 1.0, 0.0)) if acc < 0 else float(v0),
            "speed_cause": cause, "hazards": hazards,
            "lights": [tl.state(w.time) for tl, _ in self.lights],
            "stop_signs_cleared": sorted(self.stop_done),
        }
        return np.array([control.accel_control(self.acc_cmd), self.steer_cmd])

    def plan_record(self) -> dict:
        """The per-tick imitation record (expert.md section 6) of the last act()."""
        return dict(self._record)

    # --- actors ---------------------------------------------------------------------------

    def _actors(self, w, pos) -> dict:
        R = self.cfg.forecast_actor_range
        objs, kinds = [], []
        for a in w.road.vehicles:
            if a is not w.ego:
                objs.append(a)
        objs += list(w.road.objects) + list(w.walkers)
        objs = [a for a in objs if abs(a.position[0] - pos[0]) < R and abs(a.position[1] - pos[1]) < R]
        n = len(objs)
        P = np.array([a.position for a in objs], dtype=float).reshape(n, 2)
        H = np.array([a.heading for a in objs], dtype=float)
        L = np.array([a.LENGTH for a in objs], dtype=float)
        Wd = np.array([a.WIDTH for a in objs], dtype=float)
        V = np.array([max(float(getattr(a, "speed", 0.0)), 0.0) for a in objs], dtype=float)
        kinds = [ac.actor_kind(a) for a in objs]
        ids = [getattr(a, "actor_id", -1) for a in objs]
        static = np.array([k in STATIC_KINDS for k in kinds], bool)
        return {"obj": objs, "pos": P, "yaw": H, "len": L, "wid": Wd, "v": V, "kind": kinds,
                "id": ids, "static": static, "n": n}

    @staticmethod
    def _corners(P, H, L, Wd) -> np.ndarray:
        c, s = np.cos(H), np.sin(H)
        f = np.stack([c, s], -1) * (L / 2)[..., None]
        r = np.stack([-s, c], -1) * (Wd / 2)[..., None]
        return np.stack([P + f - r, P + f + r, P - f + r, P - f - r], -2)  # Shape: (..., 4, 2)

    def _project(self, pts, path, s_e, back=10.0, fwd=90.0):
        """Path coordinates (s, lateral) of points (..., 2) against the path near the ego."""
        lo = int(np.clip(s_e - back, 0, self.P - 1))
        hi = int(np.clip(s_e + fwd, lo + 2, self.P))
        seg = path[lo:hi]
        flat = pts.reshape(-1, 2)
        d2 = ((flat[:, None, :] - seg[None, :, :]) ** 2).sum(-1)
        k = np.argmin(d2, axis=1)
        rel = flat - seg[k]
        sl = self.s[lo + k] + np.einsum("ij,ij->i", rel, self.fwd[lo + k])
        lat = np.einsum("ij,ij->i", rel, self.right[lo + k])
        dist = np.sqrt(d2[np.arange(len(k)), k])
        shp = pts.shape[:-1]
        return sl.reshape(shp), lat.reshape(shp), dist.reshape(shp)

    def _leaders(self, acts, path, s_e) -> list:
        """(bumper gap [m], speed along the path [m/s], actor index, static) of actors on the
        planned path ahead."""
        if acts["n"] == 0:
            return []
        cfg = self.cfg
        cor = self._corners(acts["pos"], acts["yaw"], acts["len"], acts["wid"])
        sl, lat, _ = self._project(cor, path, s_e, back=2.0, fwd=cfg.idm_leader_range)
        band = EGO_W / 2 + cfg.idm_lateral_margin
        on = (lat.min(1) < band) & (lat.max(1) > -band)
        # A box crossing the path: lateral spans both sides.
        s_min = sl.min(1)
        ahead = (s_min > s_e + EGO_L / 2 - 1.0) & (s_min < s_e + cfg.idm_leader_range)
        out = []
        i_e = int(np.clip(s_e, 0, self.P - 1))
        for i in np.nonzero(on & ahead)[0]:
            k = int(np.clip(s_min[i], 0, self.P - 1))
            vel = acts["v"][i] * np.array([np.cos(acts["yaw"][i]), np.sin(acts["yaw"][i])])
            vl = float(np.dot(vel, self.fwd[k]))
            gap = float(s_min[i] - (s_e + EGO_L / 2))
            out.append((gap, vl, int(i), bool(acts["static"][i])))
        del i_e
        return out

    # --- box forecast ---------------------------------------------------------------------

    def _ego_boxes(self, path, s_e, v, horizon):
        cfg = self.cfg
        t = np.arange(0.0, horizon + 1e-9, cfg.forecast_dt)
        vp = max(v, cfg.forecast_plan_min_speed)
        ss = np.clip(s_e + vp * t, 0, self.s[-1])
        pts = np.stack([np.interp(ss, self.s, path[:, 0]), np.interp(ss, self.s, path[:, 1])], 1)
        k = np.clip(ss.astype(int), 0, self.P - 1)
        yaw = np.arctan2(self.fwd[k, 1], self.fwd[k, 0])
        grow = v > 5.0
        L = EGO_L * (cfg.forecast_ego_length_scale if grow else 1.0)
        Wd = EGO_W * (cfg.forecast_ego_width_scale if grow else 1.0)
        return t, self._corners(pts, yaw, np.full(len(t), L), np.full(len(t), Wd))

    def _forecast(self, acts, path, s_e, v, v0):
        """First time [s] an ego box along the path overlaps an actor's forecast box."""
        cfg = self.cfg
        n = acts["n"]
        if n == 0:
            return None, None
        lc = any(b.state in ("native", "released") and b.s_a - 2 < s_e < b.s_b + 5
                 for b in self.bridges) or any(sh.s0 - 2 < s_e < sh.s0 + sh.r_in + 5
                                               for sh in self.shifts)
        horizon = cfg.forecast_horizon_lc if lc else cfg.forecast_horizon
        t, eb = self._ego_boxes(path, s_e, v, horizon)
        egof = np.array([np.cos(self._yaw_e()), np.sin(self._yaw_e())])
        rel = acts["pos"] - self._world.ego.position
        # Actors behind the ego's rear are not the ego's to avoid.
        keep = (rel @ egof > -EGO_L / 2) & (np.linalg.norm(rel, axis=1) < 40.0)
        idx = np.nonzero(keep)[0]
        if len(idx) == 0:
            return None, None
        P, H = acts["pos"][idx], acts["yaw"][idx]
        L = acts["len"][idx] * cfg.forecast_actor_length_scale
        Wd = acts["wid"][idx].copy()
        V = acts["v"][idx].copy()
        ped = np.array([acts["kind"][i] == "pedestrian" for i in idx])
        L = np.where(ped, np.maximum(L, cfg.forecast_ped_min_size), L)
        Wd = np.where(ped, np.maximum(Wd, cfg.forecast_ped_min_size), Wd)
        V = np.where(ped, np.maximum(V, cfg.forecast_ped_min_speed), V)
        vel = V[:, None] * np.stack([np.cos(H), np.sin(H)], 1)
        # Shape: (N, T, 2)
        Pt = P[:, None, :] + vel[:, None, :] * t[None, :, None]
        Ht = np.repeat(H[:, None], len(t), 1)
        for r, i in enumerate(idx):
            a = acts["obj"][i]
            if isinstance(a, ac.Walker) and a.kind == "vehicle" and a.active and not a.done:
                # A scripted car: its path and speed profile are known (privileged).
                Pt[r], Ht[r] = self._walker_future(a, t)
        # Bounding circles first: only pairs that can touch get the box test.
        ec = eb.mean(-2)  # Shape: (T, 2)
        r_e = 0.5 * np.hypot(*(eb[0, 0] - eb[0, 2]))
        r_a = 0.5 * np.hypot(L, Wd)
        near = np.linalg.norm(Pt - ec[None], axis=-1) <= (r_a[:, None] + r_e)  # Shape: (N, T)
        rows = np.nonzero(near.any(1))[0]
        if len(rows) == 0:
            return None, None
        idx, Pt, Ht, L, Wd = idx[rows], Pt[rows], Ht[rows], L[rows], Wd[rows]
        ob = self._corners(Pt, Ht, np.repeat(L[:, None], len(t), 1),
                           np.repeat(Wd[:, None], len(t), 1))  # Shape: (N, T, 4, 2)
        hit = _overlap(eb[None], ob) & near[rows]  # Shape: (N, T)
        if not hit.any():
            return None, None
        ti = np.nonzero(hit.any(0))[0][0]
        who = idx[np.nonzero(hit[:, ti])[0][0]]
        return float(t[ti]), f"{acts['kind'][who]}:{acts['id'][who]}"

    @staticmethod
    def _walker_future(a, t):
        """Positions (T, 2) and headings (T,) of a scripted walker over times t, with its
        acceleration towards its (profile) target speed."""
        target = a.cruise_speed
        if a.profile is not None:
            target = float(np.interp(a.s, a.profile[:, 0], a.profile[:, 1]))
        v0 = float(a.speed)
        if a.accel is None:
            sp = target * t
        else:
            t_r = abs(target - v0) / max(a.accel, 1e-6)
            sg = np.sign(target - v0)
            tt = np.minimum(t, t_r)
            sp = v0 * tt + 0.5 * sg * a.accel * tt ** 2 + target * np.maximum(t - t_r, 0.0)
        sp = np.minimum(a.s + sp, a.cum[-1])
        pts = np.stack([np.interp(sp, a.cum, a.path[:, 0]), np.interp(sp, a.cum, a.path[:, 1])], 1)
        k = np.clip(np.searchsorted(a.cum, sp, side="right") - 1, 0, len(a.seg_len) - 1)
        d = a.path[k + 1] - a.path[k]
        return pts, np.arctan2(d[:, 1], d[:, 0])

    def _yaw_e(self) -> float:
        return float(self._world.ego.heading)

    # --- junctions ------------------------------------------------------------------------

    def _green_for_ego(self, w, s_in) -> bool:
        for tl, s in self.lights:
            if s_in - 5.0 <= s <= s_in + 1.0:
                return tl.state(w.time) == "green"
        return True

    def _junction_clear(self, w, acts, path, s_e, v, v0, s_out) -> bool:
        """Whether the ego, going now, crosses the junction without meeting anyone (PET test)."""
        cfg = self.cfg
        dt = 0.25
        t = np.arange(0.0, cfg.junction_horizon + 1e-9, dt)
        # Ego profile: accelerate at go_acc to v0.
        vv = np.minimum(np.maximum(v, 0.0) + cfg.junction_go_acc * t, max(v0, 1.0))
        ss = s_e + np.concatenate([[0.0], np.cumsum(0.5 * (vv[1:] + vv[:-1]) * dt)])
        s_end = s_out + 12.0
        mask = ss <= s_end
        if not mask.any():
            return True
        ss, te = ss[mask], t[mask]
        ep = np.stack([np.interp(ss, self.s, path[:, 0]), np.interp(ss, self.s, path[:, 1])], 1)
        # Only the part of the ego path from the junction entry on matters.
        cand = []
        ego_lane = w.ego.lane_index
        # Farther than the box forecasts: a car 8 s away at 10 m/s matters here.
        R = cfg.junction_actor_range
        pe = w.ego.position
        movers = [a for a in w.road.vehicles if a is not w.ego] + [
            a for a in w.walkers if a.kind == "vehicle"]
        for a in movers:
            if abs(a.position[0] - pe[0]) > R or abs(a.position[1] - pe[1]) > R:
                continue
            if max(float(a.speed), 0.0) < 0.3:
                continue
            if getattr(a, "lane_index", None) is not None and ego_lane is not None and \
                    a.lane_index[:2] == ego_lane[:2]:
                continue  # same lane as the ego: leader or follower, IDM's business
            cand.append(a)
        if not cand:
            return True
        in_box = ss <= s_out + 1.0
        k_x = int(np.argmax(~in_box)) if (~in_box).any() else len(ss) - 1
        t_x, v_x = te[k_x], vv[:len(ss)][k_x]
        i_x = int(np.clip(s_out + 6.0, 0, self.P - 1))
        p_x, f_x = path[i_x], self.fwd[i_x]
        exit_lane = w.road.network.get_closest_lane_index(p_x)
        for a in cand:
            op = self._predict_actor(w, a, t)  # Shape: (T, 2)
            route = [tuple(x)[:2] for x in (getattr(a, "route", None) or [])]
            if exit_lane[:2] in route:
                # Same exit as the ego: a merge. The other, behind the ego's exit point when
                # the ego gets there, must keep a time gap without hard braking.
                k = min(int(round(t_x / dt)), len(t) - 1)
                d = float(np.dot(p_x - op[k], f_x))
                vf = max(float(a.speed), 0.0)
                if d > -3.0:
                    if d - EGO_L < vf * 1.2 + 4.0:
                        return False
                    s_star = HW["s0"] + vf * HW["T"] + vf * (vf - v_x) / (2 * np.sqrt(HW["a"] * HW["b"]))
                    if -HW["a"] * (max(s_star, 0.0) / max(d, 0.1)) ** 2 < -cfg.lane_change_follower_brake:
                        return False
                    continue
            if not in_box.any():
                continue
            d = np.linalg.norm(ep[in_box][:, None, :] - op[None, :, :], axis=2)  # (Te, T)
            close = d < 2 * cfg.junction_radius + 1.5
            if not close.any():
                continue
            ie, io = np.nonzero(close)
            dtm = t[io] - te[in_box][ie]  # >0: the other gets there after the ego
            if np.any((dtm > -cfg.junction_pet_before) & (dtm < cfg.junction_pet_after)):
                return False
        return True

    def _predict_actor(self, w, a, t) -> np.ndarray:
        """Positions (T, 2) of an actor over times t: traffic along its lane route, capped at a
        red light; scripted walkers along their path; else constant velocity."""
        v = max(float(getattr(a, "speed", 0.0)), 0.0)
        if isinstance(a, ac.Walker):
            if not a.active or a.done:
                return np.repeat(a.position[None], len(t), 0)
            sp = np.minimum(a.s + a.speed * t, a.cum[-1])
            return np.stack([np.interp(sp, a.cum, a.path[:, 0]),
                             np.interp(sp, a.cum, a.path[:, 1])], 1)
        if isinstance(a, ac.TrafficCar) and a.lane_index is not None:
            gap = w.stop_gap(a) if not a.ignore_signals else None
            dist = v * t
            if gap is not None:
                dist = np.minimum(dist, max(gap, 0.0))
            lanes = [a.lane_index]
            if a.route:
                for k, li in enumerate(a.route):
                    if li[:2] == a.lane_index[:2]:
                        lanes = [a.lane_index] + [tuple(x) for x in a.route[k + 1:]]
                        break
            pts = []
            lane = w.layout.lane(lanes[0])
            s0, _ = lane.local_coordinates(a.position)
            offs = 0.0
            segs = []
            for li in lanes:
                ln = w.layout.lane(li)
                start = s0 if li == lanes[0] else 0.0
                segs.append((ln, start, offs))
                offs += ln.length - start
            for dd in dist:
                for ln, start, off in segs:
                    if dd <= off + ln.length - start or ln is segs[-1][0]:
                        pts.append(ln.position(start + dd - off, 0.0))
                        break
            return np.array(pts)
        vel = v * np.array([np.cos(a.heading), np.sin(a.heading)])
        return a.position[None] + vel[None] * t[:, None]

    # --- lateral plan ---------------------------------------------------------------------

    def _lane_safe(self, w, acts, target_lanes, p_merge, t_m, v_m) -> bool:
        """MOBIL-like gap test: the ego at p_merge after t_m [s] at v_m [m/s] in one of
        target_lanes; traffic there at constant speed."""
        cfg = self.cfg
        for i, a in enumerate(acts["obj"]):
            if not isinstance(a, ac.TrafficCar) or a.lane_index is None:
                continue
            if a.lane_index not in target_lanes:
                continue
            ln = a.lane
            f = np.array([np.cos(ln.heading_at(0)), np.sin(ln.heading_at(0))])
            x_v = float(np.dot(a.position, f)) + acts["v"][i] * t_m
            x_e = float(np.dot(p_merge, f))
            vv = acts["v"][i]
            if x_v >= x_e and float(np.dot(a.position - w.ego.position, f)) < EGO_L:
                return False  # not ahead now, ahead by then: it passes the ego mid-change
            if x_v >= x_e:
                gap = x_v - x_e - (a.LENGTH + EGO_L) / 2
                if gap < cfg.lane_change_leader_gap + max(0.0, v_m - vv) * 1.5:
                    return False
            else:
                dc = x_e - x_v
                gap = dc - (a.LENGTH + EGO_L) / 2
                if gap < vv * cfg.lane_change_follower_time_gap + 2.0:
                    return False
                s_star = HW["s0"] + vv * HW["T"] + vv * (vv - v_m) / (2 * np.sqrt(HW["a"] * HW["b"]))
                acc_f = HW["a"] * (1 - 1 - (max(s_star, 0) / dc) ** 2)
                if acc_f < -cfg.lane_change_follower_brake:
                    return False
        return True

    def _target_lanes_at(self, w, p) -> set:
        """The lane at p and its feeders, for a lane change from the ego's lane."""
        return feeding_lanes(w.road.network, w.road.network.get_closest_lane_index(p),
                             from_lane=w.ego.lane_index)

    def _update_bridges(self, w, acts, s_e, v, v_nom) -> None:
        cfg = self.cfg
        self._gates = []
        self._v_align = None
        front = s_e + EGO_L / 2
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
                p_m = self.base[int(np.clip(b.s_b, 0, self.P - 1))]
                if self._lane_safe(w, acts, b.lanes, p_m, t_m, vm):
                    if s_e > b.s_a - 3.0:
                        b.state = "native"
                        return
                elif s_e > b.s_a - 3.0:
                    b.state = "deferred"
                if b.state == "wait" and s_e > b.s_early + 2.0 and s_e < b.s_a - 3.0:
                    # Early: where the target lane already runs beside the old one.
                    ramp = max(cfg.lane_change_ramp_min, cfg.lane_change_ramp_time * v)
                    t_m, v_m = self._merge_time(ramp + 2.0, v, v_nom)
                    q = int(np.clip(s_e + ramp + 2, 0, self.P - 1))
                    p_m = self.base[q] + b.D * self.right[q]
                    if self._lane_safe(w, acts, b.lanes, p_m, t_m, v_m):
                        b.state = "released"
                        b.s_go = s_e + 1.0
                        b.ramp = ramp
                    return
                if b.state == "wait":
                    return
            if b.state == "deferred":
                ramp = max(cfg.lane_change_ramp_min, cfg.lane_change_ramp_time * v)
                t_m = (ramp + 2.0) / vm
                p_m = self.base[int(np.clip(s_e + ramp + 2, 0, self.P - 1))] + \
                    0.0 * self.right[int(np.clip(s_e, 0, self.P - 1))]
                if self._lane_safe(w, acts, b.lanes, p_m, t_m, vm):
                    b.state = "released"
                    b.s_go = s_e + 1.0
                    b.ramp = ramp
                else:
                    self._gates.append((b.deadline, "lane_change_wait"))
                    self._v_align = self._gap_speed(w, acts, b.lanes, s_e, v, v_nom)
            return

    def _gap_speed(self, w, acts, lanes, s_e, v, v_nom):
        """A speed that brings the ego beside the nearest usable gap of the target lane."""
        cars = [(float(np.dot(a.position, np.array([np.cos(a.heading), np.sin(a.heading)]))), a)
                for a in acts["obj"] if isinstance(a, ac.TrafficCar) and a.lane_index in lanes]
        if not cars:
            return None
        f = np.array([np.cos(self._yaw_e()), np.sin(self._yaw_e())])
        x_e = float(np.dot(self._world.ego.position, f))
        cars.sort(key=lambda c: c[0])
        xs = [c[0] for c in cars]
        vs = [c[1].speed for c in cars]
        v_tr = float(np.mean(vs))
        best = None
        edges = [-1e3] + xs + [1e3]
        for k in range(len(edges) - 1):
            lo, hi = edges[k], edges[k + 1]
            need = 2 * 5.0 + v_tr * 1.5 + 8.0
            if hi - lo < need:
                continue
            mid = min(max(x_e, lo + 0.6 * need), hi - 0.4 * need)
            if best is None or abs(mid - x_e) < abs(best - x_e):
                best = mid
        if best is None:
            return max(v_tr - 2.0, 0.0)
        return float(np.clip(v_tr + 0.3 * (best - x_e), 0.0, v_nom))

    def _merge_time(self, dist, v, v_nom):
        """Time [s] and speed [m/s] at which the ego covers dist [m] accelerating at idm_acc."""
        a = self.cfg.idm_acc
        t = (np.sqrt(v * v + 2 * a * dist) - v) / a
        v_m = v + a * t
        if v_m > v_nom:
            t_acc = max(v_nom - v, 0.0) / a
            d_acc = v * t_acc + 0.5 * a * t_acc ** 2
            t, v_m = t_acc + (dist - d_acc) / max(v_nom, 0.1), v_nom
        return float(t), float(v_m)

    def _update_emergency(self, w, acts, s_e, v, v_nom) -> None:
        cfg = self.cfg
        if self.ev_yield or not w.emergency:
            return
        ego = w.ego
        f = np.array([np.cos(ego.heading), np.sin(ego.heading)])
        for ev in w.emergency:
            if ev not in w.road.vehicles:
                continue
            d = ev.position - ego.position
            if -cfg.emergency_detect_range < np.dot(d, f) < 0 and abs(np.cross(f, d)) < 2.5:
                # Move to a side lane (right first) when it is safe.
                li = ego.lane_index
                net = w.road.network
                n = len(net.graph[li[0]][li[1]])
                for side in (1, -1):
                    j = li[2] + side
                    if 0 <= j < n:
                        lanes = self._target_lanes_at(w, net.get_lane((li[0], li[1], j)).position(
                            net.get_lane(li).local_coordinates(ego.position)[0], 0.0))
                        ramp = max(cfg.lane_change_ramp_min, cfg.lane_change_ramp_time * v)
                        p_m = ego.position + f * (ramp + 2) + side * 3.5 * np.array([-f[1], f[0]])
                        if self._lane_safe(w, acts, lanes, p_m, (ramp + 2) / max(v, 3.0), v):
                            self.shifts.append(_Shift(s_e + 1.0, ramp, np.inf, 0.0,
                                                      side * 3.5, "emergency"))
                            self.ev_yield = True
                            return
                        self._v_align = self._gap_speed(w, acts, lanes, s_e, v, v_nom)
                return

    def _update_overtake(self, w, acts, s_e, v, v_nom) -> None:
        """Obstacles in the own lane: plan and commit a pass (side lane or oncoming lane)."""
        cfg = self.cfg
        self._pass_target = None
        if acts["n"] == 0:
            return
        for sh in self.shifts:
            if sh.kind == "overtake" and s_e < sh.s1 + sh.r_out:
                return  # one pass at a time
        base = self.base + self.shift[:, None] * self.right
        cor = self._corners(acts["pos"], acts["yaw"], acts["len"], acts["wid"])
        sl, lat, _ = self._project(cor, base, s_e, back=0.0, fwd=cfg.overtake_detect_range)
        band = EGO_W / 2 + cfg.idm_lateral_margin
        on = (lat.min(1) < band) & (lat.max(1) > -band)
        slow = acts["static"] | ((acts["v"] < cfg.overtake_slow_share * v_nom) & np.array(
            [k in ("bicycle",) for k in acts["kind"]]))
        s_min, s_max = sl.min(1), sl.max(1)
        ahead = (s_min > s_e) & (s_min < s_e + cfg.overtake_detect_range)
        cand = np.nonzero(on & slow & ahead)[0]
        if len(cand) == 0:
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
        self._pass_target = set(members)
        lat_min = float(min(lat[i].min() for i in members))
        lat_max = float(max(lat[i].max() for i in members))
        moving = float(max(acts["v"][i] for i in members))
        # A nudge within the own lane is enough when the intrusion is shallow.
        need_left = lat_min - EGO_W / 2 - cfg.overtake_nudge_margin  # shift to the left (< 0)
        need_right = lat_max + EGO_W / 2 + cfg.overtake_nudge_margin
        ramp = max(cfg.lane_change_ramp_min, cfg.lane_change_ramp_time * max(v, 4.0))
        if need_left > -cfg.overtake_nudge_max and need_left < 0 and moving < 0.5:
            off = need_left
            self.shifts.append(_Shift(s_a - cfg.overtake_margin_before - ramp, ramp,
                                      s_b + 2.0, ramp, off, "overtake"))
            return
        if 0 < need_right < cfg.overtake_nudge_max and moving < 0.5 and lat_min < -band + 0.6:
            self.shifts.append(_Shift(s_a - cfg.overtake_margin_before - ramp, ramp,
                                      s_b + 2.0, ramp, need_right, "overtake"))
            return
        # A full pass through the left lane.
        ego = w.ego
        li = ego.lane_index
        if li is None:
            return
        net = w.road.network
        n = len(net.graph[li[0]][li[1]])
        s0 = max(s_a - cfg.overtake_margin_before - ramp, s_e + 1.0)
        dist_start = s0 - s_e
        if dist_start > 25.0 and li[2] == 0:
            return  # decide closer
        pass_len = (s_b - s_a)
        if moving > 0.5:
            # Moving obstacles: the zone grows while the ego passes them.
            v_pass = max(v_nom, moving + 3.0)
            pass_len = (pass_len + 10.0) * v_pass / max(v_pass - moving, 1.0)
        s1 = s_a + pass_len + cfg.overtake_margin_after
        if li[2] > 0:
            # Side lane of a multi-lane road: MOBIL-like gap test, then stay there.
            j = li[2] - 1
            lanes = self._target_lanes_at(w, net.get_lane((li[0], li[1], j)).position(
                net.get_lane(li).local_coordinates(ego.position)[0], 0.0))
            p_m = self.base[int(np.clip(s0 + ramp, 0, self.P - 1))] - 3.5 * self.right[
                int(np.clip(s0 + ramp, 0, self.P - 1))]
            s0 = s_e + 1.0
            t_m, v_m = self._merge_time(ramp + 1.0, v, v_nom)
            p_m = self.base[int(np.clip(s0 + ramp, 0, self.P - 1))] - 3.5 * self.right[
                int(np.clip(s0 + ramp, 0, self.P - 1))]
            if self._lane_safe(w, acts, lanes, p_m, t_m, v_m):
                self.shifts.append(_Shift(s0, ramp, np.inf, 0.0, -3.5, "overtake"))
            else:
                self._v_align = self._gap_speed(w, acts, lanes, s_e, v, v_nom)
            return
        if not w.two_ways:
            return
        # Oncoming lane: the ego's time over the zone vs each oncoming car's time to its end.
        zone_end = s1 + ramp
        v_go = max(v, 1.0)
        dist = zone_end - s_e + cfg.overtake_zone_extra
        # Ego accelerates at idm_acc up to v_nom.
        t_acc = max(v_nom - v_go, 0.0) / cfg.idm_acc
        d_acc = v_go * t_acc + 0.5 * cfg.idm_acc * t_acc ** 2
        t_ego = (np.sqrt(v_go ** 2 + 2 * cfg.idm_acc * dist) - v_go) / cfg.idm_acc \
            if dist < d_acc else t_acc + (dist - d_acc) / v_nom
        p_end = self.base[int(np.clip(zone_end, 0, self.P - 1))]
        f_end = self.fwd[int(np.clip(zone_end, 0, self.P - 1))]
        ok = True
        movers = [a for a in w.road.vehicles if a is not w.ego] + [
            a for a in w.walkers if a.kind == "vehicle"]
        for a in movers:
            hv = np.array([np.cos(a.heading), np.sin(a.heading)])
            if np.dot(hv, f_end) > -0.5:
                continue  # not oncoming
            va = max(float(a.speed), 0.0)
            d_end = float(np.dot(a.position - p_end, f_end))  # > 0: beyond the zone end
            if d_end < -(zone_end - s_e + 5.0):
                continue  # already passed the ego
            if d_end < 0 and va < 0.1:
                ok = False  # standing in the zone
                break
            t_o = d_end / max(va, 0.1)
            margin = cfg.overtake_time_margin + cfg.overtake_time_margin_per_mps * va
            if t_o < t_ego + margin:
                ok = False
                if os.environ.get("EXPERT_DEBUG"):
                    print("blocked by", a.actor_id, d_end, va, t_o, t_ego, s_e)
                break
        # A flow may put a car at its lane's start at any time from its next spawn on.
        for fl in w.flows if ok else ():
            if not fl.t0 <= w.time + t_ego <= fl.t1:
                continue
            ln = w.layout.lane(fl.route[0])
            p0 = ln.position(0.0, 0.0)
            h0 = ln.heading_at(0.0)
            if np.dot([np.cos(h0), np.sin(h0)], f_end) > -0.5:
                continue
            d_end = float(np.dot(p0 - p_end, f_end))
            if d_end < 0:
                continue
            t_o = max(fl.next_t - w.time, 0.0) + d_end / max(fl.speed, 0.1)
            margin = cfg.overtake_time_margin + cfg.overtake_time_margin_per_mps * fl.speed
            if t_o < t_ego + margin:
                ok = False
                break
        if ok:
            if os.environ.get("EXPERT_DEBUG"):
                print("commit two-way", s_e, s0, s1, zone_end, t_ego, [(acts['id'][i], float(np.dot(acts['pos'][i] - p_end, f_end)), acts['v'][i]) for i in range(acts['n']) if not acts['static'][i]])
            self.shifts.append(_Shift(s0, ramp, s1, ramp, -3.5, "overtake"))

    def _compute_shift(self, s_e, v, acts) -> None:
        s = self.s
        sh = np.zeros(self.P)
        for b in self.bridges:
            if b.state in ("deferred", "released"):
                # Offset from the old lane: the path's own (lin) against the planned one.
                lin = b.D * np.clip((s - b.s_a) / max(b.s_b - b.s_a, 1.0), 0, 1)
                if b.state == "released":
                    off = b.D * _ramp((s - b.s_go) / b.ramp)
                else:
                    # Waiting: lean towards the target lane (an indicator highway-env's traffic
                    # understands: a car within lane width / 2 + 1 m of its lane is a leader).
                    nudge = np.sign(b.D) * min(self.cfg.lane_change_nudge, abs(b.D))
                    off = nudge * _ramp((s - b.s_a + 3.0) / self.cfg.lane_change_ramp_min)
                sh += off - lin
        for x in self.shifts:
            up = _ramp((s - x.s0) / max(x.r_in, 1e-3))
            down = 1.0 if not np.isfinite(x.s1) else 1.0 - _ramp((s - x.s1) / max(x.r_out, 1e-3))
            sh += x.offset * up * down
        self.shift = sh


def _overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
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
