"""Low-level control shared by rule-based agents: pure pursuit and a speed controller."""
from __future__ import annotations

import numpy as np

from eta_bench.sim.env import ACC_RANGE, STEER_RANGE

WHEELBASE = 5.0  # [m] highway-env's bicycle: L = 5 m, referenced at the centre


def lookahead(speed: float) -> float:
    """Pure-pursuit look-ahead distance [m], growing with speed (PDM-Lite: about 2.4-10.5 m)."""
    return float(np.clip(2.4 + 0.55 * speed, 2.4, 10.5))


def pursuit_steer(target_ego: np.ndarray) -> float:
    """Steering control in [-1, 1] towards a point in the ego frame (x forward, y right)."""
    x, y = float(target_ego[0]), float(target_ego[1])
    ld = max(np.hypot(x, y), 1e-3)
    alpha = np.arctan2(y, x)
    curvature = 2.0 * np.sin(alpha) / ld
    # highway-env's model: yaw rate = v sin(beta) / (L/2), beta = atan(tan(delta) / 2).
    beta = np.arcsin(np.clip(curvature * WHEELBASE / 2.0, -1.0, 1.0))
    delta = np.arctan(2.0 * np.tan(beta))
    return float(np.clip(delta / STEER_RANGE[1], -1.0, 1.0))


def accel_control(acc: float) -> float:
    """An acceleration [m/s2] as the control in [-1, 1] (the mapping is linear and symmetric)."""
    return float(np.clip(acc / ACC_RANGE[1], -1.0, 1.0))


def point_ahead(path: np.ndarray, s_path: np.ndarray, s_now: float, dist: float) -> np.ndarray:
    """The path point `dist` metres of arc length beyond s_now."""
    s = s_now + dist
    return np.stack([np.interp(s, s_path, path[:, 0]), np.interp(s, s_path, path[:, 1])])
