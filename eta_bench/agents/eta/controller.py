"""The waypoint controller: PID on speed and heading from the predicted waypoints."""
from __future__ import annotations

import collections
import math

import numpy as np

from eta_bench.agents import control
from eta_bench.agents.eta.config import ControllerConfig
from eta_bench.agents.models import WAYPOINT_DT


class PID:
    """PID with the integral and derivative over a window of recent errors (released code's)."""

    def __init__(self, kp: float, ki: float, kd: float, window: int):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.errors = collections.deque([0.0] * window, maxlen=window)

    def step(self, error: float) -> float:
        self.errors.append(error)
        integral = float(np.mean(self.errors))
        derivative = self.errors[-1] - self.errors[-2] if len(self.errors) > 1 else 0.0
        return self.kp * error + self.ki * integral + self.kd * derivative


class WaypointController:
    """Predicted waypoints and path (ego frame, x forward, y right) -> (acc, steer) in [-1, 1]."""

    def __init__(self, cfg: ControllerConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        c = self.cfg
        self.speed_pid = PID(c.speed_kp, c.speed_ki, c.speed_kd, c.window)
        self.steer_pid = PID(c.steer_kp, c.steer_ki, c.steer_kd, c.window)

    def target_speed(self, waypoints: np.ndarray) -> float:
        return float(np.linalg.norm(waypoints[1] - waypoints[0]) / WAYPOINT_DT)

    def __call__(self, waypoints: np.ndarray, path: np.ndarray, speed: float) -> np.ndarray:
        c = self.cfg
        v_target = self.target_speed(waypoints)
        acc_ms2 = float(np.clip(self.speed_pid.step(v_target - speed), -c.dec_max, c.acc_max))
        acc = c.brake_control if v_target < c.brake_speed else control.accel_control(acc_ms2)
        if c.steer == "pid":
            aim = 0.5 * (waypoints[0] + waypoints[1])
            angle = math.atan2(aim[1], aim[0]) if np.hypot(*aim) > 0.5 else 0.0  # [rad] y right: > 0 right
            steer = self.steer_pid.step(angle)
        else:
            pts = np.concatenate([np.zeros((1, 2)), path], 0)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            if s[-1] < 1e-3:
                steer = 0.0
            else:
                steer = control.pursuit_steer(control.point_ahead(pts, s, 0.0, control.lookahead(speed)))
        return np.clip(np.nan_to_num(np.array([acc, steer], dtype=float)), -1.0, 1.0)


# --- f_large off the critical path ---------------------------------------------------------------------
