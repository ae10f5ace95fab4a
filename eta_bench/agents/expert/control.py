"""Control: the commanded acceleration under jerk limits, pure pursuit on the planned path."""
from __future__ import annotations

import numpy as np

from eta_bench.agents import control as pp
from eta_bench.agents.expert.config import ExpertConfig
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.record import DT
from eta_bench.sim.env import to_ego_frame

EMERGENCY_DECEL = 2.5  # [m/s2] braking harder than this may use the emergency jerk


class Controller:
    """Turns the speed layer's acceleration and the planned path into controls in [-1, 1]."""

    def __init__(self, cfg: ExpertConfig):
        self.cfg = cfg
        self.acc_cmd = 0.0  # [m/s2]
        self.steer_cmd = 0.0  # [-1, 1]

    def longitudinal(self, acc: float, v: float) -> float:
        """The commanded acceleration [m/s2]: clipped, rate-limited (harder when braking for a
        hazard), never pushing a standing car backwards."""
        cfg = self.cfg
        acc_t = float(np.clip(acc, -cfg.control_decel_max, cfg.control_acc_max))
        if v < 0.05 and acc_t < 0:
            acc_t = max(acc_t, -1.0)
        jerk = cfg.control_jerk
        if acc_t < self.acc_cmd and acc_t < -EMERGENCY_DECEL:
            jerk = cfg.control_jerk_emergency
        step = jerk * DT
        self.acc_cmd = float(np.clip(acc_t, self.acc_cmd - step, self.acc_cmd + step))
        if v < 0.05 and self.acc_cmd < 0 and acc_t >= 0:
            self.acc_cmd = 0.0
        return self.acc_cmd

    def lateral(self, plan: RoutePlan, path: np.ndarray, pose: np.ndarray, s_e: float,
                v: float) -> float:
        """Pure pursuit on the path. Pure pursuit cuts a curve of radius R by about
        R - sqrt(R^2 - ld^2): on a curve it aims at the circle of radius sqrt(R^2 + ld^2)
        instead, so that the car drives the planned path. The correction holds where the car
        and its look-ahead point are both on the curve; with only the point on it (a curve's
        start) it would steer the car out of the turn before it begins, so it takes the gentler
        of the two curvatures and none where they bend opposite ways."""
        cfg = self.cfg
        ld = pp.lookahead(v) + cfg.control_lookahead_extra
        tgt = pp.point_ahead(path, plan.s, s_e, ld)
        k_ego = float(np.interp(s_e, plan.s, plan.kappa))
        k_tgt = float(np.interp(s_e + ld, plan.s, plan.kappa))
        kt = float(np.sign(k_tgt) * min(abs(k_ego), abs(k_tgt))) if k_ego * k_tgt > 0 else 0.0
        if abs(kt) > 1e-3:
            R = 1.0 / abs(kt)
            tgt = tgt - np.sign(kt) * plan.right[plan.index(s_e + ld)] * (np.sqrt(R * R + ld * ld) - R)
        steer = pp.pursuit_steer(to_ego_frame(pose, tgt))
        step = cfg.control_steer_rate * DT
        self.steer_cmd = float(np.clip(steer, self.steer_cmd - step, self.steer_cmd + step))
        return self.steer_cmd

    def controls(self) -> np.ndarray:
        return np.array([pp.accel_control(self.acc_cmd), self.steer_cmd])
