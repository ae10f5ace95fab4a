"""The expert agent: the layers (route, forecasts, junctions, lateral, speed, control) tied together."""
from __future__ import annotations

import numpy as np

from eta_bench.agents.base import Agent, register_agent
from eta_bench.agents.expert import forecast, junction, speed
from eta_bench.agents.expert.config import EGO_L, ExpertConfig
from eta_bench.agents.expert.control import Controller
from eta_bench.agents.expert.lateral import LateralPlanner
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.record import DT
from eta_bench.sim.env import Observation, to_ego_frame

BRAKE_HOLD = 0.5  # [s] after a forecast hit the ego does not accelerate for this long
DEFAULT_LIMIT = 11.0  # [m/s] off the lanes


@register_agent("expert")
class ExpertAgent(Agent):
    """Privileged rule-based planner in the manner of PDM-Lite (see shared/spec/expert.md). It
    reads only `obs.snapshot`, the present world state, and makes its own forecasts."""

    name = "expert"
    sensors = ()
    privileged = True

    def __init__(self, config: ExpertConfig | None = None):
        self.cfg = config or ExpertConfig.load()
        self.predicted_path = np.zeros((20, 2))
        self._route = None
        self._record: dict = {}

    def reset(self, route=None) -> None:
        self._route = None
        self.predicted_path = np.zeros((20, 2))
        self._record = {}

    def _setup(self, snap) -> None:
        cfg = self.cfg
        self._route = snap.route
        self.plan = RoutePlan(cfg, snap)
        self.gates = junction.junction_gates(cfg, self.plan, snap)
        self.in_junction = np.zeros(self.plan.P, bool)
        for g in self.gates:
            self.in_junction |= (self.plan.s >= g.s_in) & (self.plan.s <= g.s_out)
        self.lateral = LateralPlanner(cfg, self.plan)
        self.signs = speed.SignMemory()
        self.control = Controller(cfg)
        self.brake_hold = 0.0
        self.escaping = None  # the actor whose forecast hit it drives on from (junction.escape)

    @property
    def base(self) -> np.ndarray:
        return self.plan.base

    @property
    def right(self) -> np.ndarray:
        return self.plan.right

    @property
    def shift(self) -> np.ndarray:
        return self.lateral.shift

    def act(self, obs: Observation) -> np.ndarray:
        snap = obs.snapshot
        if snap is None:
            raise RuntimeError("the expert is privileged: it needs obs.snapshot")
        if self._route is None or self._route.points is not snap.route.points:
            self._setup(snap)
        self._route = snap.route
        self.plan.route_lanes = set(snap.route.lanes)  # grows while a TwoWays scenario runs
        cfg, plan = self.cfg, self.plan
        ego = snap.ego
        v, pos = ego.speed, ego.position
        s_e = plan.locate(pos, obs.progress)
        lane_v = snap.road.lane(ego.lane).speed_limit if ego.lane is not None else 0.0
        v_nom = cfg.speed_limit_share * (lane_v or DEFAULT_LIMIT)
        acts = forecast.actors_near(snap, pos, cfg.forecast_actor_range)

        # Lateral plan: lane changes, overtakes, yielding to an emergency vehicle.
        path = self.lateral.update(snap, acts, s_e, v, v_nom)

        # Speed: the nominal speed capped by curves, junctions and actors beside the path.
        cause = "cruise"
        v_allow = speed.curve_speed(cfg, plan, self.in_junction, s_e, v_nom)
        v0 = min(v_nom, v_allow)
        if v_allow < v_nom - 0.1:
            cause = "curve/junction"
        cap = speed.hazard_cap(cfg, forecast.kerb_hazards(cfg, plan, acts, path, s_e), s_e)
        if cap is not None and cap[0] < v0:
            v0, cause = cap
        acc = speed.idm(cfg, v, v0, 1e6, 0.0, 0.0, 0.0)
        hazards = {}
        front = s_e + EGO_L / 2

        def limit(a, why):
            nonlocal acc, cause
            if a < acc:
                acc, cause = a, why

        lead = speed.leaders(cfg, plan, acts, path, s_e, v, snap)
        for gap, vl, i, static in lead:
            s0 = cfg.idm_s0_vehicle
            if static and self.lateral.pass_target is not None and \
                    i in self.lateral.pass_target and not self.lateral.pass_blocked:
                s0 = cfg.idm_obstacle_s0
            limit(speed.idm(cfg, v, v0, gap, vl, s0, cfg.idm_t_vehicle),
                  f"leader:{acts.kind[i]}:{acts.id[i]}")
        hazards["leader"] = bool(lead)
        for a, why in self.signs.light_limits(cfg, plan, snap, front, v, v0, DT):
            limit(a, why)
            hazards["red_light"] = True
        for a, why in self.signs.sign_limits(cfg, plan, front, v, v0, DT):
            limit(a, why)
            hazards["stop_sign"] = True
        waits = junction.gate_limits(cfg, plan, snap, self.gates,
                                     lambda s: self.signs.pending_before(plan, s), path, s_e, v, v0)
        for stop_s, why in waits:
            limit(speed.idm(cfg, v, v0, stop_s - front, 0.0, cfg.idm_s0_gate, cfg.idm_t_line), why)
            hazards["junction_yield"] = True
        for g_s, why in self.lateral.gates:
            limit(speed.idm(cfg, v, v0, g_s - front, 0.0, cfg.idm_s0_gate, cfg.idm_t_line), why)
            hazards["lane_change_wait"] = True
        if self.lateral.v_align is not None:
            limit(float(np.clip(0.8 * (self.lateral.v_align - v), -2.0, 1.5)), "gap_align")
        # Box forecast: full brake before an overlap.
        horizon = cfg.forecast_horizon_lc if self.lateral.changing_lane(s_e) else cfg.forecast_horizon
        # Through a junction it has committed to cross, the ego speeds up as the gate planned.
        go = None
        if any(g.state == "go" and g.s_in - cfg.junction_check_dist < s_e < g.s_out
               for g in self.gates):
            go = (cfg.junction_go_acc, v0,
                  lambda t, v_go: junction.go_profile(cfg, plan, snap, path, s_e, v_go, v0, t)[0])
        # The cars of a claimed crossing brake for the ego; a gate's hold stops its forecast.
        box_acts, stop = junction.box_view(cfg, self.gates, acts, s_e, v, snap.time)
        t_hit, who = forecast.first_overlap(cfg, plan, box_acts, ego, path, s_e, v, horizon, go,
                                            stop, snap)
        if go is None or (t_hit is not None and who != self.escaping):
            self.escaping = None
        if t_hit is not None and go is not None and (who == self.escaping or junction.escape(
                cfg, plan, snap, box_acts, ego, path, s_e, v, v0, horizon, stop, who)):
            # Inside a flow's lane it can still leave first: on at full acceleration, and on
            # while that car's hit stays (braking half way stood it in the car's way).
            self.escaping = who
            if cause in ("cruise", "curve/junction") and v < v0:
                acc = max(acc, cfg.control_acc_max)  # a leader or a stop point still holds it
            cause = f"escape:{who}"
            hazards["collision_forecast"] = True
            self.brake_hold = 0.0
        elif t_hit is not None:
            d_hit = max(v, cfg.forecast_plan_min_speed) * t_hit
            need = -v * v / (2 * max(d_hit - 3.0, 0.5)) - 0.5
            limit(max(min(need, -1.5), -cfg.control_decel_max), f"forecast:{who}")
            hazards["collision_forecast"] = True
            self.brake_hold = BRAKE_HOLD
        elif self.brake_hold > 0:
            self.brake_hold -= DT
            limit(min(acc, 0.0), "forecast_hold")

        # Control.
        self.control.longitudinal(acc, v)
        self.control.lateral(plan, path, obs.pose, s_e, v)
        ps = s_e + 2.5 + np.arange(20.0)
        self.predicted_path = to_ego_frame(obs.pose, plan.points(path, ps))
        self._record = {
            "tick": obs.tick, "pose": obs.pose.tolist(), "speed": v,
            "acceleration": self.control.acc_cmd, "steering": self.control.steer_cmd,
            "target_points": np.asarray(obs.target_points).tolist(),
            "command": int(obs.command), "path": self.predicted_path.tolist(),
            "speed_target": float(max(v + acc * 1.0, 0.0)) if acc < 0 else float(v0),
            "speed_cause": cause, "hazards": hazards,
            "lights": [tl.state for tl in snap.lights],
            "stop_signs_cleared": sorted(self.signs.stop_done),
        }
        return self.control.controls()

    def plan_record(self) -> dict:
        """The per-tick imitation record (expert.md section 6) of the last act()."""
        return dict(self._record)
